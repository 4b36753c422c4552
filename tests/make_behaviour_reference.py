"""Record what the code computes on fixed maps, for ``test_behaviour_reference.py``.

    PYTHONPATH=<checkout> python tests/make_behaviour_reference.py tests/data/behaviour_reference.npz

Written once by the code from before the rules moved into ``problem.py``, so
the test checks that the rebuilt code computes what the old code did: the
decisions and costs (greedy, sampled, augmented) of the model in
``STAGE3_MODEL`` (tests/data/models/armata_cpu_dynamic),
the nearest-entry heuristic, ``refine_modes`` and ``refine``, the per-decision
costs, the mode graphs the baselines build and the exact solver's optimum.
Maps: the first two of ``m4_n24``, ``m8_n72`` and ``m12_n120``, the ``m8_n72``
ones again as open tours, and one small (3, 7) map for the exact solver.

Most of the time is XLA compilation, once per map size and program, so since
the recording the maps are drawn by one compiled ``generator.generate_padded``
(its real part is ``generate``'s, bit for bit: the same maps as
``make_test_set`` / ``generate_batch``), and everything deterministic (greedy,
augment, heuristic, refinement, per-decision costs) runs once on all maps
padded to one batch of :data:`MAX_AGENTS` x :data:`MAX_AREAS`, cut back to
each map's size. Padding must not change a decision, so the recorded
(unpadded) values pin that too. Only sampling runs per map unpadded (its
Gumbel noise is drawn per area, so its shape depends on ``n``), and so do the
baselines' mode graphs (they refuse padded maps).
"""

from __future__ import annotations

import functools
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from armata_jax import generator, inference, pipeline, policies, problem, refine
from armata_jax.baselines import exact, modes

# The model the reference was recorded with (the configs/cpu_dynamic.yaml
# model), a test fixture, so that a new shipped model does not change it.
STAGE3_MODEL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "models", "armata_cpu_dynamic")
SETS = ("m4_n24", "m8_n72", "m12_n120")
STRATEGIES = ("greedy", "sample:4", "augment:8")
SAMPLED = ("sample:4",)  # run per map, unpadded: the noise depends on n
COUNT = 2


def raw(strategy: str) -> str:
    """``strategy`` with the network's own corners and patterns: what solving
    returned when the reference was recorded (optimal modes came later)."""
    return f"{strategy}+raw"
EXACT = "exact_m3_n7"
EXACT_SIZE, EXACT_SEED = (3, 7), 5  # generate_batch(PRNGKey(5), 3, 7, 1)
MAX_AGENTS, MAX_AREAS = 12, 120  # the padded size of every map
FIELDS = ("agent", "area", "corner", "pattern")


def _cut(padded: problem.Instance, m: int, n: int) -> problem.Instance:
    """The unpadded (m, n) instances of a padded batch whose real sizes are (m, n)."""
    return problem.cut_instance(padded, n, m)


@functools.lru_cache(maxsize=None)
def padded_maps() -> tuple[problem.Instance, dict[str, tuple[slice, int, int]]]:
    """Every map padded to (MAX_AGENTS, MAX_AREAS) in one batch (numpy arrays:
    cutting it on the host compiles nothing), and per map name its rows and
    real ``(m, n)``."""
    keys, sizes, rows = [], [], {}
    for name in SETS:
        spec = generator.TEST_SETS[name]
        # make_test_set(name, COUNT): the first COUNT of the set's keys.
        keys.append(jax.random.split(jax.random.PRNGKey(spec.seed), spec.count)[:COUNT])
        sizes.append((spec.num_agents, spec.num_areas))
    keys.append(jax.random.split(jax.random.PRNGKey(EXACT_SEED), 1))
    sizes.append(EXACT_SIZE)
    counts = [len(k) for k in keys]
    m, n = (jnp.asarray(np.repeat([s[i] for s in sizes], counts), jnp.int32) for i in (0, 1))
    generate = jax.vmap(lambda k, a, b: generator.generate_padded(k, a, b, MAX_AGENTS, MAX_AREAS))
    insts, ok = jax.device_get(jax.jit(generate)(jnp.concatenate(keys), m, n))
    assert ok.all(), "a reference map ran out of tries"
    starts = np.cumsum([0] + counts)
    for name, (a, b), lo, hi in zip((*SETS, EXACT), sizes, starts[:-1], starts[1:]):
        rows[name] = (slice(int(lo), int(hi)), a, b)
    # The m8_n72 maps again as open tours.
    lo, hi = rows["m8_n72"][0].start, rows["m8_n72"][0].stop
    opened = jax.tree_util.tree_map(lambda x: x[lo:hi], insts)
    opened = opened.replace(return_to_start=np.zeros_like(opened.return_to_start))
    insts = jax.tree_util.tree_map(lambda x, y: np.concatenate([x, y]), insts, opened)
    rows["m8_n72_open"] = (slice(int(starts[-1]), int(starts[-1]) + COUNT), *rows["m8_n72"][1:])
    return insts, rows


def maps() -> dict[str, problem.Instance]:
    """The maps the reference is recorded on, by name (unpadded)."""
    insts, rows = padded_maps()
    return {name: jax.tree_util.tree_map(jnp.asarray, _cut(jax.tree_util.tree_map(lambda x: x[sl], insts), m, n))
            for name, (sl, m, n) in rows.items()}


def record() -> dict[str, np.ndarray]:
    """Every recorded array, by ``map/what`` name."""
    variables, config = inference.load_model(STAGE3_MODEL)
    out: dict[str, np.ndarray] = {}
    evaluate = jax.jit(jax.vmap(problem.evaluate))
    per_decision = jax.jit(jax.vmap(lambda i, s: problem.decision_costs(i, s.area, s.corner, s.pattern)))
    padded, rows = padded_maps()
    unpadded = maps()

    inst = unpadded[EXACT]
    graph = next(modes.iter_mode_graphs(inst))
    routes, cost = exact.solve_graph(graph)
    out[f"{EXACT}/exact_cost"] = np.asarray(cost)
    out[f"{EXACT}/exact_routes"] = np.asarray([r for route in routes for r in route])

    tours = [name for name in rows if name != EXACT]
    for name in tours:
        inst = unpadded[name]
        for strategy in SAMPLED:
            solved = pipeline.solve(raw(strategy), inst, model=(variables, config), key=jax.random.PRNGKey(3),
                                    temperature=1.0)
            sol, cost = solved.solution, solved.cost
            for field in FIELDS:
                out[f"{name}/{strategy}/{field}"] = np.asarray(getattr(sol, field))
            out[f"{name}/{strategy}/cost"] = np.asarray(cost)
        graph = next(modes.iter_mode_graphs(inst))
        for field in ("area", "corner", "pattern", "start", "arc", "end"):
            value = np.asarray(getattr(graph, field))
            if field == "arc":
                value = value[:64, :64]  # a corner of the matrix is enough to pin its rule
            out[f"{name}/graph/{field}"] = value

    # The rest on one padded batch of every tour map (the exact map left out).
    index = np.concatenate([np.arange(rows[name][0].start, rows[name][0].stop) for name in tours])
    batch = jax.tree_util.tree_map(lambda x: jnp.asarray(x[index]), padded)
    solutions: dict[str, tuple[problem.Solution, jax.Array]] = {}
    for strategy in STRATEGIES:
        if strategy not in SAMPLED:
            # Temperature 1: the default when the reference was recorded.
            solved = pipeline.solve(raw(strategy), batch, model=(variables, config), key=jax.random.PRNGKey(3),
                                    temperature=1.0)
            solutions[strategy] = solved.solution, solved.cost
    greedy_sol = solutions["greedy"][0]
    decision_costs = per_decision(batch, greedy_sol)
    heur = policies.solve_batch(batch, "nearest", jax.random.PRNGKey(0))
    solutions["heuristic"] = heur, evaluate(batch, heur)[0]
    rm = refine.refine_modes(batch, greedy_sol)
    solutions["refine_modes"] = rm, evaluate(batch, rm)[0]
    # The old code's moves, without segment exchanges (tests/test_refine.py checks those).
    rf = refine.refine(batch, greedy_sol, 10, segments=0)
    solutions["refine"] = rf, evaluate(batch, rf)[0]
    for j, name in enumerate(tours):
        _, _, n = rows[name]
        sl = slice(j * COUNT, (j + 1) * COUNT)
        for what, (sol, cost) in solutions.items():
            for field in FIELDS:
                out[f"{name}/{what}/{field}"] = np.asarray(getattr(sol, field))[sl, :n]
            out[f"{name}/{what}/cost"] = np.asarray(cost)[sl]
        out[f"{name}/greedy/decision_costs"] = np.asarray(decision_costs)[sl, :n]
    return out


if __name__ == "__main__":
    np.savez_compressed(sys.argv[1], **record())
