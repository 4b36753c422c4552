"""Decoding with the ARMATA model: one pure decision, one ``lax.scan`` per
episode, and a parallel re-scorer.

- :func:`decide` is the only place a decision is made: from an
  ``env.Observation`` it scores the current agent's area (Network I), then the
  chosen area's corner (II), then the pattern (III), and either picks them
  (greedy / sampling) or takes the given ones (teacher forcing).
  :func:`decode_step` is :func:`decide` on ``env.observation(state)`` followed
  by ``env.step``. The networks' parameter chains are multiplied out once per
  call (:func:`fold`) and shared by every instance and decision.
- :func:`rollout` encodes a batch once and scans :func:`decode_step` over the
  N (padded) decisions; ``samples=K`` decodes each instance K times from one
  encoding, the samples reading its cache together.
- :func:`score` re-scores given solutions with :func:`decide` on all decisions
  at once (observations from ``env.trajectory``): what training differentiates.

The strategies built on these (the best of K samples and/or of the 8
symmetries of the unit square) are in :mod:`armata_jax.strategies`.

Variables are flax's ``{"params", "batch_stats"}``. Per-instance functions
take one instance; the batched ones vmap them. In training mode
(``train=True``) batch norm uses the statistics of the real nodes/edges of the
whole batch (a collective over the vmapped axes :data:`BATCH_AXIS` and, for the samples of one instance, :data:`SAMPLE_AXIS`); in eval
mode it uses running averages, so each instance is decoded independently of
the rest of the batch and of its padding.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from armata_jax import env, problem
from armata_jax.nn import decoder
from armata_jax.nn.decoder import unit
from armata_jax.nn.model import ARMATA, Cache, Fold, ModelConfig
from armata_jax.problem import Instance, Solution

Variables = Any  # {"params": ..., "batch_stats": ...}
BATCH_AXIS = "batch"
SAMPLE_AXIS = "sample"  # the samples of one instance (nested inside BATCH_AXIS)


@struct.dataclass
class RolloutResult:
    """Outcome of a batched rollout (leading axis B everywhere).

    Attributes:
      solution: the decisions (rows ``t >= n`` of padded instances hold -1).
      cost: (B,) ``env.objective_cost``: the total tour length under ``"sum"``
        (accumulated by ``env``; equals ``problem.evaluate``'s).
      logp: (B,) log-probability of the whole solution under the model (T = 1).
      entropy: (B,) sum over decisions of the entropy of area + corner + pattern
        (for corner/pattern, of the distributions given the chosen area/corner).
      step_logp, step_entropy: (B, N) the same per decision (0 for ``t >= n``).
      batch_stats: updated running averages when ``update_stats``, else the input's.
      step_regret: (B, N) expected mode regret per decision (:func:`decide`),
        when :func:`score` was given ``mode_regret``; else None.
      step_agree: (B, N) bools, the scored decision is the one the policy
        takes greedily in that state (area, corner and pattern), when
        :func:`score` was given ``agreement``; else None.
    """

    solution: Solution
    cost: jax.Array
    logp: jax.Array
    entropy: jax.Array
    step_logp: jax.Array
    step_entropy: jax.Array
    batch_stats: Any
    step_regret: jax.Array | None = None
    step_agree: jax.Array | None = None


@struct.dataclass
class StepNoise:
    """Gumbel noise for one sampled decision: (N,) areas, (4,) corners, (2,) patterns.

    Sampling is Gumbel-max, ``argmax(logits / T + g)``, which draws from
    ``softmax(logits / T)``; drawing all steps' noise before the scan keeps the
    random-number generator out of the loop body (much faster to compile on CPU).
    """

    area: jax.Array
    corner: jax.Array
    pattern: jax.Array


def episode_noise(key: jax.Array, num_areas: int) -> StepNoise:
    """Noise for the ``num_areas`` decisions of one episode (leading axis: step)."""
    k = problem.NUM_CORNERS
    g = jax.random.gumbel(key, (num_areas, num_areas + k + problem.NUM_PATTERNS))
    return StepNoise(g[:, :num_areas], g[:, num_areas:num_areas + k], g[:, num_areas + k:])


def _argmax(x: jax.Array) -> jax.Array:
    """``jnp.argmax`` (the first maximum) as two plain reductions, which XLA's
    CPU backend vectorises (its fused value-and-index reduce it does not)."""
    n = x.shape[-1]
    return jnp.min(jnp.where(x == jnp.max(x), jnp.arange(n), n))


def _choose(logits, noise, forced, temperature):
    """Index (forced, else argmax, else Gumbel-max sample), its untempered
    log-probability and the entropy of ``softmax(logits)``."""
    logp_all = jax.nn.log_softmax(logits)
    if forced is not None:
        index = jnp.clip(jnp.asarray(forced, jnp.int32), 0, logits.shape[-1] - 1)
    elif noise is None:
        index = _argmax(logits)
    else:
        index = _argmax(logits / temperature + noise)
    entropy = -jnp.sum(jnp.exp(logp_all) * logp_all)
    return index.astype(jnp.int32), logp_all[index], entropy


def fold(variables: Variables, config: ModelConfig) -> Fold:
    """The decoder's parameter chains multiplied out (:meth:`ARMATA.fold`);
    computed once per call and shared by every instance and decision."""
    return ARMATA(config).apply(variables, method=ARMATA.fold)


def encode(
    variables: Variables,
    config: ModelConfig,
    instance: Instance,
    folded: Fold | None = None,
    *,
    train: bool = False,
    update_stats: bool = False,
    axis_name: str | tuple[str, ...] | None = None,
) -> tuple[Cache, Any]:
    """Encode one instance; returns ``(cache, batch_stats)`` (updated iff ``update_stats``)."""
    model = ARMATA(config, axis_name)
    folded = fold(variables, config) if folded is None else folded
    if update_stats:
        if not train:
            raise ValueError("update_stats=True needs train=True")
        cache, mutated = model.apply(
            variables, instance, folded, True, True, method=ARMATA.encode, mutable=["batch_stats"]
        )
        return cache, mutated["batch_stats"]
    return model.apply(variables, instance, folded, train, method=ARMATA.encode), variables["batch_stats"]


def _mode_context(folded: Fold, cache: Cache, obs: env.Observation, mask, raw, area):
    """Networks II and III's context terms (2,) each, or ``(None, None)``
    (``ModelConfig.mode_context``): from Network I's raw attention output, the
    chosen area's embedding, the unit directions from the area to the agent's
    home and to the centroid of the other free areas, and the fraction of
    areas still free."""
    if folded.context_raw is None:
        return None, None
    centre = jnp.mean(cache.corners[area], axis=0)
    centroid, count = problem.free_centroid(cache.centers, mask & (jnp.arange(mask.shape[0]) != area))
    home = cache.home_xy[obs.agent]
    real = jnp.maximum(cache.area_mask.sum(), 1).astype(centre.dtype)
    extra = jnp.concatenate([
        unit(home - centre), jnp.where(count > 0, unit(centroid - centre), 0.0), (count / real)[None],
    ])
    both = raw @ folded.context_raw + cache.context_node[area] + extra @ folded.context_extra
    return both[:2], both[2:]


def _network_1(variables, config, folded, cache, obs, train, axis_name):
    """``(legal mask, area logits (N,), raw attention output (d,))``."""
    # A finished state has no legal area; score all of them there so that the
    # softmaxes stay finite (the result is discarded).
    safe = jnp.where(jnp.any(obs.mask), obs.mask, True)
    model = ARMATA(config, axis_name)
    query = model.apply(variables, folded, cache, obs, train, method=ARMATA.query)
    dynamics = ARMATA.dynamics(cache, obs)
    tables = cache.area
    if config.step_layers:
        tables, extra = model.apply(variables, folded, cache, obs, dynamics, method=ARMATA.step_tables)
        query = query + extra
    logits, raw = decoder.area_logits(tables, query, safe, config.clip, folded.area, dynamics)
    return safe, logits, raw


def _corner_logits(config, folded, cache, obs, area, context):
    """Network II: (4,) logits of the start corner of ``area``."""
    return decoder.point_logits(
        folded.corner, obs.position[obs.agent], cache.corners[area], config.d_corner, config.clip, context)


def _pattern_logits(config, folded, cache, area, corner, context):
    """Network III: (2,) logits of the pattern, entering ``area`` at ``corner``."""
    return decoder.point_logits(
        folded.pattern, cache.corners[area, corner], cache.exits[area, corner], config.d_pattern,
        config.clip, context)


def step_logits(
    variables: Variables, config: ModelConfig, cache: Cache, obs: env.Observation,
    area: jax.Array, corner: jax.Array, *, folded: Fold | None = None, train: bool = False,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Logits of Networks I (N,), II (4,) for ``area`` and III (2,) for
    ``(area, corner)`` at one decision (those :func:`decide` draws from)."""
    folded = fold(variables, config) if folded is None else folded
    safe, area_logits, raw = _network_1(variables, config, folded, cache, obs, train, None)
    ctx = _mode_context(folded, cache, obs, safe, raw, area)
    return (area_logits, _corner_logits(config, folded, cache, obs, area, ctx[0]),
            _pattern_logits(config, folded, cache, area, corner, ctx[1]))


def decide(
    variables: Variables,
    config: ModelConfig,
    cache: Cache,
    obs: env.Observation,
    noise: StepNoise | None = None,
    action: env.Action | None = None,
    *,
    folded: Fold | None = None,
    temperature: float | jax.Array = 1.0,
    train: bool = False,
    axis_name: str | tuple[str, ...] | None = None,
    mode_regret: jax.Array | None = None,
) -> tuple[env.Action, jax.Array, jax.Array] | tuple[env.Action, jax.Array, jax.Array, jax.Array]:
    """One decision of one instance from its observation: ``(action, logp, entropy)``.

    Mode: ``action`` given: teacher forcing (score it); else ``noise`` given: a
    sample at ``temperature`` (see :class:`StepNoise`); else greedy (argmax of
    area, then corner, then pattern). ``logp`` is the untempered (T = 1)
    log-probability of the action (sum over area, corner, pattern; about -1e9
    for a forced illegal area); ``logp`` and ``entropy`` are 0 on a finished
    state. ``folded``: :func:`fold` of ``variables`` (computed here if None;
    pass it when deciding many times). ``mode_regret`` (8,):
    the regret of each mode (``corner * 2 + pattern``) here; given, a fourth
    value is returned, the expected regret of the untempered mode choice:
    ``sum_c p(c) min_q R(c, q) + sum_q p(q | c*) (R(c*, q) - min_q R(c*, q))``
    with ``c*`` the chosen corner (the second sum is the pattern's share,
    exact in expectation over ``c*`` when ``c*`` is sampled from the policy).
    """
    folded = fold(variables, config) if folded is None else folded
    forced = (None, None, None) if action is None else (action.area, action.corner, action.pattern)
    noise = (None, None, None) if noise is None else (noise.area, noise.corner, noise.pattern)
    safe, area_logits, raw = _network_1(variables, config, folded, cache, obs, train, axis_name)
    area, lp_area, h_area = _choose(area_logits, noise[0], forced[0], temperature)
    ctx = _mode_context(folded, cache, obs, safe, raw, area)
    corner_logits = _corner_logits(config, folded, cache, obs, area, ctx[0])
    corner, lp_corner, h_corner = _choose(corner_logits, noise[1], forced[1], temperature)
    pattern_logits = _pattern_logits(config, folded, cache, area, corner, ctx[1])
    pattern, lp_pattern, h_pattern = _choose(pattern_logits, noise[2], forced[2], temperature)
    logp = jnp.where(obs.done, 0.0, lp_area + lp_corner + lp_pattern)
    entropy = jnp.where(obs.done, 0.0, h_area + h_corner + h_pattern)
    if mode_regret is None:
        return env.Action(area, corner, pattern), logp, entropy
    regret = mode_regret.reshape(problem.NUM_CORNERS, problem.NUM_PATTERNS)
    per_corner = jnp.min(regret, axis=1)
    expected = (jnp.sum(jax.nn.softmax(corner_logits) * per_corner)
                + jnp.sum(jax.nn.softmax(pattern_logits) * (regret[corner] - per_corner[corner])))
    return env.Action(area, corner, pattern), logp, entropy, jnp.where(obs.done, 0.0, expected)


def decode_step(
    variables: Variables,
    config: ModelConfig,
    cache: Cache,
    state: env.State,
    noise: StepNoise | None = None,
    action: env.Action | None = None,
    **options: Any,
) -> tuple[env.State, env.Action, jax.Array, jax.Array]:
    """:func:`decide` on ``env.observation(state)``, then ``env.step``:
    ``(next_state, action, logp, entropy)``; ``env.step`` leaves a finished
    state unchanged. ``options``: :func:`decide`'s keywords (``folded``,
    ``temperature``, ``train``, ``axis_name``)."""
    chosen, logp, entropy = decide(variables, config, cache, env.observation(state), noise, action, **options)
    return env.step(state, chosen), chosen, logp, entropy


def decode(
    variables: Variables,
    config: ModelConfig,
    cache: Cache,
    instance: Instance,
    key: jax.Array,
    actions: env.Action | None = None,
    *,
    folded: Fold | None = None,
    greedy: bool = False,
    temperature: float | jax.Array = 1.0,
    train: bool = False,
    axis_name: str | tuple[str, ...] | None = None,
    remat: bool = False,
    noise: StepNoise | None = None,
) -> tuple[env.State, jax.Array, jax.Array]:
    """All decisions of one encoded instance as one ``lax.scan``.

    ``actions``: (N,) arrays to teacher-force (rows ``t >= n`` are ignored);
    else greedy, else sampled with ``noise`` (leading axis: step), by default
    drawn from ``key`` (:func:`episode_noise`).
    Returns ``(final_state, step_logp (N,), step_entropy (N,))``.
    """
    folded = fold(variables, config) if folded is None else folded

    # The instance is loop-invariant: it stays out of the scan's carry.
    def body(carry, xs):
        noise, act = xs
        state, _, logp, entropy = decode_step(
            variables, config, cache, carry.replace(instance=instance), noise, act, folded=folded,
            temperature=temperature, train=train, axis_name=axis_name,
        )
        return state.replace(instance=None), (logp, entropy)

    if remat:  # trade compute for memory when differentiating long episodes
        body = jax.checkpoint(body)
    sampling = actions is None and not greedy
    if sampling and noise is None:
        noise = episode_noise(key, env.num_steps(instance))
    init = env.reset(instance).replace(instance=None)
    final, (logp, entropy) = jax.lax.scan(body, init, (noise, actions), length=env.num_steps(instance))
    return final.replace(instance=instance), logp, entropy


# Eval-mode encoding runs in chunks of this many instances: the encoder's
# (chunk, N, k, d) edge tensors then stay in the CPU's cache, which is faster
# than one vmap over the whole batch (docs/measurements.md).
ENCODE_CHUNK = 16


def encode_batch(
    variables: Variables, config: ModelConfig, instances: Instance, *, train: bool = False,
    update_stats: bool = False, folded: Fold | None = None,
) -> tuple[Cache, Any]:
    """Batched :func:`encode`: ``(cache with leading B, batch_stats)``.

    Training mode normalises over the whole batch, so it is one vmap; eval mode
    encodes each instance on its own, in chunks of :data:`ENCODE_CHUNK` (the
    batch padded by repeating its first row), which gives the same cache.
    """
    folded = fold(variables, config) if folded is None else folded
    fn = lambda inst: encode(
        variables, config, inst, folded, train=train, update_stats=update_stats,
        axis_name=BATCH_AXIS if train else None,
    )
    batched = jax.vmap(fn, axis_name=BATCH_AXIS, out_axes=(0, None))
    size = instances.half_sizes.shape[0]
    if train or size <= ENCODE_CHUNK:
        return batched(instances)
    cache = jax.lax.map(lambda inst: batched(inst)[0], in_chunks(instances, ENCODE_CHUNK))
    cache = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:])[:size], cache)
    return cache, variables["batch_stats"]


def in_chunks(tree: Any, chunk: int) -> Any:
    """The rows of a batched pytree as ``(chunks, chunk, ...)``, the last chunk
    filled up with copies of row 0."""
    size = jax.tree_util.tree_leaves(tree)[0].shape[0]
    chunks = -(-size // chunk)
    pad = chunks * chunk - size
    return jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)]).reshape((chunks, chunk) + x.shape[1:]),
        tree,
    )


def repeat(tree: Any, k: int) -> Any:
    """Each row of a batched pytree ``k`` times in a row (samples of one
    instance stay adjacent)."""
    return tree if k == 1 else jax.tree_util.tree_map(lambda x: jnp.repeat(x, k, axis=0), tree)


def decode_batch(
    variables: Variables,
    config: ModelConfig,
    cache: Cache,
    instances: Instance,
    key: jax.Array,
    actions: Solution | None = None,
    *,
    greedy: bool = False,
    temperature: float | jax.Array = 1.0,
    train: bool = False,
    remat: bool = False,
    batch_stats: Any = None,
    row_keys: jax.Array | None = None,
    folded: Fold | None = None,
    samples: int = 1,
    row_noise: StepNoise | None = None,
) -> RolloutResult:
    """Batched :func:`decode` of an encoded batch of B instances, ``samples``
    decodes of each (result rows ``b * samples + s``).

    Row ``r`` samples with ``split(key, B * samples)[r]``, or with
    ``row_keys[r]`` when given (then ``key`` is unused), or with the noise
    ``row_noise`` (leading ``B * samples``, then step) when given; ``actions``
    has ``B * samples`` rows. The samples of an instance share its cache: each
    decision reads the instance's tables once for all its samples (a matrix
    product, not one matrix-vector product per sample).
    """
    folded = fold(variables, config) if folded is None else folded
    batch = instances.half_sizes.shape[0]
    keys = jax.random.split(key, batch * samples) if row_keys is None else row_keys
    per_row = lambda x: x.reshape((batch, samples) + x.shape[1:])
    keys = per_row(keys)
    acts = None if actions is None else jax.tree_util.tree_map(
        per_row, env.Action(actions.area, actions.corner, actions.pattern))
    noise = None if row_noise is None else jax.tree_util.tree_map(per_row, row_noise)
    axis = (BATCH_AXIS, SAMPLE_AXIS) if train else None

    def one(c, inst, ks, a, z):
        def each(k, aa, zz):
            final, logp, entropy = decode(
                variables, config, c, inst, k, aa, folded=folded, greedy=greedy, temperature=temperature,
                train=train, axis_name=axis, remat=remat, noise=zz,
            )
            return env.solution(final), env.objective_cost(final), logp, entropy

        return jax.vmap(each, axis_name=SAMPLE_AXIS)(ks, a, z)

    out = jax.vmap(one, axis_name=BATCH_AXIS)(cache, instances, keys, acts, noise)
    solution, cost, logp, entropy = jax.tree_util.tree_map(
        lambda x: x.reshape((batch * samples,) + x.shape[2:]), out)
    return RolloutResult(
        solution=solution,
        cost=cost,
        logp=jnp.sum(logp, axis=-1),
        entropy=jnp.sum(entropy, axis=-1),
        step_logp=logp,
        step_entropy=entropy,
        batch_stats=variables["batch_stats"] if batch_stats is None else batch_stats,
    )


def rollout(
    variables: Variables,
    config: ModelConfig,
    instances: Instance,
    key: jax.Array | None = None,
    *,
    actions: Solution | None = None,
    greedy: bool = False,
    temperature: float | jax.Array = 1.0,
    train: bool = False,
    update_stats: bool = False,
    remat: bool = False,
    samples: int = 1,
) -> RolloutResult:
    """Encode a batch (leading axis B) and decode it to the end.

    ``greedy``: argmax decisions; else sampling at ``temperature`` from ``key``
    (None: ``PRNGKey(0)``); ``actions``: teacher forcing. ``samples``: decode
    each instance that many times in a row (rows ``b * samples + s``; sample
    ``s`` of instance ``b`` uses ``split(key, B * samples)[b * samples + s]``)
    from ONE encoding of it: the same as repeating the instances, without the
    repeated encoder work (training-mode batch statistics are those of the
    repeated batch too). ``actions`` then has ``B * samples`` rows. ``train``:
    batch norm with batch statistics; ``update_stats``: also update the running
    averages, from the initial encoding only (areas and start positions), see
    :class:`RolloutResult`. Pure; jit it (config and flags static).
    """
    key = jax.random.PRNGKey(0) if key is None else key
    folded = fold(variables, config)
    cache, stats = encode_batch(
        variables, config, instances, train=train, update_stats=update_stats, folded=folded
    )
    return decode_batch(
        variables, config, cache, instances, key, actions, greedy=greedy,
        temperature=temperature, train=train, remat=remat, batch_stats=stats, folded=folded,
        samples=samples,
    )


def greedy(variables: Variables, config: ModelConfig, instances: Instance) -> RolloutResult:
    """Greedy decoding (eval mode) of a batch."""
    return rollout(variables, config, instances, greedy=True)


def sample(
    variables: Variables, config: ModelConfig, instances: Instance, key: jax.Array,
    temperature: float | jax.Array = 1.0, samples: int = 1,
) -> RolloutResult:
    """``samples`` sampled solutions per instance (eval mode; rows as in :func:`rollout`)."""
    return rollout(variables, config, instances, key, temperature=temperature, samples=samples)


def score(
    variables: Variables, config: ModelConfig, instances: Instance, solutions: Solution, *,
    train: bool = False, remat: bool = False, samples: int = 1,
    mode_regret: jax.Array | None = None, agreement: bool = False,
) -> RolloutResult:
    """Teacher-forced re-scoring of given ``solutions``, all decisions at once.

    Returns what a teacher-forced :func:`rollout` returns (same log-probs,
    entropies, costs; batch norm as there, running averages not updated), but
    without the sequential scan: the observations before every decision come
    from ``env.trajectory``, and the decisions are scored in parallel, so the
    attention over the areas is a matrix product over all steps and the
    gradient needs no backward pass through a loop. ``samples``: ``solutions``
    has ``B * samples`` rows, ``samples`` per instance in a row (one encoding
    per instance). ``remat``: recompute the per-decision activations in the
    backward pass instead of storing them. ``mode_regret``
    (B * samples, N, 8): each decision's regret of every mode; the result's
    ``step_regret`` then holds the expected regret of each decision.
    ``agreement``: also decide greedily in every state (a second pass of the
    decision network, no gradient), for the result's ``step_agree``.
    """
    folded = fold(variables, config)
    cache, stats = encode_batch(variables, config, instances, train=train, folded=folded)
    batch = instances.half_sizes.shape[0]
    acts = jax.tree_util.tree_map(
        lambda x: x.reshape((batch, samples) + x.shape[1:]),
        env.Action(solutions.area, solutions.corner, solutions.pattern))
    axis = (BATCH_AXIS, SAMPLE_AXIS) if train else None

    regret = None if mode_regret is None else mode_regret.reshape((batch, samples) + mode_regret.shape[1:])

    def one(c, inst, a, r):
        def each(aa, rr):
            obs = env.trajectory(inst, aa)
            step = lambda o, act, reg: decide(
                variables, config, c, o, None, act, folded=folded, train=train, axis_name=axis,
                mode_regret=reg)
            if remat:
                step = jax.checkpoint(step)
            out = jax.vmap(step)(obs, aa, rr)[1:]
            if agreement:
                greedy = jax.vmap(lambda o: decide(
                    variables, config, c, o, folded=folded, train=train, axis_name=axis)[0])(obs)
                greedy = jax.lax.stop_gradient(greedy)
                out = (*out, (greedy.area == aa.area) & (greedy.corner == aa.corner)
                       & (greedy.pattern == aa.pattern))
            return out

        return jax.vmap(each, axis_name=SAMPLE_AXIS)(a, r)

    per_step = jax.tree_util.tree_map(
        lambda x: x.reshape((batch * samples,) + x.shape[2:]),
        jax.vmap(one, axis_name=BATCH_AXIS)(cache, instances, acts, regret))
    logp, entropy = per_step[:2]
    instances = repeat(instances, samples)
    real = jnp.arange(solutions.area.shape[-1])[None] < instances.num_areas[:, None]
    sol = jax.vmap(env.as_solution)(
        instances, env.Action(solutions.area, solutions.corner, solutions.pattern), real)
    return RolloutResult(
        solution=sol,
        cost=evaluate_batch(instances, sol),
        logp=jnp.sum(logp, axis=-1),
        entropy=jnp.sum(entropy, axis=-1),
        step_logp=logp,
        step_entropy=entropy,
        batch_stats=stats,
        step_regret=per_step[2] if mode_regret is not None else None,
        step_agree=(per_step[-1] & real) if agreement else None,
    )


def evaluate_batch(instances: Instance, solutions: Solution) -> jax.Array:
    """(B,) total cost of each solution by ``problem.evaluate``."""
    return jax.vmap(lambda i, s: problem.evaluate(i, s)[0])(instances, solutions)


def ranking_batch(instances: Instance, solutions: Solution) -> jax.Array:
    """(B, ...) ``problem.ranking`` of each solution: its cost under ``"sum"``,
    ``[makespan, cost]`` under ``"makespan"``."""
    return jax.vmap(lambda i, s: problem.ranking(i, *problem.evaluate(i, s)))(instances, solutions)
