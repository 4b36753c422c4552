"""The training run: one jitted XLA program per epoch, Python between epochs.

``make_train_epoch`` builds ``train_epoch(state) -> (state, metrics, finite)``:
instance generation, rollouts, baseline, loss and optax update for all of an
epoch's batches inside one ``lax.scan``. Between epochs Python evaluates on the
validation set, updates the rollout baseline, logs and checkpoints.

Data parallel: the batch axis of every generated batch is sharded over a 1-D
device mesh (axis ``"data"``) and the train state is replicated; XLA inserts the
all-reduces (gradients, batch-norm statistics). One CPU, one GPU or many devices
run the same code.

Several processes (one per host, ``train.py --coordinator ... --num-processes N
--process-id I``, after ``jax.distributed.initialize``): the mesh spans every
process's devices, each device draws only its own maps of each batch (map ``b``
from the batch's ``b``-th key, so the batch is the one a single process would
draw), and the gradient is averaged over all of them in the same program.
Validation, logs, metrics, the progress bar and ``best_model/`` come from
process 0; checkpoints are written by all processes together (orbax).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from armata_jax import decoding, inference
from armata_jax.nn.model import init_params
from armata_jax.problem import Instance
from armata_jax.train import algorithms, config as config_lib, data, supervised
from armata_jax.train.algorithms import BaselineState, TrainState
from armata_jax.train.schema import Config


class TrainingDiverged(RuntimeError):
    """A non-finite loss or gradient: the run stops, checkpoints stay as they were."""


def make_mesh(devices=None) -> Mesh:
    """A 1-D mesh over all (or the given) devices, axis ``"data"``."""
    devices = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devices), ("data",))


# Jitted: run eagerly, every call compiles the generator's loops again (seconds).
_example_batch = jax.jit(data.sample_batch, static_argnums=(1, 2))


def init_train_state(config: Config, optimizer) -> TrainState:
    """Fresh parameters (or ``train.init_from``'s), optimiser and baseline from ``config.seed``."""
    key = jax.random.PRNGKey(config.seed)
    k_init, k_run = jax.random.split(key)
    example, _ = _example_batch(k_init, config.data, 2)
    variables = init_params(k_init, config.model, jax.tree_util.tree_map(lambda x: x[0], example))
    if config.train.init_from:
        variables = merge_saved_variables(variables, config.train.init_from)
    return TrainState(
        params=variables["params"],
        batch_stats=variables["batch_stats"],
        opt_state=optimizer.init(variables["params"]),
        baseline=BaselineState(
            variables=variables, ema=jnp.zeros((), jnp.float32), ema_ready=jnp.zeros((), bool)
        ),
        key=k_run,
        epoch=jnp.zeros((), jnp.int32),
        best_val=jnp.asarray(jnp.inf, jnp.float32),
    )


def merge_saved_variables(fresh, path: str):
    """``fresh`` with every variable of the saved model at ``path`` put in its place.

    The saved variables must all exist in ``fresh`` with the same shapes (a
    ``ConfigError`` names the first that does not); variables only ``fresh`` has
    (say, those added by ``model.mode_context``) keep their initial values.
    """
    saved, _ = inference.load_model(path)
    flat_fresh = dict(jax.tree_util.tree_flatten_with_path(fresh)[0])
    flat_saved = dict(jax.tree_util.tree_flatten_with_path(saved)[0])
    for where, value in flat_saved.items():
        if where not in flat_fresh or flat_fresh[where].shape != value.shape:
            name = jax.tree_util.keystr(where)
            got = "is missing" if where not in flat_fresh else f"has shape {flat_fresh[where].shape}"
            raise config_lib.ConfigError(
                f"train.init_from={path!r}: its variable {name} of shape {value.shape} "
                f"{got} in this config's model"
            )
    merged = [flat_saved.get(where, leaf) for where, leaf in flat_fresh.items()]
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(fresh), merged)


def make_train_epoch(
    config: Config, mesh: Mesh, progress: Callable[[int], None] | None = None
) -> Callable[[TrainState], tuple[TrainState, dict, jax.Array]]:
    """The jitted epoch program ``state -> (state, mean metrics, finite)``
    (``(state, feeds) -> ...`` for ``supervised``, ``feeds`` an epoch of
    ``supervised.LabelFeed``).

    A non-finite loss or gradient freezes the state from that batch on (no update
    is applied) and makes ``finite`` False.
    """
    optimizer = algorithms.make_optimizer(config)
    step = {"ppo": algorithms.ppo_step, "reinforce": algorithms.reinforce_step,
            "self_improve": algorithms.self_improve_step,
            "supervised": supervised.supervised_step}[config.train.algorithm]
    fed = config.train.algorithm == "supervised"
    num_batches = config.train.instances_per_epoch // config.train.batch_size
    buckets = data.size_buckets(config.data) if config.data.size_buckets > 1 else [None]
    num_rounds = num_batches // len(buckets)
    every = max(1, num_rounds // config.train.progress_updates) if config.train.progress_updates else 0
    batch_sharding = NamedSharding(mesh, PartitionSpec("data"))

    def one_batch(ts, finite, key, bucket, feed):
        k_data, k_step = jax.random.split(key)
        if fed:  # (maps, labels) read from the label store
            batch, generated = jax.lax.with_sharding_constraint(feed, batch_sharding), jnp.ones((1,), bool)
        else:
            batch, generated = data.sample_batch(k_data, config.data, config.train.batch_size, bucket, mesh)
        new, metrics, ok = step(config, config.model, optimizer, ts, batch, k_step)
        ok = ok & finite
        ts = jax.tree_util.tree_map(lambda n, o: jnp.where(ok, n, o), new, ts)
        return ts, ok, metrics, ~generated

    def round_step(carry, xs):
        # One batch per size bucket; each bucket's batch has its own padded shapes.
        ts, finite = carry
        index, key, feeds = xs
        keys = [key] if len(buckets) == 1 else list(jax.random.split(key, len(buckets)))
        per_bucket, failed = [], []
        for b, (bucket, k) in enumerate(zip(buckets, keys)):
            ts, finite, metrics, share_failed = one_batch(ts, finite, k, bucket, None if feeds is None else feeds[b])
            per_bucket.append(metrics)
            failed.append(share_failed)
        metrics = {k: jnp.mean(jnp.stack([m[k] for m in per_bucket])) for k in per_bucket[0]}
        # Per device share, reduced after the scan: an all-reduce here would be
        # independent of the step's decision loop, which holds collectives
        # itself, and XLA:CPU could start the two in different orders on
        # different devices.
        metrics["generation_failed"] = jnp.stack(failed)
        if progress is not None and every:
            jax.lax.cond(
                (index + 1) % every == 0,
                lambda: jax.debug.callback(progress, (index + 1) * len(buckets)),
                lambda: None,
            )
        return (ts, finite), metrics

    def train_epoch(ts: TrainState, feeds=None):
        keys = jax.random.split(jax.random.fold_in(ts.key, ts.epoch), num_rounds)
        (ts, finite), metrics = jax.lax.scan(
            round_step, (ts, jnp.ones((), bool)), (jnp.arange(num_rounds), keys, feeds)
        )
        failed = metrics.pop("generation_failed")  # (rounds, buckets, shares)
        means = {k: jnp.mean(v) for k, v in metrics.items()}
        means["generation_failed"] = jnp.sum(jnp.any(failed, axis=-1)).astype(jnp.float32)
        return ts.replace(epoch=ts.epoch + 1), means, finite

    replicated = NamedSharding(mesh, PartitionSpec())
    return jax.jit(train_epoch, out_shardings=(replicated, replicated, replicated))


@jax.jit(static_argnames="model")
def _greedy_costs(variables, model, instances: Instance) -> jax.Array:
    return decoding.greedy(variables, model, instances).cost


def one_sided_paired_p(diff: np.ndarray) -> float:
    """p-value of a paired t-test that ``mean(diff) < 0``."""
    n = diff.size
    std = float(np.std(diff, ddof=1))
    if std == 0.0:
        return 0.0 if float(np.mean(diff)) < 0 else 1.0
    t = float(np.mean(diff)) / (std / math.sqrt(n))
    df = n - 1
    tail = 0.5 * float(jax.scipy.special.betainc(df / 2.0, 0.5, df / (df + t * t)))
    return tail if t < 0 else 1.0 - tail


def maybe_update_rollout_baseline(config: Config, ts: TrainState) -> tuple[TrainState, dict]:
    """Replace the frozen baseline policy when the current one is significantly
    better on a fresh held-out batch (one-sided paired t-test, Kool et al.)."""
    if algorithms.baseline_kind(config) != "rollout":
        return ts, {}
    ev = config.eval
    key = jax.random.fold_in(jax.random.fold_in(_local(ts.key), 1_000_003), _local(ts.epoch))
    count = config.reinforce.baseline_eval_size
    held_out = data.generator.generate_batch(key, ev.val_agents, ev.val_areas, count, config.data.swath)
    held_out = held_out.replace(
        return_to_start=data.return_to_start_flags(config.data.return_to_start, count), objective=config.data.objective)
    # Every process decides alike, from its own copy of the state.
    policy = np.asarray(_greedy_costs(_local(ts.variables), config.model, held_out), np.float64)
    frozen = np.asarray(_greedy_costs(_local(ts.baseline.variables), config.model, held_out), np.float64)
    p = one_sided_paired_p(policy - frozen)
    replaced = bool(policy.mean() < frozen.mean() and p < config.reinforce.significance)
    if replaced:
        ts = ts.replace(baseline=ts.baseline.replace(variables=ts.variables))
    return ts, {"baseline_p": p, "baseline_replaced": float(replaced)}


def _local(tree):
    """This process's own copy of a replicated tree; the tree itself on one process
    (whose programs then run on the mesh as they were compiled)."""
    if jax.process_count() == 1:
        return tree
    return jax.tree_util.tree_map(lambda x: x.addressable_data(0) if isinstance(x, jax.Array) else x, tree)


def _scalar(x) -> np.ndarray:
    """A replicated scalar as a host value, on any number of processes."""
    return np.asarray(x.addressable_data(0) if isinstance(x, jax.Array) else x)


def _replicate(tree, mesh: Mesh):
    """``tree`` replicated over ``mesh``. On several processes a process's own
    arrays go through the host: ``device_put`` of a device's array onto a mesh
    that spans other processes makes an array orbax cannot save."""
    replicated = NamedSharding(mesh, PartitionSpec())
    local = jax.process_count() > 1
    put = lambda x: np.asarray(x) if local and isinstance(x, jax.Array) and x.sharding != replicated else x
    return jax.device_put(jax.tree_util.tree_map(put, tree), replicated)


def validation_cost(config: Config, ts: TrainState, val: Instance) -> float:
    """The mean greedy cost of ``val``: computed by process 0, the same on every process."""
    if jax.process_count() == 1:
        return float(jnp.mean(_greedy_costs(ts.variables, config.model, val)))
    cost = 0.0
    if jax.process_index() == 0:
        cost = float(jnp.mean(_greedy_costs(_local(ts.variables), config.model, val)))
    return float(multihost_utils.broadcast_one_to_all(np.float32(cost)))


class Progress:
    """The batches of one epoch as a tqdm bar with its ETA (host side; quiet off a terminal)."""

    def __init__(self, num_batches: int, stream=sys.stderr):
        """``stream`` None: silent (a process other than the first)."""
        self.num_batches, self.stream = num_batches, stream
        self.bar = None

    def begin(self, epoch: int, epochs: int) -> None:
        from tqdm.auto import tqdm

        self.close()
        if self.stream is not None:
            self.bar = tqdm(total=self.num_batches, desc=f"epoch {epoch + 1}/{epochs}", unit="batch",
                            file=self.stream, disable=None, leave=False, dynamic_ncols=True)

    def __call__(self, done) -> None:
        if self.bar is not None:
            self.bar.update(int(done) - self.bar.n)
            if self.bar.n >= self.num_batches:
                self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


class MetricsLog:
    """Per-epoch metrics as JSON lines (``metrics.jsonl``) and TensorBoard events (``tb/``)."""

    def __init__(self, run_dir: Path):
        self.path = run_dir / "metrics.jsonl"
        try:
            from tensorboardX import SummaryWriter
        except ImportError:  # pragma: no cover - tensorboardX is a dependency
            self.tb = None
        else:
            self.tb = SummaryWriter(str(run_dir / "tb"))

    def write(self, record: dict) -> None:
        with open(self.path, "a") as f:
            f.write(json.dumps(record) + "\n")
        if self.tb is not None:
            for k, v in record.items():
                if k != "epoch" and isinstance(v, (int, float)):
                    self.tb.add_scalar(k, v, record["epoch"])
            self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def _checkpoint_manager(run_dir: Path, config: Config) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=config.checkpoint.keep_last, create=True)
    return ocp.CheckpointManager(run_dir.absolute() / "checkpoints", options=options)


def _abstract(ts: TrainState):
    return jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, ts)


def _resumable(config: Config) -> Config:
    """What must match to resume: everything but the epoch count (unless the
    learning rate is scheduled over it), the progress display and the init."""
    epochs = config.train.epochs if config.optim.schedule != "constant" else 0
    return dataclasses.replace(config, train=dataclasses.replace(
        config.train, epochs=epochs, progress_updates=0, init_from=""))


def train(
    config: Config,
    run_dir: str | os.PathLike,
    *,
    resume: bool = False,
    stop_after_epochs: int | None = None,
    log: Callable[[str], None] = print,
) -> TrainState:
    """Train (or continue training) into ``run_dir``; returns the final state.

    ``run_dir`` gets ``config.yaml`` (the resolved config), ``checkpoints/`` (the
    last ``checkpoint.keep_last`` epochs), ``best_model/`` (the best validation
    greedy cost, loadable by ``armata solve --checkpoint``), ``metrics.jsonl``
    and ``tb/``. ``stop_after_epochs`` ends the run early (as if interrupted).
    """
    run_dir = Path(run_dir)
    mesh = make_mesh()
    primary = jax.process_index() == 0
    if jax.process_count() > 1 and config.train.algorithm == "supervised":
        raise config_lib.ConfigError(
            "train.algorithm=supervised trains on one process (its label feed is read by one host); "
            "start it without --coordinator/--distributed"
        )
    if not primary:
        log = lambda line: None
    if config.train.batch_size % mesh.size:
        raise config_lib.ConfigError(
            f"train.batch_size={config.train.batch_size} must be a multiple of the "
            f"{mesh.size} devices"
        )
    manager = _checkpoint_manager(run_dir, config)
    optimizer = algorithms.make_optimizer(config)
    replicate = lambda tree: _replicate(tree, mesh)
    # On resume the checkpoint replaces the start, so train.init_from is not read.
    start = dataclasses.replace(config, train=dataclasses.replace(config.train, init_from="")) if resume else config
    ts = init_train_state(start, optimizer)
    if start.train.init_from:
        saved_model = inference.load_model_config(start.train.init_from)
        changed = sorted(k for k, v in saved_model.to_dict().items() if getattr(config.model, k) != v)
        log(f"starting from {start.train.init_from}" + (f" (model config differs in {changed})" if changed else ""))
    if resume:
        latest = manager.latest_step()
        if latest is None:
            raise FileNotFoundError(f"--resume: no checkpoint in {run_dir / 'checkpoints'}")
        saved = config_lib.load(run_dir / "config.yaml")
        if _resumable(saved) != _resumable(config):
            raise config_lib.ConfigError(
                f"--resume: the config differs from the run's saved {run_dir / 'config.yaml'} "
                "(only train.progress_updates, train.init_from and, with a constant learning "
                "rate, train.epochs may change)"
            )
        # Restored straight onto the mesh: on several processes each reads its own copy.
        ts = manager.restore(latest, args=ocp.args.StandardRestore(_abstract(replicate(ts))))
        log(f"resumed {run_dir} at epoch {int(_scalar(ts.epoch))}")
    elif manager.latest_step() is not None:
        raise FileExistsError(f"{run_dir} already holds a run; pass --resume or pick a new run dir")
    run_dir.mkdir(parents=True, exist_ok=True)
    if primary:
        config_lib.save(config, run_dir / "config.yaml")

    ts = replicate(ts)
    num_batches = config.train.instances_per_epoch // config.train.batch_size
    progress = Progress(num_batches, sys.stderr if primary else None)
    train_epoch = make_train_epoch(config, mesh, progress)
    feed = supervised.LabelFeed(config) if config.train.algorithm == "supervised" else None
    ev = config.eval
    val = data.validation_set(ev.val_agents, ev.val_areas, ev.val_size, ev.val_seed, config.data.swath,
                              config.data.return_to_start, config.data.objective)
    metrics_log = MetricsLog(run_dir) if primary else None
    last = config.train.epochs if stop_after_epochs is None else min(
        config.train.epochs, int(_scalar(ts.epoch)) + stop_after_epochs)
    try:
        while int(_scalar(ts.epoch)) < last:
            epoch = int(_scalar(ts.epoch))
            progress.begin(epoch, config.train.epochs)
            labelled = {}
            if feed is not None and config.expert.every and epoch % config.expert.every == 0:
                t_label = time.perf_counter()
                labelled = supervised.expert_round(config, ts.variables, epoch, log)
                labelled["label_s"] = time.perf_counter() - t_label
            t0 = time.perf_counter()
            if feed is None:
                new, metrics, finite = train_epoch(ts)
            else:
                new, metrics, finite = train_epoch(ts, feed.epoch(config.seed, epoch))
            finite = bool(_scalar(finite))
            wall = time.perf_counter() - t0
            if not finite:
                raise TrainingDiverged(
                    f"non-finite loss or gradient in epoch {epoch + 1}; the run stopped and "
                    f"its last good checkpoint (epoch {manager.latest_step() or 0}) is intact "
                    f"in {run_dir / 'checkpoints'}"
                )
            ts = new
            metrics = {k: float(_scalar(v)) for k, v in metrics.items()}
            if metrics["generation_failed"] > 0:
                log(f"warning: {int(metrics['generation_failed'])} batches hit the generator's try limit")
            ts, extra = maybe_update_rollout_baseline(config, ts)
            val_cost = validation_cost(config, ts, val)
            record = {"epoch": epoch + 1, **metrics, **extra, **labelled,
                      "val_greedy_cost": val_cost,
                      "samples_per_s": config.train.instances_per_epoch / wall, "wall_s": wall}
            if val_cost < float(_scalar(ts.best_val)):
                ts = ts.replace(best_val=jnp.asarray(val_cost, jnp.float32))
                if primary:  # host values: orbax refuses a device's copy of a global array
                    variables = jax.tree_util.tree_map(np.asarray, _local(ts.variables))
                    inference.save_model(run_dir / "best_model", variables, config.model, overwrite=True)
                record["best"] = True
            # Host-side edits above must not change the program's input shardings.
            ts = replicate(ts)
            if primary:
                metrics_log.write(record)
            # Every process takes part; orbax commits the step only once all have
            # written their part, so a process that dies leaves no half-written one.
            manager.save(epoch + 1, args=ocp.args.StandardSave(ts))
            manager.wait_until_finished()
            log(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in record.items()))
            # A SIGTERM to any process (a preemption, Slurm's scancel) stops them all here.
            if jax.process_count() > 1 and multihost_utils.reached_preemption_sync_point(epoch + 1):
                log(f"stopped after epoch {epoch + 1} on a termination signal; continue with --resume")
                break
    finally:
        progress.close()
        if metrics_log is not None:
            metrics_log.close()
        manager.close()
    return ts


def branch(run_dir: str | os.PathLike, new_dir: str | os.PathLike, overrides: list[str]) -> int:
    """Make ``new_dir`` a run that continues ``run_dir``'s latest checkpoint under
    ``run_dir``'s config with ``overrides`` (``KEY=VALUE``); returns that checkpoint's epoch.

    ``new_dir`` gets the checkpoint, the metrics up to it (so that time and
    validation curves continue), the best model and the changed config;
    ``train(..., resume=True)`` in it goes on. Raises ``SystemExit`` when
    ``run_dir`` holds no checkpoint or ``new_dir`` exists.
    """
    import shutil

    run_dir, new_dir = Path(run_dir), Path(new_dir)
    steps = [int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit()]
    if not steps:
        raise SystemExit(f"{run_dir / 'checkpoints'} holds no checkpoint")
    if new_dir.exists():
        raise SystemExit(f"{new_dir} exists; pick a new directory")
    latest = max(steps)
    config = config_lib.load(run_dir / "config.yaml", overrides)
    new_dir.mkdir(parents=True)
    shutil.copytree(run_dir / "checkpoints" / str(latest), new_dir / "checkpoints" / str(latest))
    rows = (run_dir / "metrics.jsonl").read_text().splitlines()
    kept = [r for r in rows if r.strip() and json.loads(r)["epoch"] <= latest]
    (new_dir / "metrics.jsonl").write_text("".join(r + "\n" for r in kept))
    if (run_dir / "best_model").is_dir():
        shutil.copytree(run_dir / "best_model", new_dir / "best_model")
    config_lib.save(config, new_dir / "config.yaml")
    return latest
