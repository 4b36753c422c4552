"""The epoch program's memory, as XLA plans it: what one device needs per config.

    python benchmarks/memory.py [--configs paper,gpu,cpu_wide] [--remat both|on|off]
                                [--batch-sizes 128,64] [--set key=value ...] [--top K] [--json OUT]

Each config's epoch program (``loop.make_train_epoch``, at the config's batch
size or the ones given) is lowered from abstract shapes
(``jax.ShapeDtypeStruct``: nothing is allocated), compiled ahead of time on
this process's default backend, and its ``memory_analysis()`` printed:
arguments, outputs, aliased (argument buffers reused for outputs), temporaries,
and the peak, ``arguments + outputs - aliased + temporaries`` (XLA's buffer
assignment, whose temporaries already take buffer reuse into account). The mesh
is one device: the figures are what one device holds when it trains the whole
batch. On ``D`` devices each holds its ``B / D`` share of the batch, so the
activations shrink about ``D`` times; the parameters and optimiser state do not.

On the CPU backend this is an estimate of a GPU's needs: XLA:GPU fuses and
schedules differently (and cuDNN/cuBLAS workspaces come on top), but the large
buffers, the activations the backward pass keeps, are the same tensors.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import sys
import time
from pathlib import Path

import jax

from armata_jax.train import algorithms, config as config_lib, loop

ROOT = Path(__file__).resolve().parents[1]
GB = 1e9


@dataclasses.dataclass(frozen=True)
class Plan:
    """One compiled epoch program's memory, in bytes, and its compile time."""

    config: str
    batch_size: int
    remat: bool
    arguments: int
    outputs: int
    aliased: int
    temporaries: int
    peak: int
    compile_seconds: float


def abstract_state(config: config_lib.Config):
    """The train state's shapes and dtypes (``jax.ShapeDtypeStruct`` leaves), nothing computed."""
    optimizer = algorithms.make_optimizer(config)
    # A saved model's variables have the fresh ones' shapes (loop.merge_saved_variables), and
    # reading them would need concrete arrays: the shapes are taken from a fresh start.
    fresh = dataclasses.replace(config, train=dataclasses.replace(config.train, init_from=""))
    return jax.eval_shape(lambda: loop.init_train_state(fresh, optimizer))


def plan(config: config_lib.Config, name: str, top: int = 0) -> Plan:
    """Compile ``config``'s epoch program from abstract shapes on one device
    and read its memory; with ``top``, print its largest arrays."""
    if config.train.algorithm == "supervised":
        raise ValueError(f"{name}: a supervised epoch reads a label store; measure a generated one")
    began = time.perf_counter()
    epoch = loop.make_train_epoch(config, loop.make_mesh(jax.local_devices()[:1]))
    compiled = epoch.lower(abstract_state(config)).compile()
    seconds = time.perf_counter() - began
    if top:
        for size, shape, opcode, op_name in largest_arrays(compiled.as_text(), top):
            print(f"#   {size / GB:.3f} GB {shape} {opcode} {op_name[-110:]}")
    stats = compiled.memory_analysis()
    if stats is None:
        raise RuntimeError(f"the {jax.default_backend()} backend gives no memory analysis")
    args, outs = stats.argument_size_in_bytes, stats.output_size_in_bytes
    alias, temp = stats.alias_size_in_bytes, stats.temp_size_in_bytes
    # Not XLA's peak_memory_in_bytes: on CPU it counts the arguments and outputs alone.
    peak = args + outs - alias + temp
    return Plan(name, config.train.batch_size, config.train.remat, args, outs, alias, temp, peak, seconds)


_ARRAY = re.compile(r"^\s*(?:ROOT )?%\S+ = (\w+)\[([0-9,]*)\]\S* ([\w-]+)\(")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_BYTES = {"f64": 8, "s64": 8, "u64": 8, "f32": 4, "s32": 4, "u32": 4, "bf16": 2, "f16": 2, "s16": 2, "u16": 2,
          "s8": 1, "u8": 1, "pred": 1}


def largest_arrays(hlo: str, top: int) -> list[tuple[int, str, str, str]]:
    """The ``top`` largest array shapes the optimised HLO ``hlo`` computes:
    ``(bytes, shape, opcode, op_name)``, one row per shape (its largest op)."""
    best: dict[str, tuple[int, str, str, str]] = {}
    for line in hlo.splitlines():
        match = _ARRAY.match(line)
        if not match or match.group(1) not in _BYTES:
            continue
        dtype, dims, opcode = match.groups()
        named = _OP_NAME.search(line)
        op_name = named.group(1) if named else ""
        size = _BYTES[dtype] * math.prod(int(d) for d in dims.split(",") if d)
        shape = f"{dtype}[{dims}]"
        if shape not in best or best[shape][0] < size:
            best[shape] = (size, shape, opcode, op_name)
    return sorted(best.values(), reverse=True)[:top]


def row(p: Plan, budget_gb: float) -> str:
    fits = "yes" if p.peak <= budget_gb * GB else "no"
    return (f"| {p.config} | {p.batch_size} | {'on' if p.remat else 'off'} | {p.arguments / GB:.3f} | "
            f"{p.outputs / GB:.3f} | {p.aliased / GB:.3f} | {p.temporaries / GB:.2f} | {p.peak / GB:.2f} | "
            f"{fits} | {p.compile_seconds:.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="paper,gpu,cpu_wide", help="names in configs/, or YAML paths")
    parser.add_argument("--remat", default="both", choices=["both", "on", "off"])
    parser.add_argument("--batch-sizes", default="", help="per-program batch sizes (default: each config's)")
    parser.add_argument("--set", action="append", default=[], help="a config override, as train.py's")
    parser.add_argument("--budget-gb", type=float, default=80.0, help="a device's memory, for the 'fits' column")
    parser.add_argument("--json", default="", help="also write the rows here")
    parser.add_argument("--top", type=int, default=0, help="print each program's largest arrays")
    args = parser.parse_args()
    remats = {"both": (False, True), "on": (True,), "off": (False,)}[args.remat]
    batches = [int(b) for b in args.batch_sizes.split(",") if b]
    print(f"# jax {jax.__version__}, {jax.default_backend()} backend, {os.cpu_count()} CPUs, "
          f"load avg {os.getloadavg()[0]:.2f}; GB = 1e9 bytes; one device")
    print()
    print("| config | batch | remat | arguments (GB) | outputs (GB) | aliased (GB) | temporaries (GB) | "
          f"peak (GB) | fits {args.budget_gb:g} GB | compile (s) |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---|---:|")
    plans = []
    for name in args.configs.split(","):
        path = Path(name) if name.endswith((".yaml", ".yml")) else ROOT / "configs" / f"{name}.yaml"
        base = config_lib.load(path, args.set)
        for batch in batches or [base.train.batch_size]:
            for remat in remats:
                # Progress lines are host callbacks: none in a program compiled only to be measured.
                train = dataclasses.replace(base.train, remat=remat, batch_size=batch, progress_updates=0,
                                            instances_per_epoch=max(batch, base.train.instances_per_epoch
                                                                    // batch * batch))
                p = plan(config_lib.validate(dataclasses.replace(base, train=train)), path.stem, args.top)
                plans.append(p)
                print(row(p, args.budget_gb), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps([dataclasses.asdict(p) for p in plans], indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
