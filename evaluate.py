"""Evaluate methods on the test sets and write the paper-style table.

    python evaluate.py --sets m5_n40,m8_n72 --methods greedy,augment:8,heuristic:greedy,pyvrp:2 \
        [--count 1280] [--solver-count 64] [--workers 2] [--checkpoint DIR] [--seed 0] [--out results/]

See ``armata_jax.evaluation`` for the method names (the model's: ``armata_jax.strategies``).
"""

from __future__ import annotations

import argparse
import sys

from armata_jax import evaluation, generator


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", default=",".join(generator.TEST_SETS), help="comma-separated test sets")
    parser.add_argument("--methods", default="greedy,heuristic:greedy", help="comma-separated methods")
    parser.add_argument("--count", type=int, default=1280, help="instances per set")
    parser.add_argument("--solver-count", type=int, default=None,
                        help="instances per set for ortools/pyvrp/exact (default --count)")
    parser.add_argument("--workers", type=int, default=1, help="processes for the classical solvers")
    parser.add_argument("--checkpoint", default=None, help="model directory (default: the shipped model)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results", help="output directory")
    args = parser.parse_args(argv)
    try:
        evaluation.evaluate(
            [s for s in args.sets.split(",") if s], [m for m in args.methods.split(",") if m], args.out,
            count=args.count, solver_count=args.solver_count, workers=args.workers,
            checkpoint=args.checkpoint, seed=args.seed,
        )
    except (ValueError, FileNotFoundError) as err:
        print(f"evaluate.py: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
