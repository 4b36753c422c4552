"""ARMATA in JAX/Flax: learned multi-agent area-coverage routing.

Modules: ``problem`` (rules and cost), ``env`` (decision process), ``generator``
(random instances, test sets), ``io`` (file formats), ``policies`` (heuristics),
``nn`` / ``decoding`` / ``inference`` (the ARMATA model), ``train`` (REINFORCE/PPO),
``refine`` (mode DP and local search), ``baselines`` (OR-Tools, PyVRP, exact),
``evaluation`` and ``plot``.
"""

__version__ = "0.1.0"
