"""REINFORCE and PPO updates for one batch, as pure functions.

Both minimise the expected total tour length ``L(pi)``:

- REINFORCE: ``loss = mean((L - b) * log p(pi))``, whose gradient is the policy
  gradient of ``E[L]`` with baseline ``b`` (Williams; Kool et al.).
- PPO: the paper's sign convention, advantage ``A = b - L`` (positive when the
  solution beats the baseline), clipped surrogate
  ``min(r A, clip(r, 1 - eps, 1 + eps) A)`` maximised, ``r = p / p_old`` over a
  whole solution.

- self-improvement: the policy proposes candidates for each map (its greedy
  solution and K samples), the best is optionally improved by local search
  (``armata_jax.refine``), and the policy minimises the cross-entropy of that
  label (areas, corners and patterns), seen under a random symmetry of the unit
  square and a random renumbering of the agents (same plan, same cost);
  ``self_improve.rl_weight`` adds the REINFORCE loss of the samples.
- mode regret (``reinforce.mode_weight`` > 0, added to REINFORCE): at every
  sampled decision, the expected regret of the policy's corner and pattern
  distribution, each mode's regret being the extra tour length of taking it
  there given the agent's actual position and the best modes for the rest of
  its route (``refine.mode_dp.route_mode_regret``, exact). The policy's own
  states, no sampling noise for the modes, and a loss in the units of the cost.

Baselines ``b(s)``: ``rollout`` (greedy decode of a frozen copy of the policy,
replaced between epochs when the policy is significantly better), ``shared``
(POMO: the mean cost of the K solutions sampled for the same instance) and
``ema`` (an exponential moving average of the batch mean cost).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from armata_jax import decoding, problem, refine, symmetries
from armata_jax.refine import mode_dp
from armata_jax.nn.model import ModelConfig
from armata_jax.problem import Instance, Solution
from armata_jax.train.config import Config


@struct.dataclass
class BaselineState:
    """``variables``: the frozen policy of the rollout baseline; ``ema``: the
    moving average (``ema_ready`` once it has seen a batch)."""

    variables: Any
    ema: jax.Array
    ema_ready: jax.Array


@struct.dataclass
class TrainState:
    """Everything a run needs to continue exactly where it stopped."""

    params: Any
    batch_stats: Any
    opt_state: Any
    baseline: BaselineState
    key: jax.Array
    epoch: jax.Array
    best_val: jax.Array

    @property
    def variables(self) -> dict:
        return {"params": self.params, "batch_stats": self.batch_stats}


def learning_rate(config: Config) -> optax.Schedule | float:
    """The configured learning rate: a constant, or a cosine decay over all the
    run's updates to ``final_lr_fraction`` of it."""
    o, t = config.optim, config.train
    if o.schedule == "constant":
        return o.learning_rate
    updates = t.epochs * (t.instances_per_epoch // t.batch_size)
    if t.algorithm == "ppo":
        updates *= config.ppo.update_epochs * config.ppo.num_minibatches
    return optax.cosine_decay_schedule(o.learning_rate, updates, alpha=o.final_lr_fraction)


MODE_NETWORKS = ("network_2", "network_3")


def make_optimizer(config: Config) -> optax.GradientTransformation:
    """Adam after gradient-norm clipping; the mode networks' steps scaled by
    ``optim.mode_lr_scale`` (Adam is scale-free, so that is their learning rate)."""
    parts = [optax.clip_by_global_norm(config.optim.grad_clip_norm), optax.adam(learning_rate(config))]
    if config.optim.mode_lr_scale != 1.0:
        # Only when set: the optimiser state of runs without it keeps its structure.
        mask = lambda params: {name: jax.tree_util.tree_map(lambda _: name in MODE_NETWORKS, sub)
                               for name, sub in params.items()}
        parts.append(optax.masked(optax.scale(config.optim.mode_lr_scale), mask))
    return optax.chain(*parts)


def _num_samples(config: Config) -> int:
    if config.train.algorithm == "self_improve":
        return config.self_improve.num_samples
    section = config.ppo if config.train.algorithm == "ppo" else config.reinforce
    return section.num_samples if section.baseline == "shared" else 1


def baseline_kind(config: Config) -> str:
    """The configured ``b(s)``: ``rollout``, ``shared`` or ``ema`` (``none``: supervised)."""
    if config.train.algorithm == "supervised":
        return "none"
    if config.train.algorithm == "self_improve":
        return "shared"
    return config.ppo.baseline if config.train.algorithm == "ppo" else config.reinforce.baseline


def baseline_value(
    config: Config, model: ModelConfig, ts: TrainState, instances: Instance, cost: jax.Array
) -> jax.Array:
    """``b(s)`` for each of the ``B * K`` sampled solutions (no gradient)."""
    kind = baseline_kind(config)
    if kind == "shared":
        k = _num_samples(config)
        b = jnp.mean(cost.reshape(-1, k), axis=1)
        return jnp.repeat(b, k)
    if kind == "rollout":
        return decoding.greedy(ts.baseline.variables, model, instances).cost
    return jnp.where(ts.baseline.ema_ready, ts.baseline.ema, jnp.mean(cost)) * jnp.ones_like(cost)


def _update_ema(config: Config, ts: TrainState, cost: jax.Array) -> BaselineState:
    if baseline_kind(config) != "ema":
        return ts.baseline
    d = config.reinforce.ema_decay
    mean = jnp.mean(cost)
    ema = jnp.where(ts.baseline.ema_ready, d * ts.baseline.ema + (1 - d) * mean, mean)
    return ts.baseline.replace(ema=ema, ema_ready=jnp.ones((), bool))


def symmetric_views(instances: Instance, count: int) -> Instance:
    """Each map under the first ``count`` symmetries of the unit square, rows ``b * count + t``."""
    views = decoding.repeat(instances, count)
    t = jnp.tile(jnp.arange(count), instances.half_sizes.shape[0])
    return jax.vmap(symmetries.transform_instance)(views, t)


def reinforce_loss(cost: jax.Array, baseline: jax.Array, logp: jax.Array) -> jax.Array:
    """``mean((L - b) * log p)`` with ``L - b`` held constant."""
    return jnp.mean(jax.lax.stop_gradient(cost - baseline) * logp)


def ppo_loss(logp: jax.Array, old_logp: jax.Array, advantage: jax.Array, clip_eps: float):
    """Negative clipped surrogate (minimised) and the ratio ``p / p_old``."""
    ratio = jnp.exp(logp - old_logp)
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    objective = jnp.minimum(ratio * advantage, clipped * advantage)
    return -jnp.mean(objective), ratio


def sampling_views(config: Config, instances: Instance) -> tuple[Instance, int]:
    """What REINFORCE samples from: ``(maps, samples per map)``, the batch itself
    K times, or (``reinforce.symmetries`` S > 1) S views of each map K / S times."""
    k, s = _num_samples(config), config.reinforce.symmetries
    if config.train.algorithm != "reinforce" or s == 1:
        return instances, k
    return symmetric_views(instances, s), k // s


def _apply_gradients(config: Config, optimizer, ts: TrainState, grads, res) -> TrainState:
    """``ts`` after one optimiser step, with the rollout's batch statistics and
    the EMA baseline (when configured) moved on by its costs."""
    updates, opt_state = optimizer.update(grads, ts.opt_state, ts.params)
    return ts.replace(
        params=optax.apply_updates(ts.params, updates),
        batch_stats=res.batch_stats,
        opt_state=opt_state,
        baseline=_update_ema(config, ts, res.cost),
    )


def all_finite(tree) -> jax.Array:
    """Whether every leaf of ``tree`` is finite everywhere."""
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)]))


def reinforce_step(
    config: Config,
    model: ModelConfig,
    optimizer: optax.GradientTransformation,
    ts: TrainState,
    instances: Instance,
    key: jax.Array,
) -> tuple[TrainState, dict, jax.Array]:
    """One REINFORCE update on a batch: ``(state, metrics, finite)``.

    With ``reinforce.symmetries`` S > 1 (Sym-NCO), each map's K samples are
    drawn K / S from each of S symmetric views of it, and the shared baseline
    is their mean (the cost of a solution does not depend on the view).

    The solutions are sampled without a gradient (the fast sequential decode),
    then their log-probabilities are recomputed with one in parallel over all
    decisions (``decoding.score``): the same gradient as differentiating the
    sampling scan, without a backward pass through it.
    """
    k = _num_samples(config)
    views, per_view = sampling_views(config, instances)
    res = decoding.rollout(ts.variables, model, views, key, train=True, update_stats=True, samples=per_view)
    b = baseline_value(config, model, ts, decoding.repeat(instances, k), res.cost)
    weight = config.reinforce.mode_weight
    regret = None
    if weight:
        route_len = _route_length_bound(config, instances)
        regret = jax.vmap(lambda i, s: mode_dp.mode_regret_one(i, s, route_len))(
            decoding.repeat(views, per_view), res.solution)

    def loss_fn(params):
        scored = decoding.score(
            {"params": params, "batch_stats": ts.batch_stats}, model, views, res.solution,
            train=True, remat=config.train.remat, samples=per_view, mode_regret=regret,
        )
        loss = reinforce_loss(res.cost, b, scored.logp)
        mode_regret = jnp.zeros(())
        if weight:
            mode_regret = jnp.mean(jnp.sum(scored.step_regret, axis=-1))
            loss = loss + weight * mode_regret
        return loss, mode_regret

    (loss, mode_regret), grads = jax.value_and_grad(loss_fn, has_aux=True)(ts.params)
    new = _apply_gradients(config, optimizer, ts, grads, res)
    metrics = {
        "train_cost": jnp.mean(res.cost),
        "baseline_cost": jnp.mean(b),
        "loss": loss,
        "entropy": jnp.mean(res.entropy),
        "grad_norm": optax.global_norm(grads),
    }
    if weight:
        metrics["mode_regret"] = mode_regret
    return new, metrics, all_finite((loss, grads))


def ppo_step(
    config: Config,
    model: ModelConfig,
    optimizer: optax.GradientTransformation,
    ts: TrainState,
    instances: Instance,
    key: jax.Array,
) -> tuple[TrainState, dict, jax.Array]:
    """One PPO iteration on a batch: sample, re-score, several epochs of minibatch updates.

    Minibatches are fixed contiguous slices of the batch (shuffled in order each
    epoch): batch norm in training mode normalises over the minibatch, so the old
    log-probabilities are re-scored on exactly the minibatches the updates use,
    and the ratio is exactly 1 before the first update.
    """
    pc = config.ppo
    k_sample, k_perm = jax.random.split(key)
    k = _num_samples(config)
    batch = decoding.repeat(instances, k)
    res = decoding.rollout(ts.variables, model, instances, k_sample, train=True, update_stats=True, samples=k)
    b = baseline_value(config, model, ts, batch, res.cost)
    advantage = b - res.cost  # the paper's sign: positive when better than b(s)

    num_mb = pc.num_minibatches
    split = lambda x: x.reshape((num_mb, x.shape[0] // num_mb) + x.shape[1:])
    mb_instances = jax.tree_util.tree_map(split, batch)
    mb_actions = jax.tree_util.tree_map(split, res.solution)
    mb_adv = split(advantage)

    def rescore(params, batch_stats, inst, actions):
        variables = {"params": params, "batch_stats": batch_stats}
        return decoding.score(variables, model, inst, actions, train=True, remat=config.train.remat)

    old_logp = jax.lax.map(
        lambda xs: rescore(ts.params, ts.batch_stats, xs[0], xs[1]).logp, (mb_instances, mb_actions)
    )

    def minibatch_update(carry, i):
        params, opt_state, finite = carry
        inst = jax.tree_util.tree_map(lambda x: x[i], mb_instances)
        actions = jax.tree_util.tree_map(lambda x: x[i], mb_actions)

        def loss_fn(p):
            r = rescore(p, ts.batch_stats, inst, actions)
            loss, ratio = ppo_loss(r.logp, old_logp[i], mb_adv[i], pc.clip_eps)
            return loss, (ratio, r.entropy)

        (loss, (ratio, entropy)), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, new_opt = optimizer.update(grads, opt_state, params)
        ok = all_finite((loss, grads))
        params = jax.tree_util.tree_map(
            lambda new, old: jnp.where(ok, new, old), optax.apply_updates(params, updates), params
        )
        opt_state = jax.tree_util.tree_map(lambda new, old: jnp.where(ok, new, old), new_opt, opt_state)
        stats = {"loss": loss, "grad_norm": optax.global_norm(grads), "ratio": jnp.mean(ratio),
                 "entropy": jnp.mean(entropy)}
        return (params, opt_state, finite & ok), stats

    order = jnp.concatenate(
        [jax.random.permutation(k, num_mb) for k in jax.random.split(k_perm, pc.update_epochs)]
    )
    init = (ts.params, ts.opt_state, jnp.ones((), bool))
    (params, opt_state, finite), stats = jax.lax.scan(minibatch_update, init, order)
    new = ts.replace(
        params=params,
        batch_stats=res.batch_stats,
        opt_state=opt_state,
        baseline=_update_ema(config, ts, res.cost),
    )
    metrics = {
        "train_cost": jnp.mean(res.cost),
        "baseline_cost": jnp.mean(b),
        "loss": jnp.mean(stats["loss"]),
        "entropy": jnp.mean(res.entropy),
        "grad_norm": jnp.mean(stats["grad_norm"]),
        "first_ratio": stats["ratio"][0],
    }
    return new, metrics, finite


def augment_labels(
    key: jax.Array, instances: Instance, labels: Solution, extra: int, identity_first: bool = True
) -> tuple[Instance, Solution]:
    """Each (map, label) pair as it is, then ``extra`` more views of it, rows
    ``b * (1 + extra) + c``: each under a random symmetry of the unit square
    and a random renumbering of the agents. Every view's label is a valid
    solution of its map with the label's cost. ``identity_first=False``: the
    first view is random too."""
    batch, copies = instances.half_sizes.shape[0], 1 + extra
    k_sym, k_perm = jax.random.split(key)
    sym = jax.random.randint(k_sym, (batch, copies), 0, symmetries.NUM_SYMMETRIES)
    first = (jnp.arange(copies) == 0) & identity_first
    sym = jnp.where(first[None], 0, sym)
    perm_keys = jax.random.split(k_perm, batch * copies).reshape(batch, copies, -1)

    def view(inst, label, t, k, identity):
        perm = jnp.where(identity, jnp.arange(inst.agents.shape[0]), problem.agent_renumbering(k, inst))
        inst, label = problem.renumber_agents(inst, label, perm)
        return symmetries.transform_instance(inst, t), symmetries.transform_solution(label, t)

    per_map = jax.vmap(view, in_axes=(None, None, 0, 0, 0))
    out = jax.vmap(per_map, in_axes=(0, 0, 0, 0, None))(instances, labels, sym, perm_keys, first)
    return jax.tree_util.tree_map(lambda x: x.reshape((batch * copies,) + x.shape[2:]), out)


def _route_length_bound(config: Config, instances: Instance) -> int:
    """A static ``max ceil(n / m)`` over the training distribution (for ``refine``)."""
    d = config.data
    return min(int(instances.half_sizes.shape[-1]), int(problem.route_length(d.max_areas, d.min_agents)))


def improved_labels(
    config: Config, model: ModelConfig, ts: TrainState, instances: Instance, key: jax.Array
) -> tuple[Solution, jax.Array, "decoding.RolloutResult"]:
    """The label of each map: the best of the policy's candidates (by
    ``env.objective_cost``), refined under the maps' objective.

    Returns ``(labels, the labels' figures (B,): cost, or makespan under
    "makespan", the samples' rollout)``; a label is never worse than the best
    candidate (``refine`` keeps the input where it would be worse).
    """
    si = config.self_improve
    batch, k = instances.half_sizes.shape[0], si.num_samples
    res = decoding.rollout(ts.variables, model, instances, key, train=True, update_stats=True,
                           samples=k, temperature=si.temperature)
    cand = jax.tree_util.tree_map(lambda x: x.reshape((batch, k) + x.shape[1:]), res.solution)
    costs = res.cost.reshape(batch, k)
    if si.include_greedy:
        greedy = decoding.greedy(ts.variables, model, instances)
        cand = jax.tree_util.tree_map(lambda g, c: jnp.concatenate([g[:, None], c], 1), greedy.solution, cand)
        costs = jnp.concatenate([greedy.cost[:, None], costs], 1)
    best = jnp.argmin(costs, axis=1)
    labels = jax.tree_util.tree_map(lambda x: jnp.take_along_axis(
        x, best.reshape((batch, 1) + (1,) * (x.ndim - 2)), 1)[:, 0], cand)
    if si.refine_rounds:
        labels = refine.refine(instances, labels, si.refine_rounds,
                               route_len=_route_length_bound(config, instances))
    ranked = decoding.ranking_batch(instances, labels)
    # The label's figure of the objective: its cost, or under "makespan" its makespan.
    return labels, ranked if instances.objective == "sum" else ranked[..., 0], res


def self_improve_step(
    config: Config,
    model: ModelConfig,
    optimizer: optax.GradientTransformation,
    ts: TrainState,
    instances: Instance,
    key: jax.Array,
) -> tuple[TrainState, dict, jax.Array]:
    """One self-improvement update on a batch: ``(state, metrics, finite)``.

    Loss: the mean over the label views of ``-log p(label)`` (all decisions:
    area, corner and pattern), plus ``rl_weight`` times the REINFORCE loss of
    the samples against their shared baseline.
    """
    si = config.self_improve
    k_cand, k_aug = jax.random.split(key)
    labels, label_cost, res = improved_labels(config, model, ts, instances, k_cand)
    views, view_labels = augment_labels(k_aug, instances, labels, si.augmentations)
    k = si.num_samples
    b = baseline_value(config, model, ts, decoding.repeat(instances, k), res.cost)

    def loss_fn(params):
        variables = {"params": params, "batch_stats": ts.batch_stats}
        scored = decoding.score(variables, model, views, view_labels, train=True, remat=config.train.remat)
        ce = -jnp.mean(scored.logp)
        loss = ce
        if si.rl_weight:
            rl = decoding.score(variables, model, instances, res.solution, train=True,
                                remat=config.train.remat, samples=k)
            loss = loss + si.rl_weight * reinforce_loss(res.cost, b, rl.logp)
        return loss, ce

    (loss, ce), grads = jax.value_and_grad(loss_fn, has_aux=True)(ts.params)
    new = _apply_gradients(config, optimizer, ts, grads, res)
    metrics = {
        "train_cost": jnp.mean(res.cost),
        "baseline_cost": jnp.mean(b),
        "label_cost": jnp.mean(label_cost),
        "loss": loss,
        "cross_entropy": ce,
        "entropy": jnp.mean(res.entropy),
        "grad_norm": optax.global_norm(grads),
    }
    return new, metrics, all_finite((loss, grads))
