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
own delay (``Mission.delays``). The mission's cost is what was flown before
each cut, summed, plus the last plan's cost (PROBLEM.md, Replanning).

Policies are ``pipeline`` methods; the model's and the heuristics' maps are
padded to the setting's ``n`` (one program per setting, compiled before any
timing: ``pipeline.solve(compile_apart=True)``) and run on one host thread.
A policy's time per event is ``pipeline.Solved.seconds``, core-seconds. The
lower bound knows every area from the start: ``--bound`` (PyVRP at 10 s)
on the whole map (one per map, shared by the degrees of dynamism).

    taskset -c 0,1 python benchmarks/dynamic.py --workers 2   # the full run: results/dynamic, docs/dynamic.png

``--reuse OLD/tasks.jsonl`` takes the records of an earlier run of the same
maps as they are and runs only the tasks it lacks (to re-measure one policy,
drop its records from a copy of the file).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Iterable, Sequence

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from armata_jax import generator, io, pipeline, problem, replan  # noqa: E402
from armata_jax.problem import Instance, Solution  # noqa: E402
from armata_jax.train import labels  # noqa: E402

SETTINGS = ((8, 72), (12, 120))
DYNAMISM = (0.25, 0.5)
POLICIES = ("greedy", "augment:8+refine@0.05", "pyvrp:0.1", "pyvrp:1", "heuristic:nearest")
REFERENCE = "greedy"  # the static plan whose makespan the arrivals are drawn in
SEED = 25_000


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One dynamic map.

    Attributes:
      instance: the whole map (unpadded, one map, homes at the starts).
      known: (n - k,) the areas known at the start (ascending).
      arrivals: (k,) the areas that arrive, in order of arrival.
      times: (k,) their moments, ascending.
      reference_makespan: the makespan the moments are drawn in half of.
      index: the map's number in its setting.
    """

    instance: Instance
    known: np.ndarray
    arrivals: np.ndarray
    times: np.ndarray
    reference_makespan: float
    index: int = 0

    @property
    def num_agents(self) -> int:
        return int(self.instance.agents.shape[0])

    @property
    def num_areas(self) -> int:
        return int(self.instance.half_sizes.shape[0])


def _areas(instance: Instance, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(instance.centers)[ids], np.asarray(instance.half_sizes)[ids]


def known_instance(scenario: Scenario) -> Instance:
    """The map of the known areas, agents at their starts."""
    centers, half = _areas(scenario.instance, scenario.known)
    i = scenario.instance
    return problem.make_instance(np.asarray(i.agents), centers, half, float(i.swath), bool(i.return_to_start),
                                 homes=np.asarray(i.homes))


def generate_maps(m: int, n: int, count: int, seed: int = SEED) -> list[Instance]:
    """``count`` unpadded maps of the setting ``(m, n)`` (module docstring)."""
    base = jax.random.PRNGKey(seed + 1000 * m + n)
    return [jax.tree_util.tree_map(lambda x: x[0], generator.generate_batch(jax.random.fold_in(base, b), m, n, 1))
            for b in range(count)]


FALLBACK = "heuristic:nearest"  # a classical solver's plan when it finds none within its limit


class Planner:
    """A policy: a ``pipeline`` method that plans one unpadded map at a time.

    The JAX methods (the model's, the heuristics) plan it padded to
    ``num_areas`` areas on one host thread, so that every map of a setting runs
    one program; the classical solvers plan it as it is. A classical solver
    that finds no feasible plan within its limit (PyVRP at 0.1 s on a loaded
    core can) is not retried: the agents fly the :data:`FALLBACK` plan, its
    time added to the solver's, and :attr:`fallbacks` counts it.
    """

    def __init__(self, method: str, num_areas: int, num_agents: int, model: Any = None) -> None:
        self.method = pipeline.parse_method(method)
        self.num_areas, self.num_agents = int(num_areas), int(num_agents)
        self.padded = self.method.kind in ("model", "heuristic")
        if self.method.kind == "model" and model is None:
            from armata_jax import inference

            model = inference.load_model()
        self.model = model if self.method.kind == "model" else None
        self.fallbacks = 0
        self._fallback: Planner | None = None

    def __call__(self, instance: Instance) -> tuple[Solution, float]:
        """``(plan (n',), core-seconds)`` of the unpadded map ``instance``."""
        n, m = int(instance.half_sizes.shape[0]), int(instance.agents.shape[0])
        if n > self.num_areas or m != self.num_agents:
            raise ValueError(f"planner for m={self.num_agents}, n<={self.num_areas} got m={m}, n={n}")
        batch = jax.tree_util.tree_map(lambda x: x[None], instance)
        if self.padded:
            padded = labels.pad_maps(batch, self.num_areas, self.num_agents)
            solved = pipeline.solve(self.method, padded, model=self.model, threads=1, compile_apart=True,
                                    route_len=int(problem.route_length(self.num_areas, m)))
            plan = jax.tree_util.tree_map(lambda x: np.asarray(x)[0, :n], solved.solution)
        else:
            began = time.perf_counter()
            try:
                solved = pipeline.solve(self.method, batch, workers=1)
            except RuntimeError as e:
                if "no feasible solution" not in str(e):
                    raise
                spent = time.perf_counter() - began
                if self._fallback is None:
                    self._fallback = Planner(FALLBACK, self.num_areas, self.num_agents)
                self.fallbacks += 1
                plan, seconds = self._fallback(instance)
                return plan, spent + seconds
            plan = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], solved.solution)
        io.validate_solutions(instance, plan)
        return plan, float(solved.seconds[0])


def _cost(instance: Instance, plan: Solution) -> tuple[float, float]:
    cost, span = problem.evaluate(instance, plan)
    return float(cost), float(span)


def make_scenarios(maps: Sequence[Instance], dynamism: float, seed: int = SEED,
                   reference: Planner | None = None) -> list[Scenario]:
    """The dynamic maps of ``maps`` at degree ``dynamism`` (module docstring);
    ``reference``: the planner of the static plan (None: the shipped model, greedy)."""
    if not 0.0 < dynamism < 1.0:
        raise ValueError(f"the degree of dynamism must be in (0, 1), got {dynamism!r}")
    scenarios = []
    for b, instance in enumerate(maps):
        n, m = int(instance.half_sizes.shape[0]), int(instance.agents.shape[0])
        k = int(round(dynamism * n))
        if not 0 < k < n:
            raise ValueError(f"dynamism {dynamism} leaves {n - k} of {n} areas known: need 1 to {n - 1}")
        if reference is None:
            reference = Planner(REFERENCE, n, m)
        rng = np.random.default_rng([seed, m, n, int(round(1000 * dynamism)), b])
        arriving = rng.permutation(n)[:k]
        known = np.setdiff1d(np.arange(n), arriving)
        fractions = np.sort(rng.uniform(0.0, 0.5, size=k))
        draft = Scenario(instance, known, arriving, np.zeros(k), 0.0, b)
        plan, _ = reference(known_instance(draft))
        span = _cost(known_instance(draft), plan)[1]
        scenarios.append(dataclasses.replace(draft, times=fractions * span, reference_makespan=span))
    return scenarios


@dataclasses.dataclass
class Mission:
    """One policy's mission on one scenario.

    Attributes:
      instances: the instance planned at moment 0, then at each event.
      plans: their plans.
      ids: per instance, each of its areas' number in the whole map.
      cuts: per event, ``replan.split`` of the plan being flown.
      moments: per event, (m,) each agent's moment on the plan being flown.
      delays: per plan, (m,) how long after the plan is made each agent is
        free to start it (0 for the first).
      seconds: per plan, the policy's core-seconds (the first is not an event).
      made_at: per plan, the moment it is made (0, then the arrival times).
      fallbacks: the plans that are the fallback's (see :class:`Planner`).
    """

    policy: str
    instances: list = dataclasses.field(default_factory=list)
    plans: list = dataclasses.field(default_factory=list)
    ids: list = dataclasses.field(default_factory=list)
    cuts: list = dataclasses.field(default_factory=list)
    moments: list = dataclasses.field(default_factory=list)
    delays: list = dataclasses.field(default_factory=list)
    seconds: list = dataclasses.field(default_factory=list)
    made_at: list = dataclasses.field(default_factory=list)
    fallbacks: int = 0

    @property
    def executed(self) -> float:
        """What was flown before the cuts, summed."""
        return float(sum(cut.executed_cost for cut in self.cuts))

    @property
    def final_cost(self) -> float:
        return _cost(self.instances[-1], self.plans[-1])[0]

    @property
    def cost(self) -> float:
        """The mission's cost: what was flown before, plus the last plan's cost."""
        return self.executed + self.final_cost

    @property
    def event_seconds(self) -> np.ndarray:
        return np.asarray(self.seconds[1:], np.float64)


def run_mission(scenario: Scenario, planner: Planner) -> Mission:
    """Fly ``scenario`` with ``planner``, re-planning at every arrival (module docstring)."""
    fallbacks = planner.fallbacks
    first = known_instance(scenario)
    plan, seconds = planner(first)
    mission = Mission(planner.method.name, [first], [plan], [scenario.known.copy()], seconds=[seconds],
                      delays=[np.zeros(scenario.num_agents)], made_at=[0.0])
    centers, half = _areas(scenario.instance, scenario.arrivals)
    for e, moment in enumerate(scenario.times):
        since = float(moment) - mission.made_at[-1]
        delays = mission.delays[-1]
        moments = np.maximum(0.0, since - delays)
        cut = replan.split(mission.instances[-1], mission.plans[-1], moments, (centers[e:e + 1], half[e:e + 1]))
        # Free at (made_at + delay + executed) on the clock; whoever is free before the moment waits.
        delay = np.maximum(0.0, delays + cut.executed - since)
        plan, seconds = planner(cut.instance)
        mission.cuts.append(cut)
        mission.moments.append(moments)
        mission.instances.append(cut.instance)
        mission.plans.append(plan)
        mission.ids.append(np.concatenate([mission.ids[-1][cut.left], scenario.arrivals[e:e + 1]]))
        mission.delays.append(delay)
        mission.seconds.append(seconds)
        mission.made_at.append(float(moment))
    mission.fallbacks = planner.fallbacks - fallbacks
    return mission


# ---- the benchmark: tasks in a process pool ----------------------------------------------------------------

_PLANNERS: dict = {}
_MODEL: list = []


def _planner(method: str, n: int, m: int) -> Planner:
    key = (method, n, m)
    if key not in _PLANNERS:
        kind = pipeline.parse_method(method).kind
        if kind == "model" and not _MODEL:
            from armata_jax import inference

            _MODEL.append(inference.load_model())
        _PLANNERS[key] = Planner(method, n, m, _MODEL[0] if kind == "model" else None)
    return _PLANNERS[key]


def _run_task(task: tuple) -> dict:
    """A mission (``("mission", setting, policy, scenario)``) or a bound
    (``("bound", (m, n), method, map index, map)``), summarised (``wall``: the
    task's seconds, a first compilation included)."""
    began = time.perf_counter()
    if task[0] == "mission":
        _, setting, policy, scenario = task
        mission = run_mission(scenario, _planner(policy, scenario.num_areas, scenario.num_agents))
        return {"kind": "mission", "setting": setting, "policy": policy, "map": scenario.index,
                "wall": time.perf_counter() - began,
                "cost": mission.cost, "executed": mission.executed, "final": mission.final_cost,
                "first_seconds": mission.seconds[0], "event_seconds": mission.event_seconds.tolist(),
                "fallbacks": mission.fallbacks}
    _, (m, n), method, index, instance = task
    plan, seconds = _planner(method, n, m)(instance)
    return {"kind": "bound", "m": m, "n": n, "map": index, "method": method, "cost": _cost(instance, plan)[0],
            "seconds": seconds,
            "wall": time.perf_counter() - began}


def _task_key(task: tuple) -> tuple:
    if task[0] == "mission":
        return "mission", task[1], task[2], task[3].index
    return "bound", f"m{task[1][0]}_n{task[1][1]}", task[2], task[3]


def _record_key(record: dict) -> tuple:
    if record["kind"] == "mission":
        return "mission", record["setting"], record["policy"], record["map"]
    return "bound", f"m{record['m']}_n{record['n']}", record.get("method"), record["map"]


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


def summarise(records: list[dict], bounds: dict, policies: Sequence[str], settings: Sequence[str]) -> list[dict]:
    """Per setting and policy (in these orders): the mean mission cost, its mean
    gap to the bound (per map, %), the mean and worst time per event."""
    rows = []
    for setting in settings:
        for policy in policies:
            mine = sorted((r for r in records if r["setting"] == setting and r["policy"] == policy),
                          key=lambda r: r["map"])
            if not mine:
                continue
            cost = np.array([r["cost"] for r in mine])
            bound = np.array([bounds[(setting.rsplit("_d", 1)[0], r["map"])] for r in mine])
            times = np.concatenate([r["event_seconds"] for r in mine])
            rows.append({"setting": setting, "policy": policy, "maps": len(mine), "events": int(times.size),
                         "mission_cost": float(cost.mean()), "bound": float(bound.mean()),
                         "gap_pct": float(np.mean(100.0 * (cost / bound - 1.0))),
                         "mean_event_s": float(times.mean()), "worst_event_s": float(times.max()),
                         "fallbacks": int(sum(r["fallbacks"] for r in mine))})
    return rows


def markdown(rows: list[dict], bound_method: str) -> str:
    lines = [f"| setting | policy | maps | mission cost | gap to {bound_method} on the whole map | "
             f"mean s / event | worst s / event | {FALLBACK} fallbacks |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['setting']} | {r['policy']} | {r['maps']} | {r['mission_cost']:.3f} | "
                     f"{r['gap_pct']:.2f}% | {r['mean_event_s']:.4f} | {r['worst_event_s']:.4f} | "
                     f"{r['fallbacks']} |")
    return "\n".join(lines)


def verdicts(rows: list[dict], model: str = "augment:8+refine@0.05") -> list[str]:
    """The issue's test per setting: the model within 1% of PyVRP 1 s at a twentieth
    of its time per event, and below PyVRP 0.1 s."""
    out = []
    for setting in dict.fromkeys(r["setting"] for r in rows):
        by = {r["policy"]: r for r in rows if r["setting"] == setting}
        if not {model, "pyvrp:1", "pyvrp:0.1"} <= set(by):
            continue
        me, one, tenth = by[model], by["pyvrp:1"], by["pyvrp:0.1"]
        over = 100.0 * (me["mission_cost"] / one["mission_cost"] - 1.0)
        speed = one["mean_event_s"] / me["mean_event_s"]
        below = me["mission_cost"] < tenth["mission_cost"]
        ok = over <= 1.0 and speed >= 20.0 and below
        out.append(f"{setting}: {model} is {over:+.2f}% against pyvrp:1 at 1/{speed:.1f} of its time per event, "
                   f"{'below' if below else 'not below'} pyvrp:0.1 ({me['mission_cost']:.3f} vs "
                   f"{tenth['mission_cost']:.3f}): {'met' if ok else 'NOT met'}")
    return out


def plot(rows: list[dict], path: Path) -> None:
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
    ax.set_ylabel("mission cost over the bound (%)")
    ax.set_title("Re-planning at every arrival: mission cost vs time per event")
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
    parser.add_argument("--policies", type=_methods, default=list(POLICIES), help="pipeline methods")
    parser.add_argument("--bound", type=_methods, default=["pyvrp:10"], help="the lower bound's method")
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--workers", type=_positive_int, default=1,
                        help="processes, one core each, over missions and bounds (default 1)")
    parser.add_argument("--reuse", type=Path, default=None,
                        help="a tasks.jsonl of an earlier run of the same maps: its tasks are not run again")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "dynamic")
    parser.add_argument("--figure", type=Path, default=ROOT / "docs" / "dynamic.png")
    args = parser.parse_args(argv)
    if len(args.bound) != 1:
        parser.error("--bound takes one method")
    bound_method = args.bound[0]

    began = time.perf_counter()
    tasks, scenarios = [], {}
    for m, n in args.settings:
        maps = generate_maps(m, n, args.count, args.seed)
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
                bounds[(f"m{record['m']}_n{record['n']}", record["map"])] = record["cost"]
            else:
                records.append(record)
            if done % 10 == 0 or done == len(tasks):
                print(f"  {done}/{len(tasks)} tasks, {time.perf_counter() - began:.0f} s", flush=True)

    rows = summarise(records, bounds, args.policies, list(scenarios))
    meta = {"count": args.count, "seed": args.seed, "bound": bound_method, "reference": REFERENCE,
            "settings": [list(s) for s in args.settings], "dynamism": args.dynamism, "policies": args.policies,
            "wall_seconds": time.perf_counter() - began,
            "scenarios": {k: [{"map": s.index, "known": s.known.tolist(), "arrivals": s.arrivals.tolist(),
                               "times": s.times.tolist(), "reference_makespan": s.reference_makespan}
                              for s in v] for k, v in scenarios.items()}}
    (args.out / "missions.json").write_text(json.dumps(
        {"meta": meta, "bounds": [{"setting": k[0], "map": k[1], "cost": c} for k, c in sorted(bounds.items())],
         "missions": sorted(records, key=lambda r: (r["setting"], r["policy"], r["map"]))}, indent=1))
    with open(args.out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    table = markdown(rows, bound_method)
    lines = verdicts(rows)
    (args.out / "table.md").write_text(table + "\n\n" + "\n".join(lines) + "\n")
    plot(rows, args.figure)
    print(table)
    print("\n".join(lines))
    print(f"wrote {args.out}/missions.json, summary.csv, table.md and {args.figure} "
          f"in {time.perf_counter() - began:.0f} s")


if __name__ == "__main__":
    main()
