"""A method's plan as a policy of observations: :class:`ModelPolicy`.

The observations are those of :mod:`armata_jax.gym` (a dict of numpy values:
the map, ``position``, ``agent``, ``free``, ``step``, ``first``, ``last``,
``own``); ``armata_jax.gym.ModelPolicy`` is this class. It needs no
gymnasium: any loop that builds those dicts can call it (one without
``ready`` or ``objective`` means every agent free at 0, under ``"sum"``).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from armata_jax import checks, decoding, env, inference, pipeline, problem
from armata_jax.problem import Instance

# An observation's positions are on the plan when within this of the plan's
# own (both float32, from the same steps).
POSITION_ATOL = 1e-5


@functools.partial(jax.jit, static_argnames="config")
def _fold(variables, *, config):
    return decoding.fold(variables, config)


@functools.partial(jax.jit, static_argnames="config")
def _encode(variables, folded, instance, *, config):
    return decoding.encode(variables, config, instance, folded)[0]


@functools.partial(jax.jit, static_argnames="config")
def _decide(variables, folded, cache, obs, *, config):
    action, _, _ = decoding.decide(variables, config, cache, obs, folded=folded)
    return jnp.stack([action.area, action.corner, action.pattern])


_trajectory = jax.jit(env.trajectory)


def _as_observation(obs: dict[str, Any]) -> env.Observation:
    """The ``env.Observation`` of one env's observation (not finished)."""
    return env.Observation(
        mask=np.asarray(obs["free"]).astype(bool),
        step=np.int32(obs["step"]),
        agent=np.int32(obs["agent"]),
        first=np.int32(obs["first"]),
        last=np.int32(obs["last"]),
        own=np.int32(obs["own"]),
        position=np.asarray(obs["position"], np.float32),
        done=np.bool_(False),
    )


@dataclasses.dataclass
class _Plan:
    """One map's plan: its (n, 3) ``actions`` (area, corner, pattern) in
    decision order, the observation before each (``seen``, host arrays with
    a leading axis n), and the map's encoding once a decision off the plan
    asks for it (by the model of the map's objective)."""

    instance: Instance
    actions: np.ndarray
    seen: env.Observation
    encoded: Any = None

    def follows(self, obs: env.Observation) -> bool:
        """Whether ``obs`` is the one the plan's decisions before its step
        lead to: the same free areas, agent, first, latest and own areas, and
        positions."""
        seen = jax.tree_util.tree_map(lambda x: x[int(obs.step)], self.seen)
        return (np.array_equal(seen.mask, obs.mask)
                and all(int(getattr(seen, f)) == int(getattr(obs, f)) for f in ("agent", "first", "last", "own"))
                and np.allclose(seen.position, obs.position, rtol=0.0, atol=POSITION_ATOL))


class ModelPolicy:
    """A method's plan of the map, decision by decision, from an observation alone.

    ``policy(obs)`` rebuilds the map (with the observation's ``swath``,
    ``return_to_start``, ``ready`` and ``objective``), plans all of it once
    with ``pipeline.solve(method)`` under the map's objective
    (the latest ``cache_size`` maps are kept, keyed on their bytes) and
    returns the plan's decision at the observation's step as an int64 array
    (3,) when the observation is on the plan: the one the plan's decisions so
    far lead to (the same free areas, agent, first, latest and own areas, and
    positions). So an episode of these is the plan, and its cost the plan's.
    An observation off the plan (other actions led to it) gets the model's
    greedy decision there (``decoding.decide``, eval mode): the rule the
    default method, ``greedy+raw``, plans by. A batch of observations (from
    :class:`armata_jax.gym.ArmataVectorEnv`) gives (num_envs, 3), zeros for finished envs
    (their next action is ignored).

    Args:
      checkpoint: a model directory (``inference.save_model``), for maps of
        either objective; None: the shipped model of each map's objective
        (``inference.load_model(objective=...)``, loaded when a map of it
        first needs a model).
        ``variables`` and ``config`` are the checkpoint's, or the shipped
        ``"sum"`` model's.
      method: a method string of :mod:`armata_jax.pipeline` (default
        ``greedy+raw``: the network's greedy decisions, corners and patterns
        its own; e.g. ``augment:8``, ``sample:16`` drawn with ``PRNGKey(0)``,
        ``greedy+refine``).
      cache_size: the maps whose plans are kept.
    """

    def __init__(self, checkpoint: str | os.PathLike | None = None, *, method: str = "greedy+raw",
                 cache_size: int = 16) -> None:
        self.method = pipeline.parse_method(method)
        self.variables, self.config = inference.shipped() if checkpoint is None else inference.load_model(checkpoint)
        self._cache_size = checks.positive_int("cache_size", cache_size)
        self._shipped = checkpoint is None
        # By objective: the model, and its folded variables once a decision off a plan needs them.
        self._models: dict[str, tuple[Any, Any]] = {"sum": (self.variables, self.config)}
        self._folded: dict[str, Any] = {}
        self._caches: collections.OrderedDict[tuple, _Plan] = collections.OrderedDict()

    def _model(self, objective: str) -> tuple[Any, Any]:
        """``(variables, config)`` for maps of ``objective``."""
        if objective not in self._models:
            self._models[objective] = inference.shipped(objective) if self._shipped else self._models["sum"]
        return self._models[objective]

    def __call__(self, obs: dict[str, Any]) -> np.ndarray:
        if np.ndim(obs["half_sizes"]) == 2:
            rows = [{k: np.asarray(v)[i] for k, v in obs.items()} for i in range(len(obs["half_sizes"]))]
            return np.stack([self(row) if int(row["step"]) < row["free"].shape[0] else np.zeros(3, np.int64)
                             for row in rows])
        n = np.shape(obs["free"])[0]
        step = int(obs["step"])
        if step >= n:
            raise ValueError(f"no decision left: the episode has terminated (step {step} of {n})")
        plan, observation = self._plan(obs), _as_observation(obs)
        if plan.follows(observation):
            return plan.actions[step].copy()
        return self._decide(plan, observation)

    def _decide(self, plan: _Plan, observation: env.Observation) -> np.ndarray:
        """The model's greedy decision at ``observation`` of ``plan``'s map."""
        objective = plan.instance.objective
        variables, config = self._model(objective)
        if objective not in self._folded:
            self._folded[objective] = _fold(variables, config=config)
        folded = self._folded[objective]
        if plan.encoded is None:
            plan.encoded = _encode(variables, folded, plan.instance, config=config)
        action = _decide(variables, folded, plan.encoded, observation, config=config)
        return np.asarray(action, np.int64)

    def _plan(self, obs: dict[str, Any]) -> _Plan:
        arrays = [np.asarray(obs[k], np.float32) for k in ("agents", "centers", "half_sizes", "swath", "homes")]
        arrays.append(np.asarray(obs["ready"], np.float32) if "ready" in obs
                      else np.zeros(arrays[0].shape[:1], np.float32))
        rts = bool(obs["return_to_start"])
        objective = problem.OBJECTIVES[int(obs["objective"])] if "objective" in obs else "sum"
        key = (rts, objective) + tuple((a.shape, a.tobytes()) for a in arrays)
        if key in self._caches:
            self._caches.move_to_end(key)
            return self._caches[key]
        instance = problem.make_instance(*arrays[:3], swath=float(arrays[3]), return_to_start=rts, homes=arrays[4],
                                         ready=arrays[5], objective=objective)
        model = self._model(objective) if self.method.kind == "model" else None
        solved = pipeline.solve(self.method, jax.tree_util.tree_map(lambda x: x[None], instance), model=model,
                                bucket=True)
        sol = jax.device_get(solved.solution)
        actions = np.stack([sol.area[0], sol.corner[0], sol.pattern[0]], axis=1).astype(np.int64)
        seen = _trajectory(instance, env.Action(*jnp.asarray(actions.T, jnp.int32)))
        plan = _Plan(instance, actions, jax.device_get(seen))
        self._caches[key] = plan
        if len(self._caches) > self._cache_size:
            self._caches.popitem(last=False)
        return plan


__all__ = ["ModelPolicy"]
