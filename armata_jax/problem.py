"""The problem of PROBLEM.md in pure ``jax.numpy``: geometry, scanning rules and cost.

This module is the only place the rules are written. The environment, the
policies, the model, the scorer and the classical baselines all call it.

Every function works on one instance; use ``jax.vmap`` for batches. Arrays may be
padded (more rows than real areas/agents); :class:`Instance` carries the masks.
Real areas and agents come first: ``area_mask`` and ``agent_mask`` are prefixes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

NUM_CORNERS = 4
NUM_PATTERNS = 2
DEFAULT_SWATH = 0.01
# PROBLEM.md: the small tolerance keeps float32 and float64 lane counts equal
# when s / w is a whole number.
LANE_TOLERANCE = 1e-6
# Padded areas: tiny squares far outside the map (never chosen: masked).
PAD_CENTER = -10.0
PAD_HALF_SIZE = 0.01
# PROBLEM.md's objectives: the total tour length, or the time the last agent
# finishes (ties broken by the total).
OBJECTIVES = ("sum", "makespan")

# Corner k -> (sign_x, sign_y) of its offset from the centre, counter-clockwise
# from bottom-left. numpy, so that tables built at import time (the symmetries
# of the unit square) read the same signs.
CORNER_SIGNS = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.int32)
# Pattern z seen with x and y swapped (a symmetry of the unit square): lanes
# along x become lanes along y.
PATTERN_UNDER_SWAP = np.array([1, 0], np.int32)


@struct.dataclass
class Instance:
    """One map, possibly padded. All leaves are arrays, so one compiled program
    serves every ``swath``/``return_to_start`` and every padding.

    Attributes:
      agents: (M, 2) start positions.
      homes: (M, 2) where each agent flies back to when ``return_to_start``
        (the starts, unless a plan is re-made mid-mission).
      centers: (N, 2) area centres.
      half_sizes: (N,) half side ``r`` of each area.
      swath: () sensor width ``w``.
      return_to_start: () bool, agents fly home after their last area.
      area_mask: (N,) bool, real areas (a prefix).
      agent_mask: (M,) bool, real agents (a prefix).
      ready: (M,) when each agent is free to start (0 unless a plan is
        re-made mid-mission); it counts in the makespan only.
      objective: ``"sum"`` or ``"makespan"`` (static: each has its own
        compiled programs, and a batch shares one).
    """

    agents: jax.Array
    homes: jax.Array
    centers: jax.Array
    half_sizes: jax.Array
    swath: jax.Array
    return_to_start: jax.Array
    area_mask: jax.Array
    agent_mask: jax.Array
    ready: jax.Array
    objective: str = struct.field(pytree_node=False, default="sum")

    @property
    def num_areas(self) -> jax.Array:
        """Number of real areas ``n`` (traced int32)."""
        return jnp.sum(self.area_mask.astype(jnp.int32), axis=-1)

    @property
    def num_agents(self) -> jax.Array:
        """Number of real agents ``m`` (traced int32)."""
        return jnp.sum(self.agent_mask.astype(jnp.int32), axis=-1)


def make_instance(
    agents,
    centers,
    half_sizes,
    swath=DEFAULT_SWATH,
    return_to_start=True,
    dtype=jnp.float32,
    *,
    homes=None,
    ready=None,
    objective: str = "sum",
    host: bool = False,
) -> Instance:
    """An unpadded :class:`Instance` from array-likes (no validation; see ``io``);
    ``homes`` None: the starts; ``ready`` None: every agent free at 0. ``host``:
    numpy arrays, built without a dispatch to the device (for maps that are
    stacked into a batch first)."""
    check_objective(objective)
    xp = np if host else jnp
    agents = xp.asarray(agents, dtype)
    centers = xp.asarray(centers, dtype)
    half_sizes = xp.asarray(half_sizes, dtype)
    batch = half_sizes.shape[:-1]
    return Instance(
        agents=agents,
        homes=agents if homes is None else xp.asarray(homes, dtype),
        centers=centers,
        half_sizes=half_sizes,
        swath=xp.broadcast_to(xp.asarray(swath, dtype), batch),
        return_to_start=xp.broadcast_to(xp.asarray(return_to_start, bool), batch),
        area_mask=xp.ones(half_sizes.shape, bool),
        agent_mask=xp.ones(agents.shape[:-1], bool),
        ready=xp.zeros(agents.shape[:-1], dtype) if ready is None else xp.asarray(ready, dtype),
        objective=objective,
    )


def check_objective(objective) -> str:
    """``objective`` if it is one of :data:`OBJECTIVES`, else ``ValueError``."""
    if not isinstance(objective, str) or objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {', '.join(map(repr, OBJECTIVES))}, got {objective!r}")
    return objective


def with_objective(instance: Instance, objective: str | None) -> Instance:
    """``instance`` under ``objective`` (None: its own)."""
    return instance if objective is None else instance.replace(objective=check_objective(objective))


def pad_instance(instance: Instance, num_areas: int, num_agents: int, host: bool = False) -> Instance:
    """Pad one (or a batch of) instance(s) to ``num_areas`` areas and ``num_agents`` agents.

    Padded areas are tiny squares far outside the map and padded agents start
    and end at the origin; the masks make them impossible to choose or to act.
    ``host``: with numpy, on the host (nothing traced or compiled per shape).
    """
    xp = np if host else jnp
    n, m = instance.half_sizes.shape[-1], instance.agents.shape[-2]
    if num_areas < n or num_agents < m:
        raise ValueError(
            f"cannot pad an instance with n={n}, m={m} down to n={num_areas}, m={num_agents}"
        )
    def pad(x, target, axis_from_end, value):
        x = xp.asarray(x)
        axis = x.ndim - axis_from_end
        if host:  # a filled array and one copy: several times faster than np.pad on small maps
            out = np.full(x.shape[:axis] + (target,) + x.shape[axis + 1:], value, x.dtype)
            out[(slice(None),) * axis + (slice(0, x.shape[axis]),)] = x
            return out
        widths = [(0, 0)] * x.ndim
        widths[axis] = (0, target - x.shape[axis])
        return jnp.pad(x, widths, constant_values=value)

    return instance.replace(
        agents=pad(instance.agents, num_agents, 2, 0.0),
        homes=pad(instance.homes, num_agents, 2, 0.0),
        centers=pad(instance.centers, num_areas, 2, PAD_CENTER),
        half_sizes=pad(instance.half_sizes, num_areas, 1, PAD_HALF_SIZE),
        area_mask=pad(instance.area_mask, num_areas, 1, False),
        agent_mask=pad(instance.agent_mask, num_agents, 1, False),
        ready=pad(instance.ready, num_agents, 1, 0.0),
    )


def cut_instance(instance: Instance, num_areas: int, num_agents: int) -> Instance:
    """The first ``num_areas`` areas and ``num_agents`` agents of one (or a
    batch of) instance(s): the inverse of :func:`pad_instance`."""
    a, m = slice(0, num_areas), slice(0, num_agents)
    return instance.replace(
        agents=instance.agents[..., m, :], homes=instance.homes[..., m, :], ready=instance.ready[..., m],
        agent_mask=instance.agent_mask[..., m], centers=instance.centers[..., a, :],
        half_sizes=instance.half_sizes[..., a], area_mask=instance.area_mask[..., a],
    )


def corners(centers: jax.Array, half_sizes: jax.Array) -> jax.Array:
    """(…, 4, 2) corner coordinates, counter-clockwise from bottom-left."""
    return centers[..., None, :] + half_sizes[..., None, None] * jnp.asarray(CORNER_SIGNS, half_sizes.dtype)


def area_features(instance: Instance) -> jax.Array:
    """The paper's feature matrix ``X``: (N, 8) corner coordinates in corner order."""
    c = corners(instance.centers, instance.half_sizes)
    return c.reshape(c.shape[:-2] + (2 * NUM_CORNERS,))


def lane_count(half_sizes: jax.Array, swath: jax.Array) -> jax.Array:
    """``L = max(2, ceil(s / w - 1e-6))`` lanes per area (int32)."""
    side = 2.0 * half_sizes
    lanes = jnp.ceil(side / swath - LANE_TOLERANCE)
    return jnp.maximum(2, lanes).astype(jnp.int32)


def scan_length(half_sizes: jax.Array, swath: jax.Array) -> jax.Array:
    """Length of a boustrophedon sweep, ``(L + 1) * s`` (same for both patterns)."""
    side = 2.0 * half_sizes
    return (lane_count(half_sizes, swath) + 1).astype(side.dtype) * side


def exit_corner(corner: jax.Array, pattern: jax.Array, lanes: jax.Array) -> jax.Array:
    """Corner index where a sweep that starts at ``corner`` with ``pattern`` ends.

    With ``L`` odd both patterns end diagonally opposite. With ``L`` even,
    horizontal lanes (``pattern=0``) end at the vertically adjacent corner and
    vertical lanes (``pattern=1``) at the horizontally adjacent one.
    """
    corner = jnp.asarray(corner, jnp.int32)
    vertical_neighbour = 3 - corner  # 0<->3, 1<->2: same x
    horizontal_neighbour = corner ^ 1  # 0<->1, 2<->3: same y
    diagonal = (corner + 2) % NUM_CORNERS
    even = jnp.where(jnp.asarray(pattern) == 0, vertical_neighbour, horizontal_neighbour)
    return jnp.where(jnp.asarray(lanes) % 2 == 1, diagonal, even)


@struct.dataclass
class ModeTable:
    """Every mode ``(corner, pattern)`` of every area of one instance.

    Attributes:
      entry: (N, 4, 2, 2) entry point ``[area, corner, pattern, xy]`` (the corner).
      exit: (N, 4, 2, 2) exit point, the corner :func:`exit_corner` names.
      exit_corner: (N, 4, 2) int32 index of that corner.
      scan: (N,) scan length of each area (the same for every mode).
    """

    entry: jax.Array
    exit: jax.Array
    exit_corner: jax.Array
    scan: jax.Array


def mode_table(instance: Instance) -> ModeTable:
    """The :class:`ModeTable` of one instance (or a batch)."""
    c = corners(instance.centers, instance.half_sizes)  # (..., N, 4, 2)
    lanes = lane_count(instance.half_sizes, instance.swath[..., None])  # (..., N)
    k = jnp.arange(NUM_CORNERS)[:, None]
    z = jnp.arange(NUM_PATTERNS)[None, :]
    exits = exit_corner(k, z, lanes[..., None, None])  # (..., N, 4, 2)
    exit_xy = jnp.take_along_axis(c[..., :, :, None, :], exits[..., None], axis=-3)
    entry_xy = jnp.broadcast_to(c[..., :, :, None, :], exit_xy.shape)
    return ModeTable(entry=entry_xy, exit=exit_xy, exit_corner=exits,
                     scan=scan_length(instance.half_sizes, instance.swath[..., None]))


def mode_points(instance: Instance) -> tuple[jax.Array, jax.Array]:
    """``(entry, exit)`` of :func:`mode_table`, each (N, 4, 2, 2)."""
    table = mode_table(instance)
    return table.entry, table.exit


def distance(a: jax.Array, b: jax.Array, axis: int = -1) -> jax.Array:
    """Euclidean distance over the coordinate ``axis`` (every flight is a straight line)."""
    return jnp.sqrt(jnp.sum(jnp.square(a - b), axis=axis))


def home_flight(exit_xy: jax.Array, home_xy: jax.Array, return_to_start: jax.Array) -> jax.Array:
    """The flight from an agent's last exit to its home: its length when
    ``return_to_start``, else free."""
    return jnp.where(return_to_start, distance(exit_xy, home_xy), 0.0)


def decision_cost(
    origin_xy: jax.Array,
    entry_xy: jax.Array,
    scan: jax.Array,
    exit_xy: jax.Array,
    home_xy: jax.Array,
    goes_home: jax.Array,
) -> jax.Array:
    """What one decision adds to its agent's tour: the flight from ``origin_xy``
    (the agent's position) to the entry corner, the scan, and, when ``goes_home``
    (its agent's last area and ``return_to_start``), the flight home."""
    return distance(origin_xy, entry_xy) + scan + home_flight(exit_xy, home_xy, goes_home)


def agent_of_step(t: jax.Array, num_agents: jax.Array) -> jax.Array:
    """Round-robin order: decision ``t`` belongs to agent ``t mod m``."""
    return t % jnp.maximum(num_agents, 1)


def previous_of_agent(t: jax.Array, num_agents: jax.Array) -> jax.Array:
    """The agent's decision before decision ``t``: ``t - m`` (negative: none,
    decision ``t`` is the agent's first)."""
    return t - jnp.maximum(num_agents, 1)


def is_last_of_agent(t: jax.Array, num_areas: jax.Array, num_agents: jax.Array) -> jax.Array:
    """Whether decision ``t`` is its agent's last: no decision ``t + m < n``."""
    return t + jnp.maximum(num_agents, 1) >= num_areas


def agent_slots(num_areas: jax.Array, num_agents: jax.Array, max_agents: int, route_len: int
                ) -> tuple[jax.Array, jax.Array]:
    """Each agent's decisions in order: ``(t, real)``, (max_agents, route_len).

    Slot ``i`` of agent ``a`` is decision ``t = a + i m``; it is real when
    ``a < m`` and ``t < n``. ``max_agents`` and ``route_len`` are static (the
    padded ``M`` and at least ``ceil(n / m)``).
    """
    m = jnp.maximum(num_agents, 1)
    a = jnp.arange(max_agents)[:, None]
    t = a + jnp.arange(route_len)[None, :] * m
    return t, (a < num_agents) & (t < num_areas)


def agent_decisions(num_areas: int, num_agents: int) -> list[list[int]]:
    """Host-side: the decisions ``t`` of each agent, in order (``a, a + m, ...``)."""
    return [list(range(a, num_areas, num_agents)) for a in range(num_agents)]


def areas_per_agent(num_areas: int, num_agents: int) -> list[int]:
    """How many areas each agent covers under the round-robin order."""
    return [len(ts) for ts in agent_decisions(num_areas, num_agents)]


def route_length(num_areas: int | np.ndarray, num_agents: int | np.ndarray) -> np.ndarray:
    """Host-side: the most areas one agent covers, ``ceil(n / m)`` (elementwise)."""
    return -(-np.asarray(num_areas) // np.maximum(np.asarray(num_agents), 1))


def _flown_towards(a: np.ndarray, b: np.ndarray, covered: float) -> tuple[np.ndarray, float]:
    """Where an agent flying from ``a`` to ``b`` is after ``covered`` of the
    flight, and how much of the flight that is (at most all of it)."""
    length = float(np.linalg.norm(b - a))
    if covered >= length:
        return b, length
    return a + (b - a) * (covered / length), covered


def route_at(start, home, entry, exit_, scan, return_to_start: bool, at: float) -> tuple[np.ndarray, float, int]:
    """Host-side, PROBLEM.md's Replanning for one agent flying its route at unit
    speed: ``(free point (2,), executed, finished)`` at the moment ``at``.

    ``entry``/``exit_`` (k, 2) and ``scan`` (k,) are its areas' modes in visiting
    order (float64). A scan begun strictly before ``at`` is finished: the agent
    is free at its exit; otherwise it is free where it is in flight (to its
    next entry, or home), or at its home (its last exit on an open tour) once
    the route is done. ``executed`` is the length flown and scanned up to the
    free point, ``finished`` how many of its areas are finished or finishing.
    """
    position, clock = np.asarray(start, np.float64), 0.0
    for i in range(len(scan)):
        flight = float(np.linalg.norm(entry[i] - position))
        if clock + flight >= at:  # in flight, or at the entry exactly at `at`: not begun
            point, covered = _flown_towards(position, entry[i], at - clock)
            return point, clock + covered, i
        clock += flight + float(scan[i])
        position = np.asarray(exit_[i], np.float64)
        if clock >= at:  # mid-scan: its agent finishes it
            return position, clock, i + 1
    if not return_to_start:
        return position, clock, len(scan)
    point, covered = _flown_towards(position, np.asarray(home, np.float64), at - clock)
    return point, clock + covered, len(scan)


def sweep_waypoints(center, half_size, swath, corner: int, pattern: int) -> np.ndarray:
    """Host-side: (2L, 2) float64 waypoints of the boustrophedon sweep of one
    area from ``corner`` with ``pattern`` (0: lanes along x, 1: along y).

    It starts at the corner and runs ``L`` lanes of the side ``s``, alternating
    direction, ``s / (L - 1)`` apart, so it ends at :func:`exit_corner` (tested).
    """
    center = np.asarray(center, np.float64)
    half_size = float(half_size)
    lanes = int(lane_count(np.float32(half_size), np.float32(swath)))
    start = center + half_size * CORNER_SIGNS[int(corner)]
    side = 2.0 * half_size
    along = np.array([1.0, 0.0]) if pattern == 0 else np.array([0.0, 1.0])
    across = np.array([0.0, 1.0]) if pattern == 0 else np.array([1.0, 0.0])
    to_centre = center - start
    along *= np.sign(to_centre @ along)
    across *= np.sign(to_centre @ across)
    points, p = [], start.copy()
    for lane in range(lanes):
        points.append(p.copy())
        p = p + side * along
        points.append(p.copy())
        along = -along
        if lane < lanes - 1:
            p = p + side / (lanes - 1) * across
    return np.array(points)


def free_centroid(centers: jax.Array, free: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(centroid (2,), count ())`` of the areas where ``free`` (N,) holds;
    the centroid is the origin when none is."""
    weights = free.astype(centers.dtype)
    count = weights.sum()
    return weights @ centers / jnp.maximum(count, 1.0), count


def nearest_areas(centers: jax.Array, area_mask: jax.Array, k: int) -> tuple[jax.Array, jax.Array]:
    """Each area's ``k`` nearest other real areas by centre distance:
    ``(indices (N, k) int32, distances (N, k))``, distance ``inf`` in slots past
    the real others and in the rows of padded areas. ``k`` is static, ``<= N``."""
    n = centers.shape[0]
    dist = distance(centers[:, None], centers[None, :])
    candidate = area_mask[:, None] & area_mask[None, :] & ~jnp.eye(n, dtype=bool)
    score, index = jax.lax.top_k(jnp.where(candidate, -dist, -jnp.inf), k)
    return index.astype(jnp.int32), -score


def decision_costs(
    instance: Instance,
    area: jax.Array,
    corner: jax.Array,
    pattern: jax.Array,
) -> jax.Array:
    """Cost each decision adds, in decision order (N,), for a complete solution.

    Decision ``t`` belongs to agent ``t mod m``; its predecessor is decision
    ``t - m`` (or the agent's start). Its cost is :func:`decision_cost`: the
    flight to its entry corner plus the scan, plus the flight to the agent's
    home when it is its agent's last decision and ``return_to_start`` holds.
    Padded decisions (``t >= n``) cost 0. Agents with no area are
    :func:`idle_costs`.
    """
    n, m = instance.num_areas, instance.num_agents
    steps = area.shape[-1]
    t = jnp.arange(steps)
    real = t < n
    table = mode_table(instance)
    entry = table.entry[area, corner, pattern]
    exit_ = table.exit[area, corner, pattern]
    owner = agent_of_step(t, m)
    prev = previous_of_agent(t, m)
    origin = jnp.where((prev >= 0)[:, None], exit_[jnp.clip(prev, 0, steps - 1)], instance.agents[owner])
    goes_home = instance.return_to_start & is_last_of_agent(t, n, m)
    cost = decision_cost(origin, entry, table.scan[area], exit_, instance.homes[owner], goes_home)
    return jnp.where(real, cost, 0.0)


def idle_costs(instance: Instance) -> jax.Array:
    """(M,) cost of each agent that has no area (``a >= n``): the flight from its
    start to its home when ``return_to_start``; 0 for every other agent."""
    a = jnp.arange(instance.agents.shape[-2])
    idle = instance.agent_mask & (a >= instance.num_areas) & instance.return_to_start
    return jnp.where(idle, home_flight(instance.agents, instance.homes, True), 0.0)


def agent_costs(
    instance: Instance, area: jax.Array, corner: jax.Array, pattern: jax.Array
) -> jax.Array:
    """(M,) tour length of each agent (0 for padded agents) of a complete solution."""
    agent = agent_of_step(jnp.arange(area.shape[-1]), instance.num_agents)
    per_decision = decision_costs(instance, area, corner, pattern)
    tours = jnp.zeros(instance.agents.shape[:-1], per_decision.dtype).at[agent].add(per_decision)
    return tours + idle_costs(instance).astype(tours.dtype)


def total_cost(instance: Instance, area, corner, pattern) -> jax.Array:
    """The objective: sum of the agents' tour lengths (the paper's ``L(pi)``)."""
    return jnp.sum(agent_costs(instance, area, corner, pattern), axis=-1)


def finish_times(instance: Instance, tours: jax.Array) -> jax.Array:
    """(M,) when each agent is done, ``ready + tour`` (0 for padded agents)."""
    return jnp.where(instance.agent_mask, instance.ready.astype(tours.dtype) + tours, 0.0)


def makespan(instance: Instance, area, corner, pattern) -> jax.Array:
    """The time the last agent finishes, ``max_a (ready[a] + tour[a])``."""
    return jnp.max(finish_times(instance, agent_costs(instance, area, corner, pattern)), axis=-1)


def ranking(instance: Instance, total: jax.Array, span: jax.Array) -> jax.Array:
    """What plans of ``instance`` are ranked by, smaller first: ``total``
    under ``"sum"``; under ``"makespan"`` the pair ``[makespan, total]``
    (a trailing axis of 2), compared lexicographically (:func:`rank_argmin`)."""
    if instance.objective == "sum":
        return total
    return jnp.stack([span, jnp.broadcast_to(total, jnp.shape(span))], axis=-1)


def rank_argmin(objective: str, keys: jax.Array, axis: int = 0) -> jax.Array:
    """Index of the best of the :func:`ranking` ``keys`` along ``axis`` (a
    leading axis), the first of equals: the smallest total under ``"sum"``;
    under ``"makespan"`` the smallest makespan, exact ties to the smaller total."""
    if objective == "sum":
        return jnp.argmin(keys, axis=axis)
    primary, secondary = keys[..., 0], keys[..., 1]
    tied = primary == jnp.min(primary, axis=axis, keepdims=True)
    return jnp.argmin(jnp.where(tied, secondary, jnp.inf), axis=axis)


def rank_less(objective: str, a: jax.Array, b: jax.Array) -> jax.Array:
    """Whether the :func:`ranking` ``a`` is strictly better than ``b``."""
    if objective == "sum":
        return a < b
    return (a[..., 0] < b[..., 0]) | ((a[..., 0] == b[..., 0]) & (a[..., 1] < b[..., 1]))


def agent_renumbering(key: jax.Array, instance: Instance) -> jax.Array:
    """A random renumbering of one instance's agents that the round-robin order
    allows: ``perm`` (M,), new agent ``p`` is old agent ``perm[p]``.

    With ``r = n mod m`` the first ``r`` agents cover one area more than the
    rest, so agents are shuffled among the first ``r`` and among the others;
    padded agents keep their places.
    """
    m_pad = instance.agents.shape[0]
    a = jnp.arange(m_pad)
    m = jnp.maximum(instance.num_agents, 1)
    r = instance.num_areas % m
    group = jnp.where(a < r, 0, jnp.where(a < m, 1, 2))
    u = jnp.where(group < 2, jax.random.uniform(key, (m_pad,)), a / m_pad)
    return jnp.argsort(group * 2.0 + u).astype(jnp.int32)


def renumber_agents(
    instance: Instance, solution: "Solution", perm: jax.Array
) -> tuple[Instance, "Solution"]:
    """The same plan under new agent numbers (``perm`` from
    :func:`agent_renumbering`): each agent keeps its route, the decisions are
    re-interleaved in the round-robin order. Same cost."""
    n_rows = solution.area.shape[0]
    m = jnp.maximum(instance.num_agents, 1)
    t = jnp.arange(n_rows)
    old = jnp.where(t < instance.num_areas, perm[t % m] + (t // m) * m, t)
    take = lambda x: x[old]
    return (
        instance.replace(agents=instance.agents[perm], homes=instance.homes[perm], ready=instance.ready[perm]),
        solution.replace(area=take(solution.area), corner=take(solution.corner),
                         pattern=take(solution.pattern)),
    )


@struct.dataclass
class Solution:
    """A solution in decision order (PROBLEM.md's ``.npz`` layout, one instance
    or a batch): row ``t`` of each (…, N) int32 array is decision ``t``."""

    agent: jax.Array
    area: jax.Array
    corner: jax.Array
    pattern: jax.Array


def evaluate(instance: Instance, solution: Solution) -> tuple[jax.Array, jax.Array]:
    """``(total cost, makespan)`` of a complete solution of one instance (the
    makespan counts each agent's ``ready``)."""
    costs = agent_costs(instance, solution.area, solution.corner, solution.pattern)
    return jnp.sum(costs, axis=-1), jnp.max(finish_times(instance, costs), axis=-1)
