"""Hostile map files get a one-line refusal (or are read), never a traceback:
JSON nested deeper than the reader goes, and maps too large for a pairwise
overlap check (``io.overlaps``: the same answer from a grid of cells)."""

import json

import numpy as np
import pytest

from armata_jax import io
from armata_jax.io import overlaps, validation
from tests.commands import run

TOL = validation.GEOMETRY_TOLERANCE



def test_deeply_nested_json_is_a_one_line_refusal(tmp_path, capsys):
    depth = 200_000
    inside = tmp_path / "inside.json"  # a map whose agents are nested 200k deep
    inside.write_text('{"agents": ' + "[" * depth + "]" * depth + ', "centers": [[0.5, 0.5]], "half_sizes": [0.01]}')
    top = tmp_path / "top.json"
    top.write_text("[" * depth + "]" * depth)
    for path in (inside, top):
        solve = ["solve", path, "--method", "heuristic:nearest", "--out", tmp_path / "s.npz"]
        for argv in (["score", path, path], solve):
            code, out, err = run(capsys, *argv)
            assert code == 2 and out == "" and len(err.strip().splitlines()) == 1, err
            assert err.startswith(f"armata: error: {path}: invalid JSON (arrays nested too deeply"), err
    # Nested less deeply than the reader's limit: the shape's own message, cut short.
    shallow = tmp_path / "shallow.json"
    shallow.write_text('{"agents": ' + "[" * 500 + "]" * 500 + ', "centers": [[0.5, 0.5]], "half_sizes": [0.01]}')
    code, _, err = run(capsys, "score", shallow, shallow)
    assert code == 2 and "agents[0] must be [x, y], got [[[" in err and len(err) < 300
    assert not (tmp_path / "s.npz").exists()


def _pairwise(centers, half_sizes):
    """The first overlapping pair on every pair, as validation does for small maps."""
    reach = half_sizes[:, None] + half_sizes[None, :] - TOL
    gap = np.abs(centers[:, None, :] - centers[None, :, :])
    hits = np.flatnonzero(np.triu((gap[..., 0] < reach) & (gap[..., 1] < reach), 1))
    return None if hits.size == 0 else divmod(int(hits[0]), half_sizes.size)


def _random_map(rng, kind):
    n = int(rng.integers(2, 200))
    if kind == "lattice":  # squares that touch, some moved by about the tolerance
        k = int(np.ceil(np.sqrt(n)))
        half = np.full(n, 0.5 / k)
        centers = (np.stack(np.unravel_index(np.arange(n), (k, k)), 1) + 0.5) / k
        moved = rng.random(n) < 0.3
        step = rng.choice([0.0, 5e-7, 1e-6, 2e-6, 1e-12], (moved.sum(), 2))
        centers[moved] += rng.choice([-1, 1], (moved.sum(), 2)) * step
        return np.clip(centers, half[:, None], 1 - half[:, None]), half
    half = {"uniform": lambda: rng.uniform(0.001, 0.05, n),
            "spread": lambda: 10 ** rng.uniform(-7, -1, n),  # many levels of the grid
            "tolerance": lambda: rng.uniform(1e-9, 3e-6, n),  # about the tolerance
            "mixed": lambda: rng.choice([1e-3, 0.1, 5e-7, 4e-6, 0.25, 2 ** -7], n)}[kind]()
    low = np.minimum(half, 0.5)[:, None]
    centers = low + rng.random((n, 2)) * (1 - 2 * low)
    if rng.random() < 0.5:  # a cluster
        centers = 0.5 + (centers - 0.5) * rng.choice([1e-1, 1e-3, 1e-6])
    if rng.random() < 0.3:  # some areas on top of others
        centers[rng.integers(0, n, n // 3)] = centers[rng.integers(0, n, n // 3)]
    return centers, half


@pytest.mark.parametrize("kind", ["uniform", "spread", "tolerance", "mixed", "lattice"])
def test_the_grid_finds_the_pairwise_checks_first_overlap(kind):
    rng = np.random.default_rng(len(kind))
    found = 0
    for _ in range(150):
        centers, half = _random_map(rng, kind)
        expected = _pairwise(centers, half)
        assert overlaps.first_overlap(centers, half, TOL) == expected
        found += expected is not None
    assert 0 < found < 150  # both kinds of maps were tried


def test_validation_uses_the_grid_for_large_maps(monkeypatch):
    rng = np.random.default_rng(1)
    batch = [_random_map(rng, "uniform") for _ in range(40)]
    n = min(h.size for _, h in batch)
    centers = np.stack([c[:n] for c, _ in batch])
    half = np.stack([h[:n] for _, h in batch])
    agents = np.zeros((len(batch), 2, 2))
    messages = []
    for limit in (validation._CHUNK_ELEMENTS, 1):  # pairwise, then the grid for every map
        monkeypatch.setattr(validation, "_CHUNK_ELEMENTS", limit)
        with pytest.raises(io.InvalidInputError) as err:
            io.validate_instances(agents, centers, half)
        messages.append(str(err.value))
    assert messages[0] == messages[1] and "overlaps" in messages[0]


def _lattice(n, k=448):
    """``n`` areas on a ``k x k`` lattice, apart from each other."""
    centers = (np.stack(np.unravel_index(np.arange(n), (k, k)), 1) + 0.5) / k
    return centers, np.full(n, 0.4 / k)


def test_a_map_of_200k_areas_is_validated_without_pairs(tmp_path, capsys):
    n = 200_000
    centers, half = _lattice(n)
    io.validate_instances(np.zeros((3, 2)), centers, half)  # valid
    centers[-1] = centers[-2] + 0.3 / 448  # the last two overlap
    path = tmp_path / "big.json"
    path.write_text(json.dumps({"agents": [[0.0, 0.0]] * 3, "centers": centers.tolist(), "half_sizes": half.tolist()}))
    code, out, err = run(capsys, "score", path, path)
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert f"area {n - 2} (centre" in err and f"overlaps area {n - 1} (centre" in err, err
