"""Self-improvement training: label augmentation, label quality, the loss, resume."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import decoding, generator, io, policies, problem, symmetries
from armata_jax.train import algorithms, loop
from tests.test_train import FAST_COMPILE, leaves_equal, metric_over_steps, tiny, train

# Jitted as the training program runs them: eagerly, every op compiles on its own.
_costs = jax.jit(jax.vmap(lambda inst, sol: problem.evaluate(inst, sol)[0]), compiler_options=FAST_COMPILE)
_augment = jax.jit(algorithms.augment_labels, static_argnums=3, compiler_options=FAST_COMPILE)
_renumbering = jax.jit(problem.agent_renumbering, compiler_options=FAST_COMPILE)


def _routes(sol: problem.Solution, b: int, m: int) -> set:
    area = np.asarray(sol.area[b])
    return {tuple(area[a::m]) for a in range(m)}


@pytest.mark.parametrize("m, n", [(3, 8), (4, 12)])
def test_augmented_labels_are_valid_and_cost_the_same(m, n):
    # n = 8, m = 3: two agents cover 3 areas and one covers 2, so renumbering
    # may only shuffle agents that cover the same number.
    instances = generator.generate_batch(jax.random.PRNGKey(1), m, n, 3)
    labels = policies.solve_batch(instances, "random", jax.random.PRNGKey(2))
    cost = _costs(instances, labels)
    views, view_labels = _augment(jax.random.PRNGKey(3), instances, labels, 7)
    first = jax.tree_util.tree_map(lambda x: x[::8], (views, view_labels))
    assert leaves_equal(first, (instances, labels))  # the label itself comes first
    io.validate_solutions(views, view_labels)
    view_cost = _costs(views, view_labels)
    np.testing.assert_allclose(view_cost, jnp.repeat(cost, 8), rtol=1e-5)
    # Each view keeps the plan: the same routes (as area orders), each on an
    # agent that starts from the same (mirrored) home.
    sym_seen, renumbered = set(), False
    for b in range(3):
        for c in range(8):
            v = b * 8 + c
            assert _routes(view_labels, v, m) == _routes(labels, b, m)
            homes = np.asarray(views.agents[v])
            for a in range(m):
                route = tuple(np.asarray(view_labels.area[v])[a::m])
                old = [o for o in range(m) if tuple(np.asarray(labels.area[b])[o::m]) == route][0]
                renumbered |= old != a
                image = [np.asarray(symmetries.transform_points(instances.agents[b, old], t)) for t in range(8)]
                matches = [t for t in range(8) if np.allclose(image[t], homes[a], atol=1e-6)]
                assert matches
                sym_seen.update(matches if len(matches) == 1 else [])
    assert renumbered and len(sym_seen) > 1


def test_renumbering_keeps_agents_of_unequal_route_lengths_apart():
    inst = generator.generate_batch(jax.random.PRNGKey(4), 3, 7, 1)
    one = jax.tree_util.tree_map(lambda x: x[0], inst)
    for s in range(20):
        perm = np.asarray(_renumbering(jax.random.PRNGKey(s), one))
        assert perm[0] == 0  # 7 mod 3 = 1: agent 0 alone covers 3 areas
        assert sorted(perm) == [0, 1, 2]
    padded = problem.pad_instance(one, 9, 5)
    for s in range(20):
        perm = np.asarray(_renumbering(jax.random.PRNGKey(s), padded))
        assert list(perm[3:]) == [3, 4] and perm[0] == 0


def test_labels_are_valid_and_never_costlier_than_the_candidates(sample_batch):
    cfg = tiny(**{"train.algorithm": "self_improve", "self_improve.num_samples": 4,
                  "self_improve.refine_rounds": 2})
    ts = loop.init_train_state(cfg, algorithms.make_optimizer(cfg))
    instances, _ = sample_batch(jax.random.PRNGKey(5), cfg.data, 8)
    # The labels and the greedy costs (what validation computes) in one program.
    (labels, label_cost, res), greedy = jax.jit(
        lambda ts, i, k: (algorithms.improved_labels(cfg, cfg.model, ts, i, k),
                          decoding.greedy(ts.variables, cfg.model, i).cost),
        compiler_options=FAST_COMPILE)(ts, instances, jax.random.PRNGKey(6))
    io.validate_solutions(instances, labels)
    np.testing.assert_allclose(label_cost, _costs(instances, labels), rtol=1e-5)
    best = jnp.minimum(jnp.min(res.cost.reshape(8, 4), axis=1), greedy)
    assert bool(jnp.all(label_cost <= best + 1e-5))
    assert bool(jnp.any(label_cost < best - 1e-4))  # the local search found something


# A view under another symmetry and agent numbering is harder to fit for a
# policy that is not invariant to them, so its loss falls less far.
@pytest.mark.slow
@pytest.mark.parametrize("extra, ratio", [({}, 0.6), ({"self_improve.augmentations": 1, "self_improve.rl_weight": 0.1}, 0.85)],
                         ids=["labels", "views+rl"])
def test_self_improve_loss_falls_on_a_fixed_batch(extra, ratio, sample_batch):
    # Near-greedy candidates, so that the labels settle as the policy sharpens.
    cfg = tiny(**{"train.algorithm": "self_improve", "self_improve.num_samples": 4,
                  "self_improve.temperature": 0.1, **extra})
    instances, _ = sample_batch(jax.random.PRNGKey(7), cfg.data, 16)
    ce = metric_over_steps(cfg, algorithms.self_improve_step, instances, jax.random.PRNGKey(8), 20, "cross_entropy")
    assert ce[-1] < ratio * ce[0]


@pytest.mark.slow
def test_self_improve_run_resumes_to_the_same_parameters(tmp_path):
    cfg = tiny(**{"train.algorithm": "self_improve", "self_improve.num_samples": 2, "train.epochs": 2})
    full = train(cfg, tmp_path / "full")  # (the three runs share one compiled epoch program)
    train(cfg, tmp_path / "cut", stop_after_epochs=1)
    resumed = train(cfg, tmp_path / "cut", resume=True)
    assert int(resumed.epoch) == 2
    assert leaves_equal(resumed.params, full.params)
    assert leaves_equal(resumed.opt_state, full.opt_state)
