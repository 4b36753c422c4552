import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import generator, policies, problem, refine
from tests.conftest import assert_valid_solution, take

# One padded batch of mixed sizes (n not a multiple of m, m = 1, n < m) shares
# one compiled refine program; MAX_N, MAX_M bound them all.
MIXED = [(1, 7), (3, 2), (4, 10), (5, 13), (3, 12), (2, 9), (5, 5), (4, 3), (1, 1)]
MAX_N, MAX_M = 16, 6
ROUNDS = 20


def _concat(trees):
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *trees)


@jax.jit
def _generate(keys, m, n):
    # generate_padded: one compiled generator for every size; the real part equals
    # generate(key, m, n) and the padding that of pad_instance.
    return jax.vmap(lambda k, a, b: generator.generate_padded(k, a, b, MAX_M, MAX_N)[0])(keys, m, n)


def _padded_batch(sizes, seed):
    keys = jnp.stack([jax.random.PRNGKey(seed + i) for i in range(len(sizes))])
    m, n = (jnp.array(v, jnp.int32) for v in zip(*sizes))
    return _generate(keys, m, n)


def _unpadded(insts, b, m, n):
    """Instance b of a padded batch cut to its real (m, n), as a batch of one."""
    inst = take(insts, b)
    inst = inst.replace(
        agents=inst.agents[:m], centers=inst.centers[:n], half_sizes=inst.half_sizes[:n],
        area_mask=inst.area_mask[:n], agent_mask=inst.agent_mask[:m],
    )
    return jax.tree.map(lambda x: x[None], inst)


_all_agent_costs = jax.jit(jax.vmap(problem.agent_costs, (None, None, 0, 0)))


_evaluate = jax.jit(jax.vmap(problem.evaluate))


def _costs(insts, sol):
    return np.asarray(_evaluate(insts, sol)[0])


def _with_rts(insts, rts):
    return insts.replace(return_to_start=jnp.full_like(insts.return_to_start, rts))


def _random_modes(sol, seed):
    kc, kp = jax.random.split(jax.random.PRNGKey(seed))
    real = sol.area >= 0
    corner = jnp.where(real, jax.random.randint(kc, sol.area.shape, 0, 4), -1)
    pattern = jnp.where(real, jax.random.randint(kp, sol.area.shape, 0, 2), -1)
    return sol.replace(corner=corner.astype(jnp.int32), pattern=pattern.astype(jnp.int32))


def _real_part(sol, b, n):
    return [np.asarray(x)[b, :n] for x in (sol.agent, sol.area, sol.corner, sol.pattern)]


# --------------------------------------------------------------------------
# Geometry and the mode DP
# --------------------------------------------------------------------------


def test_corner_reach_is_symmetric():
    # r = 0.01, 0.015, 0.02, 0.025: L = 2, 3, 4, 5 lanes (even and odd).
    inst = problem.make_instance(
        [[0.05, 0.05]], [[0.2, 0.2], [0.4, 0.4], [0.6, 0.6], [0.8, 0.8]], [0.01, 0.015, 0.02, 0.025]
    )
    reach = np.asarray(refine._geometry(inst).reach)
    np.testing.assert_array_equal(reach, np.swapaxes(reach, 1, 2))  # reversed pieces are transposes
    np.testing.assert_array_equal(np.sum(reach == 0, axis=-1), [[2] * 4, [1] * 4, [2] * 4, [1] * 4])


def _brute_force_agent_costs(inst, sol, m, n):
    """(m,) each agent's cheapest tour over all 8^k modes of its k areas, others fixed."""
    best = []
    for a in range(m):
        steps = np.arange(a, n, m)
        modes = np.array(list(itertools.product(range(8), repeat=len(steps))), np.int32)
        corner = np.tile(np.asarray(sol.corner), (len(modes), 1))
        pattern = np.tile(np.asarray(sol.pattern), (len(modes), 1))
        corner[:, steps], pattern[:, steps] = modes // 2, modes % 2
        costs = _all_agent_costs(inst, sol.area, corner, pattern)
        best.append(float(jnp.min(costs[:, a])))
    return np.array(best)


@pytest.mark.parametrize("rts", [True, False])
def test_refine_modes_equals_brute_force(rts):
    # Routes of 1..4 areas, padded, and uneven routes (n not a multiple of m).
    sizes = [(1, 1), (1, 2), (1, 3), (1, 4), (2, 7), (3, 5), (3, 7)]
    insts = _with_rts(_padded_batch(sizes, seed=100), rts)
    sol = _random_modes(policies.solve_batch(insts, "random", jax.random.PRNGKey(1)), seed=2)
    out = refine.refine_modes(insts, sol)
    for b, (m, n) in enumerate(sizes):
        inst, before, after = take(insts, b), take(sol, b), take(out, b)
        want = _brute_force_agent_costs(inst, before, m, n)
        got = np.asarray(problem.agent_costs(inst, after.area, after.corner, after.pattern))[:m]
        old = np.asarray(problem.agent_costs(inst, before.area, before.corner, before.pattern))[:m]
        np.testing.assert_allclose(got, want, rtol=2e-6)
        assert np.all(got <= old)
        np.testing.assert_array_equal(np.asarray(after.area), np.asarray(before.area))


def test_route_dp_cost_equals_brute_force():
    insts = _padded_batch([(1, 4)], seed=7)
    inst = take(insts, 0)
    geom = refine._geometry(inst)
    order = jnp.array([2, 0, 3, 1], jnp.int32)
    route = jnp.concatenate([order, jnp.zeros(3, jnp.int32)])  # K = 7, 4 real slots
    real = jnp.arange(7) < 4
    none = jnp.full((MAX_N - 4,), -1, jnp.int32)
    sol = problem.Solution(
        jnp.concatenate([jnp.zeros(4, jnp.int32), none]), jnp.concatenate([order, none]),
        jnp.concatenate([jnp.zeros(4, jnp.int32), none]), jnp.concatenate([jnp.zeros(4, jnp.int32), none]),
    )
    for rts in (True, False):
        inst_r = inst.replace(return_to_start=jnp.asarray(rts))
        cost, modes = jax.jit(refine._route_modes)(geom, inst.agents[0], inst_r.return_to_start, route, real)
        want = _brute_force_agent_costs(inst_r, sol, 1, 4)[0]
        np.testing.assert_allclose(float(cost), want, rtol=2e-6)
        at_modes = problem.agent_costs(inst_r, order, modes[:4] // 2, modes[:4] % 2)[0]
        np.testing.assert_allclose(float(at_modes), want, rtol=2e-6)


# --------------------------------------------------------------------------
# Exact pricing of the local-search moves
# --------------------------------------------------------------------------


@jax.jit
def _pricing(inst, row, length):
    """Priced and DP-recomputed flight costs of every intra-route move and every replacement."""
    geom = refine._geometry(inst)
    start, rts = inst.agents[0], inst.return_to_start
    k, n = row.shape[0], inst.half_sizes.shape[0]
    moves = refine._move_table(k, 16)
    tab = refine._route_tables(geom, start, rts, row, length)
    real = jnp.arange(k) < length

    def flights(r):
        cost, _ = refine._route_modes(geom, start, rts, r, real)
        return cost - jnp.sum(jnp.where(real, geom.scan[r], 0.0))

    rows = jax.vmap(refine._moved_order, (None, 0, 0, 0, 0))(row, moves.U, moves.E, moves.G, moves.R)
    intra = (refine._intra_costs(tab, moves, length), jax.vmap(flights)(rows), rows)

    # Exchange half-moves: node u leaves, area y enters at the best gap g.
    node = jnp.repeat(jnp.arange(1, k + 1), n)
    area = jnp.tile(jnp.arange(n), k)
    tabs = jax.tree.map(lambda x: x[None], tab)
    ins = refine._insertions(tabs, geom)
    zeros = jnp.zeros_like(node)
    priced_x, gap = refine._exchange_costs(ins, zeros, node, area, jnp.full_like(node, length))

    def exchanged(u, a, g):
        return flights(refine._moved_order(row.at[u - 1].set(a), u, u, g, 0))

    gaps = jnp.arange(k + 1)
    every = jax.vmap(lambda u, a: jax.vmap(lambda g: exchanged(u, a, g))(gaps))(node, area)  # (k n, k+1)
    possible = (gaps[None, :] <= length) & (gaps[None, :] != node[:, None])
    exact_x = jnp.min(jnp.where(possible, every, jnp.inf), axis=-1)
    at_gap = jax.vmap(exchanged)(node, area, gap)
    return intra, (priced_x, exact_x, at_gap, node, area), (tab.cost, flights(row))


@pytest.mark.parametrize("rts", [True, False])
@pytest.mark.parametrize("length", [7, 5, 1])
def test_moves_are_priced_exactly(rts, length):
    inst = take(_padded_batch([(1, 10)], seed=3), 0).replace(return_to_start=jnp.asarray(rts))
    row = jnp.array([4, 9, 1, 7, 0, 5, 2], jnp.int32)
    (priced, exact, rows), (rep, rep_exact, at_gap, node, area), (cost, cost_exact) = _pricing(
        inst, row, jnp.asarray(length)
    )
    np.testing.assert_allclose(float(cost), float(cost_exact), rtol=1e-5, atol=1e-6)
    valid = refine._move_table(7, 16).need <= length
    assert np.all(np.isinf(np.asarray(priced)[~valid]))
    np.testing.assert_allclose(np.asarray(priced)[valid], np.asarray(exact)[valid], rtol=1e-5, atol=1e-6)
    rows = np.asarray(rows)[valid]
    assert np.all(np.sort(rows[:, :length], axis=-1) == np.sort(np.asarray(row)[:length]))
    assert np.all(rows[:, length:] == np.asarray(row)[length:])
    if length == 7:  # every reversal and every single-area relocation is a candidate
        assert len({tuple(r) for r in rows}) >= 7 * 6 // 2 + 6 * 6
    outside = ~np.isin(np.asarray(area), np.asarray(row)[:length]) & (np.asarray(node) <= length)
    np.testing.assert_allclose(np.asarray(rep)[outside], np.asarray(rep_exact)[outside], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(at_gap)[outside], np.asarray(rep)[outside], rtol=1e-5, atol=1e-6)


# --------------------------------------------------------------------------
# refine_modes and refine on a mixed padded batch
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mixed():
    insts = _padded_batch(MIXED, seed=200)
    sols = {
        "random": policies.solve_batch(insts, "random", jax.random.PRNGKey(5)),
        "greedy": policies.solve_batch(insts, "greedy", jax.random.PRNGKey(5)),
    }
    # Both policies in one refine call: one compiled program for the module.
    both = _concat([sols["random"], sols["greedy"]])
    insts2 = _concat([insts, insts])
    modes = refine.refine_modes(insts2, both)
    searched = refine.refine(insts2, both, ROUNDS)
    return dict(insts=insts2, input=both, modes=modes, searched=searched)


def test_outputs_are_valid_and_keep_padding(mixed):
    for key in ("modes", "searched"):
        out = mixed[key]
        for b, (m, n) in enumerate(MIXED * 2):
            sol = take(out, b)
            assert_valid_solution(sol, m, n)
            for field in ("agent", "area", "corner", "pattern"):  # padded decisions untouched
                np.testing.assert_array_equal(
                    np.asarray(getattr(sol, field))[n:], np.asarray(getattr(take(mixed["input"], b), field))[n:]
                )


def test_never_worse(mixed):
    before = _costs(mixed["insts"], mixed["input"])
    modes = _costs(mixed["insts"], mixed["modes"])
    searched = _costs(mixed["insts"], mixed["searched"])
    assert np.all(modes <= before)
    assert np.all(searched <= before)
    assert np.all(searched <= modes + 1e-5 * modes)


def test_local_search_improves_random_solutions(mixed):
    half = len(MIXED)
    before = _costs(mixed["insts"], mixed["input"])[:half]
    modes = _costs(mixed["insts"], mixed["modes"])[:half]
    searched = _costs(mixed["insts"], mixed["searched"])[:half]
    assert searched.mean() < 0.85 * modes.mean() and modes.mean() < before.mean()
    multi = np.array([n > 3 for _, n in MIXED])  # more than one order possible
    assert np.all(searched[multi] < before[multi])


def test_identity_when_nothing_improves(mixed):
    insts = mixed["insts"]
    again = refine.refine_modes(insts, mixed["modes"])
    for field in ("area", "corner", "pattern"):
        np.testing.assert_array_equal(getattr(again, field), getattr(mixed["modes"], field))
    # rounds = 0 is refine_modes with the input as the fallback.
    zero = refine.refine(insts, mixed["input"], 0)
    for field in ("area", "corner", "pattern"):
        np.testing.assert_array_equal(getattr(zero, field), getattr(mixed["modes"], field))


def test_padded_equals_unpadded(mixed):
    for b in (MIXED.index((4, 10)),):  # n not a multiple of m; one size, one more compile
        m, n = (MIXED * 2)[b]
        inst = _unpadded(mixed["insts"], b, m, n)
        repadded = problem.pad_instance(inst, MAX_N, MAX_M)
        for got, want in zip(jax.tree.leaves(repadded), jax.tree.leaves(mixed["insts"])):
            np.testing.assert_array_equal(got[0], want[b])
        sol = jax.tree.map(lambda x: x[b : b + 1, :n], mixed["input"])
        for key, fn in (("modes", refine.refine_modes), ("searched", lambda i, s: refine.refine(i, s, ROUNDS))):
            small = fn(inst, sol)
            for got, want in zip(_real_part(small, 0, n), _real_part(mixed[key], b, n)):
                np.testing.assert_array_equal(got, want)


def test_batching_and_jit_consistency(mixed):
    insts, sol = mixed["insts"], mixed["input"]
    perm = np.random.default_rng(0).permutation(insts.half_sizes.shape[0])
    shuffled = refine.refine(jax.tree.map(lambda x: x[perm], insts), jax.tree.map(lambda x: x[perm], sol), ROUNDS)
    for field in ("area", "corner", "pattern"):
        np.testing.assert_array_equal(getattr(shuffled, field), np.asarray(getattr(mixed["searched"], field))[perm])
    # Under an outer jit the route length falls back to N: longer padded routes, same result.
    jitted = jax.jit(refine.refine_modes)(insts, sol)
    one = refine.refine_modes(jax.tree.map(lambda x: x[3:4], insts), jax.tree.map(lambda x: x[3:4], sol))
    for field in ("area", "corner", "pattern"):
        np.testing.assert_array_equal(getattr(jitted, field), getattr(mixed["modes"], field))
        np.testing.assert_array_equal(getattr(one, field)[0], getattr(mixed["modes"], field)[3])


def test_single_slot_routes_have_no_moves():
    # K = 1 keeps one impossible candidate so that every shape stays non-empty.
    moves = refine._move_table(1, 16)
    assert moves.need.shape == (1,) and moves.need[0] > 1
