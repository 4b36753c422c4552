"""The local search: rounds of the best non-overlapping moves, then :func:`refine_modes`.

Each round prices every candidate of :mod:`~armata_jax.refine.moves` at once,
takes every route's best 2-opt/or-opt move and every exchange, and applies
greedily, by decreasing gain, those that gain more than a float-rounding
tolerance and touch routes no move taken before touches: the routes' costs are
independent, so the gains add up exactly. Rounds stop at ``rounds`` or once
nothing improves. The final orders get their modes from
:func:`~armata_jax.refine.mode_dp.refine_modes`.
"""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
from jax import lax

from armata_jax import problem
from armata_jax.problem import Instance, Solution
from armata_jax.refine import mode_dp, moves
from armata_jax.refine.mode_dp import Geometry

# A move is taken only if it gains more than this many ulps of the routes'
# costs: smaller predicted gains are within the rounding of the min-plus chains.
_TOLERANCE_ULPS = 64.0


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


def _search_round(
    geom: Geometry,
    inst: Instance,
    routes: jax.Array,
    lengths: jax.Array,
    centre_d: jax.Array,
    near: jax.Array,
    table: moves.MoveTable,
    pool_size: int,
) -> tuple[jax.Array, jax.Array]:
    """One round: (new routes, whether any move was applied)."""
    num_agents, route_len = routes.shape
    tabs = jax.vmap(moves.route_tables, (None, 0, None, 0, 0))(
        geom, inst.agents, inst.return_to_start, routes, lengths
    )
    costs = jax.vmap(lambda tab, length: moves.intra_costs(tab, table, length))(tabs, lengths)  # (M, C)
    best = jnp.argmin(costs, axis=-1)
    intra_gain = tabs.cost - jnp.take_along_axis(costs, best[:, None], -1)[:, 0]
    ex = moves.exchanges(geom, tabs, routes, lengths, centre_d, near, pool_size)

    # All exchanges compete (no top-k), so the picked set does not depend on padded agents.
    own = jnp.arange(num_agents)
    chosen = _pick(
        jnp.concatenate([intra_gain, ex.gain]),
        jnp.concatenate([own, ex.route_x]),
        jnp.concatenate([own, ex.route_y]),
        tabs.cost,
    )

    # Per route: optionally put a new area in one slot, then move nodes first..last
    # to the gap after gap (first = last = 1, gap = 0: the identity). Each route
    # gets one move at most.
    take_intra, take_swap = chosen[:num_agents], chosen[num_agents:]
    first, last, gap, reverse = (jnp.where(take_intra, jnp.asarray(a)[best], d) for a, d in
                                 ((table.first, 1), (table.last, 1), (table.gap, 0), (table.reverse, 0)))
    slot = jnp.full((num_agents,), route_len, jnp.int32)
    put = jnp.zeros((num_agents,), routes.dtype)
    for route, node, gap_in, area in ((ex.route_x, ex.node_x, ex.gap_x, ex.y),
                                      (ex.route_y, ex.node_y, ex.gap_y, ex.x)):
        target = jnp.where(take_swap, route, num_agents)
        slot = slot.at[target].set(node - 1, mode="drop")
        put = put.at[target].set(area, mode="drop")
        first, last = first.at[target].set(node, mode="drop"), last.at[target].set(node, mode="drop")
        gap, reverse = gap.at[target].set(gap_in, mode="drop"), reverse.at[target].set(0, mode="drop")

    def apply(row, slot, put, first, last, gap, reverse):
        return moves.moved_order(row.at[slot].set(put, mode="drop"), first, last, gap, reverse)

    return jax.vmap(apply)(routes, slot, put, first, last, gap, reverse), jnp.any(chosen)


def _refine_one(
    inst: Instance, sol: Solution, rounds: jax.Array, route_len: int, window: int, neighbours: int, pool: int
) -> Solution:
    geom = mode_dp.geometry(inst)
    t, real = mode_dp.slots(inst, route_len)
    routes = mode_dp.to_routes(sol.area, t, real)
    lengths = jnp.sum(real.astype(jnp.int32), axis=-1)
    n = sol.area.shape[-1]
    centre_d = problem.distance(inst.centers[:, None, :], inst.centers[None, :, :])
    # Rows of padded areas hold no real neighbours; they never exchange anyway.
    near, _ = problem.nearest_areas(inst.centers, inst.area_mask, max(1, min(neighbours, n - 1)))
    pool = max(1, min(pool, n))
    table = moves.move_table(route_len, window)

    def cond(state):
        _, done, improved = state
        return (done < rounds) & improved

    def body(state):
        routes, done, _ = state
        routes, improved = _search_round(geom, inst, routes, lengths, centre_d, near, table, pool)
        return routes, done + 1, improved

    routes, _, _ = lax.while_loop(cond, body, (routes, jnp.zeros((), jnp.int32), jnp.ones((), bool)))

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
    keep = problem.evaluate(inst, out)[0] <= problem.evaluate(inst, sol)[0]
    return jax.tree.map(lambda a, b: jnp.where(keep, a, b), out, sol)


@functools.partial(jax.jit, static_argnames=("route_len", "window", "neighbours", "pool", "chunk"))
def _refine_batch(instances, solution, rounds, route_len, window, neighbours, pool, chunk):
    def one(args):
        inst, sol = args
        return _refine_one(inst, sol, rounds, route_len, window, neighbours, pool)

    # Chunks bound the memory of the vmapped candidate tables.
    return lax.map(one, (instances, solution), batch_size=chunk)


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
        k = mode_dp.concrete_route_length(instances)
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
