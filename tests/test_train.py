import functools
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest
from jax.sharding import NamedSharding, PartitionSpec

from armata_jax import inference, pipeline, symmetries
from armata_jax.train import algorithms, config as config_lib, data, loop

# Compile options for the programs these tests compile (XLA:CPU): without LLVM
# optimisation and fusion emitters a training program compiles about four times
# faster and computes the same up to rounding; at these sizes it runs about as
# fast. (Other backends: their defaults.)
FAST_COMPILE = (
    {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}
    if jax.default_backend() == "cpu" else {}
)

TINY = {
    "seed": 3,
    "model": {"d": 16, "layers": 1, "heads": 2, "d_corner": 16, "d_pattern": 16, "k": 4},
    "data": {"min_agents": 2, "max_agents": 2, "min_areas": 6, "max_areas": 6},
    "train": {"epochs": 3, "instances_per_epoch": 64, "batch_size": 16, "progress_updates": 0},
    "reinforce": {"baseline": "shared", "num_samples": 4},
    "optim": {"learning_rate": 3e-3},
    "eval": {"val_size": 32, "val_agents": 2, "val_areas": 6},
}


def tiny(**overrides):
    raw = config_lib.apply_overrides(TINY, [f"{k}={v}" for k, v in overrides.items()])
    return config_lib.from_dict(raw)


def metric_over_steps(cfg, step_fn, instances, key, steps: int, name: str) -> list[float]:
    """Metric ``name`` after each of ``steps`` jitted updates ``step_fn(cfg,
    model, optimizer, state, batch, key)`` from a fresh state, on one fixed
    batch and key; every update must be finite."""
    optimizer = algorithms.make_optimizer(cfg)
    ts = loop.init_train_state(cfg, optimizer)
    step = jax.jit(lambda ts, i, k: step_fn(cfg, cfg.model, optimizer, ts, i, k), compiler_options=FAST_COMPILE)
    values = []
    for _ in range(steps):
        ts, metrics, finite = step(ts, instances, key)
        assert bool(finite)
        values.append(float(metrics[name]))
    return values


def leaves_equal(a, b):
    return all(
        np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b))
    )


# Each ``loop.train`` call builds, traces and lowers a new jitted epoch program,
# so runs of the same config would do that again: the tests' runs share one
# program per config (the resume tests' runs), and one executable per distinct
# lowered program (the identical StableHLO text, as a persistent compilation
# cache would: a run extended to more epochs), compiled with FAST_COMPILE.
_make_train_epoch = loop.make_train_epoch
_EPOCH_PROGRAMS = {}
_EPOCH_EXECUTABLES = {}


def _shared_make_train_epoch(config, mesh, progress=None):
    if config.train.progress_updates:  # a host callback: not shared
        return _make_train_epoch(config, mesh, progress)
    devices = tuple(d.id for d in mesh.devices.flat)
    if (config, devices) not in _EPOCH_PROGRAMS:
        jitted = _make_train_epoch(config, mesh, progress)

        @functools.cache
        def executable(tree, structs):
            lowered = jitted.lower(*jax.tree_util.tree_unflatten(tree, structs))
            key = (hashlib.sha256(lowered.as_text().encode()).hexdigest(), devices)
            if key not in _EPOCH_EXECUTABLES:
                _EPOCH_EXECUTABLES[key] = lowered.compile(FAST_COMPILE)
            return _EPOCH_EXECUTABLES[key]

        def train_epoch(*args):
            # Keyed by the inputs' types and placements, which the lowering fixes
            # (the state, and for supervised runs an epoch of labels).
            leaves, tree = jax.tree_util.tree_flatten(args)
            return executable(tree, tuple(jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None))
                                          for x in leaves))(*args)

        _EPOCH_PROGRAMS[config, devices] = train_epoch
    return _EPOCH_PROGRAMS[config, devices]


def train(config, run_dir, **kwargs):
    """``loop.train`` without log lines, its epoch programs shared as above."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(loop, "make_train_epoch", _shared_make_train_epoch)
        return loop.train(config, run_dir, log=lambda s: None, **kwargs)


def read_metrics(run):
    return [json.loads(line) for line in (Path(run) / "metrics.jsonl").read_text().splitlines()]


def tiny_validation_set(cfg):
    """The validation set a run of ``cfg`` measures (the same shapes, so the same compiled programs)."""
    ev = cfg.eval
    return loop.data.validation_set(ev.val_agents, ev.val_areas, ev.val_size, ev.val_seed, cfg.data.swath,
                                    cfg.data.return_to_start)


# The shared run draws its maps from two size buckets (n in 6..10), so that
# every run test covers an epoch of batches of different padded sizes.
BUCKETED = {"data.max_areas": 10, "data.size_buckets": 2}


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """One uninterrupted 3-epoch run of ``tiny(**BUCKETED)``, shared by the tests
    that read a finished run (its metrics, best model, saved config, final
    state). Tests that modify a run work on a copy of its directory."""
    cfg = tiny(**BUCKETED)
    run = tmp_path_factory.mktemp("tiny_run") / "full"
    final = train(cfg, run)
    return cfg, run, final


def copy_run(run, to):
    shutil.copytree(run, to)
    return to


def test_short_run_lowers_validation_cost(tiny_run):
    cfg, run, full = tiny_run
    rows = read_metrics(run)
    assert len(rows) == 3 and int(full.epoch) == 3
    init = loop.init_train_state(cfg, algorithms.make_optimizer(cfg))
    ev = cfg.eval
    val = loop.data.validation_set(ev.val_agents, ev.val_areas, ev.val_size, ev.val_seed, 0.01)
    # Placed as the run places its state: the validation program the run compiled.
    init = jax.device_put(init, NamedSharding(loop.make_mesh(), PartitionSpec()))
    before = float(jnp.mean(loop._greedy_costs(init.variables, cfg.model, val)))
    assert rows[-1]["val_greedy_cost"] < before - 0.05
    for key in ("train_cost", "baseline_cost", "loss", "entropy", "grad_norm", "samples_per_s", "wall_s"):
        assert np.isfinite(rows[-1][key])
    # The best model loads for inference.
    params, model_cfg = inference.load_model(run / "best_model")
    assert model_cfg == cfg.model
    assert config_lib.load(run / "config.yaml") == cfg


def test_resume_matches_the_uninterrupted_run(tiny_run, tmp_path):
    cfg, run, full = tiny_run
    # Interrupted after epoch 1, resumed: the same parameters as uninterrupted.
    train(cfg, tmp_path / "cut", stop_after_epochs=1)
    manager = loop._checkpoint_manager(tmp_path / "cut", cfg)
    assert manager.all_steps() == [1]
    manager.close()
    resumed = train(cfg, tmp_path / "cut", resume=True)
    assert int(resumed.epoch) == 3
    assert leaves_equal(resumed.params, full.params)
    assert leaves_equal(resumed.opt_state, full.opt_state)
    assert [r["val_greedy_cost"] for r in read_metrics(tmp_path / "cut")] == \
        [r["val_greedy_cost"] for r in read_metrics(run)]
    # A resumed run may be extended, but not changed otherwise.
    with pytest.raises(config_lib.ConfigError, match="differs from the run's saved"):
        train(tiny(**BUCKETED, **{"optim.learning_rate": 1e-2}), tmp_path / "cut", resume=True)


def test_non_finite_loss_stops_and_keeps_last_checkpoint(tiny_run, tmp_path, monkeypatch):
    # The finished run, extended by one epoch (allowed with a constant learning rate).
    cfg = tiny(**BUCKETED, **{"train.epochs": 4})
    run = copy_run(tiny_run[1], tmp_path / "run")
    manager = loop._checkpoint_manager(run, cfg)
    assert manager.all_steps() == [1, 2, 3]
    manager.close()
    # The resumed parameters turned NaN (as by an overflow): a NaN loss and
    # gradient, from the very program the run trained with.
    restore = ocp.CheckpointManager.restore

    def restore_nan(self, *args, **kwargs):
        ts = restore(self, *args, **kwargs)
        return ts.replace(params=jax.tree_util.tree_map(lambda x: x * jnp.nan, ts.params))

    monkeypatch.setattr(ocp.CheckpointManager, "restore", restore_nan)
    with pytest.raises(loop.TrainingDiverged, match="non-finite loss or gradient in epoch 4"):
        train(cfg, run, resume=True)
    # No checkpoint written (with keep_last 3 one would have replaced step 1), none lost.
    manager = loop._checkpoint_manager(run, cfg)
    assert manager.all_steps() == [1, 2, 3]
    manager.close()
    assert len(read_metrics(run)) == 3


def test_losses_have_the_right_sign():
    cost = jnp.array([3.0, 1.0])
    b = jnp.array([2.0, 2.0])
    grad = jax.grad(lambda lp: algorithms.reinforce_loss(cost, b, lp))(jnp.zeros(2))
    # Worse than the baseline: lower its log-probability (positive gradient, descent).
    assert grad[0] > 0 and grad[1] < 0
    adv = b - cost  # the paper's PPO sign: positive when better than the baseline
    g = jax.grad(lambda lp: algorithms.ppo_loss(lp, jnp.zeros(2), adv, 0.2)[0])(jnp.zeros(2))
    assert g[0] > 0 and g[1] < 0
    loss, ratio = algorithms.ppo_loss(jnp.log(jnp.array([2.0, 2.0])), jnp.zeros(2), jnp.array([1.0, -1.0]), 0.2)
    # Clipped on the better sample (1.2 * 1), unclipped on the worse one (2 * -1).
    np.testing.assert_allclose(loss, -np.mean([1.2, -2.0]), rtol=1e-6)


@pytest.mark.slow
def test_ppo_ratio_is_one_before_the_first_update(sample_batch):
    cfg = tiny(**{"train.algorithm": "ppo", "ppo.num_minibatches": 2, "ppo.baseline": "shared"})
    optimizer = algorithms.make_optimizer(cfg)
    ts = loop.init_train_state(cfg, optimizer)
    insts, _ = sample_batch(jax.random.PRNGKey(0), cfg.data, 8)
    new, metrics, finite = jax.jit(
        lambda ts, i, k: algorithms.ppo_step(cfg, cfg.model, optimizer, ts, i, k), compiler_options=FAST_COMPILE
    )(ts, insts, jax.random.PRNGKey(1))
    assert bool(finite)
    assert float(metrics["first_ratio"]) == 1.0
    assert not leaves_equal(new.params, ts.params)


@pytest.mark.parametrize(
    "raw,match",
    [
        ({"train": {"epoch": 3}}, "unknown config key 'train.epoch'"),
        ({"trian": {}}, "unknown config key 'trian'"),
        ({"train": {"epochs": "3"}}, "'train.epochs' must be an integer"),
        ({"train": {"algorithm": "a2c"}}, "'train.algorithm' must be one of"),
        ({"model": {"heads": 3}}, "heads=3 must divide"),
        ({"data": {"min_agents": 7, "max_agents": 7, "min_areas": 8, "max_areas": 13}}, "no multiple of m=7"),
    ],
)
def test_bad_configs_are_refused(raw, match):
    with pytest.raises(config_lib.ConfigError, match=match):
        config_lib.from_dict(raw)


def test_shipped_configs_load():
    root = Path(__file__).resolve().parents[1] / "configs"
    names = sorted(path.stem for path in root.glob("*.yaml"))
    assert {"paper", "cpu", "cpu_wide", "cpu_dynamic", "gpu", "smoke", "supervised", "supervised_step"} <= set(names)
    for name in names:
        cfg = config_lib.load(root / f"{name}.yaml")
        assert cfg.train.instances_per_epoch % cfg.train.batch_size == 0
    paper = config_lib.load(root / "paper.yaml")
    assert (paper.train.epochs, paper.train.instances_per_epoch, paper.train.batch_size) == (100, 128_000, 128)
    assert (paper.model.layers, paper.model.d, paper.model.heads) == (3, 128, 8)
    assert paper.optim.learning_rate == 1e-4
    assert (paper.data.min_agents, paper.data.max_agents, paper.data.min_areas, paper.data.max_areas) == (5, 10, 35, 100)


# Small steps: Adam normalises updates, so over many large steps rounding
# differences of near-zero gradients grow to the size of a step.
_DEVICE_RUN = {"train.epochs": 1, "train.instances_per_epoch": 32, "optim.learning_rate": 1e-5}

_TWO_DEVICE_SCRIPT = """
import sys, json
sys.path.insert(0, {root!r})
from tests.test_train import _device_run
print(json.dumps(_device_run(sys.argv[1])))
"""


def _device_run(run_dir):
    ts = train(tiny(**_DEVICE_RUN), run_dir)
    metrics = read_metrics(run_dir)[0]
    return {"devices": jax.device_count(), "metrics": metrics,
            "leaves": [np.asarray(x).ravel().tolist() for x in jax.tree_util.tree_leaves(ts.params)]}


def _start_devices(tmp_path, count):
    """A process that trains on ``count`` host CPU devices; :func:`_result` waits for it."""
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={count}".strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    root = str(Path(__file__).resolve().parents[1])
    if root not in sys.path:
        sys.path.insert(0, root)
    from train import cpu_thread_headroom

    cpu_thread_headroom(env)  # as train.py gives its own process
    # Output to files, not pipes: a full pipe would stall it while this process works.
    out, err = (open(tmp_path / f"run{count}.{name}", "w+") for name in ("out", "err"))
    process = subprocess.Popen(
        [sys.executable, "-c", _TWO_DEVICE_SCRIPT.format(root=root), str(tmp_path / f"run{count}")],
        stdout=out, stderr=err, text=True, env=env,
    )
    process.outputs = out, err
    return process


def _result(process):
    process.wait()
    out, err = process.outputs
    out.seek(0), err.seek(0)
    out, err = out.read(), err.read()
    for f in process.outputs:
        f.close()
    if process.returncode:
        raise subprocess.CalledProcessError(process.returncode, process.args, out, err)
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.slow
def test_two_host_devices_match_one(tmp_path):
    # The two-device run in a second process while this one, when it has a
    # single CPU device, does the one-device run (else a third process does).
    two = _start_devices(tmp_path, 2)
    try:
        if jax.default_backend() == "cpu" and jax.device_count() == 1:
            one = _device_run(str(tmp_path / "run1"))
        else:
            one = _result(_start_devices(tmp_path, 1))
    except BaseException:
        two.kill()
        two.wait()
        raise
    two = _result(two)
    assert one["devices"] == 1 and two["devices"] == 2
    for key in ("train_cost", "loss", "grad_norm", "val_greedy_cost"):
        np.testing.assert_allclose(one["metrics"][key], two["metrics"][key], rtol=1e-4)
    for a, b in zip(one["leaves"], two["leaves"]):
        # Two steps of ~1e-5 each: an error in the sharded reductions shows at that scale.
        np.testing.assert_allclose(a, b, atol=5e-7)


def test_size_buckets_partition_the_distribution_and_pad_to_their_own_sizes(sample_batch):
    cfg = config_lib.from_dict({
        "data": {"min_agents": 3, "max_agents": 6, "min_areas": 12, "max_areas": 60, "size_buckets": 3},
        "train": {"instances_per_epoch": 96, "batch_size": 32},
    })
    sizes, probs = loop.data.size_table(cfg.data)
    np.testing.assert_allclose(probs.sum(), 1.0)
    assert all(n % m == 0 and 12 <= n <= 60 and 3 <= m <= 6 for m, n in sizes)
    buckets = loop.data.size_buckets(cfg.data)
    assert len(buckets) == 3
    # Disjoint, ordered by n, together the whole table with its probabilities.
    assert sum(len(b.sizes) for b in buckets) == len(sizes)
    assert [b.sizes[:, 1].max() < c.sizes[:, 1].min() for b, c in zip(buckets, buckets[1:])] == [True, True]
    np.testing.assert_allclose(sum(b.mass for b in buckets), 1.0)
    for b in buckets:
        np.testing.assert_allclose(b.probs.sum(), 1.0)
        assert abs(b.mass - 1 / 3) < 0.1
    # A batch of a bucket: padded to the bucket's largest size, with a real size from it.
    seen = set()
    for i in range(40):
        insts, ok = sample_batch(jax.random.PRNGKey(i), cfg.data, 2, buckets[0])
        assert bool(ok)
        assert insts.centers.shape == (2, buckets[0].max_areas, 2)
        assert insts.agents.shape == (2, buckets[0].max_agents, 2)
        seen.add((int(insts.agent_mask[0].sum()), int(insts.area_mask[0].sum())))
    assert seen <= {tuple(s) for s in buckets[0].sizes.tolist()} and len(seen) > 3
    with pytest.raises(config_lib.ConfigError, match="size_buckets=.*leaves bucket"):
        config_lib.from_dict({"data": {"min_agents": 2, "max_agents": 2, "min_areas": 6, "max_areas": 8,
                                       "size_buckets": 3}, "train": {"instances_per_epoch": 96, "batch_size": 16}})
    with pytest.raises(config_lib.ConfigError, match="'data.size_buckets' must divide"):
        config_lib.from_dict({"data": {"size_buckets": 3}, "train": {"instances_per_epoch": 64, "batch_size": 16}})


def test_cosine_schedule_spans_the_run_and_fixes_its_length(tiny_run, tmp_path):
    cosine = {**BUCKETED, "optim.schedule": "cosine", "optim.final_lr_fraction": 0.5}
    cfg = tiny(**cosine)
    schedule = algorithms.learning_rate(cfg)
    updates = 3 * 64 // 16
    np.testing.assert_allclose([schedule(0), schedule(updates // 2), schedule(updates)],
                               [3e-3, 2.25e-3, 1.5e-3], rtol=1e-6)
    # The schedule spans train.epochs, so a resume may not change them: the
    # shared (constant-rate) run as if it had been trained with this schedule.
    run = copy_run(tiny_run[1], tmp_path / "run")
    config_lib.save(cfg, run / "config.yaml")
    with pytest.raises(config_lib.ConfigError, match="differs from the run's saved"):
        train(tiny(**cosine, **{"train.epochs": 4}), run, resume=True)


def test_run_from_a_saved_model(tiny_run):
    cfg, run, _ = tiny_run
    best = str(run / "best_model")
    # A run started from that model starts from exactly its parameters.
    warm = tiny(**{"train.init_from": best})
    ts = loop.init_train_state(warm, algorithms.make_optimizer(warm))
    saved, _ = inference.load_model(best)
    assert leaves_equal(ts.params, saved["params"]) and leaves_equal(ts.batch_stats, saved["batch_stats"])
    assert not leaves_equal(ts.params, loop.init_train_state(tiny(), algorithms.make_optimizer(cfg)).params)
    with pytest.raises(config_lib.ConfigError, match=r"its variable .* of shape \(16,\) has shape \(8,\)"):
        bad = tiny(**{"model.d": 8, "train.init_from": best})
        loop.init_train_state(bad, algorithms.make_optimizer(bad))
    # A model that adds variables (mode_context) keeps the saved ones and starts
    # with the new ones at zero: the same decisions as the saved model.
    more = tiny(**{"model.mode_context": True, "train.init_from": best})
    ts2 = loop.init_train_state(more, algorithms.make_optimizer(more))
    val = tiny_validation_set(cfg)
    np.testing.assert_allclose(loop._greedy_costs(ts2.variables, more.model, val),
                               loop._greedy_costs(saved, warm.model, val), rtol=1e-6)


def test_validation_measures_the_objective_the_run_trains_on():
    """Validation maps (and the rollout baseline's held-out maps) take the run's
    ``data.return_to_start``: all true, all false, or both for ``mixed``; the
    maps themselves do not change."""
    ev = TINY["eval"]  # the tiny runs' validation shapes: a compiled generator
    shape = ev["val_agents"], ev["val_areas"], ev["val_size"]
    plain = loop.data.validation_set(*shape, 0, 0.01)
    for setting, want in (("true", {True}), ("false", {False}), ("mixed", {True, False}), (False, {False})):
        val = loop.data.validation_set(*shape, 0, 0.01, setting)
        assert set(np.asarray(val.return_to_start).tolist()) == want
        np.testing.assert_array_equal(val.centers, plain.centers)
        np.testing.assert_array_equal(val.agents, plain.agents)
    with pytest.raises(ValueError, match="return_to_start"):
        loop.data.return_to_start_flags("sometimes", 4)


def test_training_maps_draw_return_to_start_as_the_setting_says():
    """The training batch's and the label shards' draw: constant for true and
    false, a fair coin per map for mixed, the same draw for the same key."""
    key = jax.random.PRNGKey(5)
    draw = loop.data.return_to_start_draw
    assert np.all(np.asarray(draw(key, "true", 64))) and not np.any(np.asarray(draw(key, "false", 64)))
    mixed = np.asarray(draw(key, "mixed", 256))
    assert 0.35 < mixed.mean() < 0.65
    np.testing.assert_array_equal(mixed, np.asarray(draw(key, "mixed", 256)))
    with pytest.raises(ValueError, match="return_to_start"):
        draw(key, "sometimes", 4)


@pytest.mark.slow
def test_symmetric_reinforce_samples_each_map_under_its_views(sample_batch):
    cfg = tiny(**{"reinforce.symmetries": 4, "reinforce.num_samples": 8})
    instances, _ = sample_batch(jax.random.PRNGKey(2), cfg.data, 8)  # the PPO test's sampler
    views = algorithms.symmetric_views(instances, 4)
    for b in range(8):
        for t in range(4):
            want = symmetries.transform_instance(jax.tree_util.tree_map(lambda x: x[b], instances), t)
            got = jax.tree_util.tree_map(lambda x: x[b * 4 + t], views)
            assert leaves_equal(got, want)
    optimizer = algorithms.make_optimizer(cfg)
    ts = loop.init_train_state(cfg, optimizer)
    new, metrics, finite = jax.jit(
        lambda ts, i, k: algorithms.reinforce_step(cfg, cfg.model, optimizer, ts, i, k),
        compiler_options=FAST_COMPILE)(ts, instances, jax.random.PRNGKey(3))
    assert bool(finite) and not leaves_equal(new.params, ts.params)
    # The shared baseline is the mean over each map's 8 solutions (from 4 views).
    np.testing.assert_allclose(metrics["baseline_cost"], metrics["train_cost"], rtol=1e-5)
    with pytest.raises(config_lib.ConfigError, match="reinforce.symmetries"):
        tiny(**{"reinforce.symmetries": 3, "reinforce.num_samples": 8})


def test_mode_lr_scale_scales_only_the_mode_networks_steps():
    cfg = tiny()
    assert set(algorithms.MODE_NETWORKS) < set(loop.init_train_state(cfg, algorithms.make_optimizer(cfg)).params)
    params = {name: {"kernel": jnp.ones((2, 3))} for name in ("network_1", "network_2", "network_3")}
    grads = jax.tree_util.tree_map(lambda x: 0.01 * x, params)
    steps = {}
    for scale in (1.0, 10.0):
        optimizer = algorithms.make_optimizer(tiny(**{"optim.mode_lr_scale": scale}))
        steps[scale], _ = optimizer.update(grads, optimizer.init(params), params)
    np.testing.assert_allclose(steps[10.0]["network_1"]["kernel"], steps[1.0]["network_1"]["kernel"])
    for name in algorithms.MODE_NETWORKS:
        np.testing.assert_allclose(steps[10.0][name]["kernel"], 10 * steps[1.0][name]["kernel"], rtol=1e-6)
    with pytest.raises(config_lib.ConfigError, match="optim.mode_lr_scale"):
        tiny(**{"optim.mode_lr_scale": 0})


def test_a_runs_best_model_reproduces_its_best_validation_cost(tiny_run):
    # A run's val_greedy_cost is its best model's greedy+raw on the validation
    # maps of its config (eval.val_*, data.swath, data.return_to_start).
    _, run, _ = tiny_run
    cfg = config_lib.load(run / "config.yaml", [])
    ev = cfg.eval
    maps = data.validation_set(ev.val_agents, ev.val_areas, ev.val_size, ev.val_seed, cfg.data.swath,
                               cfg.data.return_to_start)
    model = inference.load_model(str(run / "best_model"))
    raw, optimal = (float(np.mean(pipeline.solve(m, maps, model=model, key=jax.random.PRNGKey(0)).cost))
                    for m in ("greedy+raw", "greedy"))
    best = min(m["val_greedy_cost"] for m in read_metrics(run))
    assert raw == pytest.approx(best, abs=1e-3)
    assert optimal <= raw + 1e-6
