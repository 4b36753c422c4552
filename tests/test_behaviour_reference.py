"""The code computes what it computed before the rules moved into ``problem.py``.

``tests/data/behaviour_reference.npz`` was written by
``tests/make_behaviour_reference.py`` at commit 605aaf7. Decisions must be
identical; costs equal to float32 rounding. The same script computes the
current values, most of them on all maps padded to one batch (its docstring):
padding must not change them either.

Under the suite's quick XLA settings (``conftest.py``) two searches can break
an exact tie the other way: local search (``refine``) and the exact solver
may return a different plan of the same cost. Only there, and only under
those settings, a differing plan passes if it is valid and costs what the
recorded one did; ``ARMATA_QUICK_XLA=0`` checks them bit for bit too.
"""

from __future__ import annotations

import functools
import os

import jax
import numpy as np
import pytest

from armata_jax import io, problem
from armata_jax.baselines import modes
from tests import conftest, make_behaviour_reference as maker

PATH = os.path.join(os.path.dirname(__file__), "data", "behaviour_reference.npz")


@functools.lru_cache(maxsize=None)
def recorded() -> dict[str, np.ndarray]:
    with np.load(PATH) as data:
        return dict(data)


QUICK = conftest.QUICK_XLA_FLAGS in os.environ.get("XLA_FLAGS", "")
# The plans of a search, which may break an exact tie the other way under QUICK.
TIE_BROKEN = ("refine", "exact_routes")


@pytest.fixture(scope="module")
def current() -> dict[str, np.ndarray]:
    """The values today's code records."""
    return maker.record()


def _keys(kind: str) -> list[str]:
    return sorted(k for k in recorded() if kind(k))


def _check(name: str, current: dict[str, np.ndarray]) -> None:
    want, got = recorded()[name], current[name]
    assert got.shape == want.shape, name
    if np.issubdtype(want.dtype, np.integer):
        np.testing.assert_array_equal(got, want, err_msg=name)
    else:
        np.testing.assert_allclose(got, want, rtol=2e-6, atol=1e-6, err_msg=name)


def _plan_keys(map_name: str, what: str) -> list[str]:
    if what == "exact_routes":
        return [f"{map_name}/exact_routes"]
    return [f"{map_name}/{what}/{f}" for f in maker.FIELDS]


def _check_equally_good(map_name: str, what: str, current: dict[str, np.ndarray]) -> None:
    """A search's plan that differs from the recorded one: valid, and as cheap."""
    if what == "exact_routes":
        graph = next(modes.iter_mode_graphs(maker.maps()[map_name]))
        flat, ends = [int(v) for v in current[f"{map_name}/exact_routes"]], np.cumsum(graph.counts)
        routes = [flat[e - c:e] for c, e in zip(graph.counts, ends)]
        cost = modes.route_cost(graph, routes)  # raises unless the routes are valid
        np.testing.assert_allclose(cost, recorded()[f"{map_name}/exact_cost"], rtol=2e-6)
    else:
        name, instances = f"{map_name}/{what}", maker.maps()[map_name]
        plan = problem.Solution(**{f: current[f"{name}/{f}"] for f in maker.FIELDS})
        io.validate_solutions(instances, plan)
        cost = jax.jit(jax.vmap(problem.evaluate))(instances, plan)[0]
        np.testing.assert_allclose(cost, recorded()[f"{name}/cost"], rtol=2e-6, atol=1e-6, err_msg=name)


@pytest.mark.parametrize("map_name", sorted({k.split("/")[0] for k in recorded()}))
def test_same_decisions_and_costs(map_name, current):
    names = {k for k in recorded() if k.startswith(map_name + "/")}
    assert names
    for what in TIE_BROKEN if QUICK else ():
        keys = _plan_keys(map_name, what)
        if keys[0] in names and not all(np.array_equal(current[k], recorded()[k]) for k in keys):
            _check_equally_good(map_name, what, current)
            names -= set(keys)
    for name in sorted(names):
        _check(name, current)


def test_reference_covers_every_part():
    parts = {k.split("/")[1] for k in recorded() if not k.startswith("exact")}
    assert parts == {*maker.STRATEGIES, "heuristic", "refine_modes", "refine", "graph"}
    assert "exact_m3_n7/exact_cost" in recorded()
