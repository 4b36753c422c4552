"""Post-optimisation of complete solutions: exact modes per route, then local search.

Once the order of an agent's areas is fixed, its tour length depends on the
``(corner, pattern)`` *mode* of each area only through consecutive pairs (the
flight from one exit to the next entry; the scan is a constant per area), so the
best modes follow exactly from a dynamic programme over the 8 modes of each
route position: min-plus products with 8 x 8 flight matrices.

- :func:`refine_modes` gives every agent the optimal modes for its current order.
- :func:`refine` runs a local search over the orders (2-opt, or-opt, inter-agent
  exchanges), every candidate priced at its mode-optimal cost, then
  :func:`refine_modes`.

Neither ever returns a costlier solution (as :func:`armata_jax.problem.evaluate`
computes it): an agent keeps its input modes unless the new ones make its tour
strictly shorter, and :func:`refine` returns its input where the result would
cost more. Outputs keep the decision-order :class:`~armata_jax.problem.Solution`
layout, the round-robin agents and every agent's number of areas; rows of
padded decisions (``t >= n``) are returned unchanged.

Layout. Agent ``a``'s route is decisions ``t = a, a + m, a + 2m, ... < n``, held
as row ``a`` of an (M, K) array (slot ``i`` is decision ``a + i m``, masked where
``t >= n`` or ``a >= m``). ``K`` is static; the wrappers take it from concrete
instances as ``max ceil(n / m)`` (``N`` under an outer ``jit``).

Local search pricing. It is the same DP, collapsed onto corners: every mode
enters and leaves its area at corners, so between two areas the state is a
corner (4, not 8), and an area is the 4 x 4 matrix ``A`` (0 where some pattern
started at corner ``k`` ends at corner ``c``, else inf; read off
:func:`~armata_jax.problem.mode_points`). For one route, nodes are ``0`` (the
start), ``1..L`` (the areas in order) and ``L+1..K+2`` (home: the start point,
where flights in are free unless ``return_to_start``). With ``X[p, q]`` the 4 x 4
flights from node ``p``'s corners to node ``q``'s and ``W[u, v] = A[u] X[u, u+1]
A[u+1] ... A[v]`` (min-plus; enter ``u`` to leave ``v``), a move that cuts the
route into original pieces and reconnects them costs a short chain ``F[p0] X W X
W X B[q3]``, with ``F[p] = W[0, p]`` (prefix) and ``B[q]`` the min over
``W[q, L+1]`` (suffix): every candidate is priced exactly in O(1) products after
O(K^2) per route. A piece walked backwards costs ``W`` transposed: the same
points in the opposite order, as ``A`` is symmetric (a sweep's exit corner map is
an involution). Scans are constant per area and drop out of every comparison.

Candidates per round, all priced in parallel (``window``, ``neighbours`` and
``pool`` keep their number linear in ``n``):

- 2-opt: reverse route nodes ``u..v``, ``v - u <= window``;
- or-opt: move nodes ``u..u+l-1`` (``l = 1..3``), forwards or reversed, to a gap
  at most ``window`` nodes away;
- exchange: swap area ``x`` with one of its ``neighbours`` nearest areas ``y``
  (by centre distance) on another agent's route; each goes in the other's place
  or, where it is among the ``pool`` areas nearest to its new route, in the best
  gap of that route (SWAP*-like; every agent keeps its count). Priced exactly
  from per-round tables of every pool area next to every node of every route.

That is about ``5 K min(K, 2 window)`` intra-route candidates per route and
``N neighbours`` exchanges (each over ``K + 1`` gaps), after tables of
``O(M K^2 + M pool K)`` 4 x 4 products. Each round takes every route's best 2-opt/or-opt move and
every exchange, and applies greedily, by decreasing gain, those that gain more
than a float-rounding tolerance and touch routes no move taken before touches:
the routes' costs are independent, so the gains add up exactly. Rounds stop at
``rounds`` or once nothing improves. The final orders get their modes from
:func:`refine_modes`.
"""

from __future__ import annotations

import functools
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from armata_jax import problem
from armata_jax.problem import Instance, Solution

NUM_MODES = problem.NUM_CORNERS * problem.NUM_PATTERNS  # mode = corner * 2 + pattern
MAX_SEGMENT = 3  # or-opt moves segments of 1..3 areas
# A move is taken only if it gains more than this many ulps of the routes'
# costs: smaller predicted gains are within the rounding of the min-plus chains.
_TOLERANCE_ULPS = 64.0


# --------------------------------------------------------------------------
# Geometry and layout
# --------------------------------------------------------------------------


class _Geometry(NamedTuple):
    entry: jax.Array  # (N, 8, 2) entry point of each mode
    exit: jax.Array  # (N, 8, 2) exit point of each mode
    scan: jax.Array  # (N,) scan length (mode independent)
    corners: jax.Array  # (N, 4, 2) the points modes enter and leave at
    reach: jax.Array  # (N, 4, 4) 0 where some mode enters at corner k and leaves at c, else inf


def _geometry(inst: Instance) -> _Geometry:
    entry, exit_ = problem.mode_points(inst)  # (N, 4, 2, 2): [area, corner, pattern, xy]
    n = entry.shape[0]
    corners = entry[:, :, 0, :]
    # [j, k, c]: a pattern started at corner k ends at corner c. Entry and exit
    # points are gathers of the same corner array, so equality is exact.
    ends = jnp.all(exit_[:, :, :, None, :] == corners[:, None, None, :, :], axis=-1)  # (N, 4, 2, 4)
    reach = jnp.where(jnp.any(ends, axis=2), 0.0, jnp.inf).astype(corners.dtype)
    scan = problem.scan_length(inst.half_sizes, inst.swath)
    return _Geometry(
        entry.reshape(n, NUM_MODES, 2), exit_.reshape(n, NUM_MODES, 2), scan, corners, reach
    )


def _slots(inst: Instance, route_len: int) -> tuple[jax.Array, jax.Array]:
    """(M, K) decision index of every route slot, and whether the slot is real."""
    num_agents = inst.agents.shape[-2]
    m = jnp.maximum(inst.num_agents, 1)
    a = jnp.arange(num_agents)[:, None]
    t = a + jnp.arange(route_len)[None, :] * m
    real = (a < inst.num_agents) & (t < inst.num_areas)
    return t, real


def _to_routes(x: jax.Array, t: jax.Array, real: jax.Array) -> jax.Array:
    """Decision-order (N,) values in route layout (M, K), 0 in unreal slots."""
    return jnp.where(real, x[jnp.clip(t, 0, x.shape[-1] - 1)], 0)


def _from_routes(x: jax.Array, routes: jax.Array, t: jax.Array, real: jax.Array) -> jax.Array:
    """Write route-layout values back into the decision-order (N,) array ``x``."""
    return x.at[jnp.where(real, t, x.shape[-1])].set(routes.astype(x.dtype), mode="drop")


def _vecmat(v: jax.Array, mat: jax.Array) -> jax.Array:
    """Min-plus row vector times matrix over the last two axes: (..., k) x (..., k, k)."""
    return jnp.min(v[..., :, None] + mat, axis=-2)


def _matvec(mat: jax.Array, v: jax.Array) -> jax.Array:
    """Min-plus matrix times column vector over the last two axes: (..., k, k) x (..., k)."""
    return jnp.min(mat + v[..., None, :], axis=-1)


def _matmat(a: jax.Array, b: jax.Array) -> jax.Array:
    """Min-plus matrix product over the last two axes."""
    return jnp.min(a[..., :, :, None] + b[..., None, :, :], axis=-2)


def _flights(exits: jax.Array, entries: jax.Array, free: jax.Array) -> jax.Array:
    """(..., a, b) distances from each of a exit points to each of b entry points; 0 where ``free``."""
    d = problem.distance(exits[..., :, None, :], entries[..., None, :, :])
    return jnp.where(free[..., None, None], 0.0, d)


# --------------------------------------------------------------------------
# Mode refinement
# --------------------------------------------------------------------------


def _route_modes(
    geom: _Geometry, start: jax.Array, rts: jax.Array, areas: jax.Array, real: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Optimal modes of one route: ``(cost, modes (K,))`` by DP over positions.

    ``real`` is a prefix mask; modes in unreal slots are meaningless and an
    empty route costs 0.
    """
    ent, ext = geom.entry[areas], geom.exit[areas]  # (K, 8, 2)
    first = problem.distance(start, ent[0])  # (8,)
    steps = problem.distance(ext[:-1, :, None, :], ent[1:, None, :, :])  # (K-1, 8, 8)
    keep = jnp.arange(NUM_MODES)

    def forward(value, xs):
        flight, ok = xs
        total = value[:, None] + flight
        # Padded positions pass the values (and, as identity pointers, the modes) through.
        return jnp.where(ok, jnp.min(total, 0), value), jnp.where(ok, jnp.argmin(total, 0), keep)

    value, pointers = lax.scan(forward, first, (steps, real[1:]))
    length = jnp.sum(real.astype(jnp.int32))
    last = ext[jnp.maximum(length - 1, 0)]
    total = value + jnp.where(rts, problem.distance(last, start), 0.0)

    def backward(mode, pointer):
        return pointer[mode], mode

    first_mode, later = lax.scan(backward, jnp.argmin(total), pointers, reverse=True)
    modes = jnp.concatenate([first_mode[None], later]).astype(jnp.int32)
    scans = jnp.sum(jnp.where(real, geom.scan[areas], 0.0))
    return jnp.where(length > 0, jnp.min(total) + scans, 0.0), modes


def _keep_cheaper_agents(inst: Instance, old: Solution, corner: jax.Array, pattern: jax.Array) -> Solution:
    """``old`` with each agent's modes replaced by the new ones iff its tour gets strictly shorter."""
    before = problem.agent_costs(inst, old.area, old.corner, old.pattern)
    after = problem.agent_costs(inst, old.area, corner, pattern)
    t = jnp.arange(old.area.shape[-1])
    take = (t < inst.num_areas) & (after < before)[problem.agent_of_step(t, inst.num_agents)]
    return old.replace(
        corner=jnp.where(take, corner, old.corner).astype(old.corner.dtype),
        pattern=jnp.where(take, pattern, old.pattern).astype(old.pattern.dtype),
    )


def _refine_modes_one(inst: Instance, sol: Solution, route_len: int) -> Solution:
    geom = _geometry(inst)
    t, real = _slots(inst, route_len)
    areas = _to_routes(sol.area, t, real)
    _, modes = jax.vmap(_route_modes, (None, 0, None, 0, 0))(
        geom, inst.agents, inst.return_to_start, areas, real
    )
    corner = _from_routes(sol.corner, modes // problem.NUM_PATTERNS, t, real)
    pattern = _from_routes(sol.pattern, modes % problem.NUM_PATTERNS, t, real)
    return _keep_cheaper_agents(inst, sol, corner, pattern)


# --------------------------------------------------------------------------
# Local search
# --------------------------------------------------------------------------


class _Moves(NamedTuple):
    """Static intra-route candidates (numpy int32, one entry per candidate).

    The new order is described by ``(U, E, G, R)``: nodes ``U..E`` go, reversed
    if ``R``, to the gap after node ``G`` (``G = U - 1`` with ``R``: in place,
    i.e. 2-opt). Its cost is the chain ``F[p0] X[p0,q1] M1 X[p1,q2] M2 X[p2,q3]
    B[q3]``, with ``Mk = W[ik, jk]``, transposed (walked backwards) if ``rk``.
    The move needs ``need <= L``.
    """

    U: np.ndarray
    E: np.ndarray
    G: np.ndarray
    R: np.ndarray
    p0: np.ndarray
    q1: np.ndarray
    i1: np.ndarray
    j1: np.ndarray
    r1: np.ndarray
    p1: np.ndarray
    q2: np.ndarray
    i2: np.ndarray
    j2: np.ndarray
    r2: np.ndarray
    p2: np.ndarray
    q3: np.ndarray
    need: np.ndarray


@functools.lru_cache(maxsize=None)
def _move_table(route_len: int, window: int) -> _Moves:
    """All 2-opt and or-opt candidates of a route of ``route_len`` slots within ``window``."""
    rows = []
    # 2-opt, as a two-piece chain: the tail W[v+1, v+1] X[v+1, v+2] B[v+2] is B[v+1].
    for u in range(1, route_len + 1):
        for v in range(u + 1, min(route_len, u + window) + 1):
            rows.append((u, v, u - 1, 1, u - 1, v, u, v, 1, u, v + 1, v + 1, v + 1, 0, v + 1, v + 2, v))
    for length in range(1, MAX_SEGMENT + 1):  # or-opt
        for u in range(1, route_len - length + 2):
            e = u + length - 1
            for g in range(max(0, u - 1 - window), min(route_len, e + window) + 1):
                if u - 1 <= g <= e:
                    continue
                for r in (0, 1) if length > 1 else (0,):
                    s_in, s_out = (e, u) if r else (u, e)
                    if g > e:  # ..u-1 | e+1..g | segment | g+1..
                        chain = (u - 1, e + 1, e + 1, g, 0, g, s_in, u, e, r, s_out, g + 1)
                    else:  # ..g | segment | g+1..u-1 | e+1..
                        chain = (g, s_in, u, e, r, s_out, g + 1, g + 1, u - 1, 0, u - 1, e + 1)
                    rows.append((u, e, g, r) + chain + (max(e, g),))
    if not rows:  # K = 1: one impossible candidate keeps the shapes non-empty
        rows.append((1, 1, 0, 0, 0, 1, 1, 1, 0, 1, 2, 2, 2, 0, 2, 3, route_len + 1))
    return _Moves(*np.asarray(rows, np.int32).T)


class _Tables(NamedTuple):
    """Per-route pricing tables over nodes ``0..K+2`` (see the module docstring)."""

    points: jax.Array  # (K+3, 4, 2) corners of each node (the start point 4 times for depots)
    free: jax.Array  # (K+3,) bool: flights into the node cost nothing
    reach: jax.Array  # (K+3, 4, 4) A
    flights: jax.Array  # (K+3, K+3, 4, 4) X
    pieces: jax.Array  # (K+3, K+3, 4, 4) W
    prefix: jax.Array  # (K+3, 4) F
    suffix: jax.Array  # (K+3, 4) B
    cost: jax.Array  # () flights of the route at its optimal modes


def _route_tables(
    geom: _Geometry, start: jax.Array, rts: jax.Array, areas: jax.Array, length: jax.Array
) -> _Tables:
    """Pricing tables of one route: ``areas`` (K,) of which the first ``length`` are real."""
    route_len = areas.shape[0]
    nodes = jnp.arange(route_len + 3)
    is_area = (nodes >= 1) & (nodes <= length)
    a = areas[jnp.clip(nodes - 1, 0, route_len - 1)]
    points = jnp.where(is_area[:, None, None], geom.corners[a], start)
    # Depots: four copies of the start point, entered at one and left at any for free.
    reach = jnp.where(is_area[:, None, None], geom.reach[a], 0.0)
    free = (nodes > length) & ~rts
    flights = _flights(points[:, None], points[None, :], jnp.broadcast_to(free, (nodes.size, nodes.size)))
    hops = _matmat(flights[nodes[:-1], nodes[1:]], reach[1:])  # leave v -> leave v+1

    # W[:, v] column by column: W[u, v+1] = W[u, v] hops[v]; W[v, v] = A[v].
    col0 = jnp.where((nodes == 0)[:, None, None], reach[0], jnp.inf)

    def extend(col, v):
        nxt = jnp.where((nodes == v + 1)[:, None, None], reach[v + 1], _matmat(col, hops[v]))
        return nxt, nxt

    _, cols = lax.scan(extend, col0, nodes[:-1])
    pieces = jnp.swapaxes(jnp.concatenate([col0[None], cols]), 0, 1)  # [u, v]
    prefix = pieces[0, :, 0, :]  # the start's 4 corners are one point: row 0 suffices
    suffix = jnp.min(pieces[:, length + 1], axis=-1)
    suffix = jnp.where((nodes > length)[:, None], 0.0, suffix)
    return _Tables(points, free, reach, flights, pieces, prefix, suffix, jnp.min(prefix[length + 1]))


def _piece(tab: _Tables, i: jax.Array, j: jax.Array, backwards: jax.Array) -> jax.Array:
    """(C, 4, 4) entry-to-exit cost of walking nodes i..j; backwards (entering j,
    leaving i) it is the transpose, as every A is symmetric."""
    w = tab.pieces[i, j]
    return jnp.where(backwards[:, None, None], jnp.swapaxes(w, -1, -2), w)


def _intra_costs(tab: _Tables, mv: _Moves, length: jax.Array) -> jax.Array:
    """(C,) flight cost of the route after each candidate move (inf if impossible)."""
    v = _vecmat(tab.prefix[mv.p0], tab.flights[mv.p0, mv.q1])
    v = _vecmat(v, _piece(tab, mv.i1, mv.j1, mv.r1.astype(bool)))
    v = _vecmat(v, tab.flights[mv.p1, mv.q2])
    v = _vecmat(v, _piece(tab, mv.i2, mv.j2, mv.r2.astype(bool)))
    v = _vecmat(v, tab.flights[mv.p2, mv.q3])
    cost = jnp.min(v + tab.suffix[mv.q3], axis=-1)
    return jnp.where(mv.need <= length, cost, jnp.inf)


class _Insertions(NamedTuple):
    """Per round, for every route ``r`` (M), area ``y`` of its pool (T), node ``u`` and gap
    ``g`` (between nodes ``g`` and ``g+1``, ``0..K``), vectors over 4 corners:

    - ``into[r, y, g]``: start, nodes ``..g``, ``y``: cost to leave ``y`` (``g`` in ``0..K+2``);
    - ``after[r, y, g]``: from leaving ``y``, nodes ``g..``, home (``g`` in ``0..K+2``);
    - ``via[r, y, g]``: from leaving node ``g``, ``y``, nodes ``g+1..``, home;
    - ``upto[r, y, g]``: start, nodes ``..g``, ``y``: cost to enter node ``g+1``;
    - ``skip_to[r, u-1, g]``: start, nodes ``..u-1, u+1..g``: cost to leave node ``g``;
    - ``skip_from[r, u-1, g]``: from entering node ``g+1``, nodes ``..u-1, u+1..``, home.
    """

    into: jax.Array
    after: jax.Array
    via: jax.Array
    upto: jax.Array
    skip_to: jax.Array
    skip_from: jax.Array


def _skips(tab: _Tables) -> tuple[jax.Array, jax.Array]:
    """One route's (K, K+1, 4) ``skip_to`` and ``skip_from`` (see :class:`_Insertions`)."""
    k = tab.points.shape[0] - 3
    u = jnp.arange(1, k + 1)
    skip = tab.flights[u - 1, u + 1]  # (K, 4, 4) node u-1 straight to u+1
    skip_to = _vecmat(_vecmat(tab.prefix[u - 1], skip)[:, None], tab.pieces[2 : k + 2, : k + 1])
    rest = _matvec(skip, tab.suffix[u + 1])  # (K, 4) from leaving u-1, skipping u
    skip_from = _matvec(jnp.swapaxes(tab.pieces[1 : k + 2, :k], 0, 1), rest[:, None])
    return skip_to, skip_from


def _insertions(tabs: _Tables, geom: _Geometry, pool: jax.Array) -> _Insertions:
    """The tables of :class:`_Insertions` for the (M, T) areas ``pool`` of each route."""
    k = tabs.points.shape[1] - 3
    corners = geom.corners[pool][:, :, None, None, :, :]  # (M, T, 1, 1, 4, 2)
    d = problem.distance(tabs.points[:, None, :, :, None, :], corners)
    fly_out = jnp.where(tabs.free[:, None, :, None, None], 0.0, jnp.swapaxes(d, -1, -2))
    reach = geom.reach[pool][:, :, None]
    into = _vecmat(_vecmat(tabs.prefix[:, None], d), reach)
    after = _matvec(fly_out, tabs.suffix[:, None])
    via = _matvec(d[:, :, : k + 1], _matvec(reach, after[:, :, 1 : k + 2]))
    upto = _vecmat(into[:, :, : k + 1], fly_out[:, :, 1 : k + 2])
    skip_to, skip_from = jax.vmap(_skips)(tabs)
    return _Insertions(into, after, via, upto, skip_to, skip_from)


def _replaced_cost(tabs: _Tables, geom: _Geometry, route, node, area) -> jax.Array:
    """Flight cost of ``route`` with its ``node`` replaced by ``area`` (batched tables; (C,) indices)."""
    into = _flights(tabs.points[route, node - 1], geom.corners[area], jnp.zeros((), bool))
    out = _flights(geom.corners[area], tabs.points[route, node + 1], tabs.free[route, node + 1])
    v = _vecmat(_vecmat(_vecmat(tabs.prefix[route, node - 1], into), geom.reach[area]), out)
    return jnp.min(v + tabs.suffix[route, node + 1], axis=-1)


def _exchange_costs(
    tabs: _Tables, geom: _Geometry, ins: _Insertions, route, node, area, pooled, length
) -> tuple[jax.Array, jax.Array]:
    """Flight cost of ``route`` with ``node`` removed and ``area`` put in the best gap,
    and that gap (``node - 1``: in the node's place). All (C,) arrays; ``pooled`` is
    the area's index in the route's pool, or -1: then only in place."""
    gaps = jnp.arange(ins.via.shape[2])
    g, u = gaps[None, :], node[:, None]
    in_place = _replaced_cost(tabs, geom, route, node, area)
    p = jnp.maximum(pooled, 0)
    # Later gap: ..u-1, u+1..g, area, g+1..; earlier gap: ..g, area, g+1..u-1, u+1..
    later = jnp.min(ins.skip_to[route, node - 1] + ins.via[route, p], axis=-1)
    earlier = jnp.min(ins.upto[route, p] + ins.skip_from[route, node - 1], axis=-1)
    moved = jnp.where((g > u) & (g <= length[:, None]), later, jnp.where(g < u - 1, earlier, jnp.inf))
    cost = jnp.where(g == u - 1, in_place[:, None], jnp.where(pooled[:, None] >= 0, moved, jnp.inf))
    best = jnp.argmin(cost, axis=-1)
    return jnp.take_along_axis(cost, best[:, None], -1)[:, 0], best.astype(jnp.int32)


def _moved_order(row: jax.Array, u, e, g, r) -> jax.Array:
    """Route ``row`` (K,) after moving nodes u..e (reversed if r) to the gap after g."""
    w = jnp.arange(1, row.shape[0] + 1)  # node of each slot
    size = e - u + 1

    def segment(k):
        return jnp.where(r, e - k, u + k)

    forward = jnp.where(
        w < u, w, jnp.where(w <= g - size, w + size, jnp.where(w <= g, segment(w - (g - size + 1)), w))
    )
    backward = jnp.where(
        w <= g, w, jnp.where(w <= g + size, segment(w - g - 1), jnp.where(w <= e, w - size, w))
    )
    return row[jnp.where(g > e, forward, backward) - 1]


def _nearest_areas(inst: Instance, d: jax.Array, count: int) -> jax.Array:
    """(N, count) nearest other real areas by centre distance ``d`` (N, N)."""
    n = d.shape[0]
    mask = inst.area_mask[None, :] & ~jnp.eye(n, dtype=bool)
    return lax.top_k(jnp.where(mask, -d, -jnp.inf), count)[1].astype(jnp.int32)


class _Exchanges(NamedTuple):
    """Exchange candidates (C = N * neighbours): area ``x`` at node ``ux`` of route
    ``rx`` goes to route ``ry`` at gap ``gy``, area ``y`` at node ``uy`` of ``ry``
    to ``rx`` at gap ``gx`` (gap ``node - 1``: in place)."""

    gain: jax.Array
    x: jax.Array
    rx: jax.Array
    ux: jax.Array
    gx: jax.Array
    y: jax.Array
    ry: jax.Array
    uy: jax.Array
    gy: jax.Array


def _exchanges(geom, tabs, routes, lengths, centre_d, near, pool_size) -> _Exchanges:
    num_agents, route_len = routes.shape
    n = geom.scan.shape[0]
    real = jnp.arange(route_len)[None, :] < lengths[:, None]
    slot_ids = jnp.arange(num_agents * route_len, dtype=jnp.int32).reshape(num_agents, route_len)
    slot_of = jnp.full((n,), -1, jnp.int32).at[jnp.where(real, routes, n)].set(slot_ids, mode="drop")
    route_of = jnp.where(slot_of >= 0, slot_of // route_len, -1)

    # Reinsertion tables cover, per route, only the pool_size areas of other
    # routes nearest to it (by centre distance): they cost O(M T K) per round.
    to_route = jnp.min(jnp.where(real[:, :, None], centre_d[routes], jnp.inf), axis=1)  # (M, N)
    outside = (route_of[None, :] != jnp.arange(num_agents)[:, None]) & (route_of[None, :] >= 0)
    to_route = jnp.where(outside, to_route, jnp.inf)
    pool = lax.top_k(-to_route, pool_size)[1]
    in_pool = jnp.isfinite(jnp.take_along_axis(to_route, pool, -1))
    pool_slot = jnp.full((num_agents, n), -1, jnp.int32).at[
        jnp.arange(num_agents)[:, None], jnp.where(in_pool, pool, n)
    ].set(jnp.broadcast_to(jnp.arange(pool_size, dtype=jnp.int32), pool.shape), mode="drop")
    ins = _insertions(tabs, geom, pool)

    x = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], near.shape).reshape(-1)
    y = near.reshape(-1)
    sx, sy = slot_of[x], slot_of[y]
    ok = (sx >= 0) & (sy >= 0) & (route_of[x] != route_of[y])
    sx, sy = jnp.where(ok, sx, 0), jnp.where(ok, sy, 0)
    rx, ry = sx // route_len, sy // route_len
    ux, uy = sx % route_len + 1, sy % route_len + 1
    # A half whose area is not in the other route's pool may only swap in place.
    new_x, gx = _exchange_costs(tabs, geom, ins, rx, ux, y, pool_slot[rx, y], lengths[rx])
    new_y, gy = _exchange_costs(tabs, geom, ins, ry, uy, x, pool_slot[ry, x], lengths[ry])
    # Scans move with their areas: their sum over the two routes is unchanged.
    gain = jnp.where(ok, tabs.cost[rx] + tabs.cost[ry] - new_x - new_y, -jnp.inf)
    return _Exchanges(gain, x, rx, ux, gx, y, ry, uy, gy)


def _pick(gain: jax.Array, r1: jax.Array, r2: jax.Array, cost: jax.Array) -> jax.Array:
    """(C,) bool: greedily by decreasing gain, the worthwhile moves (touching routes
    ``r1``, ``r2``) whose routes no move picked before touches."""
    num_agents = cost.shape[0]
    scale = 1.0 + cost[r1] + jnp.where(r1 != r2, cost[r2], 0.0)
    worth = gain > _TOLERANCE_ULPS * jnp.finfo(scale.dtype).eps * scale

    def pick(_, carry):
        chosen, used = carry
        free = worth & ~chosen & ~used[r1] & ~used[r2]
        i = jnp.argmax(jnp.where(free, gain, -jnp.inf))
        take = free[i]
        used = used.at[r1[i]].set(used[r1[i]] | take).at[r2[i]].set(used[r2[i]] | take)
        return chosen.at[i].set(chosen[i] | take), used

    # Each pick takes a route, so num_agents picks exhaust them.
    init = (jnp.zeros(gain.shape, bool), jnp.zeros((num_agents,), bool))
    return lax.fori_loop(0, num_agents, pick, init)[0]


def _search_round(geom, inst, routes, lengths, centre_d, near, moves, pool_size):
    """One round: (new routes, whether any move was applied)."""
    num_agents, route_len = routes.shape
    tabs = jax.vmap(_route_tables, (None, 0, None, 0, 0))(
        geom, inst.agents, inst.return_to_start, routes, lengths
    )
    costs = jax.vmap(lambda tab, length: _intra_costs(tab, moves, length))(tabs, lengths)  # (M, C)
    best = jnp.argmin(costs, axis=-1)
    intra_gain = tabs.cost - jnp.take_along_axis(costs, best[:, None], -1)[:, 0]
    ex = _exchanges(geom, tabs, routes, lengths, centre_d, near, pool_size)

    # All exchanges compete (no top-k), so the picked set does not depend on padded agents.
    own = jnp.arange(num_agents)
    chosen = _pick(
        jnp.concatenate([intra_gain, ex.gain]),
        jnp.concatenate([own, ex.rx]),
        jnp.concatenate([own, ex.ry]),
        tabs.cost,
    )

    # Per route: optionally put a new area in one slot, then move nodes u..e to
    # the gap after g (u = e = 1, g = 0: the identity). Each route gets one move at most.
    take_intra, take_swap = chosen[:num_agents], chosen[num_agents:]
    u, e, g, r = (jnp.where(take_intra, jnp.asarray(a)[best], d) for a, d in
                  ((moves.U, 1), (moves.E, 1), (moves.G, 0), (moves.R, 0)))
    slot = jnp.full((num_agents,), route_len, jnp.int32)
    put = jnp.zeros((num_agents,), routes.dtype)
    for route, node, gap, area in ((ex.rx, ex.ux, ex.gx, ex.y), (ex.ry, ex.uy, ex.gy, ex.x)):
        target = jnp.where(take_swap, route, num_agents)
        slot = slot.at[target].set(node - 1, mode="drop")
        put = put.at[target].set(area, mode="drop")
        u, e = u.at[target].set(node, mode="drop"), e.at[target].set(node, mode="drop")
        g, r = g.at[target].set(gap, mode="drop"), r.at[target].set(0, mode="drop")

    def apply(row, slot, put, u, e, g, r):
        return _moved_order(row.at[slot].set(put, mode="drop"), u, e, g, r)

    return jax.vmap(apply)(routes, slot, put, u, e, g, r), jnp.any(chosen)


def _refine_one(
    inst: Instance, sol: Solution, rounds: jax.Array, route_len: int, window: int, neighbours: int, pool: int
) -> Solution:
    geom = _geometry(inst)
    t, real = _slots(inst, route_len)
    routes = _to_routes(sol.area, t, real)
    lengths = jnp.sum(real.astype(jnp.int32), axis=-1)
    n = sol.area.shape[-1]
    centre_d = problem.distance(inst.centers[:, None, :], inst.centers[None, :, :])
    near = _nearest_areas(inst, centre_d, max(1, min(neighbours, n - 1)))
    pool = max(1, min(pool, n))
    moves = _move_table(route_len, window)

    def cond(state):
        _, done, improved = state
        return (done < rounds) & improved

    def body(state):
        routes, done, _ = state
        routes, improved = _search_round(geom, inst, routes, lengths, centre_d, near, moves, pool)
        return routes, done + 1, improved

    routes, _, _ = lax.while_loop(cond, body, (routes, jnp.zeros((), jnp.int32), jnp.ones((), bool)))

    # Back to decision order; every area carries its input modes into refine_modes,
    # so an agent whose order did not change keeps them unless the DP is strictly better.
    steps = jnp.arange(n)
    placed = jnp.where(steps < inst.num_areas, sol.area, n)
    corner_of = jnp.zeros((n,), sol.corner.dtype).at[placed].set(sol.corner, mode="drop")
    pattern_of = jnp.zeros((n,), sol.pattern.dtype).at[placed].set(sol.pattern, mode="drop")
    area = _from_routes(sol.area, routes, t, real)
    moved = sol.replace(
        area=area,
        corner=_from_routes(sol.corner, corner_of[routes], t, real),
        pattern=_from_routes(sol.pattern, pattern_of[routes], t, real),
    )
    out = _refine_modes_one(inst, moved, route_len)
    # <=, not <: with no move taken this is exactly refine_modes, whose per-agent
    # gains may vanish in the float sum over agents.
    keep = problem.evaluate(inst, out)[0] <= problem.evaluate(inst, sol)[0]
    return jax.tree.map(lambda a, b: jnp.where(keep, a, b), out, sol)


# --------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------


def _concrete_route_length(instances: Instance) -> int | None:
    """``max ceil(n / m)`` over a batch, or None when the masks are traced."""
    try:
        n = np.asarray(instances.num_areas).reshape(-1)
        m = np.maximum(np.asarray(instances.num_agents).reshape(-1), 1)
    except jax.errors.TracerArrayConversionError:
        return None
    return max(1, int(np.max(-(-n // m))))


def max_route_length(instances: Instance) -> int:
    """Static route length ``K`` for a batch: ``max ceil(n / m)``, or ``N`` when traced
    (any ``m >= 1`` is then possible)."""
    k = _concrete_route_length(instances)
    return int(instances.half_sizes.shape[-1]) if k is None else k


@functools.partial(jax.jit, static_argnames="route_len")
def _refine_modes_batch(instances: Instance, solution: Solution, route_len: int) -> Solution:
    return jax.vmap(lambda i, s: _refine_modes_one(i, s, route_len))(instances, solution)


@functools.partial(jax.jit, static_argnames=("route_len", "window", "neighbours", "pool", "chunk"))
def _refine_batch(instances, solution, rounds, route_len, window, neighbours, pool, chunk):
    def one(args):
        inst, sol = args
        return _refine_one(inst, sol, rounds, route_len, window, neighbours, pool)

    # Chunks bound the memory of the vmapped candidate tables.
    return lax.map(one, (instances, solution), batch_size=chunk)


def refine_modes(instances: Instance, solution: Solution, *, route_len: int | None = None) -> Solution:
    """Optimal (corner, pattern) of every area for the agents' current orders (batched).

    An agent's modes change only where its tour gets strictly shorter, so the
    result is never costlier and is identical when nothing improves.
    ``route_len`` (static) overrides :func:`max_route_length`.
    """
    k = max_route_length(instances) if route_len is None else route_len
    return _refine_modes_batch(instances, solution, k)


def refine(
    instances: Instance,
    solution: Solution,
    rounds: int = 10,
    *,
    route_len: int | None = None,
    window: int = 16,
    neighbours: int = 16,
    pool: int = 32,
    chunk: int | None = None,
) -> Solution:
    """Local search (2-opt, or-opt, exchanges) at mode-optimal cost, then :func:`refine_modes` (batched).

    At most ``rounds`` rounds (traced: no recompilation), stopping early when
    no move improves. Static knobs: ``window`` bounds the reach of 2-opt and
    or-opt moves, ``neighbours`` the exchange partners of each area, ``pool``
    the areas each route may take into any gap (others only in place),
    ``chunk`` the instances searched at once, vmapped (default: 1 on CPU,
    where a vmapped while-loop only waits for its slowest instance, else 64).
    ``route_len`` (static) overrides :func:`max_route_length`; under an outer
    ``jit`` pass it, computed outside, or routes get ``N`` slots (with a warning).
    Returns the input where the result would cost more.
    """
    k = route_len
    if k is None:
        k = _concrete_route_length(instances)
        if k is None:
            warnings.warn(
                "refine traced under an outer jit cannot read n and m, so routes get N slots "
                "(correct but slower); pass route_len=max_route_length(instances) from outside",
                stacklevel=2,
            )
            k = int(instances.half_sizes.shape[-1])
    if chunk is None:
        chunk = 1 if jax.default_backend() == "cpu" else 64
    rounds = jnp.asarray(rounds, jnp.int32)
    return _refine_batch(instances, solution, rounds, k, window, neighbours, pool, chunk)
