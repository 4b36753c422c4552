"""The README's "Minimising mission time" table: methods under the makespan
objective on the first maps of test sets, and the makespans of total-length
plans beside them.

One set per process, each pinned to a core of its own, then the table::

    taskset -c 0 python benchmarks/makespan_table.py --set m5_n40 &
    taskset -c 1 python benchmarks/makespan_table.py --set m8_n72; wait
    python benchmarks/makespan_table.py --table

A set's run is two ``evaluation.evaluate`` calls on the same maps: the
methods under ``"makespan"`` (``MAKESPAN_METHODS``, the model's with the
shipped makespan model) and under ``"sum"`` (``SUM_METHODS``, the shipped sum
model). ``--table`` reads their solution files and gives, per method, the mean
gap of its makespans to the best makespan any makespan-side method found on
the map, the mean makespan and the core-seconds per map; the sum side's rows
are measured against the same best.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MAKESPAN_METHODS = ("greedy", "augment:8+refine@0.05", "augment:8+refine@0.5", "ortools:1", "ortools:10",
                    "pyvrp:1", "pyvrp:10")
SUM_METHODS = ("greedy", "augment:8+refine@0.5", "pyvrp:10")
OUT = ROOT / "results" / "makespan"


def run_set(name: str, count: int) -> None:
    from armata_jax import evaluation

    for objective, methods in (("makespan", MAKESPAN_METHODS), ("sum", SUM_METHODS)):
        evaluation.evaluate([name], list(methods), OUT / name / objective, count=count, solver_count=count,
                            objective=objective, log=lambda line: print(line, flush=True))


def _column(path: Path, key: str) -> np.ndarray:
    with np.load(path) as f:
        return np.asarray(f[key], np.float64)


def table(sets: list[str]) -> str:
    from armata_jax import pipeline

    rows: dict[tuple[str, str], dict[str, tuple[float, float, float]]] = {}
    for name in sets:
        side = {obj: {m: OUT / name / obj / f"{name}__{pipeline.parse_method(m).file_stem}.npz" for m in ms}
                for obj, ms in (("makespan", MAKESPAN_METHODS), ("sum", SUM_METHODS))}
        best = np.min(np.stack([_column(p, "makespan") for p in side["makespan"].values()]), axis=0)
        for obj, files in side.items():
            for method, path in files.items():
                span, seconds = _column(path, "makespan"), _column(path, "seconds")
                gap = 100.0 * float(np.mean(span / best - 1.0))
                rows.setdefault((obj, method), {})[name] = (gap, float(span.mean()), float(seconds.mean()))
    head = "| method | objective | " + " | ".join(f"{s} makespan gap % | mean makespan | core-s" for s in sets) + " |"
    lines = [head, "|---|---|" + "---:|" * (3 * len(sets))]
    for (obj, method), cells in rows.items():
        values = " | ".join(f"{cells[s][0]:.2f} | {cells[s][1]:.3f} | {cells[s][2]:.3g}" for s in sets)
        lines.append(f"| {method} | {obj} | {values} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--set", default=None, help="run one test set (e.g. m5_n40)")
    parser.add_argument("--count", type=int, default=32, help="first COUNT maps of the set (default 32)")
    parser.add_argument("--table", action="store_true", help="write the table from the sets run")
    parser.add_argument("--sets", default="m5_n40,m8_n72", help="the sets of --table")
    args = parser.parse_args(argv)
    if args.set:
        run_set(args.set, args.count)
    if args.table:
        text = table(args.sets.split(","))
        (OUT / "table.md").write_text(text)
        (OUT / "table.json").write_text(json.dumps({"sets": args.sets.split(","), "count": args.count}) + "\n")
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
