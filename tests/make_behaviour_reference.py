"""Record what the code computes on fixed maps, for ``test_behaviour_reference.py``.

    PYTHONPATH=<checkout> python tests/make_behaviour_reference.py tests/data/behaviour_reference.npz

Written once before the rules moved into ``problem.py`` (issue 11, from commit
605aaf7), so the test checks that the rebuilt code computes what the old code
did: the shipped model's decisions and costs (greedy, sampled, augmented),
the nearest-entry heuristic, ``refine_modes`` and ``refine``, the per-decision
costs, the mode graphs the baselines build and the exact solver's optimum.
Maps: the first two of ``m4_n24``, ``m8_n72`` and ``m12_n120``, the ``m8_n72``
ones again as open tours, and one small (3, 7) map for the exact solver.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from armata_jax import generator, inference, policies, problem, refine
from armata_jax.baselines import exact, modes

SETS = ("m4_n24", "m8_n72", "m12_n120")
STRATEGIES = ("greedy", "sample:4", "augment:8")
COUNT = 2


def maps() -> dict[str, problem.Instance]:
    """The maps the reference is recorded on, by name."""
    out = {name: generator.make_test_set(name, COUNT) for name in SETS}
    out["m8_n72_open"] = out["m8_n72"].replace(return_to_start=jnp.zeros((COUNT,), bool))
    out["exact_m3_n7"] = generator.generate_batch(jax.random.PRNGKey(5), 3, 7, 1)
    return out


def _solution_arrays(prefix: str, solution: problem.Solution, out: dict) -> None:
    for field in ("agent", "area", "corner", "pattern"):
        out[f"{prefix}/{field}"] = np.asarray(getattr(solution, field))


def record() -> dict[str, np.ndarray]:
    """Every recorded array, by ``map/what`` name."""
    variables, config = inference.load_model(inference.SHIPPED_MODEL)
    out: dict[str, np.ndarray] = {}
    evaluate = jax.jit(jax.vmap(problem.evaluate))
    per_decision = jax.jit(jax.vmap(lambda i, s: problem.decision_costs(i, s.area, s.corner, s.pattern)))
    for name, inst in maps().items():
        if name.startswith("exact"):
            graph = modes.build_mode_graphs(inst)[0]
            routes, cost = exact.solve_graph(graph)
            out[f"{name}/exact_cost"] = np.asarray(cost)
            out[f"{name}/exact_routes"] = np.asarray([r for route in routes for r in route])
            continue
        for strategy in STRATEGIES:
            # Temperature 1: the default when the reference was recorded.
            sol, cost = inference.solve(inst, variables, config, strategy, jax.random.PRNGKey(3), temperature=1.0)
            _solution_arrays(f"{name}/{strategy}", sol, out)
            out[f"{name}/{strategy}/cost"] = np.asarray(cost)
        greedy_sol = problem.Solution(*(jnp.asarray(out[f"{name}/greedy/{f}"]) for f in ("agent", "area", "corner", "pattern")))
        out[f"{name}/greedy/decision_costs"] = np.asarray(per_decision(inst, greedy_sol))
        heur = policies.solve_batch(inst, "greedy", jax.random.PRNGKey(0))
        _solution_arrays(f"{name}/heuristic", heur, out)
        out[f"{name}/heuristic/cost"] = np.asarray(evaluate(inst, heur)[0])
        rm = refine.refine_modes(inst, greedy_sol)
        _solution_arrays(f"{name}/refine_modes", rm, out)
        out[f"{name}/refine_modes/cost"] = np.asarray(evaluate(inst, rm)[0])
        rf = refine.refine(inst, greedy_sol, 10)
        _solution_arrays(f"{name}/refine", rf, out)
        out[f"{name}/refine/cost"] = np.asarray(evaluate(inst, rf)[0])
        graph = modes.build_mode_graphs(inst)[0]
        for field in ("area", "corner", "pattern", "start", "arc", "end"):
            value = np.asarray(getattr(graph, field))
            if field == "arc":
                value = value[:64, :64]  # a corner of the matrix is enough to pin its rule
            out[f"{name}/graph/{field}"] = value
    return out


if __name__ == "__main__":
    np.savez_compressed(sys.argv[1], **record())
