"""Two saved models side by side on the test sets: mean cost per strategy.

    python tools/compare_models.py OLD NEW [--count 256] [--strategies greedy,greedy+raw,sample:16]

A strategy is any model method of ``armata solve`` (``pipeline.solve``):
``greedy`` gets DP-optimal corners and patterns, ``greedy+raw`` keeps the
network's own, ``+refine`` runs the search; ``--temperature`` is the
sampling strategies' (default ``armata solve``'s).

For every test set (closed tours, as defined) and for each set's maps as open
tours (``return_to_start`` false), the mean cost of each strategy for both
models on the first ``--count`` instances, the change with the half-width of
its 95% interval over the paired maps (1.96 standard errors of the per-map
differences, relative to the old mean), and the split statistic of greedy
(``evaluation.split_statistics``: % of areas on the agent whose home is nearest);
the numbers are ``evaluation.compare_models``'.
"""

from __future__ import annotations

import argparse

import numpy as np

from armata_jax import evaluation, generator, inference, strategies


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--count", type=int, default=256)
    ap.add_argument("--strategies", default="greedy,sample:16")
    ap.add_argument("--sets", default=",".join(generator.TEST_SETS))
    ap.add_argument("--temperature", type=float, default=strategies.SAMPLE_TEMPERATURE,
                    help="the sampling strategies' temperature (default %(default)s, armata solve's)")
    args = ap.parse_args(argv)
    models = [inference.load_model(p) for p in (args.old, args.new)]
    print(f"| set | tours | strategy | {args.old} | {args.new} | change | ± (95%) | near % old | near % new |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|")
    for row in evaluation.compare_models(models, args.sets.split(","), args.count, args.strategies.split(","),
                                         args.temperature):
        old, new = (c.mean() for c in row["costs"])
        diff = row["costs"][1] - row["costs"][0]
        half = 1.96 * diff.std(ddof=1) / np.sqrt(diff.size) if diff.size > 1 else float("nan")
        print(f"| {row['set']} | {row['tours']} | {row['method']} | {old:.3f} | {new:.3f} | "
              f"{100 * (new / old - 1):+.2f}% | {100 * half / old:.2f}% | {row['near'][0]:.1f} | "
              f"{row['near'][1]:.1f} |", flush=True)


if __name__ == "__main__":
    main()
