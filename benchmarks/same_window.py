"""Our search against PyVRP in one window: both at once, one core each.

    python benchmarks/same_window.py --sets gen:20x400,gen:30x600 --count 12 --budget 0.5 --pyvrp-seconds 10

On a shared host this machine's speed drifts by up to 1.5x within minutes,
and a time-limited solver's result drifts with it: PyVRP at 10 s on the
same 4 (30, 600) maps ended 1.9% apart in two windows a day apart. So a
stored reference compares only with runs from its own window. Here, per
set, PyVRP solves the ``count`` maps (``--pyvrp-seconds`` each, pinned to
one core, a spawned process) while this process, pinned to the other,
repeats ``greedy+refine@budget`` on the same maps (``pipeline.solve`` and
``refine.refine_within``, one host thread, compiled first), pass after pass
until PyVRP is done. Prints each pass's mean cost and kicks, then the gap
of the passes' mean (and of the best and worst pass) to PyVRP's mean. Maps
as in ``refine_ablation.py`` (test sets, ``gen:MxN``, ``open:MxN``,
``clustered:MxN``).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _pyvrp(name: str, count: int, seconds: float, core: int, queue) -> None:
    """Child process: PyVRP on the maps, pinned to ``core``; puts ``"ready"`` on ``queue``
    once its imports are done, then ``cost (count,)``."""
    os.sched_setaffinity(0, {core})
    from refine_ablation import load

    from armata_jax.baselines import run

    insts = load(name, count)
    queue.put("ready")
    _, cost, _ = run.solve_instances(insts, "pyvrp", seconds, 1)
    queue.put([float(c) for c in cost])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", default="gen:20x400,gen:30x600")
    parser.add_argument("--count", type=int, default=12)
    parser.add_argument("--budget", type=float, default=0.5, help="our core-seconds per map, decoding included")
    parser.add_argument("--pyvrp-seconds", type=float, default=10.0)
    parser.add_argument("--cores", default="0,1", help="ours, PyVRP's")
    args = parser.parse_args()
    ours_core, pyvrp_core = (int(c) for c in args.cores.split(","))
    usable = os.sched_getaffinity(0)
    if ours_core == pyvrp_core or not {ours_core, pyvrp_core} <= usable:
        raise SystemExit(f"--cores needs two different usable cores of {sorted(usable)}, got {args.cores}")
    os.sched_setaffinity(0, {ours_core})

    import jax
    import numpy as np
    from refine_ablation import budgeted, load

    from armata_jax import inference, pipeline, problem, refine

    for name in args.sets.split(","):
        insts = load(name, args.count)
        count = insts.half_sizes.shape[0]
        model = inference.shipped(insts.objective)
        route_len = pipeline._route_length(insts)

        def greedy():
            return pipeline.solve("greedy", insts, model=model, threads=1, compile_apart=True)

        refine.refine_within(insts, greedy().solution, 0.0, route_len=route_len, threads=1)  # compile
        spawn = mp.get_context("spawn")
        queue = spawn.Queue()
        child = spawn.Process(target=_pyvrp, args=(name, count, args.pyvrp_seconds, pyvrp_core, queue))
        child.start()
        if queue.get() != "ready":
            raise RuntimeError("the PyVRP process did not start")
        costs, kicks = [], []
        while child.is_alive() and queue.empty():
            solved = greedy()
            out, made, spent = budgeted(insts, solved.solution, float(np.mean(solved.seconds)), args.budget,
                                        route_len)
            costs.append(float(np.mean(jax.vmap(problem.evaluate)(insts, out)[0])))
            kicks.append(float(np.mean(made)))
            print(f"{name} pass {len(costs)}: mean cost {costs[-1]:.4f}, kicks {kicks[-1]:.1f}, "
                  f"core-s {spent:.4f}", flush=True)
        reference = float(np.mean(queue.get()))
        child.join()
        if not costs:
            raise SystemExit(f"{name}: PyVRP finished before a pass of ours did")
        ours = np.asarray(costs)

        def gap(c):
            return 100.0 * (c / reference - 1.0)

        print(f"{name}: PyVRP at {args.pyvrp_seconds:g} s {reference:.4f}; greedy+refine@{args.budget:g} over "
              f"{ours.size} passes {ours.mean():.4f} ({gap(ours.mean()):+.2f}%; passes {gap(ours.min()):+.2f} to "
              f"{gap(ours.max()):+.2f}%), kicks {min(kicks):.1f}-{max(kicks):.1f}", flush=True)


if __name__ == "__main__":
    main()
