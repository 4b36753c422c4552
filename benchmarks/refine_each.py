"""augment:8 with refinement: the best of the 8 candidates refined, or each of them.

    python benchmarks/refine_each.py

On the first 32 maps of m5_n40, m8_n72 and m12_n120, the shipped model's 8
symmetric greedy candidates; ``refine.refine`` (2 and 10 rounds) on the
cheapest only (what ``augment:8+refine`` does) or on all 8, keeping the
cheapest result. Prints the mean gap (%) to the best solution of
``evaluate.py``'s front run (``results/front``) and the refinement's
milliseconds per map (depends on the machine: compare within one run).
"""

import glob
import time

import jax
import jax.numpy as jnp
import numpy as np

from armata_jax import decoding, generator, inference, io, problem, refine, symmetries


def main() -> None:
    v, c = inference.load_model(inference.SHIPPED_MODEL)

    @jax.jit
    def views(inst):
        def one(t):
            it = jax.vmap(symmetries.transform_instance, in_axes=(0, None))(inst, t)
            sol = decoding.greedy(v, c, it).solution
            return jax.vmap(symmetries.restore_solution, in_axes=(0, None))(sol, t)
        return jax.vmap(one)(jnp.arange(8))  # (8, B, N)

    ev = jax.jit(jax.vmap(lambda i, s: problem.evaluate(i, s)[0]))
    for name in ["m5_n40", "m8_n72", "m12_n120"]:
        inst = generator.make_test_set(name, 32)
        best = np.min(np.stack([io.load_solutions(f, instances=inst)[1] for f in glob.glob(f"results/front/{name}__*.npz")]), 0)
        gap = lambda cost: 100 * np.mean(np.asarray(cost) / best - 1)
        cand = views(inst)
        flat = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), cand)
        rep = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x[None], (8,) + x.shape).reshape((-1,) + x.shape[1:]), inst)
        for rounds in (2, 10):
            refine.refine(rep, flat, rounds); refine.refine(inst, jax.tree_util.tree_map(lambda x: x[0], cand), rounds)
            t = time.perf_counter(); r_all = refine.refine(rep, flat, rounds); c_all = np.asarray(ev(rep, r_all)).reshape(8, -1).min(0); t_all = time.perf_counter() - t
            costs = np.asarray(ev(rep, flat)).reshape(8, -1)
            pick = jax.tree_util.tree_map(lambda x: x.reshape((8, -1) + x.shape[1:])[costs.argmin(0), np.arange(32)], flat)
            t = time.perf_counter(); r_best = refine.refine(inst, pick, rounds); c_best = np.asarray(ev(inst, r_best)); t_best = time.perf_counter() - t
            print(f"{name} rounds {rounds}: best-only {gap(c_best):.2f}% ({1000*t_best/32:.1f} ms/map), each of 8 {gap(c_all):.2f}% ({1000*t_all/32:.1f} ms/map)", flush=True)


if __name__ == "__main__":
    main()
