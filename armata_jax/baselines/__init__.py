"""Classical baselines for PROBLEM.md: OR-Tools routing, PyVRP and an exact DP.

- :mod:`~armata_jax.baselines.modes`: the mode graph (modes per area and the
  arc costs between them) every solver works on, computed by ``problem``.
- :mod:`~armata_jax.baselines.ortools_solver`, :mod:`~armata_jax.baselines.pyvrp_solver`,
  :mod:`~armata_jax.baselines.exact`: ``solve_graph(graph, ...) -> routes``
  (numpy only) and ``solve(instance, ...) -> (Solution, cost)``, each under
  the instance's objective (``"sum"`` or ``"makespan"``, PROBLEM.md "Objective").
- :mod:`~armata_jax.baselines.run`: ``solve_instances(instances, method, seconds,
  workers) -> (Solution, cost, seconds)`` for a batch, over a process pool;
  also ``python -m armata_jax.baselines.run``.

Importing this package imports neither JAX nor a solver library (worker
processes stay light); the functions that need them import them themselves.
"""

__all__ = ["METHODS", "solve_instances"]


def __getattr__(name):
    # Lazy, so that `python -m armata_jax.baselines.run` does not import run twice.
    if name in __all__:
        from armata_jax.baselines import run

        return getattr(run, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
