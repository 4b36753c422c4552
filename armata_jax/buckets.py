"""Shape buckets: maps padded to a few sizes, so that nearby sizes share one compiled program.

Every compiled program is specialised to its shapes, so a service that meets
maps of 37, 38 and 40 areas would compile three times. :func:`bucket` rounds
``(m, n)`` up to a size on a coarse ladder and :func:`pad` pads a batch there
with :func:`armata_jax.problem.pad_instance`'s masked rows. The masks make a
padded map's decisions those of the map itself: the model never picks a
padded area and padded agents never act (eval mode; the methods that sample
draw per row, so their plans depend on the padding, as they depend on a map's
place in its batch). :func:`unpad` keeps a solution's first ``n`` decisions.

The ladder: areas up to the next multiple of 8 up to 64, of 16 up to 256, of
64 above; agents up to the next multiple of 4. A bucket holds at most 25% more
areas than its maps (fewer above 32 areas) and at most 3 more agents.

Padding is not free: a decode step attends over every row, so a bucket's
decode costs up to about ``(N / n) ** 2`` of the map's (measured: 8x80
against 8x72, 1.3 times at 256 maps). So ``pipeline.solve(bucket=True)``
pads a batch of at most :data:`MAX_BATCH` maps, where a call's wait is
compilation; a larger batch is solved at its own size, its compilation
shared by its maps.
"""

from __future__ import annotations

import jax

from armata_jax import problem
from armata_jax.problem import Instance, Solution

MAX_BATCH = 64


def _round_up(value: int, step: int) -> int:
    return -(-value // step) * step


def bucket_areas(n: int) -> int:
    """The bucketed number of areas of a map with ``n``."""
    step = 8 if n <= 64 else 16 if n <= 256 else 64
    return _round_up(max(int(n), 1), step)


def bucket_agents(m: int) -> int:
    """The bucketed number of agents of a map with ``m``."""
    return _round_up(max(int(m), 1), 4)


def bucket(num_agents: int, num_areas: int) -> tuple[int, int]:
    """``(M, N)``, the bucket of ``(m, n)`` maps."""
    return bucket_agents(num_agents), bucket_areas(num_areas)


def route_length(size: tuple[int, int]) -> int:
    """A static route-length bound for every map of the bucket ``size``: at
    least ``ceil(n / m)`` for its fewest agents and most areas."""
    num_agents, num_areas = size
    fewest = max(1, num_agents - 3)
    return min(num_areas, -(-num_areas // fewest))


def shape(instances: Instance) -> tuple[int, int]:
    """``(m, n)`` of a batch's (or one map's) arrays."""
    return int(instances.agents.shape[-2]), int(instances.half_sizes.shape[-1])


def pad(instances: Instance, size: tuple[int, int] | None = None) -> Instance:
    """A batch padded to ``size`` ``(M, N)`` (None: its :func:`bucket`), on the
    host (no program per map shape); as it is when already there."""
    m, n = shape(instances)
    size = bucket(m, n) if size is None else size
    if size == (m, n):
        return instances
    return problem.pad_instance(jax.device_get(instances), size[1], size[0], host=True)


def unpad(solution: Solution, num_areas: int) -> Solution:
    """The first ``num_areas`` decisions of each row: a padded map's plan as
    the map's own (numpy: slicing on the device would compile per shape)."""
    return jax.tree_util.tree_map(lambda x: x[..., :num_areas], jax.device_get(solution))
