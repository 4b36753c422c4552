"""Solve a batch of instances with one classical method over a process pool.

The parent process builds every instance's :class:`~armata_jax.baselines.modes.ModeGraph`
with JAX (one batched, jitted call into :mod:`armata_jax.problem`) and sends
the plain numpy graphs to ``spawn`` workers (``fork`` is unsafe once JAX has
started its threads). Workers import only numpy and the solver library, never
JAX. Back in the parent, routes become a decision-order ``problem.Solution``
that is validated (``io.validate_solutions``) and scored with
``problem.evaluate``, so reported costs never come from a solver's objective.
"""

from __future__ import annotations

import concurrent.futures
import math
import multiprocessing
import numbers
import time

import numpy as np

from armata_jax.baselines.modes import ModeGraph, Routes

__all__ = ["METHODS", "solve_graph", "solve_instances"]

METHODS = ("ortools", "pyvrp", "exact")


def solve_graph(method: str, graph: ModeGraph, seconds: float) -> tuple[Routes, float]:
    """``(routes, wall seconds)`` of one graph with ``method`` (numpy only; runs in workers).

    ``seconds`` is the search time limit; the exact solver ignores it.
    """
    start = time.perf_counter()
    if method == "ortools":
        from armata_jax.baselines import ortools_solver

        routes = ortools_solver.solve_graph(graph, seconds)
    elif method == "pyvrp":
        from armata_jax.baselines import pyvrp_solver

        routes = pyvrp_solver.solve_graph(graph, seconds)
    elif method == "exact":
        from armata_jax.baselines import exact

        routes, _ = exact.solve_graph(graph)
    else:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    return routes, time.perf_counter() - start


def _check_arguments(method, seconds, workers) -> tuple[float, int]:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if isinstance(seconds, bool) or not isinstance(seconds, numbers.Real) or not (
        math.isfinite(seconds) and seconds > 0
    ):
        raise ValueError(f"seconds must be a positive finite number, got {seconds!r}")
    if isinstance(workers, bool) or not isinstance(workers, numbers.Integral) or workers < 1:
        raise ValueError(f"workers must be a positive int, got {workers!r}")
    return float(seconds), int(workers)


def solve_instances(instances, method: str, seconds: float, workers: int):
    """Solve every instance of an unpadded batch (leading dim ``B``) with ``method``.

    Args:
      instances: a batched ``problem.Instance``.
      method: ``"ortools"``, ``"pyvrp"`` or ``"exact"`` (at most
        ``exact.MAX_AREAS`` areas).
      seconds: search time limit per instance (ignored by ``"exact"``, but
        still checked).
      workers: processes; 1 solves in this process, more use a ``spawn``
        ``ProcessPoolExecutor`` with ``min(workers, B)`` workers.

    Returns:
      ``(solution, cost, seconds)``: a batched ``problem.Solution`` (int32,
      ``(B, n)``, decision order), ``cost (B,)`` from ``problem.evaluate``
      (float64 of its float32 value) and ``seconds (B,)``, each instance's
      solver wall time (model building, search and route extraction) plus an
      equal share of the batched mode-graph construction.

    Raises ``ValueError`` on bad arguments and ``RuntimeError`` (naming the
    instance) when a solver finds no feasible solution.
    """
    import jax.numpy as jnp

    from armata_jax import io, problem
    from armata_jax.baselines import exact
    from armata_jax.baselines.modes import build_mode_graphs, evaluate_cost, routes_to_decisions

    seconds, workers = _check_arguments(method, seconds, workers)
    n = int(np.shape(instances.half_sizes)[-1])
    if method == "exact" and n > exact.MAX_AREAS:
        raise ValueError(f"the exact solver handles at most {exact.MAX_AREAS} areas, got n={n}")

    build_start = time.perf_counter()
    graphs = build_mode_graphs(instances)
    build_share = (time.perf_counter() - build_start) / len(graphs)

    results: list = [None] * len(graphs)

    def collect(b, get):
        try:
            results[b] = get()
        except Exception as e:  # name the instance, keep the solver's message
            raise RuntimeError(f"{method} failed on instance {b}: {e}") from e

    if workers == 1 or len(graphs) == 1:
        for b, graph in enumerate(graphs):
            collect(b, lambda graph=graph: solve_graph(method, graph, seconds))
    else:
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(min(workers, len(graphs)), mp_context=context) as pool:
            futures = [pool.submit(solve_graph, method, graph, seconds) for graph in graphs]
            try:
                for b, future in enumerate(futures):
                    collect(b, future.result)
            except BaseException:
                # Do not spend the remaining time limits on a batch that failed.
                pool.shutdown(wait=True, cancel_futures=True)
                raise

    decisions = [routes_to_decisions(graph, routes) for graph, (routes, _) in zip(graphs, results)]
    solution = problem.Solution(
        **{key: jnp.asarray(np.stack([d[key] for d in decisions]), jnp.int32) for key in ("agent", "area", "corner", "pattern")}
    )
    io.validate_solutions(instances, solution)
    cost = evaluate_cost(instances, solution)
    wall = np.array([s for _, s in results], np.float64) + build_share
    return solution, cost, wall
