"""REINFORCE with the mode-regret term (``reinforce.mode_weight``): the expected
regret that scoring computes, and the term's fall on a fixed batch. The
regrets themselves are checked against brute force in ``test_refine.py``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import decoding
from armata_jax.train import algorithms, config as config_lib, loop
from tests.test_train import FAST_COMPILE, metric_over_steps, tiny


def test_expected_regret_weighs_each_mode_by_the_policys_probability(make_batch):
    cfg = tiny()
    ts = loop.init_train_state(cfg, algorithms.make_optimizer(cfg))
    instances = make_batch(2, 6, 4, seed=13)
    n = 6
    # Regret 1 on one corner (both patterns), or on one pattern (every corner):
    # the expected regret is then that corner's probability, or that pattern's
    # given the chosen corner.
    tables = np.zeros((6, 4, 2))
    for c in range(4):
        tables[c, c, :] = 1.0
    tables[4, :, 0] = 1.0
    tables[5, :, 1] = 1.0

    def expected(variables, inst):
        greedy = decoding.greedy(variables, cfg.model, inst).solution
        # Each map's greedy solution scored 6 times (as 6 "samples"), once per table.
        copies = jax.tree_util.tree_map(lambda x: jnp.repeat(x, len(tables), axis=0), greedy)
        regret = jnp.tile(jnp.asarray(tables, jnp.float32).reshape(len(tables), 1, 8), (inst.half_sizes.shape[0], n, 1))
        scored = decoding.score(variables, cfg.model, inst, copies, samples=len(tables), mode_regret=regret)
        return greedy, scored.step_regret.reshape(-1, len(tables), n).transpose(1, 0, 2)

    greedy, got = jax.jit(expected, compiler_options=FAST_COMPILE)(ts.variables, instances)
    got = np.asarray(got)  # (table, map, step)
    corner_p, pattern_p = got[:4], got[4:]
    np.testing.assert_allclose(corner_p.sum(axis=0), 1.0, rtol=1e-5)
    np.testing.assert_allclose(pattern_p.sum(axis=0), 1.0, rtol=1e-5)
    assert np.all(got > 0) and np.all(got < 1)
    # Greedy takes the most likely corner, then the most likely pattern.
    chosen = np.asarray(greedy.corner)[:, :n]
    np.testing.assert_array_equal(np.argmax(corner_p, axis=0), chosen)
    np.testing.assert_array_equal(np.argmax(pattern_p, axis=0), np.asarray(greedy.pattern)[:, :n])


@pytest.mark.slow
def test_mode_regret_falls_on_a_fixed_batch(sample_batch):
    # mode_context: the paper's corner and pattern networks can hardly express
    # "the corner nearest the agent" (docs/training.md, "Why mode_context"), and indeed
    # their regret does not fall.
    cfg = tiny(**{"reinforce.mode_weight": 10.0, "model.mode_context": True})
    instances, _ = sample_batch(jax.random.PRNGKey(14), cfg.data, 16)
    regret = metric_over_steps(cfg, algorithms.reinforce_step, instances, jax.random.PRNGKey(15), 12, "mode_regret")
    assert regret[0] > 0 and regret[-1] < 0.65 * regret[0]


def test_negative_mode_weight_is_refused():
    with pytest.raises(config_lib.ConfigError, match="reinforce.mode_weight"):
        tiny(**{"reinforce.mode_weight": -0.1})
