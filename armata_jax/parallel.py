"""A batch split over host threads (how ``refine`` and the model's decoders use
every CPU core) or over the local devices (how the model's decoders use every
GPU of a host).

XLA:CPU runs a small-op program (a search round, a decoding step on a few
maps) on about one core, so equal parts of a batch, each run from its own
host thread, use them all; the compiled program releases the GIL.

On several local devices, :func:`over_devices` runs one program that gives
each device an equal part of the batch (``shard_map``): the maps are solved
independently, so the program has no collectives, and its results are the
one-device program's.
"""

from __future__ import annotations

import concurrent.futures
import functools
import os
from typing import Any, Callable, Hashable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from armata_jax import checks

_COMPILED: set = set()  # the keys of the programs over_parts has run


def default_threads() -> int:
    """Host threads a batch is split over by default: the usable CPU cores on
    CPU, else 1 (an accelerator runs the whole batch at once)."""
    if jax.default_backend() != "cpu":
        return 1
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def check_threads(threads: int | None) -> int:
    """``threads``, or :func:`default_threads` for None; ``ValueError`` unless a positive int."""
    return default_threads() if threads is None else checks.positive_int("threads", threads)


def traced(tree: Any) -> bool:
    """Whether any leaf of ``tree`` is a tracer (the call is under an outer ``jit``)."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(tree))


def layout(batch: int, threads: int) -> tuple[int, int]:
    """``(parts, size)``: the batch in ``parts`` parts of ``size`` rows, the last padded."""
    parts = max(1, min(threads, batch))
    return parts, -(-batch // parts)


def over_parts(run: Callable[[int, Any], Any], args: Any, threads: int, key: Hashable) -> Any:
    """``run(part, part_args)`` on each part of the batch ``args`` (a pytree,
    leading axis B) in :func:`layout`, one host thread per part; the outputs
    (pytrees, leading axis the part's size) concatenated, padding dropped.

    Parts have one size, so one program runs them all: the last is padded
    with copies of the batch's last row. The first call with a new ``key``
    (what identifies the program: shapes and static arguments) runs part 0
    alone first, so that one thread compiles it, not all. With one part, or
    under an outer ``jit`` (traced ``args``: one program), ``run(0, args)``
    on the arrays as given.
    """
    leaves = jax.tree.leaves(args)
    batch = leaves[0].shape[0]
    parts, size = layout(batch, threads)
    if parts == 1 or traced(leaves):
        return run(0, args)
    pad = parts * size - batch
    # Split on the host: eager device slices would each compile and dispatch.
    host = jax.tree.map(lambda x: np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[-1:], pad, axis=0)]), args)

    def one(part):
        return jax.block_until_ready(run(part, jax.tree.map(lambda x: x[part * size:(part + 1) * size], host)))

    outs = []
    if key not in _COMPILED:
        outs.append(one(0))
        _COMPILED.add(key)
    with concurrent.futures.ThreadPoolExecutor(parts) as pool:
        outs += pool.map(one, range(len(outs), parts))
    return jax.tree.map(lambda *xs: jnp.asarray(np.concatenate(xs)[:batch]), *outs)


def shape_key(tree: Any) -> tuple:
    """A hashable key of a pytree's structure, shapes and dtypes."""
    leaves, structure = jax.tree.flatten(tree)
    # dtype objects hash and compare as their names do, without formatting them (a service calls this per batch).
    return structure, tuple((np.shape(x), getattr(x, "dtype", type(x))) for x in leaves)


def check_devices(devices: int | None) -> int:
    """``devices``, or every local device for None; ``ValueError`` unless
    a positive int at most ``len(jax.local_devices())``."""
    available = len(jax.local_devices())
    if devices is None:
        return available
    checks.positive_int("devices", devices)
    if devices > available:
        raise ValueError(f"devices={devices}, but this process has {available} local device(s)")
    return devices


def over_devices(fn: Callable, devices: int) -> Callable:
    """``fn(variables, batch, *rest)`` with ``batch`` (a pytree, leading axis
    B) split in equal parts over the first ``devices`` local devices, one
    program: ``variables`` and ``rest`` go whole to every device, the batch is
    padded on the host with copies of its last row to a multiple of
    ``devices``, and the outputs (pytrees, leading axis B), padding dropped,
    come back on the first device. ``fn`` must treat the rows independently
    (a decoder that draws random numbers does not: its draws depend on the
    batch's shape). Under an outer ``jit`` (traced arguments) it is ``fn`` itself."""
    mesh = Mesh(np.asarray(jax.local_devices()[:devices]), ("batch",))
    first = jax.local_devices()[0]
    whole, parts = NamedSharding(mesh, PartitionSpec()), NamedSharding(mesh, PartitionSpec("batch"))

    # check_vma off: fn's scans start from unsharded constants and carry per-device values,
    # which the check refuses though each device computes on its own part alone.
    @functools.partial(jax.jit, in_shardings=(whole, parts, whole))
    def sharded(variables, batch_args, rest):
        return jax.shard_map(lambda v, b, r: fn(v, b, *r), mesh=mesh, out_specs=PartitionSpec("batch"),
                             in_specs=(PartitionSpec(), PartitionSpec("batch"), PartitionSpec()),
                             check_vma=False)(variables, batch_args, rest)

    def split(variables, batch_args, *rest):
        args = (variables, batch_args) + rest
        if traced(args):
            return fn(*args)
        size = jax.tree.leaves(batch_args)[0].shape[0]
        # Padded on the host, the batch arrives already split: the program then moves no data
        # between devices (padding inside it would be partitioned with collectives).
        padded = jax.tree.map(lambda x: np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[-1:], -size % devices,
                                                                                  axis=0)]), batch_args)
        out = sharded(*jax.device_put((variables, padded, rest), (whole, parts, whole)))
        # One device's arrays for what follows (the finish stages run on one device, or on threads).
        return jax.tree.map(lambda x: x[:size], jax.device_put(out, first))

    split.program = sharded  # for inspection: lower it on abstract (variables, padded batch, rest)
    return split
