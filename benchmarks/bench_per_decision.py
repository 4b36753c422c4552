"""What the step encoder (``model.step_layers``) costs: greedy decoding and a
supervised update, against the same model without it.

    taskset -c 1 python benchmarks/bench_step_encoder.py [--layers 0,1,2] [--sizes 8x72,12x150] [--batch 32]

The model is the shipped one's size and options (d = 64, 2 layers, 4 heads,
dynamic features, mode context) with ``step_layers`` set; its parameters are
fresh (the cost does not depend on their values). For each size and layer
count it prints the greedy decode's milliseconds per map (eval mode, the whole
batch in one call, compilation apart) and the supervised update's maps per
second (teacher-forced ``decoding.score`` of the greedy plans and its
gradient, as ``supervised.supervised_step`` computes them). Pin it to one core
for the per-core figures the training runs report.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from armata_jax import decoding, generator, inference  # noqa: E402
from armata_jax.nn import init_params  # noqa: E402


def best_seconds(fn, *args, repeats: int = 3) -> float:
    """Least wall time of ``repeats`` calls after a first (compiling) one."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return min(times)


def measure(layers: int, agents: int, areas: int, batch: int) -> tuple[float, float]:
    """``(greedy ms per map, supervised update maps per s)``."""
    _, shipped = inference.load_model(inference.SHIPPED_MODEL)
    config = dataclasses.replace(shipped, norm="layer", step_layers=layers)
    instances = generator.generate_batch(jax.random.PRNGKey(0), agents, areas, batch)
    variables = init_params(jax.random.PRNGKey(1), config, instances)
    greedy = jax.jit(lambda v, i: decoding.greedy(v, config, i))
    plans = greedy(variables, instances).solution

    @jax.jit
    def update(params, i, s):
        loss = lambda p: -jnp.mean(decoding.score({"params": p, "batch_stats": {}}, config, i, s).logp)
        return jax.grad(loss)(params)

    decode_s = best_seconds(greedy, variables, instances)
    update_s = best_seconds(update, variables["params"], instances, plans)
    return 1e3 * decode_s / batch, batch / update_s


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layers", default="0,1,2", help="step_layers values, comma-separated")
    parser.add_argument("--sizes", default="8x72,12x150", help="AGENTSxAREAS, comma-separated")
    parser.add_argument("--batch", type=int, default=32)
    args = parser.parse_args(argv)
    print("| maps | step_layers | greedy ms / map | supervised update maps / s |")
    print("|---|---:|---:|---:|")
    for size in args.sizes.split(","):
        agents, areas = (int(x) for x in size.split("x"))
        for layers in (int(x) for x in args.layers.split(",")):
            ms, rate = measure(layers, agents, areas, args.batch)
            print(f"| ({agents}, {areas}) | {layers} | {ms:.2f} | {rate:.1f} |", flush=True)


if __name__ == "__main__":
    main()
