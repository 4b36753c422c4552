"""Episodes as one ``lax.scan`` over the decisions, for any policy.

A policy is a pure function ``(state, key) -> Action`` that only picks legal
actions (areas from :func:`armata_jax.env.action_mask`).
"""

from __future__ import annotations

from typing import Callable

import jax

from armata_jax import env
from armata_jax.problem import Instance

Policy = Callable[[env.State, jax.Array], env.Action]


def rollout(instance: Instance, policy: Policy, key: jax.Array) -> env.State:
    """Run ``policy`` from ``reset(instance)`` to the end; returns the final state.

    The scan runs over the padded number of areas; steps after ``done`` are the
    identity, so padding does not change the result.
    """

    def body(state, step_key):
        return env.step(state, policy(state, step_key)), None

    keys = jax.random.split(key, env.num_steps(instance))
    final, _ = jax.lax.scan(body, env.reset(instance), keys)
    return final
