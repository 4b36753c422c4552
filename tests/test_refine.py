import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import generator, policies, problem, refine
from armata_jax.refine import mode_dp, moves, ruin, search
from tests.conftest import assert_valid_solution, take

# Every batch here has 9 instances padded to (MAX_N, MAX_M) and route length 7,
# so the generator, the policies and refine_modes compile once for the module.
# MIXED: n not a multiple of m, m = 1, n < m, a single area.
MIXED = [(1, 7), (3, 2), (4, 10), (5, 13), (3, 12), (2, 9), (5, 5), (4, 3), (1, 1)]
# BRUTE: routes of 1..4 areas (<= 8^4 mode assignments each), some uneven.
BRUTE = [(1, 1), (1, 2), (1, 3), (1, 4), (2, 7), (3, 5), (3, 7), (2, 8), (4, 13)]
MAX_N, MAX_M, ROUTE_LEN = 16, 6, 7
ROUNDS = 20
CHUNK = 4  # vmapped chunks of 4 instances (and a remainder of 2) in the consistency test
FIELDS = ("agent", "area", "corner", "pattern")

# The tests' own pricing and brute-force programs compile without LLVM
# optimisation and fusion emitters (XLA:CPU): several times faster, the same
# results up to rounding (see tests/test_train.py). The maps, the costs that
# "never costlier" is measured with, refine and the policies compile as they
# ship (bit-exact comparisons).
FAST_COMPILE = (
    {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}
    if jax.default_backend() == "cpu" else {}
)
fast_jit = functools.partial(jax.jit, compiler_options=FAST_COMPILE)


def _concat(trees):
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *trees)


@jax.jit
def _generate(keys, m, n):
    # generate_padded: one compiled generator for every size; the real part equals
    # generate(key, m, n) and the padding that of pad_instance (checked below).
    return jax.vmap(lambda k, a, b: generator.generate_padded(k, a, b, MAX_M, MAX_N)[0])(keys, m, n)


@functools.lru_cache(maxsize=None)
def _padded_batch(sizes, seed):
    keys = jnp.stack([jax.random.PRNGKey(seed + i) for i in range(len(sizes))])
    m, n = (jnp.array(v, jnp.int32) for v in zip(*sizes))
    return _generate(keys, m, n)


def _unpadded(insts, b, m, n):
    """Instance b of a padded batch cut to its real (m, n), as a batch of one."""
    inst = take(insts, b)
    inst = problem.cut_instance(inst, n, m)
    return jax.tree.map(lambda x: x[None], inst)


_all_agent_costs = fast_jit(jax.vmap(problem.agent_costs, (None, None, 0, 0)))
_agent_costs = jax.jit(problem.agent_costs)  # eagerly every op compiles on its own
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


def _homes_apart(inst, apart):
    """``inst`` with each home mirrored through the map's centre (``apart``), else as it is."""
    return inst.replace(homes=1.0 - inst.agents) if apart else inst


def _assert_same(a, b, fields=FIELDS):
    for field in fields:
        np.testing.assert_array_equal(np.asarray(getattr(a, field)), np.asarray(getattr(b, field)))


# --------------------------------------------------------------------------
# Geometry and the mode DP
# --------------------------------------------------------------------------


def test_corner_reach_is_symmetric():
    # r = 0.01, 0.015, 0.02, 0.025: L = 2, 3, 4, 5 lanes (even and odd).
    inst = problem.make_instance(
        [[0.05, 0.05]], [[0.2, 0.2], [0.4, 0.4], [0.6, 0.6], [0.8, 0.8]], [0.01, 0.015, 0.02, 0.025]
    )
    reach = np.asarray(mode_dp.geometry(inst).reach)
    np.testing.assert_array_equal(reach, np.swapaxes(reach, 1, 2))  # reversed pieces are transposes
    np.testing.assert_array_equal(np.sum(reach == 0, axis=-1), [[2] * 4, [1] * 4, [2] * 4, [1] * 4])


def _agent_cost_over_modes(inst, sol, agent, steps):
    """Agent ``agent``'s tour length under every assignment of the 8 modes to
    the decisions ``steps`` (the others as in ``sol``), in itertools.product order."""
    modes = np.array(list(itertools.product(range(8), repeat=len(steps))), np.int32)
    modes = modes.reshape(len(modes), len(steps))  # one empty assignment when steps is empty
    corner = np.tile(np.asarray(sol.corner), (len(modes), 1))
    pattern = np.tile(np.asarray(sol.pattern), (len(modes), 1))
    corner[:, steps], pattern[:, steps] = modes // 2, modes % 2
    return np.asarray(_all_agent_costs(inst, sol.area, corner, pattern))[:, agent]


def _brute_force_agent_costs(inst, sol, m, n):
    """(m,) each agent's cheapest tour over all 8^k modes of its k areas, others fixed."""
    return np.array([float(np.min(_agent_cost_over_modes(inst, sol, a, np.arange(a, n, m)))) for a in range(m)])


def _brute_force_regret(inst, sol, m, n):
    """(n, 8) per decision: the agent's cheapest tour with its earlier modes as
    in ``sol``, mode x at this decision and any later ones, less the same
    minimised over x."""
    out = np.zeros((n, 8))
    for a in range(m):
        steps = np.arange(a, n, m)
        for i, t in enumerate(steps):
            # Rows x * 8^k + tail: mode x at t, then each tail of the k later decisions.
            costs = _agent_cost_over_modes(inst, sol, a, steps[i:]).reshape(8, -1)
            best = costs.min(axis=1)
            out[t] = best - best.min()
    return out


@pytest.mark.parametrize("rts", [True, False])
def test_mode_regret_equals_brute_force(rts):
    insts = _with_rts(_padded_batch(tuple(BRUTE), 100), rts)
    sol = _random_modes(policies.solve_batch(insts, "random", jax.random.PRNGKey(1)), seed=3)
    regret = fast_jit(jax.vmap(lambda i, s: mode_dp.mode_regret_one(i, s, ROUTE_LEN)))(insts, sol)
    for b, (m, n) in enumerate(BRUTE[4:7], start=4):  # routes of 2-4 areas, some uneven
        want = _brute_force_regret(take(insts, b), take(sol, b), m, n)
        got = np.asarray(regret[b])
        np.testing.assert_allclose(got[:n], want, rtol=1e-5, atol=2e-6)
        np.testing.assert_array_equal(got[n:], 0.0)
        assert np.all(got >= 0) and np.all(got[:n].min(axis=1) == 0)


@pytest.mark.parametrize("rts", [True, False])
def test_refine_modes_equals_brute_force(rts):
    insts = _with_rts(_padded_batch(tuple(BRUTE), 100), rts)
    sol = _random_modes(policies.solve_batch(insts, "random", jax.random.PRNGKey(1)), seed=2)
    out = refine.refine_modes(insts, sol, route_len=ROUTE_LEN)  # longer than needed: padded routes
    for b, (m, n) in enumerate(BRUTE):
        inst, before, after = take(insts, b), take(sol, b), take(out, b)
        want = _brute_force_agent_costs(inst, before, m, n)
        got = np.asarray(_agent_costs(inst, after.area, after.corner, after.pattern))[:m]
        old = np.asarray(_agent_costs(inst, before.area, before.corner, before.pattern))[:m]
        np.testing.assert_allclose(got, want, rtol=2e-6)
        assert np.all(got <= old)
        _assert_same(after, before, ("agent", "area"))


def test_route_dp_cost_equals_brute_force():
    b = BRUTE.index((1, 4))
    inst = take(_padded_batch(tuple(BRUTE), 100), b)
    geom = mode_dp.geometry(inst)
    order = jnp.array([2, 0, 3, 1], jnp.int32)
    route = jnp.concatenate([order, jnp.zeros(3, jnp.int32)])  # K = 7, 4 real slots
    real = jnp.arange(7) < 4
    none = jnp.full((MAX_N - 4,), -1, jnp.int32)
    zeros = jnp.concatenate([jnp.zeros(4, jnp.int32), none])
    sol = problem.Solution(zeros, jnp.concatenate([order, none]), zeros, zeros)
    dp = fast_jit(mode_dp.route_modes)
    for rts in (True, False):
        inst_r = inst.replace(return_to_start=jnp.asarray(rts))
        cost, modes = dp(geom, inst.agents[0], inst_r.return_to_start, route, real)
        want = _brute_force_agent_costs(inst_r, sol, 1, 4)[0]
        np.testing.assert_allclose(float(cost), want, rtol=2e-6)
        at_modes = _agent_costs(inst_r, order, modes[:4] // 2, modes[:4] % 2)[0]
        np.testing.assert_allclose(float(at_modes), want, rtol=2e-6)


# --------------------------------------------------------------------------
# Exact pricing of the local-search moves
# --------------------------------------------------------------------------


@fast_jit
def _pricing(inst, row, length):
    """Priced and DP-recomputed flight costs of every intra-route move and every
    exchange half-move (a node leaves, an area enters at the best gap)."""
    geom = mode_dp.geometry(inst)
    start, rts, home = inst.agents[0], inst.return_to_start, inst.homes[0]
    k, n = row.shape[0], inst.half_sizes.shape[0]
    table = moves.move_table(k, 16)
    tab = moves.route_tables(geom, start, rts, row, length, home)
    real = jnp.arange(k) < length

    def flights(r):
        cost, _ = mode_dp.route_modes(geom, start, rts, r, real, home)
        return cost - jnp.sum(jnp.where(real, geom.scan[r], 0.0))

    rows = jax.vmap(moves.moved_order, (None, 0, 0, 0, 0))(row, table.first, table.last, table.gap, table.reverse)
    intra = (moves.intra_costs(tab, table, length), jax.vmap(flights)(rows), rows)

    node = jnp.repeat(jnp.arange(1, k + 1), n)
    area = jnp.tile(jnp.arange(n), k)
    tabs = jax.tree.map(lambda x: x[None], tab)
    ins = moves.insertions(tabs, geom, jnp.arange(n)[None])  # pool: every area
    zeros = jnp.zeros_like(node)
    priced_x, gap = moves.exchange_costs(tabs, geom, ins, zeros, node, area, area, jnp.full_like(node, length))

    def exchanged(u, a, g):
        return flights(moves.moved_order(row.at[u - 1].set(a), u, u, g, 0))

    gaps = jnp.arange(k + 1)
    every = jax.vmap(lambda u, a: jax.vmap(lambda g: exchanged(u, a, g))(gaps))(node, area)  # (k n, k+1)
    possible = (gaps[None, :] <= length) & (gaps[None, :] != node[:, None])  # g = u is in place too
    exact_x = jnp.min(jnp.where(possible, every, jnp.inf), axis=-1)
    at_gap = jax.vmap(exchanged)(node, area, gap)
    return intra, (priced_x, exact_x, at_gap, node, area), (tab.cost, flights(row))


def _all_reversals_and_relocations(row, length):
    """Every order one 2-opt reversal or one single-area relocation away from ``row[:length]``."""
    r = list(row[:length])
    out = set()
    for u, v in itertools.combinations(range(length), 2):
        out.add(tuple(r[:u] + r[u : v + 1][::-1] + r[v + 1 :]))
    for u in range(length):
        rest = r[:u] + r[u + 1 :]
        for g in range(length):
            out.add(tuple(rest[:g] + [r[u]] + rest[g:]))
    return out


@pytest.mark.parametrize("apart", [False, True])
@pytest.mark.parametrize("rts", [True, False])
@pytest.mark.parametrize("length", [7, 5, 1])
def test_moves_are_priced_exactly(rts, length, apart):
    b = MIXED.index((4, 10))  # only its 10 areas and first agent are used
    inst = _homes_apart(take(_padded_batch(tuple(MIXED), 200), b).replace(return_to_start=jnp.asarray(rts)), apart)
    row = np.array([4, 9, 1, 7, 0, 5, 2], np.int32)
    (priced, exact, rows), (rep, rep_exact, at_gap, node, area), (cost, cost_exact) = _pricing(
        inst, jnp.asarray(row), jnp.asarray(length)
    )
    np.testing.assert_allclose(float(cost), float(cost_exact), rtol=1e-5, atol=1e-6)
    valid = moves.move_table(7, 16).min_length <= length
    assert np.all(np.isinf(np.asarray(priced)[~valid]))
    np.testing.assert_allclose(np.asarray(priced)[valid], np.asarray(exact)[valid], rtol=1e-5, atol=1e-6)
    rows = np.asarray(rows)[valid]
    assert np.all(np.sort(rows[:, :length], axis=-1) == np.sort(row[:length]))
    assert np.all(rows[:, length:] == row[length:])
    assert _all_reversals_and_relocations(row, length) - {tuple(r) for r in rows[:, :length]} <= {
        tuple(row[:length])
    }
    real_area = np.arange(MAX_N) < 10
    outside = ~np.isin(np.asarray(area), row[:length]) & (np.asarray(node) <= length) & real_area[np.asarray(area)]
    np.testing.assert_allclose(np.asarray(rep)[outside], np.asarray(rep_exact)[outside], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(at_gap)[outside], np.asarray(rep)[outside], rtol=1e-5, atol=1e-6)


@fast_jit
def _segment_pricing(inst, routes, lengths):
    """Every equal-length segment exchange between routes 0 and 1 of ``inst``
    (agents 0 and 1), each half priced by ``segment_costs`` and by the mode DP,
    and ``segment_exchanges`` with every area a partner of every other."""
    geom = mode_dp.geometry(inst)
    k, n = routes.shape[1], inst.half_sizes.shape[0]
    tabs = jax.vmap(moves.route_tables, (None, 0, None, 0, 0, 0))(
        geom, inst.agents[:2], inst.return_to_start, routes, lengths, inst.homes[:2])
    real = jnp.arange(k)[None, :] < lengths[:, None]

    def flights(r, row):
        cost, _ = mode_dp.route_modes(geom, inst.agents[r], inst.return_to_start, row, real[r], inst.homes[r])
        return cost - jnp.sum(jnp.where(real[r], geom.scan[row], 0.0))

    # One half: nodes a..a+l-1 of route r take nodes c..c+l-1 of the other route.
    combos = np.array([(r, a, c, l, back) for r in (0, 1) for l in (1, 2, 3) for a in range(1, k + 1)
                       for c in range(1, k + 1) for back in (0, 1)], np.int32)
    r, a, c, l, back = (jnp.asarray(col) for col in combos.T)
    donor = 1 - r
    forwards, backwards = moves.segment_costs(tabs, r, a, a + l - 1, donor, c, c + l - 1)
    priced = jnp.where(back == 1, backwards, forwards)

    def exact(r, a, c, l, back):
        span = jnp.arange(3)
        take = jnp.where(back == 1, c - 1 + l - 1 - span, c - 1 + span)
        put = routes[1 - r, jnp.clip(take, 0, k - 1)]
        row = routes[r].at[jnp.where(span < l, a - 1 + span, k)].set(put, mode="drop")
        return flights(r, row)

    possible = (a + l - 1 <= lengths[r]) & (c + l - 1 <= lengths[donor])
    seg = moves.segment_exchanges(tabs, routes, lengths, problem.nearest_areas(
        inst.centers, inst.area_mask, n - 1)[0])
    return (priced, jax.vmap(exact)(r, a, c, l, back), possible, combos), seg, tabs.cost


@pytest.mark.parametrize("rts", [True, False])
@pytest.mark.parametrize("lengths", [(5, 5), (7, 3), (2, 1)])
@pytest.mark.parametrize("apart", [False, True])
def test_segment_exchanges_are_priced_exactly(rts, lengths, apart):
    b = MIXED.index((4, 10))  # its 10 areas and first two agents
    inst = _homes_apart(take(_padded_batch(tuple(MIXED), 200), b).replace(return_to_start=jnp.asarray(rts)), apart)
    lx, ly = lengths
    order = np.array([4, 9, 1, 7, 0, 5, 2, 8, 3, 6], np.int32)
    routes = np.zeros((2, 7), np.int32)  # unreal slots hold area 0: never read
    routes[0, :lx], routes[1, :ly] = order[:lx], order[lx : lx + ly]
    (priced, exact, possible, combos), seg, cost = _segment_pricing(
        inst, jnp.asarray(routes), jnp.asarray(lengths, jnp.int32))
    possible, combos = np.asarray(possible), np.asarray(combos).tolist()
    np.testing.assert_allclose(np.asarray(priced)[possible], np.asarray(exact)[possible], rtol=1e-5, atol=1e-6)

    # With every area a partner, the candidates are every exchange of 2 or 3 areas
    # each way, and each one's gain is the best of its four directions, exactly.
    cost = np.asarray(cost)
    directed = {tuple(c): v for c, v, ok in zip(combos, np.asarray(exact), possible) if ok and c[3] >= 2}
    half = {}  # (route, first, donor's first, size) -> exact cost, the better direction
    for (r, a, c, l, _), value in directed.items():
        half[(r, a, c, l)] = min(half.get((r, a, c, l), np.inf), value)
    want = {(a, c, l): cost[0] + cost[1] - half[(0, a, c, l)] - half[(1, c, a, l)]
            for (r, a, c, l) in half if r == 0}
    got = {}
    for g, r, a, c, l, back_x, back_y in zip(*(np.asarray(v) for v in (
            seg.gain, seg.route_x, seg.node_x, seg.node_y, seg.size, seg.reversed_x, seg.reversed_y))):
        r, a, c, l, back_x, back_y = (int(v) for v in (r, a, c, l, back_x, back_y))
        if np.isfinite(g):
            key = (a, c, l) if r == 0 else (c, a, l)
            got.setdefault(key, []).append(g)
            # The directions reported are the ones the gain was priced with.
            np.testing.assert_allclose(directed[(r, a, c, l, back_x)] + directed[(1 - r, c, a, l, back_y)],
                                       cost[0] + cost[1] - g, rtol=1e-5, atol=1e-5)
    assert set(got) == set(want)
    for key, gains in got.items():
        np.testing.assert_allclose(gains, want[key], rtol=1e-5, atol=1e-5)


def test_single_slot_routes_have_no_moves():
    # K = 1 keeps one impossible candidate so that every shape stays non-empty.
    table = moves.move_table(1, 16)
    assert table.min_length.shape == (1,) and table.min_length[0] > 1


# --------------------------------------------------------------------------
# refine_modes and refine on a mixed padded batch
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mixed():
    insts = _padded_batch(tuple(MIXED), 200)
    sols = [policies.solve_batch(insts, name, jax.random.PRNGKey(5)) for name in ("random", "nearest")]
    modes = _concat([refine.refine_modes(insts, s) for s in sols])
    # Both policies in one refine call: one compiled program for the fixture's shapes.
    insts2, both = _concat([insts, insts]), _concat(sols)
    searched = refine.refine(insts2, both, ROUNDS, chunk=1)
    return dict(insts=insts2, input=both, modes=modes, searched=searched)


def test_outputs_are_valid_and_keep_padding(mixed):
    for key in ("modes", "searched"):
        for b, (m, n) in enumerate(MIXED * 2):
            sol, given = take(mixed[key], b), take(mixed["input"], b)
            assert_valid_solution(sol, m, n)  # also: every agent keeps its count
            for field in FIELDS:  # padded decisions untouched
                np.testing.assert_array_equal(np.asarray(getattr(sol, field))[n:], np.asarray(getattr(given, field))[n:])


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
    several = np.array([n > 3 for _, n in MIXED])  # more than one order possible
    assert np.all(searched[several] < before[several])


def test_identity_when_nothing_improves(mixed):
    insts = mixed["insts"]
    half = len(MIXED)
    again = _concat([refine.refine_modes(jax.tree.map(lambda x: x[s], insts), jax.tree.map(lambda x: x[s], mixed["modes"]))
                     for s in (slice(0, half), slice(half, None))])
    _assert_same(again, mixed["modes"])
    # rounds = 0 is refine_modes with the input as the fallback: the same orders
    # at the same cost. Modes may differ where two are exactly as good (a
    # one-area route entered at either end of its sweep): another program
    # rounds the tie another way on another CPU.
    zero = refine.refine(insts, mixed["input"], 0, chunk=1)
    _assert_same(zero, mixed["modes"], ("agent", "area"))
    np.testing.assert_allclose(_costs(insts, zero), _costs(insts, mixed["modes"]), rtol=1e-6)


def test_padded_equals_unpadded(mixed):
    b = MIXED.index((4, 10))  # n not a multiple of m
    m, n = MIXED[b]
    inst = _unpadded(mixed["insts"], b, m, n)
    for got, want in zip(jax.tree.leaves(problem.pad_instance(inst, MAX_N, MAX_M)), jax.tree.leaves(mixed["insts"])):
        np.testing.assert_array_equal(got[0], want[b])
    sol = jax.tree.map(lambda x: x[b : b + 1, :n], mixed["input"])
    for key, small in (("modes", refine.refine_modes(inst, sol)), ("searched", refine.refine(inst, sol, ROUNDS))):
        for field in FIELDS:
            np.testing.assert_array_equal(np.asarray(getattr(small, field))[0], np.asarray(getattr(mixed[key], field))[b, :n])


def test_batching_and_jit_consistency(mixed):
    insts, sol = mixed["insts"], mixed["input"]
    # Shuffled, in vmapped chunks, as one instance at a time (chunk 1: no vmap).
    perm = np.random.default_rng(0).permutation(insts.half_sizes.shape[0])
    shuffled = refine.refine(
        jax.tree.map(lambda x: x[perm], insts), jax.tree.map(lambda x: x[perm], sol), ROUNDS, chunk=CHUNK
    )
    _assert_same(shuffled, jax.tree.map(lambda x: np.asarray(x)[perm], mixed["searched"]))
    # Under an outer jit the route length falls back to N: longer padded routes, same result.
    half = slice(0, len(MIXED))
    first = jax.tree.map(lambda x: x[half], insts), jax.tree.map(lambda x: x[half], sol)
    _assert_same(jax.jit(refine.refine_modes)(*first), jax.tree.map(lambda x: x[half], mixed["modes"]))


@pytest.mark.parametrize("n,real,k", [(40, 40, 16), (30, 22, 8), (6, 6, 5), (12, 3, 4)])
def test_unique_pairs_hold_each_neighbour_pair_once(n, real, k):
    key = jax.random.PRNGKey(n + real)
    centers = jax.random.uniform(key, (n, 2))
    mask = jnp.arange(n) < real
    near = np.asarray(problem.nearest_areas(centers, mask, k)[0])
    pairs = moves.unique_pairs(jnp.asarray(near), mask)
    x, y = np.asarray(pairs.x), np.asarray(pairs.y)
    assert x.shape == y.shape == (int(np.ceil(moves.PAIR_SHARE * n * k)),)
    held = [tuple(sorted(p)) for p in zip(x[y >= 0].tolist(), y[y >= 0].tolist())]
    wanted = {tuple(sorted((a, int(b)))) for a in range(real) for b in near[a] if b < real and b != a}
    assert len(held) == len(set(held))  # each once
    assert set(held) == wanted  # these maps need no pair dropped
    # Nearest ranks first: a pair's rank in x's list never falls below an earlier one's.
    ranks = [int(np.flatnonzero(near[a] == b)[0]) for a, b in zip(x[y >= 0], y[y >= 0])]
    assert ranks == sorted(ranks)


@pytest.mark.parametrize("seed", range(4))
def test_the_picks_are_the_plain_greedy_over_every_candidate(seed):
    rng = np.random.default_rng(seed)
    m, c = 7, 300
    r1, r2 = rng.integers(0, m, c), rng.integers(0, m, c)
    # Coarse gains: many exact ties, within a pair and across pairs.
    gain = rng.integers(-3, 12, c).astype(np.float32)
    worth = (gain > 0) & (rng.random(c) < 0.9)
    chosen = np.zeros(c, bool)
    used = np.zeros(m, bool)
    if seed % 2:  # a move already taken, as under "makespan"
        chosen[5], used[[r1[5], r2[5]]] = True, True
    got = np.asarray(search._greedy(*(jnp.asarray(a) for a in (gain, worth, r1, r2, chosen, used))))
    want, taken = chosen.copy(), used.copy()
    for i in sorted(range(c), key=lambda i: (-gain[i], i)):  # by decreasing gain, the first first
        if worth[i] and not want[i] and not taken[r1[i]] and not taken[r2[i]]:
            want[i], taken[r1[i]], taken[r2[i]] = True, True, True
    np.testing.assert_array_equal(got, want)


def test_pairs_within_keep_the_inside_pairs_in_order():
    centers = jax.random.uniform(jax.random.PRNGKey(4), (40, 2))
    mask = jnp.ones(40, bool)
    pairs = moves.unique_pairs(problem.nearest_areas(centers, mask, 8)[0], mask)
    inside = np.asarray(jax.random.uniform(jax.random.PRNGKey(5), (40,)) < 0.5)
    x, y = np.asarray(pairs.x), np.asarray(pairs.y)
    wanted = [(a, b) for a, b in zip(x.tolist(), y.tolist()) if b >= 0 and inside[a] and inside[b]]
    for size in (len(wanted) + 7, len(wanted) // 2):
        got = moves.pairs_within(pairs, jnp.asarray(inside), size)
        gx, gy = np.asarray(got.x), np.asarray(got.y)
        assert gx.shape == (size,)
        kept = wanted[:size]  # too few slots: the first ones, the nearest ranks
        assert list(zip(gx[: len(kept)].tolist(), gy[: len(kept)].tolist())) == kept
        assert np.all(gy[len(kept):] == -1)


def test_a_kick_round_on_the_pairs_within_its_routes_is_the_round_on_all_pairs():
    inst = generator.generate(jax.random.PRNGKey(9), 8, 60)
    sol = policies.solve_batch(jax.tree.map(lambda a: a[None], inst), "nearest", jax.random.PRNGKey(0))
    sol = jax.tree.map(lambda a: a[0], sol)
    route_len, size = 8, 4 * 8 * 16
    table = moves.move_table(route_len, 16)

    @functools.partial(jax.jit, compiler_options=search.SEARCH_COMPILER_OPTIONS)
    def rounds(inst, sol):  # one kick's first round, on all pairs and on the pairs within its routes
        x = search.search_inputs(inst, sol, route_len, 16, 8)
        focus, rows = ruin.ruin_recreate(inst, x.routes, x.lengths, x.centre_d, jax.random.PRNGKey(2), 4, 8)
        sub = inst.replace(agents=inst.agents[focus], homes=inst.homes[focus], ready=inst.ready[focus],
                           agent_mask=inst.agent_mask[focus])
        real = jnp.arange(route_len)[None, :] < x.lengths[focus][:, None]
        inside = moves.area_slots(rows, x.lengths[focus], 60) >= 0
        within = moves.pairs_within(x.near_pairs, inside, size)
        full = search._search_round(x.geom, sub, rows, x.lengths[focus], x.centre_d, x.near_pairs, table, 16,
                                    x.partner_pairs)
        packed = search._search_round(x.geom, sub, rows, x.lengths[focus], x.centre_d, within, table, 16,
                                      moves.pairs_within(x.partner_pairs, inside, size // 2))
        return real, jnp.sum(within.y >= 0), full, packed

    real, held, (full, saved), (packed, saved_packed) = rounds(inst, sol)
    real = np.asarray(real)
    assert int(held) < size  # nothing dropped
    assert float(saved) > 0
    np.testing.assert_array_equal(np.asarray(packed)[real], np.asarray(full)[real])
    np.testing.assert_allclose(float(saved_packed), float(saved), rtol=1e-6)


def test_unique_pairs_drop_the_farthest_ranks_when_full(monkeypatch):
    monkeypatch.setattr(moves, "PAIR_SHARE", 0.2)
    centers = jax.random.uniform(jax.random.PRNGKey(3), (30, 2))
    mask = jnp.ones(30, bool)
    near = problem.nearest_areas(centers, mask, 8)[0]
    pairs = moves.unique_pairs(near, mask)
    y = np.asarray(pairs.y)
    assert y.shape == (48,) and np.all(y >= 0)  # full
    ranks = [int(np.flatnonzero(np.asarray(near)[a] == b)[0]) for a, b in zip(np.asarray(pairs.x), y)]
    assert ranks == sorted(ranks) and ranks[0] == 0
