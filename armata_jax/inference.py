"""Solving instances with a trained ARMATA model, and saving/loading models.

:func:`solve` takes any strategy string of :mod:`armata_jax.strategies`
(``greedy``, ``sample:K``, ``augment:8``, ``augment:8+sample:K``, ``starts:K``, each
optionally followed by ``+raw`` or ``+refine[:R][@S]``) and runs it through
:func:`armata_jax.pipeline.solve`; :func:`make_solver` compiles the decoding
alone (no ``+refine``). Every returned solution is a solution of the instance
given, and its cost is recomputed on it with ``problem.evaluate``. Unless the
strategy ends in ``+raw``, :func:`solve` gives every solution DP-optimal
corners and patterns for its area orders. Decoding runs in eval mode (batch
norm with running averages), so an instance's result does not depend on the
other instances of the batch or on padding.

A saved model is a directory: ``model_config.json`` (the :class:`ModelConfig`
fields) and ``variables/`` (an orbax checkpoint of ``{"params", "batch_stats"}``).
"""

from __future__ import annotations

import functools
import json
import os
import shutil
from typing import Any, Callable, NamedTuple

import jax
import orbax.checkpoint as ocp
from flax.traverse_util import flatten_dict

from armata_jax import parallel, problem, strategies
from armata_jax.nn.model import ModelConfig, init_params
from armata_jax.problem import Instance, Solution

CONFIG_FILE = "model_config.json"
VARIABLES_DIR = "variables"
# The model shipped with the package, the default of ``armata solve``,
# ``evaluate.py`` and ``armata_jax.solve`` (how it was trained: docs/training.md).
SHIPPED_MODEL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "models", "armata_cpu_mixed")
DEFAULT_MAX_PARALLEL = strategies.DEFAULT_MAX_PARALLEL


class Model(NamedTuple):
    """A loaded model: its ``variables`` (``{"params", "batch_stats"}``) and
    ``config``; unpacks as ``variables, config = model``."""

    variables: Any
    config: ModelConfig


def make_solver(
    model_config: ModelConfig,
    strategy: str | strategies.Strategy | strategies.Decoder = "greedy",
    max_parallel: int = DEFAULT_MAX_PARALLEL,
    threads: int | None = None,
    devices: int | None = None,
) -> Callable[..., tuple[Solution, jax.Array]]:
    """The solver ``(variables, instances, key, temperature) -> (Solution, cost)``.

    ``strategy``: a decoder (``strategies.parse``; ``ValueError`` for one with
    ``+refine``, which runs outside ``jit``: see :func:`solve`).
    ``temperature`` is a float (traced: changing it does not recompile).
    Cached per arguments, so repeated calls reuse the compiled program (one
    compilation per input shape). Time it with ``armata_jax.timing.timed``.
    ``threads`` (default :func:`armata_jax.parallel.default_threads`: the
    CPU's cores on CPU) splits a batch over host threads, with the same
    results, for decoders that draw nothing (``greedy``, ``augment:8``,
    ``starts:K``); then the solver is a Python function that calls the
    jitted one on each part. ``devices`` (default: every local device)
    splits each part, for the same decoders, over that many local devices
    in one program (``parallel.over_devices``), with the same results. With
    one thread and one device, or a decoder that samples (whose draws depend
    on the batch), it is the jitted function itself.
    """
    spec = strategies.parse(strategy)
    if spec.refine is not None:
        raise ValueError(
            f"make_solver compiles the decoding only, so strategy {str(spec)!r} cannot have "
            f"'+refine'; use inference.solve, or strategies.Refine on its solutions"
        )
    # One cache key per distinct program (a single candidate ignores max_parallel).
    solver = _make_solver(model_config, spec.decoder, 0 if spec.candidates == 1 else max_parallel)
    threads, devices = parallel.check_threads(threads), parallel.check_devices(devices)
    if spec.decoder.draws:
        return solver
    if devices > 1:
        solver = _over_devices(solver, devices)
    return solver if threads == 1 else _over_threads(solver, threads)


@functools.lru_cache(maxsize=64)
def _over_devices(solver: Callable, devices: int) -> Callable[..., tuple[Solution, jax.Array]]:
    return parallel.over_devices(solver, devices)


@functools.lru_cache(maxsize=64)
def _over_threads(solver: Callable, threads: int) -> Callable[..., tuple[Solution, jax.Array]]:
    def threaded(variables, instances: Instance, key: jax.Array, temperature):
        return parallel.over_parts(lambda _, part: solver(variables, part, key, temperature), instances, threads,
                                   (solver, parallel.shape_key(instances)))

    return threaded


@functools.lru_cache(maxsize=64)
def _make_solver(model_config: ModelConfig, decoder: strategies.Decoder, max_parallel: int):
    @jax.jit
    def solver(variables, instances: Instance, key: jax.Array, temperature):
        return decoder.decode(strategies.DecodeCall(variables, model_config, instances, key, temperature,
                                                    max_parallel))

    return solver


def solve(
    instances: Instance,
    variables: Any,
    model_config: ModelConfig,
    strategy: str | strategies.Strategy | strategies.Decoder = "greedy",
    key: jax.Array | None = None,
    *,
    temperature: float = strategies.SAMPLE_TEMPERATURE,
    max_parallel: int = DEFAULT_MAX_PARALLEL,
) -> tuple[Solution, jax.Array]:
    """Solve a batch of instances (leading axis B) with a model.

    ``variables``: the model's ``{"params", "batch_stats"}`` (as returned by
    :func:`init_params` / :func:`load_model`). ``strategy``: see
    ``strategies.parse``; the decoded orders then get optimal corners and
    patterns (``strategies.optimal_modes``; ``+raw``: the network's own), or
    a ``+refine`` step runs after the compiled decoding.
    ``key``: randomness of the sampling strategies (None: ``PRNGKey(0)``);
    ``temperature``: theirs (default ``strategies.SAMPLE_TEMPERATURE``).
    With a time budget (``+refine@S``: ``S`` core-seconds per map) the call
    returns after about ``S * B / T`` seconds on ``T`` host threads
    (``strategies.Refine``), counted from its start (a first call on new
    shapes spends part of it compiling: call once to compile).
    Returns ``(Solution (B, N), cost (B,))``, costs from ``problem.evaluate``.
    """
    from armata_jax import pipeline

    method = pipeline.Method.from_strategy(strategy)  # refuse a bad string before anything else
    solved = pipeline.solve(method, instances, model=(variables, model_config), key=key, temperature=temperature,
                            max_parallel=max_parallel)
    return solved.solution, solved.cost


def _example_instance() -> Instance:
    return problem.make_instance([[0.5, 0.5]], [[0.2, 0.2], [0.8, 0.8]], [0.02, 0.02])


def _abstract_variables(model_config: ModelConfig):
    return jax.eval_shape(
        lambda k: init_params(k, model_config, _example_instance()), jax.random.PRNGKey(0)
    )


def _checkpointer():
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
    os.makedirs(path)
    with _checkpointer() as ckpt:
        ckpt.save(os.path.join(path, VARIABLES_DIR), args=ocp.args.StandardSave(variables))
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


def load_model(path: str | os.PathLike | None = None) -> Model:
    """Read a model directory written by :func:`save_model` (None: the shipped
    model, :data:`SHIPPED_MODEL`): a :class:`Model`, ``(variables, config)``.

    ``FileNotFoundError`` if there is no model at ``path``; ``ValueError`` if it
    is corrupt (bad config JSON, or variables that do not match the config).
    """
    path = SHIPPED_MODEL if path is None else path
    model_config = load_model_config(path)
    path = os.path.abspath(os.fspath(path))
    variables_path = os.path.join(path, VARIABLES_DIR)
    target = _abstract_variables(model_config)
    try:
        with _checkpointer() as ckpt:
            # Compare shapes first: a failed restore leaves orbax's async work
            # behind, and its error names one array at most.
            meta = ckpt.metadata(variables_path)
            if meta is None or getattr(meta, "item_metadata", None) is None:
                raise ValueError("no orbax checkpoint metadata")
            saved = flatten_dict(meta.item_metadata.tree)
            wanted = flatten_dict(target)
            diff = sorted(
                "/".join(k) for k in set(saved) | set(wanted)
                if k not in saved or k not in wanted
                or tuple(saved[k].shape) != tuple(wanted[k].shape)
            )
            if diff:
                raise ValueError(
                    f"variables do not match {CONFIG_FILE} ({len(diff)} differ, e.g. {diff[:3]})"
                )
            variables = ckpt.restore(variables_path, args=ocp.args.StandardRestore(target))
    except Exception as err:  # orbax raises many types for a damaged checkpoint
        raise ValueError(
            f"corrupt model at {path}: cannot restore {VARIABLES_DIR}/: {err}"
        ) from err
    return Model(variables, model_config)


__all__ = [
    "Model", "make_solver", "solve", "save_model", "load_model", "load_model_config", "init_params", "ModelConfig",
]
