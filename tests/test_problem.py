import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import problem
from tests import reference


def test_worked_example():
    inst = problem.make_instance([[0.1, 0.1]], [[0.5, 0.5]], [0.02], swath=0.01)
    assert int(problem.lane_count(inst.half_sizes, inst.swath)[0]) == 4
    np.testing.assert_allclose(problem.scan_length(inst.half_sizes, inst.swath), [0.2], rtol=1e-6)
    c = problem.corners(inst.centers, inst.half_sizes)[0]
    assert int(problem.exit_corner(0, 0, 4)) == 3
    assert int(problem.exit_corner(0, 1, 4)) == 1
    np.testing.assert_allclose(c[3], [0.48, 0.52], rtol=1e-6)
    np.testing.assert_allclose(c[1], [0.52, 0.48], rtol=1e-6)
    _, exits = problem.mode_points(inst)
    np.testing.assert_allclose(exits[0, 0, 0], [0.48, 0.52], rtol=1e-6)
    np.testing.assert_allclose(exits[0, 0, 1], [0.52, 0.48], rtol=1e-6)


def test_corner_order_counter_clockwise_from_bottom_left():
    c = problem.corners(jnp.array([0.5, 0.5]), jnp.array(0.1))
    np.testing.assert_allclose(c, [[0.4, 0.4], [0.6, 0.4], [0.6, 0.6], [0.4, 0.6]], rtol=1e-6)


@pytest.mark.parametrize("r", [0.01, 0.015, 0.02, 0.025, 0.0249])  # L = 2, 3, 4, 5, 5
@pytest.mark.parametrize("corner,pattern", list(itertools.product(range(4), range(2))))
def test_exit_corner_matches_a_traced_sweep(r, corner, pattern):
    w = 0.01
    lanes = reference.lanes(r, w)
    inst = problem.make_instance([[0.1, 0.1]], [[0.5, 0.5]], [r], swath=w)
    assert int(problem.lane_count(inst.half_sizes, inst.swath)[0]) == lanes
    traced = reference.exit_xy((0.5, 0.5), r, w, corner, pattern)
    got = problem.corners(inst.centers, inst.half_sizes)[0, int(problem.exit_corner(corner, pattern, lanes))]
    np.testing.assert_allclose(got, traced, atol=1e-6)


def test_exit_corner_table():
    # (corner, pattern) -> exit, for even and odd lane counts, written out by hand.
    even = {(0, 0): 3, (0, 1): 1, (1, 0): 2, (1, 1): 0, (2, 0): 1, (2, 1): 3, (3, 0): 0, (3, 1): 2}
    odd = {(k, z): (k + 2) % 4 for k in range(4) for z in range(2)}
    for lanes, table in [(2, even), (4, even), (3, odd), (5, odd)]:
        for (k, z), e in table.items():
            assert int(problem.exit_corner(k, z, lanes)) == e, (lanes, k, z)


def test_lane_count_whole_ratio_and_minimum():
    # s / w whole: 0.04 / 0.01 = 4 exactly in decimal, not in binary floats.
    hs = jnp.array([0.02, 0.005, 0.0001, 0.03, 0.0201])
    np.testing.assert_array_equal(problem.lane_count(hs, jnp.float32(0.01)), [4, 2, 2, 6, 5])


def test_closed_form_cost_matches_reference(make_batch):
    insts = make_batch(3, 10, count=4, seed=3)
    rng = np.random.default_rng(0)
    for i in range(4):
        inst = jax.tree_util.tree_map(lambda x: x[i], insts)
        area = rng.permutation(10)
        corner, pattern = rng.integers(0, 4, 10), rng.integers(0, 2, 10)
        for rts in (True, False):
            inst_r = inst.replace(return_to_start=jnp.asarray(rts))
            got = problem.agent_costs(inst_r, jnp.asarray(area), jnp.asarray(corner), jnp.asarray(pattern))
            want = reference.solution_costs(
                inst.agents, inst.centers, inst.half_sizes, 0.01, rts, area, corner, pattern
            )
            np.testing.assert_allclose(got, want, rtol=1e-5)


def test_pad_instance_refuses_shrinking(make_batch):
    inst = jax.tree_util.tree_map(lambda x: x[0], make_batch(3, 10))
    with pytest.raises(ValueError, match="cannot pad"):
        problem.pad_instance(inst, 5, 3)


def test_areas_per_agent():
    assert problem.areas_per_agent(7, 3) == [3, 2, 2]
    assert problem.areas_per_agent(2, 4) == [1, 1, 0, 0]


@pytest.mark.parametrize("r", [0.01, 0.015, 0.02, 0.025])  # L = 2, 3, 4, 5: both parities
@pytest.mark.parametrize("pattern", [0, 1])
@pytest.mark.parametrize("corner", range(4))
def test_sweep_waypoints_follow_the_scanning_rules(r, pattern, corner):
    w, center = 0.01, np.array([0.5, 0.4])
    lanes = reference.lanes(r, w)
    s = 2 * r
    points = problem.sweep_waypoints(center, r, w, corner, pattern)
    assert points.shape == (2 * lanes, 2)
    c = np.asarray(problem.corners(jnp.asarray(center, jnp.float32), jnp.float32(r)), np.float64)
    # Starts at the entry corner, ends at the corner exit_corner names.
    np.testing.assert_allclose(points[0], c[corner], atol=1e-6)
    np.testing.assert_allclose(points[-1], c[int(problem.exit_corner(corner, pattern, lanes))], atol=1e-6)
    # Lanes run the side s along x (pattern 0) or y (pattern 1), alternating
    # direction; lane i sits i * s / (L - 1) from the first, the last on the
    # opposite edge.
    along, across = (0, 1) if pattern == 0 else (1, 0)
    starts, ends = points[0::2], points[1::2]
    np.testing.assert_allclose(np.abs(ends[:, along] - starts[:, along]), s, atol=1e-9)
    np.testing.assert_allclose(ends[:, across], starts[:, across], atol=1e-12)
    direction = np.sign(ends[:, along] - starts[:, along])
    np.testing.assert_array_equal(direction[1:], -direction[:-1])
    offsets = np.abs(starts[:, across] - starts[0, across])
    np.testing.assert_allclose(offsets, np.arange(lanes) * s / (lanes - 1), atol=1e-9)
    np.testing.assert_allclose(offsets[-1], s, atol=1e-9)
    # The polyline is the scan: L lanes of s and L - 1 steps adding up to s.
    length = np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1))
    scan = float(problem.scan_length(jnp.float32(r), jnp.float32(w)))
    np.testing.assert_allclose(length, (lanes + 1) * s, rtol=1e-12)
    np.testing.assert_allclose(length, scan, rtol=1e-6)


def _round_robin(n, m):
    """Each agent's decisions, built by dealing ``t = 0 .. n-1`` to ``t mod m``."""
    lists = [[] for _ in range(m)]
    for t in range(n):
        lists[t % m].append(t)
    return lists


SIZES = [(n, m) for n in range(1, 11) for m in range(1, 6)]


@pytest.mark.parametrize("n, m", SIZES)
def test_agent_decisions_and_is_last_of_agent_match_a_loop(n, m):
    lists = _round_robin(n, m)
    assert problem.agent_decisions(n, m) == lists
    assert problem.areas_per_agent(n, m) == [len(x) for x in lists]
    last = {x[-1] for x in lists if x}
    got = np.asarray(problem.is_last_of_agent(jnp.arange(n), jnp.int32(n), jnp.int32(m)))
    np.testing.assert_array_equal(got, [t in last for t in range(n)])
    agent = np.asarray(problem.agent_of_step(jnp.arange(n), jnp.int32(m)))
    prev = np.asarray(problem.previous_of_agent(jnp.arange(n), jnp.int32(m)))
    for t in range(n):
        own = lists[agent[t]]
        assert t in own
        i = own.index(t)
        assert (prev[t] >= 0) == (i > 0)
        if i > 0:
            assert prev[t] == own[i - 1]


@pytest.mark.parametrize("n, m", [(7, 3), (2, 4), (6, 1), (9, 3)])
def test_agent_slots_match_a_loop(n, m):
    max_agents, route_len = 5, 10  # padded past m and past ceil(n / m)
    t, real = map(np.asarray, problem.agent_slots(jnp.int32(n), jnp.int32(m), max_agents, route_len))
    assert t.shape == real.shape == (max_agents, route_len)
    lists = _round_robin(n, m)
    for a in range(max_agents):
        for i in range(route_len):
            assert t[a, i] == a + i * m
            assert real[a, i] == (a < m and a + i * m < n)
        assert t[a][real[a]].tolist() == (lists[a] if a < m else [])


def test_mode_table_matches_exit_corner(make_batch):
    inst = jax.tree_util.tree_map(lambda x: x[0], make_batch(3, 10, count=1, seed=5))
    # Sides 0.02 .. 0.06 at swath 0.01: both lane parities (checked below).
    table = problem.mode_table(inst)
    lanes = np.asarray(problem.lane_count(inst.half_sizes, inst.swath))
    assert {int(x) % 2 for x in lanes} == {0, 1}
    c = np.asarray(problem.corners(inst.centers, inst.half_sizes))
    assert table.entry.shape == table.exit.shape == (10, 4, 2, 2) and table.exit_corner.shape == (10, 4, 2)
    for j in range(10):
        for k in range(4):
            for z in range(2):
                e = int(problem.exit_corner(k, z, int(lanes[j])))
                assert int(table.exit_corner[j, k, z]) == e
                np.testing.assert_array_equal(table.entry[j, k, z], c[j, k])
                np.testing.assert_array_equal(table.exit[j, k, z], c[j, e])
    np.testing.assert_array_equal(table.scan, problem.scan_length(inst.half_sizes, inst.swath))


@pytest.mark.parametrize("t", range(8))
def test_symmetry_tables_follow_the_sweep(t):
    """Under each symmetry of the unit square the image of a sweep is the sweep
    of the image area from the mapped corner with the mapped pattern
    (``symmetries.CORNER_FORWARD``, ``problem.PATTERN_UNDER_SWAP``)."""
    from armata_jax import symmetries

    centre, half, swath = np.array([0.3, 0.6]), 0.02, 0.01  # L = 4: even, patterns differ
    for corner, pattern in itertools.product(range(4), range(2)):
        path = problem.sweep_waypoints(centre, half, swath, corner, pattern)
        image = np.asarray(symmetries.transform_points(jnp.asarray(path), t), np.float64)
        k = int(symmetries.CORNER_FORWARD[t, corner])
        z = int(problem.PATTERN_UNDER_SWAP[pattern]) if t & 4 else pattern
        c = np.asarray(symmetries.transform_points(jnp.asarray(centre), t), np.float64)
        np.testing.assert_allclose(problem.sweep_waypoints(c, half, swath, k, z), image, atol=1e-6)
