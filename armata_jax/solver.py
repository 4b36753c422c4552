"""The compiled programs of the model's methods (:mod:`armata_jax.pipeline` runs them).

A decoder of :mod:`armata_jax.strategies`, then, unless the method keeps the
network's own corners and patterns (``+raw``), the DP-optimal modes of the
decoded orders (``strategies.optimal_modes``) and the cost of the result
(``decoding.evaluate_batch``), all in one jitted program per (model config,
decoder, shapes, route length): one trace and one compilation per shape, not
one per stage. A batch splits over host threads (``parallel.over_parts``) or
local devices (``parallel.over_devices``) for the decoders that draw nothing,
each part running that one program.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax

from armata_jax import decoding, parallel, strategies
from armata_jax.nn.model import ModelConfig
from armata_jax.problem import Instance, Solution

Solver = Callable[[Any, Instance, jax.Array, Any], tuple[Solution, jax.Array]]


def make_solver(
    model_config: ModelConfig,
    decoder: strategies.Decoder,
    max_parallel: int = strategies.DEFAULT_MAX_PARALLEL,
    threads: int | None = None,
    devices: int | None = None,
    route_len: int | None = None,
) -> Solver:
    """The solver ``(variables, instances, key, temperature) -> (Solution, cost)``.

    ``decoder``: one of ``strategies.DECODERS``' (a method's ``decoder``).
    ``route_len``: the static route length (at least every map's
    ``ceil(n / m)``) of the optimal modes the decoded orders get in the same
    program, whose cost is then ``problem.evaluate``'s of the result; None:
    the decoder's own modes and cost (``+raw``). ``temperature`` is a float
    (traced: changing it does not recompile). Cached per arguments, so
    repeated calls reuse the compiled program (one compilation per input
    shape). ``threads`` (default :func:`armata_jax.parallel.default_threads`:
    the CPU's cores on CPU) splits a batch over host threads, with the same
    results, for decoders that draw nothing (``greedy``, ``augment:8``,
    ``starts:K``); then the solver is a Python function that calls the jitted
    one on each part. ``devices`` (default: every local device) splits each
    part, for the same decoders, over that many local devices in one program
    (``parallel.over_devices``), with the same results. With one thread and
    one device, or a decoder that samples (whose draws depend on the batch),
    it is the jitted function itself.
    """
    if not isinstance(decoder, strategies.Decoder):
        raise TypeError(f"make_solver takes a strategies.Decoder (a method's decoder), got {decoder!r}")
    # One cache key per distinct program (a single candidate ignores max_parallel).
    solver = _jitted(model_config, decoder, 0 if decoder.candidates == 1 else max_parallel, route_len)
    threads, devices = parallel.check_threads(threads), parallel.check_devices(devices)
    if decoder.draws:
        return solver
    if devices > 1:
        solver = _over_devices(solver, devices)
    return solver if threads == 1 else _over_threads(solver, threads)


@functools.lru_cache(maxsize=64)
def _over_devices(solver: Solver, devices: int) -> Solver:
    return parallel.over_devices(solver, devices)


@functools.lru_cache(maxsize=64)
def _over_threads(solver: Solver, threads: int) -> Solver:
    def threaded(variables, instances: Instance, key: jax.Array, temperature):
        return parallel.over_parts(lambda _, part: solver(variables, part, key, temperature), instances, threads,
                                   (solver, parallel.shape_key(instances)))

    return threaded


@functools.lru_cache(maxsize=64)
def _jitted(model_config: ModelConfig, decoder: strategies.Decoder, max_parallel: int,
            route_len: int | None) -> Solver:
    @jax.jit
    def solver(variables, instances: Instance, key: jax.Array, temperature):
        solution, cost = decoder.decode(strategies.DecodeCall(variables, model_config, instances, key, temperature,
                                                              max_parallel))
        if route_len is None:
            return solution, cost
        # Each stage computes as it would in a program of its own: the barriers keep XLA from
        # merging one stage's arithmetic on the maps with the next's (its rounding would differ).
        solution = strategies.optimal_modes(*jax.lax.optimization_barrier((instances, solution)), route_len)
        return solution, decoding.evaluate_batch(*jax.lax.optimization_barrier((instances, solution)))

    return solver

