"""Tests of armata_jax.generator against PROBLEM.md's "Random instances".

The invariants are checked with plain numpy, independently of the generator.
All keys are fixed, so the statistical checks are deterministic.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import generator
from armata_jax.generator import (
    TEST_SETS,
    generate,
    generate_batch,
    generate_with_status,
    make_test_set,
)
from armata_jax.problem import Instance

F32 = np.float32


@pytest.fixture(scope="module")
def dense_batch() -> Instance:
    return generate_batch(jax.random.PRNGKey(0), 12, 180, 64)


@pytest.fixture(scope="module")
def mid_batch() -> Instance:
    return generate_batch(jax.random.PRNGKey(1), 8, 72, 64)


def _check_instance(agents: np.ndarray, centers: np.ndarray, half: np.ndarray) -> None:
    """Assert PROBLEM.md's rules for one instance, in float32 (the arrays' dtype)
    and, with a tiny tolerance, in exact (float64) geometry."""
    assert agents.dtype == centers.dtype == half.dtype == F32
    n = half.shape[0]
    # Sizes and containment in the unit square.
    assert np.all(half >= F32(0.01)) and np.all(half <= F32(0.03))
    assert np.all(centers - half[:, None] >= 0) and np.all(centers + half[:, None] <= 1)
    # No two squares intersect, closed intervals on both axes.
    for dtype, tol in ((np.float32, 0.0), (np.float64, 1e-6)):
        c, r = centers.astype(dtype), half.astype(dtype)
        gap = np.abs(c[:, None, :] - c[None, :, :]) - (r[:, None] + r[None, :])[..., None]
        intersects = np.all(gap <= -tol if tol else gap <= 0, axis=-1)
        intersects[np.arange(n), np.arange(n)] = False
        assert not intersects.any(), f"squares {np.argwhere(intersects)[0]} intersect"
    # Agents in the map, outside every closed square.
    assert np.all(agents >= 0) and np.all(agents <= 1)
    inside = np.all(np.abs(agents[:, None, :] - centers[None]) <= half[None, :, None], axis=-1)
    assert not inside.any(), f"agent/square {np.argwhere(inside)[0]} overlap"
    # Agents pairwise at least 1e-6 apart.
    a = agents.astype(np.float64)
    d = np.sqrt(np.sum((a[:, None] - a[None]) ** 2, axis=-1))
    d[np.diag_indices(len(a))] = np.inf
    assert d.min() >= 1e-6


@pytest.mark.parametrize("batch_name", ["dense_batch", "mid_batch"])
def test_invariants_hold_for_every_instance(batch_name, request):
    batch = request.getfixturevalue(batch_name)
    agents, centers, half = (np.asarray(x) for x in (batch.agents, batch.centers, batch.half_sizes))
    for b in range(half.shape[0]):
        _check_instance(agents[b], centers[b], half[b])


def test_shapes_dtypes_masks_and_defaults(dense_batch):
    b = dense_batch
    assert b.agents.shape == (64, 12, 2) and b.agents.dtype == jnp.float32
    assert b.centers.shape == (64, 180, 2) and b.centers.dtype == jnp.float32
    assert b.half_sizes.shape == (64, 180) and b.half_sizes.dtype == jnp.float32
    assert b.swath.shape == (64,) and b.swath.dtype == jnp.float32
    assert b.return_to_start.shape == (64,) and b.return_to_start.dtype == jnp.bool_
    assert b.area_mask.shape == (64, 180) and bool(b.area_mask.all())
    assert b.agent_mask.shape == (64, 12) and bool(b.agent_mask.all())
    np.testing.assert_array_equal(b.swath, F32(0.01))
    assert bool(b.return_to_start.all())
    assert int(b.num_areas[0]) == 180 and int(b.num_agents[0]) == 12


def test_swath_and_return_to_start_passed_through():
    b = generate_batch(jax.random.PRNGKey(3), 2, 5, 3, swath=0.02, return_to_start=False)
    np.testing.assert_array_equal(b.swath, F32(0.02))
    assert not bool(b.return_to_start.any())
    one = generate(jax.random.PRNGKey(3), 2, 5, swath=0.005, return_to_start=False)
    assert one.swath.shape == () and float(one.swath) == F32(0.005)
    assert one.return_to_start.shape == () and not bool(one.return_to_start)


def test_deterministic_per_key_and_different_across_keys(mid_batch):
    again = generate_batch(jax.random.PRNGKey(1), 8, 72, 64)
    for leaf, leaf_again in zip(jax.tree.leaves(mid_batch), jax.tree.leaves(again)):
        np.testing.assert_array_equal(leaf, leaf_again)
    other = generate_batch(jax.random.PRNGKey(2), 8, 72, 64)
    assert not np.array_equal(mid_batch.centers, other.centers)
    assert not np.array_equal(mid_batch.agents, other.agents)
    # Instances within a batch differ from each other too.
    assert len({np.asarray(c).tobytes() for c in mid_batch.centers}) == 64


def test_plain_jit_vmap_and_batch_agree(mid_batch):
    keys = jax.random.split(jax.random.PRNGKey(1), 64)
    plain = generate(keys[5], 8, 72)
    jitted = jax.jit(generate, static_argnums=(1, 2))(keys[5], 8, 72)
    vmapped = jax.vmap(lambda k: generate(k, 8, 72))(keys[4:7])
    for name in ("agents", "centers", "half_sizes"):
        want = np.asarray(getattr(plain, name))
        np.testing.assert_array_equal(getattr(jitted, name), want)
        np.testing.assert_array_equal(getattr(vmapped, name)[1], want)
        np.testing.assert_array_equal(getattr(mid_batch, name)[5], want)


def test_typed_keys_match_raw_keys():
    raw = generate_batch(jax.random.PRNGKey(7), 2, 5, 3)
    typed = generate_batch(jax.random.key(7), 2, 5, 3)
    np.testing.assert_array_equal(raw.centers, typed.centers)
    np.testing.assert_array_equal(raw.agents, typed.agents)


def test_status_ok_and_chunk_size_does_not_change_result(monkeypatch):
    key = jax.random.PRNGKey(11)
    # A fresh lambda per jit: jax.jit caches traces per function, across wrappers.
    inst, ok = jax.jit(lambda k: generate_with_status(k, 6, 60))(key)
    assert bool(ok)
    # Draw j has its own key and the first accepted draw wins, so drawing one
    # candidate per loop iteration must give the same instance.
    monkeypatch.setattr(generator, "_CHUNK", 1)
    one_by_one, ok1 = jax.jit(lambda k: generate_with_status(k, 6, 60))(key)
    assert bool(ok1)
    np.testing.assert_array_equal(inst.centers, one_by_one.centers)
    np.testing.assert_array_equal(inst.agents, one_by_one.agents)


def test_exhausted_tries_are_reported(monkeypatch):
    # 400 squares of side >= 0.02 cannot be placed with only 8 draws each.
    monkeypatch.setattr(generator, "MAX_TRIES", 8)
    _, ok = jax.jit(lambda k: generate_with_status(k, 1, 400))(jax.random.PRNGKey(0))
    assert not bool(ok)
    try:
        with pytest.raises(RuntimeError, match="too crowded"):
            generate_batch(jax.random.PRNGKey(0), 1, 400, 2)
    finally:
        # The jitted batch program was traced with the patched limit.
        generator._generate_from_keys.clear_cache()


def test_first_square_follows_the_uniform_distribution():
    # The first square of a map is never rejected for overlap, so its size is
    # exactly U[0.01, 0.03] and its centre U[r, 1 - r].
    count = 4096
    b = generate_batch(jax.random.PRNGKey(5), 1, 1, count)
    r = np.asarray(b.half_sizes[:, 0], np.float64)
    c = np.asarray(b.centers[:, 0], np.float64)
    se = 0.02 / np.sqrt(12) / np.sqrt(count)
    assert abs(r.mean() - 0.02) < 4 * se
    counts, _ = np.histogram(r, bins=10, range=(0.01, 0.03))
    expected = count / 10
    assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected))
    u = (c - r[:, None]) / (1 - 2 * r[:, None])  # should be U[0, 1) per axis
    assert np.all((u >= 0) & (u <= 1))
    assert np.all(np.abs(u.mean(axis=0) - 0.5) < 4 * np.sqrt(1 / 12 / count))
    assert abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 4 / np.sqrt(count)
    a = np.asarray(b.agents[:, 0], np.float64)
    assert np.all(np.abs(a.mean(axis=0) - 0.5) < 4 * np.sqrt(1 / 12 / count))


def test_dense_maps_spread_over_the_square(dense_batch):
    r = np.asarray(dense_batch.half_sizes, np.float64)
    c = np.asarray(dense_batch.centers, np.float64).reshape(-1, 2)
    a = np.asarray(dense_batch.agents, np.float64).reshape(-1, 2)
    # Rejection favours small squares in crowded maps, so the mean is below 0.02.
    assert 0.016 < r.mean() < 0.02
    assert r.min() < 0.0105 and r.max() > 0.0295
    for points in (c, a):
        quadrant = (points[:, 0] > 0.5) * 2 + (points[:, 1] > 0.5)
        fractions = np.bincount(quadrant, minlength=4) / len(points)
        assert np.all(np.abs(fractions - 0.25) < 0.04), fractions
    hist, _, _ = np.histogram2d(c[:, 0], c[:, 1], bins=5, range=[[0, 1], [0, 1]])
    assert hist.min() > 0.5 * hist.mean()


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(num_agents=0),
        dict(num_areas=0),
        dict(count=0),
        dict(num_agents=-1),
        dict(num_agents=2.0),
        dict(num_areas="5"),
        dict(count=True),
        dict(swath=0.0),
        dict(swath=-0.01),
        dict(swath=float("nan")),
        dict(swath=float("inf")),
        dict(swath="wide"),
        dict(clusters=-1),
        dict(clusters=1.5),
        dict(clusters="3"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs):
    args = dict(num_agents=2, num_areas=3, count=2, swath=0.01)
    args.update(kwargs)
    with pytest.raises(ValueError):
        generate_batch(jax.random.PRNGKey(0), **args)


@pytest.fixture(scope="module")
def clustered_batch() -> Instance:
    return generate_batch(jax.random.PRNGKey(1), 8, 72, 32, clusters=3)


def test_clustered_maps_keep_every_rule(clustered_batch):
    agents, centers, half = (np.asarray(x) for x in (clustered_batch.agents, clustered_batch.centers,
                                                     clustered_batch.half_sizes))
    for b in range(half.shape[0]):
        _check_instance(agents[b], centers[b], half[b])


def test_clustered_areas_crowd_about_their_centres(clustered_batch, mid_batch):
    """Squares lie near the drawn crowd centres (most within 3 spreads), far
    nearer than on uniform maps of the same size, and agents stay uniform."""
    keys = jax.random.split(jax.random.PRNGKey(1), 32)
    crowds = np.asarray(jax.vmap(lambda k: generator.cluster_centres(k, 3))(keys))
    assert np.all(crowds >= generator.CLUSTER_MARGIN) and np.all(crowds <= 1 - generator.CLUSTER_MARGIN)

    def nearest_crowd(centers):
        return np.min(np.linalg.norm(centers[:, :, None] - crowds[:, None], axis=-1), axis=-1)

    clustered = nearest_crowd(np.asarray(clustered_batch.centers))
    uniform = nearest_crowd(np.asarray(mid_batch.centers)[:32])
    assert np.mean(clustered < 3 * generator.CLUSTER_SPREAD) > 0.9
    assert np.mean(clustered) < 0.6 * np.mean(uniform)
    # Every crowd gets a share of the squares (a third each, up to noise).
    share = np.mean(np.argmin(np.linalg.norm(np.asarray(clustered_batch.centers)[:, :, None] - crowds[:, None],
                                             axis=-1), axis=-1)[..., None] == np.arange(3), axis=(0, 1))
    assert np.all(share > 0.2), share
    assert 0.4 < float(np.mean(clustered_batch.agents)) < 0.6


def test_clusters_zero_is_the_paper_distribution_and_clustered_is_pure(mid_batch):
    key = jax.random.PRNGKey(1)
    plain = generate_batch(key, 8, 72, 4, clusters=0)
    np.testing.assert_array_equal(np.asarray(plain.centers), np.asarray(mid_batch.centers)[:4])
    one = generate(jax.random.split(key, 4)[2], 8, 72, clusters=3)
    batch = generate_batch(key, 8, 72, 4, clusters=3)
    np.testing.assert_array_equal(np.asarray(one.centers), np.asarray(batch.centers)[2])
    np.testing.assert_array_equal(np.asarray(one.agents), np.asarray(batch.agents)[2])
    assert not np.array_equal(np.asarray(batch.centers), np.asarray(plain.centers))


def test_generate_rejects_bad_sizes():
    with pytest.raises(ValueError):
        generate(jax.random.PRNGKey(0), 0, 3)
    with pytest.raises(ValueError):
        generate(jax.random.PRNGKey(0), 2, 1.5)


def test_test_set_table():
    assert set(TEST_SETS) == {"m4_n24", "m5_n40", "m8_n72", "m12_n120", "m12_n180"}
    for name, spec in TEST_SETS.items():
        assert spec.name == name
        assert name == f"m{spec.num_agents}_n{spec.num_areas}"
        assert spec.seed == 1000 * spec.num_agents + spec.num_areas
        assert spec.count == 1280
    assert TEST_SETS["m5_n40"].seed == 5040 and TEST_SETS["m12_n180"].seed == 12180
    with pytest.raises(Exception):
        TEST_SETS["m5_n40"].seed = 1  # frozen


def test_make_test_set_is_reproducible_and_a_prefix():
    first = make_test_set("m5_n40", count=3)
    second = make_test_set("m5_n40", count=3)
    for leaf, leaf_again in zip(jax.tree.leaves(first), jax.tree.leaves(second)):
        np.testing.assert_array_equal(leaf, leaf_again)
    assert first.centers.shape == (3, 40, 2) and first.agents.shape == (3, 5, 2)
    np.testing.assert_array_equal(first.swath, F32(0.01))
    assert bool(first.return_to_start.all())
    # The short set is the start of the full one: instance b uses split(key, 1280)[b].
    key = jax.random.split(jax.random.PRNGKey(5040), 1280)[2]
    np.testing.assert_array_equal(first.centers[2], generate(key, 5, 40).centers)
    for b in range(3):
        _check_instance(*(np.asarray(x[b]) for x in (first.agents, first.centers, first.half_sizes)))


def test_make_test_set_bad_arguments():
    with pytest.raises(ValueError, match="m12_n180"):
        make_test_set("m3_n30")
    with pytest.raises(ValueError):
        make_test_set("m4_n24", count=1281)
    with pytest.raises(ValueError):
        make_test_set("m4_n24", count=0)


def test_generate_padded_real_part_equals_unpadded():
    key = jax.random.PRNGKey(31)
    fn = jax.jit(lambda k, m, n: generator.generate_padded(k, m, n, 10, 100))
    for m, n in [(5, 40), (10, 100), (7, 35)]:
        padded, ok = fn(key, m, n)
        plain = generator.generate(key, m, n)
        assert bool(ok)
        np.testing.assert_array_equal(padded.centers[:n], plain.centers)
        np.testing.assert_array_equal(padded.half_sizes[:n], plain.half_sizes)
        np.testing.assert_array_equal(padded.agents[:m], plain.agents)
        assert int(padded.num_areas) == n and int(padded.num_agents) == m
        assert np.all(np.asarray(padded.centers[n:]) == -10.0)
