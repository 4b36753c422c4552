"""ARMATA in JAX/Flax: learned multi-agent area-coverage routing.

Modules: ``problem`` (every rule and the cost), ``env`` (decision process),
``generator`` (random instances, test sets), ``io`` (file formats, validation),
``policies`` (heuristics), ``nn`` / ``decoding`` (the ARMATA model and its
decision step), ``strategies`` (greedy, sampling, augmentation, refinement:
one registry), ``symmetries`` (of the unit square), ``inference`` (solve, load
and save models), ``train`` (REINFORCE / PPO / self-improvement), ``refine``
(mode DP and local search), ``baselines`` (OR-Tools, PyVRP, exact),
``evaluation``, ``timing``, ``checks`` and ``plot``.
"""

__version__ = "0.1.0"
