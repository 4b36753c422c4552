"""Shape buckets: a padded map's plan is the map's own, and nearby sizes share one program."""

import jax
import numpy as np
import pytest

from armata_jax import buckets, inference, io, pipeline, problem
from tests import reference


@pytest.fixture(scope="module")
def model():
    return inference.load_model()


def test_the_ladder_holds_every_size_and_bounds_its_routes():
    for m in range(1, 41):
        for n in range(1, 301):
            big_m, big_n = buckets.bucket(m, n)
            assert m <= big_m <= m + 3 and n <= big_n <= max(n * 1.25, n + 7)
            assert buckets.route_length((big_m, big_n)) >= problem.route_length(n, m)
    assert buckets.bucket(5, 40) == (8, 40) and buckets.bucket(8, 72) == (8, 80)
    assert buckets.bucket(12, 120) == (12, 128) and buckets.bucket(20, 400) == (20, 448)


@pytest.mark.parametrize("m, n", [(5, 37), (3, 20), (1, 9)])
@pytest.mark.parametrize("method", ["greedy", "augment:8", "starts:3", "greedy+raw", "greedy+refine:2",
                                    "heuristic:nearest"])
def test_a_padded_map_gets_its_own_plan(model, make_batch, m, n, method):
    maps = make_batch(m, n, count=3, seed=m + n)
    plain = pipeline.solve(method, maps, model=model)
    padded = pipeline.solve(method, maps, model=model, bucket=True)
    for field in ("agent", "area", "corner", "pattern"):
        np.testing.assert_array_equal(getattr(padded.solution, field), getattr(plain.solution, field))
    np.testing.assert_allclose(padded.cost, plain.cost, rtol=1e-6)
    io.validate_solutions(maps, padded.solution)
    for b in range(3):
        one = jax.tree_util.tree_map(lambda x: x[b], maps)
        sol = jax.tree_util.tree_map(lambda x: x[b], padded.solution)
        assert float(padded.cost[b]) == pytest.approx(reference.instance_costs(one, sol).sum(), rel=1e-5)


def test_nearby_sizes_share_one_program(model, make_batch):
    pipeline.solve("greedy", make_batch(6, 38, count=1, seed=1), model=model, bucket=True)
    others = [jax.device_get(make_batch(m, n, count=1, seed=2)) for m, n in ((5, 34), (7, 40), (8, 33))]
    traced = []
    listener = lambda name, *_, **__: traced.append(name)  # noqa: E731
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        for maps in others:
            pipeline.solve("greedy", maps, model=model, bucket=True)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert "/jax/core/compile/jaxpr_trace_duration" not in traced, traced


def test_large_batches_keep_their_own_size(make_batch):
    maps = make_batch(2, 5, count=buckets.MAX_BATCH + 1, seed=0)
    solved = pipeline.solve("heuristic:nearest", maps, bucket=True)
    assert solved.solution.area.shape == (buckets.MAX_BATCH + 1, 5)
    assert buckets.pad(maps, (2, 5)) is maps


def test_padding_on_the_host_is_problems_padding(make_batch):
    maps = make_batch(3, 7, count=2, seed=4)
    on_device, on_host = problem.pad_instance(maps, 12, 5), problem.pad_instance(jax.device_get(maps), 12, 5, host=True)
    for a, b in zip(jax.tree_util.tree_leaves(on_device), jax.tree_util.tree_leaves(on_host)):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
