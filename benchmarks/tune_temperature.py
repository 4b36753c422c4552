"""The sampling temperature of ``sample:K`` and ``augment:8+sample:K``, chosen on validation maps.

    python benchmarks/tune_temperature.py [--model DIR] [--count 64] [--samples 16] [--temperatures 1,0.7,0.5,0.3]

Validation maps are drawn at each test set's size from seeds the test sets do
not use (``--seed``, default 9001, + m + n), so the choice of
``strategies.SAMPLE_TEMPERATURE`` never sees a test map. Prints the mean cost
of greedy and of ``sample:K`` at each temperature, and the change against greedy.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from armata_jax import generator, inference, pipeline


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=inference.SHIPPED_MODEL)
    ap.add_argument("--count", type=int, default=64)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--temperatures", default="1,0.7,0.5,0.3")
    ap.add_argument("--seed", type=int, default=9001)
    args = ap.parse_args()
    temperatures = [float(t) for t in args.temperatures.split(",")]
    variables, config = inference.load_model(args.model)
    strategy = f"sample:{args.samples}+raw"  # the network's own modes, as when tuned
    print(f"| (m, n) | greedy | " + " | ".join(f"{strategy} T={t:g}" for t in temperatures) + " |")
    print("|---|---:|" + "---:|" * len(temperatures))
    for spec in generator.TEST_SETS.values():
        m, n = spec.num_agents, spec.num_areas
        maps = generator.generate_batch(jax.random.PRNGKey(args.seed + m + n), m, n, args.count)
        greedy = float(np.mean(pipeline.solve("greedy+raw", maps, model=(variables, config)).cost))
        cells = []
        for t in temperatures:
            solved = pipeline.solve(strategy, maps, model=(variables, config), key=jax.random.PRNGKey(1),
                                    temperature=t)
            cost = float(np.mean(solved.cost))
            cells.append(f"{cost:.3f} ({100 * (cost / greedy - 1):+.1f}%)")
        print(f"| ({m}, {n}) | {greedy:.3f} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
