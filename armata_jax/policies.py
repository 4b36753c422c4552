"""Two simple policies through the environment: the floor a learned model must beat.

- ``random``: an area uniformly among the free ones, then a corner and a pattern
  uniformly.
- ``nearest`` (nearest entry): the free area corner closest to the agent's current
  position; then the pattern whose exit is closest to a target: the agent's home
  if this is its last area and ``return_to_start`` holds, otherwise the centroid
  of the areas still free after this one. Ties go to the lowest index.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from armata_jax import env, problem
from armata_jax.problem import Instance
from armata_jax.rollout import Policy, rollout


def random_policy(state: env.State, key: jax.Array) -> env.Action:
    """Uniform over legal actions of the current agent."""
    k_area, k_corner, k_pattern = jax.random.split(key, 3)
    mask = env.action_mask(state)
    area = jax.random.categorical(k_area, jnp.where(mask, 0.0, -jnp.inf))
    corner = jax.random.randint(k_corner, (), 0, problem.NUM_CORNERS)
    pattern = jax.random.randint(k_pattern, (), 0, problem.NUM_PATTERNS)
    return env.Action(area.astype(jnp.int32), corner, pattern)


def nearest_policy(state: env.State, key: jax.Array) -> env.Action:
    """Nearest free entry corner, then the pattern exiting nearest the next target."""
    del key
    inst = state.instance
    a = state.current_agent
    mask = env.action_mask(state)
    table = problem.mode_table(inst)  # entry, exit: (N, 4, 2, 2)
    dist = problem.distance(state.position[a], table.entry[:, :, 0])  # (N, 4)
    dist = jnp.where(mask[:, None], dist, jnp.inf)
    flat = jnp.argmin(dist.reshape(-1))
    area, corner = flat // problem.NUM_CORNERS, flat % problem.NUM_CORNERS

    remaining = mask.at[area].set(False)
    centroid, _ = problem.free_centroid(inst.centers, remaining)
    go_home = inst.return_to_start & problem.is_last_of_agent(state.step, inst.num_areas, inst.num_agents)
    target = jnp.where(go_home, inst.homes[a], centroid)
    exit_dist = problem.distance(table.exit[area, corner], target)  # (2,)
    pattern = jnp.where(go_home | remaining.any(), jnp.argmin(exit_dist), 0)
    return env.Action(area.astype(jnp.int32), corner.astype(jnp.int32), pattern.astype(jnp.int32))


POLICIES: dict[str, Policy] = {"random": random_policy, "nearest": nearest_policy}


def get_policy(name: str) -> Policy:
    """The policy called ``name``; ``ValueError`` listing the choices otherwise."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; choose one of {sorted(POLICIES)}")
    return POLICIES[name]


@jax.jit(static_argnames="policy")
def _solve(instances: Instance, policy: Policy, key: jax.Array) -> problem.Solution:
    keys = jax.random.split(key, instances.half_sizes.shape[0])
    finals = jax.vmap(lambda inst, k: rollout(inst, policy, k))(instances, keys)
    return jax.vmap(env.solution)(finals)


def solve_batch(instances: Instance, policy: str, key: jax.Array) -> problem.Solution:
    """Solve a batch of instances (leading dim B) with the named policy."""
    return _solve(instances, get_policy(policy), key)
