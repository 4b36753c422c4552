"""The code computes what it computed before the rules moved into ``problem.py``.

``tests/data/behaviour_reference.npz`` was written by
``tests/make_behaviour_reference.py`` at commit 605aaf7. Decisions must be
identical; costs equal to float32 rounding. The same script computes the
current values, most of them on all maps padded to one batch (its docstring):
padding must not change them either. It runs in a subprocess compiled with
the shipped XLA settings, not the suite's quick ones (``conftest.py``).
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from tests import conftest, make_behaviour_reference as maker

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PATH = os.path.join(os.path.dirname(__file__), "data", "behaviour_reference.npz")


@functools.lru_cache(maxsize=None)
def recorded() -> dict[str, np.ndarray]:
    with np.load(PATH) as data:
        return dict(data)


@pytest.fixture(scope="module")
def current(tmp_path_factory) -> dict[str, np.ndarray]:
    """The values today's code records, computed in a subprocess compiled with
    the shipped XLA settings (the suite's quick ones round ties differently)."""
    out = tmp_path_factory.mktemp("behaviour") / "current.npz"
    env = dict(os.environ, XLA_FLAGS=conftest.SHIPPED_XLA_FLAGS, PYTHONPATH=ROOT)
    done = subprocess.run([sys.executable, maker.__file__, str(out)], env=env, cwd=ROOT,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    with np.load(out) as data:
        return dict(data)


def _keys(kind: str) -> list[str]:
    return sorted(k for k in recorded() if kind(k))


def _check(name: str, current: dict[str, np.ndarray]) -> None:
    want, got = recorded()[name], current[name]
    assert got.shape == want.shape, name
    if np.issubdtype(want.dtype, np.integer):
        np.testing.assert_array_equal(got, want, err_msg=name)
    else:
        np.testing.assert_allclose(got, want, rtol=2e-6, atol=1e-6, err_msg=name)


@pytest.mark.parametrize("map_name", sorted({k.split("/")[0] for k in recorded()}))
def test_same_decisions_and_costs(map_name, current):
    names = [k for k in recorded() if k.startswith(map_name + "/")]
    assert names
    for name in names:
        _check(name, current)


def test_reference_covers_every_part():
    parts = {k.split("/")[1] for k in recorded() if not k.startswith("exact")}
    assert parts == {*maker.STRATEGIES, "heuristic", "refine_modes", "refine", "graph"}
    assert "exact_m3_n7/exact_cost" in recorded()
