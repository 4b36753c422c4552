"""ARMATA in JAX/Flax: learned multi-agent area-coverage routing.

The Python API (:mod:`armata_jax.api`, imported on first use, so that
``import armata_jax`` stays cheap)::

    import armata_jax as aj

    maps = aj.read_instances("examples/maps_m5_n40.npz")
    sol = aj.solve(maps)                                  # the shipped model, greedy, optimal modes
    sol.agent, sol.area, sol.corner, sol.pattern, sol.cost  # numpy, PROBLEM.md's arrays
    best = aj.solve(maps, method="augment:8+refine@0.05")  # any `armata solve --method`
    cost, makespan = aj.score(maps, best)                 # validated, then problem.evaluate
    model = aj.load_model("runs/cpu/best_model")          # aj.solve(maps, model=model)
    more = aj.generate(num_agents=8, num_areas=72, count=16, seed=0)
    aj.write_solutions("solutions.npz", best, maps)
    one = aj.generate(num_agents=5, num_areas=40, seed=1)  # one map's plan, re-made mid-mission:
    later = aj.remake_plan(one, aj.solve(one), at=1.5, arrived=([[0.5, 0.02]], [0.01]))
    later.split.executed_cost, later.cost, later.mission_cost  # flown before T, the new plan, their sum

Modules: ``problem`` (every rule and the cost), ``env`` (decision process),
``generator`` (random instances, test sets), ``io`` (file formats, validation),
``policies`` (heuristics), ``nn`` / ``decoding`` (the ARMATA model and its
decision step), ``strategies`` (greedy, sampling, augmentation, refinement:
one registry), ``pipeline`` (the method strings, their one parser and the one
solve path), ``solver`` (the model's compiled programs), ``replan`` (a plan
cut mid-mission and re-made), ``symmetries`` (of the unit square),
``inference`` (load and save models), ``train`` (REINFORCE / PPO / self-improvement), ``refine`` (mode DP
and local search), ``baselines`` (OR-Tools, PyVRP, exact), ``evaluation``,
``timing``, ``checks`` and ``plot``.
"""

__version__ = "0.1.0"

_API = ("Solutions", "Model", "solve", "score", "read_instances", "load_model", "generate", "write_solutions",
        "split_plan", "remake_plan")
__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        from armata_jax import api

        return getattr(api, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))
