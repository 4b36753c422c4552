"""The Python API that ``import armata_jax as aj`` exports (see the package docstring).

Every function takes a batch of maps (an :class:`~armata_jax.problem.Instance`
with a leading axis ``B``) or one map (no batch axis), and gives its results
the same way.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import Any

import jax
import numpy as np

from armata_jax import compile_cache, inference, io, pipeline, problem
from armata_jax.inference import Model
from armata_jax.problem import Instance, Solution

PathLike = str | os.PathLike

compile_cache.enable()  # before this process compiles anything (armata_jax.compile_cache)


@dataclasses.dataclass(frozen=True)
class Solutions:
    """Solutions as PROBLEM.md's arrays (numpy; row ``t`` is decision ``t``).

    Attributes:
      agent, area, corner, pattern: (B, n) int32 (one map: (n,)).
      cost: (B,) total tour length, ``problem.evaluate``'s (one map: a 0-d array).
      makespan: (B,) when the last agent is done, ``max_a (ready[a] + tour[a])``.
      seconds: (B,) core-seconds per map (``armata_jax.pipeline``), compilation apart.
      method: the method string that solved them.
    """

    agent: np.ndarray
    area: np.ndarray
    corner: np.ndarray
    pattern: np.ndarray
    cost: np.ndarray
    makespan: np.ndarray
    seconds: np.ndarray
    method: str

    @property
    def solution(self) -> Solution:
        """The decisions as a :class:`~armata_jax.problem.Solution`."""
        return Solution(agent=self.agent, area=self.area, corner=self.corner, pattern=self.pattern)


def _as_batch(instances: Instance) -> tuple[Instance, bool]:
    """``(batch, single)``: one map gets a batch axis of one."""
    single = np.ndim(instances.half_sizes) == 1
    return (jax.tree_util.tree_map(lambda x: x[None], instances) if single else instances), single


def _costs(instances: Instance, solution: Solution) -> tuple[np.ndarray, np.ndarray]:
    cost, span = _evaluate(instances, solution)
    return np.asarray(cost, np.float64), np.asarray(span, np.float64)


_evaluate = jax.jit(jax.vmap(problem.evaluate))


@functools.lru_cache(maxsize=256)
def _seed_key(seed: int) -> jax.Array:
    """``PRNGKey(seed)``, made once per seed (each is a dispatch to the device)."""
    return jax.random.PRNGKey(seed)


def read_instances(path: PathLike) -> Instance:
    """The maps of a file: an ``.npz`` batch, or one JSON map as a batch of one (validated)."""
    return io.read_instances(path)[0]


def load_model(path: PathLike | None = None) -> Model:
    """A saved model (None: the shipped one): ``model.variables``, ``model.config``."""
    return inference.load_model(path)


def _model(model: Model | tuple[Any, Any] | PathLike | None, objective: str = "sum") -> tuple[Any, Any]:
    if model is None:
        return inference.shipped(objective)
    if isinstance(model, (str, os.PathLike)):
        return inference.load_model(model)
    variables, config = model
    return variables, config


def solve(
    instances: Instance,
    method: str = "greedy",
    *,
    model: Model | tuple[Any, Any] | PathLike | None = None,
    key: jax.Array | int | None = None,
    workers: int = 1,
    threads: int | None = None,
    objective: str | None = None,
) -> Solutions:
    """Solve maps with ``method``, any string of ``armata solve --method``
    (:mod:`armata_jax.pipeline`): ``"greedy"``, ``"augment:8+refine@0.05"``,
    ``"heuristic:nearest"``, ``"pyvrp:1"``, ...

    ``objective``: ``"sum"`` or ``"makespan"`` (None: the maps' own,
    ``"sum"`` unless their file says otherwise). ``model``: the model's
    methods' model, a :func:`load_model` result or a path (None: the shipped
    model for the objective). ``key``: a PRNG key or an int seed for
    the methods that draw (None: seed 0, as ``armata solve``). ``workers``:
    processes of the classical solvers; ``threads``: host threads of the
    JAX stages (None: the CPU's cores). The solutions are validated.
    """
    batch, single = _as_batch(instances)
    batch = problem.with_objective(batch, objective)
    parsed = pipeline.parse_method(method) if isinstance(method, str) else method
    if key is None or isinstance(key, int):
        key = _seed_key(key or 0)
    solved = pipeline.solve(parsed, batch, model=_model(model, batch.objective) if parsed.kind == "model" else None,
                            key=key,
                            workers=workers, threads=threads, compile_apart=True, bucket=True)
    io.validate_solutions(batch, solved.solution)
    cost, span = _costs(batch, solved.solution)
    fields = {k: np.asarray(getattr(solved.solution, k), np.int32) for k in ("agent", "area", "corner", "pattern")}
    fields.update(cost=cost, makespan=span, seconds=np.asarray(solved.seconds, np.float64))
    if single:
        fields = {k: v[0] for k, v in fields.items()}
    return Solutions(**fields, method=parsed.name)


def score(instances: Instance, solutions: Solutions | Solution) -> tuple[np.ndarray, np.ndarray]:
    """``(cost, makespan)`` of solutions, validated first (``InvalidInputError``
    naming what breaks PROBLEM.md's rules), scored by ``problem.evaluate``."""
    solution = solutions.solution if isinstance(solutions, Solutions) else solutions
    batch, single = _as_batch(instances)
    if single:
        solution = jax.tree_util.tree_map(lambda x: np.asarray(x)[None], solution)
    io.validate_solutions(batch, solution)
    cost, span = _costs(batch, solution)
    return (cost[0], span[0]) if single else (cost, span)


def generate(
    num_agents: int, num_areas: int, count: int = 1, seed: int = 0, *,
    swath: float = problem.DEFAULT_SWATH, return_to_start: bool = True, clusters: int = 0,
) -> Instance:
    """``count`` random maps of PROBLEM.md's distribution (a batch), a pure
    function of ``seed`` (``armata generate``'s); ``clusters=K > 0``: areas
    crowded about ``K`` random centres instead (``armata_jax.generator``)."""
    from armata_jax import generator

    return generator.generate_batch(jax.random.PRNGKey(seed), num_agents, num_areas, count, swath=swath,
                                    return_to_start=return_to_start, clusters=clusters)


def write_solutions(path: PathLike, solutions: Solutions, instances: Instance | None = None) -> None:
    """Write solutions as PROBLEM.md's files: JSON routes for one map when
    ``path`` ends in ``.json``, else ``.npz`` (validated against ``instances`` when given)."""
    solution = solutions.solution
    single = np.ndim(solutions.area) == 1
    if os.fspath(path).lower().endswith(".json"):
        if not single and solutions.area.shape[0] != 1:
            raise ValueError(f"JSON routes hold one map's plan, not {solutions.area.shape[0]}; write .npz")
        one = solution if single else jax.tree_util.tree_map(lambda x: x[0], solution)
        num_agents = None if instances is None else int(np.shape(instances.agents)[-2])
        io.save_solution_json(path, one, float(np.ravel(solutions.cost)[0]), float(np.ravel(solutions.makespan)[0]),
                              num_agents=num_agents)
        return
    batch = instances if instances is None else _as_batch(instances)[0]
    if single:
        solution = jax.tree_util.tree_map(lambda x: np.asarray(x)[None], solution)
    io.save_solutions(path, solution, np.atleast_1d(solutions.cost), np.atleast_1d(solutions.seconds),
                      instances=batch, makespan=np.atleast_1d(solutions.makespan))


def split_plan(instance: Instance, plan: Solutions | Solution, at: float, arrived: Any = None):
    """One map's plan being flown, cut at the moment ``at`` with the areas
    ``arrived`` (None, ``(centers, half_sizes)`` or an Instance):
    ``replan.split``'s :class:`~armata_jax.replan.Split` (the new instance,
    the executed cost, each agent's finished areas)."""
    from armata_jax import replan

    return replan.split(instance, plan.solution if isinstance(plan, Solutions) else plan, at, arrived)


def remake_plan(
    instance: Instance, plan: Solutions | Solution, at: float, arrived: Any = None, method: str = "greedy", *,
    model: Model | tuple[Any, Any] | PathLike | None = None, key: jax.Array | int | None = None, workers: int = 1,
):
    """:func:`split_plan`, then the new instance solved with ``method`` (as
    :func:`solve`'s): ``replan.replan``'s :class:`~armata_jax.replan.Replan`
    (``.split``, ``.solution``, ``.cost``, ``.mission_cost``)."""
    from armata_jax import replan

    parsed = pipeline.parse_method(method) if isinstance(method, str) else method
    if key is None or isinstance(key, int):
        key = jax.random.PRNGKey(key or 0)
    return replan.replan(instance, plan.solution if isinstance(plan, Solutions) else plan, at, arrived, parsed,
                         model=_model(model, instance.objective) if parsed.kind == "model" else None, key=key,
                         workers=workers)


__all__ = ["Solutions", "Model", "solve", "score", "read_instances", "load_model", "generate", "write_solutions",
           "split_plan", "remake_plan"]
