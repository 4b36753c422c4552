"""Ruin-and-recreate kicks: ``refine.ruin.ruin_recreate`` and ``refine(kick="ruin")``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import generator, io, policies, problem, refine
from armata_jax.refine import mode_dp, ruin
from tests import reference


def _layout(instance, n, m):
    route_len = -(-n // m)
    t, real = mode_dp.slots(instance, route_len)
    routes = mode_dp.to_routes(jnp.arange(n, dtype=jnp.int32), t, real)
    return routes, jnp.sum(real.astype(jnp.int32), axis=-1), np.asarray(real)


@pytest.mark.parametrize("m,n,size,string", [(4, 22, 3, 4), (1, 5, 1, 8), (5, 12, 5, 8), (6, 4, 2, 3)])
def test_ruin_recreate_keeps_counts_and_touches_only_its_routes(m, n, size, string):
    instance = generator.generate(jax.random.PRNGKey(m * 100 + n), m, n)
    routes, lengths, real = _layout(instance, n, m)
    centre_d = problem.distance(instance.centers[:, None], instance.centers[None, :])
    kick = jax.jit(lambda r, k: ruin.ruin_recreate(instance, r, lengths, centre_d, k, size, string))
    changed = 0
    for seed in range(12):
        focus, rows = (np.asarray(a) for a in kick(routes, jax.random.PRNGKey(seed)))
        assert len(set(focus.tolist())) == size
        before = np.asarray(routes)
        after = before.copy()
        after[focus] = rows
        # Each focus route holds as many areas as before; together, the same areas.
        assert sorted(after[real].tolist()) == list(range(n))
        # Areas move only among the focus routes; the others and the unreal slots are untouched.
        assert sorted(after[focus][real[focus]].tolist()) == sorted(before[focus][real[focus]].tolist())
        others = np.setdiff1d(np.arange(m), focus)
        np.testing.assert_array_equal(after[others], before[others])
        np.testing.assert_array_equal(after[~real], before[~real])
        changed += int(np.any(after != before))
    assert changed > 0 or n <= 4


def test_focus_routes_are_the_nearest_to_the_seed():
    instance = generator.generate(jax.random.PRNGKey(3), 4, 20)
    routes, lengths, real = _layout(instance, 20, 4)
    centre_d = np.asarray(problem.distance(instance.centers[:, None], instance.centers[None, :]))
    seed = 7
    focus = np.asarray(ruin.focus_routes(routes, lengths, jnp.asarray(centre_d), jnp.asarray(seed), 2))
    nearest = [min(centre_d[seed, a] for a in np.asarray(routes)[r][real[r]]) for r in range(4)]
    assert focus.tolist() == np.argsort(nearest, kind="stable")[:2].tolist()


@pytest.fixture(scope="module")
def batch():
    instances = generator.generate_batch(jax.random.PRNGKey(11), 4, 26, 3)
    start = policies.solve_batch(instances, "nearest", jax.random.PRNGKey(0))
    return instances, start


def _costs(instances, solution):
    return np.asarray(jax.vmap(problem.evaluate)(instances, solution)[0], np.float64)


@pytest.mark.parametrize("objective", ["sum", "makespan"])
def test_ruin_kicks_stay_valid_exactly_priced_and_never_worse(batch, objective):
    instances, start = batch
    instances = problem.with_objective(instances, objective)
    plain = refine.refine(instances, start, 10)
    kicked = refine.refine(instances, start, 10, kicks=12, kick="ruin", key=jax.random.PRNGKey(5))
    io.validate_solutions(instances, kicked)
    again = refine.refine(instances, start, 10, kicks=12, kick="ruin", key=jax.random.PRNGKey(5))
    np.testing.assert_array_equal(np.asarray(again.area), np.asarray(kicked.area))
    for b in range(3):
        inst = jax.tree.map(lambda x: x[b], instances)
        one = jax.tree.map(lambda x: x[b], kicked)
        total, span = (float(v) for v in problem.evaluate(inst, one))
        assert total == pytest.approx(float(np.sum(reference.instance_costs(inst, one))), rel=1e-5)
        assert span == pytest.approx(reference.instance_makespan(inst, one), rel=1e-5)
        rank = reference.instance_rank(inst, one)
        for other in (plain, start):
            theirs = reference.instance_rank(inst, jax.tree.map(lambda x: x[b], other))
            assert tuple(np.round(rank, 4)) <= tuple(np.round(theirs, 4))
    if objective == "sum":  # on these maps the kicks find something the descent did not
        assert np.sum(_costs(instances, kicked)) < np.sum(_costs(instances, plain)) - 1e-4


def test_swap_kicks_remain_and_bad_knobs_are_refused(batch):
    instances, start = batch
    swapped = refine.refine(instances, start, 10, kicks=4, kick="swap")
    io.validate_solutions(instances, swapped)
    assert np.all(_costs(instances, swapped) <= _costs(instances, start) + 1e-5)
    with pytest.raises(ValueError, match="kick must be one of"):
        refine.refine(instances, start, 10, kicks=1, kick="shake")
    for knob in ("focus", "string"):
        with pytest.raises(ValueError, match=f"{knob} must be a positive int"):
            refine.refine(instances, start, 10, kicks=1, **{knob: 0})


@pytest.mark.parametrize("objective", ["sum", "makespan"])
def test_late_acceptance_takes_no_worse_or_better_than_long_ago(objective):
    accept = jax.jit(lambda *a: refine.search.late_acceptance(objective, *a))

    def rank(v):
        return jnp.asarray(v if objective == "sum" else [v, 10.0 - v], jnp.float32)

    past = jnp.stack([rank(5.0), rank(3.0), rank(9.0)])
    for step, current, result, taken in ((0, 4.0, 4.5, True),   # worse than now, better than 5 kicks ago
                                         (1, 2.0, 3.5, False),  # worse than now and than slot 1's 3
                                         (2, 2.0, 2.0, True),   # no worse than now
                                         (4, 2.0, 3.0, False),  # slot 1 again: only strictly better counts
                                         (5, 6.0, 8.0, True)):  # slot 2 holds 9
        take, after = accept(rank(current), rank(result), past, jnp.asarray(step))
        assert bool(take) == taken
        slot = step % 3
        np.testing.assert_array_equal(after[slot], rank(result if taken else current))
        np.testing.assert_array_equal(np.delete(np.asarray(after), slot, 0), np.delete(np.asarray(past), slot, 0))
    if objective == "makespan":  # the total breaks a tie of the makespans
        assert not bool(accept(jnp.asarray([2.0, 5.0]), jnp.asarray([2.0, 6.0]), past[:1] * 0, jnp.asarray(0))[0])
        assert bool(accept(jnp.asarray([2.0, 5.0]), jnp.asarray([2.0, 4.0]), past[:1] * 0, jnp.asarray(0))[0])


@pytest.mark.parametrize("objective", ["sum", "makespan"])
def test_late_acceptance_walks_stay_valid_deterministic_and_never_worse(batch, objective):
    instances, start = batch
    instances = problem.with_objective(instances, objective)
    plain = refine.refine(instances, start, 10)
    walked = refine.refine(instances, start, 10, kicks=16, history=4, key=jax.random.PRNGKey(5))
    io.validate_solutions(instances, walked)
    again = refine.refine(instances, start, 10, kicks=16, history=4, key=jax.random.PRNGKey(5))
    np.testing.assert_array_equal(np.asarray(again.area), np.asarray(walked.area))
    greedy_walk = refine.refine(instances, start, 10, kicks=16, key=jax.random.PRNGKey(5))
    assert np.any(np.asarray(walked.area) != np.asarray(greedy_walk.area))  # the walk goes elsewhere
    for b in range(3):
        inst = jax.tree.map(lambda x: x[b], instances)
        one = jax.tree.map(lambda x: x[b], walked)
        assert float(problem.evaluate(inst, one)[0]) == pytest.approx(
            float(np.sum(reference.instance_costs(inst, one))), rel=1e-5)
        rank = reference.instance_rank(inst, one)
        theirs = reference.instance_rank(inst, jax.tree.map(lambda x: x[b], plain))
        assert tuple(np.round(rank, 4)) <= tuple(np.round(theirs, 4))


def test_late_acceptance_knob_is_checked(batch):
    instances, start = batch
    with pytest.raises(ValueError, match="history must be >= 0"):
        refine.refine(instances, start, 10, kicks=1, history=-1)
    with pytest.raises(ValueError, match="history must be an int"):
        refine.refine(instances, start, 10, kicks=1, history=2.5)
    with pytest.raises(ValueError, match="history .* walks with kick='ruin'"):
        refine.refine(instances, start, 10, kicks=1, kick="swap", history=3)
