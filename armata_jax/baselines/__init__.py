"""Classical baselines for PROBLEM.md: OR-Tools routing, PyVRP and an exact DP.

- :mod:`~armata_jax.baselines.modes`: the mode graph (modes per area and the
  arc costs between them) every solver works on, computed by ``problem``.
- :mod:`~armata_jax.baselines.ortools_solver`, :mod:`~armata_jax.baselines.pyvrp_solver`,
  :mod:`~armata_jax.baselines.exact`: ``solve_graph(graph, ...) -> routes``
  (numpy only) and ``solve(instance, ...) -> (Solution, cost)``.
- :mod:`~armata_jax.baselines.run`: ``solve_instances(instances, method, seconds,
  workers) -> (Solution, cost, seconds)`` for a batch, over a process pool.

Importing this package does not import JAX (worker processes stay light);
the functions that need it import it themselves.
"""

from armata_jax.baselines.run import METHODS, solve_instances

__all__ = ["METHODS", "solve_instances"]
