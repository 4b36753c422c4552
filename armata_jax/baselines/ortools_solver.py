"""OR-Tools routing baseline (``ortools.constraint_solver.pywrapcp``).

The model, on a :class:`~armata_jax.baselines.modes.ModeGraph`:

- nodes ``0..K-1`` are the modes, ``K..K+m-1`` the agents' starts, and, when
  ``return_to_start`` is false, node ``K+m`` is one dummy end shared by all
  vehicles, reached at zero cost from everywhere (an open tour); on closed
  tours where some home differs from its start, nodes ``K+m..K+2m-1`` are the
  agents' homes;
- vehicle ``a`` starts at node ``K+a`` and ends there (closed tours, homes at
  the starts), at its home node ``K+m+a`` (closed tours, homes apart; the arc
  from its start costs ``idle[a]``, an agent with no area) or at the dummy end;
- per area a mandatory disjunction over its modes (no penalty: OR-Tools then
  makes exactly one of them active, so every area is covered once);
- a counting dimension (demand 1 per mode, vehicle capacity ``counts[a]``, the
  cumul at each vehicle's end fixed to ``counts[a]``) enforces the round-robin
  per-agent counts exactly;
- the arc cost ``u -> v`` is ``|exit(u) - entry(v)| + scan(v)`` (plus the flight
  home on arcs into a start node), registered with ``RegisterTransitMatrix``
  (available in OR-Tools 9.15; it is node-indexed and evaluated in C++, so no
  Python callback runs during search).

Under the ``"makespan"`` objective a ``distance`` dimension accumulates the
same arc costs, each vehicle's start cumul fixed to its ``ready[a]``, so the
cumul at a vehicle's end is when it finishes. Its global span cost (the
latest end cumul, the makespan, minus the earliest start cumul, a constant)
is weighted by :func:`span_coefficient`, more than any total can be, so the
makespan comes first and the arc costs (the total) only break ties. Weaker
weights trade makespan for total: on six ``(5, 40)`` maps at 1 s, weights
10, 100 and 1000 gave mean makespans 3.48, 3.49 and 3.52 against 3.39.

Costs are integers: :data:`SCALE` units per unit of length (rounded). OR-Tools
works in int64 and guided local search has no penalty cap, so a fine scale
costs nothing: with ``10^6`` the rounding error is at most ``0.5e-6`` per arc
and the largest tour sums stay far below int64 range; so does the weighted
span (below ``10^17`` on ``m12_n180``; the dimension's capacity bounds it).

Search: guided local search until the time limit (or, given a ``target``
cost, until a solution reaches it: an at-solution callback ends the search),
started from :func:`initial_routes` (round-robin cheapest arc, always
feasible): OR-Tools' own first-solution strategies find none under the exact
per-vehicle counts on larger maps, and where one does, the search ends no
better (docs/measurements.md). One can still be tried first through
``first_solution``. Guided local search is slow to settle on this model: even
on small maps give it seconds, not tenths, to reach the optimum.
"""

from __future__ import annotations

import time

import numpy as np

from armata_jax import checks
from armata_jax.baselines.modes import ModeGraph, Routes, scale_costs

__all__ = ["SCALE", "initial_routes", "span_coefficient", "solve_graph", "solve"]

SCALE = 1_000_000
FIRST_SOLUTION = None
# The least time the start-routes fallback gets (seconds), even past the limit.
MIN_FALLBACK_SECONDS = 0.05


def _end_nodes(graph: ModeGraph) -> list[int]:
    """The node each vehicle ends at (module docstring)."""
    k, m = graph.num_modes, graph.num_agents
    if not graph.return_to_start:
        return [k + m] * m
    return [k + (m if graph.homes_apart else 0) + a for a in range(m)]


def _node_matrix(graph: ModeGraph, scale: float) -> np.ndarray:
    """The (nodes, nodes) int64 arc-cost matrix described in the module docstring."""
    k, m = graph.num_modes, graph.num_agents
    open_end = not graph.return_to_start
    ends = _end_nodes(graph)
    size = max(k + m, max(ends) + 1)
    # Arcs that no route can use (into another agent's start, out of the end)
    # keep a large cost rather than 0 so they never look attractive.
    big = int(4 * scale * (graph.num_areas + m + 1) * 10)
    matrix = np.full((size, size), big, np.int64)
    matrix[:k, :k] = scale_costs(graph.arc, scale)
    matrix[k : k + m, :k] = scale_costs(graph.start, scale)
    if open_end:
        matrix[:, k + m] = 0  # modes and starts -> dummy end
    else:
        matrix[:k, ends] = scale_costs(graph.end, scale)
        if graph.homes_apart:
            matrix[np.arange(k, k + m), ends] = scale_costs(graph.idle, scale)
    np.fill_diagonal(matrix, 0)  # start -> itself: an agent with no areas (closed tours, homes at the starts)
    return matrix


def _longest_tour(graph: ModeGraph, scale: float) -> int:
    """An upper bound of any one tour in integer units: its arcs, each at most
    the longest arc that a route can take."""
    longest = max(float(np.max(graph.start)), float(np.max(graph.arc)) if graph.num_modes else 0.0,
                  float(np.max(graph.end)), float(np.max(graph.idle)))
    return int(np.ceil(longest * scale)) * (max(graph.counts) + 1)


def span_coefficient(graph: ModeGraph, scale: float = SCALE) -> int:
    """The weight of one integer unit of makespan: more than the total of all
    tours can be, so a shorter makespan always wins (ties: the smaller total)."""
    return _longest_tour(graph, scale) * graph.num_agents + 1


def initial_routes(graph: ModeGraph) -> Routes:
    """A feasible start: decisions in round-robin order, each the cheapest arc.

    Each decision, in the order of ``graph.decisions``, gives its agent the
    free mode (of a not yet covered area) with the cheapest arc from where the
    agent is, so every agent gets exactly its count.
    """
    m = graph.num_agents
    free = np.ones(graph.num_areas, bool)
    routes: Routes = [[] for _ in range(m)]
    for _, a in sorted((t, a) for a, steps in enumerate(graph.decisions) for t in steps):
        row = graph.start[a] if not routes[a] else graph.arc[routes[a][-1]]
        v = int(np.argmin(np.where(free[graph.area], row, np.inf)))
        routes[a].append(v)
        free[graph.area[v]] = False
    return routes


def solve_graph(
    graph: ModeGraph,
    seconds: float,
    scale: float = SCALE,
    first_solution: str | None = FIRST_SOLUTION,
    target: float | None = None,
) -> Routes:
    """Routes (per agent, mode indices in visiting order) found within ``seconds``
    (model building included).

    ``first_solution`` names an OR-Tools ``FirstSolutionStrategy`` to try
    first; when it is ``None`` (default) or fails, the search starts from
    :func:`initial_routes` with the time left. ``target``: stop early once a
    solution costs at most ``target`` as OR-Tools measures it (its integer
    cost ``<= target * scale``; under ``"makespan"`` its makespan, the latest
    end cumul); ``None`` (default): search until ``seconds``.
    Raises ``RuntimeError`` when OR-Tools returns no solution.
    """
    checks.require("ortools", "eval", "the OR-Tools baseline")
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    began = time.perf_counter()
    if not seconds > 0:
        raise ValueError(f"seconds must be positive, got {seconds!r}")
    k, m = graph.num_modes, graph.num_agents
    matrix = _node_matrix(graph, scale)
    starts = [k + a for a in range(m)]
    ends = _end_nodes(graph)
    manager = pywrapcp.RoutingIndexManager(matrix.shape[0], m, starts, ends)
    routing = pywrapcp.RoutingModel(manager)

    transit = routing.RegisterTransitMatrix(matrix.tolist())
    routing.SetArcCostEvaluatorOfAllVehicles(transit)

    span_dim = None
    if graph.objective == "makespan":
        # Slack 0: a vehicle's end cumul is its ready time plus its tour. The
        # capacity bounds the latest finish, so the weighted span stays in int64.
        ready = scale_costs(graph.ready, scale)
        routing.AddDimension(transit, 0, int(np.max(ready)) + _longest_tour(graph, scale), False, "distance")
        span_dim = routing.GetDimensionOrDie("distance")
        for a in range(m):
            span_dim.CumulVar(routing.Start(a)).SetValue(int(ready[a]))
        span_dim.SetGlobalSpanCostCoefficient(span_coefficient(graph, scale))

    demand = [1] * k + [0] * (matrix.shape[0] - k)
    count = routing.RegisterUnaryTransitVector(demand)
    routing.AddDimensionWithVehicleCapacity(count, 0, list(graph.counts), True, "count")
    count_dim = routing.GetDimensionOrDie("count")
    for a in range(m):
        count_dim.CumulVar(routing.End(a)).SetRange(graph.counts[a], graph.counts[a])

    for group in graph.modes_of_area():
        # No penalty: a mandatory disjunction, exactly one mode active.
        routing.AddDisjunction([manager.NodeToIndex(int(v)) for v in group])

    if target is not None:
        bound = target * scale

        def reached() -> bool:  # the solution just accepted is within the target
            if span_dim is None:
                return routing.CostVar().Value() <= bound
            return max(span_dim.CumulVar(routing.End(a)).Value() for a in range(m)) <= bound

        def stop_at_target():  # called at every solution the search accepts
            if reached():
                routing.solver().FinishCurrentSearch()

        routing.AddAtSolutionCallback(stop_at_target)

    params = pywrapcp.DefaultRoutingSearchParameters()
    if first_solution is not None:
        params.first_solution_strategy = getattr(routing_enums_pb2.FirstSolutionStrategy, first_solution)
    params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    params.time_limit.FromNanoseconds(max(1, int(seconds * 1e9)))
    solution = None
    if first_solution is not None:
        solution = routing.SolveWithParameters(params)
    if solution is None:
        # With (almost) nothing left OR-Tools cannot even accept the start routes:
        # give the fallback a floor, so that tiny limits still return a solution.
        remaining = max(seconds - (time.perf_counter() - began), MIN_FALLBACK_SECONDS)
        params.time_limit.FromNanoseconds(int(remaining * 1e9))
        start = [[manager.NodeToIndex(v) for v in route] for route in initial_routes(graph)]
        routing.CloseModelWithParameters(params)
        initial = routing.ReadAssignmentFromRoutes(start, True)
        if initial is None:
            raise RuntimeError("OR-Tools rejected the initial routes (this is a bug)")
        solution = routing.SolveFromAssignmentWithParameters(initial, params)
    if solution is None:
        raise RuntimeError(f"OR-Tools found no feasible solution (status {routing.status()})")

    routes: Routes = []
    for a in range(m):
        route, index = [], solution.Value(routing.NextVar(routing.Start(a)))
        while not routing.IsEnd(index):
            route.append(int(manager.IndexToNode(index)))
            index = solution.Value(routing.NextVar(index))
        routes.append(route)
    return routes


def solve(instance, seconds: float, target: float | None = None):
    """``(problem.Solution, cost)`` of one unpadded instance; the cost is
    ``problem.evaluate``'s. ``target`` as in :func:`solve_graph`."""
    from armata_jax.baselines.modes import build_mode_graph, decisions_to_solution, evaluate_cost, routes_to_decisions

    graph = build_mode_graph(instance)
    solution = decisions_to_solution(routes_to_decisions(graph, solve_graph(graph, seconds, target=target)))
    return solution, float(evaluate_cost(instance, solution))
