"""The model's decoders and the steps after them, which the method strings of
:mod:`armata_jax.pipeline` name (its :func:`~armata_jax.pipeline.parse_method`
is the one parser of the grammar):

- ``greedy``: one argmax decode (:class:`Greedy`);
- ``sample:K``: K sampled solutions per instance, the cheapest kept (:class:`Sample`);
- ``augment:8``: greedy on each of the 8 symmetries of the unit square
  (:mod:`armata_jax.symmetries`), mapped back to the instance, the cheapest
  kept; ``augment:8+sample:K``: K samples on each symmetry, 8K candidates
  (:class:`Augment`);
- ``starts:K``: multi-start greedy, the first decision forced to each of the
  K areas the policy ranks highest there (:class:`Starts`);
- :func:`optimal_modes`: DP-optimal corners and patterns for the decoded
  area orders (about 0.1 ms per map), the finish of a decode unless ``+raw``;
- :class:`Refine` (``+refine``, ``+refine:R``, ``+refine:R/K``,
  ``+refine@S``, ``+refine:R@S``): local search and mode DP in at most R
  rounds, default 10 (:mod:`armata_jax.refine`), then K kicks of iterated
  local search, or iterated local search until the solve has spent about S
  core-seconds per map.

Each is a small frozen dataclass. A decoder's ``decode`` is traceable
(:func:`armata_jax.solver.make_solver` jits it, with the optimal modes and
the cost in the same program), runs in eval mode and returns solutions of the
instances given, costed with ``problem.evaluate``; ``Refine.apply`` runs after
it on concrete instances.

A new decoder is one class and one entry in :data:`DECODERS`: ``FORM`` (a
regular expression whose named groups are the integer fields), ``USAGE`` (the
forms named in error messages), ``__str__``, ``candidates`` and ``decode``
(of a :class:`DecodeCall`). A :class:`Counted` decoder, named ``NAME:K``,
gets all but ``decode`` from its ``NAME`` and ``COUNT``.
For example the best of K samples at temperature 1 whatever the caller
asks, a subclass of :class:`Sample`::

    @dataclasses.dataclass(frozen=True)
    class Hot(Sample):
        '''``hot:K``: the cheapest of K samples at temperature 1.'''

        NAME: ClassVar[str] = "hot"

        def decode(self, call):
            return super().decode(call._replace(temperature=1.0))

    DECODERS = (Greedy, Sample, Augment, Starts, Hot)

:func:`best_of` is the engine of ``sample`` and ``augment``.
"""

from __future__ import annotations

import abc
import dataclasses
import re
import time
from typing import Any, Callable, ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from armata_jax import checks, decoding, env, parallel, problem, refine, symmetries
from armata_jax.decoding import Variables
from armata_jax.nn.model import ModelConfig
from armata_jax.problem import Instance, Solution

# Per refiner program (shapes, route length, threads): the wall seconds of a
# zero-budget search, measured by ``Refine.compile``; a budget reserves its
# share for the round that ends after the deadline (``Refine.reserve``).
_ZERO_BUDGET_SECONDS: dict[tuple, float] = {}

DEFAULT_REFINE_ROUNDS = 10
# Rollouts decoded at once by default (further candidates are scanned in chunks).
DEFAULT_MAX_PARALLEL = 4096
# The temperature ``pipeline.solve``, ``armata solve`` and ``evaluate.py``
# sample at. Chosen for the shipped model on validation maps of every test
# size: at 0.5 ``sample:16`` beats
# greedy on all five, and beats 1.0 on the four largest; at 1.0 it is worse
# than greedy on (12, 180). Training samples at 1 (its own settings).
SAMPLE_TEMPERATURE = 0.5


# --- Decoders -----------------------------------------------------------------


class DecodeCall(NamedTuple):
    """What a decoder is asked to decode: a batch of ``instances`` (leading axis B)
    with the model's ``variables`` and ``config``, the sampling ``key`` and
    ``temperature``, and ``max_parallel``, the bound on rollouts run at once."""

    variables: Variables
    config: ModelConfig
    instances: Instance
    key: jax.Array
    temperature: float | jax.Array
    max_parallel: int


class Decoder(abc.ABC):
    """A way of decoding a batch with the model (subclasses: frozen dataclasses).

    ``FORM``: the regular expression a method's decoder matches in full, its
    named groups the (integer) fields; ``USAGE``: the forms error messages name.
    """

    FORM: ClassVar[str]
    USAGE: ClassVar[tuple[str, ...]]

    @classmethod
    def from_match(cls, match: re.Match) -> Decoder:
        """The decoder a ``FORM`` match describes (groups that took part, as ints)."""
        return cls(**{k: int(v) for k, v in match.groupdict().items() if v is not None})

    @property
    @abc.abstractmethod
    def candidates(self) -> int:
        """Solutions decoded per instance."""

    @property
    def draws(self) -> bool:
        """Whether ``decode`` draws from ``call.key`` (then a map's draws
        depend on its place in the batch)."""
        return False

    @abc.abstractmethod
    def decode(self, call: DecodeCall) -> tuple[Solution, jax.Array]:
        """``(Solution (B, N), cost (B,))`` of ``call.instances`` (traceable)."""


@dataclasses.dataclass(frozen=True)
class Greedy(Decoder):
    """``greedy``: one argmax decode per instance."""

    FORM: ClassVar[str] = r"greedy"
    USAGE: ClassVar[tuple[str, ...]] = ("greedy",)

    def __str__(self) -> str:
        return "greedy"

    @property
    def candidates(self) -> int:
        return 1

    def decode(self, call: DecodeCall) -> tuple[Solution, jax.Array]:
        solution = decoding.greedy(call.variables, call.config, call.instances).solution
        return solution, decoding.evaluate_batch(call.instances, solution)


class Counted(Decoder):
    """A decoder of K candidates per instance, named ``NAME:K``; ``COUNT`` names
    its one (integer, at least 1) field, K. A subclass that sets ``NAME`` gets
    its ``FORM`` and ``USAGE`` from it."""

    NAME: ClassVar[str]
    COUNT: ClassVar[str]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "NAME" in vars(cls):
            cls.FORM = rf"{cls.NAME}:(?P<{cls.COUNT}>[1-9][0-9]*)"
            cls.USAGE = (f"{cls.NAME}:K",)

    def __post_init__(self) -> None:
        checks.int_at_least(self.COUNT, self.candidates, 1)

    def __str__(self) -> str:
        return f"{self.NAME}:{self.candidates}"

    @property
    def candidates(self) -> int:
        return getattr(self, self.COUNT)


@dataclasses.dataclass(frozen=True)
class Sample(Counted):
    """``sample:K``: the cheapest of K sampled solutions per instance."""

    samples: int
    NAME: ClassVar[str] = "sample"
    COUNT: ClassVar[str] = "samples"

    @property
    def draws(self) -> bool:
        return True

    def decode(self, call: DecodeCall) -> tuple[Solution, jax.Array]:
        return best_of(call.variables, call.config, call.instances, call.key, samples=self.samples,
                       temperature=call.temperature, max_parallel=call.max_parallel)


@dataclasses.dataclass(frozen=True)
class Augment(Decoder):
    """``augment:8`` (``samples=0``): the cheapest of greedy on each of the 8
    symmetries; ``augment:8+sample:K``: of K samples on each."""

    samples: int = 0
    FORM: ClassVar[str] = r"augment:8(?:\+sample:(?P<samples>[1-9][0-9]*))?"
    USAGE: ClassVar[tuple[str, ...]] = ("augment:8", "augment:8+sample:K")

    def __post_init__(self) -> None:
        checks.int_at_least("samples", self.samples, 0)

    def __str__(self) -> str:
        return "augment:8" + (f"+sample:{self.samples}" if self.samples else "")

    @property
    def candidates(self) -> int:
        return symmetries.NUM_SYMMETRIES * max(self.samples, 1)

    @property
    def draws(self) -> bool:
        return self.samples > 0

    def decode(self, call: DecodeCall) -> tuple[Solution, jax.Array]:
        return best_of(call.variables, call.config, call.instances, call.key, samples=self.samples,
                       augment=symmetries.NUM_SYMMETRIES, temperature=call.temperature,
                       max_parallel=call.max_parallel)


@dataclasses.dataclass(frozen=True)
class Starts(Counted):
    """``starts:K``: multi-start greedy (as POMO starts from every node): the
    first decision, agent 0's first area, forced to each of the K areas the
    policy ranks highest there, every later one greedy; the cheapest kept.
    Start 0 is the greedy decode itself, so it is never worse than ``greedy``;
    a map with fewer than K areas repeats its greedy decode."""

    starts: int
    NAME: ClassVar[str] = "starts"
    COUNT: ClassVar[str] = "starts"

    def decode(self, call: DecodeCall) -> tuple[Solution, jax.Array]:
        return multi_start(call.variables, call.config, call.instances, self.starts, call.max_parallel)


# The registry: every decoder a method string may name.
DECODERS: tuple[type[Decoder], ...] = (Greedy, Sample, Augment, Starts)


# --- Refinement -----------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Refine:
    """``+refine`` / ``+refine:R``: ``refine.refine`` (local search, then
    optimal modes) in at most ``rounds`` rounds; never costlier.

    ``+refine:R/K``: then ``kicks`` = K rounds of iterated local search, a
    fixed amount of work: the same plans on any machine, however busy.

    ``+refine@S`` / ``+refine:R@S``: then iterated local search
    (``refine.refine_within``) until the whole solve, its first plan and
    the search's last round included (:meth:`reserve`), has spent about
    ``seconds`` core-seconds per map: on a batch
    of B maps split over T host threads (``parallel.layout``), a wall budget
    of ``S * B / T`` seconds, so that a map gets as much CPU time as a
    classical solver given ``S`` seconds on one core."""

    rounds: int = DEFAULT_REFINE_ROUNDS
    seconds: float | None = None
    kicks: int = 0
    FORM: ClassVar[str] = (r"refine(?::(?P<rounds>[1-9][0-9]*)(?:/(?P<kicks>[1-9][0-9]*))?)?"
                           r"(?:@(?P<seconds>[0-9]*\.?[0-9]+))?")
    USAGE: ClassVar[tuple[str, ...]] = ("+refine", "+refine:R", "+refine:R/K", "+refine@S", "+refine:R@S")

    def __post_init__(self) -> None:
        checks.int_at_least("rounds", self.rounds, 1)
        if isinstance(self.kicks, bool) or not isinstance(self.kicks, int) or self.kicks < 0:
            raise ValueError(f"kicks must be an integer >= 0, got {self.kicks!r}")
        if self.seconds is not None:
            object.__setattr__(self, "seconds", checks.positive_number("seconds", self.seconds))
            if self.kicks:
                raise ValueError("+refine takes a number of kicks (R/K) or a budget (@S), not both")

    def __str__(self) -> str:
        kicks = f"/{self.kicks}" if self.kicks else ""
        return f"refine:{self.rounds}{kicks}" + ("" if self.seconds is None else f"@{self.seconds:g}")

    def wall_budget(self, count: int, spent: float = 0.0, threads: int | None = None,
                    reserve: float = 0.0) -> float:
        """The wall seconds a budget leaves a batch of ``count`` maps on
        ``threads`` host threads (None: ``parallel.default_threads``) after
        ``spent`` core-seconds: ``(seconds * count - spent) / T - reserve``,
        ``T`` the threads the batch is split over, ``reserve`` the wall
        seconds the search spends past its deadline; at least 0 (then one round)."""
        held = parallel.layout(count, parallel.check_threads(threads))[0]
        return max(0.0, (self.seconds * count - spent) / held - reserve)

    @staticmethod
    def _program(instances: Instance, solution: Solution, route_len: int, threads: int | None) -> tuple:
        return parallel.shape_key((instances, solution)), route_len, parallel.check_threads(threads)

    @staticmethod
    def reserve(instances: Instance, solution: Solution, route_len: int, threads: int | None = None) -> float:
        """The wall seconds a budgeted search of this batch spends past its
        deadline, as :meth:`compile` measured it (0 if it has not): a
        zero-budget search (one round per map and the closing modes) takes
        ``z``; the last chunk of a thread's part finishes its round after the
        deadline, so the reserve is ``z`` times ``chunk`` over the maps in a part."""
        key = Refine._program(instances, solution, route_len, threads)
        if key not in _ZERO_BUDGET_SECONDS:
            return 0.0
        count = int(instances.half_sizes.shape[0])
        size = parallel.layout(count, parallel.check_threads(threads))[1]
        return _ZERO_BUDGET_SECONDS[key] * min(refine.search.default_chunk(), size) / size

    def refiner(self, instances: Instance, spent: float = 0.0, route_len: int | None = None,
                threads: int | None = None) -> Callable[[Solution], Solution]:
        """``solution -> refined solution`` for the (concrete) batch ``instances``,
        its route length read once here (``route_len``: a static bound at least
        every map's ``ceil(n / m)``, so that batches of other sizes reuse one
        program), searched on ``threads`` host threads (``refine.refine``'s).
        With ``seconds``, ``spent`` is what the batch has spent so far (its
        first plan), in core-seconds: see :meth:`wall_budget`."""
        route_len = refine.max_route_length(instances) if route_len is None else route_len
        if self.seconds is None:
            return lambda solution: refine.refine(instances, solution, self.rounds, kicks=self.kicks,
                                                  route_len=route_len, threads=threads)
        def within(solution: Solution) -> Solution:
            reserve = self.reserve(instances, solution, route_len, threads)
            budget = self.wall_budget(int(instances.half_sizes.shape[0]), spent, threads, reserve)
            return refine.refine_within(instances, solution, budget, self.rounds, route_len=route_len,
                                        threads=threads)[0]

        return within

    def compile(self, instances: Instance, solution: Solution, route_len: int | None = None,
                threads: int | None = None) -> None:
        """Compile the refiner's program for these shapes, outside any time
        budget: one round (the round counts and the deadlines are traced, so
        this is the program the budget runs). With a budget, also time a
        zero-budget search (the fastest of three) for :meth:`reserve`; once
        per program and process."""
        route_len = refine.max_route_length(instances) if route_len is None else route_len
        if self.seconds is None:
            jax.block_until_ready(refine.refine(instances, solution, 1, kicks=min(self.kicks, 1),
                                                route_len=route_len, threads=threads))
            return
        key = self._program(instances, solution, route_len, threads)
        if key in _ZERO_BUDGET_SECONDS:  # compiled, and its reserve measured, in this process
            return
        zero = lambda: jax.block_until_ready(refine.refine_within(  # noqa: E731
            instances, solution, 0.0, 1, route_len=route_len, threads=threads)[0])
        zero()
        times = []
        for _ in range(3):
            began = time.perf_counter()
            zero()
            times.append(time.perf_counter() - began)
        _ZERO_BUDGET_SECONDS[key] = min(times)

    def apply(self, instances: Instance, solution: Solution, spent: float = 0.0,
              route_len: int | None = None, threads: int | None = None) -> Solution:
        """The refined ``solution`` of the (concrete) batch ``instances``."""
        return self.refiner(instances, spent, route_len, threads)(solution)


# --- The default finish ---------------------------------------------------------


def optimal_modes(instances: Instance, solution: Solution, route_len: int | None = None) -> Solution:
    """Every area's DP-optimal corner and pattern for the agents' orders
    (``refine.refine_modes``; never costlier): the default finish of a decode.
    ``route_len``: a static bound at least every map's ``ceil(n / m)``."""
    route_len = refine.max_route_length(instances) if route_len is None else route_len
    return refine.refine_modes(instances, solution, route_len=route_len)


# --- Best of K samples and/or the 8 symmetries ----------------------------------


def _best_over(
    fn: Callable, xs: Any, chunk: int, template: tuple[Solution, jax.Array], objective: str = "sum"
) -> tuple[Solution, jax.Array]:
    """Best per instance over all candidates ``fn`` produces.

    ``fn(xs_chunk) -> (Solution (C, B, N), ranking (C, B, ...))`` takes ``chunk``
    rows of ``xs`` (leading axis) at once (``problem.ranking`` of ``objective``:
    the cost, or the pair ``[makespan, cost]``); chunks are scanned with a
    running best, so memory stays that of one chunk. Ties keep the first
    candidate. ``template``: arrays shaped like one (B, N) solution and (B, ...) ranking.
    """
    size = jax.tree_util.tree_leaves(xs)[0].shape[0]
    # Padding repeats row 0, whose candidates cannot beat themselves.
    xs = decoding.in_chunks(xs, max(1, min(chunk, size)))
    chunks = jax.tree_util.tree_leaves(xs)[0].shape[0]

    def chunk_best(x):
        sols, costs = fn(x)  # (C, B, ...), (C, B, ...)
        i = problem.rank_argmin(objective, costs, axis=0)
        pick = lambda a: jnp.take_along_axis(a, i.reshape((1, -1) + (1,) * (a.ndim - 2)), 0)[0]
        return jax.tree_util.tree_map(pick, sols), pick(costs)

    if chunks == 1:  # no loop: a smaller program
        return chunk_best(jax.tree_util.tree_map(lambda x: x[0], xs))

    def body(best, x):
        sol, cost = chunk_best(x)
        better = problem.rank_less(objective, cost, best[1])
        keep = lambda new, old: jnp.where(better.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)
        kept = jnp.minimum(cost, best[1]) if objective == "sum" else keep(cost, best[1])
        return (jax.tree_util.tree_map(keep, sol, best[0]), kept), None

    init = (
        jax.tree_util.tree_map(jnp.zeros_like, template[0]),
        jnp.full_like(template[1], jnp.inf),
    )
    best, _ = jax.lax.scan(body, init, xs)
    return best


def _flat(tree: Any) -> Any:
    """Merge the two leading axes."""
    return jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), tree)


def _unflat(tree: Any, lead: int) -> Any:
    """Split the leading axis into ``(lead, -1)``."""
    return jax.tree_util.tree_map(lambda x: x.reshape((lead, -1) + x.shape[1:]), tree)


def _template(instances: Instance) -> tuple[Solution, jax.Array]:
    """Zero arrays shaped like one (B, N) solution and (B, ...) ``problem.ranking``
    of ``instances``."""
    batch, n = instances.half_sizes.shape
    pair = () if instances.objective == "sum" else (2,)
    return (Solution(*(jnp.zeros((batch, n), jnp.int32) for _ in range(4))),
            jnp.zeros((batch,) + pair, instances.half_sizes.dtype))


def _cost_of(instances: Instance, ranked: tuple[Solution, jax.Array]) -> tuple[Solution, jax.Array]:
    """``(solution, cost (B,))`` of the best candidates and their ranking."""
    solution, ranking = ranked
    return solution, ranking if instances.objective == "sum" else ranking[..., 1]


def _originals(instances: Instance, copies: int) -> Instance:
    """``copies`` of the batch, flat: row ``c * B + b`` is instance ``b``."""
    return _flat(jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x[None], (copies,) + x.shape), instances))


def best_of(
    variables: Variables,
    config: ModelConfig,
    instances: Instance,
    key: jax.Array,
    *,
    samples: int = 0,
    augment: int = 1,
    temperature: float | jax.Array = 1.0,
    max_parallel: int = DEFAULT_MAX_PARALLEL,
) -> tuple[Solution, jax.Array]:
    """Best of ``augment`` symmetries x ``samples`` samples (``samples=0``:
    one greedy decode per symmetry), per instance of the batch (eval mode), by
    the instances' objective (``problem.rank_argmin``).

    Symmetry ``t`` of instance ``b`` is encoded once; its sample ``s`` uses
    ``split(split(key, augment * max(samples, 1))[t * S + s], B)[b]`` (so the
    result does not depend on ``max_parallel``). Solutions are mapped back and
    costed on the ORIGINAL instances with ``problem.evaluate``. Candidates are
    folded into the batch axis (one vmap level compiles much faster than nested
    vmaps), at most ``max_parallel`` rollouts at once; further chunks are
    scanned, bounding memory. Returns ``(solution (B, N), cost (B,))``.
    """
    if augment not in (1, symmetries.NUM_SYMMETRIES):
        raise ValueError(f"augment must be 1 or {symmetries.NUM_SYMMETRIES}, got {augment}")
    if samples < 0:
        raise ValueError(f"samples must be >= 0, got {samples}")
    batch, n = instances.half_sizes.shape
    draws = max(samples, 1)
    per_sample = min(draws, max(1, max_parallel // batch))
    per_symmetry = min(augment, max(1, max_parallel // (batch * per_sample)))
    template = _template(instances)

    def symmetries_(x):
        ts, sym_keys = x  # (ca,), (ca, draws)
        ca = ts.shape[0]
        inst_t = _flat(jax.vmap(symmetries.transform_instance, in_axes=(None, 0))(instances, ts))
        cache, _ = decoding.encode_batch(variables, config, inst_t, folded=folded)  # (ca * B, ...)

        def draws_(k):  # k: (cs, ca) keys
            cs = k.shape[0]
            row_keys = jax.vmap(jax.vmap(lambda kk: jax.random.split(kk, batch)))(k)  # (cs, ca, B)
            # The cs samples of each (symmetry, instance) share its cache.
            row_keys = jnp.moveaxis(row_keys, 0, 2)  # (ca, B, cs)
            res = decoding.decode_batch(
                variables, config, cache, inst_t, key, greedy=samples == 0, temperature=temperature,
                row_keys=row_keys.reshape((-1,) + row_keys.shape[3:]), folded=folded, samples=cs,
            )
            # rows are (symmetry, instance, sample): reorder to (sample,
            # symmetry, instance), then map each symmetry's back
            sol = jax.tree_util.tree_map(
                lambda x: jnp.moveaxis(x.reshape((ca * batch, cs) + x.shape[1:]), 1, 0), res.solution)
            sol = _unflat(_flat(sol), cs * ca)  # (cs * ca, B, N)
            t_rows = jnp.tile(ts, cs)
            sol = jax.vmap(symmetries.restore_solution)(sol, t_rows)
            ranked = decoding.ranking_batch(_originals(instances, cs * ca), _flat(sol))
            return sol, ranked.reshape((cs * ca, batch) + ranked.shape[1:])

        best = _best_over(draws_, jnp.swapaxes(sym_keys, 0, 1), per_sample, template, instances.objective)
        return jax.tree_util.tree_map(lambda a: a[None], best)

    folded = decoding.fold(variables, config)
    keys = jax.random.split(key, augment * draws).reshape((augment, draws) + key.shape)
    return _cost_of(instances, _best_over(
        symmetries_, (jnp.arange(augment, dtype=jnp.int32), keys), per_symmetry, template, instances.objective
    ))


# Added to the first area's logit to force it: far above the logits' range
# (|logit| <= clip), far below the masked logits' distance (decoder.MASKED_LOGIT).
_FORCE = 1e4


def multi_start(
    variables: Variables, config: ModelConfig, instances: Instance, starts: int,
    max_parallel: int = DEFAULT_MAX_PARALLEL,
) -> tuple[Solution, jax.Array]:
    """Best of ``starts`` greedy decodes per instance (by the objective), the first decision
    of decode ``s`` forced to the policy's ``s``-th choice there (``s = 0``:
    plain greedy). Sampling noise that is 0 everywhere but the forced area
    does the forcing, so it is the sampling program. ``(solution, cost)``."""
    batch, n = instances.half_sizes.shape
    folded = decoding.fold(variables, config)
    cache, _ = decoding.encode_batch(variables, config, instances, folded=folded)
    first = jax.vmap(lambda c, inst: decoding.step_logits(
        variables, config, c, env.observation(env.reset(inst)), jnp.int32(0), jnp.int32(0), folded=folded)[0]
    )(cache, instances)  # (B, N)
    k = min(starts, n)
    order = jax.lax.top_k(first, k)[1]  # (B, k); past the legal areas: masked ones
    order = jnp.concatenate([order, jnp.broadcast_to(order[:, :1], (batch, starts - k))], axis=1)
    per_chunk = max(1, min(starts, max_parallel // batch))
    zeros = decoding.StepNoise(jnp.zeros((n, n)), jnp.zeros((n, problem.NUM_CORNERS)),
                               jnp.zeros((n, problem.NUM_PATTERNS)))

    def chunk(areas):  # (cs, B) start areas
        cs = areas.shape[0]
        rows = jnp.swapaxes(areas, 0, 1).reshape(-1)  # (B * cs,), rows b * cs + s
        noise = jax.vmap(lambda a: zeros.replace(area=zeros.area.at[0, a].set(_FORCE)))(rows)
        res = decoding.decode_batch(variables, config, cache, instances, jax.random.PRNGKey(0),
                                    folded=folded, samples=cs, row_noise=noise)
        sol = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x.reshape((batch, cs) + x.shape[1:]), 0, 1),
                                     res.solution)
        ranked = decoding.ranking_batch(_originals(instances, cs), _flat(sol))
        return sol, ranked.reshape((cs, batch) + ranked.shape[1:])

    return _cost_of(instances, _best_over(chunk, jnp.swapaxes(order, 0, 1), per_chunk, _template(instances),
                                          instances.objective))
