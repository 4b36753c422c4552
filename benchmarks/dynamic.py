"""Missions with dynamic arrivals: each policy re-plans at every arrival.

Maps: ``(m, n)`` maps of the paper's distribution (``generator``), map ``b``
of a setting from ``fold_in(PRNGKey(seed + 1000 m + n), b)``, so the first
maps are the same whatever ``--count``, and the same maps serve every degree
of dynamism. A share ``d`` of the areas (``round(d n)``, chosen at random) is
unknown at the start; each arrives at a moment drawn uniformly in the first
half of the static plan's makespan, where the static plan is one reference
for every policy, so that all of them meet the same events at the same
moments: the shipped model's greedy plan of the known areas (the ``greedy``
policy's own first plan). The draws come from ``numpy`` seeded by
``(seed, m, n, d, b)``.

A mission, per policy: the policy plans the known areas at moment 0; at each
arrival (one area, one event) the plan being flown is cut by
``replan.split`` and the policy plans the new instance (agents where they
are free, the original homes, the areas not begun plus the arrived one).
Agents fly at unit speed on one clock: an agent that was finishing a scan
when a plan was made starts that plan only once it is free, so each agent's
moment on the plan being flown is the time since the plan was made less its
own delay (``missions.Mission.delays``). The mission's cost is what was flown before
each cut, summed, plus the last plan's cost (PROBLEM.md, Replanning).

Policies are ``pipeline`` methods; the model's and the heuristics' maps are
padded to the setting's ``n`` (one program per setting, compiled before any
timing: ``pipeline.solve(compile_apart=True)``) and run on one host thread.
A policy's time per event is ``pipeline.Solved.seconds``, core-seconds. The
lower bound knows every area from the start: ``--bound`` (PyVRP at 10 s)
on the whole map (one per map, shared by the degrees of dynamism).

    taskset -c 0,1 python benchmarks/dynamic.py --workers 2   # the full run: results/dynamic, docs/dynamic.png

``--objective makespan`` flies the same maps and events with every plan made
and scored under ``"makespan"`` (PROBLEM.md, Objective): the plans carry the
agents' ready times on the mission's clock, the table compares the missions'
makespans, the bound is the bound method's makespan on the whole map, the
model's methods use the shipped model of the objective, and OR-Tools joins the
default policies (results/dynamic_makespan, docs/dynamic_makespan.png).

``--reuse OLD/tasks.jsonl`` takes the records of an earlier run of the same
maps as they are and runs only the tasks it lacks (to re-measure one policy,
drop its records from a copy of the file).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from armata_jax import pipeline, problem  # noqa: E402
from armata_jax.missions import (  # noqa: E402
    FALLBACK, REFERENCE, SEED, Planner, generate_maps, make_scenarios, run_mission,
)

SETTINGS = ((8, 72), (12, 120))
DYNAMISM = (0.25, 0.5)
POLICIES = ("greedy", "augment:8+refine@0.05", "pyvrp:0.1", "pyvrp:1", "heuristic:nearest")
MAKESPAN_POLICIES = POLICIES + ("ortools:0.1", "ortools:1")
# What each objective's table compares: the mission's figure and the bound's.
FIGURE = {"sum": "mission_cost", "makespan": "mission_makespan"}


# ---- the benchmark: tasks in a process pool ----------------------------------------------------------------

_PLANNERS: dict = {}
_MODELS: dict = {}


def _planner(method: str, n: int, m: int, objective: str = "sum") -> Planner:
    """The planner of ``method`` for ``(m, n)`` maps under ``objective`` (the
    model's methods: the shipped model for it), one per process."""
    key = (method, n, m, objective)
    if key not in _PLANNERS:
        kind = pipeline.parse_method(method).kind
        if kind == "model" and objective not in _MODELS:
            from armata_jax import inference

            _MODELS[objective] = inference.load_model(objective=objective)
        _PLANNERS[key] = Planner(method, n, m, _MODELS[objective] if kind == "model" else None)
    return _PLANNERS[key]


def _run_task(task: tuple) -> dict:
    """A mission (``("mission", setting, policy, scenario)``) or a bound
    (``("bound", (m, n), method, map index, map)``), summarised (``wall``: the
    task's seconds, a first compilation included)."""
    began = time.perf_counter()
    if task[0] == "mission":
        _, setting, policy, scenario = task
        mission = run_mission(scenario, _planner(policy, scenario.num_areas, scenario.num_agents,
                                                 scenario.instance.objective))
        record = {"kind": "mission", "setting": setting, "policy": policy, "map": scenario.index,
                  "wall": time.perf_counter() - began,
                  "cost": mission.cost, "executed": mission.executed, "final": mission.final_cost,
                  "first_seconds": mission.seconds[0], "event_seconds": mission.event_seconds.tolist(),
                  "fallbacks": mission.fallbacks}
        if mission.objective != "sum":  # the records of a sum run stay as they were
            record.update(objective=mission.objective, makespan=mission.makespan)
        return record
    _, (m, n), method, index, instance = task
    plan, seconds = _planner(method, n, m, instance.objective)(instance)
    cost, span = (float(x) for x in problem.evaluate(instance, plan))
    record = {"kind": "bound", "m": m, "n": n, "map": index, "method": method, "cost": cost,
              "seconds": seconds,
              "wall": time.perf_counter() - began}
    if instance.objective != "sum":
        record.update(objective=instance.objective, makespan=span)
    return record


def _task_key(task: tuple) -> tuple:
    if task[0] == "mission":
        return "mission", task[1], task[2], task[3].index, task[3].instance.objective
    return "bound", f"m{task[1][0]}_n{task[1][1]}", task[2], task[3], task[4].objective


def _record_key(record: dict) -> tuple:
    objective = record.get("objective", "sum")
    if record["kind"] == "mission":
        return "mission", record["setting"], record["policy"], record["map"], objective
    return "bound", f"m{record['m']}_n{record['n']}", record.get("method"), record["map"], objective


def _reused(path: Path, tasks: list) -> list[dict]:
    """The records of ``path`` (a ``tasks.jsonl``) that are among ``tasks``."""
    wanted = {_task_key(t) for t in tasks}
    records = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in records if _record_key(r) in wanted]


def _pinned(numbers: Any) -> None:
    """A worker on one core of the parent's set (its number from the queue
    ``numbers``), so that no two workers share a core."""
    import os

    cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cores[numbers.get() % len(cores)]})


def run_tasks(tasks: list, workers: int) -> Iterable[dict]:
    """The tasks' summaries, as they finish: in this process, or in ``workers`` processes."""
    if workers == 1:
        for task in tasks:
            yield _run_task(task)
        return
    import multiprocessing as mp

    context = mp.get_context("spawn")
    numbers = context.Manager().Queue()
    for i in range(workers):
        numbers.put(i)
    with ProcessPoolExecutor(workers, mp_context=context, initializer=_pinned, initargs=(numbers,)) as pool:
        # The longest first, so that the pool's last tasks are short.
        order = sorted(range(len(tasks)), key=lambda i: -_task_weight(tasks[i]))
        yield from pool.map(_run_task, [tasks[i] for i in order])


def _task_weight(task: tuple) -> float:
    method = pipeline.parse_method(task[2])
    events = len(task[3].times) + 1 if task[0] == "mission" else 1
    return events * (method.seconds if method.kind == "solver" else 0.05)


def setting_name(m: int, n: int, dynamism: float) -> str:
    return f"m{m}_n{n}_d{int(round(100 * dynamism))}"


def summarise(records: list[dict], bounds: dict, policies: Sequence[str], settings: Sequence[str],
              objective: str = "sum") -> list[dict]:
    """Per setting and policy (in these orders): the mean mission cost (and
    under ``"makespan"`` the mean mission makespan), the mean gap of the
    objective's figure to the bound's (per map, %), the mean and worst time
    per event. ``bounds``: the bound's figure under ``objective`` per map."""
    rows = []
    for setting in settings:
        for policy in policies:
            mine = sorted((r for r in records if r["setting"] == setting and r["policy"] == policy),
                          key=lambda r: r["map"])
            if not mine:
                continue
            cost = np.array([r["cost"] for r in mine])
            figure = cost if objective == "sum" else np.array([r["makespan"] for r in mine])
            bound = np.array([bounds[(setting.rsplit("_d", 1)[0], r["map"])] for r in mine])
            times = np.concatenate([r["event_seconds"] for r in mine])
            row = {"setting": setting, "policy": policy, "maps": len(mine), "events": int(times.size)}
            if objective != "sum":
                row["mission_makespan"] = float(figure.mean())
            row.update({"mission_cost": float(cost.mean()), "bound": float(bound.mean()),
                        "gap_pct": float(np.mean(100.0 * (figure / bound - 1.0))),
                        "mean_event_s": float(times.mean()), "worst_event_s": float(times.max()),
                        "fallbacks": int(sum(r["fallbacks"] for r in mine))})
            rows.append(row)
    return rows


def markdown(rows: list[dict], bound_method: str, objective: str = "sum") -> str:
    what = FIGURE[objective].replace("_", " ")
    lines = [f"| setting | policy | maps | {what} | gap to {bound_method} on the whole map | "
             f"mean s / event | worst s / event | {FALLBACK} fallbacks |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['setting']} | {r['policy']} | {r['maps']} | {r[FIGURE[objective]]:.3f} | "
                     f"{r['gap_pct']:.2f}% | {r['mean_event_s']:.4f} | {r['worst_event_s']:.4f} | "
                     f"{r['fallbacks']} |")
    return "\n".join(lines)


def verdicts(rows: list[dict], model: str = "augment:8+refine@0.05", objective: str = "sum") -> list[str]:
    """The issue's test per setting, on the objective's figure: the model within
    1% of PyVRP 1 s at a twentieth of its time per event, and below PyVRP 0.1 s."""
    key = FIGURE[objective]
    out = []
    for setting in dict.fromkeys(r["setting"] for r in rows):
        by = {r["policy"]: r for r in rows if r["setting"] == setting}
        if not {model, "pyvrp:1", "pyvrp:0.1"} <= set(by):
            continue
        me, one, tenth = by[model], by["pyvrp:1"], by["pyvrp:0.1"]
        over = 100.0 * (me[key] / one[key] - 1.0)
        speed = one["mean_event_s"] / me["mean_event_s"]
        below = me[key] < tenth[key]
        ok = over <= 1.0 and speed >= 20.0 and below
        out.append(f"{setting}: {model} is {over:+.2f}% against pyvrp:1 at 1/{speed:.1f} of its time per event, "
                   f"{'below' if below else 'not below'} pyvrp:0.1 ({me[key]:.3f} vs "
                   f"{tenth[key]:.3f}): {'met' if ok else 'NOT met'}")
    return out


def plot(rows: list[dict], path: Path, objective: str = "sum") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    markers = dict(zip(dict.fromkeys(r["policy"] for r in rows), "osD^vx*"))
    for setting in dict.fromkeys(r["setting"] for r in rows):
        mine = sorted((r for r in rows if r["setting"] == setting), key=lambda r: r["mean_event_s"])
        line, = ax.plot([r["mean_event_s"] for r in mine], [r["gap_pct"] for r in mine], "-", alpha=0.4)
        for r in mine:
            ax.plot(r["mean_event_s"], r["gap_pct"], markers[r["policy"]], color=line.get_color())
        ax.plot([], [], "-", color=line.get_color(), label=setting)
    for policy, marker in markers.items():
        ax.plot([], [], marker, color="gray", label=policy)
    ax.set_xscale("log")
    ax.set_xlabel("mean time per event (core-seconds, log)")
    what = FIGURE[objective].replace("_", " ")
    ax.set_ylabel(f"{what} over the bound (%)")
    ax.set_title(f"Re-planning at every arrival: {what} vs time per event")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _settings(text: str) -> list[tuple[int, int]]:
    out = []
    for part in text.split(","):
        m, _, n = part.strip().partition("x")
        if not (m.isdigit() and n.isdigit() and int(m) >= 1 and int(n) >= 2):
            raise argparse.ArgumentTypeError(f"a setting is MxN, e.g. 8x72; got {part!r}")
        out.append((int(m), int(n)))
    return out


def _fractions(text: str) -> list[float]:
    try:
        out = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"degrees of dynamism are numbers in (0, 1), got {text!r}") from None
    if not all(0.0 < d < 1.0 for d in out):
        raise argparse.ArgumentTypeError(f"degrees of dynamism are numbers in (0, 1), got {text!r}")
    return out


def _methods(text: str) -> list[str]:
    out = [x.strip() for x in text.split(",") if x.strip()]
    for method in out:
        try:
            pipeline.parse_method(method)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    return out


def _positive_int(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"need a positive integer, got {text!r}")
    return int(text)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--settings", type=_settings, default=list(SETTINGS), help="MxN,... (default 8x72,12x120)")
    parser.add_argument("--dynamism", type=_fractions, default=list(DYNAMISM), help="default 0.25,0.5")
    parser.add_argument("--count", type=_positive_int, default=32, help="maps per setting (default 32)")
    parser.add_argument("--policies", type=_methods, default=None,
                        help="pipeline methods (default: POLICIES, under makespan MAKESPAN_POLICIES)")
    parser.add_argument("--bound", type=_methods, default=["pyvrp:10"], help="the lower bound's method")
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--workers", type=_positive_int, default=1,
                        help="processes, one core each, over missions and bounds (default 1)")
    parser.add_argument("--reuse", type=Path, default=None,
                        help="a tasks.jsonl of an earlier run of the same maps: its tasks are not run again")
    parser.add_argument("--objective", choices=tuple(FIGURE), default="sum",
                        help="what every plan minimises and the table compares (default sum)")
    parser.add_argument("--out", type=Path, default=None,
                        help="default results/dynamic, under makespan results/dynamic_makespan")
    parser.add_argument("--figure", type=Path, default=None,
                        help="default docs/dynamic.png, under makespan docs/dynamic_makespan.png")
    args = parser.parse_args(argv)
    if len(args.bound) != 1:
        parser.error("--bound takes one method")
    bound_method = args.bound[0]
    suffix = "" if args.objective == "sum" else f"_{args.objective}"
    if args.policies is None:
        args.policies = list(POLICIES if args.objective == "sum" else MAKESPAN_POLICIES)
    if args.out is None:
        args.out = ROOT / "results" / f"dynamic{suffix}"
    if args.figure is None:
        args.figure = ROOT / "docs" / f"dynamic{suffix}.png"

    began = time.perf_counter()
    tasks, scenarios = [], {}
    for m, n in args.settings:
        maps = generate_maps(m, n, args.count, args.seed, args.objective)
        tasks += [("bound", (m, n), bound_method, b, instance) for b, instance in enumerate(maps)]
        for d in args.dynamism:
            name = setting_name(m, n, d)
            scenarios[name] = make_scenarios(maps, d, args.seed, _planner(REFERENCE, n, m))
            tasks += [("mission", name, policy, s) for policy in args.policies for s in scenarios[name]]
    print(f"{len(tasks)} tasks ({sum(len(s.times) for v in scenarios.values() for s in v)} events per policy), "
          f"{args.workers} worker(s); scenarios made in {time.perf_counter() - began:.1f} s", flush=True)

    reused = _reused(args.reuse, tasks) if args.reuse else []
    if reused:
        done_keys = {_record_key(r) for r in reused}
        tasks = [t for t in tasks if _task_key(t) not in done_keys]
        print(f"{len(reused)} tasks reused from {args.reuse}, {len(tasks)} to run", flush=True)
    records, bounds = [], {}
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "tasks.jsonl", "w") as log:  # each task as it ends, should the run stop early
        for done, record in enumerate(itertools.chain(reused, run_tasks(tasks, args.workers)), 1):
            log.write(json.dumps(record) + "\n")
            log.flush()
            if record["kind"] == "bound":
                bounds[(f"m{record['m']}_n{record['n']}", record["map"])] = \
                    record["cost"] if args.objective == "sum" else record["makespan"]
            else:
                records.append(record)
            if done % 10 == 0 or done == len(tasks):
                print(f"  {done}/{len(tasks)} tasks, {time.perf_counter() - began:.0f} s", flush=True)

    rows = summarise(records, bounds, args.policies, list(scenarios), args.objective)
    meta = {"count": args.count, "seed": args.seed, "bound": bound_method, "reference": REFERENCE,
            "settings": [list(s) for s in args.settings], "dynamism": args.dynamism, "policies": args.policies,
            "wall_seconds": time.perf_counter() - began,
            "scenarios": {k: [{"map": s.index, "known": s.known.tolist(), "arrivals": s.arrivals.tolist(),
                               "times": s.times.tolist(), "reference_makespan": s.reference_makespan}
                              for s in v] for k, v in scenarios.items()}}
    if args.objective != "sum":
        meta["objective"] = args.objective
    (args.out / "missions.json").write_text(json.dumps(
        {"meta": meta, "bounds": [{"setting": k[0], "map": k[1], "cost" if args.objective == "sum" else "makespan": c}
                                  for k, c in sorted(bounds.items())],
         "missions": sorted(records, key=lambda r: (r["setting"], r["policy"], r["map"]))}, indent=1))
    with open(args.out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    table = markdown(rows, bound_method, args.objective)
    lines = verdicts(rows, objective=args.objective)
    (args.out / "table.md").write_text(table + "\n\n" + "\n".join(lines) + "\n")
    plot(rows, args.figure, args.objective)
    print(table)
    print("\n".join(lines))
    print(f"wrote {args.out}/missions.json, summary.csv, table.md and {args.figure} "
          f"in {time.perf_counter() - began:.0f} s")


if __name__ == "__main__":
    main()
