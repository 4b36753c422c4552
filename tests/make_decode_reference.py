"""Record the decoder's decisions and log-probabilities, for ``test_decode_reference.py``.

    PYTHONPATH=<checkout> python tests/make_decode_reference.py tests/data/decode_reference.npz

Written once by the decoder that the current decision step replaced, so the
test checks the current code against the old one. Models:
tests/data/models/armata_cpu (the configs/cpu_wide.yaml model, eval mode), and a fresh paper-size model with the agents encoder (eval
and train mode). Maps: three of ``m8_n72`` and three (4, 20) maps padded to
(6, 30), one of them an open tour. For each: greedy, sampled (fixed key:
fixed Gumbel noise) and teacher-forced on a fixed random solution; train mode
also records the gradient of the summed log-probabilities.
"""

from __future__ import annotations

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
from flax.traverse_util import flatten_dict

from armata_jax import decoding, generator, inference, problem
from armata_jax.nn import ModelConfig, init_params

# The model the reference was recorded with: the configs/cpu_wide.yaml model,
# a test fixture (a path, so that a new shipped model does not change the reference).
STAGE2_MODEL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "models", "armata_cpu")

PAPER_SMALL = ModelConfig(d=32, layers=3, heads=4, d_corner=16, d_pattern=16, k=6)


def maps() -> dict[str, problem.Instance]:
    big = generator.make_test_set("m8_n72", 3)
    small = generator.generate_batch(jax.random.PRNGKey(7), 4, 20, 3)
    small = small.replace(return_to_start=jnp.array([True, False, True]))
    return {"m8_n72": big, "padded": problem.pad_instance(small, 30, 6)}


def forced_solution(instances: problem.Instance, seed: int) -> problem.Solution:
    """A fixed legal solution: a random permutation of the real areas, random modes."""
    rng = np.random.default_rng(seed)
    b, n = instances.half_sizes.shape
    real = np.asarray(instances.num_areas)
    area = np.full((b, n), -1, np.int32)
    for i in range(b):
        area[i, : real[i]] = rng.permutation(real[i])
    corner = np.where(area >= 0, rng.integers(0, 4, (b, n)), -1).astype(np.int32)
    pattern = np.where(area >= 0, rng.integers(0, 2, (b, n)), -1).astype(np.int32)
    m = np.asarray(instances.num_agents)[:, None]
    agent = np.where(area >= 0, np.arange(n)[None] % m, -1).astype(np.int32)
    return problem.Solution(*(jnp.asarray(x) for x in (agent, area, corner, pattern)))


def record(out: dict, prefix: str, variables, config, instances, train_too: bool) -> None:
    key = jax.random.PRNGKey(3)
    forced = forced_solution(instances, 11)
    runs = {
        "greedy": lambda v, train: decoding.rollout(v, config, instances, greedy=True, train=train),
        "sample": lambda v, train: decoding.rollout(v, config, instances, key, train=train),
        "forced": lambda v, train: decoding.rollout(v, config, instances, actions=forced, train=train),
    }
    out[f"{prefix}/forced_area"] = np.asarray(forced.area)
    out[f"{prefix}/forced_corner"] = np.asarray(forced.corner)
    out[f"{prefix}/forced_pattern"] = np.asarray(forced.pattern)
    for mode in (False, True) if train_too else (False,):
        tag = "train" if mode else "eval"
        for name, run in runs.items():
            res = jax.jit(lambda v: run(v, mode))(variables)
            for field in ("area", "corner", "pattern"):
                out[f"{prefix}/{tag}/{name}/{field}"] = np.asarray(getattr(res.solution, field))
            out[f"{prefix}/{tag}/{name}/step_logp"] = np.asarray(res.step_logp)
            out[f"{prefix}/{tag}/{name}/step_entropy"] = np.asarray(res.step_entropy)
            out[f"{prefix}/{tag}/{name}/cost"] = np.asarray(res.cost)
            if mode and name in ("sample", "forced"):
                def total(params):
                    v = {"params": params, "batch_stats": variables["batch_stats"]}
                    return jnp.sum(run(v, True).logp)
                grads = jax.jit(jax.grad(total))(variables["params"])
                for path, g in flatten_dict(grads, sep="/").items():
                    out[f"{prefix}/{tag}/{name}/grad/{path}"] = np.asarray(g)


def main(path: str) -> None:
    out: dict[str, np.ndarray] = {}
    shipped, shipped_config = inference.load_model(STAGE2_MODEL)
    paper = init_params(jax.random.PRNGKey(0), PAPER_SMALL, maps()["m8_n72"])
    for name, instances in maps().items():
        for field in ("agents", "centers", "half_sizes", "return_to_start", "area_mask", "agent_mask"):
            out[f"maps/{name}/{field}"] = np.asarray(getattr(instances, field))
        record(out, f"shipped/{name}", shipped, shipped_config, instances, train_too=True)
        record(out, f"paper/{name}", paper, PAPER_SMALL, instances, train_too=True)
    np.savez_compressed(path, **out)
    print(f"wrote {len(out)} arrays to {path}")


if __name__ == "__main__":
    main(sys.argv[1])
