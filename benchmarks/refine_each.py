"""augment:8 with refinement: the best of the 8 candidates refined, or each of them.

    python benchmarks/refine_each.py

On the first 32 maps of m5_n40, m8_n72 and m12_n120, the shipped model's 8
symmetric greedy candidates; ``refine.refine`` (2 and 10 rounds) on the
cheapest only (what ``augment:8+refine`` does) or on all 8, keeping the
cheapest result. Prints the mean gap (%) to the best solution of
``evaluate.py``'s front run (``results/front``) and the refinement's
milliseconds per map (depends on the machine: compare within one run).
"""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_known, timed  # noqa: E402

from armata_jax import decoding, generator, inference, problem, refine, symmetries  # noqa: E402
from armata_jax.strategies import _flat, _originals  # noqa: E402

COUNT = 32


def main() -> None:
    v, c = inference.load_model(inference.SHIPPED_MODEL)

    @jax.jit
    def views(inst):
        """(8, B, N): greedy on each symmetry, mapped back."""
        def one(t):
            it = jax.vmap(symmetries.transform_instance, in_axes=(0, None))(inst, t)
            sol = decoding.greedy(v, c, it).solution
            return jax.vmap(symmetries.restore_solution, in_axes=(0, None))(sol, t)
        return jax.vmap(one)(jnp.arange(symmetries.NUM_SYMMETRIES))

    cost_of = jax.jit(jax.vmap(lambda i, s: problem.evaluate(i, s)[0]))
    for name in ["m5_n40", "m8_n72", "m12_n120"]:
        inst = generator.make_test_set(name, COUNT)
        best, _ = best_known("results/front", name, inst)
        gap = lambda cost: 100 * np.mean(np.asarray(cost) / best - 1)
        cand = views(inst)
        every = _flat(cand)  # rows t * B + b
        copies = _originals(inst, symmetries.NUM_SYMMETRIES)  # row t * B + b: instance b
        costs = np.asarray(cost_of(copies, every)).reshape(8, COUNT)
        cheapest = jax.tree_util.tree_map(lambda x: x[costs.argmin(0), np.arange(COUNT)], cand)
        for rounds in (2, 10):
            one = timed(lambda: refine.refine(inst, cheapest, rounds))
            each = timed(lambda: refine.refine(copies, every, rounds))
            c_one = cost_of(inst, one.result)
            c_each = np.asarray(cost_of(copies, each.result)).reshape(8, COUNT).min(0)
            print(f"{name} rounds {rounds}: cheapest refined {gap(c_one):.2f}% "
                  f"({1000 * one.seconds / COUNT:.1f} ms/map), each of 8 {gap(c_each):.2f}% "
                  f"({1000 * each.seconds / COUNT:.1f} ms/map)", flush=True)


if __name__ == "__main__":
    main()
