"""Local-search moves and their exact prices at mode-optimal cost.

Pricing is the mode DP of :mod:`~armata_jax.refine.mode_dp`, collapsed onto
corners: every mode enters and leaves its area at corners, so between two areas
the state is a corner (4, not 8), and an area is the 4 x 4 matrix ``A``
(``reach`` of :class:`~armata_jax.refine.mode_dp.Geometry`). For one route,
nodes are ``0`` (the start), ``1..L`` (the areas in order) and ``L+1..K+2``
(the agent's home, where flights in follow
:func:`armata_jax.problem.home_flight`, free unless ``return_to_start``). With
``X[p, q]`` the 4 x 4 flights from node ``p``'s corners to node ``q``'s and
``W[u, v] = A[u] X[u, u+1] A[u+1] ... A[v]`` (min-plus; enter ``u`` to leave
``v``), a move that cuts the route into original pieces and reconnects them
costs a short chain ``F[p0] X W X W X B[q3]``, with ``F[p] = W[0, p]``
(prefix) and ``B[q]`` the min over ``W[q, L+1]`` (suffix): every candidate is
priced exactly in O(1) products after O(K^2) per route. A piece walked
backwards costs ``W`` transposed: the same points in the opposite order, as
``A`` is symmetric (a sweep's exit corner map is an involution). Prices are
flights only: scans are constant per area, and the search adds them where a
route's length counts (the ``"makespan"`` objective).

Candidates (``window``, ``neighbours`` and ``pool`` keep their number linear in ``n``):

- 2-opt: reverse route nodes ``u..v``, ``v - u <= window``;
- or-opt: move nodes ``u..u+l-1`` (``l = 1..3``), forwards or reversed, to a gap
  at most ``window`` nodes away;
- exchange: swap area ``x`` with one of its ``neighbours`` nearest areas ``y``
  (by centre distance) on another agent's route; each goes in the other's place
  or, where it is among the ``pool`` areas nearest to its new route, in the best
  gap of that route (SWAP*-like; every agent keeps its count). Priced exactly
  from per-round tables of every pool area next to every node of every route;
- segment exchange (cross-exchange of equal lengths): the 2 or 3 areas starting,
  or ending, at area ``x`` trade places with as many starting, or ending, at one
  of its ``segments`` nearest areas on another route; each segment enters its
  new route in whichever direction is cheaper. Priced exactly from the two
  routes' tables alone (:func:`segment_costs`).

That is about ``5 K min(K, 2 window)`` intra-route candidates per route,
``N neighbours`` exchanges (each over ``K + 1`` gaps) and ``4 N segments``
segment exchanges (each priced 4 ways), after tables of
``O(M K^2 + M pool K)`` 4 x 4 products.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from armata_jax import problem
from armata_jax.refine.mode_dp import Geometry

MAX_SEGMENT = 3  # or-opt moves segments of 1..3 areas


# --------------------------------------------------------------------------
# Min-plus algebra over corners
# --------------------------------------------------------------------------


def _vecmat(v: jax.Array, mat: jax.Array) -> jax.Array:
    """Min-plus row vector times matrix over the last two axes: (..., k) x (..., k, k)."""
    return jnp.min(v[..., :, None] + mat, axis=-2)


def _matvec(mat: jax.Array, v: jax.Array) -> jax.Array:
    """Min-plus matrix times column vector over the last two axes: (..., k, k) x (..., k)."""
    return jnp.min(mat + v[..., None, :], axis=-1)


def _matmat(a: jax.Array, b: jax.Array) -> jax.Array:
    """Min-plus matrix product over the last two axes."""
    return jnp.min(a[..., :, :, None] + b[..., None, :, :], axis=-2)


# Corner-major forms: corners on the leading axes, the many candidates after
# them. XLA:CPU vectorises elementwise work along the last axis, so candidates
# there make the 4 x 4 products several times faster than corners there.


def _cm(x: jax.Array, corner_axes: int) -> jax.Array:
    """``x`` with its last ``corner_axes`` axes (corners, or corner x corner) moved to the front."""
    return jnp.moveaxis(x, tuple(range(x.ndim - corner_axes, x.ndim)), tuple(range(corner_axes)))


def _cm_vecmat(v: jax.Array, mat: jax.Array) -> jax.Array:
    """Corner-major min-plus row vector times matrix: (4, ...) x (4, 4, ...)."""
    return jnp.min(v[:, None] + mat, axis=0)


def _cm_matvec(mat: jax.Array, v: jax.Array) -> jax.Array:
    """Corner-major min-plus matrix times column vector: (4, 4, ...) x (4, ...)."""
    return jnp.min(mat + v[None], axis=1)


def _cm_flights(exits: jax.Array, entries: jax.Array, free: jax.Array) -> jax.Array:
    """Corner-major (4, 4, ...) flights from (4, 2, ...) exit points to (4, 2, ...) entry points; 0 where ``free``."""
    return jnp.where(free, 0.0, problem.distance(exits[:, None], entries[None, :], axis=2))


def _flights(exits: jax.Array, entries: jax.Array, free: jax.Array) -> jax.Array:
    """(..., a, b) distances from each of a exit points to each of b entry points; 0 where ``free``."""
    d = problem.distance(exits[..., :, None, :], entries[..., None, :, :])
    return jnp.where(free[..., None, None], 0.0, d)


# --------------------------------------------------------------------------
# Intra-route moves: 2-opt and or-opt
# --------------------------------------------------------------------------


class MoveTable(NamedTuple):
    """Static intra-route candidates, one entry per candidate (numpy int32).

    The new order: nodes ``first..last`` go, reversed if ``reverse``, to the
    gap after node ``gap`` (``gap = first - 1`` with ``reverse``: in place,
    i.e. 2-opt). Its cost is the chain ``F[leave0] X[leave0, enter1] W1
    X[leave1, enter2] W2 X[leave2, enter3] B[enter3]`` (see the module
    docstring), piece ``Wk = W[fromk, tok]``, transposed if ``reversedk``.

    Attributes:
      first: first node of the moved (or reversed) segment.
      last: last node of that segment.
      gap: the segment goes between nodes ``gap`` and ``gap + 1``.
      reverse: 1 if the segment is walked backwards.
      leave0: last node of the kept prefix ``0..leave0``.
      enter1: node the first reconnecting flight enters (an end of piece 1).
      from1: lower node of piece 1 (original nodes ``from1..to1``).
      to1: upper node of piece 1.
      reversed1: 1 if piece 1 is walked from ``to1`` down to ``from1``.
      leave1: node piece 1 is left at (its other end).
      enter2: node the second flight enters (an end of piece 2).
      from2: lower node of piece 2.
      to2: upper node of piece 2.
      reversed2: 1 if piece 2 is walked backwards.
      leave2: node piece 2 is left at.
      enter3: first node of the kept suffix ``enter3..`` (home included).
      min_length: the move exists only for routes of at least this many areas.
    """

    first: np.ndarray
    last: np.ndarray
    gap: np.ndarray
    reverse: np.ndarray
    leave0: np.ndarray
    enter1: np.ndarray
    from1: np.ndarray
    to1: np.ndarray
    reversed1: np.ndarray
    leave1: np.ndarray
    enter2: np.ndarray
    from2: np.ndarray
    to2: np.ndarray
    reversed2: np.ndarray
    leave2: np.ndarray
    enter3: np.ndarray
    min_length: np.ndarray


@functools.lru_cache(maxsize=None)
def move_table(route_len: int, window: int) -> MoveTable:
    """All 2-opt and or-opt candidates of a route of ``route_len`` slots within ``window``."""
    rows: list[MoveTable] = []  # one candidate each, ints
    # 2-opt, as a two-piece chain: the tail W[v+1, v+1] X[v+1, v+2] B[v+2] is B[v+1].
    for u in range(1, route_len + 1):
        for v in range(u + 1, min(route_len, u + window) + 1):
            rows.append(MoveTable(
                first=u, last=v, gap=u - 1, reverse=1,
                leave0=u - 1, enter1=v, from1=u, to1=v, reversed1=1, leave1=u,
                enter2=v + 1, from2=v + 1, to2=v + 1, reversed2=0, leave2=v + 1,
                enter3=v + 2, min_length=v,
            ))
    for length in range(1, MAX_SEGMENT + 1):  # or-opt
        for u in range(1, route_len - length + 2):
            e = u + length - 1
            for g in range(max(0, u - 1 - window), min(route_len, e + window) + 1):
                if u - 1 <= g <= e:
                    continue
                for r in (0, 1) if length > 1 else (0,):
                    s_in, s_out = (e, u) if r else (u, e)
                    if g > e:  # ..u-1 | e+1..g | segment | g+1..
                        chain = dict(leave0=u - 1, enter1=e + 1, from1=e + 1, to1=g, reversed1=0, leave1=g,
                                     enter2=s_in, from2=u, to2=e, reversed2=r, leave2=s_out, enter3=g + 1)
                    else:  # ..g | segment | g+1..u-1 | e+1..
                        chain = dict(leave0=g, enter1=s_in, from1=u, to1=e, reversed1=r, leave1=s_out,
                                     enter2=g + 1, from2=g + 1, to2=u - 1, reversed2=0, leave2=u - 1,
                                     enter3=e + 1)
                    rows.append(MoveTable(first=u, last=e, gap=g, reverse=r, min_length=max(e, g), **chain))
    if not rows:  # K = 1: one impossible candidate keeps the shapes non-empty
        rows.append(MoveTable(
            first=1, last=1, gap=0, reverse=0,
            leave0=0, enter1=1, from1=1, to1=1, reversed1=0, leave1=1,
            enter2=2, from2=2, to2=2, reversed2=0, leave2=2,
            enter3=3, min_length=route_len + 1,
        ))
    return MoveTable(*np.asarray(rows, np.int32).T)


class RouteTables(NamedTuple):
    """Pricing tables of one route over nodes ``0..K+2`` (see the module docstring).

    Attributes:
      points: (K+3, 4, 2) corners of each node (for depots, the start or the
        home point 4 times).
      free: (K+3,) bool, flights into the node cost nothing (home, unless ``return_to_start``).
      reach: (K+3, 4, 4) ``A``.
      flights: (K+3, K+3, 4, 4) ``X``.
      pieces: (K+3, K+3, 4, 4) ``W``.
      prefix: (K+3, 4) ``F``.
      suffix: (K+3, 4) ``B``.
      cost: () flights of the route at its optimal modes.
    """

    points: jax.Array
    free: jax.Array
    reach: jax.Array
    flights: jax.Array
    pieces: jax.Array
    prefix: jax.Array
    suffix: jax.Array
    cost: jax.Array


def route_tables(
    geom: Geometry, start: jax.Array, rts: jax.Array, areas: jax.Array, length: jax.Array,
    home: jax.Array | None = None,
) -> RouteTables:
    """Pricing tables of one route from ``start`` to ``home`` (None: the start):
    ``areas`` (K,) of which the first ``length`` are real."""
    route_len = areas.shape[0]
    nodes = jnp.arange(route_len + 3)
    is_area = (nodes >= 1) & (nodes <= length)
    a = areas[jnp.clip(nodes - 1, 0, route_len - 1)]
    depot = start if home is None else jnp.where((nodes == 0)[:, None, None], start, home)
    points = jnp.where(is_area[:, None, None], geom.corners[a], depot)
    # Depots: four copies of one point, entered at one and left at any for free.
    reach = jnp.where(is_area[:, None, None], geom.reach[a], 0.0)
    # problem.home_flight: the flight home is free unless return_to_start.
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
    return RouteTables(points, free, reach, flights, pieces, prefix, suffix, jnp.min(prefix[length + 1]))


def _piece(pieces: jax.Array, i: jax.Array, j: jax.Array, backwards: jax.Array) -> jax.Array:
    """Corner-major (4, 4, C) entry-to-exit cost of walking nodes i..j (``pieces``:
    corner-major ``W``); backwards (entering j, leaving i) it is the transpose, as
    every A is symmetric."""
    w = pieces[:, :, i, j]
    return jnp.where(backwards, jnp.swapaxes(w, 0, 1), w)


def intra_costs(tab: RouteTables, mv: MoveTable, length: jax.Array) -> jax.Array:
    """(C,) flight cost of the route after each candidate move (inf if impossible)."""
    pieces, flights = _cm(tab.pieces, 2), _cm(tab.flights, 2)
    v = _cm_vecmat(_cm(tab.prefix, 1)[:, mv.leave0], flights[:, :, mv.leave0, mv.enter1])
    v = _cm_vecmat(v, _piece(pieces, mv.from1, mv.to1, mv.reversed1.astype(bool)))
    v = _cm_vecmat(v, flights[:, :, mv.leave1, mv.enter2])
    v = _cm_vecmat(v, _piece(pieces, mv.from2, mv.to2, mv.reversed2.astype(bool)))
    v = _cm_vecmat(v, flights[:, :, mv.leave2, mv.enter3])
    cost = jnp.min(v + _cm(tab.suffix, 1)[:, mv.enter3], axis=0)
    return jnp.where(mv.min_length <= length, cost, jnp.inf)


def moved_order(row: jax.Array, first, last, gap, reverse) -> jax.Array:
    """Route ``row`` (K,) after moving nodes ``first..last`` (reversed if
    ``reverse``) to the gap after node ``gap``."""
    u, e, g, r = first, last, gap, reverse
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


# --------------------------------------------------------------------------
# Inter-route moves: exchanges
# --------------------------------------------------------------------------


class Insertions(NamedTuple):
    """Per round, for every route ``r`` (M), area ``y`` of its pool (T), node ``u`` and gap
    ``g`` (between nodes ``g`` and ``g+1``, ``0..K``), corner-major vectors: ``[c, r, y, g]``.

    Attributes:
      into: ``[:, r, y, g]`` start, nodes ``..g``, ``y``: cost to leave ``y`` (``g`` in ``0..K+2``).
      after: ``[:, r, y, g]`` from leaving ``y``, nodes ``g..``, home (``g`` in ``0..K+2``).
      via: ``[:, r, y, g]`` from leaving node ``g``, ``y``, nodes ``g+1..``, home.
      upto: ``[:, r, y, g]`` start, nodes ``..g``, ``y``: cost to enter node ``g+1``.
      skip_to: ``[:, r, u-1, g]`` start, nodes ``..u-1, u+1..g``: cost to leave node ``g``.
      skip_from: ``[:, r, u-1, g]`` from entering node ``g+1``, nodes ``..u-1, u+1..``, home.
    """

    into: jax.Array
    after: jax.Array
    via: jax.Array
    upto: jax.Array
    skip_to: jax.Array
    skip_from: jax.Array


def _skips(tab: RouteTables) -> tuple[jax.Array, jax.Array]:
    """One route's (K, K+1, 4) ``skip_to`` and ``skip_from`` (see :class:`Insertions`)."""
    k = tab.points.shape[0] - 3
    u = jnp.arange(1, k + 1)
    skip = tab.flights[u - 1, u + 1]  # (K, 4, 4) node u-1 straight to u+1
    skip_to = _vecmat(_vecmat(tab.prefix[u - 1], skip)[:, None], tab.pieces[2 : k + 2, : k + 1])
    rest = _matvec(skip, tab.suffix[u + 1])  # (K, 4) from leaving u-1, skipping u
    skip_from = _matvec(jnp.swapaxes(tab.pieces[1 : k + 2, :k], 0, 1), rest[:, None])
    return skip_to, skip_from


def insertions(tabs: RouteTables, geom: Geometry, pool: jax.Array) -> Insertions:
    """The tables of :class:`Insertions` for the (M, T) areas ``pool`` of each route
    (``tabs``: every route's :class:`RouteTables`, stacked)."""
    k = tabs.points.shape[1] - 3
    points = _cm(tabs.points, 2)[:, :, :, None, :]  # (4, 2, M, 1, K+3)
    corners = _cm(geom.corners[pool], 2)[..., None]  # (4, 2, M, T, 1)
    d = _cm_flights(points, corners, jnp.zeros((), bool))  # [node corner, area corner]
    fly_out = jnp.where(tabs.free[:, None, :], 0.0, jnp.swapaxes(d, 0, 1))
    reach = _cm(geom.reach[pool], 2)[..., None]
    into = _cm_vecmat(_cm_vecmat(_cm(tabs.prefix, 1)[:, :, None], d), reach)
    after = _cm_matvec(fly_out, _cm(tabs.suffix, 1)[:, :, None])
    via = _cm_matvec(d[..., : k + 1], _cm_matvec(reach, after[..., 1 : k + 2]))
    upto = _cm_vecmat(into[..., : k + 1], fly_out[..., 1 : k + 2])
    skip_to, skip_from = (_cm(x, 1) for x in jax.vmap(_skips)(tabs))
    return Insertions(into, after, via, upto, skip_to, skip_from)


def _replaced_cost(tabs: RouteTables, geom: Geometry, route, node, area) -> jax.Array:
    """Flight cost of ``route`` with its ``node`` replaced by ``area`` (stacked tables; (C,) indices)."""
    points, corners = _cm(tabs.points, 2), _cm(geom.corners, 2)[:, :, area]
    into = _cm_flights(points[:, :, route, node - 1], corners, jnp.zeros((), bool))
    out = _cm_flights(corners, points[:, :, route, node + 1], tabs.free[route, node + 1])
    v = _cm_vecmat(_cm_vecmat(_cm(tabs.prefix, 1)[:, route, node - 1], into), _cm(geom.reach, 2)[:, :, area])
    return jnp.min(_cm_vecmat(v, out) + _cm(tabs.suffix, 1)[:, route, node + 1], axis=0)


def exchange_costs(
    tabs: RouteTables, geom: Geometry, ins: Insertions, route, node, area, pooled, length
) -> tuple[jax.Array, jax.Array]:
    """Flight cost of ``route`` with ``node`` removed and ``area`` put in the best gap,
    and that gap (``node - 1``: in the node's place). All (C,) arrays; ``pooled`` is
    the area's index in the route's pool, or -1: then only in place."""
    gaps = jnp.arange(ins.via.shape[-1])
    g, u = gaps[None, :], node[:, None]
    in_place = _replaced_cost(tabs, geom, route, node, area)
    p = jnp.maximum(pooled, 0)
    # Later gap: ..u-1, u+1..g, area, g+1..; earlier gap: ..g, area, g+1..u-1, u+1..
    later = jnp.min(ins.skip_to[:, route, node - 1] + ins.via[:, route, p], axis=0)
    earlier = jnp.min(ins.upto[:, route, p] + ins.skip_from[:, route, node - 1], axis=0)
    moved = jnp.where((g > u) & (g <= length[:, None]), later, jnp.where(g < u - 1, earlier, jnp.inf))
    cost = jnp.where(g == u - 1, in_place[:, None], jnp.where(pooled[:, None] >= 0, moved, jnp.inf))
    best = jnp.argmin(cost, axis=-1)
    return jnp.take_along_axis(cost, best[:, None], -1)[:, 0], best.astype(jnp.int32)


class Exchanges(NamedTuple):
    """Exchange candidates (C = N * neighbours): area ``x`` leaves route ``route_x``
    and area ``y`` leaves ``route_y``; each goes into the other's route.

    Attributes:
      gain: (C,) flight cost saved over both routes (-inf: no such exchange).
      new_x: (C,) flight cost of ``route_x`` after the exchange.
      new_y: (C,) flight cost of ``route_y`` after the exchange.
      x: (C,) the area leaving ``route_x``.
      route_x: (C,) its route.
      node_x: (C,) its node in that route.
      gap_x: (C,) gap of ``route_x`` that ``y`` enters (``node_x - 1``: in place).
      y: (C,) the area leaving ``route_y``.
      route_y: (C,) its route.
      node_y: (C,) its node in that route.
      gap_y: (C,) gap of ``route_y`` that ``x`` enters (``node_y - 1``: in place).
    """

    gain: jax.Array
    new_x: jax.Array
    new_y: jax.Array
    x: jax.Array
    route_x: jax.Array
    node_x: jax.Array
    gap_x: jax.Array
    y: jax.Array
    route_y: jax.Array
    node_y: jax.Array
    gap_y: jax.Array


def exchanges(
    geom: Geometry,
    tabs: RouteTables,
    routes: jax.Array,
    lengths: jax.Array,
    centre_d: jax.Array,
    near: jax.Array | Pairs,
    pool_size: int,
) -> Exchanges:
    """Every exchange of an area with one of its ``near`` (N, neighbours) areas (or of
    the pairs of a :class:`Pairs` list) on another route, priced exactly
    (``centre_d``: (N, N) centre distances)."""
    num_agents, route_len = routes.shape
    n = geom.scan.shape[0]
    real = jnp.arange(route_len)[None, :] < lengths[:, None]
    slot_of = area_slots(routes, lengths, n)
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
    ins = insertions(tabs, geom, pool)

    x, y, ok, rx, ux, ry, uy = _partner_pairs(slot_of, route_len, near)
    # A half whose area is not in the other route's pool may only swap in place.
    new_x, gx = exchange_costs(tabs, geom, ins, rx, ux, y, pool_slot[rx, y], lengths[rx])
    new_y, gy = exchange_costs(tabs, geom, ins, ry, uy, x, pool_slot[ry, x], lengths[ry])
    # Scans move with their areas: their sum over the two routes is unchanged.
    gain = jnp.where(ok, tabs.cost[rx] + tabs.cost[ry] - new_x - new_y, -jnp.inf)
    return Exchanges(gain, new_x, new_y, x, rx, ux, gx, y, ry, uy, gy)


# --------------------------------------------------------------------------
# Inter-route moves: segment exchanges (cross-exchange of equal lengths)
# --------------------------------------------------------------------------


def area_slots(routes: jax.Array, lengths: jax.Array, n: int) -> jax.Array:
    """(n,) slot ``route * K + position`` of every area on a route, -1 for the others."""
    num_agents, route_len = routes.shape
    real = jnp.arange(route_len)[None, :] < lengths[:, None]
    slot_ids = jnp.arange(num_agents * route_len, dtype=jnp.int32).reshape(num_agents, route_len)
    return jnp.full((n,), -1, jnp.int32).at[jnp.where(real, routes, n)].set(slot_ids, mode="drop")


# A pair list holds this share of the (N, P) neighbour pairs: on uniform maps
# 57-63% of them are distinct (mutual neighbours come twice), so it rarely
# drops any; when it must, the farthest ranks go first.
PAIR_SHARE = 0.7


class Pairs(NamedTuple):
    """A list of neighbour pairs ``(x, y)``, each unordered pair once (:func:`unique_pairs`);
    ``y = -1`` in slots that hold none."""

    x: jax.Array
    y: jax.Array


def unique_pairs(near: jax.Array, area_mask: jax.Array) -> Pairs:
    """The pairs ``(x, near[x, j])`` of the real areas with each unordered pair once
    (of two mutual neighbours, the pair from the smaller ``x``), nearest ranks
    ``j`` first, in ``ceil(PAIR_SHARE * N * P)`` slots. The exchange of ``x`` and
    ``y`` is the move of ``y`` and ``x``, so a round prices each once."""
    n, p = near.shape
    x = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], near.shape)
    mutual = jnp.any(near[near] == x[:, :, None], axis=-1)  # x among y's neighbours
    keep = area_mask[:, None] & area_mask[near] & (near != x) & ~(mutual & (near < x))
    size = min(n * p, math.ceil(PAIR_SHARE * n * p))
    # Rank-major order (all first neighbours, then all second, ...), the kept ones packed to the front.
    keep, x, y = keep.T.reshape(-1), x.T.reshape(-1), near.T.reshape(-1)
    slot = jnp.where(keep, jnp.cumsum(keep.astype(jnp.int32)) - 1, size)
    return Pairs(jnp.zeros((size,), jnp.int32).at[slot].set(x, mode="drop"),
                 jnp.full((size,), -1, jnp.int32).at[slot].set(y, mode="drop"))


# A kick's descent keeps the pairs of a list that lie within its focus routes
# in this share of ``focus * K * P`` slots (its routes' areas times their
# partners): on the test sets and on (20, 400) and (30, 600) at most 55% of
# them do when the focus is not the whole plan (40-50% on average), so it
# rarely drops any; when it must, the farthest ranks go first.
FOCUS_PAIR_SHARE = 0.6


def pairs_within(pairs: Pairs, inside: jax.Array, size: int) -> Pairs:
    """The pairs of ``pairs`` whose two areas are both ``inside`` ((N,) bool), in
    their order, packed into ``size`` slots (any past ``size`` dropped; ``y = -1``
    in slots that hold none)."""
    keep = (pairs.y >= 0) & inside[pairs.x] & inside[jnp.maximum(pairs.y, 0)]
    slot = jnp.where(keep, jnp.cumsum(keep.astype(jnp.int32)) - 1, size)
    return Pairs(jnp.zeros((size,), jnp.int32).at[slot].set(pairs.x, mode="drop"),
                 jnp.full((size,), -1, jnp.int32).at[slot].set(pairs.y, mode="drop"))


def _partner_pairs(slot_of: jax.Array, route_len: int, near: jax.Array | Pairs):
    """Every area ``x`` with each of its ``near`` (N, P) partners ``y``, flattened,
    or the pairs of a :class:`Pairs` list: ``(x, y, ok, route_x, node_x, route_y,
    node_y)``; ``ok`` where both are on routes (padded areas never move, whoever
    their partners are) and the routes differ, the routes and nodes 0 and 1
    elsewhere."""
    if isinstance(near, Pairs):
        x, y = near
        sx, sy = slot_of[x], jnp.where(y >= 0, slot_of[jnp.maximum(y, 0)], -1)
        y = jnp.maximum(y, 0)
    else:
        x = jnp.broadcast_to(jnp.arange(near.shape[0], dtype=jnp.int32)[:, None], near.shape).reshape(-1)
        y = near.reshape(-1)
        sx, sy = slot_of[x], slot_of[y]
    ok = (sx >= 0) & (sy >= 0) & (sx // route_len != sy // route_len)
    sx, sy = jnp.where(ok, sx, 0), jnp.where(ok, sy, 0)
    return x, y, ok, sx // route_len, sx % route_len + 1, sy // route_len, sy % route_len + 1


def segment_costs(tabs: RouteTables, route, first, last, donor, donor_first, donor_last) -> tuple[jax.Array, jax.Array]:
    """Flight costs of ``route`` with nodes ``first..last`` replaced by nodes
    ``donor_first..donor_last`` of route ``donor``: ``(forwards, backwards)``,
    the donor's nodes walked in their order or from ``donor_last`` down. Stacked
    tables, (C,) indices, the pieces in range."""
    points = _cm(tabs.points, 2)  # (4, 2, M, K+3)
    before, after = points[:, :, route, first - 1], points[:, :, route, last + 1]  # (4, 2, C)
    head, tail = points[:, :, donor, donor_first], points[:, :, donor, donor_last]
    free = tabs.free[route, last + 1]
    prefix = _cm(tabs.prefix, 1)[:, route, first - 1]  # (4, C)
    suffix = _cm(tabs.suffix, 1)[:, route, last + 1]
    w = _cm(tabs.pieces, 2)[:, :, donor, donor_first, donor_last]  # enter head, leave tail
    no = jnp.zeros((), bool)
    # Up to the segment's first corner, and from its last corner home, each way.
    to_head, to_tail = (_cm_vecmat(prefix, _cm_flights(before, p, no)) for p in (head, tail))
    from_tail, from_head = (_cm_matvec(_cm_flights(p, after, free), suffix) for p in (tail, head))
    forwards = jnp.min(to_head[:, None] + w + from_tail[None, :], axis=(0, 1))
    # Backwards the piece is w transposed (A is symmetric): enter tail, leave head.
    backwards = jnp.min(to_tail[None, :] + w + from_head[:, None], axis=(0, 1))
    return forwards, backwards


class SegmentExchanges(NamedTuple):
    """Segment-exchange candidates: nodes ``node_x..node_x+size-1`` of ``route_x``
    and ``node_y..node_y+size-1`` of ``route_y`` trade places, each walked
    backwards in its new route if its ``reversed_`` flag says so.

    Attributes:
      gain: (C,) flight cost saved over both routes (-inf: no such exchange).
      new_x, new_y: (C,) flight costs of ``route_x`` and ``route_y`` after it.
      route_x, node_x: (C,) the first route and the first node of its segment.
      route_y, node_y: (C,) the same for the second route.
      size: (C,) areas per segment (2..MAX_SEGMENT).
      reversed_x: (C,) 1 if the second route's segment enters ``route_x`` backwards.
      reversed_y: (C,) 1 if the first route's segment enters ``route_y`` backwards.
    """

    gain: jax.Array
    new_x: jax.Array
    new_y: jax.Array
    route_x: jax.Array
    node_x: jax.Array
    route_y: jax.Array
    node_y: jax.Array
    size: jax.Array
    reversed_x: jax.Array
    reversed_y: jax.Array


def segment_exchanges(tabs: RouteTables, routes: jax.Array, lengths: jax.Array, near: jax.Array | Pairs,
                      num_areas: int | None = None) -> SegmentExchanges:
    """Every exchange of equal segments of 2..MAX_SEGMENT areas between two
    routes whose first (or last) areas are ``near`` (N, partners) neighbours (or
    the pairs of a :class:`Pairs` list, with ``num_areas`` N), each segment in
    either direction, priced exactly."""
    route_len = routes.shape[1]
    n = near.shape[0] if num_areas is None else num_areas
    x, _, ok, rx, ux, ry, uy = _partner_pairs(area_slots(routes, lengths, n), route_len, near)
    # Each neighbour pair anchors segments that start there and segments that end there.
    sizes = jnp.arange(2, MAX_SEGMENT + 1, dtype=jnp.int32)
    size = jnp.repeat(jnp.tile(sizes, 2), x.size)  # (2 anchors * sizes * pairs,)
    ends = jnp.repeat(jnp.arange(2) == 1, sizes.size * x.size)
    rx, ry, ux, uy, ok = (jnp.tile(a, 2 * sizes.size) for a in (rx, ry, ux, uy, ok))
    ax = jnp.where(ends, ux - size + 1, ux)
    ay = jnp.where(ends, uy - size + 1, uy)
    bx, by = ax + size - 1, ay + size - 1
    ok = ok & (ax >= 1) & (ay >= 1) & (bx <= lengths[rx]) & (by <= lengths[ry])
    ax, ay = jnp.where(ok, ax, 1), jnp.where(ok, ay, 1)
    bx, by = jnp.where(ok, bx, 1), jnp.where(ok, by, 1)

    def best_half(route, a, b, donor, c, d):
        forwards, backwards = segment_costs(tabs, route, a, b, donor, c, d)
        return jnp.minimum(forwards, backwards), (backwards < forwards).astype(jnp.int32)

    new_x, rev_x = best_half(rx, ax, bx, ry, ay, by)
    new_y, rev_y = best_half(ry, ay, by, rx, ax, bx)
    gain = jnp.where(ok, tabs.cost[rx] + tabs.cost[ry] - new_x - new_y, -jnp.inf)
    return SegmentExchanges(gain, new_x, new_y, rx, ax, ry, ay, size, rev_x, rev_y)
