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
