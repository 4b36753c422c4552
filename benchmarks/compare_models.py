"""Two saved models side by side on the test sets: mean cost per strategy.

    python benchmarks/compare_models.py OLD NEW [--count 256] [--strategies greedy,greedy+raw,sample:16]

A strategy is any model method of ``armata solve`` (``pipeline.solve``):
``greedy`` gets DP-optimal corners and patterns, ``greedy+raw`` keeps the
network's own, ``+refine`` runs the search; ``--temperature`` is the
sampling strategies' (default ``armata solve``'s).

For every test set (closed tours, as defined) and for each set's maps as open
tours (``return_to_start`` false), the mean cost of each strategy for both
models on the first ``--count`` instances, the change with the half-width of
its 95% interval over the paired maps (1.96 standard errors of the per-map
differences, relative to the old mean), and the split statistic of greedy
(``evaluation.split_statistics``: % of areas on the agent whose home is nearest).
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from armata_jax import evaluation, generator, inference, pipeline, strategies


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--count", type=int, default=256)
    ap.add_argument("--strategies", default="greedy,sample:16")
    ap.add_argument("--sets", default=",".join(generator.TEST_SETS))
    ap.add_argument("--temperature", type=float, default=strategies.SAMPLE_TEMPERATURE,
                    help="the sampling strategies' temperature (default %(default)s, armata solve's)")
    args = ap.parse_args()
    models = [inference.load_model(p) for p in (args.old, args.new)]
    print(f"| set | tours | strategy | {args.old} | {args.new} | change | ± (95%) | near % old | near % new |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|")
    for name in args.sets.split(","):
        base = generator.make_test_set(name, args.count)
        for closed in (True, False):
            maps = base.replace(return_to_start=jax.numpy.full_like(base.return_to_start, closed))
            for strategy in args.strategies.split(","):
                costs, near = [], []
                for variables, cfg in models:
                    solved = pipeline.solve(strategy, maps, model=(variables, cfg), key=jax.random.PRNGKey(0),
                                            temperature=args.temperature)
                    sol, cost = solved.solution, solved.cost
                    share, _ = jax.vmap(evaluation.split_statistics)(maps, sol)
                    costs.append(np.asarray(cost, np.float64))
                    near.append(100 * float(np.mean(share)))
                old, new = (c.mean() for c in costs)
                diff = costs[1] - costs[0]
                half = 1.96 * diff.std(ddof=1) / np.sqrt(diff.size) if diff.size > 1 else float("nan")
                print(f"| {name} | {'closed' if closed else 'open'} | {strategy} | {old:.3f} | {new:.3f} | "
                      f"{100 * (new / old - 1):+.2f}% | {100 * half / old:.2f}% | {near[0]:.1f} | {near[1]:.1f} |",
                      flush=True)


if __name__ == "__main__":
    main()
