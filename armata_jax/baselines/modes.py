"""The mode graph of one instance: the shared input of every classical baseline.

A *mode* of area ``j`` is a way to scan it: a start corner ``k`` and a pattern
``z``. When the lane count is odd both patterns exit at the same (diagonal)
corner, so the two modes are interchangeable and only ``z=0`` is kept; an area
therefore has 4 modes (odd ``L``) or 8 (even ``L``).

Costs fold the scan into the arc that enters a mode, so a route's cost is the
plain sum of its arcs (PROBLEM.md "Cost"):

- ``start[a, v] = |p0_a - entry(v)| + scan(area(v))``
- ``arc[u, v]   = |exit(u) - entry(v)| + scan(area(v))``
- ``end[u, a]   = |exit(u) - h_a|`` if ``return_to_start`` else ``0`` (``h_a``: agent ``a``'s home)
- ``idle[a]     = |p0_a - h_a|`` if ``return_to_start`` else ``0``: an agent with no area

that is, ``problem.decision_cost`` without the flight home (start, arc) and
``problem.home_flight`` (end) and ``problem.idle_costs`` (idle), on the modes
of ``problem.mode_table``; the round-robin order is ``problem.agent_decisions``. Costs are evaluated in
float32 like ``evaluate``.

A graph also carries its instance's ``objective`` and each agent's ``ready``:
:func:`route_rank` is what routes are ranked by, the total under ``"sum"``,
``(makespan, total)`` under ``"makespan"`` (PROBLEM.md "Objective").
Only the builders need JAX (imported lazily); a :class:`ModeGraph` holds plain
numpy arrays, so it can be pickled to worker processes that never load JAX.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Iterator, Sequence

import numpy as np

__all__ = [
    "ModeGraph",
    "build_mode_graph",
    "build_mode_graphs",
    "iter_mode_graphs",
    "unbatch",
    "route_cost",
    "routes_to_decisions",
    "decisions_to_solution",
    "evaluate_cost",
    "evaluate_costs",
    "route_tours",
    "route_rank",
    "scale_costs",
]

Routes = list[list[int]]


@dataclasses.dataclass(frozen=True)
class ModeGraph:
    """Modes and arc costs of one unpadded instance (float64 numpy arrays).

    Attributes:
      num_areas: ``n``.
      num_agents: ``m``.
      counts: (m,) areas each agent must cover, ``problem.areas_per_agent(n, m)``.
      decisions: per agent, its decisions ``t`` in order,
        ``problem.agent_decisions(n, m)`` (``len(decisions[a]) == counts[a]``).
      return_to_start: whether tours end at the agents' homes.
      area, corner, pattern: (K,) the area and (corner, pattern) of mode ``v``.
      start: (m, K) cost of agent ``a`` flying from its start into mode ``v``
        and scanning it.
      arc: (K, K) cost of flying from the exit of ``u`` into ``v`` and scanning
        ``v``. Arcs between modes of one area are never part of a valid route.
      end: (K, m) cost of flying from the exit of ``u`` to agent ``a``'s
        home (0 when ``return_to_start`` is false).
      idle: (m,) cost of agent ``a`` if it has no area: start to home (0
        when ``return_to_start`` is false).
      entry_xy: (K, 2) entry corner of each mode (for solvers that want coordinates).
      agents_xy: (m, 2) agent starts.
      homes_xy: (m, 2) agent homes.
      ready: (m,) when each agent is free to start (counts in the makespan only).
      objective: the instance's ``"sum"`` or ``"makespan"``.
    """

    num_areas: int
    num_agents: int
    counts: tuple[int, ...]
    decisions: tuple[tuple[int, ...], ...]
    return_to_start: bool
    area: np.ndarray
    corner: np.ndarray
    pattern: np.ndarray
    start: np.ndarray
    arc: np.ndarray
    end: np.ndarray
    idle: np.ndarray
    entry_xy: np.ndarray
    agents_xy: np.ndarray
    homes_xy: np.ndarray
    ready: np.ndarray
    objective: str

    @property
    def homes_apart(self) -> bool:
        """Whether a closed tour ends anywhere but its start (some home differs)."""
        return self.return_to_start and not np.array_equal(self.agents_xy, self.homes_xy)

    @property
    def num_modes(self) -> int:
        """``K``, the number of modes of all areas together."""
        return int(self.area.shape[0])

    def modes_of_area(self) -> list[np.ndarray]:
        """Per area, the indices of its modes (ascending)."""
        order = np.argsort(self.area, kind="stable")
        bounds = np.searchsorted(self.area[order], np.arange(self.num_areas + 1))
        return [order[bounds[j] : bounds[j + 1]] for j in range(self.num_areas)]


def unbatch(instances) -> list:
    """The instances of a batched ``problem.Instance`` (leading dim ``B``) as a list."""
    import jax

    count = int(np.shape(instances.half_sizes)[0])
    return [jax.tree_util.tree_map(lambda x, b=b: x[b], instances) for b in range(count)]


_RAW = None


def _raw_costs():
    """The jitted geometry of one instance over all ``8n`` (corner, pattern) pairs.

    Per instance rather than vmapped, so one compilation per ``(m, n)`` serves
    every batch size.

    Built lazily so that importing this module does not import JAX.
    """
    global _RAW
    if _RAW is None:
        import jax
        import jax.numpy as jnp

        from armata_jax import problem

        def raw(instance):
            table = problem.mode_table(instance)
            entry_v, exit_v = table.entry.reshape(-1, 2), table.exit.reshape(-1, 2)  # (8n, 2)
            scan_v = jnp.broadcast_to(table.scan[:, None, None], table.exit_corner.shape).reshape(-1)
            agents, homes = instance.agents, instance.homes

            def leg(origin):  # flight from origin (…, 1, 2) into each mode, and its scan
                return problem.decision_cost(origin, entry_v[None], scan_v[None], exit_v[None], origin, False)

            return {
                "exit_corner": table.exit_corner,
                "entry": entry_v,
                "agents": agents,
                "homes": homes,
                "arc": leg(exit_v[:, None, :]),
                "start": leg(agents[:, None, :]),
                "end": problem.home_flight(exit_v[:, None, :], homes[None, :, :], instance.return_to_start),
                "idle": problem.home_flight(agents, homes, instance.return_to_start),
            }

        _RAW = jax.jit(raw)
    return _RAW


def _check_batch(instances) -> None:
    if np.ndim(instances.half_sizes) != 2:
        raise ValueError(
            f"expected a batch of instances (half_sizes of shape (B, n)), got shape {np.shape(instances.half_sizes)}"
        )
    if not (bool(np.all(instances.area_mask)) and bool(np.all(instances.agent_mask))):
        raise ValueError("the baselines need unpadded instances (all area and agent masks true)")


def iter_mode_graphs(instances) -> Iterator[ModeGraph]:
    """The :class:`ModeGraph` of each instance of an unpadded batched ``problem.Instance``, one at a time.

    Lazy, so that only the graphs in use are in memory (one ``m12_n180`` graph
    is about 10 MB). Raises ``ValueError`` for an unbatched or padded batch
    (when called, not when iterated).
    """
    _check_batch(instances)
    return _graphs(instances)


def _graphs(instances) -> Iterator[ModeGraph]:
    import jax

    from armata_jax import problem

    batch, n = np.shape(instances.half_sizes)
    m = int(np.shape(instances.agents)[1])
    decisions = tuple(tuple(steps) for steps in problem.agent_decisions(n, m))
    counts = tuple(problem.areas_per_agent(n, m))
    compute = _raw_costs()
    host = jax.tree_util.tree_map(np.asarray, instances)  # slicing numpy is free
    for b in range(batch):
        raw = compute(jax.tree_util.tree_map(lambda x: x[b], host))
        raw = {key: np.asarray(value, np.int64 if key == "exit_corner" else np.float64) for key, value in raw.items()}
        exit_k = raw["exit_corner"]
        # A pattern is a distinct mode only where it exits elsewhere than every
        # lower pattern from the same corner (same entry, same exit: same cost).
        keep = np.ones(exit_k.shape, bool)
        for z in range(1, exit_k.shape[2]):
            keep[:, :, z] = np.all(exit_k[:, :, z:z + 1] != exit_k[:, :, :z], axis=2)
        area, corner, pattern = (x.astype(np.int64) for x in np.nonzero(keep))
        flat = np.flatnonzero(keep)  # index into the 8n (area, corner, pattern) rows
        return_to_start = bool(np.broadcast_to(host.return_to_start, (batch,))[b])
        yield ModeGraph(
            num_areas=n,
            num_agents=m,
            counts=counts,
            decisions=decisions,
            return_to_start=return_to_start,
            area=area,
            corner=corner,
            pattern=pattern,
            start=raw["start"][:, flat],
            arc=raw["arc"][np.ix_(flat, flat)],
            end=raw["end"][flat],
            idle=raw["idle"],
            entry_xy=raw["entry"][flat],
            agents_xy=raw["agents"],
            homes_xy=raw["homes"],
            ready=np.asarray(host.ready[b], np.float64),
            objective=instances.objective,
        )


def build_mode_graphs(instances) -> list[ModeGraph]:
    """The :class:`ModeGraph` of every instance of an unpadded batched ``problem.Instance``.

    Raises ``ValueError`` for an unbatched or padded batch.
    """
    return list(iter_mode_graphs(instances))


def build_mode_graph(instance) -> ModeGraph:
    """The :class:`ModeGraph` of one unpadded ``problem.Instance``.

    Raises ``ValueError`` for a batched or padded instance.
    """
    import jax

    if np.ndim(instance.half_sizes) != 1:
        raise ValueError(
            f"expected one instance (half_sizes of shape (n,)), got shape {np.shape(instance.half_sizes)}"
        )
    return build_mode_graphs(jax.tree_util.tree_map(lambda x: x[None], instance))[0]


def _check_routes(graph: ModeGraph, routes: Sequence[Sequence[int]]) -> None:
    """Raise ``ValueError`` unless ``routes`` visit one mode of every area with the right counts."""
    if len(routes) != graph.num_agents:
        raise ValueError(f"expected {graph.num_agents} routes, got {len(routes)}")
    seen = np.zeros(graph.num_areas, np.int64)
    for a, route in enumerate(routes):
        if len(route) != graph.counts[a]:
            raise ValueError(
                f"agent {a} visits {len(route)} areas, but the round-robin order gives it {graph.counts[a]}"
            )
        for v in route:
            if not 0 <= int(v) < graph.num_modes:
                raise ValueError(f"agent {a}'s route has mode {v}, not in 0..{graph.num_modes - 1}")
            seen[graph.area[int(v)]] += 1
    if np.any(seen != 1):
        j = int(np.argmax(seen != 1))
        raise ValueError(f"area {j} is visited {int(seen[j])} times, expected once")


def route_tours(graph: ModeGraph, routes: Sequence[Sequence[int]]) -> np.ndarray:
    """(m,) each agent's tour length along ``routes`` (per agent, mode indices
    in visiting order), summed over arcs."""
    _check_routes(graph, routes)
    tours = np.zeros(graph.num_agents, np.float64)
    for a, route in enumerate(routes):
        if not route:
            tours[a] = graph.idle[a]
            continue
        tour = graph.start[a, route[0]]
        for u, v in zip(route[:-1], route[1:]):
            tour += graph.arc[u, v]
        tours[a] = tour + graph.end[route[-1], a]
    return tours


def route_cost(graph: ModeGraph, routes: Sequence[Sequence[int]]) -> float:
    """Total cost of ``routes`` (per agent, mode indices in visiting order), summed over arcs."""
    return float(np.sum(route_tours(graph, routes)))


def route_rank(graph: ModeGraph, routes: Sequence[Sequence[int]]) -> tuple[float, ...]:
    """What ``routes`` are ranked by under ``graph.objective``, smaller first as
    a tuple: ``(total,)`` under ``"sum"``, ``(makespan, total)`` under
    ``"makespan"``, the makespan ``max_a(ready[a] + tour[a])``."""
    tours = route_tours(graph, routes)
    total = float(np.sum(tours))
    if graph.objective == "sum":
        return (total,)
    return (float(np.max(graph.ready + tours)), total)


def routes_to_decisions(graph: ModeGraph, routes: Sequence[Sequence[int]]) -> dict[str, np.ndarray]:
    """Decision-order arrays ``agent, area, corner, pattern`` (n,) int32 of valid ``routes``.

    The ``i``-th mode of agent ``a``'s route is decision ``graph.decisions[a][i]``.
    Raises ``ValueError`` if the routes are not a valid solution.
    """
    _check_routes(graph, routes)
    modes = np.zeros(graph.num_areas, np.int64)
    agent = np.zeros(graph.num_areas, np.int32)
    for a, steps in enumerate(graph.decisions):
        modes[list(steps)] = routes[a]
        agent[list(steps)] = a
    return {
        "agent": agent,
        "area": graph.area[modes].astype(np.int32),
        "corner": graph.corner[modes].astype(np.int32),
        "pattern": graph.pattern[modes].astype(np.int32),
    }


def decisions_to_solution(decisions: dict[str, np.ndarray]):
    """A ``problem.Solution`` (int32 ``jax`` arrays) from decision-order numpy arrays."""
    import jax.numpy as jnp

    from armata_jax import problem

    return problem.Solution(**{k: jnp.asarray(decisions[k], jnp.int32) for k in ("agent", "area", "corner", "pattern")})


@functools.lru_cache(maxsize=None)
def _jitted_evaluate(batched: bool):
    import jax

    from armata_jax import problem

    return jax.jit(jax.vmap(problem.evaluate) if batched else problem.evaluate)


def evaluate_costs(instances, solution) -> tuple[np.ndarray, np.ndarray]:
    """``problem.evaluate``'s ``(total cost, makespan)`` (jitted) as float64:
    () each for one instance, (B,) for a batch."""
    batched = np.ndim(instances.half_sizes) == 2
    total, span = _jitted_evaluate(batched)(instances, solution)
    return np.asarray(total, np.float64), np.asarray(span, np.float64)


def evaluate_cost(instances, solution) -> np.ndarray:
    """``problem.evaluate``'s total cost (jitted) as float64: () for one instance, (B,) for a batch."""
    return evaluate_costs(instances, solution)[0]


def scale_costs(costs: np.ndarray, scale: float) -> np.ndarray:
    """``round(costs * scale)`` as int64 (costs are non-negative)."""
    return np.rint(np.asarray(costs, np.float64) * scale).astype(np.int64)
