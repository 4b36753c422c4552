"""One part of the prepared accelerator check (``benchmarks/gpu_check.sh`` runs them all).

    python benchmarks/gpu_check.py PART [--tiny] [--epoch-instances N]

PART is one of:

- ``devices``: the JAX version, backend and devices;
- ``train``: training solutions/s of the paper-size model (``configs/paper.yaml``,
  every batch of one size) with and without the agents encoder, at (5, 40)
  and (8, 72) (``bench_train.measure``);
- ``epoch``: one epoch of ``configs/gpu.yaml`` at ``--epoch-instances`` maps
  (all its size buckets), its compile time, time and the device's peak memory
  (``memory_stats()``; none on CPU), and the time the paper's schedule, 100
  epochs of 128,000 maps, would take at that rate (training alone: no
  validation, baseline tests or checkpoints);
- ``greedy``: greedy decoding, ms per map, of the paper's model and of
  gpu.yaml's, on the m8_n72 test set, at batch 1 and 1280.

``--tiny``: the same code paths with a small model, small maps and batches,
one training size, 2 size buckets and gpu.yaml's model alone, so that the
check runs on a CPU in a minute or two (the suite runs it so); its figures
mean nothing.

Not yet run on a GPU: no accelerator has been lent to this project.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_train  # noqa: E402
from _common import matmul_gflops, timed  # noqa: E402

from armata_jax import generator, solver, strategies  # noqa: E402
from armata_jax.nn import ModelConfig, init_params  # noqa: E402
from armata_jax.train import algorithms, config as config_lib, loop  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAPER_SCHEDULE = (100, 128_000)  # epochs, maps per epoch
TINY_MODEL = {"d": 16, "layers": 1, "heads": 2, "d_corner": 16, "d_pattern": 16, "k": 4}
TINY_SIZES = ((3, 6),)
SIZES = ((5, 40), (8, 72))


def shrink(cfg: config_lib.Config, tiny: bool, sizes: bool = True, **train) -> config_lib.Config:
    """``cfg`` with ``train`` fields replaced; with ``tiny``, also its model
    made small, its batch 4 and, with ``sizes``, its maps (3..4, 6..16)."""
    if tiny:
        samples = min(cfg.reinforce.num_samples, 8)
        cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, **TINY_MODEL),
                                  reinforce=dataclasses.replace(cfg.reinforce, num_samples=samples))
        if sizes:
            cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, min_agents=3, max_agents=4, min_areas=6,
                                                                    max_areas=16))
        train = {"batch_size": 4, **train}
    return config_lib.validate(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, **train)))


def devices() -> None:
    print(f"jax {jax.__version__}, backend {jax.default_backend()}, {jax.process_count()} process(es)")
    for d in jax.devices():
        print(f"  {d.id}: {d.device_kind} ({d.platform})")


def train(tiny: bool, batches: int = 2) -> None:
    peak = matmul_gflops(512 if tiny else 4096)
    print(f"float32 matmul: {peak:.1f} GFLOP/s")
    print("| setup | compile (s) | instances / s | solutions / s | GFLOP / instance | GFLOP/s | % of matmul |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for m, n in TINY_SIZES if tiny else SIZES:
        base = bench_train.paper(m, n, batches)
        if tiny:
            base = shrink(base, True, sizes=False, instances_per_epoch=4 * batches)
        for encoder in (True, False):
            cfg = dataclasses.replace(base, model=dataclasses.replace(base.model, agents_encoder=encoder))
            label = f"paper model, agents encoder {'on' if encoder else 'off'}, ({m}, {n})"
            bench_train.measure(cfg, label, peak, m, n)


def peak_memory() -> str:
    stats = jax.local_devices()[0].memory_stats()
    if not stats or "peak_bytes_in_use" not in stats:
        return f"not reported on {jax.default_backend()}"
    return f"{stats['peak_bytes_in_use'] / 1e9:.2f} GB (of {stats.get('bytes_limit', 0) / 1e9:.1f} GB)"


def epoch(tiny: bool, instances: int) -> None:
    base = config_lib.load(ROOT / "configs" / "gpu.yaml")
    if tiny:  # fewer programs to compile; the bucketed epoch is the same code
        base = dataclasses.replace(base, data=dataclasses.replace(base.data, size_buckets=2))
    per_round = (4 if tiny else base.train.batch_size) * base.data.size_buckets
    instances = max(per_round, instances // per_round * per_round)
    cfg = shrink(base, tiny, instances_per_epoch=instances, progress_updates=0)
    ts = loop.init_train_state(cfg, algorithms.make_optimizer(cfg))
    run = timed(loop.make_train_epoch(cfg, loop.make_mesh()), ts)
    assert bool(run.result[2]), "the epoch's loss or gradient was not finite"
    rate = instances / run.seconds
    epochs, per_epoch = PAPER_SCHEDULE
    print(f"configs/gpu.yaml{' (tiny)' if tiny else ''}, one epoch of {instances} maps "
          f"(batch {cfg.train.batch_size}, {cfg.data.size_buckets} size buckets) on {jax.device_count()} device(s): "
          f"compile {run.compile_seconds:.1f} s, run {run.seconds:.2f} s, {rate:.1f} maps/s")
    print(f"peak device memory: {peak_memory()}")
    print(f"the paper's schedule ({epochs} epochs x {per_epoch} maps) at this rate: "
          f"{epochs * per_epoch / rate / 3600:.2f} h of training steps (no validation, baseline tests or checkpoints)")


def greedy(tiny: bool) -> None:
    batches = (1, 4) if tiny else (1, 1280)
    gpu = config_lib.load(ROOT / "configs" / "gpu.yaml").model
    models = {"configs/gpu.yaml model": gpu} if tiny else {"paper model": ModelConfig(), "configs/gpu.yaml model": gpu}
    instances = generator.make_test_set("m4_n24" if tiny else "m8_n72", max(batches))
    print("| model | batch | compile (s) | ms / map |")
    print("|---|---:|---:|---:|")
    for name, config in models.items():
        config = dataclasses.replace(config, **TINY_MODEL) if tiny else config
        variables = init_params(jax.random.PRNGKey(0), config, jax.tree.map(lambda x: x[0], instances))
        decode = solver.make_solver(config, strategies.Greedy())  # the decoding alone (the network's modes)
        for batch in batches:
            part = jax.tree.map(lambda x: x[:batch], instances)
            run = timed(decode, variables, part, jax.random.PRNGKey(0), 1.0, repeats=3 if batch < 100 else 1,
                        warmup=1)
            print(f"| {name} | {batch} | {run.compile_seconds:.1f} | {1e3 * run.seconds / batch:.3f} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("part", choices=["devices", "train", "epoch", "greedy"])
    parser.add_argument("--tiny", action="store_true", help="a small model and maps: a CPU check of the code paths")
    parser.add_argument("--epoch-instances", type=int, default=4096, help="maps in the measured gpu.yaml epoch")
    args = parser.parse_args()
    print(f"## {args.part}{' (tiny)' if args.tiny else ''}; load avg {os.getloadavg()[0]:.2f}", flush=True)
    if args.part == "devices":
        devices()
    elif args.part == "train":
        train(args.tiny)
    elif args.part == "epoch":
        epoch(args.tiny, 8 if args.tiny else args.epoch_instances)
    else:
        greedy(args.tiny)


if __name__ == "__main__":
    main()
