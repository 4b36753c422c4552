"""What the per-decision options cost (``model.free_features``,
``model.step_layers``): greedy decoding and a supervised update, against the
same model without them.

    taskset -c 1 python benchmarks/bench_per_decision.py \
        [--variants plain,free_features,step_layers=1,step_layers=2] [--sizes 8x72,12x150] [--batch 32]

The model is the shipped one's size and options (d = 64, 2 layers, 4 heads,
dynamic features, mode context, layer norm) with each variant's option set;
its parameters are fresh (the cost does not depend on their values). For each
size and variant it prints the greedy decode's milliseconds per map (eval
mode, the whole batch in one call, compilation apart, the fastest of 3 calls)
and the supervised update's maps per second (teacher-forced
``decoding.score`` of the greedy plans and its gradient, as
``supervised.supervised_step`` computes them). Pin it to one core for the
per-core figures the training runs report.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from armata_jax import decoding, generator, inference, timing  # noqa: E402
from armata_jax.nn import init_params  # noqa: E402

VARIANTS = "plain,free_features,step_layers=1,step_layers=2"


def variant_options(variant: str) -> dict:
    """The ModelConfig fields of ``plain``, ``free_features`` or ``step_layers=N``."""
    if variant == "plain":
        return {}
    if variant == "free_features":
        return {"free_features": True}
    name, _, value = variant.partition("=")
    if name != "step_layers" or not value.isdigit():
        raise SystemExit(f"unknown variant {variant!r}: plain, free_features or step_layers=N")
    return {"step_layers": int(value)}


def measure(options: dict, agents: int, areas: int, batch: int) -> tuple[float, float]:
    """``(greedy ms per map, supervised update maps per s)``."""
    _, shipped = inference.load_model(inference.SHIPPED_MODEL)
    config = dataclasses.replace(shipped, norm="layer", **options)
    instances = generator.generate_batch(jax.random.PRNGKey(0), agents, areas, batch)
    variables = init_params(jax.random.PRNGKey(1), config, instances)
    greedy = jax.jit(lambda v, i: decoding.greedy(v, config, i))
    decoded = timing.timed(greedy, variables, instances, repeats=3)

    @jax.jit
    def update(params, i, s):
        loss = lambda p: -jnp.mean(decoding.score({"params": p, "batch_stats": {}}, config, i, s).logp)
        return jax.grad(loss)(params)

    updated = timing.timed(update, variables["params"], instances, decoded.result.solution, repeats=3)
    return 1e3 * decoded.seconds / batch, batch / updated.seconds


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", default=VARIANTS, help="comma-separated: plain, free_features, step_layers=N")
    parser.add_argument("--sizes", default="8x72,12x150", help="AGENTSxAREAS, comma-separated")
    parser.add_argument("--batch", type=int, default=32)
    args = parser.parse_args(argv)
    variants = [(v, variant_options(v)) for v in args.variants.split(",")]
    print("| maps | variant | greedy ms / map | supervised update maps / s |")
    print("|---|---|---:|---:|")
    for size in args.sizes.split(","):
        agents, areas = (int(x) for x in size.split("x"))
        for name, options in variants:
            ms, rate = measure(options, agents, areas, args.batch)
            print(f"| ({agents}, {areas}) | {name} | {ms:.2f} | {rate:.1f} |", flush=True)


if __name__ == "__main__":
    main()
