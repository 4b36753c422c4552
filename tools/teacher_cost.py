"""What a label store's teacher costs and gains: core-seconds per map against label cost, per teacher.

Solves the maps of a store's shards (``labels.shard_maps`` of the config's
``data`` and ``labels`` sections: the maps a store of that recipe holds)
with each teacher, on this one host thread, and prints per teacher the
core-seconds per map (compilation apart, ``pipeline.Solved.seconds``), the
mean label cost, its mean gap per map to the cheapest teacher's label of
the same map (with a 95% interval), and the core-hours 100,000 maps would
take. Teachers of a fixed amount of work (``+refine:R/K``) give the same
labels however busy the machine is; their times do not, so run it pinned
on a quiet core::

    taskset -c 1 python tools/teacher_cost.py --config configs/supervised.yaml \\
        --teachers augment:8+refine@0.05,augment:8+refine:10,augment:8+refine:10/4,augment:8+refine:10/16,pyvrp:2 \
        --reference pyvrp:2

Shards of one program shape share compilations; ``--shards`` picks the
shards (default: six of sizes across the distribution).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from armata_jax import problem  # noqa: E402
from armata_jax.train import config as config_lib, labels  # noqa: E402

DEFAULT_SHARDS = (8, 41, 59, 3, 2, 22)  # (4, 20), (4, 52), (6, 54), (5, 90), (6, 114), (7, 140) under seed 0
DEFAULT_TEACHERS = ("augment:8+refine:10", "augment:8+refine:10/2", "augment:8+refine:10/4", "augment:8+refine:10/16")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(ROOT / "configs" / "supervised.yaml"))
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")
    parser.add_argument("--teachers", default=",".join(DEFAULT_TEACHERS), help="pipeline methods, comma-separated")
    parser.add_argument("--shards", default=",".join(map(str, DEFAULT_SHARDS)), help="shard indices")
    parser.add_argument("--reference", default="", help="the teacher whose labels the gaps are to (default: the cheapest)")
    parser.add_argument("--out", type=Path, default=None, help="write the rows as JSON here")
    args = parser.parse_args(argv)
    config = config_lib.load(args.config, args.set)
    try:
        teachers = [labels.Teacher(t.strip(), config.labels.teacher_model) for t in args.teachers.split(",")]
        shards = [int(s) for s in args.shards.split(",")]
    except (labels.StoreError, ValueError) as err:
        parser.error(str(err))
    if args.reference and args.reference not in [t.method for t in teachers]:
        parser.error(f"--reference {args.reference!r} is not one of --teachers")

    costs = {t.method: [] for t in teachers}
    seconds = {t.method: [] for t in teachers}
    began = time.perf_counter()
    for index in shards:
        maps = labels.shard_maps(config.data, config.labels, index)
        key = jax.random.fold_in(labels.shard_key(config.labels.seed, index), 3)
        m, n = maps.agents.shape[1], maps.centers.shape[1]
        line = []
        for teacher in teachers:
            solved = teacher.solved(maps, config.data, config.labels, key)
            cost = np.asarray(jax.vmap(problem.evaluate)(maps, solved.solution)[0], np.float64)  # (cost, makespan)
            costs[teacher.method].append(cost)
            seconds[teacher.method].append(np.asarray(solved.seconds, np.float64))
            line.append(f"{teacher.method} {cost.mean():.4f} in {np.mean(solved.seconds):.3f} s/map")
        print(f"shard {index} ({m}, {n}), {maps.agents.shape[0]} maps: " + "; ".join(line), flush=True)

    if args.reference:
        best, against = np.concatenate(costs[args.reference]), args.reference
    else:
        best, against = np.min([np.concatenate(c) for c in costs.values()], axis=0), "the cheapest label"
    rows = []
    print(f"\n| teacher | s / map | mean cost | gap to {against} | core-h per 100k maps |\n"
          f"|---|---:|---:|---:|---:|")
    for method in costs:
        cost, secs = np.concatenate(costs[method]), np.concatenate(seconds[method])
        gap = 100.0 * (cost / best - 1.0)
        half = 1.96 * gap.std(ddof=1) / np.sqrt(gap.size)
        row = {"teacher": method, "seconds_per_map": float(secs.mean()), "mean_cost": float(cost.mean()),
               "gap_pct": float(gap.mean()), "gap_half_pct": float(half), "maps": int(cost.size),
               "core_hours_per_100k": float(secs.mean() * 1e5 / 3600)}
        rows.append(row)
        print(f"| {method} | {row['seconds_per_map']:.3f} | {row['mean_cost']:.4f} | "
              f"{row['gap_pct']:+.2f}% ± {half:.2f}% | {row['core_hours_per_100k']:.2f} |")
    print(f"\n{len(shards)} shards in {time.perf_counter() - began:.0f} s (compilations included)")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"shards": shards, "reference": against, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
