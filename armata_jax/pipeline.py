"""One way to solve a batch: a method string, parsed once, run by :func:`solve`.

``armata solve --method``, ``evaluate.py --methods``, ``armata_jax.solve``,
``replan``, the label store's teacher and the Gym ``ModelPolicy`` all go
through here. The grammar (:func:`parse_method`, the one parser; :func:`usage`
names it in words):

- the learned model: a decoder of :mod:`armata_jax.strategies` (``greedy``,
  ``sample:K``, ``augment:8``, ``augment:8+sample:K``, ``starts:K``), whose
  area orders then get DP-optimal corners and patterns; ``+raw`` after it
  keeps the network's own;
- ``heuristic:nearest`` (nearest entry), ``heuristic:random``: the simple
  policies;
- ``ortools:S``, ``pyvrp:S``: a classical solver with ``S`` seconds per map;
  ``exact``: the exact solver (small maps only);
- any of them followed by ``+refine``, ``+refine:R``, ``+refine:R/K``,
  ``+refine@S`` or ``+refine:R@S`` (:class:`strategies.Refine`: local search
  and mode DP in at most ``R`` rounds, default 10; with ``/K``, then ``K``
  kicks of iterated local search; with ``@S``, then iterated local search
  until the method has spent ``S`` core-seconds per map). A model's method
  takes ``+raw`` or ``+refine``, not both.

A model's method without ``+refine`` is one compiled program per shape
(:func:`armata_jax.solver.make_solver`: the decoding, the optimal modes and
the cost); a refinement runs after its first plan.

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
import time
from typing import Any, Callable

import jax
import numpy as np

from armata_jax import buckets, checks, decoding, parallel, problem, solver, strategies, timing
from armata_jax.problem import Instance, Solution

KINDS = ("model", "heuristic", "solver", "exact")
SOLVER = re.compile(r"^(ortools|pyvrp):([0-9]*\.?[0-9]+)$")
HEURISTICS = ("nearest", "random")
RAW = "raw"  # the suffix that keeps the network's own corners and patterns


@dataclasses.dataclass(frozen=True)
class Method:
    """A parsed method string (module docstring), checked when made: a
    model's method has a decoder, and only it; ``raw`` is a model's, and not
    with a refinement (which ends with the same DP)."""

    name: str  # as given
    kind: str  # one of KINDS
    arg: str  # the decoder, heuristic or solver
    seconds: float = 0.0  # a solver's time limit per map
    refine: strategies.Refine | None = None
    raw: bool = False  # the model's own corners and patterns, not the DP's
    decoder: strategies.Decoder | None = None  # the model's

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"a method's kind is one of {', '.join(KINDS)}, not {self.kind!r}")
        if (self.kind == "model") != isinstance(self.decoder, strategies.Decoder):
            raise ValueError("a model's method has a decoder of strategies.DECODERS, and only it")
        if self.raw and self.kind != "model":
            raise ValueError(f"'+{RAW}' keeps the network's corners and patterns: a model's method alone has it")
        if self.raw and self.refine is not None:
            raise ValueError(f"'+{RAW}' keeps the network's corners and patterns and '+refine' replaces "
                             "them: give one")

    @property
    def optimal_modes(self) -> bool:
        """Whether the first plan gets ``strategies.optimal_modes``: a model's,
        neither ``raw`` nor refined (whose last step is the same DP)."""
        return self.kind == "model" and not self.raw and self.refine is None

    @property
    def budgeted(self) -> bool:
        """Whether it spends a time budget per map (``+refine@S``)."""
        return self.refine is not None and self.refine.seconds is not None

    @property
    def draws(self) -> bool:
        """Whether its plans depend on the key and on a map's place in its batch
        (a sampling decoder, ``heuristic:random``)."""
        if self.kind == "heuristic":
            return self.arg == "random"
        return self.kind == "model" and self.decoder.draws

    @property
    def file_stem(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.-]+", "_", self.name)


def describe(refinement: strategies.Refine) -> str:
    """A refinement in words, for a command's report."""
    budget = "" if refinement.seconds is None else f", then iterated to {refinement.seconds:g} core-s per map"
    kicks = f", then {refinement.kicks} kicks" if refinement.kicks else ""
    return f"refine ({refinement.rounds} rounds{kicks}{budget})"


def _either(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + f" or {items[-1]}"


def usage() -> str:
    """The method forms in words, for error messages."""
    models = _either([f for cls in strategies.DECODERS for f in cls.USAGE])
    refines = _either(list(strategies.Refine.USAGE))
    model = (f"{models} (the model; K a positive integer), each optionally followed by +{RAW} "
             "(the network's own corners and patterns)")
    rounds = (f"(R refinement rounds, default {strategies.DEFAULT_REFINE_ROUNDS}; then K kicks of iterated local "
              "search, or iterated local search until S core-seconds per map are spent)")
    heuristics = ", ".join(f"heuristic:{h}" for h in HEURISTICS)
    return (f"{model} rather than +refine; {heuristics}; ortools:S, pyvrp:S (S seconds per map) or exact; any of "
            f"them optionally followed by {refines} {rounds}")


def method_help() -> str:
    """:func:`usage` for a command's help: how a budget splits over threads, and the times."""
    return (f"{usage()}. With @S, a batch of B maps on T host threads gets a wall budget of S * B / T seconds; "
            "times are core-seconds per map")


def _split_refine(name: str) -> tuple[str, strategies.Refine | None]:
    """``name`` without a final ``+refine[:R[/K]][@S]``, and that ``Refine`` (None if absent)."""
    match = re.fullmatch(rf"(?P<base>.*?)\+(?:{strategies.Refine.FORM})", name)
    if match is None:
        return name, None
    rounds, seconds, kicks = match.group("rounds"), match.group("seconds"), match.group("kicks")
    return match.group("base"), strategies.Refine(
        strategies.DEFAULT_REFINE_ROUNDS if rounds is None else int(rounds),
        None if seconds is None else float(seconds), 0 if kicks is None else int(kicks))


def _split_raw(name: str) -> tuple[str, bool]:
    """``name`` without a final ``+raw``, and whether it had one."""
    suffix = f"+{RAW}"
    return (name[: -len(suffix)], True) if name.endswith(suffix) else (name, False)


def _decoder(text: str) -> strategies.Decoder | None:
    """The decoder of ``strategies.DECODERS`` whose ``FORM`` matches all of ``text``, or None."""
    for cls in strategies.DECODERS:
        match = re.fullmatch(cls.FORM, text)
        if match is not None:
            return cls.from_match(match)
    return None


def parse_method(name: str) -> Method:
    """Parse a method string (module docstring); ``ValueError`` naming the
    forms otherwise."""
    if not isinstance(name, str):
        raise ValueError(f"unknown method {name!r}; use {usage()}")
    base, refinement = _split_refine(name)
    model_base, raw = _split_raw(base)
    decoder = _decoder(model_base)
    if decoder is not None:
        try:
            return Method(name, "model", str(decoder), refine=refinement, raw=raw, decoder=decoder)
        except ValueError as e:
            raise ValueError(f"method {name!r}: {e}") from None
    kind, _, arg = base.partition(":")
    if kind == "heuristic" and arg in HEURISTICS:
        return Method(name, "heuristic", arg, refine=refinement)
    solver_match = SOLVER.match(base)
    if solver_match and float(solver_match.group(2)) > 0:
        return Method(name, "solver", solver_match.group(1), float(solver_match.group(2)), refinement)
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
      steps: the first plan's finish: ``" + optimal modes"`` (in the decoding's program),
        ``" + refine (...)"`` or ``""``.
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
        placed = tuple(getattr(x, "sharding", None) for x in jax.tree_util.tree_leaves(args))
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


def _route_length(instances: Instance) -> int:
    """``refine.max_route_length`` of a concrete batch, counted on the host
    (the masks' sums as JAX ops would each compile a program of their own)."""
    n, m = (np.sum(np.asarray(mask), axis=-1) for mask in (instances.area_mask, instances.agent_mask))
    return max(1, int(np.max(problem.route_length(n, m))))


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
    bucket: bool = False,
) -> Solved:
    """Solve a batch (leading axis B) with ``method``: its first plan (the
    model's decoding, a heuristic or a classical solver), then its
    refinement, or for a model, optimal modes unless ``+raw``.

    ``model``: ``(variables, config)`` for the model's methods. ``key``:
    the randomness of sampling and of ``heuristic:random`` (None:
    ``PRNGKey(0)``), ``temperature`` the sampling's. ``workers``: processes
    of the classical solvers. ``threads``: host threads of the JAX stages
    (None: :func:`armata_jax.parallel.default_threads`). ``route_len``: a
    static bound at least every map's ``ceil(n / m)`` for the finish (the
    optimal modes, ``strategies.Refine.refiner``; None: the batch's).
    ``compile_apart``: compile each JAX stage (a model's program,
    :func:`armata_jax.solver.make_solver`; a heuristic; a refinement) before
    timing it (its first call on new shapes is then run twice), so that
    neither ``seconds`` nor a ``@S`` budget carries compilation; otherwise
    each stage runs once and a budget counts from the call's start,
    compilation included. ``bucket``: a batch of the model's or a
    heuristic's of at most ``buckets.MAX_BATCH`` maps is padded to its shape
    bucket (:mod:`armata_jax.buckets`), so that nearby sizes share one
    program; the plans are the maps' own (unpadded).
    """
    if not isinstance(method, Method):
        method = parse_method(method)
    if np.ndim(instances.half_sizes) != 2:
        raise ValueError(
            "solve expects a batch of instances (leading axis B); got half_sizes of shape "
            f"{np.shape(instances.half_sizes)}. Add a batch axis with "
            "jax.tree_util.tree_map(lambda x: x[None], instance)."
        )
    count = int(instances.half_sizes.shape[0])
    if bucket and method.kind in ("model", "heuristic") and count <= buckets.MAX_BATCH:
        size = buckets.bucket(*buckets.shape(instances))
        route = max(_route_length(instances), buckets.route_length(size)) if route_len is None else route_len
        solved = solve(method, buckets.pad(instances, size), model=model, key=key, workers=workers, threads=threads,
                       temperature=temperature, max_parallel=max_parallel, route_len=route,
                       compile_apart=compile_apart)
        return dataclasses.replace(solved, solution=buckets.unpad(solved.solution, buckets.shape(instances)[1]))
    threads = parallel.check_threads(threads)
    held = parallel.layout(count, threads)[0]  # the cores the JAX stages hold
    key = jax.random.PRNGKey(0) if key is None else key
    cost = None
    if method.kind == "model":
        if model is None:
            raise ValueError(f"method {method.name!r} needs a model: (variables, config)")
        if not (isinstance(temperature, (int, float)) and temperature > 0):
            raise ValueError(f"temperature must be a positive number, got {temperature!r}")
        checks.positive_int("max_parallel", max_parallel)
        variables, config = model
        # The optimal modes and the cost run in the decoding's program: one compilation, not three.
        modes = None
        if method.optimal_modes:
            modes = _route_length(instances) if route_len is None else route_len
        fn = solver.make_solver(config, method.decoder, max_parallel, threads, route_len=modes)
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
    wall, compile_seconds = first.seconds, first.compile_seconds
    steps = " + optimal modes" if method.optimal_modes else ""
    if method.refine is not None:
        spent = float(np.sum(seconds))
        route = _route_length(instances) if route_len is None else route_len
        fn = lambda inst, sol: method.refine.apply(inst, sol, spent, route, threads)  # noqa: E731
        if compile_apart and method.budgeted:
            # A budget runs once, after its program is compiled: its time is what it spends.
            began = time.perf_counter()
            method.refine.compile(instances, solution, route, threads)
            finish = _run(fn, (instances, solution), False)
            finish = timing.Timed(finish.result, time.perf_counter() - began - finish.seconds, finish.seconds)
        else:
            finish = _run(fn, (instances, solution), compile_apart, ("refine", method.refine, route, threads))
        steps = f" + {describe(method.refine)}"
        solution, cost = finish.result, None
        seconds = seconds + finish.seconds * held / count
        wall, compile_seconds = wall + finish.seconds, compile_seconds + finish.compile_seconds
    if cost is None or instances.objective != "sum":  # a decoder's own figure is its objective's
        cost = _evaluate_batch(instances, solution)
    return Solved(solution, cost, seconds, wall, compile_seconds, held, steps)
