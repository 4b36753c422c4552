"""Ruin and recreate in the SISR style (slack induction by string removals), keeping every agent's count.

A kick picks a random area ``c``, takes the ``focus`` routes nearest to it
(by the centre distance of their nearest area), removes from each a string
of ``1..max_string`` consecutive areas around its area nearest to ``c``,
and puts the removed areas back one at a time, in a random order, each in
the cheapest gap of a focus route that still lacks areas ("blinking":
each gap is passed over with probability ``BLINK``). The insertion price
is the detour between area centres (the start point before the first gap,
the home after the last, free unless ``return_to_start``): a cheap guide,
as the exact search that follows re-prices every move at optimal modes.
Every route ends with as many areas as it had, so the plan keeps its
round-robin layout.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from armata_jax import problem
from armata_jax.problem import Instance

# SISR's blink rate: a gap is skipped with this probability when an area goes back.
BLINK = 0.01


def draw_index(key: jax.Array, size: jax.Array) -> jax.Array:
    """() int32 drawn uniformly from ``0..size-1`` (0 when ``size`` is 0)."""
    return jnp.minimum(jnp.floor(jax.random.uniform(key) * size).astype(jnp.int32), jnp.maximum(size - 1, 0))


def focus_routes(routes: jax.Array, lengths: jax.Array, centre_d: jax.Array, seed: jax.Array,
                 size: int) -> jax.Array:
    """(size,) the routes whose nearest area is nearest to area ``seed``, nearest first
    (empty routes last)."""
    real = jnp.arange(routes.shape[1])[None, :] < lengths[:, None]
    to_route = jnp.min(jnp.where(real, centre_d[seed][routes], jnp.inf), axis=1)
    return lax.top_k(-to_route, size)[1].astype(jnp.int32)


def ruin_recreate(inst: Instance, routes: jax.Array, lengths: jax.Array, centre_d: jax.Array, key: jax.Array,
                  size: int, max_string: int) -> tuple[jax.Array, jax.Array]:
    """One kick: ``(focus (size,), their new orders (size, K))`` (route-layout
    orders, ``lengths`` (M,) unchanged; ``size <= M`` static)."""
    route_len = routes.shape[1]
    k_seed, k_len, k_start, k_order, k_blink = jax.random.split(key, 5)
    seed = draw_index(k_seed, inst.num_areas)
    focus = focus_routes(routes, lengths, centre_d, seed, size)
    rows, length = routes[focus], lengths[focus]  # (D, K), (D,)
    slot = jnp.arange(route_len)
    real = slot[None, :] < length[:, None]
    nearest = jnp.argmin(jnp.where(real, centre_d[seed][rows], jnp.inf), axis=1)

    # A string of 1..min(max_string, length) areas holding the route's area nearest to the seed.
    cut = jnp.minimum(max_string, length)
    string = jnp.where(length > 0, 1 + jnp.floor(jax.random.uniform(k_len, (size,)) * cut).astype(jnp.int32), 0)
    back = jnp.floor(jax.random.uniform(k_start, (size,)) * string).astype(jnp.int32)
    first = jnp.clip(nearest - back, 0, jnp.maximum(length - string, 0))
    removed = real & (slot[None, :] >= first[:, None]) & (slot[None, :] < (first + string)[:, None])

    # The kept areas, compacted to the front of each row (a stable sort keeps their order).
    rank = jnp.where(real & ~removed, slot[None, :], route_len + slot[None, :])
    kept = jnp.take_along_axis(rows, jnp.argsort(rank, axis=1), axis=1)
    current = length - string
    # The removed areas, in a random order (padding last).
    out = rows.reshape(-1)
    draw = jnp.where(removed.reshape(-1), jax.random.uniform(k_order, out.shape), 2.0)
    order = jnp.argsort(draw)
    pending, valid = out[order], removed.reshape(-1)[order]

    start, home = inst.agents[focus], inst.homes[focus]  # (D, 2)
    centres = inst.centers
    gaps = jnp.arange(route_len + 1)
    count = min(size * max_string, out.shape[0])  # areas removed at most: the valid come first
    blinks = jax.random.uniform(k_blink, (count, size, route_len + 1)) < BLINK

    def put(i, state):
        kept, current = state
        x = pending[i]
        prev = jnp.where((gaps == 0)[None, :, None], start[:, None, :],
                         centres[kept[:, jnp.clip(gaps - 1, 0, route_len - 1)]])  # (D, K+1, 2)
        at_end = gaps[None, :] >= current[:, None]
        nxt = jnp.where(at_end[..., None], home[:, None, :], centres[kept[:, jnp.clip(gaps, 0, route_len - 1)]])
        p = centres[x]

        def fly(a, b):  # into the next area, or home after the last
            return jnp.where(at_end, problem.home_flight(a, b, inst.return_to_start), problem.distance(a, b))

        detour = problem.distance(prev, p) + fly(p, nxt) - fly(prev, nxt)
        open_gap = (gaps[None, :] <= current[:, None]) & (current < length)[:, None]
        price = jnp.where(open_gap, detour + jnp.where(blinks[i], 1e6, 0.0), jnp.inf)
        best = jnp.argmin(price.reshape(-1))
        r, g = best // (route_len + 1), best % (route_len + 1)
        take = valid[i]
        row = kept[r]
        shifted = jnp.where(slot < g, row, jnp.where(slot == g, x, row[jnp.clip(slot - 1, 0, route_len - 1)]))
        kept = kept.at[r].set(jnp.where(take, shifted, row))
        return kept, current.at[r].add(take.astype(current.dtype))

    kept, _ = lax.fori_loop(0, count, put, (kept, current))
    # Slots past each route's length keep what the route held there (never read).
    return focus, jnp.where(real, kept, rows)
