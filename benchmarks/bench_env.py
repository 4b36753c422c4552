"""Environment and generator speed on this machine.

    python benchmarks/bench_env.py

Prints environment steps per second for a batch of 1024 (8, 72) instances
stepped to completion in one jitted ``lax.scan`` (raw ``env.step`` replaying
fixed legal actions, and the random and greedy policies, which add their own
work), and the time to generate the 1280-instance (12, 180) test set.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import timed  # noqa: E402

from armata_jax import env, generator, policies  # noqa: E402
from armata_jax.rollout import rollout  # noqa: E402


def replay(instance, actions):
    def body(state, action):
        return env.step(state, action), None

    final, _ = jax.lax.scan(body, env.reset(instance), actions)
    return final.agent_cost


def main() -> None:
    batch, m, n = 1024, 8, 72
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {jax.device_count()} device(s)")
    insts = generator.generate_batch(jax.random.PRNGKey(0), m, n, batch)
    steps = batch * n

    order = jax.vmap(lambda k: jax.random.permutation(k, n))(jax.random.split(jax.random.PRNGKey(1), batch))
    actions = env.Action(
        area=order.astype(jnp.int32),
        corner=jnp.zeros((batch, n), jnp.int32),
        pattern=jnp.ones((batch, n), jnp.int32),
    )
    fn = jax.jit(jax.vmap(replay))
    run = timed(fn, insts, actions, repeats=3)
    c, t = run.compile_seconds, run.seconds
    print(f"env.step replay     ({batch} x ({m},{n})): {steps / t:12,.0f} steps/s  ({t*1e3:.1f} ms per batch, compile {c:.1f} s)")

    for name in ("random", "nearest"):
        policy = policies.get_policy(name)
        fn = jax.jit(jax.vmap(lambda i, k: rollout(i, policy, k).agent_cost))
        keys = jax.random.split(jax.random.PRNGKey(2), batch)
        run = timed(fn, insts, keys, repeats=3)
        c, t = run.compile_seconds, run.seconds
        print(f"{name:7s} policy      ({batch} x ({m},{n})): {steps / t:12,.0f} steps/s  ({t*1e3:.1f} ms per batch, compile {c:.1f} s)")

    spec = generator.TEST_SETS["m12_n180"]
    run = timed(lambda: generator.make_test_set(spec.name))
    print(f"test set {spec.name} ({spec.count} instances): {run.compile_seconds:.2f} s first call (with compile), "
          f"{run.seconds:.2f} s after")


if __name__ == "__main__":
    main()
