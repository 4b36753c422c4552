"""The label store and supervised training on it: shards, resume after a kill,
valid labels and their costs, augmented views, the loss, resume, normalisations."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from armata_jax import decoding, generator, inference, io, pipeline
from armata_jax.nn.model import ModelConfig, init_params
from armata_jax.train import algorithms, labels, loop, supervised
from tests import reference
from tests.test_train import FAST_COMPILE, _shared_make_train_epoch, leaves_equal, metric_over_steps, tiny, train

ROOT = Path(__file__).resolve().parents[1]
# Two sizes, a deterministic teacher (no time budget), shards of 8 maps.
STORE = {"data.min_agents": 2, "data.max_agents": 2, "data.min_areas": 6, "data.max_areas": 8,
         "data.areas_multiple_of_agents": True, "data.return_to_start": "mixed",
         "labels.teacher": "greedy+refine:1", "labels.shards": 4, "labels.shard_size": 8,
         "labels.pad_areas": 8, "train.algorithm": "supervised", "train.batch_size": 8}


def store_config(path, **overrides):
    return tiny(**{**STORE, "labels.dir": str(path), **overrides})


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """An uninterrupted store of 4 shards."""
    cfg = store_config(tmp_path_factory.mktemp("labels") / "store")
    manifest = labels.make_store(cfg, log=lambda s: None)
    return cfg, Path(cfg.labels.dir), manifest


def _copy_store(path, copy):
    """A copy of the store's files (shards and manifest) in ``copy``, for a test that changes them."""
    copy.mkdir()
    for p in path.iterdir():
        if p.is_file():
            (copy / p.name).write_bytes(p.read_bytes())
    return copy


def _shard_arrays(path):
    with np.load(path) as f:
        return {k: f[k] for k in f.files if k != "meta"}


def test_every_label_is_valid_and_costs_what_an_independent_scorer_says(store):
    cfg, path, manifest = store
    assert [r["index"] for r in manifest["shards"]] == [0, 1, 2, 3]
    assert manifest["maps"] == 32
    sizes = set()
    for p in labels.load_store(path):
        instances, solution, cost, record = labels.read_shard(p)
        io.validate_solutions(instances, solution)
        expected = [sum(reference.instance_costs(jax.tree_util.tree_map(lambda x: x[b], instances),
                                                 jax.tree_util.tree_map(lambda x: x[b], solution)))
                    for b in range(cost.size)]
        np.testing.assert_allclose(cost, expected, rtol=1e-5)
        np.testing.assert_allclose(cost, decoding.evaluate_batch(instances, solution), rtol=1e-6)
        assert record["mean_cost"] == pytest.approx(float(np.mean(cost)), rel=1e-6)
        assert record["teacher"] == "greedy+refine:1"
        sizes.add((record["num_agents"], record["num_areas"]))
        # The maps are the shard's key's alone.
        again = labels.shard_maps(cfg.data, cfg.labels, record["index"])
        assert leaves_equal(again, instances)
    assert sizes == {(2, 6), (2, 8)}


def test_a_shards_maps_are_the_generators_maps_of_its_size(store):
    # One padded program draws every size; its maps must be generate_batch's.
    cfg, _, _ = store
    for index in range(4):
        m, n = labels.shard_size(cfg.data, cfg.labels.seed, index)
        want = generator.generate_batch(jax.random.fold_in(labels.shard_key(cfg.labels.seed, index), 1), m, n,
                                        cfg.labels.shard_size, cfg.data.swath)
        got = labels.shard_maps(cfg.data, cfg.labels, index)
        for k in ("agents", "centers", "half_sizes", "swath", "area_mask", "agent_mask"):
            np.testing.assert_array_equal(np.asarray(getattr(got, k)), np.asarray(getattr(want, k)), err_msg=k)


def test_a_shard_made_before_homes_reads_with_homes_at_the_starts(store, tmp_path):
    _, path, _ = store
    first = sorted(path.glob("shard_*.npz"))[0]
    with np.load(first) as f:
        arrays = {k: f[k] for k in f.files if k != "homes"}
    old = tmp_path / first.name
    np.savez(old, **arrays)
    maps, plans, cost, _ = labels.read_shard(old)
    np.testing.assert_array_equal(np.asarray(maps.homes), np.asarray(maps.agents))
    np.testing.assert_array_equal(cost, labels.read_shard(first)[2])


def test_the_teacher_is_no_worse_than_its_decoding(store):
    cfg, path, _ = store
    variables, model_config = inference.load_model(inference.SHIPPED_MODEL)
    for p in labels.load_store(path):
        instances, _, cost, _ = labels.read_shard(p)
        greedy = pipeline.solve("greedy", instances, model=(variables, model_config)).cost
        assert np.all(cost <= np.asarray(greedy) + 1e-5)


def test_a_store_killed_mid_run_resumes_without_lost_or_repeated_shards(store, tmp_path):
    cfg, reference_store, _ = store
    target = tmp_path / "killed"
    config_file = tmp_path / "labels.yaml"
    from armata_jax.train import config as config_lib

    config_lib.save(store_config(target), config_file)
    proc = subprocess.Popen([sys.executable, "train.py", "--config", str(config_file), "--labels-only"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        while not list(target.glob(labels.SHARD_GLOB)) and proc.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    done = labels.shard_indices(target)
    assert 1 <= len(done) <= 4
    # A shard half written by the kill is a temporary file, removed on resume.
    (target / "shard_000003.npz.123.tmp").write_bytes(b"half a shard")
    manifest = labels.make_store(store_config(target), log=lambda s: None)
    assert not list(target.glob("*.tmp"))
    assert [r["index"] for r in manifest["shards"]] == [0, 1, 2, 3]
    for i in range(4):
        got, want = _shard_arrays(labels.shard_path(target, i)), _shard_arrays(labels.shard_path(reference_store, i))
        assert got.keys() == want.keys()
        for k in got:
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)


def _workers_of(store):
    """Pids of label workers writing ``store`` (their command line names it)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"armata_jax.train.labels" in cmd and str(store).encode() in cmd:
            pids.append(int(proc.name))
    return pids


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_stopping_a_store_stops_its_workers(tmp_path, sig):
    target = tmp_path / "store"
    config_file = tmp_path / "labels.yaml"
    from armata_jax.train import config as config_lib

    config_lib.save(store_config(target, **{"labels.workers": 2, "labels.shards": 2000}), config_file)
    proc = subprocess.Popen([sys.executable, "train.py", "--config", str(config_file), "--labels-only"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        while len(_workers_of(target)) < 2 and proc.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        assert len(_workers_of(target)) == 2
        proc.send_signal(sig)
        proc.wait(timeout=60)
        deadline = time.time() + 30
        while _workers_of(target) and time.time() < deadline:
            time.sleep(0.05)
        assert _workers_of(target) == []
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in _workers_of(target):
            os.kill(pid, signal.SIGKILL)
    if sig == signal.SIGTERM:
        assert proc.returncode == 128 + signal.SIGTERM
        assert not list(target.glob("worker_config.*"))


def test_a_store_refuses_other_settings_and_extends_to_more_shards(store, tmp_path):
    cfg, path, _ = store
    with pytest.raises(labels.StoreError, match="labels.seed"):
        labels.make_store(store_config(path, **{"labels.seed": 5}), log=lambda s: None)
    copy = _copy_store(path, tmp_path / "copy")
    lines = []
    manifest = labels.make_store(store_config(copy, **{"labels.shards": 5}), log=lines.append)
    assert [r["index"] for r in manifest["shards"]] == [0, 1, 2, 3, 4]
    assert "4 of 5 shards done" in lines[0] and len(lines) == 2
    assert json.loads((copy / labels.MANIFEST_FILE).read_text())["maps"] == 40


def test_a_packed_store_unpacks_to_the_same_shards(store, tmp_path):
    cfg, path, manifest = store
    pack = tmp_path / "labels.npz"
    packed = labels.pack_store(path, pack)
    assert (packed["shards"], packed["maps"]) == (4, 32)
    assert packed["bytes"] < sum(p.stat().st_size for p in labels.load_store(path))
    into = tmp_path / "unpacked"
    keep = labels.shard_path(path, 2)  # a shard the new store already holds stays as it is
    into.mkdir()
    (into / keep.name).write_bytes(keep.read_bytes())
    (into / labels.STORE_FILE).write_text((path / labels.STORE_FILE).read_text())
    again = labels.unpack_store(cfg, pack, into, log=lambda s: None)
    assert again["shards"] == manifest["shards"]
    for i in range(4):
        mine, theirs = _shard_arrays(labels.shard_path(into, i)), _shard_arrays(labels.shard_path(path, i))
        assert mine.keys() == theirs.keys()
        for k in mine:
            np.testing.assert_array_equal(mine[k], theirs[k], err_msg=f"shard {i}, {k}")


def test_a_pack_is_refused_by_another_recipe_or_with_altered_costs(store, tmp_path):
    cfg, path, _ = store
    pack = tmp_path / "labels.npz"
    labels.pack_store(path, pack)
    with pytest.raises(labels.StoreError, match="other settings.*labels.seed"):
        labels.unpack_store(store_config(tmp_path / "x", **{"labels.seed": 5}), pack)
    with np.load(pack) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["cost_1"] = arrays["cost_1"] + 0.5
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(labels.StoreError, match="shard 1's maps, made again, give other costs"):
        labels.unpack_store(cfg, bad, tmp_path / "y", log=lambda s: None)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(labels.StoreError, match="not a readable label pack"):
        labels.unpack_store(cfg, tmp_path / "junk.npz", tmp_path / "z")


def test_train_py_packs_and_unpacks_a_store(store, tmp_path, capsys):
    cfg, path, manifest = store
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import train
    from armata_jax.train import config as config_lib

    config_file = tmp_path / "labels.yaml"
    config_lib.save(cfg, config_file)
    pack = tmp_path / "labels.npz"
    assert train.main(["--config", str(config_file), "--labels-pack", str(pack)]) == 0
    assert "4 shards, 32 maps" in capsys.readouterr().out
    into = tmp_path / "again"
    assert train.main(["--config", str(config_file), "--set", f"labels.dir={into}",
                       "--labels-unpack", str(pack)]) == 0
    assert labels.rebuild_manifest(into)["shards"] == manifest["shards"]
    capsys.readouterr()
    # A directory of blocks: unchanged blocks are not written again.
    blocks = tmp_path / "packs"
    assert labels.pack_store(path, blocks)["written"] == [blocks / "shards_000000-000255.npz"]
    assert labels.pack_store(path, blocks)["written"] == []
    assert labels.unpack_store(cfg, blocks, tmp_path / "from_blocks", log=lambda s: None)["shards"] == \
        manifest["shards"]
    assert train.main(["--config", str(config_file), "--labels-unpack", str(tmp_path / "none.npz")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("train.py: error: ") and "not a readable label pack" in err and err.count("\n") == 1


def test_bad_teachers_and_empty_stores_are_refused(tmp_path):
    with pytest.raises(labels.StoreError, match="labels.teacher"):
        labels.Teacher("greedy+turbo")
    with pytest.raises(labels.StoreError, match="labels.teacher"):
        labels.Teacher("pyvrp:fast")
    with pytest.raises(labels.StoreError, match="--labels-only"):
        labels.load_store(tmp_path)


_augment = jax.jit(algorithms.augment_labels, static_argnums=(3, 4), compiler_options=FAST_COMPILE)


def test_augmented_labels_are_valid_on_their_views_and_cost_the_same(store):
    _, path, _ = store
    instances, solution, cost, _ = labels.read_shard(labels.load_store(path)[0])
    views, view_labels = _augment(jax.random.PRNGKey(4), instances, solution, 3, False)
    io.validate_solutions(views, view_labels)
    np.testing.assert_allclose(decoding.evaluate_batch(views, view_labels), np.repeat(cost, 4), rtol=1e-5)
    # With identity_first=False no view need be the label itself.
    assert not leaves_equal(jax.tree_util.tree_map(lambda x: x[::4], view_labels), solution)


def test_the_feed_pads_each_bucket_and_depends_on_the_epoch_only(store):
    cfg, path, _ = store
    cfg = store_config(path, **{"data.size_buckets": 2, "train.instances_per_epoch": 32})
    feed = supervised.LabelFeed(cfg)
    one, two = feed.epoch(cfg.seed, 0), supervised.LabelFeed(cfg).epoch(cfg.seed, 0)
    assert leaves_equal(one, two)
    assert not leaves_equal(one, feed.epoch(cfg.seed, 1))
    shapes = [(maps.centers.shape, sol.area.shape) for maps, sol in one]
    assert shapes == [((2, 8, 6, 2), (2, 8, 6)), ((2, 8, 8, 2), (2, 8, 8))]
    for maps, sol in one:
        flat = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), (maps, sol))
        io.validate_solutions(*flat)


def test_the_feed_reads_a_rewritten_shard_again(store, tmp_path):
    # An expert round rewrites shards in place; the next epoch must train on the new labels.
    cfg, path, _ = store
    copy = _copy_store(path, tmp_path / "copy")
    cfg = store_config(copy, **{"train.instances_per_epoch": 16})
    feed = supervised.LabelFeed(cfg)
    before = feed.epoch(cfg.seed, 0)
    maps, solution, _, record = labels.read_shard(labels.shard_path(copy, 0))
    # The same order with every area entered at the next corner: another valid label.
    shifted = dataclasses.replace(solution, corner=(solution.corner + 1) % 4)
    labels.write_shard(copy, 0, maps, shifted, {k: record[k] for k in ("seed", "teacher", "teacher_model", "seconds")})
    again = feed.epoch(cfg.seed, 0)
    fresh = supervised.LabelFeed(cfg).epoch(cfg.seed, 0)
    assert leaves_equal(again, fresh)
    assert not leaves_equal(again, before)


def test_the_supervised_loss_falls_on_a_fixed_batch(store):
    cfg, path, _ = store
    feed = supervised.LabelFeed(cfg).epoch(cfg.seed, 0)
    batch = jax.tree_util.tree_map(lambda x: x[0], feed[0])
    losses = metric_over_steps(cfg, supervised.supervised_step, batch, jax.random.PRNGKey(0), 30, "loss")
    assert losses[-1] < 0.9 * losses[0]


def test_the_differs_loss_moves_only_decisions_unlike_the_greedy_policy(store):
    cfg, path, _ = store
    cfg = store_config(path, **{"supervised.loss": "differs"})
    feed = supervised.LabelFeed(cfg).epoch(cfg.seed, 0)
    instances, _ = jax.tree_util.tree_map(lambda x: x[0], feed[0])
    variables = loop.init_train_state(cfg, algorithms.make_optimizer(cfg))
    variables = {"params": variables.params, "batch_stats": variables.batch_stats}
    greedy = decoding.rollout(variables, cfg.model, instances, jax.random.PRNGKey(0), greedy=True).solution
    own = decoding.score(variables, cfg.model, instances, greedy, agreement=True)
    real = np.arange(instances.centers.shape[1])[None] < np.asarray(instances.num_areas)[:, None]
    # The policy's own greedy plan agrees at every real decision: nothing to move.
    np.testing.assert_array_equal(np.asarray(own.step_agree), real)
    assert float(supervised.supervised_loss(own.step_logp, instances, ~own.step_agree)) == 0.0
    # A label that differs somewhere is moved there only, and the loss falls.
    batch = jax.tree_util.tree_map(lambda x: x[0], feed[0])
    losses = metric_over_steps(cfg, supervised.supervised_step, batch, jax.random.PRNGKey(0), 30, "loss")
    agree = metric_over_steps(cfg, supervised.supervised_step, batch, jax.random.PRNGKey(0), 30, "agree")
    assert losses[-1] < 0.9 * losses[0]
    assert agree[-1] > agree[0]


def test_an_interrupted_supervised_run_resumes_to_the_same_parameters(store, tmp_path):
    cfg, path, _ = store
    cfg = store_config(path, **{"train.epochs": 2, "train.instances_per_epoch": 16})
    full = train(cfg, tmp_path / "full")
    train(cfg, tmp_path / "cut", stop_after_epochs=1)
    resumed = train(cfg, tmp_path / "cut", resume=True)
    assert int(resumed.epoch) == 2
    assert leaves_equal(full.params, resumed.params)
    assert leaves_equal(full.opt_state, resumed.opt_state)


def test_a_branched_run_resumes_as_the_uninterrupted_one(store, tmp_path):
    # loop.branch (tools/branch_run.py): two arms continue one checkpoint; with the
    # config unchanged the branch must end where the uninterrupted run does.
    cfg, path, _ = store
    cfg = store_config(path, **{"train.epochs": 2, "train.instances_per_epoch": 16})
    full = train(cfg, tmp_path / "full")
    train(cfg, tmp_path / "cut", stop_after_epochs=1)
    assert loop.branch(tmp_path / "cut", tmp_path / "arm", []) == 1
    arm = loop.config_lib.load(tmp_path / "arm" / "config.yaml")
    resumed = train(arm, tmp_path / "arm", resume=True)
    assert leaves_equal(full.params, resumed.params) and leaves_equal(full.opt_state, resumed.opt_state)
    epochs = [json.loads(line)["epoch"] for line in (tmp_path / "arm" / "metrics.jsonl").read_text().splitlines()]
    assert epochs == [1, 2]
    # An override lands in the branch's config; the source run is left alone.
    loop.branch(tmp_path / "cut", tmp_path / "arm2", ["supervised.loss=differs"])
    assert loop.config_lib.load(tmp_path / "arm2" / "config.yaml").supervised.loss == "differs"
    assert loop.config_lib.load(tmp_path / "cut" / "config.yaml").supervised.loss == "cross_entropy"
    with pytest.raises(SystemExit, match="exists"):
        loop.branch(tmp_path / "cut", tmp_path / "arm", [])


@pytest.mark.parametrize("norm,step_layers", [("layer", 0), ("rms", 0), ("none", 0), ("batch", 0), ("layer", 1)])
def test_each_normalisation_trains_and_decodes(store, norm, step_layers):
    cfg, path, _ = store
    step = {"model.step_layers": step_layers, "model.dynamic_features": True} if step_layers else {}
    cfg = store_config(path, **{"model.norm": norm, "optim.learning_rate": 1e-3, **step})
    feed = supervised.LabelFeed(cfg).epoch(cfg.seed, 0)
    batch = jax.tree_util.tree_map(lambda x: x[0], feed[0])
    losses = metric_over_steps(cfg, supervised.supervised_step, batch, jax.random.PRNGKey(0), 10, "loss")
    assert all(np.isfinite(losses)) and losses[-1] < losses[0]
    variables = init_params(jax.random.PRNGKey(0), cfg.model, batch[0])
    assert bool(jax.tree_util.tree_leaves(variables["batch_stats"])) == (norm == "batch")
    instances = generator.generate_batch(jax.random.PRNGKey(2), 2, 6, 3)
    solution = pipeline.solve("greedy", instances, model=(variables, cfg.model)).solution
    io.validate_solutions(instances, solution)


def test_models_saved_before_norm_existed_load_as_batch_norm(tmp_path):
    _, model_config = inference.load_model(inference.SHIPPED_MODEL)
    saved = json.loads((Path(inference.SHIPPED_MODEL) / inference.CONFIG_FILE).read_text())
    assert "norm" not in saved and model_config.norm == "batch"
    with pytest.raises(ValueError, match="norm"):
        ModelConfig(norm="group")


def test_expert_rounds_keep_the_cheaper_label_of_each_map(store, tmp_path):
    cfg, path, _ = store
    copy = _copy_store(path, tmp_path / "expert")
    before = {i: labels.read_shard(labels.shard_path(copy, i))[2] for i in range(4)}
    cfg = store_config(copy, **{"expert.every": 1, "expert.shards": 3, "expert.teacher": "greedy+refine:3",
                                "labels.shards": 5, "train.epochs": 2, "train.instances_per_epoch": 16})
    lines = []
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(loop, "make_train_epoch", _shared_make_train_epoch)
        loop.train(cfg, tmp_path / "run", log=lines.append)
    assert sum("expert round" in line for line in lines) == 2
    # Rounds 0 and 1 solved shards 0-2 and then 3, 4 (new) and 0 again.
    manifest = json.loads((copy / labels.MANIFEST_FILE).read_text())
    assert [r["index"] for r in manifest["shards"]] == [0, 1, 2, 3, 4]
    metrics = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert all("expert_improved" in m and m["label_s"] > 0 for m in metrics)
    for i in range(4):
        maps, solution, cost, record = labels.read_shard(labels.shard_path(copy, i))
        io.validate_solutions(maps, solution)
        assert np.all(cost <= before[i] + 1e-6)
        np.testing.assert_allclose(cost, decoding.evaluate_batch(maps, solution), rtol=1e-6)
        if record.get("improved"):
            assert "policy before epoch" in record["teacher"]


def _distance(model, store, shards: list[int]) -> dict:
    """``store``'s labels under ``model``: the mean NLL and greedy agreement per
    real decision (``decoding.score``), the labels' mean cost and the model's
    greedy and greedy+raw mean costs on the same maps."""
    variables, config = model
    nll = agree = decisions = 0.0
    costs, greedy, raw = [], [], []
    for index in shards:
        maps, plans, cost, _ = labels.read_shard(labels.shard_path(store, index))
        scored = decoding.score(variables, config, maps, plans, agreement=True)
        decisions += float(np.sum(maps.num_areas))
        nll -= float(np.sum(scored.step_logp))
        agree += float(np.sum(scored.step_agree))
        costs.append(cost)
        for method, into in (("greedy", greedy), ("greedy+raw", raw)):
            into.append(np.asarray(pipeline.solve(method, maps, model=model, key=jax.random.PRNGKey(0),
                                                  threads=1).cost))
    mean = lambda xs: float(np.mean(np.concatenate(xs)))  # noqa: E731
    return {"nll": nll / decisions, "agree": agree / decisions, "label_cost": mean(costs),
            "greedy": mean(greedy), "greedy_raw": mean(raw), "decisions": int(decisions)}


def test_a_store_of_the_models_own_greedy_plans_is_at_distance_zero(store, tmp_path):
    # The shipped model agrees with its own greedy plans at every decision;
    # with the search's labels (the fixture's) it does not.
    cfg, path, _ = store
    own = store_config(tmp_path / "own", **{"labels.teacher": "greedy+raw", "labels.shards": 2})
    labels.make_store(own, log=lambda s: None)
    model = inference.load_model()
    near = _distance(model, own.labels.dir, [0, 1])
    decisions = sum(int(np.sum(labels.read_shard(labels.shard_path(own.labels.dir, i))[0].num_areas)) for i in (0, 1))
    assert near["agree"] == 1.0 and near["decisions"] == decisions
    assert near["label_cost"] == pytest.approx(near["greedy_raw"], rel=1e-5)
    far = _distance(model, str(path), [0, 1])
    assert far["agree"] < 1.0 and far["nll"] > near["nll"]
    assert far["label_cost"] < far["greedy"]

def test_merged_stores_keep_each_maps_cheapest_label(store, tmp_path, capsys):
    cfg, path, _ = store
    other = store_config(tmp_path / "greedy", **{"labels.teacher": "greedy+raw", "labels.shards": 3})
    labels.make_store(other, log=lambda s: None)
    into = store_config(tmp_path / "merged")
    manifest = labels.merge_stores(into, [other.labels.dir, path], log=lambda s: None)
    assert [r["index"] for r in manifest["shards"]] == [0, 1, 2, 3]
    assert json.loads((tmp_path / "merged" / labels.STORE_FILE).read_text())["labels"]["teacher"] == \
        "best of: greedy+raw; greedy+refine:1"
    gave = {"greedy+raw": 0, "greedy+refine:1": 0}
    for i in range(4):
        maps, solution, cost, record = labels.read_shard(labels.shard_path(tmp_path / "merged", i))
        io.validate_solutions(maps, solution)
        np.testing.assert_allclose(cost, decoding.evaluate_batch(maps, solution), rtol=1e-6)
        sources = [labels.read_shard(labels.shard_path(s, i)) for s in (other.labels.dir, path)
                   if labels.shard_path(s, i).exists()]
        np.testing.assert_array_equal(np.asarray(maps.centers), np.asarray(sources[0][0].centers))
        np.testing.assert_allclose(cost, np.min([s[2] for s in sources], axis=0), rtol=1e-6)
        assert sum(record["from"].values()) == 8
        assert record["seconds"] == pytest.approx(sum(s[3]["seconds"] for s in sources))
        for teacher, count in record["from"].items():
            gave[teacher] += count
    assert gave["greedy+refine:1"] > 0 and gave["greedy+raw"] < 24  # the search wins most maps, not all
    # Stores of other maps, or the merged store as its own source, are refused.
    seeded = store_config(tmp_path / "seed5", **{"labels.seed": 5, "labels.shards": 1})
    labels.make_store(seeded, log=lambda s: None)
    with pytest.raises(labels.StoreError, match="other maps.*labels.seed"):
        labels.merge_stores(into, [path, seeded.labels.dir], tmp_path / "bad", log=lambda s: None)
    with pytest.raises(labels.StoreError, match="cannot be one of its sources"):
        labels.merge_stores(into, [path], path, log=lambda s: None)
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import train
    from armata_jax.train import config as config_lib

    config_file = tmp_path / "labels.yaml"
    config_lib.save(store_config(tmp_path / "by_flag"), config_file)
    assert train.main(["--config", str(config_file), "--labels-merge", str(path), str(other.labels.dir)]) == 0
    assert "4 shards, 32 maps" in capsys.readouterr().out
    assert train.main(["--config", str(config_file), "--set", "labels.seed=5",
                       "--labels-merge", str(path)]) == 1
    assert "other maps" in capsys.readouterr().err
