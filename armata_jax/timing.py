"""Compile, then time: how the CLI, ``evaluation`` and the benchmarks time JAX work."""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable

import jax
import numpy as np


@dataclasses.dataclass(frozen=True)
class Timed:
    """What :func:`timed` measured.

    Attributes:
      result: the output of the last timed call.
      compile_seconds: the compilation (see :func:`timed`).
      seconds: the fastest timed call.
    """

    result: Any
    compile_seconds: float
    seconds: float

    def per_instance(self, count: int) -> np.ndarray:
        """(count,) ``seconds / count``: a batch's time shared by its ``count`` instances."""
        return np.full(count, self.seconds / count)


def timed(fn: Callable[..., Any], *args: Any, repeats: int = 1, warmup: int = 0) -> Timed:
    """Compile ``fn`` for ``args``, then time ``fn(*args)``.

    A ``jax.jit`` function (one with ``lower``; its arguments all pytrees of
    arrays, no static ones) is compiled ahead of time: ``compile_seconds`` is
    the compilation alone, and the calls run the compiled program. Any other
    callable is called once first: ``compile_seconds`` is that call (tracing,
    compilation and one run). Then ``warmup`` untimed calls and ``repeats``
    timed ones, each waited for with ``jax.block_until_ready``.
    """
    if repeats < 1 or warmup < 0:
        raise ValueError(f"need repeats >= 1 and warmup >= 0, got {repeats} and {warmup}")
    start = time.perf_counter()
    if hasattr(fn, "lower"):
        call = fn.lower(*args).compile()
    else:
        call = fn
        jax.block_until_ready(fn(*args))
    compile_seconds = time.perf_counter() - start
    for _ in range(warmup):
        jax.block_until_ready(call(*args))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        result = jax.block_until_ready(call(*args))
        best = min(best, time.perf_counter() - start)
    return Timed(result, compile_seconds, best)
