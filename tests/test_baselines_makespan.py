"""The classical baselines under the ``"makespan"`` objective (PROBLEM.md "Objective")."""

import itertools
import time

import jax
import numpy as np
import pytest

from armata_jax import generator, io, pipeline, problem
from armata_jax.baselines import exact, modes, ortools_solver, pyvrp_solver, run

evaluate = jax.jit(jax.vmap(problem.evaluate))
agent_costs = jax.jit(jax.vmap(lambda i, s: problem.agent_costs(i, s.area, s.corner, s.pattern)))


def one(tree, b):
    return jax.tree_util.tree_map(lambda x: x[b], tree)


def with_ready(batch, seed, scale=1.0):
    """``batch`` under ``"makespan"`` with ready times ``U[0, scale)``."""
    ready = np.random.default_rng(seed).uniform(0.0, scale, np.shape(batch.ready))
    return problem.with_objective(batch.replace(ready=np.asarray(ready, np.float32)), "makespan")


def brute_force(instance):
    """``(makespan, total)`` of the best plan of one instance by (makespan, total):
    every decision order (the round-robin order makes orders and per-agent
    routes one to one), each route with its cheapest modes by a DP."""
    n, m = int(instance.half_sizes.shape[0]), int(instance.agents.shape[0])
    table = problem.mode_table(instance)
    entry = np.asarray(table.entry, np.float64).reshape(n, 8, 2)
    exit_ = np.asarray(table.exit, np.float64).reshape(n, 8, 2)
    scan = np.asarray(table.scan, np.float64)
    agents, homes = np.asarray(instance.agents, np.float64), np.asarray(instance.homes, np.float64)
    goes_home = bool(instance.return_to_start)
    perms = np.array(list(itertools.permutations(range(n))))
    tours = np.zeros((len(perms), m))
    for a in range(m):
        route = perms[:, a::m]
        if route.shape[1] == 0:
            tours[:, a] = np.linalg.norm(agents[a] - homes[a]) if goes_home else 0.0
            continue
        first = route[:, 0]
        best = np.linalg.norm(entry[first] - agents[a], axis=-1) + scan[first][:, None]  # (P, 8)
        for i in range(1, route.shape[1]):
            prev, here = route[:, i - 1], route[:, i]
            hop = np.linalg.norm(exit_[prev][:, :, None] - entry[here][:, None], axis=-1)  # (P, 8, 8)
            best = np.min(best[:, :, None] + hop, axis=1) + scan[here][:, None]
        if goes_home:
            best = best + np.linalg.norm(exit_[route[:, -1]] - homes[a], axis=-1)
        tours[:, a] = best.min(axis=1)
    span = np.max(np.asarray(instance.ready, np.float64) + tours, axis=1)
    total = tours.sum(axis=1)
    least = span.min()
    return float(least), float(total[span <= least + 1e-9].min())


def solve_batch(batch, method, seconds):
    """``run.solve_instances`` in this process, checked: valid plans of the
    round-robin counts whose reported costs are ``problem.evaluate``'s.
    Returns ``(solution, total, makespan)``."""
    solution, cost, wall = run.solve_instances(batch, method, seconds, 1)
    io.validate_solutions(batch, solution)
    n, m = batch.half_sizes.shape[-1], batch.agents.shape[-2]
    assert np.all(np.asarray(solution.agent) == np.arange(n) % m)
    total, span = (np.asarray(x, np.float64) for x in evaluate(batch, solution))
    np.testing.assert_allclose(cost, total, rtol=1e-6)
    tours = np.asarray(agent_costs(batch, solution), np.float64)
    np.testing.assert_allclose(span, np.max(np.asarray(batch.ready) + tours, axis=1), rtol=1e-6)
    assert wall.shape == (batch.half_sizes.shape[0],) and np.all(wall > 0)
    return solution, total, span


@pytest.fixture(scope="module")
def maps():
    """(m, n) -> a generated batch of 8 maps (each (m, n) compiles the generator once)."""
    cache = {}

    def get(m, n, seed=3, return_to_start=True):
        if (m, n, seed, return_to_start) not in cache:
            cache[m, n, seed, return_to_start] = generator.generate_batch(
                jax.random.PRNGKey(seed), m, n, 8, return_to_start=return_to_start)
        return cache[m, n, seed, return_to_start]

    return get


# ------------------------------------------------------------------ exact


@pytest.mark.parametrize("m, n, return_to_start", [(2, 5, True), (3, 6, False), (2, 7, True), (3, 8, True),
                                                   (2, 8, False), (3, 2, True)])
def test_exact_makespan_matches_brute_force(maps, m, n, return_to_start):
    base = maps(3, 8, return_to_start=return_to_start)
    cut = problem.cut_instance(base, n, m)
    batch = with_ready(jax.tree_util.tree_map(lambda x: x[:2], cut), seed=m * 10 + n, scale=0.8)
    solution, total, span = solve_batch(batch, "exact", 1.0)
    sum_solution, sum_total, sum_span = solve_batch(problem.with_objective(batch, "sum"), "exact", 1.0)
    for b in range(2):
        least, tie = brute_force(one(batch, b))
        assert span[b] == pytest.approx(least, abs=1e-5)
        assert total[b] == pytest.approx(tie, abs=1e-5)
        # The sum's optimum flies no more, and finishes no sooner.
        assert sum_total[b] <= total[b] + 1e-5
        assert sum_span[b] >= span[b] - 1e-5
    # The DP's own total agrees with problem.evaluate.
    for b, graph in enumerate(modes.iter_mode_graphs(batch)):
        assert graph.objective == "makespan"
        assert exact.solve_graph(graph)[1] == pytest.approx(total[b], rel=1e-5)


def test_exact_makespan_beats_sum_somewhere(maps):
    # Random ready times: the sum's optimum is not the makespan's on most maps.
    batch = with_ready(problem.cut_instance(maps(3, 8), 8, 3), seed=1)
    _, total, span = solve_batch(batch, "exact", 1.0)
    _, sum_total, sum_span = solve_batch(problem.with_objective(batch, "sum"), "exact", 1.0)
    assert np.all(span <= sum_span + 1e-5) and np.all(total >= sum_total - 1e-5)
    assert np.sum(span < sum_span - 1e-3) >= 2, (span, sum_span)


# ------------------------------------------------------------ heuristics

SOLVERS = ("ortools", "pyvrp")


@pytest.fixture(scope="module")
def medium(maps):
    """Six (3, 15) maps with random ready times, each solver under both objectives at 0.5 s."""
    batch = with_ready(jax.tree_util.tree_map(lambda x: x[:6], maps(3, 15)), seed=5)
    return batch, {(method, objective): solve_batch(problem.with_objective(batch, objective), method, 0.5)
                   for method in SOLVERS for objective in problem.OBJECTIVES}


@pytest.mark.parametrize("method", SOLVERS)
def test_heuristics_makespan_no_worse_than_sum(medium, method):
    batch, results = medium
    _, _, span = results[method, "makespan"]
    _, _, sum_span = results[method, "sum"]
    # The sum's plans, scored by the makespan with the same ready times.
    assert span.mean() <= sum_span.mean(), (span, sum_span)


@pytest.mark.parametrize("method", SOLVERS)
def test_heuristics_makespan_near_exact(maps, method):
    batch = with_ready(jax.tree_util.tree_map(lambda x: x[:4], problem.cut_instance(maps(3, 9, seed=4), 9, 3)),
                       seed=6)
    _, _, optimum = solve_batch(batch, "exact", 1.0)
    _, _, span = solve_batch(batch, method, 0.5)
    assert np.all(span >= optimum - 1e-4)
    assert span.mean() <= 1.05 * optimum.mean(), (span, optimum)


@pytest.mark.parametrize("method", ("exact",) + SOLVERS)
def test_ready_is_honoured(maps, method):
    # Agent 0 is free late, so it finishes last: a plan that knows it gives
    # agent 0 a short route (its count is fixed) and finishes sooner than one
    # made as if every agent were free at 0.
    n = 9 if method == "exact" else 12
    base = jax.tree_util.tree_map(lambda x: x[:4], problem.cut_instance(maps(3, 12, seed=8), n, 3))
    ready = np.zeros(np.shape(base.ready), np.float32)
    ready[:, 0] = 3.0
    late = problem.with_objective(base.replace(ready=ready), "makespan")
    solution, _, span = solve_batch(late, method, 0.5)
    blind_solution, _, _ = solve_batch(problem.with_objective(base, "makespan"), method, 0.5)
    blind_span = np.asarray(evaluate(late, blind_solution)[1], np.float64)
    tours = np.asarray(agent_costs(late, solution), np.float64)
    np.testing.assert_allclose(span, 3.0 + tours[:, 0], rtol=1e-6)
    if method == "exact":
        assert np.all(span <= blind_span + 1e-5)
    assert span.mean() < blind_span.mean() - 0.05, (span, blind_span)


@pytest.mark.parametrize("method", SOLVERS)
def test_makespan_target_stops_early(maps, method):
    # A target any plan reaches: the search stops at its first plans, long before the limit.
    graph = next(modes.iter_mode_graphs(with_ready(problem.cut_instance(maps(3, 15), 15, 3), seed=2)))
    solver = {"ortools": ortools_solver, "pyvrp": pyvrp_solver}[method]
    began = time.perf_counter()
    routes = solver.solve_graph(graph, 20.0, target=100.0)
    assert time.perf_counter() - began < 5.0
    modes.routes_to_decisions(graph, routes)  # valid


def test_pyvrp_lower_bound_is_below_the_optimum(maps):
    batch = with_ready(problem.cut_instance(maps(3, 8), 8, 3), seed=9)
    _, _, optimum = solve_batch(batch, "exact", 1.0)
    for b, graph in enumerate(modes.iter_mode_graphs(batch)):
        assert pyvrp_solver.makespan_lower_bound(graph) <= optimum[b] + 1e-6


def test_ortools_span_weight_dominates_the_total(maps):
    # One unit of makespan outweighs the largest total a plan can have.
    graph = next(modes.iter_mode_graphs(with_ready(problem.cut_instance(maps(3, 15), 15, 3), seed=2)))
    worst = sum(float(np.max(graph.start)) + float(np.max(graph.arc)) * (c - 1) + float(np.max(graph.end))
                for c in graph.counts)
    assert ortools_solver.span_coefficient(graph) > worst * ortools_solver.SCALE


def test_pipeline_follows_the_objective(maps):
    # The `pyvrp:S` method of the public pipeline reads the instances' objective.
    batch = with_ready(jax.tree_util.tree_map(lambda x: x[:2], problem.cut_instance(maps(3, 12, seed=8), 12, 3)),
                       seed=4, scale=1.5)
    solved = pipeline.solve("pyvrp:0.3", batch)
    blind = pipeline.solve("pyvrp:0.3", problem.with_objective(batch, "sum"))
    total, span = (np.asarray(x, np.float64) for x in evaluate(batch, solved.solution))
    np.testing.assert_allclose(np.asarray(solved.cost), total, rtol=1e-6)
    blind_span = np.asarray(evaluate(batch, blind.solution)[1], np.float64)
    assert span.mean() < blind_span.mean(), (span, blind_span)


def test_runner_reports_both_figures(maps, tmp_path, capsys):
    batch = with_ready(jax.tree_util.tree_map(lambda x: x[:2], problem.cut_instance(maps(3, 8), 8, 3)), seed=7)
    path = tmp_path / "maps.npz"
    io.save_instances(path, batch)
    out = tmp_path / "plans.npz"
    assert run.main(["--instances", str(path), "--method", "exact", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "(makespan)" in printed and "mean makespan" in printed
    solution, cost, _ = io.load_solutions(out)
    total, span = (np.asarray(x, np.float64) for x in evaluate(batch, solution))
    np.testing.assert_allclose(cost, total, rtol=1e-6)
    np.testing.assert_allclose(io.stored_makespan(out), span, rtol=1e-6)
    _, _, optimum = solve_batch(batch, "exact", 1.0)
    np.testing.assert_allclose(span, optimum, rtol=1e-6)
