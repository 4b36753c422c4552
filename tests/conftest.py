import jax
import numpy as np
import pytest

from armata_jax import generator


@pytest.fixture(scope="session")
def make_batch():
    """``make_batch(m, n, count, seed, return_to_start=True)`` -> generated batch (cached)."""
    cache = {}

    def make(m, n, count=8, seed=0, return_to_start=True):
        k = (m, n, count, seed, return_to_start)
        if k not in cache:
            cache[k] = generator.generate_batch(
                jax.random.PRNGKey(seed), m, n, count, return_to_start=return_to_start
            )
        return cache[k]

    return make


def take(instances, i):
    """Instance ``i`` of a batch."""
    return jax.tree_util.tree_map(lambda x: x[i], instances)


def assert_valid_solution(solution, m, n):
    """Every area once, round-robin agents, corners and patterns in range."""
    area = np.asarray(solution.area)[..., :n]
    agent = np.asarray(solution.agent)[..., :n]
    assert np.all(np.sort(area, axis=-1) == np.arange(n))
    assert np.all(agent == np.arange(n) % m)
    assert np.all((np.asarray(solution.corner)[..., :n] >= 0) & (np.asarray(solution.corner)[..., :n] < 4))
    assert np.all((np.asarray(solution.pattern)[..., :n] >= 0) & (np.asarray(solution.pattern)[..., :n] < 2))
