"""The label store: maps of a training distribution and the best plans a teacher finds for them.

A store is a directory, written shard by shard:

- ``store.json``: what makes the store (the config's ``data`` and ``labels``
  sections but ``labels.shards`` and ``labels.workers``); resuming with other
  settings is refused, so every shard of a store comes from one recipe.
- ``shard_NNNNNN.npz``: ``labels.shard_size`` maps of one size ``(m, n)``, the
  teacher's plan of each and its cost, and the shard's record (``meta``: its
  index, seed, size, teacher, mean cost, seconds). Shard ``i``'s maps come
  from the key ``fold_in(PRNGKey(labels.seed), i)`` alone: the size from
  ``train.data.sample_size``, the maps from ``generator.generate_batch``,
  ``return_to_start`` as ``data.return_to_start`` says (``mixed``: a fair
  coin per map). Each shard is written to a temporary file and renamed, so a
  shard on disk is whole.
- ``manifest.json``: every shard's record, in index order, rebuilt from the
  shards after each one is written (the shards are the truth: a run killed
  between a shard and its manifest loses nothing).

:func:`make_store` makes the shards that are missing, on one or more worker
processes (each pinned to its own core where it can be), so a killed run
resumes without losing or repeating a shard. The teacher is any method of
:mod:`armata_jax.pipeline`, run on one core: the model's
(``augment:8+refine@0.05``, decoded by ``labels.teacher_model``, default the
shipped model), or ``pyvrp:S`` for a slice that checks it. To keep the compiled programs
few, the teacher solves each shard padded to ``n`` rounded up to a multiple
of ``labels.pad_areas`` areas, with a route-length bound rounded up to a
multiple of 4; shards store the maps unpadded.

:func:`merge_stores` makes a store of several stores of the same maps, each
map's cheapest label kept (teachers compared, or combined, at no solving cost).

:func:`pack_store` writes a store's plans without its maps to one small
file, and :func:`unpack_store` makes the maps again from the recipe (the
costs checked equal), so a store can travel in git to a new machine.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from armata_jax import decoding, generator, problem
from armata_jax.problem import Instance, Solution
from armata_jax.train import data as data_lib
from armata_jax.train.schema import Config, DataSection, LabelsSection

STORE_FILE = "store.json"
MANIFEST_FILE = "manifest.json"
SHARD_GLOB = "shard_*.npz"
_ROUTE_LEN_STEP = 4
_BLOCK = 1024  # shards per block of the work order: a store stopped early holds every size
_INSTANCE_KEYS = ("agents", "homes", "centers", "half_sizes", "swath", "return_to_start")
_SOLUTION_KEYS = ("agent", "area", "corner", "pattern")


_evaluate_batch = jax.jit(decoding.evaluate_batch)


class StoreError(ValueError):
    """A label store that does not match its config, or a damaged shard."""


def shard_path(store: str | os.PathLike, index: int) -> Path:
    return Path(store) / f"shard_{index:06d}.npz"


def shard_key(seed: int, index: int) -> jax.Array:
    """The key that determines shard ``index``'s maps."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), index)


def shard_size(data: DataSection, seed: int, index: int) -> tuple[int, int]:
    """Shard ``index``'s ``(m, n)``, drawn as training batches draw theirs."""
    m, n = data_lib.sample_size(jax.random.fold_in(shard_key(seed, index), 0), data)
    return int(m), int(n)


@functools.partial(jax.jit, static_argnums=(3, 4))
def _draw_padded(keys: jax.Array, m: jax.Array, n: jax.Array, max_m: int, max_n: int,
                 swath: jax.Array) -> tuple[Instance, jax.Array]:
    return jax.vmap(lambda k: generator.generate_padded(k, m, n, max_m, max_n, swath))(keys)


def _maps(key: jax.Array, m: int, n: int, count: int, data: DataSection) -> Instance:
    """``generator.generate_batch(key, m, n, count, data.swath)``, drawn by one
    program for every size (``generator.generate_padded``, whose real part is
    the same), so that a store's hundreds of sizes compile once."""
    keys = jax.random.split(key, count)
    padded, ok = _draw_padded(keys, jnp.int32(m), jnp.int32(n), data.max_agents, data.max_areas,
                              jnp.float32(data.swath))
    if not bool(jnp.all(ok)):
        raise RuntimeError(f"instance generation failed for {int(jnp.sum(~ok))} of {count} maps with m={m}, "
                           f"n={n}: the map is too crowded")
    return problem.cut_instance(padded, n, m)


def shard_maps(data: DataSection, labels: LabelsSection, index: int) -> Instance:
    """Shard ``index``'s maps, unpadded, with their ``return_to_start``."""
    key = shard_key(labels.seed, index)
    m, n = shard_size(data, labels.seed, index)
    count = labels.shard_size
    maps = _maps(jax.random.fold_in(key, 1), m, n, count, data)
    rts = data_lib.return_to_start_draw(jax.random.fold_in(key, 2), data.return_to_start, count)
    maps = maps.replace(return_to_start=rts)
    apart = data_lib.homes_apart_flags(jax.random.fold_in(key, 3), data.homes, count)
    if apart is None:
        return maps
    keys = jax.random.split(jax.random.fold_in(key, 1), count)
    homes, ok = jax.vmap(generator.place_homes)(keys, maps, apart)
    if not bool(jnp.all(ok)):
        raise RuntimeError(f"shard {index}: drawing homes ran out of tries (the map is too crowded)")
    return maps.replace(homes=homes)


def _padded(instances: Instance, data: DataSection, labels: LabelsSection) -> tuple[Instance, int]:
    """``instances`` padded to the store's program shapes, and the route-length bound."""
    m, n = int(instances.agents.shape[1]), int(instances.centers.shape[1])
    pad_n, route_len = _program_shape(m, n, labels.pad_areas)
    # Agents stay unpadded: padded agents make every kick of the search slower.
    return pad_maps(instances, pad_n, m), route_len


def _program_shape(m: int, n: int, pad_areas: int) -> tuple[int, int]:
    """The padded ``n`` and the route-length bound the teacher solves ``(m, n)`` maps with."""
    pad_n = -(-n // pad_areas) * pad_areas
    return pad_n, min(pad_n, int(-(-problem.route_length(n, m) // _ROUTE_LEN_STEP)) * _ROUTE_LEN_STEP)


# A batch of maps padded to (num_areas, num_agents), static: one program per shape.
pad_maps = jax.jit(problem.pad_instance, static_argnums=(1, 2))


def _unpadded(solution: Solution, n: int) -> Solution:
    return jax.tree_util.tree_map(lambda x: x[:, :n], solution)


@dataclasses.dataclass
class Teacher:
    """Solves batches with a method string of :mod:`armata_jax.pipeline` (see
    the module docstring), on one host thread: a worker holds one core."""

    method: str
    model_path: str = ""
    # ``(variables, model_config)`` to decode with instead of ``model_path``'s.
    model: Any = None

    def __post_init__(self) -> None:
        from armata_jax import pipeline

        try:
            self.parsed = pipeline.parse_method(self.method)
        except ValueError as err:
            raise StoreError(f"labels.teacher={self.method!r}: {err}") from None

    def _model(self):
        if self.model is None and self.parsed.kind == "model":
            from armata_jax import inference

            self.model = inference.load_model(self.model_path or inference.SHIPPED_MODEL)
        return self.model

    def solve(self, instances: Instance, data: DataSection, labels: LabelsSection, key: jax.Array) -> Solution:
        """The teacher's plans of the unpadded batch ``instances``."""
        return self.solved(instances, data, labels, key).solution

    def solved(self, instances: Instance, data: DataSection, labels: LabelsSection, key: jax.Array):
        """:func:`solve`'s ``pipeline.Solved`` (plans unpadded; its times: core-seconds
        per map, compilation apart)."""
        from armata_jax import pipeline

        if self.parsed.kind != "model":
            return pipeline.solve(self.parsed, instances, key=key, threads=1)
        padded, route_len = _padded(instances, data, labels)
        # Compiled apart, so that a budget is spent searching, not compiling.
        solved = pipeline.solve(self.parsed, padded, model=self._model(), key=key, threads=1, route_len=route_len,
                                compile_apart=True)
        return dataclasses.replace(solved, solution=_unpadded(solved.solution, int(instances.centers.shape[1])))


def store_recipe(config: Config) -> dict:
    """What identifies a store: ``data`` and ``labels`` but the run's extent and workers."""
    labels = dataclasses.asdict(config.labels)
    for name in ("shards", "workers", "dir"):
        labels.pop(name)
    data = dataclasses.asdict(config.data)
    if data["homes"] == "starts":  # the default: stores made before the option keep their identity
        data.pop("homes")
    return {"data": data, "labels": labels}


def _atomic_npz(path: Path, arrays: dict[str, np.ndarray], compressed: bool = False) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        (np.savez_compressed if compressed else np.savez)(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _atomic_json(path: Path, value: Any) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(value, indent=1) + "\n")
    os.replace(tmp, path)


def write_shard(store: str | os.PathLike, index: int, instances: Instance, solution: Solution,
                meta: dict) -> dict:
    """Write shard ``index`` atomically; returns its record (``meta`` plus size and mean cost).

    Every plan is checked valid on its map, and its stored cost is ``problem.evaluate``'s.
    """
    from armata_jax.io import validation

    validation.validate_solutions(instances, solution)
    cost = np.asarray(_evaluate_batch(instances, solution), np.float32)
    record = {**meta, "index": index, "count": int(cost.size), "num_agents": int(instances.agents.shape[1]),
              "num_areas": int(instances.centers.shape[1]), "mean_cost": float(np.mean(cost, dtype=np.float64))}
    arrays = {k: np.asarray(getattr(instances, k)) for k in _INSTANCE_KEYS}
    arrays.update({k: np.asarray(getattr(solution, k), np.int32) for k in _SOLUTION_KEYS})
    arrays["cost"] = cost
    arrays["meta"] = np.asarray(json.dumps(record))
    _atomic_npz(shard_path(store, index), arrays)
    return record


def read_shard(path: str | os.PathLike) -> tuple[Instance, Solution, np.ndarray, dict]:
    """``(maps, plans, costs, record)`` of one shard (unpadded, leading axis the maps)."""
    try:
        with np.load(path) as f:
            arrays = {k: f[k] for k in f.files}
    except (OSError, ValueError) as err:
        raise StoreError(f"{path}: not a readable shard: {err}") from None
    if "homes" not in arrays and "agents" in arrays:  # a shard made before homes: homes at the starts
        arrays["homes"] = arrays["agents"]
    missing = [k for k in (*_INSTANCE_KEYS, *_SOLUTION_KEYS, "cost", "meta") if k not in arrays]
    if missing:
        raise StoreError(f"{path}: not a shard (missing {missing})")
    count, m = arrays["agents"].shape[:2]
    n = arrays["centers"].shape[1]
    fields = {k: jnp.asarray(arrays[k]) for k in _INSTANCE_KEYS}
    fields.update(area_mask=jnp.ones((count, n), bool), agent_mask=jnp.ones((count, m), bool),
                  ready=jnp.zeros((count, m), fields["agents"].dtype))
    instances = Instance(**fields)
    solution = Solution(**{k: jnp.asarray(arrays[k]) for k in _SOLUTION_KEYS})
    return instances, solution, arrays["cost"], json.loads(str(arrays["meta"]))


def shard_index(path: str | os.PathLike) -> int:
    """The index of the shard at ``path`` (its file name's)."""
    return int(Path(path).stem.split("_")[1])


def shard_indices(store: str | os.PathLike) -> list[int]:
    """Indices of the whole shards in ``store``, sorted."""
    return sorted(shard_index(p) for p in Path(store).glob(SHARD_GLOB))


def read_record(path: str | os.PathLike) -> dict:
    """One shard's record, reading only its ``meta``."""
    with np.load(path) as f:
        return json.loads(str(f["meta"]))


def rebuild_manifest(store: str | os.PathLike) -> dict:
    """Write ``manifest.json`` from the shards on disk; returns it."""
    store = Path(store)
    records = [read_record(shard_path(store, i)) for i in shard_indices(store)]
    count = sum(r["count"] for r in records)
    manifest = {
        **json.loads((store / STORE_FILE).read_text()),
        "shards": records,
        "maps": count,
        "mean_cost": (sum(r["mean_cost"] * r["count"] for r in records) / count) if count else None,
        "teacher_core_seconds": sum(r["seconds"] for r in records),
    }
    _atomic_json(store / MANIFEST_FILE, manifest)
    return manifest


def _differences(saved: dict, recipe: dict) -> list[str]:
    """The ``section.key`` names whose values in ``saved`` are not ``recipe``'s."""
    return sorted(f"{s}.{k}" for s in recipe for k in recipe[s] if saved.get(s, {}).get(k) != recipe[s][k])


def open_store(config: Config, store: str | os.PathLike) -> Path:
    """Create ``store`` for ``config``, or check that it was made with the same
    recipe (:func:`store_recipe`); removes temporary files a killed run left."""
    store = Path(store)
    store.mkdir(parents=True, exist_ok=True)
    recipe = store_recipe(config)
    path = store / STORE_FILE
    if path.exists():
        saved = json.loads(path.read_text())
        if saved != recipe:
            differ = _differences(saved, recipe)
            raise StoreError(f"label store {store} was made with other settings ({', '.join(differ)}); "
                             "use another labels.dir or the same settings")
    else:
        _atomic_json(path, recipe)
    for tmp in store.glob("*.tmp"):
        tmp.unlink()
    return store


def solve_shard(config: Config, store: str | os.PathLike, index: int, teacher: Teacher,
                note: str | None = None) -> dict:
    """Shard ``index`` solved by ``teacher`` and written: a new shard takes its
    plans; a stored one keeps, map by map, the cheaper of its label and the
    new plan. Returns the shard's record: ``improved`` (a stored shard) counts
    the labels that changed, ``seconds`` adds the teacher's time, and
    ``teacher`` becomes ``note`` (default the teacher's method) where a label
    changed."""
    note = teacher.method if note is None else note
    began = time.perf_counter()
    maps = shard_maps(config.data, config.labels, index)
    new = teacher.solve(maps, config.data, config.labels, jax.random.fold_in(shard_key(config.labels.seed, index), 3))
    path = shard_path(store, index)
    meta = {"seed": config.labels.seed, "teacher": note, "teacher_model": teacher.model_path, "seconds": 0.0}
    if path.exists():
        _, old, old_cost, meta = read_shard(path)
        better = jnp.asarray(np.asarray(_evaluate_batch(maps, new)) < old_cost)
        new = jax.tree_util.tree_map(lambda a, b: jnp.where(better[:, None], a, b), new, old)
        meta = {**meta, "improved": int(jnp.sum(better))}
        if meta["improved"]:
            meta["teacher"] = note
    meta["seconds"] = meta["seconds"] + time.perf_counter() - began
    return write_shard(store, index, maps, new, meta)


def missing_shards(config: Config, store: str | os.PathLike) -> list[int]:
    done = set(shard_indices(store))
    return [i for i in range(config.labels.shards) if i not in done]


def _work(config: Config, store: Path, indices: list[int], log: Callable[[str], None],
          stop_after: int | None = None, bar: bool = False) -> None:
    """Solve the shards ``indices``; ``bar``: show a progress bar on a terminal
    (a worker process logs lines instead)."""
    from tqdm.auto import tqdm

    total = len(indices) if stop_after is None else min(stop_after, len(indices))
    with tqdm(total=total, desc="label shards", unit="shard", disable=None if bar else True,
              leave=False, dynamic_ncols=True) as progress:
        _work_shards(config, store, indices, log, stop_after, progress)


def _work_shards(config: Config, store: Path, indices: list[int], log: Callable[[str], None],
                 stop_after: int | None, progress) -> None:
    teacher = Teacher(config.labels.teacher, config.labels.teacher_model)
    # In blocks of consecutive indices, so that a run stopped early holds every
    # size; within a block, shards of one program shape run together.
    order = sorted(indices, key=lambda i: (i // _BLOCK, _program_key(config, i), i))
    shape = None
    for done, index in enumerate(order):
        if stop_after is not None and done >= stop_after:
            return
        key = _program_key(config, index)
        if key != shape:
            # The shards of one program shape are consecutive within a block, so
            # dropping the compiled programs at each new shape recompiles nothing
            # the block needs again (a worker that kept its hundreds of programs
            # ran out of mapped memory); the store's compilation cache reloads
            # them for the next block.
            from armata_jax import pipeline

            pipeline.clear_compiled()
            shape = key
        record = solve_shard(config, store, index, teacher)
        rebuild_manifest(store)
        line = (f"shard {index}: {record['count']} maps ({record['num_agents']}, {record['num_areas']}), "
                f"mean cost {record['mean_cost']:.4f}, {record['seconds']:.1f} s")
        if progress.disable:
            log(line)
        else:
            progress.write(line)
        progress.update(1)


def _program_key(config: Config, index: int) -> tuple[int, int, int]:
    m, n = shard_size(config.data, config.labels.seed, index)
    return (m, *_program_shape(m, n, config.labels.pad_areas))


def make_store(config: Config, store: str | os.PathLike | None = None, *,
               log: Callable[[str], None] = print, stop_after: int | None = None) -> dict:
    """Make every missing shard of ``config``'s store (``labels.dir`` unless
    ``store``) and return the manifest. ``labels.workers`` > 1 runs that many
    worker processes, each pinned to one core (where the OS allows), shard
    ``i`` going to worker ``i % workers``. ``stop_after``: stop after that many
    shards (in one process; for tests)."""
    store = open_store(config, config.labels.dir if store is None else store)
    _compilation_cache(store)
    todo = missing_shards(config, store)
    log(f"label store {store}: {config.labels.shards - len(todo)} of {config.labels.shards} shards done")
    workers = config.labels.workers
    if workers == 1 or len(todo) <= 1:
        _work(config, store, todo, log, stop_after, bar=log is print)
    else:
        _spawn(config, store, workers, log, len(todo))
    return rebuild_manifest(store)


def _compilation_cache(store: Path) -> None:
    """Keep compiled programs in the store (``.jax_cache``), so that a resumed
    run does not compile its dozens of shapes again; an explicit cache wins."""
    if not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", str((store / ".jax_cache").absolute()))


def _spawn(config: Config, store: Path, workers: int, log: Callable[[str], None], todo: int) -> None:
    from tqdm.auto import tqdm

    from armata_jax.train import config as config_lib

    config_path = store / f"worker_config.{os.getpid()}.yaml"
    config_lib.save(config, config_path)
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    procs = []
    # A terminated parent stops its workers (the finally below); a killed one
    # takes them with it where the OS can (Linux: the parent-death signal).
    handler = None
    if threading.current_thread() is threading.main_thread():
        handler = signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    try:
        for w in range(workers):
            core = cores[w] if len(cores) >= workers else None
            cmd = [sys.executable, "-m", "armata_jax.train.labels", str(config_path), str(store),
                   "--worker", str(w), "--workers", str(workers)]
            procs.append(subprocess.Popen(cmd, preexec_fn=lambda core=core: _worker_setup(core)))
        # The workers log their shards; on a terminal the parent also draws the store's progress.
        with tqdm(total=todo, desc="label shards", unit="shard", disable=None, leave=False,
                  dynamic_ncols=True) as progress:
            while any(p.poll() is None for p in procs):
                time.sleep(2.0)
                if not progress.disable:
                    progress.update(todo - len(missing_shards(config, store)) - progress.n)
        codes = [p.wait() for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        config_path.unlink(missing_ok=True)
        if handler is not None:
            signal.signal(signal.SIGTERM, handler)
    if any(codes):
        raise RuntimeError(f"label workers failed with exit codes {codes}")


def _worker_setup(core: int | None) -> None:
    """In a worker before it runs: pinned to ``core``; killed when its parent dies (Linux)."""
    if core is not None:
        os.sched_setaffinity(0, {core})
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


PACK_BLOCK = 256  # shards per file of a packed directory


def _write_pack(path: Path, recipe: str, shards: list[Path]) -> None:
    arrays: dict[str, np.ndarray] = {"recipe": np.asarray(recipe)}
    for shard in shards:
        _, solution, cost, record = read_shard(shard)
        plans = np.stack([np.asarray(getattr(solution, k)) for k in _SOLUTION_KEYS])
        if plans.min() < 0:
            raise StoreError(f"{shard}: a plan with padding (-1) cannot be packed")
        i = record["index"]
        arrays[f"plans_{i}"] = plans.astype(np.uint8 if plans.max() < 256 else np.int32)
        arrays[f"cost_{i}"] = cost
        arrays[f"meta_{i}"] = np.asarray(json.dumps(record))
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_npz(path, arrays, compressed=True)


def _pack_records(path: Path) -> dict[int, dict]:
    with np.load(path) as f:
        return {int(k.split("_")[1]): json.loads(str(f[k])) for k in f.files if k.startswith("meta_")}


def pack_store(store: str | os.PathLike, path: str | os.PathLike) -> dict:
    """Write ``store``'s plans, costs and records, without its maps, compressed:
    to one file if ``path`` ends in ``.npz``, else to a directory of files of
    :data:`PACK_BLOCK` consecutive shard indices each, where a file whose
    shards have not changed is left as it is (so a store kept in git grows by
    its new blocks). Each file is written atomically. Returns ``{"shards",
    "maps", "bytes", "written"}``.

    The maps are a pure function of the store's recipe and a shard's index
    (:func:`shard_maps`), so :func:`unpack_store` makes them again: a pack
    holds a few hundred bytes per map where a shard holds kilobytes."""
    store, path = Path(store), Path(path)
    paths = load_store(store)
    recipe = (store / STORE_FILE).read_text()
    records = {shard_index(p): read_record(p) for p in paths}
    if path.suffix == ".npz":
        groups = {path: paths}
    else:
        groups: dict[Path, list[Path]] = {}
        for p in paths:
            first = shard_index(p) // PACK_BLOCK * PACK_BLOCK
            groups.setdefault(path / f"shards_{first:06d}-{first + PACK_BLOCK - 1:06d}.npz", []).append(p)
    written = []
    for file, shards in groups.items():
        if file.exists() and path.suffix != ".npz":
            try:
                if _pack_records(file) == {shard_index(p): records[shard_index(p)] for p in shards}:
                    continue
            except (OSError, ValueError):
                pass
        _write_pack(file, recipe, shards)
        written.append(file)
    files = [path] if path.suffix == ".npz" else sorted(path.glob("shards_*.npz"))
    return {"shards": len(paths), "maps": sum(r["count"] for r in records.values()),
            "bytes": sum(f.stat().st_size for f in files), "written": written}


def unpack_store(config: Config, path: str | os.PathLike, store: str | os.PathLike | None = None, *,
                 log: Callable[[str], None] = print) -> dict:
    """Fill ``config``'s store (``labels.dir`` unless ``store``) from a pack
    of :func:`pack_store` (a file, or a directory of them): each shard the
    store lacks gets its maps made again from the recipe and is written with
    the packed plans, checked valid and their costs equal to the packed ones
    (maps made differently, by another JAX version say, are refused). The
    pack's recipe must be ``config``'s. Returns the manifest."""
    path = Path(path)
    files = sorted(path.glob("shards_*.npz")) if path.is_dir() else [path]
    if not files:
        raise StoreError(f"{path}: no label pack (shards_*.npz) in this directory")
    mine = store_recipe(config)
    store = None if store is None else Path(store)
    packed = unpacked = 0
    for file in files:
        try:
            with np.load(file) as f:
                arrays = {k: f[k] for k in f.files}
        except (OSError, ValueError) as err:
            raise StoreError(f"{file}: not a readable label pack: {err}") from None
        if "recipe" not in arrays:
            raise StoreError(f"{file}: not a label pack (no recipe)")
        recipe = json.loads(str(arrays["recipe"]))
        if recipe != mine:
            differ = _differences(recipe, mine)
            raise StoreError(f"{file} packs a store of other settings ({', '.join(differ)}); "
                             "unpack it with the config that made it")
        store = open_store(config, config.labels.dir if store is None else store)
        done = set(shard_indices(store))
        indices = sorted(int(k.split("_")[1]) for k in arrays if k.startswith("plans_"))
        packed += len(indices)
        for i in indices:
            if i in done:
                continue
            maps = shard_maps(config.data, config.labels, i)
            plans = arrays[f"plans_{i}"].astype(np.int32)
            if plans.shape[1:] != tuple(maps.centers.shape[:2]):
                raise StoreError(f"{file}: shard {i}'s plans are {plans.shape[1:]}, its maps "
                                 f"{tuple(maps.centers.shape[:2])}: made by another generator")
            solution = Solution(**{k: jnp.asarray(plans[j]) for j, k in enumerate(_SOLUTION_KEYS)})
            cost = np.asarray(_evaluate_batch(maps, solution), np.float32)
            if not np.allclose(cost, arrays[f"cost_{i}"], rtol=1e-5, atol=1e-5):
                worst = float(np.max(np.abs(cost - arrays[f"cost_{i}"])))
                raise StoreError(f"{file}: shard {i}'s maps, made again, give other costs (by up to "
                                 f"{worst:.3g}): made by another generator or JAX version")
            write_shard(store, i, maps, solution, json.loads(str(arrays[f"meta_{i}"])))
            unpacked += 1
    manifest = rebuild_manifest(store)
    log(f"{store}: {packed} shards in {path}, {unpacked} unpacked")
    return manifest


# Settings of a recipe that change who solves a store's maps, not the maps.
_TEACHER_KEYS = ("teacher", "teacher_model", "pad_areas")


def merge_stores(config: Config, sources: list[str | os.PathLike], store: str | os.PathLike | None = None, *,
                 log: Callable[[str], None] = print) -> dict:
    """Write into ``config``'s store (``labels.dir`` unless ``store``) every
    shard of ``sources``, keeping map by map the cheapest of their labels
    (the first source's on a tie). The sources must hold the maps of
    ``config``'s recipe: their ``data`` and ``labels.seed`` are its; their
    teachers may differ. The merged store's teacher reads ``best of: A; B``
    and a shard's ``seconds`` add its sources' (every teacher's time went
    into its labels); a shard's ``from`` counts the labels each teacher gave.
    Shards already in the store are merged again. Returns the manifest."""
    sources = [Path(s) for s in sources]
    if not sources:
        raise StoreError("no stores to merge")
    mine = store_recipe(config)

    def maps_recipe(recipe: dict) -> dict:
        return {s: {k: v for k, v in recipe.get(s, {}).items() if s != "labels" or k not in _TEACHER_KEYS}
                for s in mine}

    neutral = maps_recipe(mine)
    recipes = []
    for source in sources:
        load_store(source)
        recipe = json.loads((source / STORE_FILE).read_text())
        theirs = maps_recipe(recipe)
        if theirs != neutral:
            differ = ", ".join(_differences(theirs, neutral))
            raise StoreError(f"{source} holds other maps than the config's ({differ})")
        recipes.append(recipe)
    teachers = list(dict.fromkeys(r["labels"]["teacher"] for r in recipes))
    merged = {**mine, "labels": {**mine["labels"], "teacher": "best of: " + "; ".join(teachers),
                                 "teacher_model": ""}}
    store = Path(config.labels.dir if store is None else store)
    if store.resolve() in {s.resolve() for s in sources}:
        raise StoreError(f"{store}: the merged store cannot be one of its sources")
    store.mkdir(parents=True, exist_ok=True)
    path = store / STORE_FILE
    if path.exists() and json.loads(path.read_text()) != merged:
        raise StoreError(f"{store} holds another store; merge into a new labels.dir")
    _atomic_json(path, merged)
    indices = sorted(set().union(*(shard_indices(s) for s in sources)))
    for i in indices:
        shards = [(recipe["labels"]["teacher"], read_shard(shard_path(s, i)))
                  for s, recipe in zip(sources, recipes) if shard_path(s, i).exists()]
        maps = shards[0][1][0]
        for teacher, (other, _, _, _) in shards[1:]:
            if not all(np.array_equal(np.asarray(getattr(maps, k)), np.asarray(getattr(other, k)))
                       for k in _INSTANCE_KEYS):
                raise StoreError(f"shard {i}: {teacher}'s maps are not {shards[0][0]}'s")
        costs = np.stack([cost for _, (_, _, cost, _) in shards])
        best = np.argmin(costs, axis=0)
        solution = jax.tree_util.tree_map(
            lambda *a: jnp.asarray(np.stack([np.asarray(x) for x in a])[best, np.arange(best.size)]),
            *[sol for _, (_, sol, _, _) in shards])
        given = [int(np.sum(best == j)) for j in range(len(shards))]
        meta = {"seed": config.labels.seed, "teacher": merged["labels"]["teacher"], "teacher_model": "",
                "seconds": sum(record["seconds"] for _, (_, _, _, record) in shards),
                "from": {teacher: count for (teacher, _), count in zip(shards, given)}}
        write_shard(store, i, maps, solution, meta)
    manifest = rebuild_manifest(store)
    log(f"{store}: {len(indices)} shards merged from {len(sources)} stores")
    return manifest


def load_store(store: str | os.PathLike) -> list[Path]:
    """The shard files of a store, refused when it has none."""
    store = Path(store)
    paths = [shard_path(store, i) for i in shard_indices(store)] if store.is_dir() else []
    if not paths:
        raise StoreError(f"no label shards in {store}: make them with "
                         "python train.py --config CONFIG --labels-only")
    return paths


def _worker_main(argv: list[str]) -> int:
    import argparse

    from armata_jax.train import config as config_lib

    parser = argparse.ArgumentParser(description="one worker of make_store")
    parser.add_argument("config")
    parser.add_argument("store")
    parser.add_argument("--worker", type=int, required=True)
    parser.add_argument("--workers", type=int, required=True)
    args = parser.parse_args(argv)
    config = config_lib.load(args.config)
    store = Path(args.store)
    _compilation_cache(store)
    mine = [i for i in missing_shards(config, store) if i % args.workers == args.worker]
    _work(config, store, mine, lambda line: print(f"[worker {args.worker}] {line}", flush=True))
    return 0


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1:]))
