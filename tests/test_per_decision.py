"""Model options that read the state anew at every decision, the free-area
features (``ModelConfig.free_features``) and the step encoder
(``ModelConfig.step_layers``): added to a trained model they change no
decision; trained, their decisions are valid, ignore padding, and the
parallel scorer gives the sequential decode's log-probabilities."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax.traverse_util import flatten_dict, unflatten_dict

from armata_jax import decoding, inference, pipeline, problem
from armata_jax.nn import ModelConfig, decoder, init_params
from armata_jax.train import loop
from tests.conftest import random_batch, take
from tests.test_decoding import assert_same_solution, check_solutions, concat, fast_jit

BASE = ModelConfig(d=32, layers=2, heads=4, d_corner=16, d_pattern=16, k=4, dynamic_features=True,
                   mode_context=True)
STEP = dataclasses.replace(BASE, step_layers=2)
FREE = dataclasses.replace(BASE, free_features=True)
OPTIONS = {"step_layers": STEP, "free_features": FREE}
ADDED = ("step_encoder/", "network_1/free_embed")  # the parameters the options add


def with_active_options(variables):
    """``variables`` with the zero-initialised parameters the options add drawn
    at random, so that they change the decisions."""
    flat = flatten_dict(variables["params"], sep="/")
    key = jax.random.PRNGKey(3)
    for i, name in enumerate(sorted(flat)):
        if name.startswith(ADDED) and not float(jnp.abs(flat[name]).max()) > 0:
            flat[name] = 0.3 * jax.random.normal(jax.random.fold_in(key, i), flat[name].shape)
    return {"params": unflatten_dict(flat, sep="/"), "batch_stats": variables["batch_stats"]}


def solve_raw(instances, variables, config):
    """``(solution, cost)`` of the network's greedy decisions (``greedy+raw``)."""
    solved = pipeline.solve("greedy+raw", instances, model=(variables, config))
    return solved.solution, solved.cost


@pytest.mark.parametrize("option", OPTIONS)
def test_an_added_option_changes_no_decision(tmp_path, option):
    config = OPTIONS[option]
    instances = random_batch(4, 3, 11, 4)
    base = init_params(jax.random.PRNGKey(1), BASE, instances)
    inference.save_model(tmp_path / "base", base, BASE)
    added = loop.merge_saved_variables(init_params(jax.random.PRNGKey(2), config, instances), str(tmp_path / "base"))
    solution, cost = solve_raw(instances, base, BASE)
    again, cost_again = solve_raw(instances, added, config)
    assert_same_solution(solution, again, 11)
    np.testing.assert_array_equal(cost, cost_again)
    scored = fast_jit(lambda v, c, s: decoding.score(v, c, instances, s).step_logp, static_argnums=1)
    np.testing.assert_allclose(scored(added, config, solution), scored(base, BASE, solution), rtol=1e-5, atol=1e-5)
    # Drawn at random, the added maps change the decisions.
    other, _ = solve_raw(instances, with_active_options(added), config)
    assert (np.asarray(other.area) != np.asarray(solution.area)).any()


@functools.partial(fast_jit, static_argnums=0)
def _rollouts(config, variables, instances, key):
    sampled = decoding.rollout(variables, config, instances, key, temperature=0.7)
    greedy = decoding.rollout(variables, config, instances, greedy=True)
    rescored = decoding.score(variables, config, concat(instances, instances),
                              concat(greedy.solution, sampled.solution))
    return greedy, sampled, rescored


@pytest.mark.parametrize("option", OPTIONS)
def test_options_decode_validly_ignore_padding_and_rescore_exactly(option):
    config = OPTIONS[option]
    variables = with_active_options(init_params(jax.random.PRNGKey(1), config, random_batch(0, 2, 3, 1)))
    maps = random_batch(5, 3, 10, 2)
    padded = problem.pad_instance(maps, 13, 5)
    greedy, sampled, rescored = _rollouts(config, variables, padded, jax.random.PRNGKey(6))
    check_solutions(padded, greedy.solution, greedy.cost)
    check_solutions(padded, sampled.solution, sampled.cost)
    np.testing.assert_allclose(rescored.step_logp[2:], sampled.step_logp, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(rescored.logp[:2], greedy.logp, rtol=1e-5, atol=1e-4)
    # Padding (3 more areas, 2 more agents) changes no log-probability. (Not
    # compared: the argmax across two programs, as an untrained model's
    # near-ties may fall either way under another program's rounding.)
    solution = jax.tree_util.tree_map(lambda x: x[:, :10], greedy.solution)
    unpadded = fast_jit(lambda v, s: decoding.score(v, config, maps, s))(variables, solution)
    np.testing.assert_allclose(unpadded.step_logp, greedy.step_logp[:, :10], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(unpadded.cost, greedy.cost, rtol=1e-5)


def test_every_added_parameter_gets_a_gradient():
    both = dataclasses.replace(STEP, free_features=True)
    instances = random_batch(7, 3, 9, 2)
    variables = with_active_options(init_params(jax.random.PRNGKey(1), both, instances))
    solution, _ = solve_raw(instances, variables, both)

    @fast_jit
    def grads(params):
        def loss(p):
            variables_p = {"params": p, "batch_stats": variables["batch_stats"]}
            return -jnp.sum(decoding.score(variables_p, both, instances, solution).logp)
        return jax.grad(loss)(params)

    flat = flatten_dict(grads(variables["params"]), sep="/")
    added = {name: g for name, g in flat.items() if name.startswith(ADDED)}
    assert len(added) == 1 + 4 + 10 * both.step_layers
    assert all(np.isfinite(np.asarray(g)).all() and float(jnp.abs(g).max()) > 0 for g in added.values())


def test_free_features_match_an_independent_computation():
    instance = take(random_batch(8, 2, 9, 1), 0)
    free = np.array([1, 0, 1, 1, 0, 0, 1, 0, 1], bool)
    k = 4
    neighbours, dist = problem.nearest_areas(instance.centers, instance.area_mask, k)
    got = np.asarray(decoder.free_dynamics(instance.centers, neighbours, dist, jnp.asarray(free)))
    centers = np.asarray(instance.centers, np.float64)
    centroid = centers[free].mean(axis=0)
    for i in range(9):
        others = sorted((np.linalg.norm(centers[i] - centers[j]), j) for j in range(9) if j != i)[:k]
        near = [d for d, j in others if free[j]]
        expected = [len(near) / k, min(near) if near else 2.0, np.linalg.norm(centers[i] - centroid)]
        np.testing.assert_allclose(got[i], expected, rtol=1e-5, atol=1e-6)
    # With nothing free: no free neighbour, and no centroid.
    none = np.asarray(decoder.free_dynamics(instance.centers, neighbours, dist, jnp.zeros(9, bool)))
    np.testing.assert_array_equal(none, np.tile([0.0, 2.0, 0.0], (9, 1)))


@pytest.mark.parametrize("fields,match", [
    ({"free_features": 1}, "free_features"),
    ({"free_features": True, "dynamic_features": False}, "dynamic_features"),
    ({"step_layers": -1}, "step_layers"),
    ({"step_layers": True}, "step_layers"),
    ({"step_layers": 1.0}, "step_layers"),
    ({"step_layers": 1, "dynamic_features": False}, "dynamic_features"),
])
def test_bad_step_layers_are_refused(fields, match):
    with pytest.raises(ValueError, match=match):
        ModelConfig(**{**BASE.to_dict(), **fields})


def test_models_saved_before_the_options_existed_load_without_them():
    _, model_config = inference.load_model(inference.SHIPPED_MODEL)
    assert model_config.step_layers == 0 and not model_config.free_features
