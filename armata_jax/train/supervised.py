"""Supervised training on a label store (``train.algorithm: supervised``).

The policy minimises the teacher-forced cross-entropy of the labels'
decisions (area, corner and pattern, each given the label's earlier ones),
averaged over the batch's real decisions, with batch norm (``model.norm:
batch``) in eval mode: its running averages normalise, and are not updated,
so a label is scored as the policy that decodes would score it.

Host side, :class:`LabelFeed` reads the store's shards
(:mod:`armata_jax.train.labels`) when an epoch starts, so shards written by a
labelling run still going, or rewritten by an expert round, join the next
epoch. Each round of an epoch takes one
batch per size bucket (``data.size_buckets``), each batch ``train.batch_size``
labels of one shard of that bucket (the shard uniform among the bucket's, its
rows drawn without replacement), padded to the bucket's shapes. The choice
depends only on ``seed``, the epoch and the shards on disk, so a resumed run
sees the batches the uninterrupted one saw.

Device side, :func:`supervised_step`: every label is trained on under
``supervised.views`` random views, each a random symmetry of the unit square
and a random renumbering of the agents (the label re-expressed in the new
round-robin order, at the same cost): 8 m! views of a label with m agents.
``supervised.loss: differs`` keeps only the decisions where the label is not
the policy's greedy choice in that state (a second, gradient-free pass of
the decision network finds them; metric ``agree``: the share that is), so
that near-ties the policy already gets right are not sharpened.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from armata_jax import decoding
from armata_jax.problem import Instance, Solution
from armata_jax.train import algorithms, data as data_lib, labels as labels_lib
from armata_jax.train.algorithms import TrainState
from armata_jax.train.schema import Config


def _bucket_of(buckets: list, m: int, n: int) -> int | None:
    for b, bucket in enumerate(buckets):
        if np.any((bucket.sizes[:, 0] == m) & (bucket.sizes[:, 1] == n)):
            return b
    return None


class LabelFeed:
    """The batches of each epoch, read from ``config.labels.dir``."""

    def __init__(self, config: Config, store: str | Path | None = None):
        self.config = config
        self.store = Path(config.labels.dir if store is None else store)
        self.buckets = data_lib.size_buckets(config.data) if config.data.size_buckets > 1 else [None]
        self._shards: dict[int, tuple[Instance, Solution]] = {}
        self._stamps: dict[int, tuple[int, int]] = {}

    def _shapes(self, b: int) -> tuple[int, int]:
        bucket, d = self.buckets[b], self.config.data
        return (d.max_agents, d.max_areas) if bucket is None else (bucket.max_agents, bucket.max_areas)

    def _refresh(self) -> list[list[int]]:
        """Read new and rewritten shards; the indices of each bucket's shards, sorted."""
        for path in labels_lib.load_store(self.store):
            index = labels_lib.shard_index(path)
            # A shard is replaced by a rename, so a rewritten one has a new stamp.
            info = path.stat()
            stamp = (info.st_mtime_ns, info.st_ino)
            if self._stamps.get(index) != stamp:
                instances, solution, _, _ = labels_lib.read_shard(path)
                self._shards[index] = (instances, solution)
                self._stamps[index] = stamp
        per_bucket: list[list[int]] = [[] for _ in self.buckets]
        batch = self.config.train.batch_size
        for index in sorted(self._shards):
            instances, _ = self._shards[index]
            count, m = instances.agents.shape[:2]
            n = instances.centers.shape[1]
            b = 0 if self.buckets == [None] else _bucket_of(self.buckets, m, n)
            if b is None or count < batch:
                raise labels_lib.StoreError(
                    f"shard {index} of {self.store} ({count} maps of ({m}, {n})) does not fit this "
                    f"config's data section or holds fewer than train.batch_size={batch} maps")
            per_bucket[b].append(index)
        empty = [b for b, shards in enumerate(per_bucket) if not shards]
        if empty:
            raise labels_lib.StoreError(
                f"{self.store} holds no shard of size bucket {empty[0]} (sizes "
                f"{self.buckets[empty[0]].sizes.tolist()}): make more labels")
        return per_bucket

    def epoch(self, seed: int, epoch: int) -> tuple[tuple[Instance, Solution], ...]:
        """Per bucket, ``(maps, labels)`` of leading shape ``(rounds, batch)``."""
        per_bucket = self._refresh()
        t = self.config.train
        rounds = t.instances_per_epoch // t.batch_size // len(self.buckets)
        rng = np.random.default_rng([seed, epoch])
        feed = []
        for b, shards in enumerate(per_bucket):
            m_pad, n_pad = self._shapes(b)
            rows_i, rows_s = [], []
            for _ in range(rounds):
                instances, solution = self._shards[shards[rng.integers(len(shards))]]
                rows = rng.choice(instances.agents.shape[0], t.batch_size, replace=False)
                pick = lambda x: x[rows]
                rows_i.append(labels_lib.pad_maps(jax.tree_util.tree_map(pick, instances), n_pad, m_pad))
                rows_s.append(_pad_solution(jax.tree_util.tree_map(pick, solution), n_pad))
            stack = lambda *xs: jnp.stack(xs)
            feed.append((jax.tree_util.tree_map(stack, *rows_i), jax.tree_util.tree_map(stack, *rows_s)))
        return tuple(feed)


def _pad_solution(solution: Solution, num_areas: int) -> Solution:
    # Rows of decisions past n hold -1, as a padded decode leaves them.
    return jax.tree_util.tree_map(
        lambda x: jnp.pad(x, ((0, 0), (0, num_areas - x.shape[1])), constant_values=-1), solution)


def expert_round(config: Config, variables, epoch: int, log=print) -> dict:
    """The label round of expert iteration before ``epoch`` (see
    ``schema.ExpertSection``): round ``r = epoch // expert.every`` solves shards
    ``r * S .. r * S + S - 1`` (modulo ``labels.shards``, so fresh maps first)
    with the current policy. Returns the round's metrics."""
    e, store = config.expert, labels_lib.open_store(config, config.labels.dir)
    first = (epoch // e.every) * e.shards
    teacher = labels_lib.Teacher(e.teacher, model=(variables, config.model))
    note = f"{e.teacher} (policy before epoch {epoch + 1})"
    improved = count = 0
    for j in range(e.shards):
        index = (first + j) % config.labels.shards
        record = labels_lib.solve_shard(config, store, index, teacher, note)
        improved += record.get("improved", record["count"])
        count += record["count"]
    labels_lib.rebuild_manifest(store)
    log(f"expert round before epoch {epoch + 1}: {improved} of {count} labels new or cheaper")
    return {"expert_improved": improved / max(count, 1)}


def supervised_loss(step_logp: jax.Array, instances: Instance, weight: jax.Array | None = None) -> jax.Array:
    """Sum over the batch's decisions of ``-weight * log p`` (area, corner and
    pattern; ``weight`` (B, N), default 1) over the number of real decisions."""
    decisions = jnp.maximum(jnp.sum(instances.num_areas), 1)
    weighted = step_logp if weight is None else weight * step_logp
    return -jnp.sum(weighted) / decisions


def supervised_step(
    config: Config,
    model,
    optimizer: optax.GradientTransformation,
    ts: TrainState,
    batch: tuple[Instance, Solution],
    key: jax.Array,
) -> tuple[TrainState, dict, jax.Array]:
    """One update on a batch of labels: ``(state, metrics, finite)``."""
    instances, labels = batch
    views, view_labels = algorithms.augment_labels(
        key, instances, labels, config.supervised.views - 1, identity_first=False)

    differs = config.supervised.loss == "differs"

    def loss_fn(params):
        variables = {"params": params, "batch_stats": ts.batch_stats}
        scored = decoding.score(variables, model, views, view_labels, train=False, remat=config.train.remat,
                                agreement=differs)
        weight = (~scored.step_agree).astype(jnp.float32) if differs else None
        return supervised_loss(scored.step_logp, views, weight), scored

    (loss, scored), grads = jax.value_and_grad(loss_fn, has_aux=True)(ts.params)
    updates, opt_state = optimizer.update(grads, ts.opt_state, ts.params)
    new = ts.replace(params=optax.apply_updates(ts.params, updates), opt_state=opt_state)
    metrics = {
        "loss": loss,
        "label_cost": jnp.mean(scored.cost),
        "entropy": jnp.sum(scored.entropy) / jnp.maximum(jnp.sum(views.num_areas), 1),
        "grad_norm": optax.global_norm(grads),
    }
    if differs:  # the share of real decisions the policy already takes as the label does
        real = jnp.arange(scored.step_agree.shape[-1])[None] < views.num_areas[:, None]
        metrics["agree"] = jnp.sum(scored.step_agree) / jnp.maximum(jnp.sum(real), 1)
    return new, metrics, algorithms.all_finite((loss, grads))
