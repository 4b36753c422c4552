"""Training batches drawn inside the jitted epoch: one ``(m, n)`` per batch.

With ``data.size_buckets = 1`` every batch is padded to the config's largest
size, so the whole epoch is one scan body. With ``B > 1`` buckets the allowed
sizes are split by ``n`` into ``B`` groups of about equal probability; each
group pads only to its own largest size, and an epoch runs rounds of one batch
per bucket (still one XLA program, ``B`` scan-body copies).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from armata_jax import generator, problem
from armata_jax.problem import Instance
from armata_jax.train.schema import DataSection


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


def size_table(data: DataSection) -> tuple[np.ndarray, np.ndarray]:
    """Every allowed ``(m, n)`` (rows of an int array) and its probability under
    :func:`sample_size`'s distribution."""
    agents = range(data.min_agents, data.max_agents + 1)
    sizes, probs = [], []
    for m in agents:
        ns = [n for n in range(data.min_areas, data.max_areas + 1)
              if n % m == 0 or not data.areas_multiple_of_agents]
        for n in ns:
            sizes.append((m, n))
            probs.append(1.0 / (len(agents) * len(ns)))
    return np.asarray(sizes, np.int32), np.asarray(probs, np.float64)


@dataclass(frozen=True)
class SizeBucket:
    """A group of sizes padded to ``(max_agents, max_areas)``; ``probs`` is the
    distribution within the group, ``mass`` the group's share of the full one."""

    sizes: np.ndarray
    probs: np.ndarray
    mass: float

    @property
    def max_agents(self) -> int:
        return int(self.sizes[:, 0].max())

    @property
    def max_areas(self) -> int:
        return int(self.sizes[:, 1].max())


def size_buckets(data: DataSection) -> list[SizeBucket]:
    """``data.size_buckets`` groups of consecutive ``n``, split where the
    cumulative probability crosses ``b / B``; a ``ValueError`` if one is empty."""
    sizes, probs = size_table(data)
    count = data.size_buckets
    areas = np.unique(sizes[:, 1])
    mass = np.array([probs[sizes[:, 1] == n].sum() for n in areas])
    before = np.cumsum(mass) - mass
    # Each n goes to the bucket holding the midpoint of its probability interval.
    which = np.minimum(count - 1, ((before + mass / 2) * count).astype(int))
    buckets = []
    for b in range(count):
        rows = np.isin(sizes[:, 1], areas[which == b])
        if not rows.any():
            raise ValueError(
                f"data.size_buckets={count} leaves bucket {b} empty: "
                f"only {areas.size} distinct n, split by probability"
            )
        p = probs[rows]
        buckets.append(SizeBucket(sizes=sizes[rows], probs=p / p.sum(), mass=float(p.sum())))
    return buckets


def sample_batch(
    key: jax.Array, data: DataSection, batch_size: int, bucket: SizeBucket | None = None,
    mesh: Mesh | None = None,
) -> tuple[Instance, jax.Array]:
    """A batch of one random size, padded to ``(max_agents, max_areas)`` of the
    config (no bucket) or of ``bucket``, and a () bool that is False if
    generation ran out of tries anywhere.

    With ``mesh`` (axis ``"data"``) the batch comes sharded over it, each device
    drawing only its own maps, and the flag is (devices,), one per share. The
    maps are the same either way: map ``b`` is drawn from the ``b``-th key.
    """
    k_size, k_starts, k_rts, k_inst = jax.random.split(key, 4)
    if bucket is None:
        m, n = sample_size(k_size, data)
        pad_m, pad_n = data.max_agents, data.max_areas
    else:
        row = jax.random.choice(k_size, len(bucket.probs), p=jnp.asarray(bucket.probs, jnp.float32))
        m, n = jnp.asarray(bucket.sizes)[row]
        pad_m, pad_n = bucket.max_agents, bucket.max_areas
    fixed = None
    if data.fixed_agent_starts:
        fixed = jax.random.uniform(k_starts, (pad_m, 2))
    rts = return_to_start_draw(k_rts, data.return_to_start, batch_size)
    # Homes apart from the starts draw from a stream of their own, so that the
    # maps of a config with homes at the starts do not change.
    apart = homes_apart_flags(jax.random.fold_in(k_rts, 1), data.homes, batch_size)
    keys = jax.random.split(k_inst, batch_size)

    def local(keys, rts, apart, m, n, fixed):
        draw = lambda k, r, h: generator.generate_padded(k, m, n, pad_m, pad_n, data.swath, r,
                                                         fixed_agents=fixed, homes_apart=h)
        instances, ok = jax.vmap(draw, in_axes=(0, 0, None if apart is None else 0))(keys, rts, apart)
        return instances, jnp.all(ok)[None]

    if mesh is None:
        instances, ok = local(keys, rts, apart, m, n, fixed)
        return problem.with_objective(instances, data.objective), ok[0]

    # Per device, so that the rejection loops hold no collective: under the batch's
    # sharding alone their vmapped conditions became an all-reduce per try, and a
    # collective inside a loop lets XLA:CPU's devices meet different collectives.
    spec, whole = PartitionSpec("data"), PartitionSpec()
    instances, ok = jax.shard_map(local, mesh=mesh, in_specs=(spec, spec, None if apart is None else spec, whole, whole,
                                                              whole),
                                  out_specs=(spec, spec), check_vma=False)(keys, rts, apart, m, n, fixed)
    return problem.with_objective(instances, data.objective), ok


def return_to_start_draw(key: jax.Array, setting: str, count: int) -> jax.Array:
    """(count,) ``return_to_start`` of training maps for ``data.return_to_start``:
    all true, all false, or (``"mixed"``) each true with probability 1/2."""
    if setting not in ("true", "false", "mixed"):
        raise ValueError(f"return_to_start must be 'true', 'false' or 'mixed', got {setting!r}")
    if setting == "mixed":
        return jax.random.bernoulli(key, 0.5, (count,))
    return jnp.full((count,), setting == "true")


def homes_apart_flags(key: jax.Array, setting: str, count: int) -> jax.Array | None:
    """(count,) bools, which maps get homes apart from their starts, for
    ``data.homes``: None for ``"starts"`` (none), all for ``"apart"``, each with
    probability 1/2 for ``"mixed"``."""
    if setting not in ("starts", "apart", "mixed"):
        raise ValueError(f"homes must be 'starts', 'apart' or 'mixed', got {setting!r}")
    if setting == "starts":
        return None
    if setting == "apart":
        return jnp.ones((count,), bool)
    return jax.random.bernoulli(key, 0.5, (count,))


def return_to_start_flags(setting: str | bool, count: int) -> jax.Array:
    """(count,) ``return_to_start`` of a fixed evaluation batch for a run's
    ``data.return_to_start``: all true, all false, or (``"mixed"``) alternating,
    so that validation measures the objective the run trains on."""
    if isinstance(setting, bool):
        setting = "true" if setting else "false"
    if setting not in ("true", "false", "mixed"):
        raise ValueError(f"return_to_start must be 'true', 'false' or 'mixed', got {setting!r}")
    if setting == "mixed":
        return jnp.arange(count) % 2 == 0
    return jnp.full((count,), setting == "true")


def validation_set(num_agents: int, num_areas: int, count: int, seed: int, swath: float,
                   return_to_start: str | bool = True, objective: str = "sum") -> Instance:
    """The fixed validation set (unpadded), with ``return_to_start`` as
    :func:`return_to_start_flags` gives it (the maps do not depend on it),
    under ``objective``."""
    instances = generator.generate_batch(jax.random.PRNGKey(seed), num_agents, num_areas, count, swath)
    return problem.with_objective(
        instances.replace(return_to_start=return_to_start_flags(return_to_start, count)), objective)
