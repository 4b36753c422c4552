"""PROBLEM.md's file formats: reading and writing, validated by :mod:`.validation`.

Instances
    ``load_instance(path) -> Instance`` / ``save_instance(path, instance)``
        One instance as JSON: ``{"agents": [[x, y], ...], "centers": [[x, y], ...],
        "half_sizes": [r, ...], "swath": 0.01, "return_to_start": true}`` and
        optionally ``"homes": [[x, y], ...]`` (one per agent), ``"objective":
        "sum" | "makespan"`` and ``"ready": [t, ...]`` (one per agent, >= 0).
        All but ``agents``, ``centers`` and ``half_sizes`` are optional on load
        (defaults 0.01, true, the starts, ``"sum"`` and zeros); other keys are
        refused (a typo must not be silently ignored).
    ``load_areas(path) -> (centers, half_sizes)``
        Areas alone as JSON, ``{"centers": [[x, y], ...], "half_sizes": [r, ...]}``
        (areas that arrive mid-mission: ``armata replan --add``), float64,
        each checked as a map's areas are (inside the square, no overlap).
    ``load_instances(path) -> Instance`` / ``save_instances(path, instances)``
        A batch of one size as ``.npz``: ``agents (B, m, 2)``, ``centers (B, n, 2)``,
        ``half_sizes (B, n)`` (float32 or float64), scalars ``swath`` (float) and
        ``return_to_start`` (bool, or integer 0/1), and optionally ``homes
        (B, m, 2)`` (absent: the starts), a 0-d string ``objective`` and
        ``ready (B, m)``. Extra keys are ignored.

    Loaded instances are unpadded float32 :class:`~armata_jax.problem.Instance`
    objects (batched: leading dimension ``B``) built by
    :func:`~armata_jax.problem.make_instance`; validation runs in float64 on the
    values as stored. A saved instance must be unpadded and, for a batch, share
    one ``swath`` and one ``return_to_start``. ``homes`` is written only where
    some home differs from its start, ``objective`` only when it is not
    ``"sum"`` and ``ready`` only where some agent is not free at 0, so maps
    of the paper's problem keep the files they always had.

Solutions
    ``load_solutions(path, instances=None) -> (Solution, cost | None, seconds | None)``
    ``save_solutions(path, solution, cost, seconds=None, instances=None)``
        A batch as ``.npz``: ``agent``, ``area``, ``corner``, ``pattern`` (B, n)
        integers (row ``t`` is decision ``t``), ``cost (B,)``, ``makespan (B,)``
        and optionally ``seconds (B,)`` floats. ``cost`` and ``makespan`` are
        always written (``makespan`` computed from ``instances`` when not
        given); a file without them still loads, except that checked against
        instances under ``"makespan"`` it must hold ``makespan``. Loaded
        decisions are int32; :func:`stored_makespan` reads the makespans.
    ``load_solution_json(path, num_agents) -> Solution``
    ``save_solution_json(path, solution, cost, makespan, num_agents=None)``
        One solution as JSON ``{"routes": [[[area, corner, pattern], ...] per
        agent], "cost": c, "makespan": c}``. Agent ``a``'s route lists its
        decisions :func:`~armata_jax.problem.agent_decisions` ``(n, m)[a]`` in
        order (decision ``t`` is entry ``t // m`` of agent ``t mod m``'s route).
        ``num_agents`` defaults to ``max(agent) + 1``, which is only right when
        ``n >= m``: pass it when agents may be left without areas. Keys other
        than these three are refused; ``cost``/``makespan`` are optional on load.
    ``solution_to_routes(solution, num_agents)`` / ``routes_to_solution(routes)``
        The conversion between decision order and routes on its own.

Decoded JSON
    ``instance_from_json(data)``, ``instance_json(instance)``,
    ``areas_from_json(data)``, ``solution_from_json(data, num_agents)`` and
    ``solution_json(solution, cost, makespan, num_agents)``: the JSON formats as Python objects (what
    ``json.loads`` gives), with the same validation: the service's bodies.

Either format
    ``file_format(path) -> "npz" | "json"`` decides by content (a zip archive,
    or text opening with ``{``), else by suffix; other files are refused with a
    message naming the formats. ``read_instances(path)`` reads either map
    format as a batch (a JSON map as a batch of one) and
    ``read_solutions(path, instances)`` either plan format; the command line
    uses these.

Loading and saving both validate: nothing invalid is read in or written out.
Every save writes a temporary file next to the destination and
``os.replace``-s it into place; on any failure the temporary file is removed
and the destination is left as it was.
"""

from __future__ import annotations

import json
import math
import numbers
import os
import sys
import tempfile
from typing import Any, Callable, Union

import numpy as np
from numpy.typing import ArrayLike

from armata_jax import problem
from armata_jax.io.validation import (
    _DECISION_KEYS,
    InvalidInputError,
    _agent_column,
    _brief,
    _check_dtype,
    _finite_number,
    _first,
    _scalar_bool,
    _solution_arrays,
    _validate_decisions,
    _validate_float_column,
    check_objective,
    validate_instances,
    validate_solutions,
)
from armata_jax.problem import Instance, Solution

_INSTANCE_JSON_KEYS = ("agents", "centers", "half_sizes", "swath", "return_to_start", "homes", "objective", "ready")
_SOLUTION_JSON_KEYS = ("routes", "cost", "makespan")
_AREAS_JSON_KEYS = ("centers", "half_sizes")

PathLike = Union[str, os.PathLike]


# --------------------------------------------------------------------------- helpers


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
    except RecursionError:  # the decoder recurses once per level of nesting
        raise InvalidInputError(f"{os.fspath(path)}: invalid JSON (arrays nested too deeply: more than "
                                f"about {sys.getrecursionlimit()} levels)") from None


def _check_json_object(data: Any, what: str, allowed: tuple[str, ...]) -> None:
    """``data`` is a JSON object with no key outside ``allowed``."""
    if not isinstance(data, dict):
        raise InvalidInputError(f"{what} must hold a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise InvalidInputError(f"unknown key(s) {', '.join(unknown)} (allowed: {', '.join(allowed)})")


def _require_keys(data: dict, keys, source: str) -> None:
    missing = [k for k in keys if k not in data]
    if missing:
        raise InvalidInputError(f"missing key(s) {', '.join(missing)} in {source}")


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
    homes = np.asarray(instance.homes)
    if not np.array_equal(homes, out["agents"]):
        out["homes"] = homes
    ready = np.asarray(instance.ready)
    if np.any(ready != 0):
        out["ready"] = ready
    out["objective"] = instance.objective
    out["centers"] = np.asarray(instance.centers)
    out["half_sizes"] = hs
    validate_instances(out["agents"], out["centers"], out["half_sizes"], out["swath"], out["return_to_start"],
                       out.get("homes"), out.get("ready"), out["objective"])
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
            raise InvalidInputError(f"{name}[{k}] must be [x, y], got {_brief(item)}")
        for e in entries:
            # JSON's numbers are int or float: the exact type test first, the ABC's is slow.
            if type(e) not in (int, float) and (isinstance(e, bool) or not isinstance(e, numbers.Real)):
                raise InvalidInputError(f"{name}[{k}] must hold numbers, got {_brief(item)}")
    return value


def instance_from_json(data: Any, *, host: bool = False) -> Instance:
    """One instance from PROBLEM.md's JSON object, already decoded (validated;
    float32): what :func:`load_instance` reads, and ``armata serve``'s body
    (``host``: numpy arrays, ``problem.make_instance``'s)."""
    _check_json_object(data, "an instance", _INSTANCE_JSON_KEYS)
    _require_keys(data, ("agents", "centers", "half_sizes"), "the instance")
    agents = _json_numbers(data["agents"], "agents", "of [x, y] pairs")
    centers = _json_numbers(data["centers"], "centers", "of [x, y] pairs")
    half_sizes = _json_numbers(data["half_sizes"], "half_sizes", "of numbers")
    swath = data.get("swath", problem.DEFAULT_SWATH)
    if isinstance(swath, bool) or not isinstance(swath, numbers.Real):
        raise InvalidInputError(f"swath must be a number, got {_brief(swath)}")
    rts = data.get("return_to_start", True)
    if not isinstance(rts, bool):
        raise InvalidInputError(f"return_to_start must be true or false, got {_brief(rts)}")
    arrays = (
        np.asarray(agents, np.float64).reshape(-1, 2),
        np.asarray(centers, np.float64).reshape(-1, 2),
        np.asarray(half_sizes, np.float64).reshape(-1),
    )
    homes = ready = None
    if "homes" in data:
        homes = np.asarray(_json_numbers(data["homes"], "homes", "of [x, y] pairs"), np.float64).reshape(-1, 2)
    if "ready" in data:
        ready = np.asarray(_json_numbers(data["ready"], "ready", "of numbers"), np.float64).reshape(-1)
    objective = check_objective(data.get("objective", "sum"))
    validate_instances(*arrays, np.float64(swath), rts, homes, ready, objective)
    return problem.make_instance(*arrays, swath=float(swath), return_to_start=rts, homes=homes, ready=ready,
                                 objective=objective, host=host)


def load_instance(path: PathLike) -> Instance:
    """One instance from PROBLEM.md's JSON format (validated; float32)."""
    data = _read_json(path)
    try:
        return instance_from_json(data)
    except InvalidInputError as e:
        raise _prefixed(path, e) from None


def areas_from_json(data: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(centers (k, 2), half_sizes (k,))`` float64 from a decoded areas object
    (module docstring), validated as a map's areas."""
    _check_json_object(data, "an areas object", _AREAS_JSON_KEYS)
    _require_keys(data, _AREAS_JSON_KEYS, "the areas")
    centers = np.asarray(_json_numbers(data["centers"], "centers", "of [x, y] pairs"), np.float64).reshape(-1, 2)
    half_sizes = np.asarray(_json_numbers(data["half_sizes"], "half_sizes", "of numbers"), np.float64).reshape(-1)
    validate_instances(np.full((1, 2), 0.5), centers, half_sizes)
    return centers, half_sizes


def load_areas(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """``(centers (k, 2), half_sizes (k,))`` float64 from an areas JSON file
    (module docstring), validated as a map's areas."""
    data = _read_json(path)
    try:
        return areas_from_json(data)
    except InvalidInputError as e:
        raise _prefixed(path, e) from None


def instance_json(instance: Instance) -> dict[str, Any]:
    """One (unpadded) instance as PROBLEM.md's JSON object, validated first
    (``homes`` only where some home differs from its start)."""
    arrays = _instance_to_numpy(instance, batched=False)
    data = {
        "agents": arrays["agents"].tolist(),
        "centers": arrays["centers"].tolist(),
        "half_sizes": arrays["half_sizes"].tolist(),
        "swath": float(arrays["swath"]),
        "return_to_start": bool(arrays["return_to_start"]),
    }
    if "homes" in arrays:
        data["homes"] = arrays["homes"].tolist()
    if arrays["objective"] != "sum":
        data["objective"] = arrays["objective"]
    if "ready" in arrays:
        data["ready"] = arrays["ready"].tolist()
    return data


def save_instance(path: PathLike, instance: Instance) -> None:
    """Write one (unpadded) instance as JSON, atomically, after validating it."""
    text = json.dumps(instance_json(instance), allow_nan=False) + "\n"
    _atomic_write(path, lambda f: f.write(text), binary=False)


def load_instances(path: PathLike) -> Instance:
    """A batch of instances from PROBLEM.md's ``.npz`` format (validated; float32)."""
    data = _read_npz(path)
    try:
        _require_keys(data, ("agents", "centers", "half_sizes", "swath", "return_to_start"), "the instances file")
        if data["half_sizes"].ndim != 2:
            raise InvalidInputError(
                f"half_sizes must have shape (B, n) in a batch file, got {data['half_sizes'].shape}"
            )
        objective = _npz_objective(data)
        validate_instances(data["agents"], data["centers"], data["half_sizes"], data["swath"], data["return_to_start"],
                           data.get("homes"), data.get("ready"), objective)
    except InvalidInputError as e:
        raise _prefixed(path, e) from None
    return problem.make_instance(
        data["agents"],
        data["centers"],
        data["half_sizes"],
        swath=float(data["swath"]),
        return_to_start=_scalar_bool("return_to_start", data["return_to_start"]),
        homes=data.get("homes"),
        ready=data.get("ready"),
        objective=objective,
    )


def _npz_objective(data: dict[str, np.ndarray]) -> str:
    """The batch file's objective: its 0-d string ``objective``, ``"sum"`` if absent."""
    if "objective" not in data:
        return "sum"
    value = data["objective"]
    if value.shape != () or value.dtype.kind not in "US":
        raise InvalidInputError(f"objective must be a 0-d string, got an array of shape {value.shape} "
                                f"and dtype {value.dtype}")
    text = value.item()
    return check_objective(text.decode() if isinstance(text, bytes) else str(text))


def save_instances(path: PathLike, instances: Instance) -> None:
    """Write a batch of (unpadded) instances as ``.npz``, atomically, after validating it."""
    arrays = _instance_to_numpy(instances, batched=True)
    arrays["swath"] = np.asarray(arrays["swath"], arrays["agents"].dtype)
    arrays["return_to_start"] = np.asarray(bool(arrays["return_to_start"]))
    if arrays["objective"] == "sum":
        del arrays["objective"]
    else:
        arrays["objective"] = np.asarray(arrays["objective"])
    _atomic_write(path, lambda f: np.savez(f, **arrays), binary=True)


# ------------------------------------------------------------------------ solutions


def _to_solution(arrays: dict[str, np.ndarray]) -> Solution:
    import jax.numpy as jnp

    return Solution(**{k: jnp.asarray(arrays[k], jnp.int32) for k in _DECISION_KEYS})


def load_solutions(
    path: PathLike, instances: Instance | None = None
) -> tuple[Solution, np.ndarray | None, np.ndarray | None]:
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
        if "makespan" in data:
            _validate_float_column("makespan", data["makespan"], size)
        elif instances is not None and instances.objective == "makespan":
            raise InvalidInputError("the solutions file has no makespan, which plans of maps under the "
                                    "\"makespan\" objective must carry")
    except InvalidInputError as e:
        raise _prefixed(path, e) from None
    return _to_solution(arrays), cost, seconds


def stored_makespan(path: PathLike) -> np.ndarray | None:
    """The (B,) ``makespan`` column of a solutions ``.npz`` (validated), None if absent."""
    data = _read_npz(path)
    if "makespan" not in data:
        return None
    try:
        return _validate_float_column("makespan", data["makespan"], int(np.shape(data["makespan"])[0]))
    except InvalidInputError as e:
        raise _prefixed(path, e) from None


def save_solutions(
    path: PathLike,
    solution: Solution,
    cost: ArrayLike,
    seconds: ArrayLike | None = None,
    instances: Instance | None = None,
    makespan: ArrayLike | None = None,
) -> None:
    """Write a batch of solutions as ``.npz``, atomically, after validating it
    (against ``instances`` when given). ``cost``, ``makespan`` (and
    ``seconds``) are (B,) floats; ``makespan`` None: computed from
    ``instances``, which must then be given."""
    arrays = _solution_arrays(solution)
    if arrays["area"].ndim != 2:
        raise InvalidInputError(f"area must have shape (B, n), got {arrays['area'].shape}")
    validate_solutions(instances, solution)
    size = arrays["area"].shape[0]
    out = {k: arrays[k].astype(np.int32) for k in _DECISION_KEYS}
    out["cost"] = _validate_float_column("cost", cost, size)
    if seconds is not None:
        out["seconds"] = _validate_float_column("seconds", seconds, size, True)
    if makespan is None:
        if instances is None:
            raise InvalidInputError("save_solutions needs the makespans, or the instances to compute them")
        import jax

        makespan = np.asarray(jax.vmap(problem.evaluate)(instances, Solution(
            **{k: np.asarray(arrays[k], np.int32) for k in _DECISION_KEYS}))[1])
    out["makespan"] = _validate_float_column("makespan", makespan, size)
    _atomic_write(path, lambda f: np.savez(f, **out), binary=True)


def solution_to_routes(solution: Solution, num_agents: int) -> list[list[list[int]]]:
    """One instance's decisions as per-agent routes ``[[area, corner, pattern], ...]``
    (agents without areas get empty routes). Validates first."""
    if isinstance(num_agents, bool) or not isinstance(num_agents, numbers.Integral) or num_agents < 1:
        raise InvalidInputError(f"num_agents must be an integer >= 1, got {num_agents!r}")
    arrays = _solution_arrays(solution)
    _validate_decisions(arrays, batched=False, num_agents=int(num_agents))
    area, corner, pattern = (arrays[k].tolist() for k in ("area", "corner", "pattern"))
    return [
        [[area[t], corner[t], pattern[t]] for t in steps]
        for steps in problem.agent_decisions(len(area), int(num_agents))
    ]


def routes_to_solution(routes: Any) -> Solution:
    """Per-agent routes (``m = len(routes)``) back to decision order: entry ``i``
    of route ``a`` is decision ``agent_decisions(n, m)[a][i]``. Validates the
    result, and that route ``a`` has exactly ``areas_per_agent(n, m)[a]`` entries."""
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
                    f"agent {a}, route entry {e}: must be [area, corner, pattern] integers, got {_brief(entry)}"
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
    entries: list[Any] = [None] * n  # every slot is filled: the counts match
    for steps, route in zip(problem.agent_decisions(n, m), routes):
        for t, entry in zip(steps, route):
            entries[t] = entry
    rows = np.array(entries, np.int64)
    arrays = {"agent": _agent_column(n, m), "area": rows[:, 0], "corner": rows[:, 1], "pattern": rows[:, 2]}
    _validate_decisions(arrays, batched=False, num_agents=m)
    return _to_solution(arrays)


def load_solution_json(path: PathLike, num_agents: int) -> Solution:
    """One solution from PROBLEM.md's JSON format (decision order, int32),
    validated; ``num_agents`` must equal the number of routes."""
    return _load_solution_json(path, num_agents)[0]


def solution_from_json(data: Any, num_agents: int) -> tuple[Solution, float | None]:
    """``(solution, stored cost or None)`` of a decoded solution object
    (PROBLEM.md's JSON routes), validated; ``num_agents`` must equal the
    number of routes."""
    _check_json_object(data, "a solution", _SOLUTION_JSON_KEYS)
    _require_keys(data, ("routes",), "the solution")
    for key in ("cost", "makespan"):
        if key in data:
            v = data[key]
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                raise InvalidInputError(f"{key} must be a finite number, got {_brief(v)}")
    routes = data["routes"]
    if isinstance(routes, list) and len(routes) != num_agents:
        raise InvalidInputError(f"there are {len(routes)} routes, but the instance has m={num_agents} agents")
    return routes_to_solution(routes), (float(data["cost"]) if "cost" in data else None)


def _load_solution_json(path: PathLike, num_agents: int) -> tuple[Solution, float | None]:
    """``(solution, stored cost or None)`` of a JSON solution file."""
    data = _read_json(path)
    try:
        return solution_from_json(data, num_agents)
    except InvalidInputError as e:
        raise _prefixed(path, e) from None


def solution_json(solution: Solution, cost: float, makespan: float, num_agents: int) -> dict[str, Any]:
    """One instance's solution as PROBLEM.md's JSON object (validated)."""
    return {"routes": solution_to_routes(solution, num_agents), "cost": _finite_number("cost", cost),
            "makespan": _finite_number("makespan", makespan)}


def save_solution_json(
    path: PathLike, solution: Solution, cost: float, makespan: float, num_agents: int | None = None
) -> None:
    """Write one instance's solution as JSON routes, atomically, after validating it.

    ``num_agents`` defaults to ``max(agent) + 1`` (right whenever ``n >= m``)."""
    arrays = _solution_arrays(solution)
    if arrays["area"].ndim != 1:
        raise InvalidInputError(f"expected one instance's solution (area of shape (n,)), got {arrays['area'].shape}")
    if num_agents is None:
        _validate_decisions(arrays, batched=False, num_agents=None)
        num_agents = int(arrays["agent"].max()) + 1
    text = json.dumps(solution_json(solution, cost, makespan, num_agents), allow_nan=False) + "\n"
    _atomic_write(path, lambda f: f.write(text), binary=False)


# ----------------------------------------------------------------- either format

FORMATS = ("npz", "json")


def file_format(path: PathLike) -> str:
    """``"npz"`` or ``"json"``: by content (a zip archive, or text opening with
    ``{``), else by suffix (``.npz``, ``.json``), so that a damaged file still
    gets its format's own error. Anything else is refused, naming the formats;
    ``OSError`` for a missing file."""
    with open(os.fspath(path), "rb") as f:
        head = f.read(64)
    if head.startswith(b"PK"):
        return "npz"
    if head.lstrip(b" \t\r\n").removeprefix(b"\xef\xbb\xbf").lstrip(b" \t\r\n").startswith(b"{"):
        return "json"
    suffix = os.path.splitext(os.fspath(path))[1].lower()
    if suffix in (".npz", ".json"):
        return suffix[1:]
    raise InvalidInputError(
        f"{os.fspath(path)}: neither an .npz archive nor a JSON object; expected PROBLEM.md's formats: "
        "a batch of maps as .npz, one map as JSON (and for plans: .npz solutions or JSON routes)"
    )


def _batched(tree: Any) -> Any:
    import jax

    return jax.tree_util.tree_map(lambda x: x[None], tree)


def read_instances(path: PathLike) -> tuple[Instance, str]:
    """``(batched instances, format)`` from either map format (:func:`file_format`):
    an ``.npz`` batch, or a one-instance JSON map as a batch of one."""
    kind = file_format(path)
    if kind == "json":
        return _batched(load_instance(path)), kind
    return load_instances(path), kind


def read_solutions(
    path: PathLike, instances: Instance
) -> tuple[Solution, np.ndarray | None, np.ndarray | None, str]:
    """``(solution, cost, seconds, format)`` of the batch ``instances`` from either
    plan format: ``.npz`` solutions (:func:`load_solutions`), or JSON routes
    (:func:`load_solution_json`) of a batch of one instance (``seconds`` None).
    The stored makespans: :func:`stored_makespan` or the JSON's ``makespan``."""
    kind = file_format(path)
    if kind == "npz":
        return (*load_solutions(path, instances=instances), kind)
    count = int(np.shape(instances.half_sizes)[0])
    if count != 1:
        raise InvalidInputError(
            f"{os.fspath(path)}: a JSON plan holds one instance's solution, but there are {count} instances"
        )
    solution, cost = _load_solution_json(path, int(np.shape(instances.agents)[-2]))
    try:
        validate_solutions(instances, _batched(solution))
    except InvalidInputError as e:
        raise _prefixed(path, e) from None
    return _batched(solution), (None if cost is None else np.array([cost])), None, kind
