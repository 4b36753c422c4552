"""Training batches drawn inside the jitted epoch: one ``(m, n)`` per batch,
padded to the config's largest size so every batch runs in one program."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from armata_jax import generator
from armata_jax.problem import Instance
from armata_jax.train.config import DataSection


def sample_size(key: jax.Array, data: DataSection) -> tuple[jax.Array, jax.Array]:
    """``m ~ U{min_agents..max_agents}``; ``n`` uniform over the allowed sizes
    (multiples of ``m`` in ``[min_areas, max_areas]`` when configured)."""
    k_m, k_n = jax.random.split(key)
    m = jax.random.randint(k_m, (), data.min_agents, data.max_agents + 1)
    if data.areas_multiple_of_agents:
        lo = (data.min_areas + m - 1) // m
        hi = data.max_areas // m
        n = m * jax.random.randint(k_n, (), lo, hi + 1)
    else:
        n = jax.random.randint(k_n, (), data.min_areas, data.max_areas + 1)
    return m, n


def sample_batch(key: jax.Array, data: DataSection, batch_size: int) -> tuple[Instance, jax.Array]:
    """A batch of one random size padded to ``(max_agents, max_areas)``, and a
    () bool that is False if generation ran out of tries anywhere."""
    k_size, k_starts, k_rts, k_inst = jax.random.split(key, 4)
    m, n = sample_size(k_size, data)
    fixed = None
    if data.fixed_agent_starts:
        fixed = jax.random.uniform(k_starts, (data.max_agents, 2))
    if data.return_to_start == "mixed":
        rts = jax.random.bernoulli(k_rts, 0.5, (batch_size,))
    else:
        rts = jnp.full((batch_size,), data.return_to_start == "true")
    keys = jax.random.split(k_inst, batch_size)
    draw = lambda k, r: generator.generate_padded(
        k, m, n, data.max_agents, data.max_areas, data.swath, r, fixed_agents=fixed
    )
    instances, ok = jax.vmap(draw)(keys, rts)
    return instances, jnp.all(ok)


def validation_set(num_agents: int, num_areas: int, count: int, seed: int, swath: float,
                   return_to_start: bool = True) -> Instance:
    """The fixed validation set (unpadded)."""
    return generator.generate_batch(
        jax.random.PRNGKey(seed), num_agents, num_areas, count, swath, return_to_start
    )
