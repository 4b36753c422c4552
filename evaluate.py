"""Evaluate methods on the test sets or on map files, and write the paper-style table.

    python evaluate.py --sets m5_n40,m8_n72 --methods greedy,augment:8,heuristic:nearest,pyvrp:2 \
        [--count 1280] [--solver-count 64] [--workers 2] [--checkpoint DIR] [--seed 0] [--out results/]
    python evaluate.py --instances maps.npz [--instances one.json ...] --methods greedy,pyvrp:1

Without ``--sets`` or ``--instances``, all five test sets; with only
``--instances``, only the files (an ``.npz`` batch or one JSON map each).

See ``armata_jax.pipeline`` for the method names, ``armata_jax.evaluation`` for the table;
times are core-seconds per map for every method.
"""

from __future__ import annotations

import argparse
import sys

from armata_jax import evaluation, generator


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", default=None,
                        help=f"comma-separated test sets (default: all of {','.join(generator.TEST_SETS)}, "
                        "unless --instances is given)")
    parser.add_argument("--instances", action="append", default=[], metavar="FILE",
                        help="a map file to evaluate on (.npz batch or one JSON map); repeatable")
    parser.add_argument("--methods", default="greedy,heuristic:nearest",
                        help="comma-separated methods (armata_jax.pipeline; armata solve --method takes the same)")
    parser.add_argument("--count", type=int, default=None, help="first COUNT instances of each source (default all)")
    parser.add_argument("--solver-count", type=int, default=None,
                        help="instances per set for ortools/pyvrp/exact (default --count)")
    parser.add_argument("--workers", type=int, default=1, help="processes for the classical solvers")
    parser.add_argument("--checkpoint", default=None, help="model directory (default: the shipped model)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objective", choices=("sum", "makespan"), default=None,
                        help="what every method minimises (default: each source's own); gaps compare its figure")
    parser.add_argument("--out", default="results", help="output directory")
    args = parser.parse_args(argv)
    try:
        sets = args.sets if args.sets is not None else ("" if args.instances else ",".join(generator.TEST_SETS))
        evaluation.evaluate(
            [s for s in sets.split(",") if s], [m for m in args.methods.split(",") if m], args.out,
            instances=args.instances, count=args.count, solver_count=args.solver_count, workers=args.workers,
            checkpoint=args.checkpoint, seed=args.seed, objective=args.objective,
        )
    except (ValueError, OSError) as err:
        print(f"evaluate.py: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
