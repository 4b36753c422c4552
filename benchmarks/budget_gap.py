"""A time-budgeted strategy's mean cost above PyVRP at 10 s, on the anytime front's maps.

    python benchmarks/budget_gap.py [--strategy augment:8+refine@0.05] [--sets m5_n40,m8_n72,m12_n120]

For the first 32 maps of each set, solves with the shipped model as
``evaluate.py`` does (``pipeline.solve(..., compile_apart=True)``: each stage
compiled, then timed; the refinement given the budget left after the
decoding's time) and
prints the mean cost's gap to ``results/front/SET__pyvrp_10.npz`` (PyVRP at
10 s on the same maps) and the time per map ``evaluate.py`` reports
(core-seconds per map). Run it under another commit's code with
``PYTHONPATH=<that checkout>`` to compare two versions in one window.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

from armata_jax import generator, inference, pipeline, problem

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--strategy", default="augment:8+refine@0.05")
    parser.add_argument("--sets", default="m5_n40,m8_n72,m12_n120")
    args = parser.parse_args()
    variables, config = inference.load_model(inference.SHIPPED_MODEL)
    cells = []
    for name in args.sets.split(","):
        instances = generator.make_test_set(name, 32)
        reference = np.load(ROOT / "results" / "front" / f"{name}__pyvrp_10.npz")["cost"].mean()
        solved = pipeline.solve(args.strategy, instances, model=(variables, config), key=jax.random.PRNGKey(0),
                                compile_apart=True)
        cost = jax.vmap(problem.evaluate)(instances, solved.solution)[0]
        seconds = float(np.mean(solved.seconds))
        cells.append(f"{name} {100 * (float(np.mean(cost)) / reference - 1):.2f}% {1e3 * seconds:.1f} ms")
    print(f"{inference.__file__.rsplit('/armata_jax/', 1)[0]}: {args.strategy}: " + " | ".join(cells))


if __name__ == "__main__":
    main()
