"""``refine`` under the ``"makespan"`` objective: lexicographic (makespan, then
total length) rounds, kicks and budgets; the ``"sum"`` search reads no ``ready``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import generator, io, policies, problem, refine
from armata_jax.refine import search
from tests import reference
from tests.conftest import assert_valid_solution, take

M, N, B = 4, 18, 8  # n % m != 0: routes of different lengths
ROUNDS = 10
_evaluate = jax.jit(jax.vmap(problem.evaluate))


def _with_ready(instances):
    """The maps with random ready times in [0, 1) on the second half (the first keep 0)."""
    ready = jax.random.uniform(jax.random.PRNGKey(11), instances.ready.shape, instances.ready.dtype)
    return instances.replace(ready=jnp.where(jnp.arange(B)[:, None] >= B // 2, ready, 0.0))


def _ranks(instances, solution):
    """(B, 2) float64 (makespan, total) of each map's plan, as problem.evaluate computes them."""
    total, span = (np.asarray(x, np.float64) for x in _evaluate(instances, solution))
    return np.stack([span, total], axis=-1)


def _lex_less(a, b):
    """(B,) bool: rank ``a`` strictly before ``b`` (rows of (makespan, total))."""
    return (a[:, 0] < b[:, 0]) | ((a[:, 0] == b[:, 0]) & (a[:, 1] < b[:, 1]))


@pytest.fixture(scope="module")
def maps():
    base = _with_ready(generator.generate_batch(jax.random.PRNGKey(3), M, N, B))
    span = problem.with_objective(base, "makespan")
    start = policies.solve_batch(base, "nearest", jax.random.PRNGKey(0))
    return dict(sum=base, makespan=span, start=start,
                refined=refine.refine(span, start, ROUNDS), refined_sum=refine.refine(base, start, ROUNDS))


def test_plans_are_valid_and_the_makespan_is_the_reference(maps):
    instances, solution = maps["makespan"], maps["refined"]
    io.validate_solutions(instances, solution)
    assert_valid_solution(solution, M, N)  # also: every agent keeps its count
    spans = _ranks(instances, solution)[:, 0]
    for b in range(B):
        want = reference.instance_makespan(take(instances, b), take(solution, b))
        np.testing.assert_allclose(spans[b], want, rtol=1e-5)


def test_never_worse_and_mostly_strictly_better(maps):
    before, after = _ranks(maps["makespan"], maps["start"]), _ranks(maps["makespan"], maps["refined"])
    assert not np.any(_lex_less(before, after))
    better = _lex_less(after, before)
    assert better.sum() >= B - 1, (before, after)
    assert np.all(after[:, 0] < before[:, 0] + 1e-6)


def test_makespan_lower_than_under_sum(maps):
    span = _ranks(maps["makespan"], maps["refined"])
    by_sum = _ranks(maps["makespan"], maps["refined_sum"])  # the same plans' makespans, searched for the total
    assert span[:, 0].mean() < 0.97 * by_sum[:, 0].mean()
    # The sum search's total is the lower one: each objective wins its own figure.
    assert by_sum[:, 1].mean() < span[:, 1].mean()


def test_sum_search_reads_no_ready(maps):
    # Under "sum" ready counts in no figure the search compares: the same plans
    # with every agent free at 0, bit for bit.
    idle = maps["sum"].replace(ready=jnp.zeros_like(maps["sum"].ready))
    plain = refine.refine(idle, maps["start"], ROUNDS)
    for field in ("area", "corner", "pattern"):
        np.testing.assert_array_equal(np.asarray(getattr(plain, field)), np.asarray(getattr(maps["refined_sum"], field)))


def test_kicks_and_budget_never_worse(maps):
    instances, start = maps["makespan"], maps["start"]
    before, plain = _ranks(instances, start), _ranks(instances, maps["refined"])
    refine.refine_within(instances, start, 0.0)  # compile outside the budget
    # Ended by max_kicks, not the clock: the descent and 3 kicks on every map.
    kicked, kicks = refine.refine_within(instances, start, 30.0, ROUNDS, max_kicks=3, key=jax.random.PRNGKey(1))
    io.validate_solutions(instances, kicked)
    np.testing.assert_array_equal(kicks, 3)
    kicked = _ranks(instances, kicked)
    # Kicks keep the best of their descents, the first of which is plain refine's.
    assert np.all(kicked[:, 0] <= plain[:, 0] + 1e-5)
    assert kicked[:, 0].mean() <= plain[:, 0].mean()

    within, kicks = refine.refine_within(instances, start, 0.1, key=jax.random.PRNGKey(2))
    io.validate_solutions(instances, within)
    assert kicks.shape == (B,) and np.all(kicks >= 0)
    within = _ranks(instances, within)
    assert not np.any(_lex_less(before, within))
    assert np.all(_lex_less(within, before))


def test_one_reducing_move_first_then_moves_below_its_makespan():
    # Routes end at 10, 9 and 5; candidates (routes, new ends, total gain):
    finish = jnp.array([10.0, 9.0, 5.0, -jnp.inf])  # the last agent is padding
    r1 = jnp.array([0, 0, 2, 2, 1])
    r2 = jnp.array([0, 1, 2, 2, 1])
    new1 = jnp.array([8.0, 7.0, 8.0, 4.5, 8.5])
    new2 = jnp.array([8.0, 7.5, 8.0, 4.5, 8.5])
    gain = jnp.array([2.0, -1.0, 1.0, 0.5, 0.5])
    cost = jnp.array([9.0, 8.0, 4.0, 0.0])
    pick = jax.jit(search._pick_makespan)
    chosen = np.asarray(pick(gain, r1, r2, cost, new1, new2, finish))
    # The exchange of routes 0 and 1 leaves the makespan at 7.5 (route 0's own
    # move only at 9), though it lengthens the total; then route 2 may gain
    # only by ending before 7.5, and route 1 is taken.
    np.testing.assert_array_equal(chosen, [False, True, False, True, False])
    # With no reducing move, moves that save length and keep below the makespan.
    chosen = np.asarray(pick(gain, r1, r2, cost, new1.at[:2].set(11.0), new2.at[:2].set(11.0), finish))
    np.testing.assert_array_equal(chosen, [False, False, True, False, True])
