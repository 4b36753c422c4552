"""PROBLEM.md's file formats, with validation.

Instances
    ``load_instance(path) -> Instance`` / ``save_instance(path, instance)``
        One instance as JSON: ``{"agents": [[x, y], ...], "centers": [[x, y], ...],
        "half_sizes": [r, ...], "swath": 0.01, "return_to_start": true}``.
        ``swath`` and ``return_to_start`` are optional on load (defaults 0.01 and
        true); other keys are refused (a typo must not be silently ignored).
    ``load_instances(path) -> Instance`` / ``save_instances(path, instances)``
        A batch of one size as ``.npz``: ``agents (B, m, 2)``, ``centers (B, n, 2)``,
        ``half_sizes (B, n)`` (float32 or float64), scalars ``swath`` (float) and
        ``return_to_start`` (bool, or integer 0/1). Extra keys are ignored.

    Loaded instances are unpadded float32 :class:`~armata_jax.problem.Instance`
    objects (batched: leading dimension ``B``) built by
    :func:`~armata_jax.problem.make_instance`; validation runs in float64 on the
    values as stored. A saved instance must be unpadded and, for a batch, share
    one ``swath`` and one ``return_to_start``.

Solutions
    ``load_solutions(path, instances=None) -> (Solution, cost | None, seconds | None)``
    ``save_solutions(path, solution, cost, seconds=None, instances=None)``
        A batch as ``.npz``: ``agent``, ``area``, ``corner``, ``pattern`` (B, n)
        integers (row ``t`` is decision ``t``), ``cost (B,)`` float and optionally
        ``seconds (B,)`` float. ``cost`` is always written; a file without it
        still loads (``cost`` is then ``None``). Loaded decisions are int32.
    ``load_solution_json(path, num_agents) -> Solution``
    ``save_solution_json(path, solution, cost, makespan, num_agents=None)``
        One solution as JSON ``{"routes": [[[area, corner, pattern], ...] per
        agent], "cost": c, "makespan": c}``. Decision ``t`` is entry ``t // m``
        of agent ``t mod m``'s route. ``num_agents`` defaults to
        ``max(agent) + 1``, which is only right when ``n >= m``: pass it when
        agents may be left without areas. Keys other than these three are
        refused; ``cost``/``makespan`` are optional on load.
    ``solution_to_routes(solution, num_agents)`` / ``routes_to_solution(routes)``
        The conversion between decision order and routes on its own.

    Without ``instances`` a solution is checked on its own (shapes, integer
    dtypes, a permutation of ``0..n-1``, corner/pattern ranges, a round-robin
    agent column for some ``m``); with them it is checked against them as well
    (batch size, ``n``, ``agent[t] == t mod m``).

Validation
    ``validate_instances(agents, centers, half_sizes, swath, return_to_start)``
    on array-likes (one instance or a batch, told apart by ``half_sizes.ndim``)
    and ``validate_solutions(instances, solution)`` raise
    :class:`InvalidInputError` (a ``ValueError``) whose message names the
    problem and where it is (instance index in a batch, agent / area /
    decision index). Loading and saving both validate: nothing invalid is
    read in or written out. The rules:

    - shapes and dtypes as above (float arrays must be float32/float64, integer
      arrays integers), ``m >= 1``, ``n >= 1``, ``B >= 1``; every number finite;
    - ``half_sizes > 0``, ``swath > 0``;
    - every area inside the unit square and every agent in it (both within
      ``GEOMETRY_TOLERANCE`` = 1e-6, which absorbs float32 rounding of
      ``c +- r`` near the border);
    - no two areas overlap: refused when the interiors intersect, i.e.
      ``|dx| < r_i + r_j`` and ``|dy| < r_i + r_j`` with a depth of more than
      ``GEOMETRY_TOLERANCE`` on both axes. Touching squares are allowed. This
      deliberately differs from the generator, which rejects closed-interval
      intersections so that it never even produces touching squares;
    - no agent inside an area, closed: ``|ax - cx| <= r`` and ``|ay - cy| <= r``
      (an agent on the boundary counts as inside), compared exactly;
    - a solution's ``area`` row is a permutation of ``0..n-1``, ``corner`` in
      ``0..3``, ``pattern`` in ``0..1``, ``agent[t] == t mod m``.

Every save writes a temporary file next to the destination and
``os.replace``-s it into place; on any failure the temporary file is removed
and the destination is left as it was.
"""

from __future__ import annotations

import json
import math
import numbers
import os
import tempfile
from typing import Any, Callable

import numpy as np

from armata_jax import problem
from armata_jax.problem import Instance, Solution

__all__ = [
    "GEOMETRY_TOLERANCE",
    "InvalidInputError",
    "load_instance",
    "save_instance",
    "load_instances",
    "save_instances",
    "load_solutions",
    "save_solutions",
    "load_solution_json",
    "save_solution_json",
    "solution_to_routes",
    "routes_to_solution",
    "validate_instances",
    "validate_solutions",
]

GEOMETRY_TOLERANCE = 1e-6
_INSTANCE_JSON_KEYS = ("agents", "centers", "half_sizes", "swath", "return_to_start")
_SOLUTION_JSON_KEYS = ("routes", "cost", "makespan")
_DECISION_KEYS = ("agent", "area", "corner", "pattern")
# Elements per temporary (chunk, n, n) / (chunk, m, n) array in the pairwise checks.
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
    v = float(array)
    if not math.isfinite(v):
        raise InvalidInputError(f"{name} is not finite ({v})")
    return v


def _finite_number(name: str, value: Any) -> float:
    """A real number (Python, NumPy or 0-d array of any real dtype), finite."""
    array = np.asarray(value)
    if array.ndim != 0 or array.dtype.kind not in "iuf":
        raise InvalidInputError(f"{name} must be a real number, got {value!r}")
    v = float(array)
    if not math.isfinite(v):
        raise InvalidInputError(f"{name} is not finite ({v})")
    return v


def _scalar_bool(name: str, value: Any) -> bool:
    array = np.asarray(value)
    if array.ndim != 0:
        raise InvalidInputError(f"{name} must be a scalar, got shape {array.shape}")
    if array.dtype.kind == "b":
        return bool(array)
    if array.dtype.kind in "iu" and int(array) in (0, 1):
        return bool(int(array))
    raise InvalidInputError(f"{name} must be a bool (or integer 0/1), got {array.dtype} {array.tolist()!r}")


def _atomic_write(path, write: Callable[[Any], None], binary: bool) -> None:
    """Write through ``write(file)`` to a temporary file beside ``path``, then
    ``os.replace`` it into place; on any failure remove it, leave ``path`` alone."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=directory)
    except OSError as e:  # name the destination, not the temporary file
        raise type(e)(e.errno, e.strerror, path) from None
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(e, OSError) and e.errno is not None:
            raise type(e)(e.errno, e.strerror, path) from e
        raise


def _prefixed(path, error: InvalidInputError) -> InvalidInputError:
    return InvalidInputError(f"{os.fspath(path)}: {error}")


def _read_npz(path) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file (no pickles); OSError for a missing file."""
    try:
        data = np.load(os.fspath(path), allow_pickle=False)
    except OSError:
        raise
    except Exception as e:  # a pickle (refused), garbage, ...
        raise InvalidInputError(f"{os.fspath(path)}: not a valid .npz file ({type(e).__name__}: {e})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise InvalidInputError(f"{os.fspath(path)}: not an .npz archive (a single .npy array?)")
    try:
        with data:
            return {key: data[key] for key in data.files}
    except OSError:
        raise
    except Exception as e:  # a corrupt member, object arrays (pickles refused), ...
        raise InvalidInputError(f"{os.fspath(path)}: not a valid .npz file ({type(e).__name__}: {e})") from None


def _read_json(path) -> Any:
    try:
        with open(os.fspath(path), encoding="utf-8") as f:
            return json.load(f)
    except UnicodeDecodeError as e:
        raise InvalidInputError(f"{os.fspath(path)}: not a UTF-8 JSON file ({e})") from None
    except json.JSONDecodeError as e:
        raise InvalidInputError(f"{os.fspath(path)}: invalid JSON ({e})") from None


def _require_keys(data: dict, keys, source: str) -> None:
    missing = [k for k in keys if k not in data]
    if missing:
        raise InvalidInputError(f"missing key(s) {', '.join(missing)} in {source}")


# ------------------------------------------------------------------- instance checks


def validate_instances(agents, centers, half_sizes, swath=problem.DEFAULT_SWATH, return_to_start=True) -> None:
    """Raise :class:`InvalidInputError` unless the arrays describe valid instances.

    One instance: ``agents (m, 2)``, ``centers (n, 2)``, ``half_sizes (n,)``; a
    batch: the same with a leading ``B``. ``swath`` is a float scalar and
    ``return_to_start`` a bool (or 0/1) scalar. See the module docstring.
    """
    agents, centers, half_sizes = np.asarray(agents), np.asarray(centers), np.asarray(half_sizes)
    for name, array in (("agents", agents), ("centers", centers), ("half_sizes", half_sizes)):
        _check_dtype(name, array, "float")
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
    idx = _first(((A < -tol) | (A > 1 + tol)).any(axis=-1))
    if idx is not None:
        b, a = idx
        raise InvalidInputError(f"{_where(batched, b)}agent {a} at {A[b, a].tolist()} is outside the unit square")

    num_batch, m, n = A.shape[0], A.shape[1], R.shape[1]
    upper = np.triu(np.ones((n, n), bool), k=1)
    chunk = max(1, _CHUNK_ELEMENTS // (n * n))
    for start in range(0, num_batch, chunk):
        c, r = C[start : start + chunk], R[start : start + chunk]
        reach = r[:, :, None] + r[:, None, :] - tol
        gap = np.abs(c[:, :, None, :] - c[:, None, :, :])
        overlap = (gap[..., 0] < reach) & (gap[..., 1] < reach) & upper
        idx = _first(overlap)
        if idx is not None:
            b, i, j = idx
            b += start
            raise InvalidInputError(
                f"{_where(batched, b)}area {i} (centre {C[b, i].tolist()}, half size {R[b, i]}) overlaps "
                f"area {j} (centre {C[b, j].tolist()}, half size {R[b, j]})"
            )
    chunk = max(1, _CHUNK_ELEMENTS // (m * n))
    for start in range(0, num_batch, chunk):
        a, c, r = A[start : start + chunk], C[start : start + chunk], R[start : start + chunk]
        gap = np.abs(a[:, :, None, :] - c[:, None, :, :])  # (b, m, n, 2)
        inside = (gap <= r[:, None, :, None]).all(axis=-1)
        idx = _first(inside)
        if idx is not None:
            b, ag, i = idx
            b += start
            raise InvalidInputError(
                f"{_where(batched, b)}agent {ag} at {A[b, ag].tolist()} is inside (or on the boundary of) "
                f"area {i} (centre {C[b, i].tolist()}, half size {R[b, i]})"
            )


def _instance_to_numpy(instance: Instance, batched: bool) -> dict[str, Any]:
    """An in-memory Instance as the arrays of the file formats (validated)."""
    hs = np.asarray(instance.half_sizes)
    if batched and hs.ndim != 2:
        raise InvalidInputError(
            f"expected a batch of instances (half_sizes (B, n)), got half_sizes of shape {hs.shape}; "
            "use save_instance for one instance"
        )
    if not batched and hs.ndim != 1:
        raise InvalidInputError(
            f"expected one instance (half_sizes (n,)), got half_sizes of shape {hs.shape}; "
            "use save_instances for a batch"
        )
    for mask_name in ("area_mask", "agent_mask"):
        mask = np.asarray(getattr(instance, mask_name))
        idx = _first(~mask.astype(bool))
        if idx is not None:
            where = f"instance {idx[0]}: " if batched else ""
            raise InvalidInputError(f"{where}padded instance ({mask_name} is False at {idx[-1]}); save unpadded instances")
    out = {}
    for field in ("swath", "return_to_start"):
        values = np.asarray(getattr(instance, field))
        flat = values.reshape(-1)
        if flat.size and np.any(flat != flat[0]):
            b = int(np.flatnonzero(flat != flat[0])[0])
            raise InvalidInputError(
                f"instance {b}: {field} {flat[b]} differs from instance 0's {flat[0]}; "
                "a batch file holds one value for all instances"
            )
        out[field] = flat[0] if flat.size else values
    out["agents"] = np.asarray(instance.agents)
    out["centers"] = np.asarray(instance.centers)
    out["half_sizes"] = hs
    validate_instances(out["agents"], out["centers"], out["half_sizes"], out["swath"], out["return_to_start"])
    return out


# ------------------------------------------------------------------------ instances


def _json_numbers(value: Any, name: str, shape_hint: str) -> list:
    """A JSON list of numbers (or of [x, y] pairs when ``shape_hint`` says so)."""
    if not isinstance(value, list):
        raise InvalidInputError(f"{name} must be a list {shape_hint}, got {type(value).__name__}")
    pairs = shape_hint.startswith("of [x, y]")
    for k, item in enumerate(value):
        entries = item if pairs else [item]
        if pairs and (not isinstance(item, list) or len(item) != 2):
            raise InvalidInputError(f"{name}[{k}] must be [x, y], got {item!r}")
        for e in entries:
            if isinstance(e, bool) or not isinstance(e, numbers.Real):
                raise InvalidInputError(f"{name}[{k}] must hold numbers, got {item!r}")
    return value


def load_instance(path) -> Instance:
    """One instance from PROBLEM.md's JSON format (validated; float32)."""
    data = _read_json(path)
    try:
        if not isinstance(data, dict):
            raise InvalidInputError(f"an instance file must hold a JSON object, got {type(data).__name__}")
        unknown = sorted(set(data) - set(_INSTANCE_JSON_KEYS))
        if unknown:
            raise InvalidInputError(
                f"unknown key(s) {', '.join(unknown)} (allowed: {', '.join(_INSTANCE_JSON_KEYS)})"
            )
        _require_keys(data, ("agents", "centers", "half_sizes"), "the instance")
        agents = _json_numbers(data["agents"], "agents", "of [x, y] pairs")
        centers = _json_numbers(data["centers"], "centers", "of [x, y] pairs")
        half_sizes = _json_numbers(data["half_sizes"], "half_sizes", "of numbers")
        swath = data.get("swath", problem.DEFAULT_SWATH)
        if isinstance(swath, bool) or not isinstance(swath, numbers.Real):
            raise InvalidInputError(f"swath must be a number, got {swath!r}")
        rts = data.get("return_to_start", True)
        if not isinstance(rts, bool):
            raise InvalidInputError(f"return_to_start must be true or false, got {rts!r}")
        arrays = (
            np.asarray(agents, np.float64).reshape(-1, 2),
            np.asarray(centers, np.float64).reshape(-1, 2),
            np.asarray(half_sizes, np.float64).reshape(-1),
        )
        validate_instances(*arrays, np.float64(swath), rts)
    except InvalidInputError as e:
        raise _prefixed(path, e) from None
    return problem.make_instance(*arrays, swath=float(swath), return_to_start=rts)


def save_instance(path, instance: Instance) -> None:
    """Write one (unpadded) instance as JSON, atomically, after validating it."""
    arrays = _instance_to_numpy(instance, batched=False)
    data = {
        "agents": arrays["agents"].tolist(),
        "centers": arrays["centers"].tolist(),
        "half_sizes": arrays["half_sizes"].tolist(),
        "swath": float(arrays["swath"]),
        "return_to_start": bool(arrays["return_to_start"]),
    }
    text = json.dumps(data, allow_nan=False) + "\n"
    _atomic_write(path, lambda f: f.write(text), binary=False)


def load_instances(path) -> Instance:
    """A batch of instances from PROBLEM.md's ``.npz`` format (validated; float32)."""
    data = _read_npz(path)
    try:
        _require_keys(data, ("agents", "centers", "half_sizes", "swath", "return_to_start"), "the instances file")
        if data["half_sizes"].ndim != 2:
            raise InvalidInputError(
                f"half_sizes must have shape (B, n) in a batch file, got {data['half_sizes'].shape}"
            )
        validate_instances(data["agents"], data["centers"], data["half_sizes"], data["swath"], data["return_to_start"])
    except InvalidInputError as e:
        raise _prefixed(path, e) from None
    return problem.make_instance(
        data["agents"],
        data["centers"],
        data["half_sizes"],
        swath=float(data["swath"]),
        return_to_start=_scalar_bool("return_to_start", data["return_to_start"]),
    )


def save_instances(path, instances: Instance) -> None:
    """Write a batch of (unpadded) instances as ``.npz``, atomically, after validating it."""
    arrays = _instance_to_numpy(instances, batched=True)
    arrays["swath"] = np.asarray(arrays["swath"], arrays["agents"].dtype)
    arrays["return_to_start"] = np.asarray(bool(arrays["return_to_start"]))
    _atomic_write(path, lambda f: np.savez(f, **arrays), binary=True)


# ------------------------------------------------------------------- solution checks


def _solution_arrays(solution: Solution) -> dict[str, np.ndarray]:
    out = {}
    for key in _DECISION_KEYS:
        array = np.asarray(getattr(solution, key))
        _check_dtype(key, array, "int")
        out[key] = array
    return out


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
        m_rows = np.maximum(agent.max(axis=1), 0) + 1
        expected = t[None, :] % m_rows[:, None]
        rule = "t mod m"
    else:
        expected = np.broadcast_to(t % num_agents, agent.shape)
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


# ------------------------------------------------------------------------ solutions


def _to_solution(arrays: dict[str, np.ndarray]) -> Solution:
    import jax.numpy as jnp

    return Solution(**{k: jnp.asarray(arrays[k], jnp.int32) for k in _DECISION_KEYS})


def load_solutions(path, instances: Instance | None = None) -> tuple[Solution, np.ndarray | None, np.ndarray | None]:
    """``(solution, cost, seconds)`` from a solutions ``.npz`` (validated).

    ``cost`` and ``seconds`` are the stored (B,) float arrays, ``None`` where
    absent. With ``instances`` (a batch), the solutions are checked against them.
    """
    data = _read_npz(path)
    try:
        _require_keys(data, _DECISION_KEYS, "the solutions file")
        arrays = {k: data[k] for k in _DECISION_KEYS}
        for key in _DECISION_KEYS:
            _check_dtype(key, arrays[key], "int")
        if arrays["area"].ndim != 2:
            raise InvalidInputError(f"area must have shape (B, n), got {arrays['area'].shape}")
        solution = Solution(**arrays)
        validate_solutions(instances, solution)
        size = arrays["area"].shape[0]
        cost = _validate_float_column("cost", data["cost"], size) if "cost" in data else None
        seconds = _validate_float_column("seconds", data["seconds"], size, True) if "seconds" in data else None
    except InvalidInputError as e:
        raise _prefixed(path, e) from None
    return _to_solution(arrays), cost, seconds


def save_solutions(path, solution: Solution, cost, seconds=None, instances: Instance | None = None) -> None:
    """Write a batch of solutions as ``.npz``, atomically, after validating it
    (against ``instances`` when given). ``cost`` (and ``seconds``) are (B,) floats."""
    arrays = _solution_arrays(solution)
    if arrays["area"].ndim != 2:
        raise InvalidInputError(f"area must have shape (B, n), got {arrays['area'].shape}")
    validate_solutions(instances, solution)
    size = arrays["area"].shape[0]
    out = {k: arrays[k].astype(np.int32) for k in _DECISION_KEYS}
    out["cost"] = _validate_float_column("cost", cost, size)
    if seconds is not None:
        out["seconds"] = _validate_float_column("seconds", seconds, size, True)
    _atomic_write(path, lambda f: np.savez(f, **out), binary=True)


def solution_to_routes(solution: Solution, num_agents: int) -> list[list[list[int]]]:
    """One instance's decisions as per-agent routes ``[[area, corner, pattern], ...]``
    (agents without areas get empty routes). Validates first."""
    if isinstance(num_agents, bool) or not isinstance(num_agents, numbers.Integral) or num_agents < 1:
        raise InvalidInputError(f"num_agents must be an integer >= 1, got {num_agents!r}")
    arrays = _solution_arrays(solution)
    _validate_decisions(arrays, batched=False, num_agents=int(num_agents))
    routes: list[list[list[int]]] = [[] for _ in range(int(num_agents))]
    for t, (j, k, z) in enumerate(zip(arrays["area"].tolist(), arrays["corner"].tolist(), arrays["pattern"].tolist())):
        routes[t % num_agents].append([j, k, z])
    return routes


def routes_to_solution(routes: Any) -> Solution:
    """Per-agent routes (``m = len(routes)``) back to decision order; decision
    ``t`` is entry ``t // m`` of route ``t mod m``. Validates the result, and
    that route ``a`` has exactly ``areas_per_agent(n, m)[a]`` entries."""
    if not isinstance(routes, list) or not routes:
        raise InvalidInputError("routes must be a non-empty list with one route per agent")
    for a, route in enumerate(routes):
        if not isinstance(route, list):
            raise InvalidInputError(f"route of agent {a} must be a list, got {type(route).__name__}")
        for e, entry in enumerate(route):
            if (
                not isinstance(entry, list)
                or len(entry) != 3
                or any(isinstance(v, bool) or not isinstance(v, numbers.Integral) for v in entry)
            ):
                raise InvalidInputError(
                    f"agent {a}, route entry {e}: must be [area, corner, pattern] integers, got {entry!r}"
                )
    m = len(routes)
    n = sum(len(route) for route in routes)
    if n < 1:
        raise InvalidInputError("the routes hold no areas (n >= 1 required)")
    counts = problem.areas_per_agent(n, m)
    for a, (route, count) in enumerate(zip(routes, counts)):
        if len(route) != count:
            raise InvalidInputError(
                f"agent {a} has {len(route)} areas, but with n={n} areas and m={m} agents the round-robin "
                f"order gives it {count}"
            )
    rows = np.array([routes[t % m][t // m] for t in range(n)], np.int64)
    arrays = {"agent": np.arange(n) % m, "area": rows[:, 0], "corner": rows[:, 1], "pattern": rows[:, 2]}
    _validate_decisions(arrays, batched=False, num_agents=m)
    return _to_solution(arrays)


def load_solution_json(path, num_agents: int) -> Solution:
    """One solution from PROBLEM.md's JSON format (decision order, int32),
    validated; ``num_agents`` must equal the number of routes."""
    data = _read_json(path)
    try:
        if not isinstance(data, dict):
            raise InvalidInputError(f"a solution file must hold a JSON object, got {type(data).__name__}")
        unknown = sorted(set(data) - set(_SOLUTION_JSON_KEYS))
        if unknown:
            raise InvalidInputError(f"unknown key(s) {', '.join(unknown)} (allowed: {', '.join(_SOLUTION_JSON_KEYS)})")
        _require_keys(data, ("routes",), "the solution")
        for key in ("cost", "makespan"):
            if key in data:
                v = data[key]
                if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                    raise InvalidInputError(f"{key} must be a finite number, got {v!r}")
        routes = data["routes"]
        if isinstance(routes, list) and len(routes) != num_agents:
            raise InvalidInputError(f"there are {len(routes)} routes, but the instance has m={num_agents} agents")
        solution = routes_to_solution(routes)
    except InvalidInputError as e:
        raise _prefixed(path, e) from None
    return solution


def save_solution_json(path, solution: Solution, cost, makespan, num_agents: int | None = None) -> None:
    """Write one instance's solution as JSON routes, atomically, after validating it.

    ``num_agents`` defaults to ``max(agent) + 1`` (right whenever ``n >= m``)."""
    arrays = _solution_arrays(solution)
    if arrays["area"].ndim != 1:
        raise InvalidInputError(f"expected one instance's solution (area of shape (n,)), got {arrays['area'].shape}")
    if num_agents is None:
        _validate_decisions(arrays, batched=False, num_agents=None)
        num_agents = int(arrays["agent"].max()) + 1
    routes = solution_to_routes(solution, num_agents)
    cost, makespan = _finite_number("cost", cost), _finite_number("makespan", makespan)
    text = json.dumps({"routes": routes, "cost": cost, "makespan": makespan}, allow_nan=False) + "\n"
    _atomic_write(path, lambda f: f.write(text), binary=False)
