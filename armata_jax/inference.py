"""Trained models on disk: :class:`Model`, :func:`save_model`, :func:`load_model`
and :data:`SHIPPED_MODEL`. Solving with one is :func:`armata_jax.pipeline.solve`'s
(``armata_jax.solve`` for the public API).

A saved model is a directory: ``model_config.json`` (the :class:`ModelConfig`
fields), ``variables/`` (an orbax checkpoint of ``{"params", "batch_stats"}``)
and ``variables.npz``, the same arrays flat (keys ``params/encoder/...``).
:func:`load_model` reads the ``.npz`` where there is one: numpy alone, in
milliseconds, where orbax's import and restore take a few tenths of a second
of every command's start; a directory without it (an older model) loads
through orbax.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
from typing import Any, NamedTuple

import jax
import numpy as np
from flax.traverse_util import flatten_dict, unflatten_dict

from armata_jax import problem
from armata_jax.nn.model import ModelConfig, init_params
from armata_jax.problem import Instance

CONFIG_FILE = "model_config.json"
VARIABLES_DIR = "variables"
VARIABLES_NPZ = "variables.npz"
# The model shipped with the package, the default of ``armata solve``,
# ``evaluate.py`` and ``armata_jax.solve`` (how it was trained: docs/training.md).
SHIPPED_MODEL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "models", "armata_cpu_mixed")
# The shipped model of each objective. The sum model plans "makespan" maps too
# (best-of-K, the search and the baselines follow the objective): the policies
# trained for the makespan on the project's CPU did not beat it
# (docs/experiments.md#the-makespan-objective). A model trained for it ships as
# its own entry here, so that the sum model stays as it is.
SHIPPED_MODELS = {"sum": SHIPPED_MODEL, "makespan": SHIPPED_MODEL}


def shipped_model(objective: str = "sum") -> str:
    """The directory of the shipped model for ``objective``."""
    return SHIPPED_MODELS[problem.check_objective(objective)]


def shipped(objective: str = "sum") -> "Model":
    """The shipped model for ``objective``, read once per directory (objectives
    that share a model share one copy)."""
    return _load_once(shipped_model(objective))


@functools.lru_cache(maxsize=None)
def _load_once(path: str) -> "Model":
    return load_model(path)


class Model(NamedTuple):
    """A loaded model: its ``variables`` (``{"params", "batch_stats"}``) and
    ``config``; unpacks as ``variables, config = model``."""

    variables: Any
    config: ModelConfig


def _example_instance() -> Instance:
    return problem.make_instance([[0.5, 0.5]], [[0.2, 0.2], [0.8, 0.8]], [0.02, 0.02])


@functools.lru_cache(maxsize=16)
def _abstract_variables(model_config: ModelConfig):
    return jax.eval_shape(
        lambda k: init_params(k, model_config, _example_instance()), jax.random.PRNGKey(0)
    )


def _checkpointer():
    import orbax.checkpoint as ocp

    # Synchronous: a model is small, and no background thread outlives the call.
    # The calling process alone: among several, one saves a model and each loads it.
    this = jax.process_index()
    alone = ocp.options.MultiprocessingOptions(primary_host=this, active_processes={this})
    return ocp.Checkpointer(ocp.StandardCheckpointHandler(), multiprocessing_options=alone)


def save_model(
    path: str | os.PathLike, variables: Any, model_config: ModelConfig, *, overwrite: bool = False
) -> None:
    """Write a model directory at ``path`` (see the module docstring).

    An existing ``path`` is refused unless ``overwrite`` and it holds a saved
    model (or is empty).
    """
    path = os.path.abspath(os.fspath(path))
    if os.path.exists(path):
        saved_model = os.path.isfile(os.path.join(path, CONFIG_FILE))
        if not os.path.isdir(path) or (os.listdir(path) and not (overwrite and saved_model)):
            raise FileExistsError(
                f"{path} already exists; pass overwrite=True to replace a saved model"
            )
        shutil.rmtree(path)
    expected = jax.tree_util.tree_structure(_abstract_variables(model_config))
    if jax.tree_util.tree_structure(variables) != expected:
        raise ValueError("variables do not match model_config (different variable tree)")
    import orbax.checkpoint as ocp

    os.makedirs(path)
    with _checkpointer() as ckpt:
        ckpt.save(os.path.join(path, VARIABLES_DIR), args=ocp.args.StandardSave(variables))
    flat = {"/".join(k): np.asarray(v) for k, v in flatten_dict(jax.device_get(variables)).items()}
    with open(os.path.join(path, VARIABLES_NPZ), "wb") as f:
        np.savez(f, **flat)
    with open(os.path.join(path, CONFIG_FILE), "w") as f:
        f.write(model_config.to_json() + "\n")


def load_model_config(path: str | os.PathLike) -> ModelConfig:
    """The model config of the model directory at ``path`` (variables not read).

    Errors as :func:`load_model` for a missing model or a bad config file.
    """
    path = os.path.abspath(os.fspath(path))
    config_path = os.path.join(path, CONFIG_FILE)
    if not os.path.isdir(path):
        raise FileNotFoundError(f"no model directory at {path}")
    if not os.path.isfile(config_path) or not os.path.isdir(os.path.join(path, VARIABLES_DIR)):
        raise FileNotFoundError(
            f"{path} is not a saved model: expected {CONFIG_FILE} and {VARIABLES_DIR}/ in it"
        )
    try:
        with open(config_path) as f:
            return ModelConfig.from_dict(json.load(f))
    except (json.JSONDecodeError, TypeError, ValueError) as err:
        raise ValueError(f"corrupt model at {path}: bad {CONFIG_FILE}: {err}") from err


def load_model(path: str | os.PathLike | None = None, objective: str = "sum") -> Model:
    """Read a model directory written by :func:`save_model` (None: the shipped
    model for ``objective``, :func:`shipped_model`): a :class:`Model`, ``(variables, config)``.

    ``FileNotFoundError`` if there is no model at ``path``; ``ValueError`` if it
    is corrupt (bad config JSON, or variables that do not match the config).
    """
    path = shipped_model(objective) if path is None else path
    model_config = load_model_config(path)
    path = os.path.abspath(os.fspath(path))
    target = _abstract_variables(model_config)
    if os.path.isfile(os.path.join(path, VARIABLES_NPZ)):
        return Model(_load_npz(path, target), model_config)
    return Model(_load_orbax(path, target), model_config)


def _differ(saved: dict, wanted: dict) -> list[str]:
    """The variables whose names or shapes differ between two flat trees."""
    return sorted("/".join(k) for k in set(saved) | set(wanted)
                  if k not in saved or k not in wanted or tuple(saved[k].shape) != tuple(wanted[k].shape))


def _load_npz(path: str, target: Any) -> Any:
    npz = os.path.join(path, VARIABLES_NPZ)
    try:
        with np.load(npz, allow_pickle=False) as data:
            saved = {tuple(k.split("/")): data[k] for k in data.files}
    except Exception as err:  # a damaged archive: zipfile, numpy and OS errors
        raise ValueError(f"corrupt model at {path}: cannot read {VARIABLES_NPZ}: {err}") from err
    wanted = flatten_dict(target)
    diff = _differ(saved, wanted)
    if diff:
        raise ValueError(f"corrupt model at {path}: {VARIABLES_NPZ} does not match {CONFIG_FILE} "
                         f"({len(diff)} differ, e.g. {diff[:3]})")
    arrays = {k: np.asarray(v, wanted[k].dtype) for k, v in saved.items()}
    return jax.device_put(unflatten_dict(arrays))


def _load_orbax(path: str, target: Any) -> Any:
    import orbax.checkpoint as ocp

    variables_path = os.path.join(path, VARIABLES_DIR)
    try:
        with _checkpointer() as ckpt:
            # Compare shapes first: a failed restore leaves orbax's async work
            # behind, and its error names one array at most.
            meta = ckpt.metadata(variables_path)
            if meta is None or getattr(meta, "item_metadata", None) is None:
                raise ValueError("no orbax checkpoint metadata")
            diff = _differ(flatten_dict(meta.item_metadata.tree), flatten_dict(target))
            if diff:
                raise ValueError(
                    f"variables do not match {CONFIG_FILE} ({len(diff)} differ, e.g. {diff[:3]})"
                )
            variables = ckpt.restore(variables_path, args=ocp.args.StandardRestore(target))
    except Exception as err:  # orbax raises many types for a damaged checkpoint
        raise ValueError(
            f"corrupt model at {path}: cannot restore {VARIABLES_DIR}/: {err}"
        ) from err
    return variables


__all__ = ["Model", "save_model", "load_model", "load_model_config", "init_params", "ModelConfig"]
