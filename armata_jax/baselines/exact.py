"""Exact solver for small maps: dynamic programming over subsets of areas.

For every agent ``a`` a Held-Karp recursion gives ``h_a(S)``, the cheapest tour
of ``a`` that covers exactly the area set ``S`` (any order, any modes), for every
``S`` of the size ``counts[a]`` that the round-robin order gives ``a``. A second
recursion over agents then splits the ``n`` areas into such sets:
``G_a(U) = min_{S ⊆ U, |S| = counts[a]} G_{a-1}(U \\ S) + h_a(S)``.

Under the ``"makespan"`` objective a set is still best flown by its cheapest
tour, so the split runs twice: first with ``max`` for ``+`` over
``ready[a] + h_a(S)``, which gives the least makespan ``D``, then as above over
the sets with ``ready[a] + h_a(S) <= D``: the least total among the plans of
makespan ``D`` (PROBLEM.md "Objective").

The work is about ``m * 2^n * n`` small numpy steps of ``n * Q^2`` (``Q <= 8``
modes per area) plus up to ``3^n`` (set, subset) pairs, as arrays, per split,
so maps are limited to :data:`MAX_AREAS` areas (well under a second there on
one core).
"""

from __future__ import annotations

import numpy as np

from armata_jax.baselines.modes import ModeGraph, Routes

__all__ = ["MAX_AREAS", "solve_graph", "solve"]

MAX_AREAS = 10


def _agent_tables(graph: ModeGraph, a: int, padded, arc4, size: int):
    """Held-Karp for agent ``a`` over subsets of up to ``size`` areas.

    Returns ``(best, parent)``: ``best[S, j, q]`` is the cheapest path from
    ``a``'s start covering ``S`` and ending in mode ``q`` of area ``j``;
    ``parent[S, j, q]`` the flat ``(i, p)`` before it (-1 for the first area).
    """
    n = graph.num_areas
    q_max = padded.shape[1]
    valid = padded >= 0
    start = np.where(valid, graph.start[a][np.maximum(padded, 0)], np.inf)  # (n, Q)
    best = np.full((1 << n, n, q_max), np.inf)
    parent = np.full((1 << n, n, q_max), -1, np.int64)
    for j in range(n):
        best[1 << j, j] = start[j]
    popcount = np.array([bin(s).count("1") for s in range(1 << n)])
    for s in np.nonzero((popcount >= 2) & (popcount <= size))[0]:
        s = int(s)
        for j in range(n):
            if not s >> j & 1:
                continue
            prev = best[s ^ (1 << j)]  # (n, Q); inf outside s ^ (1 << j)
            total = (prev[:, :, None] + arc4[:, :, j, :]).reshape(n * q_max, q_max)
            arg = np.argmin(total, axis=0)
            best[s, j] = total[arg, np.arange(q_max)]
            parent[s, j] = arg
    return best, parent


def solve_graph(graph: ModeGraph) -> tuple[Routes, float]:
    """Optimal routes (per agent, mode indices) of ``graph`` under its
    objective and their arc-sum total cost.

    Raises ``ValueError`` when the map has more than :data:`MAX_AREAS` areas.
    """
    n, m = graph.num_areas, graph.num_agents
    if n > MAX_AREAS:
        raise ValueError(f"the exact solver handles at most {MAX_AREAS} areas, got n={n}")
    groups = graph.modes_of_area()
    q_max = max(len(g) for g in groups)
    padded = np.full((n, q_max), -1, np.int64)
    for j, g in enumerate(groups):
        padded[j, : len(g)] = g
    valid = padded >= 0
    safe = np.maximum(padded, 0)
    # arc4[i, p, j, q]: mode p of area i -> mode q of area j; inf for padding.
    arc4 = graph.arc[safe[:, :, None, None], safe[None, None, :, :]]
    arc4 = np.where(valid[:, :, None, None] & valid[None, None, :, :], arc4, np.inf)

    full = (1 << n) - 1
    popcount = np.array([bin(s).count("1") for s in range(1 << n)])
    tours = []  # per agent: (cost (2^n,), last flat mode (2^n,), best, parent)
    for a in range(m):
        c = graph.counts[a]
        if c == 0:
            tours.append(None)
            continue
        best, parent = _agent_tables(graph, a, padded, arc4, c)
        end = np.where(valid, graph.end[safe, a], np.inf)  # (n, Q)
        closed = (best + end[None]).reshape(1 << n, n * q_max)
        closed[popcount != c] = np.inf
        last = np.argmin(closed, axis=1)
        tours.append((closed[np.arange(1 << n), last], last, best, parent))

    # cost[a][S]: agent a's cheapest tour over exactly S (inf where |S| is not
    # its count); an agent with no area has only S = 0, its idle flight.
    cost = []
    for a in range(m):
        if tours[a] is None:
            only = np.full(1 << n, np.inf)
            only[0] = graph.idle[a]
            cost.append(only)
        else:
            cost.append(tours[a][0])
    if graph.objective == "makespan":
        # Each agent's set is best flown by its cheapest tour, so the optimum is
        # the least makespan first, then the least total among the splits that
        # keep every agent within it.
        finish = [graph.ready[a] + cost[a] for a in range(m)]
        span, _ = _split(graph, finish, np.maximum, popcount, -np.inf)
        cost = [np.where(finish[a] <= span, cost[a], np.inf) for a in range(m)]
    total, choice = _split(graph, cost, np.add, popcount, 0.0)
    if not np.isfinite(total):
        raise RuntimeError("the exact solver found no solution (this is a bug)")

    routes: Routes = [[] for _ in range(m)]
    u = full
    for a in reversed(range(m)):
        if tours[a] is None:
            continue
        s = int(choice[a][u])
        _, last, best, parent = tours[a]
        flat = int(last[s])
        path = []
        subset = s
        while flat >= 0:
            j, q = divmod(flat, q_max)
            path.append(int(padded[j, q]))
            flat, subset = int(parent[subset, j, q]), subset ^ (1 << j)
        routes[a] = path[::-1]
        u ^= s
    return routes, float(total)


def _split(graph: ModeGraph, cost, combine, popcount, empty: float) -> tuple[float, list[np.ndarray]]:
    """Split the areas among agents, in agent order, into sets of their counts.

    ``cost[a]`` (2^n,) is agent ``a``'s value for each set, ``combine`` folds
    the agents' values (``np.add``: the total, ``np.maximum``: the makespan),
    ``empty`` is the fold of no agent. Returns the best fold over all areas
    and, per agent, the set it took for each set ``U`` covered up to it.
    """
    n, m = graph.num_areas, graph.num_agents
    full = (1 << n) - 1
    value = np.full(1 << n, np.inf)  # over the sets U covered so far
    value[0] = empty
    choice = []
    for a in range(m):
        took = np.zeros(1 << n, np.int64)
        if graph.counts[a] == 0:  # no areas: U stays, the agent's value is its idle flight
            value = combine(value, cost[a][0])
            choice.append(took)
            continue
        # Every (U, S) pair of disjoint sets, U ascending and S descending, so
        # that the first of equal folds wins as in a plain double loop.
        u = np.nonzero(value < np.inf)[0]
        s = np.nonzero((popcount == graph.counts[a]) & (cost[a] < np.inf))[0][::-1]
        pair_u, pair_s = (x.ravel() for x in np.meshgrid(u, s, indexing="ij"))
        disjoint = (pair_u & pair_s) == 0
        pair_u, pair_s = pair_u[disjoint], pair_s[disjoint]
        folded = combine(value[pair_u], cost[a][pair_s])
        union = pair_u | pair_s
        order = np.lexsort((folded, union))  # stable: by union, then fold, then pair order
        first = order[np.r_[True, union[order][1:] != union[order][:-1]]]
        value = np.full(1 << n, np.inf)
        value[union[first]] = folded[first]
        took[union[first]] = pair_s[first]
        choice.append(took)
    return float(value[full]), choice


def solve(instance):
    """Optimal ``problem.Solution`` of one unpadded instance under its
    objective and its ``problem.evaluate`` total cost.

    Raises ``ValueError`` when the map has more than :data:`MAX_AREAS` areas.
    """
    from armata_jax.baselines.modes import build_mode_graph, decisions_to_solution, evaluate_cost, routes_to_decisions

    if int(np.shape(instance.half_sizes)[-1]) > MAX_AREAS:
        raise ValueError(f"the exact solver handles at most {MAX_AREAS} areas, got n={np.shape(instance.half_sizes)[-1]}")
    graph = build_mode_graph(instance)
    routes, _ = solve_graph(graph)
    solution = decisions_to_solution(routes_to_decisions(graph, routes))
    return solution, float(evaluate_cost(instance, solution))
