import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import env, generator, policies, problem
from armata_jax.rollout import rollout
from tests import reference
from tests.conftest import assert_valid_solution, take

# The test programs below compile without LLVM optimisation and fusion
# emitters (XLA:CPU): faster to compile, the same results up to rounding.
FAST_COMPILE = (
    {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}
    if jax.default_backend() == "cpu" else {}
)
fast_jit = functools.partial(jax.jit, compiler_options=FAST_COMPILE)

SIZES = [(1, 1), (3, 10), (4, 6), (5, 40), (7, 5)]  # n not a multiple of m, n < m
# Every map of this file, (m, n, count, seed) for generate_batch(PRNGKey(seed), m, n, count).
MAPS = [(m, n, 4, m * 100 + n) for m, n in SIZES] + [(3, 8, 2, 7), (2, 5, 1, 2), (2, 5, 1, 4), (3, 7, 2, 4)]


@functools.lru_cache(maxsize=None)
def _generated() -> dict:
    """The batches of :data:`MAPS`, unpadded, drawn by ONE compiled program
    (``generate_batch`` compiles once per size): ``generate_padded``, whose
    real part is ``generate``'s (``test_generator``), so each batch is
    ``generate_batch(PRNGKey(seed), m, n, count)``, the maps the conftest
    ``make_batch`` fixture gives."""
    keys = [jax.random.split(jax.random.PRNGKey(seed), count) for _, _, count, seed in MAPS]
    m = np.repeat([x[0] for x in MAPS], [x[2] for x in MAPS])
    n = np.repeat([x[1] for x in MAPS], [x[2] for x in MAPS])
    max_m, max_n = int(m.max()), int(n.max())
    gen = jax.jit(jax.vmap(lambda k, a, b: generator.generate_padded(k, a, b, max_m, max_n)))
    insts, ok = gen(jnp.concatenate(keys), jnp.asarray(m, jnp.int32), jnp.asarray(n, jnp.int32))
    assert bool(jnp.all(ok))
    host = jax.device_get(insts)  # cut on the host: eager slices compile one by one
    out, start = {}, 0
    for mm, nn, count, seed in MAPS:
        part = jax.tree_util.tree_map(lambda x: x[start:start + count], host)
        start += count
        out[mm, nn, count, seed] = problem.cut_instance(part, nn, mm)
    return out


def make_batch(m, n, count, seed, return_to_start=True) -> problem.Instance:
    """``generate_batch(PRNGKey(seed), m, n, count, return_to_start=...)`` for a
    size of :data:`MAPS`."""
    batch = _generated()[m, n, count, seed].replace(return_to_start=np.full((count,), return_to_start))
    return jax.tree_util.tree_map(jnp.asarray, batch)


@fast_jit
def random_rollouts(insts, keys):
    """The random policy on each instance: final states, their solutions, the
    closed-form agent costs of those and the rewards (one program per size)."""
    finals = jax.vmap(lambda i, k: rollout(i, policies.random_policy, k))(insts, keys)
    sol = jax.vmap(env.solution)(finals)
    closed = jax.vmap(problem.agent_costs)(insts, sol.area, sol.corner, sol.pattern)
    return finals, sol, closed, jax.vmap(env.reward)(finals)


@pytest.mark.parametrize("m,n", SIZES)
@pytest.mark.parametrize("rts", [True, False])
def test_step_cost_equals_closed_form_and_reference(m, n, rts):
    insts = make_batch(m, n, count=4, seed=m * 100 + n, return_to_start=rts)
    finals, sol, closed, reward = random_rollouts(insts, jax.random.split(jax.random.PRNGKey(1), 4))
    assert_valid_solution(sol, m, n)
    assert bool(jnp.all(finals.done))
    np.testing.assert_allclose(finals.agent_cost, closed, rtol=1e-5, atol=1e-6)
    for i in range(4):
        want = reference.solution_costs(
            insts.agents[i], insts.centers[i], insts.half_sizes[i], 0.01, rts,
            sol.area[i], sol.corner[i], sol.pattern[i],
        )
        np.testing.assert_allclose(finals.agent_cost[i], want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(reward, -closed.sum(-1), rtol=1e-5)


# Compiled once per input shape (eagerly every operation of a step compiles
# on its own, and every eager rollout compiles its scan again).
_step = fast_jit(env.step)
_evaluate = fast_jit(problem.evaluate)
_rollout = fast_jit(rollout, static_argnums=1)


def _replay(instance, sol, steps):
    state = env.reset(instance)
    for t in range(steps):
        state = _step(state, env.Action(sol.area[t], sol.corner[t], sol.pattern[t]))
    return state


@pytest.mark.parametrize("rts", [True, False])
def test_padded_and_unpadded_give_equal_costs(rts):
    m, n = 3, 8
    inst = take(make_batch(m, n, count=2, seed=7, return_to_start=rts), 0)
    padded = problem.pad_instance(inst, 13, 5)
    final = _rollout(inst, policies.random_policy, jax.random.PRNGKey(0))
    sol = env.solution(final)
    # The same decisions in the padded environment; a padded scan keeps stepping
    # past the end, which must change nothing.
    pad_final = _replay(padded, sol, n)
    assert bool(pad_final.done)
    later = _step(pad_final, env.Action(jnp.int32(9), jnp.int32(0), jnp.int32(0)))
    chex_equal = jax.tree_util.tree_map(lambda a, b: bool(jnp.all(a == b)), pad_final, later)
    assert all(jax.tree_util.tree_leaves(chex_equal))
    np.testing.assert_allclose(pad_final.agent_cost[:m], final.agent_cost, rtol=1e-6)
    np.testing.assert_array_equal(pad_final.agent_cost[m:], 0.0)
    np.testing.assert_allclose(env.total_cost(pad_final), env.total_cost(final), rtol=1e-6)
    pad_sol = env.solution(pad_final)
    np.testing.assert_allclose(
        _evaluate(padded, pad_sol), _evaluate(inst, sol), rtol=1e-6
    )
    # A deterministic policy scanned over the padded length picks the same actions.
    g = _rollout(inst, policies.nearest_policy, jax.random.PRNGKey(0))
    gp = _rollout(padded, policies.nearest_policy, jax.random.PRNGKey(0))
    np.testing.assert_array_equal(gp.area[:n], g.area)
    np.testing.assert_array_equal(gp.area[n:], -1)
    np.testing.assert_allclose(env.total_cost(gp), env.total_cost(g), rtol=1e-6)


def test_padded_areas_and_agents_are_never_chosen():
    inst = problem.pad_instance(take(make_batch(2, 5, count=1, seed=2), 0), 9, 4)
    state = env.reset(inst)
    np.testing.assert_array_equal(env.action_mask(state), [True] * 5 + [False] * 4)
    final = _rollout(inst, policies.random_policy, jax.random.PRNGKey(3))
    sol = env.solution(final)
    assert set(np.asarray(sol.area[:5]).tolist()) == set(range(5))
    assert np.all(np.asarray(sol.agent[:5]) < 2) and np.all(np.asarray(sol.agent[5:]) == -1)
    assert not bool(env.is_legal(state, env.Action(jnp.int32(6), jnp.int32(0), jnp.int32(0))))


def test_state_bookkeeping():
    inst = take(make_batch(2, 5, count=1, seed=4), 0)
    s = env.reset(inst)
    assert int(s.current_agent) == 0 and not bool(s.done)
    s = env.step(s, env.Action(jnp.int32(3), jnp.int32(1), jnp.int32(0)))
    s = env.step(s, env.Action(jnp.int32(0), jnp.int32(2), jnp.int32(1)))
    s = env.step(s, env.Action(jnp.int32(4), jnp.int32(0), jnp.int32(1)))
    assert int(s.current_agent) == 1 and int(s.step) == 3
    np.testing.assert_array_equal(s.first_area, [3, 0])
    np.testing.assert_array_equal(s.last_area, [4, 0])
    np.testing.assert_array_equal(s.assigned, [True, False, False, True, True])
    np.testing.assert_array_equal(s.area, [3, 0, 4, -1, -1])
    assert not bool(env.is_legal(s, env.Action(jnp.int32(3), jnp.int32(0), jnp.int32(0))))
    assert not bool(env.is_legal(s, env.Action(jnp.int32(1), jnp.int32(4), jnp.int32(0))))
    assert not bool(env.is_legal(s, env.Action(jnp.int32(1), jnp.int32(0), jnp.int32(2))))
    assert bool(env.is_legal(s, env.Action(jnp.int32(1), jnp.int32(3), jnp.int32(1))))
    # Agent 0's position is its last exit point.
    c = problem.corners(inst.centers[4], inst.half_sizes[4])
    lanes = problem.lane_count(inst.half_sizes[4], inst.swath)
    np.testing.assert_allclose(s.position[0], c[problem.exit_corner(0, 1, lanes)])


def test_jit_and_vmap_match_plain_calls():
    # The maps and the compiled batched rollout of the (3, 10) cost test.
    insts = make_batch(3, 10, count=4, seed=310)
    keys = jax.random.split(jax.random.PRNGKey(9), 4)
    plain = [rollout(take(insts, i), policies.random_policy, keys[i]) for i in range(4)]
    batched = random_rollouts(insts, keys)[0]
    for i in range(4):
        np.testing.assert_array_equal(batched.area[i], plain[i].area)
        np.testing.assert_allclose(batched.agent_cost[i], plain[i].agent_cost, rtol=1e-6)
    s0 = env.reset(take(insts, 0))
    a = env.Action(jnp.int32(2), jnp.int32(1), jnp.int32(1))
    np.testing.assert_allclose(jax.jit(env.step)(s0, a).agent_cost, env.step(s0, a).agent_cost)
    np.testing.assert_allclose(
        jax.jit(jax.vmap(problem.evaluate))(insts, jax.vmap(env.solution)(jax.tree_util.tree_map(lambda *x: jnp.stack(x), *plain)))[0],
        jnp.stack([env.total_cost(p) for p in plain]),
        rtol=1e-5,
    )


@fast_jit
@jax.vmap
def _scanned_observations(instance, act):
    def body(state, a):
        return env.step(state, a), env.observation(state)

    return jax.lax.scan(body, env.reset(instance), act)[1]


_trajectories = fast_jit(jax.vmap(env.trajectory))


@pytest.mark.parametrize("return_to_start", [True, False])
def test_trajectory_is_the_observations_of_an_env_step_scan(return_to_start):
    """``env.trajectory`` (all steps at once) equals ``env.observation`` of the
    states a sequential ``env.step`` scan visits, padded steps included."""
    m, n = 3, 7
    inst = problem.pad_instance(make_batch(m, n, 2, 4, return_to_start=return_to_start), 9, 5)
    rng = np.random.default_rng(0)
    area = np.full((2, 9), -1, np.int32)
    for b in range(2):
        area[b, :n] = rng.permutation(n)
    corner = np.where(area >= 0, rng.integers(0, 4, area.shape), -1).astype(np.int32)
    pattern = np.where(area >= 0, rng.integers(0, 2, area.shape), -1).astype(np.int32)
    actions = env.Action(jnp.asarray(area), jnp.asarray(corner), jnp.asarray(pattern))

    want = _scanned_observations(inst, actions)
    got = _trajectories(inst, actions)
    for field in ("mask", "step", "agent", "first", "last", "own", "done"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=field)
    np.testing.assert_allclose(got.position, want.position, rtol=0, atol=0)
    # The costs so far add the same decisions in another order (a prefix sum): equal to rounding.
    np.testing.assert_allclose(got.finish, want.finish, rtol=1e-6, atol=1e-6)
