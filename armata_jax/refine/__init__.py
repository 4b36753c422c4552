"""Post-optimisation of complete solutions: exact modes per route, then local search.

- :func:`refine_modes` gives every agent the optimal ``(corner, pattern)`` modes
  for its current order (:mod:`~armata_jax.refine.mode_dp`: route layout and the DP).
- :func:`refine` runs a local search over the orders (2-opt, or-opt, inter-agent
  exchanges of areas and of segments; :mod:`~armata_jax.refine.moves` generates
  and prices them), every candidate priced at its mode-optimal cost, optionally
  iterated (``kicks``: ruin and recreate a few nearby routes,
  :mod:`~armata_jax.refine.ruin`, and descend within them, or :func:`perturb`
  and descend again; keep the better), then :func:`refine_modes`
  (:mod:`~armata_jax.refine.search`: the rounds).
- :func:`refine_within` iterates until a time budget is spent.

Neither ever returns a worse solution under the instance's ``objective``
(:func:`armata_jax.problem.ranking` of :func:`armata_jax.problem.evaluate`;
under ``"makespan"``: the makespan, then the total length): an agent keeps its
input modes unless the new ones make its tour strictly shorter, and
:func:`refine` returns its input where the result would rank worse. Outputs
keep the decision-order :class:`~armata_jax.problem.Solution` layout, the
round-robin agents and every agent's number of areas; rows of padded decisions
(``t >= n``) are returned unchanged.
"""

from armata_jax.refine.mode_dp import max_route_length, refine_modes
from armata_jax.refine.search import perturb, refine, refine_within

__all__ = ["max_route_length", "perturb", "refine", "refine_modes", "refine_within"]
