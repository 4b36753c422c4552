"""The classical baselines: mode graph, exact DP, OR-Tools, PyVRP and the batch runner."""

import itertools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import generator, io, problem
from armata_jax.baselines import exact, modes, ortools_solver, pyvrp_solver, run

# One generated batch serves every small case: a prefix of the areas and of
# the agents of a valid instance is a valid instance (no overlaps, agents
# outside every square), and one (m, n) means one generator compilation.
_BASE_AGENTS, _BASE_AREAS, _BASE_COUNT = 4, 8, 8


@pytest.fixture(scope="module")
def base_batch():
    return generator.generate_batch(jax.random.PRNGKey(7), _BASE_AGENTS, _BASE_AREAS, _BASE_COUNT)


def small_batch(base, m, n, return_to_start, count=2, first=0, rows=None):
    """Instances ``rows`` (default ``first .. first+count-1``) of ``base`` cut to
    ``m`` agents and ``n`` areas."""
    rows = np.arange(first, first + count) if rows is None else np.asarray(rows)
    return problem.make_instance(
        base.agents[rows, :m],
        base.centers[rows, :n],
        base.half_sizes[rows, :n],
        swath=problem.DEFAULT_SWATH,
        return_to_start=return_to_start,
    )


# Jitted once per shape: eager evaluation dispatches every op separately.
evaluate = jax.jit(problem.evaluate)


def one(instances, b):
    return jax.tree_util.tree_map(lambda x: x[b], instances)


def mode_index(graph):
    """(area, corner, pattern) -> mode, with a merged pattern 1 mapped to its pattern-0 twin."""
    table = {}
    for v in range(graph.num_modes):
        table[(int(graph.area[v]), int(graph.corner[v]), int(graph.pattern[v]))] = v
    for (j, k, z), v in list(table.items()):
        table.setdefault((j, k, 1 - z), v)
    return table


def decisions_to_routes(graph, solution):
    table = mode_index(graph)
    m = graph.num_agents
    routes = [[] for _ in range(m)]
    for t in range(graph.num_areas):
        key = (int(solution.area[t]), int(solution.corner[t]), int(solution.pattern[t]))
        routes[t % m].append(table[key])
    return routes


def random_solution(rng, n, m):
    return problem.Solution(
        agent=jnp.asarray(np.arange(n) % m, jnp.int32),
        area=jnp.asarray(rng.permutation(n), jnp.int32),
        corner=jnp.asarray(rng.integers(0, 4, n), jnp.int32),
        pattern=jnp.asarray(rng.integers(0, 2, n), jnp.int32),
    )


# ------------------------------------------------------------------ mode graph


def test_mode_graph_merges_odd_lane_duplicates():
    # s = 0.04 -> L = 4 (even, 8 modes); s = 0.03 -> L = 3 (odd, 4 modes).
    inst = problem.make_instance([[0.1, 0.1]], [[0.5, 0.5], [0.3, 0.7]], [0.02, 0.015])
    graph = modes.build_mode_graph(inst)
    groups = graph.modes_of_area()
    assert [len(g) for g in groups] == [8, 4]
    assert set(graph.pattern[groups[1]].tolist()) == {0}
    lanes = np.asarray(problem.lane_count(inst.half_sizes, inst.swath))
    assert lanes.tolist() == [4, 3]
    # PROBLEM.md's worked example: from corner 0, exit corner 3 (z=0) and 1 (z=1).
    c = np.asarray(problem.corners(inst.centers, inst.half_sizes))
    v0, v1 = mode_index(graph)[(0, 0, 0)], mode_index(graph)[(0, 0, 1)]
    np.testing.assert_allclose(graph.start[0, v0], np.hypot(0.38, 0.38) + 0.2, rtol=1e-6)
    np.testing.assert_allclose(graph.end[v0, 0], np.linalg.norm(c[0, 3] - [0.1, 0.1]), rtol=1e-6)
    np.testing.assert_allclose(graph.end[v1, 0], np.linalg.norm(c[0, 1] - [0.1, 0.1]), rtol=1e-6)


@pytest.mark.parametrize("return_to_start", [True, False])
def test_mode_graph_costs_match_evaluate(base_batch, return_to_start):
    rng = np.random.default_rng(0)
    for m, n in [(1, 8), (3, 8), (4, 3)]:
        batch = small_batch(base_batch, m, n, return_to_start, count=4)
        for b, graph in enumerate(modes.build_mode_graphs(batch)):
            assert graph.counts == tuple(problem.areas_per_agent(n, m))
            for _ in range(5):
                solution = random_solution(rng, n, m)
                routes = decisions_to_routes(graph, solution)
                expected = float(evaluate(one(batch, b), solution)[0])
                assert modes.route_cost(graph, routes) == pytest.approx(expected, rel=1e-5)
                # Routes -> decisions reproduces the solution (up to merged patterns).
                back = modes.decisions_to_solution(modes.routes_to_decisions(graph, routes))
                assert float(evaluate(one(batch, b), back)[0]) == pytest.approx(expected, rel=1e-6)


def test_mode_graph_refuses_padded_and_bad_routes(base_batch):
    batch = small_batch(base_batch, 2, 5, True)
    with pytest.raises(ValueError, match="unpadded"):
        modes.build_mode_graphs(problem.pad_instance(batch, 6, 2))
    with pytest.raises(ValueError, match="one instance"):
        modes.build_mode_graph(batch)
    graph = modes.build_mode_graph(one(batch, 0))
    good = ortools_solver.initial_routes(graph)
    modes.routes_to_decisions(graph, good)
    with pytest.raises(ValueError, match="round-robin"):
        modes.routes_to_decisions(graph, [good[0] + good[1][:1], good[1][1:]])
    with pytest.raises(ValueError, match=r"visited [02] times"):
        modes.routes_to_decisions(graph, [good[0][:-1] + good[1][:1], good[1]])


# ----------------------------------------------------------------- exact


@pytest.mark.parametrize("m, n, return_to_start", [(1, 4, True), (2, 4, False), (3, 4, True), (4, 3, False)])
def test_exact_matches_brute_force(base_batch, m, n, return_to_start):
    inst = one(small_batch(base_batch, m, n, return_to_start, count=1, first=1), 0)
    solution, cost = exact.solve(inst)
    io.validate_solutions(inst, solution)
    # Every decision order and every (corner, pattern) per decision.
    perms = np.array(list(itertools.permutations(range(n))))
    choices = np.array(list(itertools.product(range(8), repeat=n)))
    area = np.repeat(perms, len(choices), 0)
    choice = np.tile(choices, (len(perms), 1))
    every = problem.Solution(
        agent=jnp.asarray(np.broadcast_to(np.arange(n) % m, area.shape), jnp.int32),
        area=jnp.asarray(area, jnp.int32),
        corner=jnp.asarray(choice // 2, jnp.int32),
        pattern=jnp.asarray(choice % 2, jnp.int32),
    )
    best = float(jnp.min(jax.jit(jax.vmap(lambda s: problem.evaluate(inst, s)[0]))(every)))
    assert cost == pytest.approx(best, abs=1e-5)


def test_exact_refuses_large_maps():
    k = exact.MAX_AREAS + 1
    centers = [[0.05 + 0.08 * (i % 10), 0.05 + 0.08 * (i // 10)] for i in range(k)]
    inst = problem.make_instance([[0.99, 0.99]], centers, [0.01] * k)
    with pytest.raises(ValueError, match="at most"):
        exact.solve(inst)
    with pytest.raises(ValueError, match="at most"):
        run.solve_instances(jax.tree_util.tree_map(lambda x: x[None], inst), "exact", 1.0, 1)


# ------------------------------------------------------- heuristics vs exact

# (m, n, return_to_start): m = 1, n < m, n not a multiple of m, both tour kinds.
CASES = [(1, 7, True), (1, 8, False), (2, 8, True), (3, 7, False), (3, 8, True), (4, 6, False), (4, 3, True)]
# The heuristics, 2 s per case, on a subset that still covers each kind.
HEURISTIC_CASES = [(1, 8, False), (2, 8, True), (3, 7, False), (3, 8, True), (4, 3, True)]
# Rows of the base batch each heuristic is held to the optimum on. PyVRP
# reached it on all 8 rows in every case with 0.3 s. OR-Tools' guided local
# search sometimes needs 1-3 s on 8-area maps with 2-3 agents (rows 0, 1, 4,
# 6 here); rows 5 and 7 it solved in every case within 0.3 s run alone, so
# 1 s leaves room for a loaded machine. Measured on 2 shared cores.
ROWS = {"ortools": (5, 7), "pyvrp": (0, 1)}
_ALL_ROWS = sorted(set(ROWS["ortools"]) | set(ROWS["pyvrp"]))


def tolerance(n, m, scale):
    # A solution optimal for the rounded integer costs is within (arcs) / scale
    # of the true optimum: each of its <= n + m arcs, and each of the
    # optimum's, is off by at most 0.5 / scale. 1e-5 covers float32 evaluation.
    return (n + m) / scale + 1e-5


def targets(optimum, n, m, scale):
    """Costs to stop the solvers at: the optimum's rounded cost is at most
    ``optimum + (n + m) * 0.5 / scale`` (plus 5e-6 for float32 evaluation), so
    reaching the optimum stops them, and a solution they stop at is within
    :func:`tolerance`."""
    return np.asarray(optimum) + 0.5 * (n + m) / scale + 5e-6


@pytest.fixture(scope="module")
def exact_results(base_batch):
    """(m, n, rts) -> {row: (one-instance batch, exact cost)}, plus the batch run of all rows."""
    results = {}
    for m, n, rts in CASES:
        batch = small_batch(base_batch, m, n, rts, rows=_ALL_ROWS)
        results[m, n, rts] = (batch,) + run.solve_instances(batch, "exact", 1.0, 1)
    return results


def rows_of(results, rows):
    """The sub-batch of ``results``' batch at base rows ``rows`` and its exact costs."""
    batch, _, cost, _ = results
    index = np.array([_ALL_ROWS.index(r) for r in rows])
    return jax.tree_util.tree_map(lambda x: x[index], batch), cost[index]


def check_batch(batch, solution, cost):
    io.validate_solutions(batch, solution)
    recomputed = [float(evaluate(one(batch, b), one(solution, b))[0]) for b in range(len(cost))]
    # Both jitted, but XLA may round the float32 sums differently by an ulp.
    np.testing.assert_allclose(cost, recomputed, rtol=1e-6)


@pytest.mark.parametrize("m, n, rts", CASES)
def test_exact_batch_is_valid(exact_results, m, n, rts):
    batch, solution, cost, seconds = exact_results[m, n, rts]
    check_batch(batch, solution, cost)
    assert seconds.shape == (len(_ALL_ROWS),)
    assert np.all(seconds > 0)
    # The DP's own objective (arc sums) agrees with problem.evaluate.
    for b, graph in enumerate(modes.build_mode_graphs(batch)):
        assert exact.solve_graph(graph)[1] == pytest.approx(float(cost[b]), rel=1e-5)


METHODS = [("ortools", ortools_solver.SCALE), ("pyvrp", pyvrp_solver.SCALE)]


@pytest.mark.parametrize("method, scale", METHODS)
@pytest.mark.parametrize("m, n, rts", HEURISTIC_CASES)
def test_heuristics_reach_exact_optimum(exact_results, method, scale, m, n, rts):
    # One worker: solved in this process, one at a time (no pool start-up);
    # each search stops once it reaches the optimum, at the latest after 1 s.
    batch, optimum = rows_of(exact_results[m, n, rts], ROWS[method])
    solution, cost, seconds = run.solve_instances(batch, method, 1.0, 1, targets(optimum, n, m, scale))
    check_batch(batch, solution, cost)
    assert np.all(cost >= optimum - 1e-5)
    assert np.all(cost <= optimum + tolerance(n, m, scale)), (cost, optimum)
    assert seconds.shape == (2,) and np.all(seconds > 0)


@pytest.mark.parametrize("method, scale", METHODS)
def test_solvers_stop_at_the_target(exact_results, method, scale):
    # A limit far above what reaching the optimum takes (well under 1 s here).
    (batch, optimum), limit = rows_of(exact_results[3, 8, True], ROWS[method]), 30.0
    graph = modes.build_mode_graph(one(batch, 0))
    solver = {"ortools": ortools_solver, "pyvrp": pyvrp_solver}[method]
    began = time.perf_counter()
    routes = solver.solve_graph(graph, limit, target=float(targets(optimum[0], 8, 3, scale)))
    assert time.perf_counter() - began < limit / 3
    assert modes.route_cost(graph, routes) <= float(optimum[0]) + tolerance(8, 3, scale)


@pytest.mark.parametrize("method, scale", METHODS)
def test_process_pool(exact_results, method, scale):
    # The targets reach the workers: a 30 s limit, stopped at the optimum.
    batch, optimum = rows_of(exact_results[3, 7, False], ROWS[method])
    solution, cost, seconds = run.solve_instances(batch, method, 30.0, 2, targets(optimum, 7, 3, scale))
    check_batch(batch, solution, cost)
    assert np.all(cost <= optimum + tolerance(7, 3, scale)), (cost, optimum)
    assert np.all(seconds > 0) and np.all(seconds < 10.0)


def test_time_limit_is_honoured(exact_results):
    # The one test that runs the searches to their limit (no target): the
    # limit holds in the workers, and their start-up is not counted.
    for method, scale in METHODS:
        batch, optimum = rows_of(exact_results[3, 7, False], ROWS[method])
        solution, cost, seconds = run.solve_instances(batch, method, 1.0, 2)
        check_batch(batch, solution, cost)
        assert np.all(cost <= optimum + tolerance(7, 3, scale)), (method, cost, optimum)
        assert np.all(seconds > 0.9) and np.all(seconds < 5.0), (method, seconds)


def test_process_pool_streams_many_instances(base_batch):
    # More instances than the 2 per worker kept in flight; results stay in order.
    batch = small_batch(base_batch, 2, 6, False, count=_BASE_COUNT)
    solution, cost, seconds = run.solve_instances(batch, "exact", 1.0, 2)
    check_batch(batch, solution, cost)
    for b, graph in enumerate(modes.build_mode_graphs(batch)):
        assert exact.solve_graph(graph)[1] == pytest.approx(float(cost[b]), rel=1e-5)
    assert seconds.shape == (_BASE_COUNT,) and np.all(seconds > 0)


def test_solver_failure_names_the_instance(base_batch, monkeypatch):
    def fail(method, graph, seconds, target):
        raise RuntimeError("no feasible solution")

    monkeypatch.setattr(run, "solve_graph", fail)
    with pytest.raises(RuntimeError, match="exact failed on instance 0: no feasible solution"):
        run.solve_instances(small_batch(base_batch, 2, 4, True), "exact", 1.0, 1)


def test_ortools_first_solution_strategy(exact_results):
    batch, optimum = rows_of(exact_results[4, 6, False], ROWS["ortools"])
    graph = modes.build_mode_graph(one(batch, 0))
    target = float(targets(optimum[0], 6, 4, ortools_solver.SCALE))
    routes = ortools_solver.solve_graph(graph, 0.5, first_solution="PATH_CHEAPEST_ARC", target=target)
    modes.routes_to_decisions(graph, routes)  # valid
    assert modes.route_cost(graph, routes) >= float(optimum[0]) - 1e-5


# -------------------------------------------------------------- arguments


@pytest.mark.parametrize(
    "method, seconds, workers, message",
    [
        ("lkh", 1.0, 1, "unknown method"),
        ("ortools", 0.0, 1, "seconds"),
        ("ortools", -1.0, 1, "seconds"),
        ("ortools", math.nan, 1, "seconds"),
        ("ortools", math.inf, 1, "seconds"),
        ("ortools", "1", 1, "seconds"),
        ("ortools", 1.0, 0, "workers"),
        ("ortools", 1.0, 1.5, "workers"),
        ("ortools", 1.0, True, "workers"),
    ],
)
def test_solve_instances_refuses_bad_arguments(base_batch, method, seconds, workers, message):
    batch = small_batch(base_batch, 2, 4, True)
    with pytest.raises(ValueError, match=message):
        run.solve_instances(batch, method, seconds, workers)


def test_solve_instances_refuses_bad_targets(base_batch):
    batch = small_batch(base_batch, 2, 4, True)
    for bad in ([1.0], [1.0, math.nan], [[1.0, 2.0]]):
        with pytest.raises(ValueError, match="targets"):
            run.solve_instances(batch, "ortools", 1.0, 1, bad)


def test_solver_errors_are_reported(base_batch):
    graph = modes.build_mode_graph(one(small_batch(base_batch, 2, 4, True), 0))
    with pytest.raises(ValueError, match="unknown method"):
        run.solve_graph("lkh", graph, 1.0)
    for solver in (ortools_solver, pyvrp_solver):
        with pytest.raises(ValueError, match="seconds"):
            solver.solve_graph(graph, 0.0)


# ---------------------------------------------------------------- big maps


@pytest.fixture(scope="module")
def big_graph():
    inst = one(generator.make_test_set("m12_n180", count=1), 0)
    return inst, modes.build_mode_graph(inst)


def test_pyvrp_scale_finds_feasible_on_largest_map(big_graph):
    inst, graph = big_graph
    routes = pyvrp_solver.solve_graph(graph, 1.0)
    solution = modes.decisions_to_solution(modes.routes_to_decisions(graph, routes))
    io.validate_solutions(inst, solution)
    assert modes.route_cost(graph, routes) == pytest.approx(float(evaluate(inst, solution)[0]), rel=1e-5)


@pytest.mark.filterwarnings("ignore::pyvrp.exceptions.PenaltyBoundWarning")
def test_pyvrp_too_large_scale_is_reported(big_graph):
    # At 10^7 units per length PyVRP's capped load penalty is worth 0.01 length
    # units: it settles on overloaded routes, which must raise, not be returned.
    _, graph = big_graph
    with pytest.raises(RuntimeError, match="no feasible solution"):
        pyvrp_solver.solve_graph(graph, 1.0, scale=1e7)


def test_ortools_finds_feasible_on_largest_map(big_graph):
    inst, graph = big_graph
    routes = ortools_solver.solve_graph(graph, 2.0)
    solution = modes.decisions_to_solution(modes.routes_to_decisions(graph, routes))
    io.validate_solutions(inst, solution)
    # Never worse than where the search started.
    assert modes.route_cost(graph, routes) <= modes.route_cost(graph, ortools_solver.initial_routes(graph)) + 1e-9
