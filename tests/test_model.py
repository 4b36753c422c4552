"""The ARMATA network: configuration, parameter count, graph building, masked
batch norm, encoder padding invariance, and model save/load."""

from __future__ import annotations

import functools
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import decoding, inference, pipeline, problem
from armata_jax.nn import ModelConfig, init_params, param_count
from armata_jax.nn.encoder import GraphEncoder, MaskedBatchNorm, build_graph
from tests.conftest import random_batch, take

# Same as tests/test_decoding.py, so that a session running both shares compiled solvers.
CONFIG = ModelConfig(d=32, layers=2, heads=4, d_corner=16, d_pattern=16, k=4)

# The test programs below compile without LLVM optimisation and fusion emitters
# (XLA:CPU): several times faster, the same results up to rounding (see
# tests/test_train.py). init_params and the inference solvers compile as they ship.
FAST_COMPILE = (
    {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}
    if jax.default_backend() == "cpu" else {}
)
fast_jit = functools.partial(jax.jit, compiler_options=FAST_COMPILE)


@functools.lru_cache(maxsize=None)
def variables():
    return init_params(jax.random.PRNGKey(1), CONFIG, random_batch(0, 2, 3, 1))


@pytest.mark.parametrize("bad", [
    dict(d=0), dict(d=30, heads=8), dict(layers=1.5), dict(heads=True), dict(k=0),
    dict(graph="grid"), dict(aggregation="max"), dict(clip=0.0), dict(clip="10"),
    dict(agents_encoder=1), dict(gate_norm="yes"), dict(bn_momentum=1.0), dict(bn_eps=0.0),
])
def test_bad_config_is_refused(bad):
    with pytest.raises(ValueError, match="ModelConfig"):
        ModelConfig(**bad)


def test_config_json_round_trip():
    cfg = ModelConfig(d=64, graph="full", aggregation="mean", gate_norm=False, agents_encoder=False)
    assert ModelConfig.from_dict(json.loads(cfg.to_json())) == cfg
    with pytest.raises(ValueError, match="unknown ModelConfig fields"):
        ModelConfig.from_dict({**cfg.to_dict(), "dropout": 0.1})


def _count(cfg: ModelConfig):
    shapes = jax.eval_shape(lambda k: init_params(k, cfg, random_batch(0, 2, 3, 1)), jax.random.PRNGKey(0))
    per_module = {k: param_count(v) for k, v in shapes["params"].items()}
    return param_count(shapes), per_module


def test_parameter_count_at_the_paper_configuration():
    total, per_module = _count(ModelConfig())
    assert per_module == {
        "nodes_encoder": 199_296,
        "agents_encoder": 198_528,
        "network_1": 196_992,
        "network_2": 34_304,
        "network_3": 34_304,
    }
    assert total == 663_424
    # The ablation replaces the agents encoder by one 2 -> d linear layer.
    assert _count(ModelConfig(agents_encoder=False))[0] == 663_424 - 198_528 + 384
    # The graph kind and the aggregation change no parameter.
    assert _count(ModelConfig(graph="full", aggregation="mean"))[0] == total


def test_init_accepts_a_batch_or_one_instance():
    batch = random_batch(0, 2, 3, 2)
    a = init_params(jax.random.PRNGKey(1), CONFIG, batch)
    b = init_params(jax.random.PRNGKey(1), CONFIG, take(batch, 0))
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("k", [2, 3, 20])
def test_knn_graph_is_the_nearest_real_other_areas(k):
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 1, (6, 2)).astype(np.float32)
    mask = np.array([True] * 4 + [False] * 2)
    nbr, valid, length = map(np.asarray, build_graph(jnp.asarray(pos), jnp.asarray(mask), "knn", k))
    assert nbr.shape == (6, min(k, 5))
    for i in range(4):
        d = np.linalg.norm(pos[:4] - pos[i], axis=1)
        d[i] = np.inf
        expected = np.argsort(d)[: min(k, 3)]
        got = nbr[i][valid[i]]
        np.testing.assert_array_equal(got, expected)
        np.testing.assert_allclose(length[i][valid[i]], d[expected], rtol=1e-6)
        assert (length[i][~valid[i]] == 0).all()
    assert not valid[4:].any()
    _, full_mask, _ = build_graph(jnp.asarray(pos), jnp.asarray(mask), "full", k)
    expected_full = np.outer(mask, mask) & ~np.eye(6, dtype=bool)
    np.testing.assert_array_equal(np.asarray(full_mask), expected_full)


def test_masked_batch_norm_uses_real_entries_and_running_averages():
    bn = MaskedBatchNorm(momentum=0.75, epsilon=1e-5)
    x = jnp.asarray(np.random.default_rng(1).normal(size=(5, 3)), jnp.float32)
    mask = jnp.array([True, True, False, True, False])
    variables = bn.init(jax.random.PRNGKey(0), x, mask, train=False)
    y, mutated = bn.apply(variables, x, mask, train=True, update_stats=True, mutable=["batch_stats"])
    real = np.asarray(x)[np.asarray(mask)]
    mean, var = real.mean(0), real.var(0)
    np.testing.assert_allclose(np.asarray(y)[np.asarray(mask)], (real - mean) / np.sqrt(var + 1e-5), rtol=1e-4, atol=1e-5)
    stats = mutated["batch_stats"]
    np.testing.assert_allclose(stats["mean"], 0.25 * mean, rtol=1e-5)
    np.testing.assert_allclose(stats["var"], 0.75 + 0.25 * var, rtol=1e-5)
    # Eval mode: the running averages, whatever the batch.
    y_eval = bn.apply({**variables, "batch_stats": stats}, x, mask, train=False)
    np.testing.assert_allclose(y_eval, (x - stats["mean"]) / jnp.sqrt(stats["var"] + 1e-5), rtol=1e-5)
    # Under vmap with an axis name the statistics cover the whole batch.
    bn_b = MaskedBatchNorm(momentum=0.75, axis_name="b")
    xs = jnp.stack([x, 2.0 * x + 1.0])
    ys = jax.vmap(lambda a: bn_b.apply(variables, a, mask, train=True), axis_name="b")(xs)
    both = np.concatenate([real, 2.0 * real + 1.0])
    np.testing.assert_allclose(
        np.asarray(ys)[:, np.asarray(mask)].reshape(-1, 3),
        (both - both.mean(0)) / np.sqrt(both.var(0) + 1e-5), rtol=1e-4, atol=1e-5,
    )


@pytest.mark.parametrize("graph,aggregation,gate_norm", [
    ("knn", "sum", True), ("full", "mean", False), ("knn", "sum", False),
])
def test_encoder_ignores_padded_nodes(graph, aggregation, gate_norm):
    enc = GraphEncoder(d=16, layers=2, graph=graph, k=3, aggregation=aggregation, gate_norm=gate_norm)
    inst = take(random_batch(3, 2, 7, 1), 0)
    padded = problem.pad_instance(inst, 10, 2)
    feats = lambda i: problem.area_features(i)
    variables = fast_jit(lambda k: enc.init(k, feats(inst), inst.centers, inst.area_mask, train=False))(
        jax.random.PRNGKey(0)
    )
    # Non-trivial running statistics, as after training.
    variables = {**variables, "batch_stats": jax.tree_util.tree_map(
        lambda s: s + 0.3, variables["batch_stats"])}

    @fast_jit
    def run(i):
        f = lambda train: enc.apply(variables, feats(i), i.centers, i.area_mask, train=train)
        return f(False), f(True)

    for a, b in zip(run(inst), run(padded)):
        np.testing.assert_allclose(np.asarray(b)[:7], a, rtol=1e-4, atol=1e-5)
        assert np.isfinite(np.asarray(b)).all()


def test_agents_encoder_can_be_switched_off():
    cfg = ModelConfig(d=16, layers=2, heads=2, d_corner=8, d_pattern=8, k=3, agents_encoder=False)
    inst = random_batch(2, 3, 7, 2)
    # Random values in init_params' tree (compiling init costs seconds per config).
    abstract = jax.eval_shape(lambda k: init_params(k, cfg, inst), jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    v = {
        "params": jax.tree_util.tree_map(
            lambda a: jnp.asarray(rng.normal(0, 0.3, a.shape), a.dtype), abstract["params"]),
        "batch_stats": jax.tree_util.tree_map(lambda a: jnp.ones(a.shape, a.dtype), abstract["batch_stats"]),
    }
    assert "agents_encoder" not in v["params"] and "agents_embed" in v["params"]

    @fast_jit
    def first_decisions(v, instances):  # encode, then two decisions (no full rollout: compile time)
        cache, _ = decoding.encode_batch(v, cfg, instances)
        state = jax.vmap(decoding.env.reset)(instances)
        out = []
        for _ in range(2):
            state, action, logp, _ = jax.vmap(lambda c, s: decoding.decode_step(v, cfg, c, s))(cache, state)
            out.append((action, logp))
        return out

    (a0, lp0), (a1, lp1) = first_decisions(v, inst)
    assert np.isfinite(np.asarray(lp0)).all() and np.isfinite(np.asarray(lp1)).all()
    assert (np.asarray(a0.area) != np.asarray(a1.area)).all()


def test_save_and_load_round_trip(tmp_path):
    v = variables()
    path = tmp_path / "model"
    inference.save_model(path, v, CONFIG)
    assert sorted(os.listdir(path)) == ["model_config.json", "variables", "variables.npz"]
    loaded, cfg = inference.load_model(str(path))
    # The flat .npz and the orbax checkpoint hold the same arrays.
    os.rename(path / "variables.npz", tmp_path / "aside.npz")
    through_orbax, _ = inference.load_model(str(path))
    os.rename(tmp_path / "aside.npz", path / "variables.npz")
    for x, y in zip(jax.tree_util.tree_leaves(through_orbax), jax.tree_util.tree_leaves(loaded)):
        np.testing.assert_array_equal(x, y)
        assert x.dtype == y.dtype
    assert cfg == CONFIG
    for x, y in zip(jax.tree_util.tree_leaves(v), jax.tree_util.tree_leaves(loaded)):
        np.testing.assert_array_equal(x, y)
    assert jax.tree_util.tree_structure(v) == jax.tree_util.tree_structure(loaded)
    batch = random_batch(1, 3, 10, 3)  # the shape test_decoding compiles
    # Committed to the device as loaded arrays are: one solver program for both.
    placed = jax.device_put(v, jax.tree_util.tree_leaves(loaded)[0].sharding)
    a = pipeline.solve("greedy", batch, model=(placed, CONFIG))
    b = pipeline.solve("greedy", batch, model=(loaded, cfg))
    np.testing.assert_array_equal(a.cost, b.cost)
    np.testing.assert_array_equal(a.solution.area, b.solution.area)
    # Replacing needs overwrite=True.
    with pytest.raises(FileExistsError):
        inference.save_model(path, v, CONFIG)
    inference.save_model(path, loaded, cfg, overwrite=True)
    assert inference.load_model(path)[1] == CONFIG


def test_load_errors_are_clear(tmp_path):
    with pytest.raises(FileNotFoundError, match="no model"):
        inference.load_model(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="not a saved model"):
        inference.load_model(tmp_path / "empty")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError):
        inference.save_model(tmp_path / "other", variables(), CONFIG, overwrite=True)
    path = tmp_path / "model"
    inference.save_model(path, variables(), CONFIG)
    (path / "model_config.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt model.*model_config.json"):
        inference.load_model(path)
    (path / "model_config.json").write_text(json.dumps({**CONFIG.to_dict(), "d": 64}))
    with pytest.raises(ValueError, match="corrupt model.*variables"):
        inference.load_model(path)
    (path / "model_config.json").write_text(json.dumps({**CONFIG.to_dict(), "d": 64}))
    with pytest.raises(ValueError, match="corrupt model.*variables.npz does not match"):
        inference.load_model(path)
    (path / "model_config.json").write_text(CONFIG.to_json())
    (path / "variables.npz").write_bytes(b"not a zip archive")
    with pytest.raises(ValueError, match="corrupt model.*cannot read variables.npz"):
        inference.load_model(path)
    (path / "variables.npz").unlink()  # an older model: orbax alone
    for item in (path / "variables").iterdir():  # damaged checkpoint
        if item.is_file():
            item.unlink()
    with pytest.raises(ValueError, match="corrupt model.*variables"):
        inference.load_model(path)
    with pytest.raises(ValueError, match="do not match"):
        inference.save_model(tmp_path / "wrong", variables(), ModelConfig(d=32, layers=3, heads=4))


def test_mode_context_feeds_networks_2_and_3_and_starts_as_a_no_op():
    base = ModelConfig(d=16, layers=1, heads=2, d_corner=8, d_pattern=8, k=3, agents_encoder=False)
    cfg = ModelConfig(**{**base.to_dict(), "mode_context": True})
    inst = random_batch(4, 3, 7, 2)
    v = init_params(jax.random.PRNGKey(0), cfg, inst)
    for net in ("network_2", "network_3"):
        assert v["params"][net]["W_X"]["kernel"].shape == (16 + 16 + 2 + 2 + 1 + 2, 8)
        assert not np.asarray(v["params"][net]["W_X"]["kernel"]).any()
    plain = {"params": {k: ({kk: vv for kk, vv in p.items() if kk != "W_X"} if k.startswith("network_") else p)
                        for k, p in v["params"].items()}, "batch_stats": v["batch_stats"]}

    @functools.partial(fast_jit, static_argnums=1)
    def decide(variables, config):
        cache, _ = decoding.encode_batch(variables, config, inst)
        state = jax.vmap(decoding.env.reset)(inst)
        return jax.vmap(lambda c, s: decoding.decode_step(variables, config, c, s))(cache, state)[1:3]

    # Zero W_X: exactly the model without the context.
    (a, lp), (b, lp_plain) = decide(v, cfg), decide(plain, base)
    np.testing.assert_array_equal(a.corner, b.corner)
    np.testing.assert_allclose(lp, lp_plain, rtol=1e-6)
    # A non-zero W_X changes the corner and pattern log-probabilities.
    rng = np.random.default_rng(0)
    bumped = jax.tree_util.tree_map_with_path(
        lambda p, x: x + rng.normal(0, 1.0, x.shape) if "W_X" in jax.tree_util.keystr(p) else x, v)
    _, lp_bumped = decide(bumped, cfg)
    assert np.abs(np.asarray(lp_bumped) - np.asarray(lp)).max() > 1e-3


def test_dynamic_features_match_a_loop():
    from armata_jax.nn import decoder

    # Jitted, as the decoder runs them (eagerly every op compiles on its own).
    area_dynamics, home_dynamics = fast_jit(decoder.area_dynamics), fast_jit(decoder.home_dynamics)
    inst = problem.pad_instance(take(random_batch(5, 3, 6, 1), 0), 8, 5)  # 3 real agents of 5
    rng = np.random.default_rng(0)
    position = np.asarray(inst.agents) + rng.uniform(-0.2, 0.2, (5, 2))
    centers, homes = np.asarray(inst.centers), np.asarray(inst.agents)
    table = home_dynamics(inst.centers, inst.agents, inst.agent_mask)
    for agent in range(3):
        got = np.asarray(area_dynamics(inst.centers, table, jnp.asarray(position, jnp.float32),
                                       jnp.asarray(agent), inst.agent_mask))
        for i in range(6):  # the real areas (padded ones are masked wherever features are read)
            row = []
            for where in (position, homes):
                d = [float(np.hypot(*(centers[i] - where[b]))) for b in range(3)]
                own, other = d[agent], min(d[b] for b in range(3) if b != agent)
                row += [own, other, max(own - other, 0.0), float(own <= other)]
            np.testing.assert_allclose(got[i], row, rtol=1e-4, atol=1e-4)
    # One agent: no other, "beyond the map".
    solo = take(random_batch(6, 1, 4, 1), 0)
    f = area_dynamics(solo.centers, home_dynamics(solo.centers, solo.agents, solo.agent_mask),
                      solo.agents, jnp.asarray(0), solo.agent_mask)
    np.testing.assert_allclose(f[:, [1, 5]], 2.0)
    np.testing.assert_allclose(f[:, [3, 7]], 1.0)


def test_dynamic_features_start_as_a_no_op_and_score_like_the_decode():
    base = ModelConfig(d=16, layers=1, heads=2, d_corner=8, d_pattern=8, k=3, agents_encoder=False)
    cfg = ModelConfig(**{**base.to_dict(), "dynamic_features": True})
    inst = problem.pad_instance(random_batch(7, 3, 7, 3), 9, 4)
    v = init_params(jax.random.PRNGKey(0), cfg, inst)
    embed = v["params"]["network_1"]["dynamic_embed"]
    assert embed.shape == (8, 16) and not np.asarray(embed).any()
    plain = {"params": {k: ({kk: vv for kk, vv in p.items() if kk != "dynamic_embed"} if k == "network_1" else p)
                        for k, p in v["params"].items()}, "batch_stats": v["batch_stats"]}
    sample = fast_jit(lambda v, c: decoding.sample(v, c, inst, jax.random.PRNGKey(1), samples=2),
                      static_argnums=1)
    a, b = sample(v, cfg), sample(plain, base)
    np.testing.assert_array_equal(a.solution.area, b.solution.area)
    np.testing.assert_allclose(a.logp, b.logp, rtol=1e-6)
    # Non-zero features: other decisions, and the parallel scorer agrees with the decode.
    bumped = jax.tree_util.tree_map_with_path(
        lambda p, x: x + 3.0 * np.random.default_rng(0).normal(size=x.shape)
        if "dynamic_embed" in jax.tree_util.keystr(p) else x, v)
    c = sample(bumped, cfg)
    assert np.abs(np.asarray(c.logp) - np.asarray(a.logp)).max() > 1e-3
    scored = fast_jit(lambda v: decoding.score(v, cfg, inst, c.solution, samples=2))(bumped)
    np.testing.assert_allclose(scored.logp, c.logp, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(scored.cost, c.cost, rtol=1e-6)
