"""Saved models on a config's validation maps: the mean cost of each method.

    python benchmarks/validation_cost.py MODEL [MODEL ...] [--config configs/supervised.yaml]
        [--methods greedy,greedy+raw,greedy+refine:10]

The maps are the ones a training run of ``--config`` validates on
(``eval.val_*``, ``data.swath`` and ``data.return_to_start``), so a run's
``val_greedy_cost`` is its best model's ``greedy+raw`` here; the methods are
``armata solve``'s (``greedy``: optimal modes, ``+raw``: the network's own,
``+refine``: the search after the decode).
"""

from __future__ import annotations

import argparse
import sys

import jax
import numpy as np

from armata_jax import inference, pipeline
from armata_jax.train import config as config_lib
from armata_jax.train import data


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="+", help="saved model directories")
    parser.add_argument("--config", default="configs/supervised.yaml", help="the config whose validation maps to use")
    parser.add_argument("--methods", default="greedy,greedy+raw,greedy+refine:10")
    args = parser.parse_args(argv)
    methods = args.methods.split(",")
    for method in methods:  # a bad method fails before any model is loaded
        try:
            pipeline.parse_method(method)
        except ValueError as err:
            parser.error(f"--methods: {err}")
    cfg = config_lib.load(args.config, [])
    ev = cfg.eval
    maps = data.validation_set(ev.val_agents, ev.val_areas, ev.val_size, ev.val_seed, cfg.data.swath,
                               cfg.data.return_to_start)
    print(f"| model | {' | '.join(methods)} |")
    print("|---|" + "---:|" * len(methods))
    for path in args.models:
        model = inference.load_model(path)
        costs = [float(np.mean(pipeline.solve(m, maps, model=model, key=jax.random.PRNGKey(0)).cost)) for m in methods]
        print(f"| {path} | {' | '.join(f'{c:.3f}' for c in costs)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
