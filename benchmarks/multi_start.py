"""Which starting points pay: multi-start greedy against augmentation and sampling.

    python benchmarks/multi_start.py [--checkpoint DIR] [--count 32] [--sets m5_n40,m8_n72,m12_n120]
        [--strategies augment:8,starts:8,...] [--front results/front]

For each set and strategy: the mean gap (%) to the best solution any method of
``evaluate.py``'s front run found (``--front``: its ``<set>__*.npz`` files, on
the same first ``--count`` maps), the mean cost against its PyVRP 2 s
solutions, and milliseconds per map (the batch of ``--count`` solved at once,
after a first, compiling call; depends on the machine: compare within one run).
``+refine`` refines each strategy's best candidate only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_known, timed  # noqa: E402

from armata_jax import generator, inference, pipeline  # noqa: E402

DEFAULT = ("augment:8,starts:8,starts:16,sample:16,"
           "augment:8+refine,starts:8+refine,starts:16+refine,sample:16+refine")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=str(inference.SHIPPED_MODEL))
    parser.add_argument("--count", type=int, default=32)
    parser.add_argument("--sets", default="m5_n40,m8_n72,m12_n120")
    parser.add_argument("--strategies", default=DEFAULT)
    parser.add_argument("--front", default="results/front")
    args = parser.parse_args()
    variables, config = inference.load_model(args.checkpoint)
    print(f"# {args.checkpoint}, first {args.count} maps per set")
    print("| set | strategy | gap to best known % | above PyVRP 2 s % | ms per map |")
    print("|---|---|---:|---:|---:|")
    for name in args.sets.split(","):
        instances = generator.make_test_set(name, args.count)
        best, pyvrp = best_known(args.front, name, instances)
        for strategy in args.strategies.split(","):
            run = timed(lambda: pipeline.solve(strategy, instances, model=(variables, config)))
            cost, ms = np.asarray(run.result.cost), 1000 * run.seconds / args.count
            print(f"| {name} | {strategy} | {100 * np.mean(cost / best - 1):.2f} | "
                  f"{100 * (cost.mean() / pyvrp.mean() - 1):.2f} | {ms:.1f} |", flush=True)


if __name__ == "__main__":
    main()
