"""Re-made plans on held-out mid-mission maps: the model against PyVRP.

A mid-mission map is a dynamic map of ``benchmarks/dynamic.py`` (its own
seeds, a quarter of the areas arriving) cut once: the static plan of the
known areas (the shipped model's, greedy) is cut by ``replan.split`` at the
moment of a random arrival, with every area arrived by then added. So its
agents stand where they are free, its homes are the starts, apart from them,
and it holds areas not begun and arrived ones, ``n`` varying from map to map.

Each method solves all the maps of a setting: the JAX methods in one batch
padded to the setting's ``n`` (compiled before timing), the classical
solvers map by map (``--workers`` processes). Reported per setting and
method: the mean cost, the mean gap to ``--against`` (per map, %) and the
core-seconds per map; the check: the model's refined plans within 2% of
PyVRP at 20 s.

    taskset -c 0,1 python benchmarks/mid_mission.py --workers 2   # results/dynamic/mid_mission.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import dynamic  # noqa: E402

from armata_jax import io, missions, pipeline, problem, replan  # noqa: E402
from armata_jax.train import labels  # noqa: E402

SEED = 26_000
METHODS = ("augment:8+refine@0.05", "greedy")
AGAINST = "pyvrp:20"
TARGET_PCT = 2.0


def mid_mission_maps(m: int, n: int, count: int, seed: int = SEED, dynamism: float = 0.25,
                     reference: missions.Planner | None = None) -> list:
    """``count`` unpadded mid-mission maps of the setting ``(m, n)`` (module docstring)."""
    reference = reference or missions.Planner(missions.REFERENCE, n, m)
    scenarios = missions.make_scenarios(missions.generate_maps(m, n, count, seed), dynamism, seed, reference)
    out = []
    for s in scenarios:
        rng = np.random.default_rng([seed, m, n, s.index])
        e = int(rng.integers(len(s.times)))
        first = missions.known_instance(s)
        plan, _ = reference(first)
        arrived = s.arrivals[:e + 1]
        centers, half = np.asarray(s.instance.centers)[arrived], np.asarray(s.instance.half_sizes)[arrived]
        out.append(replan.split(first, plan, float(s.times[e]), (centers, half)).instance)
    return out


def solve_all(method: str, maps: list, workers: int, model=None) -> tuple[np.ndarray, np.ndarray]:
    """``(costs (B,), core-seconds per map (B,))`` of ``method`` on the unpadded
    ``maps`` (one setting), each plan validated."""
    parsed = pipeline.parse_method(method)
    size, m = max(int(x.half_sizes.shape[0]) for x in maps), int(maps[0].agents.shape[0])
    costs, seconds = np.zeros(len(maps)), np.zeros(len(maps))
    if parsed.kind in ("model", "heuristic"):
        batch = jax.tree_util.tree_map(lambda *x: np.stack(x), *[labels.pad_maps(x, size, m) for x in maps])
        if parsed.kind == "model" and model is None:
            from armata_jax import inference

            model = inference.load_model()
        solved = pipeline.solve(parsed, batch, model=model, threads=1, compile_apart=True,
                                route_len=int(problem.route_length(size, m)))
        plans = [jax.tree_util.tree_map(lambda x: np.asarray(x)[b, :int(one.half_sizes.shape[0])], solved.solution)
                 for b, one in enumerate(maps)]
        seconds[:] = solved.seconds
    else:
        plans = []
        for b, one in enumerate(maps):
            batch = jax.tree_util.tree_map(lambda x: x[None], one)
            solved = pipeline.solve(parsed, batch, workers=1)
            plans.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[0], solved.solution))
            seconds[b] = float(solved.seconds[0])
    for b, (one, plan) in enumerate(zip(maps, plans)):
        io.validate_solutions(one, plan)
        costs[b] = float(problem.evaluate(one, plan)[0])
    return costs, seconds


def _solver_task(task: tuple) -> tuple[int, float, float]:
    b, method, one = task
    costs, seconds = solve_all(method, [one], 1)
    return b, float(costs[0]), float(seconds[0])


def solve_pooled(method: str, maps: list, workers: int, model=None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`solve_all` for a classical solver, the maps spread over ``workers``
    processes (one core each, as ``dynamic.run_tasks``)."""
    if workers == 1 or pipeline.parse_method(method).kind in ("model", "heuristic"):
        return solve_all(method, maps, 1, model)
    costs, seconds = np.zeros(len(maps)), np.zeros(len(maps))
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    context = mp.get_context("spawn")
    numbers = context.Manager().Queue()
    for i in range(workers):
        numbers.put(i)
    with ProcessPoolExecutor(workers, mp_context=context, initializer=dynamic._pinned,
                             initargs=(numbers,)) as pool:
        for b, cost, spent in pool.map(_solver_task, [(b, method, one) for b, one in enumerate(maps)]):
            costs[b], seconds[b] = cost, spent
    return costs, seconds


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--settings", type=dynamic._settings, default=list(dynamic.SETTINGS))
    parser.add_argument("--count", type=dynamic._positive_int, default=32, help="maps per setting (default 32)")
    parser.add_argument("--methods", type=dynamic._methods, default=list(METHODS))
    parser.add_argument("--against", type=dynamic._methods, default=[AGAINST], help="the reference method")
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--workers", type=dynamic._positive_int, default=1, help="processes for the solvers")
    parser.add_argument("--out", type=Path, default=dynamic.ROOT / "results" / "dynamic" / "mid_mission.json")
    parser.add_argument("--model", default=None, help="a saved model directory (default: the shipped model)")
    args = parser.parse_args(argv)
    from armata_jax import inference

    model = inference.load_model(args.model)
    if len(args.against) != 1:
        parser.error("--against takes one method")
    against = args.against[0]

    began, report, lines = time.perf_counter(), {}, []
    lines += ["| setting | method | maps | n (min-max) | mean cost | gap to " + against + " | core-s per map |",
              "|---|---|---|---|---|---|---|"]
    verdicts = []
    for m, n in args.settings:
        maps = mid_mission_maps(m, n, args.count, args.seed)
        sizes = [int(x.half_sizes.shape[0]) for x in maps]
        base, base_s = solve_pooled(against, maps, args.workers, model)
        name = f"m{m}_n{n}"
        report[name] = {"sizes": sizes, against: {"cost": base.tolist(), "seconds": base_s.tolist()}}
        lines.append(f"| {name} | {against} | {len(maps)} | {min(sizes)}-{max(sizes)} | {base.mean():.4f} | 0 | "
                     f"{base_s.mean():.3f} |")
        for method in args.methods:
            cost, seconds = solve_pooled(method, maps, args.workers, model)
            gap = 100.0 * (cost / base - 1.0)
            report[name][method] = {"cost": cost.tolist(), "seconds": seconds.tolist(), "gap_pct": gap.tolist()}
            lines.append(f"| {name} | {method} | {len(maps)} | {min(sizes)}-{max(sizes)} | {cost.mean():.4f} | "
                         f"{gap.mean():+.2f}% (worst {gap.max():+.2f}%) | {seconds.mean():.3f} |")
            if method == METHODS[0]:
                ok = gap.mean() <= TARGET_PCT
                verdicts.append(f"{name}: {method} is {gap.mean():+.2f}% from {against} on average "
                                f"(target within {TARGET_PCT:g}%): {'met' if ok else 'NOT met'}")
        print(f"  {name} done, {time.perf_counter() - began:.0f} s", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report["meta"] = {"count": args.count, "seed": args.seed, "against": against, "methods": args.methods,
                      "model": args.model or "shipped",
                      "wall_seconds": time.perf_counter() - began}
    args.out.write_text(json.dumps(report, indent=1))
    print("\n".join(lines + [""] + verdicts))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
