import jax
import numpy as np
import pytest

from armata_jax import env, policies, problem
from tests.conftest import assert_valid_solution


@pytest.mark.parametrize("name", ["random", "nearest"])
@pytest.mark.parametrize("m,n", [(5, 40), (4, 6), (3, 2)])
def test_policies_give_valid_solutions(make_batch, name, m, n):
    insts = make_batch(m, n, count=8, seed=11)
    sol = policies.solve_batch(insts, name, jax.random.PRNGKey(0))
    assert_valid_solution(sol, m, n)
    cost, span = jax.vmap(problem.evaluate)(insts, sol)
    assert np.all(np.isfinite(cost)) and np.all(span <= cost + 1e-6)


def test_nearest_is_deterministic_and_beats_random(make_batch):
    insts = make_batch(5, 40, count=32, seed=12)
    g1 = policies.solve_batch(insts, "nearest", jax.random.PRNGKey(0))
    g2 = policies.solve_batch(insts, "nearest", jax.random.PRNGKey(1))
    np.testing.assert_array_equal(g1.area, g2.area)
    r = policies.solve_batch(insts, "random", jax.random.PRNGKey(0))
    greedy_cost = jax.vmap(problem.evaluate)(insts, g1)[0]
    random_cost = jax.vmap(problem.evaluate)(insts, r)[0]
    assert float(greedy_cost.mean()) < 0.6 * float(random_cost.mean())


def test_unknown_policy_is_refused(make_batch):
    for name in ("best", "greedy"):
        with pytest.raises(ValueError, match=f"unknown policy '{name}'"):
            policies.solve_batch(make_batch(2, 3, count=1), name, jax.random.PRNGKey(0))
