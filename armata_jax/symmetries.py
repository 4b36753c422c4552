"""The 8 symmetries of the unit square, acting on points, instances and solutions.

Symmetry ``t`` (0..7): swap x and y if bit 2 of ``t`` is set, then
``x -> 1 - x`` if bit 0, then ``y -> 1 - y`` if bit 1; ``t = 0`` is the
identity. An area's image is the square around the image of its centre, with
the same half size, so a solution of an instance maps to a solution of the
instance's image with the same cost: corner ``k`` becomes corner
``CORNER_FORWARD[t, k]`` (the tables are built from ``problem.CORNER_SIGNS``),
and under a swap the patterns map through ``problem.PATTERN_UNDER_SWAP``
(horizontal and vertical lanes trade places).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from armata_jax import problem
from armata_jax.problem import Instance, Solution

NUM_SYMMETRIES = 8


def _corner_tables() -> tuple[np.ndarray, np.ndarray]:
    """``(forward, back)``, each (8, 4) int32: ``forward[t, k]`` is the corner of
    the image that corner ``k`` maps to, ``back[t]`` its inverse."""
    signs = problem.CORNER_SIGNS
    index = {tuple(s): k for k, s in enumerate(signs.tolist())}
    forward = np.zeros((NUM_SYMMETRIES, problem.NUM_CORNERS), np.int32)
    for t in range(NUM_SYMMETRIES):
        for k, s in enumerate(signs):
            s = s[::-1].copy() if t & 4 else s.copy()
            s[0] *= -1 if t & 1 else 1
            s[1] *= -1 if t & 2 else 1
            forward[t, k] = index[tuple(s.tolist())]
    back = np.argsort(forward, axis=1).astype(np.int32)  # back[t, forward[t, k]] = k
    return forward, back


CORNER_FORWARD, CORNER_BACK = _corner_tables()


def transform_points(xy: jax.Array, t: jax.Array) -> jax.Array:
    """Apply symmetry ``t`` (traced int, 0..7) to points (..., 2) of the unit square."""
    x, y = xy[..., 0], xy[..., 1]
    swap = (t & 4) > 0
    x, y = jnp.where(swap, y, x), jnp.where(swap, x, y)
    x = jnp.where((t & 1) > 0, 1.0 - x, x)
    y = jnp.where((t & 2) > 0, 1.0 - y, y)
    return jnp.stack([x, y], axis=-1)


def transform_instance(instance: Instance, t: jax.Array) -> Instance:
    """The instance seen through symmetry ``t`` (one instance or a batch)."""
    return instance.replace(
        agents=transform_points(instance.agents, t),
        homes=transform_points(instance.homes, t),
        centers=transform_points(instance.centers, t),
    )


def _relabel_modes(solution: Solution, corners: np.ndarray, t: jax.Array) -> Solution:
    """Corners through the table row ``corners[t]``, patterns swapped under a
    swap; rows holding -1 stay -1."""
    table = jnp.asarray(corners)[t]
    index = jnp.clip(solution.corner, 0, problem.NUM_CORNERS - 1)
    corner = jnp.where(solution.corner >= 0, table[index], solution.corner)
    swapped = jnp.asarray(problem.PATTERN_UNDER_SWAP)[jnp.clip(solution.pattern, 0, problem.NUM_PATTERNS - 1)]
    pattern = jnp.where((t & 4) > 0, swapped, solution.pattern)
    pattern = jnp.where(solution.pattern >= 0, pattern, solution.pattern)
    return solution.replace(corner=corner, pattern=pattern)


def transform_solution(solution: Solution, t: jax.Array) -> Solution:
    """A solution of ``inst`` as one of ``transform_instance(inst, t)`` (same
    cost; the inverse of :func:`restore_solution`)."""
    return _relabel_modes(solution, CORNER_FORWARD, t)


def restore_solution(solution: Solution, t: jax.Array) -> Solution:
    """Map a solution of ``transform_instance(inst, t)`` back to one of ``inst``
    (same cost; rows holding -1 stay -1)."""
    return _relabel_modes(solution, CORNER_BACK, t)
