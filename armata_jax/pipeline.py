"""One way to solve a batch: a method string, parsed once, run by :func:`solve`.

``armata solve --method``, ``evaluate.py --methods``, ``armata_jax.solve``
and ``inference.solve`` all go through here. The grammar (:func:`parse_method`):

- the learned model: a decoder of :mod:`armata_jax.strategies` (``greedy``,
  ``sample:K``, ``augment:8``, ``augment:8+sample:K``, ``starts:K``), whose
  area orders then get DP-optimal corners and patterns; ``+raw`` after it
  keeps the network's own;
- ``heuristic:nearest`` (nearest entry; ``heuristic:greedy`` is its old,
  deprecated name), ``heuristic:random``: the simple policies;
- ``ortools:S``, ``pyvrp:S``: a classical solver with ``S`` seconds per map;
  ``exact``: the exact solver (small maps only);
- any of them followed by ``+refine``, ``+refine:R``, ``+refine@S`` or
  ``+refine:R@S`` (:class:`strategies.Refine`: local search and mode DP in at
  most ``R`` rounds, default 10; with ``@S``, then iterated local search
  until the method has spent ``S`` core-seconds per map).

Time is counted in core-seconds per map, the same for every method: a
classical solver's maps each run on one core, so a map's time is its own;
the JAX stages (decoding, heuristics, optimal modes, refinement) split the
batch over ``T`` host threads (:func:`armata_jax.parallel.layout`) and hold
``T`` cores, so a map's share is the stages' wall time ``x T / B``.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import sys
import time
from typing import Any, Callable

import jax
import numpy as np

from armata_jax import checks, decoding, parallel, strategies, timing
from armata_jax.problem import Instance, Solution

SOLVER = re.compile(r"^(ortools|pyvrp):([0-9]*\.?[0-9]+)$")
HEURISTICS = ("nearest", "random")
DEPRECATED = {"heuristic:greedy": "heuristic:nearest"}


@dataclasses.dataclass(frozen=True)
class Method:
    """A parsed method string (module docstring)."""

    name: str  # as given
    kind: str  # "model", "heuristic", "solver" or "exact"
    arg: str  # the decoder, heuristic or solver
    seconds: float = 0.0  # a solver's time limit per map
    refine: strategies.Refine | None = None
    raw: bool = False  # the model's own corners and patterns, not the DP's
    decoder: strategies.Decoder | None = None  # the model's

    @classmethod
    def from_strategy(cls, strategy: str | strategies.Strategy | strategies.Decoder) -> Method:
        """The model method of a strategy (``strategies.parse``)."""
        spec = strategies.parse(strategy)
        return cls(str(spec), "model", str(spec.decoder), refine=spec.refine, raw=spec.raw, decoder=spec.decoder)

    @property
    def strategy(self) -> strategies.Strategy:
        """A model method as a :class:`strategies.Strategy`."""
        if self.kind != "model":
            raise ValueError(f"method {self.name!r} does not use the model")
        return strategies.Strategy(self.decoder, self.refine, self.raw)

    @property
    def file_stem(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.-]+", "_", self.name)

    def finish(self, instances: Instance, solution: Solution, spent: float = 0.0,
               route_len: int | None = None, threads: int | None = None) -> Solution:
        """The first plan ``solution`` of the (concrete) batch ``instances``
        finished as the method says: refined (``spent``: the core-seconds of
        the first plan, counted in a budget), for the model given optimal
        modes unless ``raw`` (``Strategy.finish``), else as it is."""
        if self.kind == "model":
            return self.strategy.finish(instances, solution, spent, route_len, threads)
        if self.refine is not None:
            return self.refine.apply(instances, solution, spent, route_len, threads)
        return solution


def describe(refinement: strategies.Refine) -> str:
    """A refinement in words, for a command's report."""
    budget = "" if refinement.seconds is None else f", then iterated to {refinement.seconds:g} core-s per map"
    kicks = f", then {refinement.kicks} kicks" if refinement.kicks else ""
    return f"refine ({refinement.rounds} rounds{kicks}{budget})"


def usage() -> str:
    """The method forms in words, for error messages."""
    return (f"{', '.join(strategies.forms())}, heuristic:nearest, heuristic:random, ortools:SECONDS, "
            "pyvrp:SECONDS or exact, optionally followed by +refine, +refine:ROUNDS, +refine:ROUNDS/KICKS, "
            "+refine@SECONDS or +refine:ROUNDS@SECONDS (a model's also by +raw)")


def parse_method(name: str) -> Method:
    """Parse a method string (module docstring); ``ValueError`` naming the forms otherwise."""
    base, refinement = strategies.split_refine(name)
    model_base, raw = strategies.split_raw(base)
    decoder = strategies.parse_decoder(model_base)
    if decoder is not None:
        try:
            strategies.Strategy(decoder, refinement, raw)
        except ValueError as e:
            raise ValueError(f"method {name!r}: {e}") from None
        return Method(name, "model", str(decoder), refine=refinement, raw=raw, decoder=decoder)
    if base in DEPRECATED:
        print(f"note: method {base!r} is deprecated; use {DEPRECATED[base]!r}", file=sys.stderr)
        base = DEPRECATED[base]
    kind, _, arg = base.partition(":")
    if kind == "heuristic" and arg in HEURISTICS:
        return Method(name, "heuristic", arg, refine=refinement)
    solver = SOLVER.match(base)
    if solver and float(solver.group(2)) > 0:
        return Method(name, "solver", solver.group(1), float(solver.group(2)), refinement)
    if base == "exact":
        return Method(name, "exact", "exact", refine=refinement)
    raise ValueError(f"unknown method {name!r}; use {usage()}")


@dataclasses.dataclass(frozen=True)
class Solved:
    """What :func:`solve` returns.

    Attributes:
      solution: (B, N) decisions.
      cost: (B,) costs, ``problem.evaluate``'s (a raw decode's: the decoder's, the same).
      seconds: (B,) core-seconds per map (module docstring).
      wall: the batch's wall seconds (after compilation with ``compile_apart``).
      compile_seconds: the compilations timed apart (0 without ``compile_apart``).
      threads: the host threads the JAX stages split the batch over.
      steps: what ran after the first plan: ``" + optimal modes"``, ``" + refine (...)"`` or ``""``.
    """

    solution: Solution
    cost: jax.Array
    seconds: np.ndarray
    wall: float
    compile_seconds: float
    threads: int
    steps: str


@functools.lru_cache(maxsize=None)
def _heuristic(name: str) -> Callable[[Instance, jax.Array], Solution]:
    from armata_jax import policies

    return jax.jit(lambda instances, key: policies.solve_batch(instances, name, key))


_COMPILED: dict = {}  # (stage, shapes) -> what _run calls for them, compiled


def clear_compiled() -> None:
    """Drop every program this process has compiled (the stages compiled apart
    here and ``jax``'s own caches). A process that meets hundreds of shapes
    (a label store's worker) runs out of mapped memory otherwise; a
    persistent compilation cache, where one is set, still has them on disk."""
    _COMPILED.clear()
    jax.clear_caches()


def _run(fn: Callable, args: tuple, compile_apart: bool, stage: Any = None) -> timing.Timed:
    """``fn(*args)``, timed. With ``compile_apart``, compiled first, once per
    ``stage`` (what identifies the programs; default ``fn``), shapes and
    placements, by a first call. Placements count because ``jax.jit`` compiles
    again for inputs placed otherwise (an ahead-of-time program's outputs
    carry a mesh sharding that a threaded stage's do not)."""
    compile_seconds, call = 0.0, fn
    if compile_apart:
        placed = tuple(str(getattr(x, "sharding", None)) for x in jax.tree_util.tree_leaves(args))
        mark = (fn if stage is None else stage, parallel.shape_key(args), placed)
        call = _COMPILED.get(mark)
        if call is None:
            began = time.perf_counter()
            call = fn.lower(*args).compile() if hasattr(fn, "lower") else fn
            jax.block_until_ready(call(*args))
            compile_seconds = time.perf_counter() - began
            _COMPILED[mark] = call
    began = time.perf_counter()
    result = jax.block_until_ready(call(*args))
    return timing.Timed(result, compile_seconds, time.perf_counter() - began)


_evaluate_batch = jax.jit(decoding.evaluate_batch)


def solve(
    method: str | Method,
    instances: Instance,
    *,
    model: tuple[Any, Any] | None = None,
    key: jax.Array | None = None,
    workers: int = 1,
    threads: int | None = None,
    temperature: float = strategies.SAMPLE_TEMPERATURE,
    max_parallel: int = strategies.DEFAULT_MAX_PARALLEL,
    route_len: int | None = None,
    compile_apart: bool = False,
) -> Solved:
    """Solve a batch (leading axis B) with ``method``: its first plan (the
    model's decoding, a heuristic or a classical solver), then its
    refinement, or for a model, optimal modes unless ``+raw``.

    ``model``: ``(variables, config)`` for the model's methods. ``key``:
    the randomness of sampling and of ``heuristic:random`` (None:
    ``PRNGKey(0)``), ``temperature`` the sampling's. ``workers``: processes
    of the classical solvers. ``threads``: host threads of the JAX stages
    (None: :func:`armata_jax.parallel.default_threads`). ``route_len``: a
    static bound at least every map's ``ceil(n / m)`` for the finish
    (``strategies.Refine.refiner``; None: the batch's). ``compile_apart``:
    compile each JAX stage before timing it (its first call on new shapes is
    then run twice), so that neither ``seconds`` nor a ``@S`` budget carries
    compilation; otherwise each stage runs once and a budget counts from
    the call's start, compilation included.
    """
    if isinstance(method, str):
        method = parse_method(method)
    if np.ndim(instances.half_sizes) != 2:
        raise ValueError(
            "solve expects a batch of instances (leading axis B); got half_sizes of shape "
            f"{np.shape(instances.half_sizes)}. Add a batch axis with "
            "jax.tree_util.tree_map(lambda x: x[None], instance)."
        )
    count = int(instances.half_sizes.shape[0])
    threads = parallel.check_threads(threads)
    held = parallel.layout(count, threads)[0]  # the cores the JAX stages hold
    key = jax.random.PRNGKey(0) if key is None else key
    cost = None
    if method.kind == "model":
        from armata_jax import inference

        if model is None:
            raise ValueError(f"method {method.name!r} needs a model: (variables, config)")
        if not (isinstance(temperature, (int, float)) and temperature > 0):
            raise ValueError(f"temperature must be a positive number, got {temperature!r}")
        checks.positive_int("max_parallel", max_parallel)
        variables, config = model
        fn = inference.make_solver(config, method.decoder, max_parallel, threads)
        first = _run(fn, (variables, instances, key, float(temperature)), compile_apart)
        solution, cost = first.result
    elif method.kind == "heuristic":
        first = _run(_heuristic(method.arg), (instances, key), compile_apart)
        solution = first.result
    else:
        from armata_jax.baselines import run

        began = time.perf_counter()
        solution, _, per_map = run.solve_instances(instances, method.arg, method.seconds or 1.0, workers)
        first = timing.Timed(solution, 0.0, time.perf_counter() - began)
    # Core-seconds: a classical solver's own per map; a JAX stage's wall time on the cores it holds.
    seconds = np.asarray(per_map, np.float64) if method.kind in ("solver", "exact") else \
        np.full(count, first.seconds * held / count)
    finish, steps = None, ""
    if method.refine is not None or (method.kind == "model" and not method.raw):
        spent = float(np.sum(seconds))
        fn = lambda inst, sol: method.finish(inst, sol, spent, route_len, threads)  # noqa: E731
        if compile_apart and method.refine is not None and method.refine.seconds is not None:
            # A budget runs once, after its program is compiled: its time is what it spends.
            began = time.perf_counter()
            method.refine.compile(instances, solution, route_len, threads)
            finish = _run(fn, (instances, solution), False)
            finish = timing.Timed(finish.result, time.perf_counter() - began - finish.seconds, finish.seconds)
        else:
            stage = ("finish", method.refine, method.kind == "model" and not method.raw, route_len, threads)
            finish = _run(fn, (instances, solution), compile_apart, stage)
        steps = " + optimal modes" if method.refine is None else f" + {describe(method.refine)}"
    wall, compile_seconds = first.seconds, first.compile_seconds
    if finish is not None:
        solution, cost = finish.result, None
        seconds = seconds + finish.seconds * held / count
        wall, compile_seconds = wall + finish.seconds, compile_seconds + finish.compile_seconds
    if cost is None:
        cost = _evaluate_batch(instances, solution)
    return Solved(solution, cost, seconds, wall, compile_seconds, held, steps)
