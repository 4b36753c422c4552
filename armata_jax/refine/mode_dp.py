"""Route layout and the optimal modes of fixed orders (:func:`refine_modes`).

Layout. Agent ``a``'s route is decisions ``t = a, a + m, a + 2m, ... < n``
(:func:`armata_jax.problem.agent_slots`), held as row ``a`` of an (M, K) array:
slot ``i`` is decision ``a + i m``, masked where ``t >= n`` or ``a >= m``. ``K``
is static; the wrappers take it from concrete instances as ``max ceil(n / m)``
(``N`` under an outer ``jit``).

Modes. Once the order of an agent's areas is fixed, its tour length depends on
the ``(corner, pattern)`` *mode* of each area only through consecutive pairs
(the flight from one exit to the next entry; the scan is a constant per area),
so the best modes follow exactly from a dynamic programme over the 8 modes of
each route position: min-plus products with 8 x 8 flight matrices.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from armata_jax import problem
from armata_jax.problem import Instance, Solution

NUM_MODES = problem.NUM_CORNERS * problem.NUM_PATTERNS  # mode = corner * 2 + pattern


class Geometry(NamedTuple):
    """One instance's modes, flattened to ``mode = corner * 2 + pattern``.

    Attributes:
      entry: (N, 8, 2) entry point of each mode.
      exit: (N, 8, 2) exit point of each mode.
      scan: (N,) scan length (mode independent).
      corners: (N, 4, 2) the points modes enter and leave at.
      reach: (N, 4, 4) ``[j, k, c]`` 0 where some pattern started at corner ``k``
        of area ``j`` exits at corner ``c``, else inf.
    """

    entry: jax.Array
    exit: jax.Array
    scan: jax.Array
    corners: jax.Array
    reach: jax.Array


def geometry(inst: Instance) -> Geometry:
    """The :class:`Geometry` of one instance, read off :func:`problem.mode_table`."""
    table = problem.mode_table(inst)  # entry/exit (N, 4, 2, 2): [area, corner, pattern, xy]
    n = table.entry.shape[0]
    corners = table.entry[:, :, 0, :]
    ends = table.exit_corner[:, :, :, None] == jnp.arange(problem.NUM_CORNERS)  # (N, 4, 2, 4)
    reach = jnp.where(jnp.any(ends, axis=2), 0.0, jnp.inf).astype(corners.dtype)
    return Geometry(
        table.entry.reshape(n, NUM_MODES, 2), table.exit.reshape(n, NUM_MODES, 2), table.scan, corners, reach
    )


def slots(inst: Instance, route_len: int) -> tuple[jax.Array, jax.Array]:
    """(M, K) decision index of every route slot, and whether the slot is real."""
    return problem.agent_slots(inst.num_areas, inst.num_agents, inst.agents.shape[-2], route_len)


def to_routes(x: jax.Array, t: jax.Array, real: jax.Array) -> jax.Array:
    """Decision-order (N,) values in route layout (M, K), 0 in unreal slots."""
    return jnp.where(real, x[jnp.clip(t, 0, x.shape[-1] - 1)], 0)


def from_routes(x: jax.Array, routes: jax.Array, t: jax.Array, real: jax.Array) -> jax.Array:
    """Write route-layout values back into the decision-order (N,) array ``x``."""
    return x.at[jnp.where(real, t, x.shape[-1])].set(routes.astype(x.dtype), mode="drop")


def route_modes(
    geom: Geometry, start: jax.Array, rts: jax.Array, areas: jax.Array, real: jax.Array,
    home: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Optimal modes of one route from ``start`` to ``home`` (None: the start):
    ``(cost, modes (K,))`` by DP over positions.

    ``real`` is a prefix mask; modes in unreal slots are meaningless and an
    empty route costs 0 (its agent's ``problem.idle_costs`` is no choice of modes).
    """
    home = start if home is None else home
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
    total = value + problem.home_flight(last, home, rts)

    def backward(mode, pointer):
        return pointer[mode], mode

    first_mode, later = lax.scan(backward, jnp.argmin(total), pointers, reverse=True)
    modes = jnp.concatenate([first_mode[None], later]).astype(jnp.int32)
    scans = jnp.sum(jnp.where(real, geom.scan[areas], 0.0))
    return jnp.where(length > 0, jnp.min(total) + scans, 0.0), modes


def route_mode_regret(
    geom: Geometry, start: jax.Array, rts: jax.Array, areas: jax.Array, real: jax.Array, modes: jax.Array,
    home: jax.Array | None = None,
) -> jax.Array:
    """(K, 8) regret of each mode at each position of one route with modes ``modes``.

    At position ``i`` the agent leaves area ``i - 1`` as ``modes`` say (its
    start for ``i = 0``). The regret of mode ``x`` there is the route's
    remaining length with ``x`` at ``i`` and the optimal modes after ``i``,
    less the same with the best mode at ``i``: 0 for the best mode, and never
    negative. Unreal positions hold 0. ``home`` as in :func:`route_modes`.
    """
    home = start if home is None else home
    ent, ext = geom.entry[areas], geom.exit[areas]  # (K, 8, 2)
    length = jnp.sum(real.astype(jnp.int32))
    back = problem.home_flight(ext, home, rts)  # (K, 8): from each exit, were it the last
    steps = problem.distance(ext[:-1, :, None, :], ent[1:, None, :, :])  # (K-1, 8, 8)
    last = jnp.arange(areas.shape[0] - 1) == length - 1

    def backward(after, xs):
        flight, home_i, is_last = xs
        value = jnp.where(is_last, home_i, jnp.min(flight + after[None, :], axis=1))
        return value, value

    _, values = lax.scan(backward, back[-1], (steps, back[:-1], last), reverse=True)
    values = jnp.concatenate([values, back[-1:]])  # (K, 8): the length after leaving area i in each mode
    taken = jnp.take_along_axis(ext, modes[:, None, None].clip(0, NUM_MODES - 1), axis=1)[:, 0]  # (K, 2)
    origin = jnp.concatenate([start[None], taken[:-1]])
    q = problem.distance(origin[:, None, :], ent) + values
    return jnp.where(real[:, None], q - jnp.min(q, axis=1, keepdims=True), 0.0)


def mode_regret_one(inst: Instance, sol: Solution, route_len: int) -> jax.Array:
    """(N, 8) :func:`route_mode_regret` of every decision of one solution, in
    decision order (``mode = corner * 2 + pattern``; 0 for ``t >= n``)."""
    geom = geometry(inst)
    t, real = slots(inst, route_len)
    areas = to_routes(sol.area, t, real)
    modes = to_routes(sol.corner * problem.NUM_PATTERNS + sol.pattern, t, real)
    regret = jax.vmap(route_mode_regret, (None, 0, None, 0, 0, 0, 0))(
        geom, inst.agents, inst.return_to_start, areas, real, modes, inst.homes
    )
    out = jnp.zeros(sol.area.shape + (NUM_MODES,), regret.dtype)
    return out.at[jnp.where(real, t, out.shape[0])].set(regret, mode="drop")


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


def refine_modes_one(inst: Instance, sol: Solution, route_len: int) -> Solution:
    """:func:`refine_modes` of one instance with static route length ``route_len``."""
    geom = geometry(inst)
    t, real = slots(inst, route_len)
    areas = to_routes(sol.area, t, real)
    _, modes = jax.vmap(route_modes, (None, 0, None, 0, 0, 0))(
        geom, inst.agents, inst.return_to_start, areas, real, inst.homes
    )
    corner = from_routes(sol.corner, modes // problem.NUM_PATTERNS, t, real)
    pattern = from_routes(sol.pattern, modes % problem.NUM_PATTERNS, t, real)
    return _keep_cheaper_agents(inst, sol, corner, pattern)


def concrete_route_length(instances: Instance) -> int | None:
    """``max ceil(n / m)`` over a batch, or None when the masks are traced."""
    try:
        n = np.asarray(instances.num_areas).reshape(-1)
        m = np.asarray(instances.num_agents).reshape(-1)
    except jax.errors.TracerArrayConversionError:
        return None
    return max(1, int(np.max(problem.route_length(n, m))))


def max_route_length(instances: Instance) -> int:
    """Static route length ``K`` for a batch: ``max ceil(n / m)``, or ``N`` when traced
    (any ``m >= 1`` is then possible)."""
    k = concrete_route_length(instances)
    return int(instances.half_sizes.shape[-1]) if k is None else k


@functools.partial(jax.jit, static_argnames="route_len")
def _refine_modes_batch(instances: Instance, solution: Solution, route_len: int) -> Solution:
    return jax.vmap(lambda i, s: refine_modes_one(i, s, route_len))(instances, solution)


def refine_modes(instances: Instance, solution: Solution, *, route_len: int | None = None) -> Solution:
    """Optimal (corner, pattern) of every area for the agents' current orders (batched).

    An agent's modes change only where its tour gets strictly shorter, so the
    result is never costlier, ends no later, and is identical when nothing
    improves.
    ``route_len`` (static) overrides :func:`max_route_length`.
    """
    k = max_route_length(instances) if route_len is None else route_len
    return _refine_modes_batch(instances, solution, k)
