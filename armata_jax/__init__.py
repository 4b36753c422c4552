"""ARMATA in JAX/Flax: learned multi-agent area-coverage routing.

Modules: ``problem`` (rules and cost), ``env`` (decision process), ``generator``
(random instances, test sets), ``io`` (file formats), ``policies`` (heuristics).
"""

__version__ = "0.1.0"
