"""The local search: rounds of the best non-overlapping moves, then :func:`refine_modes`.

Each round prices every candidate of :mod:`~armata_jax.refine.moves` at once,
takes every route's best 2-opt/or-opt move and every exchange (of areas and of
segments), and applies
greedily, by decreasing gain, those that gain more than a float-rounding
tolerance and touch routes no move taken before touches: the routes' costs are
independent, so the gains add up exactly. Rounds stop at ``rounds`` or once
nothing improves. The final orders get their modes from
:func:`~armata_jax.refine.mode_dp.refine_modes`.

The instance's ``objective`` (static) says what improves. Under ``"sum"``
it is the total flight cost (scans move with their areas). Under
``"makespan"`` it is ``(makespan, total length)``, lexicographically: each
route's finish is ``ready + flights + scans``, and a round takes first the
move that lowers the makespan most, if any (it touches every longest
route, so the only one), then, by decreasing gain, moves that save length
and end both their routes before the makespan that move leaves
(:func:`_pick_makespan`); so every round that applies a move is strictly
better. A route's best intra-route move and each exchange's choice of gaps
minimise that route's flights, so they serve both objectives. The
iterated search (kicks) and the final "never worse" check rank plans the
same way (:func:`armata_jax.problem.ranking`).
"""

from __future__ import annotations

import inspect
import math
import time
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from armata_jax import checks, parallel, problem
from armata_jax.problem import Instance, Solution
from armata_jax.refine import mode_dp, moves, ruin
from armata_jax.refine.mode_dp import Geometry

# A move is taken only if it gains more than this many ulps of the routes'
# costs: smaller predicted gains are within the rounding of the min-plus chains.
_TOLERANCE_ULPS = 64.0
# Area exchanges per iterated-local-search kick (before its segment reversal).
PERTURB_EXCHANGES = 2
# The kicks of the iterated search: ruin and recreate (refine.ruin), or perturb's swaps.
KICKS = ("ruin", "swap")


def _greedy(gain: jax.Array, worth: jax.Array, r1: jax.Array, r2: jax.Array, chosen: jax.Array,
            used: jax.Array) -> jax.Array:
    """(C,) bool: ``chosen`` and, greedily by decreasing gain, the ``worth``
    moves (touching routes ``r1``, ``r2``) whose routes no move picked before
    touches (``used``: (M,) the routes ``chosen`` touches); of equal gains, the
    first candidate first.

    Once a move on a pair of routes is taken, both are used, so of each pair
    (or single route) only its best candidate can be taken: the picks run
    over the M x M pairs' best candidates, not over every candidate."""
    num_agents, count = used.shape[0], gain.shape[0]
    pair = jnp.minimum(r1, r2) * num_agents + jnp.maximum(r1, r2)
    g = jnp.where(worth & ~chosen, gain, -jnp.inf)
    best = jnp.full((num_agents * num_agents,), -jnp.inf, gain.dtype).at[pair].max(g)
    index = jnp.arange(count, dtype=jnp.int32)
    at_best = jnp.isfinite(g) & (g == best[pair])
    first = jnp.full(best.shape, count, jnp.int32).at[pair].min(jnp.where(at_best, index, count))
    p1, p2 = jnp.divmod(jnp.arange(best.shape[0], dtype=jnp.int32), num_agents)

    def pick(_, carry):
        taken, used = carry
        free = jnp.isfinite(best) & ~taken & ~used[p1] & ~used[p2]
        top = jnp.max(jnp.where(free, best, -jnp.inf))
        j = jnp.argmin(jnp.where(free & (best == top), first, count))
        take = free[j]
        used = used.at[p1[j]].set(used[p1[j]] | take).at[p2[j]].set(used[p2[j]] | take)
        return taken.at[j].set(taken[j] | take), used

    # Each pick takes a route, so as many picks as routes exhaust them.
    taken = lax.fori_loop(0, num_agents, pick, (jnp.zeros(best.shape, bool), used))[0]
    return chosen.at[jnp.where(taken, first, count)].set(True, mode="drop")


def _tolerance(scale: jax.Array) -> jax.Array:
    """The smallest gain worth taking on figures of size ``scale``."""
    return _TOLERANCE_ULPS * jnp.finfo(scale.dtype).eps * scale


def _pick(gain: jax.Array, r1: jax.Array, r2: jax.Array, cost: jax.Array) -> jax.Array:
    """(C,) bool: greedily by decreasing gain, the worthwhile moves (touching routes
    ``r1``, ``r2``) whose routes no move picked before touches."""
    num_agents = cost.shape[0]
    scale = 1.0 + cost[r1] + jnp.where(r1 != r2, cost[r2], 0.0)
    worth = gain > _tolerance(scale)
    return _greedy(gain, worth, r1, r2, jnp.zeros(gain.shape, bool), jnp.zeros((num_agents,), bool))


def _max_without(finish: jax.Array, r1: jax.Array, r2: jax.Array) -> jax.Array:
    """(C,) the latest ``finish`` (M,) of the routes other than ``r1`` and ``r2``
    (-inf if none): two are left out at most, so the top three decide."""
    top, index = lax.top_k(finish, min(3, finish.shape[0]))
    rest = jnp.full(r1.shape, -jnp.inf, finish.dtype)
    for j in reversed(range(top.shape[0])):  # the first not left out wins
        rest = jnp.where((index[j] != r1) & (index[j] != r2), top[j], rest)
    return rest


def _pick_makespan(gain: jax.Array, r1: jax.Array, r2: jax.Array, cost: jax.Array, new1: jax.Array,
                   new2: jax.Array, finish: jax.Array) -> jax.Array:
    """(C,) bool: the moves of one round under ``"makespan"``, non-overlapping,
    together lexicographically better (makespan, then total length).

    ``finish`` (M,) is when each route ends now (-inf: padded agents),
    ``new1``/``new2`` (C,) when routes ``r1``/``r2`` would end after each move,
    ``gain`` the total length it saves. A move *reduces* if the makespan
    with it alone, ``after = max(finish of the others, new1, new2)``, is
    below the makespan: it touches every longest route, so one at most is
    taken, first, the lowest ``after`` (exact ties: the larger gain); its
    ``after`` bounds the rest. Then, by decreasing gain as under ``"sum"``,
    moves that save length and end both their routes below that bound."""
    num_agents = finish.shape[0]
    span = jnp.max(finish)
    span_tol = _tolerance(1.0 + jnp.abs(span))
    scale = 1.0 + cost[r1] + jnp.where(r1 != r2, cost[r2], 0.0)
    later = jnp.maximum(new1, new2)
    after = jnp.maximum(_max_without(finish, r1, r2), later)
    reducing = after < span - span_tol
    lowest = jnp.min(jnp.where(reducing, after, jnp.inf))
    first = jnp.argmax(jnp.where(reducing & (after == lowest), gain, -jnp.inf))
    take = reducing[first]
    bound = jnp.where(take, after[first], span)
    chosen = jnp.zeros(gain.shape, bool).at[first].set(take)
    used = jnp.zeros((num_agents,), bool).at[r1[first]].set(take).at[r2[first]].set(take)
    worth = (gain > _tolerance(scale)) & (later < bound - span_tol)
    return _greedy(gain, worth, r1, r2, chosen, used)


def _route_scans(geom: Geometry, routes: jax.Array, lengths: jax.Array) -> jax.Array:
    """(M,) the scan lengths of each route's areas, summed."""
    real = jnp.arange(routes.shape[1])[None, :] < lengths[:, None]
    return jnp.sum(jnp.where(real, geom.scan[routes], 0.0), axis=-1)


def _finishes(inst: Instance, flights: jax.Array, scans: jax.Array) -> jax.Array:
    """(M,) when each route ends, ``ready + flights + scans`` (-inf for padded agents)."""
    return jnp.where(inst.agent_mask, inst.ready.astype(flights.dtype) + flights + scans, -jnp.inf)


def _search_round(
    geom: Geometry,
    inst: Instance,
    routes: jax.Array,
    lengths: jax.Array,
    centre_d: jax.Array,
    near: jax.Array | moves.Pairs,
    table: moves.MoveTable,
    pool_size: int,
    partners: jax.Array | moves.Pairs | None = None,
) -> tuple[jax.Array, jax.Array]:
    """One round: (new routes, > 0 iff any move was applied: under ``"sum"``
    the flight cost the moves save, under ``"makespan"`` how many there are).
    ``near`` (N, P) are each area's exchange partners and ``partners`` (N, P)
    anchor the segment exchanges (None: none), or either is a
    :class:`~armata_jax.refine.moves.Pairs` list (each pair once)."""
    num_agents, route_len = routes.shape
    tabs = jax.vmap(moves.route_tables, (None, 0, None, 0, 0, 0))(
        geom, inst.agents, inst.return_to_start, routes, lengths, inst.homes
    )
    costs = jax.vmap(lambda tab, length: moves.intra_costs(tab, table, length))(tabs, lengths)  # (M, C)
    best = jnp.argmin(costs, axis=-1)
    intra_gain = tabs.cost - jnp.take_along_axis(costs, best[:, None], -1)[:, 0]
    ex = moves.exchanges(geom, tabs, routes, lengths, centre_d, near, pool_size)
    gains, r1, r2 = [intra_gain, ex.gain], [jnp.arange(num_agents), ex.route_x], [jnp.arange(num_agents), ex.route_y]
    if partners is not None:
        seg = moves.segment_exchanges(tabs, routes, lengths, partners, geom.scan.shape[0])
        gains, r1, r2 = gains + [seg.gain], r1 + [seg.route_x], r2 + [seg.route_y]

    # All exchanges compete (no top-k), so the picked set does not depend on padded agents.
    gains = jnp.concatenate(gains)
    if inst.objective == "makespan":
        scans = _route_scans(geom, routes, lengths)

        def ends(route, gain, flights, scans_in, scans_out):  # when route ends after each move (inf: none)
            return jnp.where(jnp.isfinite(gain), inst.ready[route] + flights + scans[route] + scans_in - scans_out,
                             jnp.inf)

        intra_flights = jnp.take_along_axis(costs, best[:, None], -1)[:, 0]
        intra_end = ends(jnp.arange(num_agents), intra_gain, intra_flights, 0.0, 0.0)
        scan_x, scan_y = geom.scan[ex.x], geom.scan[ex.y]
        new1 = [intra_end, ends(ex.route_x, ex.gain, ex.new_x, scan_y, scan_x)]
        new2 = [intra_end, ends(ex.route_y, ex.gain, ex.new_y, scan_x, scan_y)]
        if partners is not None:
            offset = jnp.arange(moves.MAX_SEGMENT)

            def segment_scans(route, node):  # the scans of the segment at route's nodes node..
                areas = routes[route[:, None], jnp.clip(node[:, None] - 1 + offset, 0, route_len - 1)]
                return jnp.sum(jnp.where(offset < seg.size[:, None], geom.scan[areas], 0.0), axis=-1)

            seg_x, seg_y = segment_scans(seg.route_x, seg.node_x), segment_scans(seg.route_y, seg.node_y)
            new1.append(ends(seg.route_x, seg.gain, seg.new_x, seg_y, seg_x))
            new2.append(ends(seg.route_y, seg.gain, seg.new_y, seg_x, seg_y))
        chosen = _pick_makespan(gains, jnp.concatenate(r1), jnp.concatenate(r2), tabs.cost, jnp.concatenate(new1),
                                jnp.concatenate(new2), _finishes(inst, tabs.cost, scans))
        progress = jnp.sum(chosen.astype(gains.dtype))  # a move may lengthen the total to end sooner
    else:
        chosen = _pick(gains, jnp.concatenate(r1), jnp.concatenate(r2), tabs.cost)
        progress = jnp.sum(jnp.where(chosen, gains, 0.0))
    take_intra, take_swap = chosen[:num_agents], chosen[num_agents : num_agents + ex.gain.size]

    # Per route: optionally put new areas in slots slot..slot+MAX_SEGMENT-1 (a
    # slot of route_len or more puts nothing), then move nodes first..last to
    # the gap after gap (first = last = 1, gap = 0: the identity). Each route
    # gets one move at most.
    first, last, gap, reverse = (jnp.where(take_intra, jnp.asarray(a)[best], d) for a, d in
                                 ((table.first, 1), (table.last, 1), (table.gap, 0), (table.reverse, 0)))
    span = jnp.arange(moves.MAX_SEGMENT)
    slots = jnp.full((num_agents, moves.MAX_SEGMENT), route_len, jnp.int32)
    put = jnp.zeros((num_agents, moves.MAX_SEGMENT), routes.dtype)
    # A move between two routes takes both, so at most M // 2 of a kind are
    # taken: the applies read those alone, not every candidate.
    most = max(1, num_agents // 2)

    def taken(take):  # (most,) the taken candidates' indices, and which of the slots hold one
        return (jnp.nonzero(take, size=most, fill_value=0)[0],
                jnp.arange(most) < jnp.sum(take.astype(jnp.int32)))

    i, held = taken(take_swap)
    for route, node, gap_in, area in ((ex.route_x, ex.node_x, ex.gap_x, ex.y),
                                      (ex.route_y, ex.node_y, ex.gap_y, ex.x)):
        target, node = jnp.where(held, route[i], num_agents), node[i]
        slots = slots.at[target, 0].set(node - 1, mode="drop")
        put = put.at[target, 0].set(area[i], mode="drop")
        first, last = first.at[target].set(node, mode="drop"), last.at[target].set(node, mode="drop")
        gap, reverse = gap.at[target].set(gap_in[i], mode="drop"), reverse.at[target].set(0, mode="drop")
    if partners is not None:
        i, held = taken(chosen[num_agents + ex.gain.size :])
        size = seg.size[i]
        within = span[None, :] < size[:, None]
        for route, node, donor, donor_node, backwards in (
            (seg.route_x, seg.node_x, seg.route_y, seg.node_y, seg.reversed_x),
            (seg.route_y, seg.node_y, seg.route_x, seg.node_x, seg.reversed_y),
        ):
            target = jnp.where(held, route[i], num_agents)
            k = jnp.where(backwards[i][:, None] == 1, size[:, None] - 1 - span[None, :], span[None, :])
            moved = routes[donor[i][:, None], jnp.clip(donor_node[i][:, None] - 1 + k, 0, route_len - 1)]
            slots = slots.at[target].set(jnp.where(within, node[i][:, None] - 1 + span[None, :], route_len),
                                         mode="drop")
            put = put.at[target].set(moved, mode="drop")

    def apply(row, slots, put, first, last, gap, reverse):
        return moves.moved_order(row.at[slots].set(put, mode="drop"), first, last, gap, reverse)

    return jax.vmap(apply)(routes, slots, put, first, last, gap, reverse), progress


def _descend(geom, inst, routes, lengths, centre_d, near, table, pool, rounds, partners=None) -> jax.Array:
    """Search rounds until ``rounds`` or no move improves."""

    def cond(state):
        _, done, improved = state
        return (done < rounds) & improved

    def body(state):
        routes, done, _ = state
        routes, saved = _search_round(geom, inst, routes, lengths, centre_d, near, table, pool, partners)
        return routes, done + 1, saved > 0

    return lax.while_loop(cond, body, (routes, jnp.zeros((), jnp.int32), jnp.ones((), bool)))[0]


def flight_cost(geom: Geometry, inst: Instance, routes: jax.Array, lengths: jax.Array) -> jax.Array:
    """() total flight cost of route-layout orders at their optimal modes (scans excluded: constant)."""
    tabs = jax.vmap(moves.route_tables, (None, 0, None, 0, 0, 0))(
        geom, inst.agents, inst.return_to_start, routes, lengths, inst.homes)
    return jnp.sum(jnp.where(jnp.arange(routes.shape[0]) < inst.num_agents, tabs.cost, 0.0))


def _rank(geom: Geometry, inst: Instance, routes: jax.Array, lengths: jax.Array) -> jax.Array:
    """What the search ranks orders at their optimal modes by, smaller first
    (:func:`armata_jax.problem.rank_less`): the flight cost under ``"sum"``
    (scans are constant), ``[makespan, total length]`` under ``"makespan"``."""
    if inst.objective == "sum":
        return flight_cost(geom, inst, routes, lengths)
    ends, tours = _route_ends(geom, inst, routes, lengths)
    return jnp.stack([jnp.max(ends), jnp.sum(tours)])


def _route_ends(geom: Geometry, inst: Instance, routes: jax.Array, lengths: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(M,) when each route ends (-inf: padded agents) and (M,) its length (0:
    padded), at its optimal modes."""
    tabs = jax.vmap(moves.route_tables, (None, 0, None, 0, 0, 0))(
        geom, inst.agents, inst.return_to_start, routes, lengths, inst.homes)
    scans = _route_scans(geom, routes, lengths)
    return _finishes(inst, tabs.cost, scans), jnp.where(inst.agent_mask, tabs.cost + scans, 0.0)


def perturb(routes: jax.Array, lengths: jax.Array, num_agents: jax.Array, key: jax.Array,
            exchanges: int = PERTURB_EXCHANGES) -> jax.Array:
    """A random kick for iterated local search: ``exchanges`` swaps of two random
    areas on two different random routes (each in the other's place), then one
    random segment of one route reversed. Every agent keeps its number of areas
    (``lengths``); routes without areas and a single agent never exchange.

    Kicks this wide find more than local ones (a random area swapped with a
    near one, a short reversal) for about the same repair work
    (docs/measurements.md)."""
    num_slots = routes.shape[1]
    pick = ruin.draw_index

    def exchange(routes, k):
        ka, kb, kp, kq = jax.random.split(k, 4)
        a = pick(ka, num_agents)
        b = (a + 1 + pick(kb, num_agents - 1)) % jnp.maximum(num_agents, 1)
        p, q = pick(kp, lengths[a]), pick(kq, lengths[b])
        ok = (num_agents > 1) & (lengths[a] > 0) & (lengths[b] > 0)
        swapped = routes.at[a, p].set(routes[b, q]).at[b, q].set(routes[a, p])
        return jnp.where(ok, swapped, routes), None

    keys = jax.random.split(key, exchanges + 3)
    routes, _ = lax.scan(exchange, routes, keys[:exchanges])
    r = pick(keys[-3], num_agents)
    i, j = pick(keys[-2], lengths[r]), pick(keys[-1], lengths[r])
    lo, hi = jnp.minimum(i, j), jnp.maximum(i, j)
    slot = jnp.arange(num_slots)
    order = jnp.where((slot >= lo) & (slot <= hi), lo + hi - slot, slot)
    return routes.at[r].set(routes[r, order])


# Time budgets read the host's clock, in seconds since this import.
_ORIGIN = time.perf_counter()


def _seconds_left(deadline: np.ndarray, *ticks: np.ndarray) -> np.ndarray:
    """Host side of :func:`_left`: float32 seconds until each ``deadline``
    ((..., 2) int32: whole seconds and microseconds since ``_ORIGIN``)."""
    d = np.asarray(deadline, np.float64)
    return np.asarray(d[..., 0] + 1e-6 * d[..., 1] - (time.perf_counter() - _ORIGIN), np.float32)


def _left(deadline: jax.Array, *ticks: jax.Array) -> jax.Array:
    """() float32 seconds until ``deadline``, read from the host's clock.

    A pure callback, not an io_callback: XLA allows no IO effect in a
    vmapped while loop's predicate. ``ticks`` (the loop's counters) differ at
    every call, so no call is hoisted out of the loop or merged with another."""
    return jax.pure_callback(_seconds_left, jax.ShapeDtypeStruct(deadline.shape[:-1], jnp.float32), deadline,
                             *ticks, vmap_method="expand_dims")


def to_deadline(seconds_from_origin: np.ndarray) -> np.ndarray:
    """(..., 2) int32 deadlines (whole seconds, microseconds) for times in seconds since ``_ORIGIN``."""
    t = np.maximum(np.asarray(seconds_from_origin, np.float64), 0.0)
    whole = np.floor(t)
    return np.stack([whole, np.round((t - whole) * 1e6)], axis=-1).astype(np.int32)


def _tick(deadline: jax.Array, clock: tuple) -> tuple[jax.Array, tuple]:
    """Count a search round against ``deadline``: ``(late, clock)``. A host
    call costs about as much as a short round (0.2 ms), so the clock is read
    only when the rounds since the last reading (at the pace measured
    between the last two) may have used half of what was left; within the
    last round's time, after every round. ``clock``: (rounds so far, the
    round of the next reading, the round of the last one, seconds left then)."""
    total, read_at, last, left_then = clock
    total = total + 1

    def read(_):
        left = _left(deadline, total)
        pace = (left_then - left) / (total - last).astype(jnp.float32)  # seconds per round (inf at first)
        ahead = jnp.where(pace > 0, jnp.floor(0.5 * left / pace), 0.0)
        return left <= 0, (total, total + 1 + jnp.minimum(ahead, 2.0**20).astype(jnp.int32), total, left)

    return lax.cond(total >= read_at, read, lambda _: (jnp.zeros((), bool), (total, read_at, last, left_then)), None)


def _start_clock() -> tuple:
    """:func:`_tick`'s clock before the first round: read after it."""
    zero = jnp.zeros((), jnp.int32)
    return zero, jnp.ones((), jnp.int32), zero, jnp.asarray(jnp.inf, jnp.float32)


def _count_round(deadline: jax.Array | None, clock: tuple) -> tuple[jax.Array, tuple]:
    """:func:`_tick`, or never late without a ``deadline``."""
    return (jnp.zeros((), bool), clock) if deadline is None else _tick(deadline, clock)


def _keep_better(geom, inst, lengths, routes, best, best_rank) -> tuple[jax.Array, jax.Array]:
    """``(best, its rank)``: ``routes`` and their :func:`_rank` where they rank
    better than ``best`` (whose rank is ``best_rank``), else ``best``."""
    rank = _rank(geom, inst, routes, lengths)
    better = problem.rank_less(inst.objective, rank, best_rank)
    return jnp.where(better, routes, best), jnp.where(better, rank, best_rank)


def _iterated(geom, inst, routes, lengths, centre_d, near, table, pool, rounds, kick_rounds, kicks, key,
              partners=None, deadline=None):
    """Descend (at most ``rounds`` rounds), then ``kicks`` times: :func:`perturb`
    the best orders so far and descend again (at most ``kick_rounds``), keeping
    the result when it ranks better (:func:`_rank`); with a ``deadline`` (see :func:`_left`),
    also stop once it has passed (every round is counted against it, the clock
    read as :func:`_tick` schedules; at least one round runs). Returns ``(routes, kicks whose descent finished)``. One loop over
    single search rounds, so the program holds one copy of the round (compiles
    about as fast as plain ``refine``)."""

    def cond(state):
        return (state[4] <= kicks) & ~state[5]

    def body(state):
        routes, best, best_cost, done, kick, _, clock = state
        routes, saved = _search_round(geom, inst, routes, lengths, centre_d, near, table, pool, partners)
        done = done + 1
        finished = (saved <= 0) | (done >= jnp.where(kick == 0, rounds, kick_rounds))

        def next_descent(args):
            routes, best, best_cost = args
            best, best_cost = _keep_better(geom, inst, lengths, routes, best, best_cost)
            return perturb(best, lengths, inst.num_agents, jax.random.fold_in(key, kick)), best, best_cost

        routes, best, best_cost = lax.cond(finished, next_descent, lambda args: args, (routes, best, best_cost))
        late, clock = _count_round(deadline, clock)
        return routes, best, best_cost, jnp.where(finished, 0, done), kick + finished.astype(kick.dtype), late, clock

    zero = jnp.zeros((), jnp.int32)
    clock = _start_clock()
    worst = jnp.full(() if inst.objective == "sum" else (2,), jnp.inf, inst.agents.dtype)
    state = (routes, routes, worst, zero, zero, jnp.zeros((), bool), clock)
    routes, best, best_cost, _, kick, _, _ = lax.while_loop(cond, body, state)
    # A deadline may stop a descent midway, whose orders may beat the best so far.
    return _keep_better(geom, inst, lengths, routes, best, best_cost)[0], jnp.maximum(kick - 1, 0)


def late_acceptance(objective: str, current: jax.Array, rank: jax.Array, past: jax.Array,
                    step: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Late acceptance (Burke and Bykov) of a result ranked ``rank`` (:func:`_rank`) at kick
    ``step``: ``(take, past)``. ``take`` when it ranks no worse than the ``current`` orders
    or better than ``past[step % L]`` (``past``: (L, ...) the current ranks of the last L
    kicks); that slot then holds the current rank after the step."""
    slot = step % past.shape[0]
    take = ~problem.rank_less(objective, current, rank) | problem.rank_less(objective, rank, past[slot])
    return take, past.at[slot].set(jnp.where(take, rank, current))


def _ruin_iterated(geom, inst, routes, lengths, centre_d, near, table, pool, rounds, kick_rounds, kicks, key,
                   partners, deadline, focus_size, max_string, history, near_pairs, partner_pairs):
    """:func:`_iterated` with ruin-and-recreate kicks (:func:`armata_jax.refine.ruin.ruin_recreate`):
    the descent (at most ``rounds`` full rounds), then ``kicks`` times: ruin
    and recreate ``focus_size`` routes of the current orders and descend
    within those routes alone (at most ``kick_rounds`` rounds, each pricing
    only their candidates: the pairs of ``near_pairs`` and ``partner_pairs``
    within them, :func:`~armata_jax.refine.moves.pairs_within`). ``history``
    0: the current orders are the best so far, and a result is kept when the
    whole plan ranks better (:func:`_rank`). ``history`` L > 0, late acceptance: the result becomes
    the current orders when it ranks no worse than them, or better than the
    current orders did L kicks before; the best found is kept apart. The
    clock is read as in :func:`_iterated`. ``near_pairs`` and ``partner_pairs``
    (:class:`~armata_jax.refine.moves.Pairs`) are the first descent's, made
    from ``near`` and ``partners`` (N, P), whose widths size the kicks' lists."""
    num_agents, route_len = routes.shape
    size = min(focus_size, num_agents)

    def descend_cond(state):
        _, done, improved, late, _ = state
        return (done < rounds) & improved & ~late

    def descend_body(state):
        routes, done, _, _, clock = state
        routes, saved = _search_round(geom, inst, routes, lengths, centre_d, near_pairs, table, pool,
                                      partner_pairs)
        late, clock = _count_round(deadline, clock)
        return routes, done + 1, saved > 0, late, clock

    zero = jnp.zeros((), jnp.int32)
    routes, _, _, late, clock = lax.while_loop(descend_cond, descend_body,
                                              (routes, zero, jnp.ones((), bool), jnp.zeros((), bool),
                                               _start_clock()))

    def part(focus):  # the focus routes as an instance of their own
        return inst.replace(agents=inst.agents[focus], homes=inst.homes[focus], ready=inst.ready[focus],
                            agent_mask=inst.agent_mask[focus])

    def within(pairs, width, inside):  # the pairs a kick's descent can take (all, if it holds every route)
        if pairs is None or size == num_agents:
            return pairs
        cap = min(pairs.x.shape[0], math.ceil(moves.FOCUS_PAIR_SHARE * size * route_len * width))
        return moves.pairs_within(pairs, inside, cap)

    def kick(current, k):  # (focus, their new orders, the pair lists of their descent)
        focus, rows = ruin.ruin_recreate(inst, current, lengths, centre_d, jax.random.fold_in(key, k), size,
                                         max_string)
        inside = moves.area_slots(rows, lengths[focus], inst.centers.shape[0]) >= 0
        return (focus, rows, within(near_pairs, near.shape[1], inside),
                within(partner_pairs, 0 if partners is None else partners.shape[1], inside))

    def merged(current, focus, rows):
        return current.at[focus].set(rows)

    def accepted(walk, result, kick_no):  # walk: (current, its rank, best, its rank, past ranks)
        if history == 0:
            current, current_rank = _keep_better(geom, inst, lengths, result, walk[0], walk[1])
            return current, current_rank, current, current_rank, walk[4]
        current, current_rank, best, best_rank, past = walk
        rank = _rank(geom, inst, result, lengths)
        take, past = late_acceptance(inst.objective, current_rank, rank, past, kick_no)
        current, current_rank = jnp.where(take, result, current), jnp.where(take, rank, current_rank)
        best, best_rank = _keep_better(geom, inst, lengths, current, best, best_rank)
        return current, current_rank, best, best_rank, past

    def cond(state):
        return (state[5] < kicks) & ~state[6]

    def body(state):
        walk, focus, rows, kick_near, kick_partners, kick_no, _, done, clock = state
        sub_len = lengths[focus]
        rows, saved = _search_round(geom, part(focus), rows, sub_len, centre_d, kick_near, table, pool,
                                    kick_partners)
        done = done + 1
        finished = (saved <= 0) | (done >= kick_rounds)

        def next_kick(args):
            walk = accepted(args[0], merged(args[0][0], args[1], args[2]), kick_no)
            return (walk,) + kick(walk[0], kick_no + 1)

        walk, focus, rows, kick_near, kick_partners = lax.cond(
            finished, next_kick, lambda args: args, (walk, focus, rows, kick_near, kick_partners))
        late, clock = _count_round(deadline, clock)
        return (walk, focus, rows, kick_near, kick_partners, kick_no + finished.astype(kick_no.dtype), late,
                jnp.where(finished, 0, done), clock)

    rank = _rank(geom, inst, routes, lengths)
    walk = (routes, rank, routes, rank, jnp.broadcast_to(rank, (max(history, 1),) + rank.shape))
    state = (walk,) + kick(routes, zero) + (zero, late, zero, clock)
    walk, focus, rows, _, _, kick_no, _, _, _ = lax.while_loop(cond, body, state)
    # A deadline may stop a descent midway, whose orders may beat the best so far.
    current, _, best, best_rank, _ = walk
    return _keep_better(geom, inst, lengths, merged(current, focus, rows), best, best_rank)[0], kick_no


class SearchInputs(NamedTuple):
    """What the rounds of one map's search read (:func:`search_inputs`)."""

    geom: Geometry
    t: jax.Array  # (M, K) decision step of each route slot
    real: jax.Array  # (M, K) bool, slots holding an area
    routes: jax.Array  # (M, K) the solution's orders, route layout
    lengths: jax.Array  # (M,) areas per route
    centre_d: jax.Array  # (N, N) centre distances
    near: jax.Array  # (N, neighbours) exchange partners
    partners: jax.Array | None  # (N, segments) segment-exchange partners (None: none)
    near_pairs: moves.Pairs  # near's pairs, each once (a whole-plan round's)
    partner_pairs: moves.Pairs | None  # partners' pairs, each once


def search_inputs(inst: Instance, sol: Solution, route_len: int, neighbours: int, segments: int) -> SearchInputs:
    """One map's :class:`SearchInputs` for ``sol`` (``neighbours``, ``segments``: :func:`refine`'s knobs)."""
    geom = mode_dp.geometry(inst)
    t, real = mode_dp.slots(inst, route_len)
    n = sol.area.shape[-1]
    # Rows of padded areas hold no real neighbours; they never exchange anyway.
    near, _ = problem.nearest_areas(inst.centers, inst.area_mask, max(1, min(neighbours, n - 1)))
    # Slicing the partners from a barrier: two slices of top_k's result make XLA:CPU sort every row in full.
    near = lax.optimization_barrier(near)
    partners = near[:, : max(1, min(segments, n - 1))] if segments > 0 else None
    return SearchInputs(
        geom, t, real, mode_dp.to_routes(sol.area, t, real), jnp.sum(real.astype(jnp.int32), axis=-1),
        problem.distance(inst.centers[:, None, :], inst.centers[None, :, :]), near, partners,
        moves.unique_pairs(near, inst.area_mask),
        None if partners is None else moves.unique_pairs(partners, inst.area_mask))


def _refine_one(
    inst: Instance, sol: Solution, rounds: jax.Array, kicks: jax.Array, kick_rounds: jax.Array, key: jax.Array,
    route_len: int, window: int, neighbours: int, pool: int, iterate: bool, segments: int,
    deadline: jax.Array | None = None, kick: str = "ruin", focus: int = 5, string: int = 8, history: int = 0,
) -> tuple[Solution, jax.Array]:
    x = search_inputs(inst, sol, route_len, neighbours, segments)
    geom, t, real, routes, lengths, centre_d = x.geom, x.t, x.real, x.routes, x.lengths, x.centre_d
    n = sol.area.shape[-1]
    pool = max(1, min(pool, n))
    table = moves.move_table(route_len, window)
    # Every round prices each neighbour pair once; a kick's rounds only the pairs within its routes.
    if iterate and kick == "ruin":
        routes, made = _ruin_iterated(geom, inst, routes, lengths, centre_d, x.near, table, pool, rounds,
                                      kick_rounds, kicks, key, x.partners, deadline, focus, string, history,
                                      x.near_pairs, x.partner_pairs)
    elif iterate:  # a program of its own: plain refine compiles as small as before
        routes, made = _iterated(geom, inst, routes, lengths, centre_d, x.near_pairs, table, pool, rounds,
                                 kick_rounds, kicks, key, x.partner_pairs, deadline)
    else:
        routes = _descend(geom, inst, routes, lengths, centre_d, x.near_pairs, table, pool, rounds,
                          x.partner_pairs)
        made = jnp.zeros((), jnp.int32)

    # Back to decision order; every area carries its input modes into refine_modes,
    # so an agent whose order did not change keeps them unless the DP is strictly better.
    steps = jnp.arange(n)
    placed = jnp.where(steps < inst.num_areas, sol.area, n)
    corner_of = jnp.zeros((n,), sol.corner.dtype).at[placed].set(sol.corner, mode="drop")
    pattern_of = jnp.zeros((n,), sol.pattern.dtype).at[placed].set(sol.pattern, mode="drop")
    area = mode_dp.from_routes(sol.area, routes, t, real)
    moved = sol.replace(
        area=area,
        corner=mode_dp.from_routes(sol.corner, corner_of[routes], t, real),
        pattern=mode_dp.from_routes(sol.pattern, pattern_of[routes], t, real),
    )
    out = mode_dp.refine_modes_one(inst, moved, route_len)
    # <=, not <: with no move taken this is exactly refine_modes, whose per-agent
    # gains may vanish in the float sum over agents.
    if inst.objective == "sum":
        keep = problem.evaluate(inst, out)[0] <= problem.evaluate(inst, sol)[0]
    else:
        keep = ~problem.rank_less(inst.objective, problem.ranking(inst, *problem.evaluate(inst, sol)),
                                  problem.ranking(inst, *problem.evaluate(inst, out)))
    return jax.tree.map(lambda a, b: jnp.where(keep, a, b), out, sol), made


# XLA:CPU hands reductions and elementwise ops to YNNPACK by default, which keeps the
# gathers that feed the search's min-plus products from fusing into them: each is
# written out in full first. With no YNNPACK fusions a round runs about 1.8 times
# faster on (12, 120) and 2.4 times on (30, 600) (docs/performance.md); the
# model's programs keep them, as they help there. Only XLA:CPU reads the option.
SEARCH_COMPILER_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}


def _refine_batch_fn(instances, solution, rounds, kicks, kick_rounds, keys, deadlines, route_len, window,
                     neighbours, pool, chunk, iterate, segments, kick, focus, string, history):
    def one(args):
        inst, sol, key, r, deadline = args
        return _refine_one(inst, sol, r, kicks, kick_rounds, key, route_len, window, neighbours, pool,
                           iterate, segments, deadline, kick, focus, string, history)

    # Chunks bound the memory of the vmapped candidate tables. Chunks of one
    # are not vmapped, so that the loop's conds stay conds (vmapped, a cond
    # with a traced predicate runs both branches).
    return lax.map(one, (instances, solution, keys, rounds, deadlines), batch_size=None if chunk == 1 else chunk)


_STATIC = ("route_len", "window", "neighbours", "pool", "chunk", "iterate", "segments", "kick", "focus", "string",
           "history")
_refine_batch = jax.jit(_refine_batch_fn, static_argnames=_STATIC, compiler_options=SEARCH_COMPILER_OPTIONS)
# Under an outer jit the outer program's options apply (a nested jit takes none).
_refine_batch_nested = jax.jit(_refine_batch_fn, static_argnames=_STATIC)


def refine(
    instances: Instance,
    solution: Solution,
    rounds: int = 10,
    *,
    kicks: int = 0,
    kick_rounds: int | None = None,
    key: jax.Array | None = None,
    route_len: int | None = None,
    window: int = 16,
    neighbours: int = 16,
    pool: int = 32,
    segments: int = 8,
    kick: str = "ruin",
    focus: int = 5,
    string: int = 8,
    history: int = 0,
    chunk: int | None = None,
    threads: int | None = None,
) -> Solution:
    """Local search (2-opt, or-opt, exchanges of areas and of segments) at mode-optimal cost, then
    :func:`refine_modes` (batched).

    At most ``rounds`` rounds (traced: no recompilation; an int, or one per
    instance), stopping early when no move improves. Then ``kicks`` rounds
    of iterated local search (an int; any positive number runs one compiled
    program, 0 the plain one): kick the best orders found, descend again in
    at most ``kick_rounds`` rounds (default: the largest of ``rounds``), keep
    what ranks better; ``key`` (default ``PRNGKey(0)``) draws the kicks, one
    stream per instance.
    ``kick`` (static) says how: ``"ruin"`` (default) removes strings of up to
    ``string`` areas from the ``focus`` routes nearest a random area, puts
    them back cheapest-first (:func:`armata_jax.refine.ruin.ruin_recreate`)
    and descends within those routes alone, each round pricing only their
    candidates; ``"swap"`` is :func:`perturb` and a descent of the whole plan.
    ``history`` (ruin kicks): 0 kicks the best orders found; L > 0 walks by
    late acceptance, kicking the current orders, which a kick's result
    replaces when it ranks no worse than them or better than they did L
    kicks before (the best found is returned).
    Static knobs: ``window`` bounds the reach of 2-opt and or-opt moves,
    ``neighbours`` the exchange partners of each area, ``pool`` the areas
    each route may take into any gap (others only in place), ``segments``
    the partners (of its ``neighbours``) with whose segments of 2-3 areas
    the segments starting or ending at each area may trade places (0: none),
    ``chunk`` the instances searched at once, vmapped (default: 1 on CPU,
    where a vmapped while-loop only waits for its slowest instance, else 64).
    ``threads`` splits the batch into as many parts, each searched from its
    own host thread (default :func:`armata_jax.parallel.default_threads`: the CPU's cores on CPU;
    the same results, faster: ``benchmarks/bench_refine.py --threads``).
    ``route_len`` (static) overrides :func:`max_route_length`; under an outer
    ``jit`` pass it, computed outside, or routes get ``N`` slots (with a warning).
    Each instance's ``objective`` says what is minimised (see the module
    docstring). Returns the input where the result would rank worse
    (:func:`armata_jax.problem.ranking`: under ``"makespan"``, the makespan,
    then the total).
    """
    if isinstance(kicks, bool) or not isinstance(kicks, int) or kicks < 0:
        raise ValueError(f"kicks must be an integer >= 0, got {kicks!r}")
    return _run(instances, solution, rounds, kicks, kick_rounds, key, route_len,
                dict(window=window, neighbours=neighbours, pool=pool, segments=segments, kick=kick, focus=focus,
                     string=string, history=history, chunk=chunk), threads)[0]


# refine's static knobs and their defaults, which refine_within passes on.
_KNOBS = {name: p.default for name, p in inspect.signature(refine).parameters.items()
          if name in ("window", "neighbours", "pool", "segments", "kick", "focus", "string", "history", "chunk")}


def _run(instances, solution, rounds, kicks, kick_rounds, key, route_len, knobs, threads=None, budget=None):
    """:func:`refine`'s program on a batch: ``(solution, kicks made per instance (B,))``.
    ``budget``: ``(began, seconds)`` of :func:`refine_within` (the clock's
    :func:`time.perf_counter`), or None."""
    k = route_len
    if k is None:
        k = mode_dp.concrete_route_length(instances)
        if k is None:
            warnings.warn(
                "refine traced under an outer jit cannot read n and m, so routes get N slots "
                "(correct but slower); pass route_len=max_route_length(instances) from outside",
                stacklevel=3,
            )
            k = int(instances.half_sizes.shape[-1])
    unknown = set(knobs) - set(_KNOBS)
    if unknown:
        raise TypeError(f"unknown refine knobs {sorted(unknown)}; valid: {', '.join(_KNOBS)}")
    knobs = {**_KNOBS, **knobs}
    if knobs["kick"] not in KICKS:
        raise ValueError(f"kick must be one of {', '.join(map(repr, KICKS))}, got {knobs['kick']!r}")
    for name in ("window", "neighbours", "pool", "focus", "string"):
        checks.positive_int(name, knobs[name])
    if checks.int_at_least("history", knobs["history"], 0) and knobs["kick"] != "ruin":
        raise ValueError(f"history (late acceptance) walks with kick='ruin', not kick={knobs['kick']!r}")
    chunk = knobs["chunk"] = default_chunk() if knobs["chunk"] is None else knobs["chunk"]
    threads = parallel.check_threads(threads)
    batch = instances.half_sizes.shape[0]
    rounds = jnp.broadcast_to(jnp.asarray(rounds, jnp.int32), (batch,))
    kick_rounds = jnp.max(rounds) if kick_rounds is None else jnp.asarray(kick_rounds, jnp.int32)
    keys = jax.random.split(jax.random.PRNGKey(0) if key is None else key, batch)
    iterate = kicks > 0 or budget is not None
    kicks = jnp.asarray(kicks, jnp.int32)
    args = (instances, solution, rounds, keys)

    def search(part, part_args):
        deadlines = None
        if budget is not None:
            began, seconds = budget
            # Chunk c of the part's real maps until c + 1 chunks' shares have
            # passed; padded maps (see parallel.over_parts) get one round.
            size = part_args[2].shape[0]
            real = part * size + np.arange(size) < batch
            count = int(real.sum())
            ends = np.minimum((np.arange(size) // chunk + 1) * chunk, count)
            deadlines = jnp.asarray(to_deadline(np.where(real, began - _ORIGIN + seconds * ends / count, 0.0)))
        inst, sol, r, kk = part_args
        run = _refine_batch_nested if parallel.traced(part_args) else _refine_batch
        return run(inst, sol, r, kicks, kick_rounds, kk, deadlines, k, iterate=iterate, **knobs)

    signature = (parallel.shape_key(args), k, iterate, budget is None, tuple(sorted(knobs.items())))
    return parallel.over_parts(search, args, threads, signature)


def default_chunk() -> int:
    """Instances :func:`refine` searches at once by default: 1 on CPU, where a
    vmapped while loop only waits for its slowest instance, else 64."""
    return 1 if jax.default_backend() == "cpu" else 64


def refine_within(
    instances: Instance,
    solution: Solution,
    seconds: float,
    rounds: int = 10,
    *,
    max_kicks: int | None = None,
    kick_rounds: int | None = None,
    key: jax.Array | None = None,
    route_len: int | None = None,
    threads: int | None = None,
    **knobs,
) -> tuple[Solution, np.ndarray]:
    """:func:`refine`, then iterated local search, until ``seconds`` of wall
    time (for the whole batch, counted from this call) are spent: ``(solution,
    kicks whose descent finished, per map (B,))``.

    One compiled program, :func:`refine` with a deadline per map: each of
    the ``threads`` parts of the batch (as in :func:`refine`) is searched
    one chunk after another (``chunk`` of :func:`refine`), chunk ``c``
    until ``c + 1`` chunks' shares of the part's budget have passed, so a
    chunk that stops early (at ``max_kicks``, default: no limit) leaves its
    time to the next. The host's clock is read from inside the loop (see
    :func:`_tick`); each map gets at least one round, and the rounds of
    the descent and of each kick's are bounded as in :func:`refine`. Compile first (a call
    with ``seconds=0`` on the same shapes: one round per map), or the first
    call spends the budget compiling. Never ranks worse than ``solution``
    (as :func:`refine`); the result depends on the machine's speed.
    """
    began = time.perf_counter()
    seconds = float(seconds)
    if not seconds >= 0.0:
        raise ValueError(f"seconds must be >= 0, got {seconds!r}")
    max_kicks = 2**30 if max_kicks is None else checks.int_at_least("max_kicks", max_kicks, 0)
    solution, made = _run(instances, solution, rounds, max_kicks, kick_rounds, key, route_len, knobs, threads,
                          (began, seconds))
    return solution, np.asarray(made)
