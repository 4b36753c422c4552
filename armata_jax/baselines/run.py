"""Solve a batch of instances with one classical method over a process pool.

The parent process builds each instance's :class:`~armata_jax.baselines.modes.ModeGraph`
with JAX (a jitted call into :mod:`armata_jax.problem`), lazily, and sends the
plain numpy graphs to ``spawn`` workers (``fork`` is unsafe once JAX has
started its threads), at most two per worker in flight so that memory stays
bounded on big maps. Workers import only numpy and the solver library, never
JAX. Back in the parent, routes become a decision-order ``problem.Solution``
that is validated (``io.validate_solutions``) and scored with
``problem.evaluate``, so reported costs never come from a solver's objective.

As with any ``spawn`` pool, a script that calls :func:`solve_instances` with
``workers > 1`` must guard its entry point with ``if __name__ == "__main__":``.
"""

from __future__ import annotations

import collections
import concurrent.futures
import multiprocessing
import time

import numpy as np

from armata_jax import checks
from armata_jax.baselines.modes import ModeGraph, Routes

__all__ = ["METHODS", "solve_graph", "solve_instances"]

METHODS = ("ortools", "pyvrp", "exact")
# What each solver imports: (module, extra, what).
_LIBRARIES = {"ortools": ("ortools", "eval", "the OR-Tools baseline"), "pyvrp": ("pyvrp", "eval", "the PyVRP baseline")}


def solve_graph(method: str, graph: ModeGraph, seconds: float, target: float | None = None) -> tuple[Routes, float]:
    """``(routes, wall seconds)`` of one graph with ``method`` (numpy only; runs in workers).

    ``seconds`` is the search time limit and ``target`` an optional cost to
    stop at (the solvers' ``target``: a makespan under ``"makespan"``); the
    exact solver ignores both. Every method follows ``graph.objective``. The wall
    time starts after the solver library is imported (a once-per-process cost).
    """
    # Import first, so that the first instance of each worker is not charged for it.
    if method == "ortools":
        from armata_jax.baselines import ortools_solver

        solve = lambda: ortools_solver.solve_graph(graph, seconds, target=target)  # noqa: E731
    elif method == "pyvrp":
        from armata_jax.baselines import pyvrp_solver

        solve = lambda: pyvrp_solver.solve_graph(graph, seconds, target=target)  # noqa: E731
    elif method == "exact":
        from armata_jax.baselines import exact

        solve = lambda: exact.solve_graph(graph)[0]  # noqa: E731
    else:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    start = time.perf_counter()
    routes = solve()
    return routes, time.perf_counter() - start


def _check_arguments(method, seconds, workers) -> tuple[float, int]:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    return checks.positive_number("seconds", seconds), checks.positive_int("workers", workers)


def _solve_all(count: int, workers: int, next_graph, finish, task) -> None:
    """Solve maps ``0..count-1``: ``task(b, graph)`` gives ``solve_graph``'s
    arguments, ``finish(b, graph, get)`` takes a result; in this process, or
    in ``workers`` spawned ones with at most 2 tasks each in flight."""
    if workers == 1 or count == 1:
        for b in range(count):
            graph = next_graph(b)
            finish(b, graph, lambda: solve_graph(*task(b, graph)))
        return
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(min(workers, count), mp_context=context) as pool:
        # At most 2 tasks per worker in flight, so that at most that many graphs are in memory.
        pending: collections.deque = collections.deque()
        try:
            for b in range(count):
                graph = next_graph(b)
                pending.append((b, graph, pool.submit(solve_graph, *task(b, graph))))
                while len(pending) >= 2 * workers or (b == count - 1 and pending):
                    done_b, done_graph, future = pending.popleft()
                    finish(done_b, done_graph, future.result)
        except BaseException:
            # Do not spend the remaining time limits on a batch that failed.
            pool.shutdown(wait=True, cancel_futures=True)
            raise



def solve_instances(instances, method: str, seconds: float, workers: int, targets=None):
    """Solve every instance of an unpadded batch (leading dim ``B``) with
    ``method``, under the batch's objective (PROBLEM.md "Objective").

    Args:
      instances: a batched ``problem.Instance``.
      method: ``"ortools"``, ``"pyvrp"`` or ``"exact"`` (at most
        ``exact.MAX_AREAS`` areas).
      seconds: search time limit per instance (ignored by ``"exact"``, but
        still checked).
      workers: processes; 1 solves in this process, more use a ``spawn``
        ``ProcessPoolExecutor`` with ``min(workers, B)`` workers.
      targets: optional ``(B,)`` costs; the search on instance ``b`` stops
        early once the solver's own (rounded) cost, under ``"makespan"`` its
        makespan, is at most ``targets[b]`` (e.g. a known optimum plus the
        rounding allowance). ``None`` (default): every search runs until
        ``seconds``.

    Returns:
      ``(solution, cost, seconds)``: a batched ``problem.Solution`` (int32,
      ``(B, n)``, decision order), ``cost (B,)`` from ``problem.evaluate``
      (float64 of its float32 value) and ``seconds (B,)``, each instance's
      solver wall time (model building, search and route extraction, not
      process start-up or library imports) plus the construction of its mode
      graph (not the one-off JIT compilation).

    Raises ``ValueError`` on bad arguments and ``RuntimeError`` (naming the
    instance) when a solver finds no feasible solution.
    """
    import jax
    import jax.numpy as jnp

    from armata_jax import io, problem
    from armata_jax.baselines import exact
    from armata_jax.baselines.modes import evaluate_cost, iter_mode_graphs, routes_to_decisions

    seconds, workers = _check_arguments(method, seconds, workers)
    if method in _LIBRARIES:  # before any work, and not from inside a worker
        checks.require(*_LIBRARIES[method])
    count = int(np.shape(instances.half_sizes)[0])
    if targets is not None:
        targets = np.asarray(targets, np.float64)
        if targets.shape != (count,) or np.any(np.isnan(targets)):
            raise ValueError(f"targets must be {count} costs, one per instance, not NaN; got shape {targets.shape}")
    target_of = lambda b: None if targets is None else float(targets[b])  # noqa: E731
    n = int(np.shape(instances.half_sizes)[-1])
    if method == "exact" and n > exact.MAX_AREAS:
        raise ValueError(f"the exact solver handles at most {exact.MAX_AREAS} areas, got n={n}")

    # Compile the graph builder on one instance first: a one-off per (m, n)
    # that no instance's time should carry.
    next(iter_mode_graphs(jax.tree_util.tree_map(lambda x: x[:1], instances)))
    graphs = iter_mode_graphs(instances)  # lazy: big graphs are built as needed
    decisions: list = [None] * count
    wall = np.zeros(count, np.float64)

    def next_graph(b):
        began = time.perf_counter()
        graph = next(graphs)
        wall[b] += time.perf_counter() - began
        return graph

    def finish(b, graph, get):
        try:
            routes, seconds_b = get()
            decisions[b] = routes_to_decisions(graph, routes)
        except Exception as e:  # name the instance, keep the solver's message
            raise RuntimeError(f"{method} failed on instance {b}: {e}") from e
        wall[b] += seconds_b
        bar.update(1)

    from tqdm.auto import tqdm

    # On a terminal only (disable=None), and not for one map: a plan per map is long work.
    bar = tqdm(total=count, desc=method if method == "exact" else f"{method} {seconds:g} s/map", unit="map",
               disable=None if count > 1 else True, leave=False, dynamic_ncols=True)
    with bar:
        _solve_all(count, workers, next_graph, finish, lambda b, graph: (method, graph, seconds, target_of(b)))
    solution = problem.Solution(
        **{key: jnp.asarray(np.stack([d[key] for d in decisions]), jnp.int32) for key in ("agent", "area", "corner", "pattern")}
    )
    io.validate_solutions(instances, solution)
    cost = evaluate_cost(instances, solution)
    return solution, cost, wall


def main(argv=None) -> int:
    """``python -m armata_jax.baselines.run``: solve a test set or an ``.npz`` batch, print the means."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m armata_jax.baselines.run", description=main.__doc__)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--instances", help="instances .npz (io.load_instances)")
    source.add_argument("--test-set", help="a generator.TEST_SETS name, e.g. m5_n40")
    parser.add_argument("--count", type=int, default=None, help="first COUNT instances of the test set")
    parser.add_argument("--method", required=True, choices=METHODS)
    parser.add_argument("--seconds", type=float, default=2.0, help="time limit per instance")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", help="write the solutions .npz here (io.save_solutions)")
    parser.add_argument("--objective", choices=("sum", "makespan"), default=None,
                        help="what is minimised (default: the instances' own)")
    args = parser.parse_args(argv)

    from armata_jax import generator, io, problem
    from armata_jax.baselines.modes import evaluate_costs

    try:
        if args.instances:
            instances = io.load_instances(args.instances)
        else:
            instances = generator.make_test_set(args.test_set, count=args.count)
        instances = problem.with_objective(instances, args.objective)
        solution, cost, seconds = solve_instances(instances, args.method, args.seconds, args.workers)
        span = evaluate_costs(instances, solution)[1]
        if args.out:
            io.save_solutions(args.out, solution, cost, seconds, instances=instances, makespan=span)
    except (ValueError, RuntimeError, OSError) as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    print(f"{args.method} ({instances.objective}): B={cost.shape[0]} mean cost {cost.mean():.4f}, "
          f"mean makespan {span.mean():.4f}, mean seconds {seconds.mean():.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
