"""PyVRP baseline (PyVRP 0.14, ``pyvrp.Model``).

The model, on a :class:`~armata_jax.baselines.modes.ModeGraph`:

- a depot at each agent's start; with ``return_to_start`` false, one more
  depot, a dummy end shared by all agents and reached at zero cost (open
  tours); on closed tours where some home differs from its start, a depot at
  each agent's home;
- one vehicle type per agent (one vehicle), starting at its depot and ending
  there, at its home depot or at the dummy end;
- one client per mode (delivery 1, not required on its own) and one required
  client group per area holding its modes: PyVRP's groups are mutually
  exclusive, so exactly one mode of every area is visited;
- vehicle capacity ``counts[a]``. Capacity only bounds an agent's areas from
  above, but a feasible solution visits all ``n`` groups and
  ``sum(counts) == n``, so every agent covers exactly ``counts[a]`` areas
  (checked again on the result);
- the asymmetric distance ``u -> v`` is ``|exit(u) - entry(v)| + scan(v)``
  (plus the flight home on arcs into an agent's own end depot), durations 0;
  an agent with no area has no route in PyVRP's solution, so its ``idle``
  cost is taken off a ``target``;
- search until the time limit or, given a ``target`` cost, until the best
  feasible solution reaches it (a PyVRP stopping criterion).

Under the ``"makespan"`` objective: PyVRP has no min-max objective, so this
is a workaround. A per-vehicle distance bound (``VehicleType.max_distance``,
``D - ready[a]`` for agent ``a``) turns "makespan at most ``D``" into a
constraint, and ``D`` is bisected: a first, unbounded search gives a plan and
an upper bound (its makespan), :func:`makespan_lower_bound` a lower one; each
search at the midpoint starts from the best plan so far, and one that finds a
plan within the bound lowers the upper bound (to that plan's makespan),
one that finds none in its share of the time raises the lower bound (a
heuristic verdict: if a later plan beats it, the lower bound drops again).
The plan kept is the best by ``(makespan, total)`` of the mode graph's arc
sums; within a bound PyVRP minimises the total, the tie-break.

The full distance matrix is set explicitly, entry by entry, as one numpy
array on the model's ``ProblemData`` (``data.replace``): equivalent to an
``add_edge`` per pair, without building millions of ``Edge`` objects.

Scaling, :data:`SCALE` = ``10^4`` integer units per unit of length. PyVRP
searches infeasible space with a penalty per unit of excess load that starts
at 50 000 and is capped at ``PenaltyParams.max_penalty`` = 100 000 (in
distance units). At scale ``S`` one area too many on an agent therefore costs
at most ``10^5 / S`` units of length, and that must outweigh what the
overload can save (up to a few length units: an arc is at most
``sqrt(2) + 0.42``). At ``10^4`` the penalty is 5-10 length units, safely
above any saving. Measured on the first two ``m12_n180`` maps with 1-2 s:
``10^3 .. 10^5`` always feasible, ``10^6`` still feasible but PyVRP warns that
the penalty hit its cap, ``10^7 .. 10^9`` never feasible (excess load 50-90).
``10^4`` rounds each arc by at most ``0.5e-4``, i.e. at most ``(n + m) * 0.5e-4``
per solution (about 0.01 on ``m12_n180``, whose costs are about 46).
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from armata_jax import checks
from armata_jax.baselines.modes import ModeGraph, Routes, route_rank, scale_costs

__all__ = ["SCALE", "makespan_lower_bound", "solve_graph", "solve"]

SCALE = 10_000
# Under "makespan": the bisection's searches after the first, unbounded one
# (the time is shared among them: the first gets 1 / (1 + steps), each later
# one an equal share of what is left), the gap at which it stops (relative to
# the makespan) and the least time worth a search.
BISECTION_STEPS = 8
BISECTION_TOLERANCE = 1e-4
MIN_STEP_SECONDS = 0.01


_INT_MAX = np.iinfo(np.int64).max


class _CostAtMost:
    """PyVRP stopping criterion: a feasible best solution of cost at most ``bound``
    (PyVRP passes ``INT_MAX`` while the best solution is infeasible)."""

    def __init__(self, bound: float):
        self.bound = bound

    def __call__(self, best_cost: int) -> bool:
        return best_cost < _INT_MAX and best_cost <= self.bound


def _problem_data(graph: ModeGraph, scale: float):
    """The ``pyvrp.ProblemData`` of the module docstring's model."""
    import pyvrp

    k, m = graph.num_modes, graph.num_agents
    open_end = not graph.return_to_start
    model = pyvrp.Model()
    # Location order = matrix order: agent depots, [dummy end | home depots], modes.
    depots = [model.add_depot(model.add_location(float(x), float(y))) for x, y in graph.agents_xy]
    if open_end:
        ends = [model.add_depot(model.add_location(0.0, 0.0))] * m
    elif graph.homes_apart:
        ends = [model.add_depot(model.add_location(float(x), float(y))) for x, y in graph.homes_xy]
    else:
        ends = depots
    mode_locations = [model.add_location(float(x), float(y)) for x, y in graph.entry_xy]
    groups = [model.add_client_group(required=True) for _ in range(graph.num_areas)]
    for v in range(k):
        # required=False: PyVRP requires that of members of a mutually exclusive group.
        model.add_client(mode_locations[v], delivery=1, required=False, group=groups[int(graph.area[v])])
    for a in range(m):
        model.add_vehicle_type(
            num_available=1,
            capacity=int(graph.counts[a]),
            start_depot=depots[a],
            end_depot=ends[a],
        )

    first = m + (1 if open_end else m if graph.homes_apart else 0)  # location index of mode 0
    size = first + k
    # Arcs no route uses (between depots, into another agent's depot) get a
    # large finite cost, well below PyVRP's MAX_VALUE.
    big = int(100 * scale * (graph.num_areas + m + 1))
    distance = np.full((size, size), big, np.int64)
    distance[first:, first:] = scale_costs(graph.arc, scale)
    distance[:m, first:] = scale_costs(graph.start, scale)
    if open_end:
        distance[:, m] = 0  # everything -> dummy end
    else:
        home = m if graph.homes_apart else 0
        distance[first:, home : home + m] = scale_costs(graph.end, scale)
    np.fill_diagonal(distance, 0)
    return model.data().replace(distance_matrices=[distance], duration_matrices=[np.zeros_like(distance)])


def _routes(graph: ModeGraph, best) -> Routes:
    """Per-agent mode routes of a PyVRP solution (an agent without a route has none)."""
    routes: Routes = [[] for _ in range(graph.num_agents)]
    for route in best.routes():
        # Client activities' idx() is the client index, i.e. the mode index.
        routes[route.vehicle_type()] = [int(act.idx) for act in route if act.is_client()]
    return routes


def _check_feasible(best, seconds: float) -> None:
    if not (best.is_feasible() and best.is_complete()):
        raise RuntimeError(
            f"PyVRP found no feasible solution in {seconds} s (feasible={best.is_feasible()}, "
            f"missing groups={best.num_missing_groups()}, excess load={best.excess_load()})"
        )


def solve_graph(
    graph: ModeGraph, seconds: float, scale: float = SCALE, seed: int = 0, target: float | None = None
) -> Routes:
    """Routes (per agent, mode indices in visiting order) found within ``seconds``
    (model building included), with PyVRP's random seed ``seed``, under
    ``graph.objective`` (``"makespan"``: :func:`_bisect_makespan`).

    ``target``: stop early once the best feasible solution costs at most
    ``target`` as PyVRP measures it (its integer cost ``<= target * scale``;
    under ``"makespan"``, once a plan's makespan is at most ``target``);
    ``None`` (default): search until ``seconds``.
    Raises ``RuntimeError`` when PyVRP's best solution is infeasible or incomplete.
    """
    checks.require("pyvrp", "eval", "the PyVRP baseline")
    import pyvrp
    from pyvrp.stop import MaxRuntime, MultipleCriteria

    began = time.perf_counter()
    if not seconds > 0:
        raise ValueError(f"seconds must be positive, got {seconds!r}")
    data = _problem_data(graph, scale)
    if graph.objective == "makespan":
        return _bisect_makespan(graph, data, scale, seconds, began, seed, target)

    # The limit covers building the model too, as for OR-Tools.
    remaining = max(1e-3, seconds - (time.perf_counter() - began))
    stop = MaxRuntime(remaining)
    if target is not None:
        idle = sum(float(graph.idle[a]) for a in range(graph.num_agents) if graph.counts[a] == 0)
        stop = MultipleCriteria([stop, _CostAtMost((target - idle) * scale)])
    best = pyvrp.solve(data, stop=stop, seed=seed, collect_stats=False, display=False).best
    _check_feasible(best, seconds)
    return _routes(graph, best)


def makespan_lower_bound(graph: ModeGraph) -> float:
    """A makespan no plan of ``graph`` beats: each agent with areas flies at
    least into one mode, one without flies its idle flight, and the agents
    with areas share at least one entry (flight and scan) per area."""
    active = np.asarray(graph.counts) > 0
    own = np.where(active, graph.ready + (np.min(graph.start, axis=1) if graph.num_modes else 0.0),
                   graph.ready + graph.idle)
    # The cheapest way into each mode: from an agent's start, or from another area's exit.
    other = graph.area[:, None] != graph.area[None, :]
    into = np.minimum(np.min(graph.start, axis=0), np.min(np.where(other, graph.arc, np.inf), axis=0))
    per_area = np.full(graph.num_areas, np.inf)
    np.minimum.at(per_area, graph.area, into)
    shared = (float(np.sum(graph.ready[active])) + float(np.sum(per_area))) / max(1, int(np.sum(active)))
    return float(max(np.max(own), shared))


def _bisect_makespan(graph: ModeGraph, data, scale: float, seconds: float, began: float, seed: int,
                     target: float | None) -> Routes:
    """The best plan by ``(makespan, total)`` of a bisection on a per-agent
    distance bound ``D - ready[a]`` (module docstring), within ``seconds`` of
    ``began``."""
    import pyvrp
    from pyvrp.exceptions import PenaltyBoundWarning
    from pyvrp.stop import MaxRuntime

    def left() -> float:
        return seconds - (time.perf_counter() - began)

    def search(bounded, share: float, initial=None):
        stop = MaxRuntime(max(1e-3, share))
        with warnings.catch_warnings():
            # A bound below every plan drives the distance penalty to its cap: an expected verdict here.
            warnings.simplefilter("ignore", PenaltyBoundWarning)
            return pyvrp.solve(bounded, stop=stop, seed=seed, collect_stats=False, display=False,
                               initial_solution=initial).best

    # Unbounded first: a feasible plan, and so an upper bound on the makespan.
    first = search(data, left() / (1 + BISECTION_STEPS))
    _check_feasible(first, seconds)
    best, best_rank = first, route_rank(graph, _routes(graph, first))
    proven = makespan_lower_bound(graph)
    high, low = best_rank[0], proven
    steps = 0
    while (left() > MIN_STEP_SECONDS and high - low > BISECTION_TOLERANCE * high
           and (target is None or high > target)):
        bound = 0.5 * (low + high)
        # Integer bounds rounded down: a route within one is within ``bound``
        # up to the rounding of its arcs.
        limits = np.floor((bound - graph.ready) * scale).astype(np.int64)
        vehicles = [vt.replace(max_distance=int(max(0, limits[a]))) if graph.counts[a] else vt
                    for a, vt in enumerate(data.vehicle_types())]
        bounded = data.replace(vehicle_types=vehicles)
        # The incumbent, rebuilt on the bounded data, is where the search starts.
        initial = pyvrp.Solution(bounded, [pyvrp.Route(bounded, [int(act.idx) for act in r if act.is_client()],
                                                        r.vehicle_type()) for r in best.routes()])
        share = left() / max(1, BISECTION_STEPS - steps)
        found = search(bounded, share, initial)
        steps += 1
        if found.is_feasible() and found.is_complete():
            rank = route_rank(graph, _routes(graph, found))
            if rank < best_rank:
                best, best_rank = found, rank
            improved, high = high - rank[0], min(bound, rank[0])
            if high <= low:  # an earlier "none" was wrong: look as far below as this plan gained
                low = max(proven, high - improved)
        else:  # no plan within the bound found in its share: taken as none
            low = bound
    return _routes(graph, best)


def solve(instance, seconds: float, seed: int = 0, target: float | None = None):
    """``(problem.Solution, cost)`` of one unpadded instance; the cost is
    ``problem.evaluate``'s. ``target`` as in :func:`solve_graph`."""
    from armata_jax.baselines.modes import build_mode_graph, decisions_to_solution, evaluate_cost, routes_to_decisions

    graph = build_mode_graph(instance)
    routes = solve_graph(graph, seconds, seed=seed, target=target)
    solution = decisions_to_solution(routes_to_decisions(graph, routes))
    return solution, float(evaluate_cost(instance, solution))
