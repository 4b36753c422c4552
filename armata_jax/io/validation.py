"""Checks of instances and solutions against PROBLEM.md's rules.

``validate_instances(agents, centers, half_sizes, swath, return_to_start, homes)``
on array-likes (one instance or a batch, told apart by ``half_sizes.ndim``)
and ``validate_solutions(instances, solution)`` raise
:class:`InvalidInputError` (a ``ValueError``) whose message names the
problem and where it is (instance index in a batch, agent / area /
decision index). The rules:

- shapes and dtypes (float arrays must be float32/float64, integer arrays
  integers), ``m >= 1``, ``n >= 1``, ``B >= 1``; every number finite;
- ``half_sizes > 0``, ``swath > 0``;
- ``homes``, when given, of the shape of ``agents`` (absent: the starts);
- every area inside the unit square and every agent's start and home in it
  (all within ``GEOMETRY_TOLERANCE`` = 1e-6, which absorbs float32 rounding
  of ``c +- r`` near the border); a start or home may lie on or inside an
  area (an agent stands there after finishing it);
- no two areas overlap: refused when the interiors intersect, i.e.
  ``|dx| < r_i + r_j`` and ``|dy| < r_i + r_j`` with a depth of more than
  ``GEOMETRY_TOLERANCE`` on both axes. Touching squares are allowed. This
  deliberately differs from the generator, which rejects closed-interval
  intersections so that it never even produces touching squares;
- a solution's ``area`` row is a permutation of ``0..n-1``, ``corner`` in
  ``0..3``, ``pattern`` in ``0..1``, and its ``agent`` column follows the
  round-robin order of :func:`~armata_jax.problem.agent_decisions`
  (``agent[t] == t mod m``).

Without ``instances`` a solution is checked on its own, its agent column
against the round-robin order for some ``m``; with them it is checked
against them as well (batch size, ``n``, the order for their ``m``).
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike

from armata_jax import problem
from armata_jax.io import overlaps
from armata_jax.problem import Instance, Solution

GEOMETRY_TOLERANCE = 1e-6
_DECISION_KEYS = ("agent", "area", "corner", "pattern")
# Elements per temporary (chunk, n, n) array in the pairwise check.
_CHUNK_ELEMENTS = 1 << 21


class InvalidInputError(ValueError):
    """An instance or solution (in memory or in a file) breaks PROBLEM.md's rules."""


# --------------------------------------------------------------------------- helpers


def _where(batched: bool, b: int) -> str:
    return f"instance {b}: " if batched else ""


def _check_dtype(name: str, array: np.ndarray, kind: str) -> None:
    """``kind`` is "float" (float32/float64) or "int" (any integer dtype)."""
    dt = array.dtype
    if kind == "float":
        ok = dt.kind == "f" and dt.itemsize in (4, 8)
        want = "float32 or float64"
    else:
        ok = dt.kind in "iu"
        want = "an integer dtype"
    if not ok:
        raise InvalidInputError(f"{name} must be {want}, got dtype {dt}")


def _first(mask: np.ndarray) -> tuple[int, ...] | None:
    """Index of the first True of ``mask`` (C order), or None."""
    flat = np.flatnonzero(mask)
    if flat.size == 0:
        return None
    return tuple(int(i) for i in np.unravel_index(flat[0], mask.shape))


def _check_finite(name: str, array: np.ndarray, batched: bool, what: str) -> None:
    """``array`` is (B, k, ...) float; name the first (instance, k) with a NaN/inf."""
    bad = ~np.isfinite(array)
    if array.ndim > 2:
        bad = bad.reshape(bad.shape[:2] + (-1,)).any(axis=-1)
    idx = _first(bad)
    if idx is not None:
        b, k = idx
        value = np.asarray(array[b, k]).tolist()
        raise InvalidInputError(f"{_where(batched, b)}{name}: {what} {k} is not finite ({value})")


def _scalar_float(name: str, value: Any) -> float:
    array = np.asarray(value)
    if array.ndim != 0:
        raise InvalidInputError(f"{name} must be a scalar, got shape {array.shape}")
    _check_dtype(name, array, "float")
    return _finite_float(name, array)


def _finite_number(name: str, value: Any) -> float:
    """A real number (Python, NumPy or 0-d array of any real dtype), finite."""
    array = np.asarray(value)
    if array.ndim != 0 or array.dtype.kind not in "iuf":
        raise InvalidInputError(f"{name} must be a real number, got {value!r}")
    return _finite_float(name, array)


def _finite_float(name: str, array: np.ndarray) -> float:
    v = float(array)
    if not math.isfinite(v):
        raise InvalidInputError(f"{name} is not finite ({v})")
    return v


def check_objective(objective: Any) -> str:
    """``objective`` if ``problem.check_objective`` accepts it, else
    :class:`InvalidInputError` (the value cut short: it may come from a file)."""
    try:
        return problem.check_objective(objective)
    except ValueError:
        raise InvalidInputError(
            f"objective must be one of {', '.join(map(repr, problem.OBJECTIVES))}, got {_brief(objective)}") from None


def _brief(value: Any, limit: int = 80) -> str:
    """``repr(value)`` for a message, cut to ``limit`` characters (a value read
    from a file may be long, or nested deeper than ``repr`` can go)."""
    try:
        text = repr(value)
    except RecursionError:
        text = "[[[..."
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _scalar_bool(name: str, value: Any) -> bool:
    array = np.asarray(value)
    if array.ndim != 0:
        raise InvalidInputError(f"{name} must be a scalar, got shape {array.shape}")
    if array.dtype.kind == "b":
        return bool(array)
    if array.dtype.kind in "iu" and int(array) in (0, 1):
        return bool(int(array))
    raise InvalidInputError(f"{name} must be a bool (or integer 0/1), got {array.dtype} {array.tolist()!r}")


# ------------------------------------------------------------------- instance checks


def validate_instances(
    agents: ArrayLike,
    centers: ArrayLike,
    half_sizes: ArrayLike,
    swath: ArrayLike = problem.DEFAULT_SWATH,
    return_to_start: ArrayLike = True,
    homes: ArrayLike | None = None,
    ready: ArrayLike | None = None,
    objective: Any = "sum",
) -> None:
    """Raise :class:`InvalidInputError` unless the arrays describe valid instances.

    One instance: ``agents (m, 2)``, ``centers (n, 2)``, ``half_sizes (n,)``
    and optionally ``homes (m, 2)`` and ``ready (m,)`` (finite, >= 0); a
    batch: the same with a leading ``B``. ``swath`` is a float scalar,
    ``return_to_start`` a bool (or 0/1) scalar and ``objective`` one of
    ``problem.OBJECTIVES``. See the module docstring.
    """
    check_objective(objective)
    agents, centers, half_sizes = np.asarray(agents), np.asarray(centers), np.asarray(half_sizes)
    for name, array in (("agents", agents), ("centers", centers), ("half_sizes", half_sizes)):
        _check_dtype(name, array, "float")
    if homes is not None:
        homes = np.asarray(homes)
        _check_dtype("homes", homes, "float")
    if half_sizes.ndim not in (1, 2):
        raise InvalidInputError(
            f"half_sizes must have shape (n,) or (B, n), got {half_sizes.shape}"
        )
    batched = half_sizes.ndim == 2
    lead = "(B, " if batched else "("
    for name, array, k in (("agents", agents, "m"), ("centers", centers, "n")):
        if array.ndim != half_sizes.ndim + 1 or array.shape[-1] != 2:
            raise InvalidInputError(f"{name} must have shape {lead}{k}, 2), got {array.shape}")
    if batched:
        sizes = {"agents": agents.shape[0], "centers": centers.shape[0], "half_sizes": half_sizes.shape[0]}
        if len(set(sizes.values())) != 1:
            raise InvalidInputError(
                "batch sizes differ: " + ", ".join(f"{k} has B={v}" for k, v in sizes.items())
            )
        if half_sizes.shape[0] < 1:
            raise InvalidInputError("the batch is empty (B = 0)")
    if centers.shape[-2] != half_sizes.shape[-1]:
        raise InvalidInputError(
            f"centers has n={centers.shape[-2]} areas but half_sizes has n={half_sizes.shape[-1]}"
        )
    if homes is not None and homes.shape != agents.shape:
        raise InvalidInputError(f"homes must have the shape of agents {agents.shape}, got {homes.shape}")
    if ready is not None:
        ready = np.asarray(ready)
        if ready.dtype.kind not in "iuf" or ready.dtype == bool:
            raise InvalidInputError(f"ready must hold numbers, got dtype {ready.dtype}")
        if ready.shape != agents.shape[:-1]:
            raise InvalidInputError(f"ready must have one entry per agent, shape {agents.shape[:-1]}, "
                                    f"got {ready.shape}")
    if agents.shape[-2] < 1:
        raise InvalidInputError("there must be at least one agent (m >= 1), got m=0")
    if half_sizes.shape[-1] < 1:
        raise InvalidInputError("there must be at least one area (n >= 1), got n=0")
    w = _scalar_float("swath", swath)
    if not w > 0:
        raise InvalidInputError(f"swath must be positive, got {w}")
    _scalar_bool("return_to_start", return_to_start)

    # Batch form, float64 (exact for float32 input).
    A = agents.astype(np.float64).reshape((-1,) + agents.shape[-2:])
    C = centers.astype(np.float64).reshape((-1,) + centers.shape[-2:])
    R = half_sizes.astype(np.float64).reshape((-1, half_sizes.shape[-1]))
    _check_finite("agents", A, batched, "agent")
    H = None if homes is None else homes.astype(np.float64).reshape(A.shape)
    if H is not None:
        _check_finite("homes", H, batched, "agent")
    if ready is not None:
        T = ready.astype(np.float64).reshape(A.shape[:-1])
        idx = _first(~(T >= 0))  # NaN fails too
        if idx is not None:
            b, a = idx
            raise InvalidInputError(f"{_where(batched, b)}ready of agent {a} must be a finite time >= 0, "
                                    f"got {T[b, a]}")
        _check_finite("ready", T[..., None], batched, "agent")
    _check_finite("centers", C, batched, "area")
    _check_finite("half_sizes", R, batched, "area")
    idx = _first(~(R > 0))
    if idx is not None:
        b, i = idx
        raise InvalidInputError(f"{_where(batched, b)}area {i} has non-positive half size {R[b, i]}")

    tol = GEOMETRY_TOLERANCE
    low, high = C - R[..., None], C + R[..., None]
    outside = ((low < -tol) | (high > 1 + tol)).any(axis=-1)
    idx = _first(outside)
    if idx is not None:
        b, i = idx
        raise InvalidInputError(
            f"{_where(batched, b)}area {i} (centre {C[b, i].tolist()}, half size {R[b, i]}) "
            f"is not inside the unit square (corners from {low[b, i].tolist()} to {high[b, i].tolist()})"
        )
    for what, points in (("agent", A), ("home of agent", H)):
        idx = None if points is None else _first(((points < -tol) | (points > 1 + tol)).any(axis=-1))
        if idx is not None:
            b, a = idx
            raise InvalidInputError(
                f"{_where(batched, b)}{what} {a} at {points[b, a].tolist()} is outside the unit square")

    num_batch, n = A.shape[0], R.shape[1]
    if n * n <= _CHUNK_ELEMENTS:  # every pair, a chunk of maps at once
        upper = _upper(n)

        def overlap(rows: slice) -> np.ndarray:
            c, r = C[rows], R[rows]
            reach = r[:, :, None] + r[:, None, :] - tol
            gap = np.abs(c[:, :, None, :] - c[:, None, :, :])
            return (gap[..., 0] < reach) & (gap[..., 1] < reach) & upper

        idx = _first_in_chunks(num_batch, n * n, overlap)
    else:  # the same pair from a grid of cells, in memory linear in n
        pairs = ((b, overlaps.first_overlap(C[b], R[b], tol)) for b in range(num_batch))
        idx = next(((b, *pair) for b, pair in pairs if pair is not None), None)
    if idx is not None:
        b, i, j = idx
        raise InvalidInputError(f"{_where(batched, b)}{_area(C, R, b, i)} overlaps {_area(C, R, b, j)}")


@functools.lru_cache(maxsize=64)
def _upper(n: int) -> np.ndarray:
    """The pairs ``i < j`` of ``n`` areas (read-only: shared between calls)."""
    upper = np.triu(np.ones((n, n), bool), k=1)
    upper.flags.writeable = False
    return upper


def _area(centers: np.ndarray, half_sizes: np.ndarray, b: int, i: int) -> str:
    return f"area {i} (centre {centers[b, i].tolist()}, half size {half_sizes[b, i]})"


def _first_in_chunks(num_batch: int, per_map: int, bad: Callable[[slice], np.ndarray]) -> tuple[int, ...] | None:
    """:func:`_first` of ``bad(rows)`` over the batch, evaluated on chunks of
    maps so that the pairwise arrays stay under ``_CHUNK_ELEMENTS``."""
    chunk = max(1, _CHUNK_ELEMENTS // max(per_map, 1))
    for start in range(0, num_batch, chunk):
        idx = _first(bad(slice(start, start + chunk)))
        if idx is not None:
            return (idx[0] + start,) + tuple(idx[1:])
    return None


# ------------------------------------------------------------------- solution checks


def _solution_arrays(solution: Solution) -> dict[str, np.ndarray]:
    out = {}
    for key in _DECISION_KEYS:
        array = np.asarray(getattr(solution, key))
        _check_dtype(key, array, "int")
        out[key] = array
    return out


def _agent_column(num_areas: int, num_agents: int) -> np.ndarray:
    """(n,) int64 agent of each decision, from :func:`~armata_jax.problem.agent_decisions`."""
    column = np.zeros(num_areas, np.int64)
    # With m >= n every decision is its agent's first (agent t), as with m = n:
    # the cap keeps the work O(n) for an absurd m read from a file.
    for a, steps in enumerate(problem.agent_decisions(num_areas, min(num_agents, num_areas))):
        column[steps] = a
    return column


def _validate_decisions(arrays: dict[str, np.ndarray], batched: bool, num_agents: int | None) -> None:
    """Shared checks of the four decision arrays (already integer)."""
    shape = arrays["area"].shape
    want = "(B, n)" if batched else "(n,)"
    if len(shape) != (2 if batched else 1):
        raise InvalidInputError(f"area must have shape {want}, got {shape}")
    for key in _DECISION_KEYS:
        if arrays[key].shape != shape:
            raise InvalidInputError(f"{key} has shape {arrays[key].shape} but area has shape {shape}")
    if batched and shape[0] < 1:
        raise InvalidInputError("the batch is empty (B = 0)")
    n = shape[-1]
    if n < 1:
        raise InvalidInputError("a solution must have at least one decision (n >= 1), got n=0")
    agent, area, corner, pattern = (arrays[k].reshape(-1, n).astype(np.int64) for k in _DECISION_KEYS)
    t = np.arange(n)

    # Round-robin order: agent[t] == t mod m (m inferred when not given).
    if num_agents is None:
        idx = _first(agent < 0)
        if idx is not None:
            b, s = idx
            raise InvalidInputError(f"{_where(batched, b)}decision {s} has agent {agent[b, s]} < 0")
        # m = max(agent) + 1 per row, capped at n (see _agent_column); the cap
        # also keeps a huge agent value from overflowing the + 1.
        m_rows, row_of = np.unique(np.minimum(agent.max(axis=1), n - 1) + 1, return_inverse=True)
        expected = np.stack([_agent_column(n, int(m)) for m in m_rows])[row_of.reshape(-1)]
        rule = "t mod m"
    else:
        expected = np.broadcast_to(_agent_column(n, int(num_agents)), agent.shape)
        rule = f"t mod m, m={num_agents}"
    idx = _first(agent != expected)
    if idx is not None:
        b, s = idx
        raise InvalidInputError(
            f"{_where(batched, b)}decision {s} belongs to agent {agent[b, s]}, breaking the round-robin "
            f"order (expected agent {expected[b, s]} = {rule})"
        )

    idx = _first((area < 0) | (area >= n))
    if idx is not None:
        b, s = idx
        raise InvalidInputError(f"{_where(batched, b)}decision {s} assigns area {area[b, s]}, not in 0..{n - 1}")
    bad_rows = np.flatnonzero((np.sort(area, axis=1) != t[None, :]).any(axis=1))
    if bad_rows.size:
        b = int(bad_rows[0])
        row = area[b]
        first_at = {}
        duplicate = None
        for s, j in enumerate(row.tolist()):
            if j in first_at:
                duplicate = (s, j, first_at[j])
                break
            first_at[j] = s
        missing = sorted(set(range(n)) - set(row.tolist()))
        s, j, earlier = duplicate  # a row of n in-range values that is no permutation repeats one
        raise InvalidInputError(
            f"{_where(batched, b)}not a permutation of the areas: decision {s} assigns area {j}, already "
            f"assigned at decision {earlier}; area {missing[0]} is never assigned"
            + (f" ({len(missing)} areas missing)" if len(missing) > 1 else "")
        )
    for key, values, count in (("corner", corner, problem.NUM_CORNERS), ("pattern", pattern, problem.NUM_PATTERNS)):
        idx = _first((values < 0) | (values >= count))
        if idx is not None:
            b, s = idx
            raise InvalidInputError(
                f"{_where(batched, b)}decision {s} has {key} {values[b, s]}, not in 0..{count - 1}"
            )


def _validate_float_column(name: str, values: Any, size: int, nonnegative: bool = False) -> np.ndarray:
    array = np.asarray(values)
    _check_dtype(name, array, "float")
    if array.shape != (size,):
        raise InvalidInputError(f"{name} must have shape (B,) = ({size},), got {array.shape}")
    idx = _first(~np.isfinite(array))
    if idx is not None:
        raise InvalidInputError(f"instance {idx[0]}: {name} is not finite ({array[idx[0]]})")
    if nonnegative:
        idx = _first(array < 0)
        if idx is not None:
            raise InvalidInputError(f"instance {idx[0]}: {name} is negative ({array[idx[0]]})")
    return array


def validate_solutions(instances: Instance | None, solution: Solution) -> None:
    """Raise :class:`InvalidInputError` unless ``solution`` solves ``instances``.

    Batched (``(B, n)`` decisions, an Instance with leading ``B``) or one
    instance (``(n,)`` decisions). ``instances`` must be unpadded. With
    ``instances=None`` only the checks that need no instance are made (the
    batch form is then taken from ``solution.area.ndim``).
    """
    arrays = _solution_arrays(solution)
    if instances is None:
        batched = arrays["area"].ndim == 2
        _validate_decisions(arrays, batched, None)
        return
    hs_shape = np.shape(instances.half_sizes)
    batched = len(hs_shape) == 2
    n, m = hs_shape[-1], np.shape(instances.agents)[-2]
    shape = arrays["area"].shape
    if batched:
        if len(shape) != 2:
            raise InvalidInputError(f"area must have shape (B, n) = {hs_shape}, got {shape}")
        if shape[0] != hs_shape[0]:
            raise InvalidInputError(f"the solutions are for B={shape[0]} instances, but there are B={hs_shape[0]}")
    elif len(shape) != 1:
        raise InvalidInputError(f"area must have shape (n,) = ({n},) for one instance, got {shape}")
    if shape[-1] != n:
        raise InvalidInputError(f"the solutions have n={shape[-1]} decisions, but the instances have n={n} areas")
    _validate_decisions(arrays, batched, m)
