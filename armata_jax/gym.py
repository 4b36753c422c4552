"""Gymnasium environments over :mod:`armata_jax.env` (optional: ``gymnasium>=1.1``).

- :class:`ArmataEnv`: one map per episode, ``n`` steps, one decision each:
  the action ``(area, corner, pattern)`` of ``MultiDiscrete([n, 4, 2])`` for
  agent ``step mod m`` (PROBLEM.md's round-robin order). The reward follows
  the map's objective (the constructor's ``objective``):

  - ``"sum"``: minus the decision's cost (``env.step_cost``: the flight to
    the entry corner, the scan, and the flight home at an agent's last area
    when ``return_to_start``), so an episode's return is minus the
    solution's total cost, less what no action changes: the flights home of
    agents with no area, reset's ``info["cost"]`` (0 unless ``n < m`` and
    homes apart).
  - ``"makespan"``: minus the decision's increase of ``env.objective_cost``
    (the makespan, each agent's ``ready`` counted, plus
    ``env.MAKESPAN_TIE_WEIGHT`` times the total), taking it as 0 before the
    first decision, so an episode's return is exactly minus
    ``env.objective_cost`` of the final state.

  ``terminated`` after the ``n``-th decision; never ``truncated``. An
  illegal action (area taken, or a value out of range) raises
  ``ValueError``; a step after the last one raises
  ``gymnasium.error.ResetNeeded`` (call ``reset``).
- :class:`ArmataVectorEnv`: ``num_envs`` of them in one ``jax.vmap``, with
  gymnasium's next-step autoreset.
- :class:`ModelPolicy` (from :mod:`armata_jax.model_policy`): a method's plan
  (by default the trained model's greedy decisions), decision by decision,
  from an observation.

Maps come from ``generator.generate`` with a key drawn from ``env.np_random``
(so ``reset(seed=s)`` is reproducible), or are the ``instance=`` given to the
constructor or to ``reset(options={"instance": ...})`` (validated by
``io.validate_instances``; the map carries its own ``swath``,
``return_to_start``, homes, ``ready`` and objective). An environment has one
objective (``objective=``; None: the constructor's instance's, else
``"sum"``): generated maps get it, and a given map of another objective is
refused (``ValueError``).

A mid-mission state (agents where they are free, their homes, the areas
left: PROBLEM.md's Replanning) is a map too: ``reset(options={"mid_mission":
cut})`` with ``cut = replan.split(map, plan, T, arrived)`` starts an episode
on ``cut.instance`` (whose ``m, n`` must be the environment's) and reports
``info["executed_cost"]``, what the agents flew before ``T``: the mission's
cost is that plus the episode's cost. Under ``"makespan"`` the cut's
``ready`` is on the mission's clock.

Observation, a dict of numpy values: ``agents`` (m, 2) the starts, ``homes``
(m, 2), ``centers`` (n, 2), ``half_sizes`` (n,), ``swath`` (),
``return_to_start`` (0/1), ``ready`` (m,) and ``objective`` (its index in
``problem.OBJECTIVES``): the map;
``position`` (m, 2): each agent's current position; ``agent``: the agent to
move (``step mod m``); ``free`` (n,) int8: areas still free; ``step``:
decisions made; ``first``, ``last``: the tour's first and latest area,
``own``: the moving agent's latest area (-1 if none). Coordinate boxes are
``[0, 1]`` widened by :data:`COORDINATE_SLACK`, the border slack of valid maps
(``io.GEOMETRY_TOLERANCE`` plus float32 rounding); ``swath`` is in ``(0, 1]``
(a wider sensor is refused: it covers any area in two lanes anyway);
``ready`` is in ``[0, MAX_READY]`` (float32's largest).
``info["action_mask"]`` (n,) int8 marks the legal areas; ``info["cost"]`` is
the total cost so far and ``info["makespan"]`` the makespan so far
(``env.makespan``: the latest of ``ready`` plus tour so far), under either
objective. ``env.unwrapped.instance`` and ``.solution`` give the
map and the decisions so far (``problem`` structures).

A random legal policy passes ``MultiDiscrete.sample`` one int8 mask per
component (area, corner, pattern), 1 where a value may be drawn::

    import numpy as np
    from armata_jax.gym import ArmataEnv

    env = ArmataEnv(num_agents=3, num_areas=8)
    env.action_space.seed(0)
    obs, info = env.reset(seed=0)
    terminated, total = False, 0.0
    while not terminated:
        mask = (info["action_mask"], np.ones(4, np.int8), np.ones(2, np.int8))
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample(mask=mask))
        total -= reward
    print(total, info["cost"])  # the solution's total cost, twice

An episode with the shipped model, greedy (what ``armata solve --raw-modes`` reports)::

    from armata_jax.gym import ArmataEnv, ModelPolicy

    env, policy = ArmataEnv(num_agents=5, num_areas=40), ModelPolicy()
    obs, info = env.reset(seed=0)
    terminated = False
    while not terminated:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
    print(info["cost"])

Importing this module registers :data:`ENV_ID` (``gymnasium.make(ENV_ID, ...)``,
``gymnasium.make_vec(ENV_ID, num_envs, vectorization_mode="vector_entry_point")``).
"""

from __future__ import annotations

from typing import Any

try:
    import gymnasium
except ImportError as e:  # the gym extra
    from armata_jax.checks import missing

    raise missing("gymnasium", "gym", "armata_jax.gym") from e
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from armata_jax import checks, env, generator, io, plot, problem
from armata_jax.model_policy import ModelPolicy  # its home needs no gymnasium; re-exported for gym's users
from armata_jax.problem import Instance, Solution

ENV_ID = "armata_jax/Armata-v0"
DEFAULT_NUM_AGENTS = 5
DEFAULT_NUM_AREAS = 40
# Valid maps reach up to io.GEOMETRY_TOLERANCE past the unit square's border
# (float32 rounding of c +- r adds ~1e-7): the coordinate boxes allow that much.
COORDINATE_SLACK = 1e-5
MAX_SWATH = 1.0
# A ready time has no bound but finiteness; gymnasium warns of an infinite Box bound.
MAX_READY = float(np.finfo(np.float32).max)
_RENDER_SIZE = 512


# ----------------------------------------------------------------- jitted steps
# One set of programs, vmapped over an env axis: ArmataEnv runs them with one env.


def _figures(state: env.State):
    """``(makespan, objective cost)`` of ``state``: what the info and the makespan reward read."""
    return env.makespan(state), env.objective_cost(state)


def _start(instance: Instance):
    state = env.reset(instance)
    return state, env.observation(state), _figures(state)


def _advance(state: env.State, action: env.Action):
    cost = env.step_cost(state, action)
    new = env.step(state, action)
    return new, cost, env.total_cost(new), env.observation(new), _figures(new)


def _advance_or_restart(state: env.State, action: env.Action, restart: jax.Array, fresh: Instance):
    """``_advance``, or where ``restart`` the reset state of ``fresh`` (cost 0)."""
    new, cost, _, _, _ = _advance(state, action)
    new = jax.tree_util.tree_map(lambda a, b: jnp.where(restart, a, b), env.reset(fresh), new)
    return new, jnp.where(restart, 0.0, cost), env.total_cost(new), env.observation(new), _figures(new)


def _restart(state: env.State, restart: jax.Array, fresh: Instance):
    new = jax.tree_util.tree_map(lambda a, b: jnp.where(restart, a, b), env.reset(fresh), state)
    return new, env.observation(new), _figures(new)


def _generate(key, swath, return_to_start, num_agents, num_areas):
    return generator.generate_with_status(key, num_agents, num_areas, swath, return_to_start)


_vstart = jax.jit(jax.vmap(_start))
_vadvance = jax.jit(jax.vmap(_advance))
_vadvance_or_restart = jax.jit(jax.vmap(_advance_or_restart))
_vrestart = jax.jit(jax.vmap(_restart))
_vgenerate = jax.jit(jax.vmap(_generate, in_axes=(0, None, None, None, None)), static_argnums=(3, 4))
_vsolution = jax.jit(jax.vmap(env.solution))


# ------------------------------------------------------------- shared helpers


def _map_key(rng: np.random.Generator) -> jax.Array:
    """A JAX key from 64 random bits of ``rng`` (``PRNGKey(int)`` would keep 32)."""
    return jax.random.wrap_key_data(rng.integers(0, 2**32, size=2, dtype=np.uint32), impl="threefry2x32")


def _check_swath(swath: Any) -> float:
    value = checks.positive_number("swath", swath)
    if value > MAX_SWATH:
        raise ValueError(f"swath must be <= {MAX_SWATH} (the map's width), got {swath!r}")
    return value


def _check_instance(instance: Any, num_agents: int | None, num_areas: int | None, what: str,
                    objective: str | None = None) -> Instance:
    """``instance`` as a float32 unpadded Instance, or ``ValueError`` (also when
    ``objective`` is given and is not the instance's)."""
    if not isinstance(instance, Instance):
        raise ValueError(f"{what} must be a problem.Instance, got {type(instance).__name__}")
    half = np.asarray(instance.half_sizes)
    if half.ndim != 1:
        raise ValueError(f"{what} must be one unbatched instance (half_sizes (n,)), got half_sizes {half.shape}")
    if not (np.all(np.asarray(instance.area_mask)) and np.all(np.asarray(instance.agent_mask))):
        raise ValueError(f"{what} is padded (a mask is False); pass the unpadded instance")
    agents, centers = np.asarray(instance.agents), np.asarray(instance.centers)
    homes, ready = np.asarray(instance.homes), np.asarray(instance.ready)
    swath, rts = np.asarray(instance.swath), np.asarray(instance.return_to_start)
    try:
        io.validate_instances(agents, centers, half, swath, rts, homes, ready, instance.objective)
    except io.InvalidInputError as e:
        raise ValueError(f"{what}: {e}") from None
    _check_swath(float(swath))
    m, n = agents.shape[0], half.shape[0]
    if (num_agents is not None and m != num_agents) or (num_areas is not None and n != num_areas):
        raise ValueError(f"{what} has m={m}, n={n}; this environment has m={num_agents}, n={num_areas}")
    if objective is not None and instance.objective != objective:
        raise ValueError(f"{what} has objective {instance.objective!r}; this environment's is {objective!r} "
                         f"(its constructor's objective= sets it)")
    return problem.make_instance(agents.astype(np.float32), centers.astype(np.float32),
                                 half.astype(np.float32), float(swath), bool(rts),
                                 homes=homes.astype(np.float32), ready=ready.astype(np.float32),
                                 objective=instance.objective)


def _resolve(num_agents, num_areas, instance, swath, return_to_start, objective):
    """``(m, n, swath, return_to_start, objective, fixed instance or None)`` of the constructor arguments."""
    if num_agents is not None:
        num_agents = checks.positive_int("num_agents", num_agents)
    if num_areas is not None:
        num_areas = checks.positive_int("num_areas", num_areas)
    if swath is not None:
        swath = _check_swath(swath)
    if return_to_start is not None and not isinstance(return_to_start, (bool, np.bool_)):
        raise ValueError(f"return_to_start must be a bool, got {return_to_start!r}")
    if objective is not None:
        problem.check_objective(objective)
    if instance is None:
        return (DEFAULT_NUM_AGENTS if num_agents is None else num_agents,
                DEFAULT_NUM_AREAS if num_areas is None else num_areas,
                problem.DEFAULT_SWATH if swath is None else swath,
                True if return_to_start is None else bool(return_to_start),
                "sum" if objective is None else objective, None)
    fixed = _check_instance(instance, num_agents, num_areas, "instance")
    map_swath, map_rts = float(fixed.swath), bool(fixed.return_to_start)
    if swath is not None and np.float32(swath) != np.float32(map_swath):
        raise ValueError(f"swath={swath} conflicts with the instance's swath {map_swath}")
    if return_to_start is not None and bool(return_to_start) != map_rts:
        raise ValueError(f"return_to_start={return_to_start} conflicts with the instance's {map_rts}")
    if objective is not None and objective != fixed.objective:
        raise ValueError(f"objective={objective!r} conflicts with the instance's {fixed.objective!r}")
    return fixed.agents.shape[0], fixed.half_sizes.shape[0], map_swath, map_rts, fixed.objective, fixed


def _check_render_mode(render_mode: str | None) -> str | None:
    if render_mode is not None and render_mode not in ("rgb_array",):
        raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
    return render_mode


def _check_options(options: dict[str, Any] | None, allowed: tuple[str, ...]) -> dict[str, Any]:
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"options must be a dict, got {type(options).__name__}")
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown}; known: {list(allowed)}")
    return options


def observation_space(num_agents: int, num_areas: int) -> spaces.Dict:
    """The observation space of :class:`ArmataEnv` for ``m`` agents and ``n`` areas."""
    m, n = num_agents, num_areas
    lo, hi = -COORDINATE_SLACK, 1.0 + COORDINATE_SLACK
    box = lambda shape, low, high: spaces.Box(low, high, shape, np.float32)
    index = lambda: spaces.Discrete(n + 1, start=-1)
    return spaces.Dict({
        "agents": box((m, 2), lo, hi),
        "homes": box((m, 2), lo, hi),
        "centers": box((n, 2), lo, hi),
        "half_sizes": box((n,), 0.0, 0.5 + COORDINATE_SLACK),
        "swath": box((), 0.0, MAX_SWATH),
        "return_to_start": spaces.Discrete(2),
        "ready": box((m,), 0.0, MAX_READY),
        "objective": spaces.Discrete(len(problem.OBJECTIVES)),
        "position": box((m, 2), lo, hi),
        "agent": spaces.Discrete(m),
        "free": spaces.MultiBinary(n),
        "step": spaces.Discrete(n + 1),
        "first": index(),
        "last": index(),
        "own": index(),
    })


def action_space(num_areas: int) -> spaces.MultiDiscrete:
    """The action space: ``MultiDiscrete([n, 4, 2])`` = (area, corner, pattern)."""
    return spaces.MultiDiscrete([num_areas, problem.NUM_CORNERS, problem.NUM_PATTERNS])


def _observation(space: spaces.Dict, instance: Instance, obs: env.Observation) -> dict[str, Any]:
    """The observation dict of host arrays (one env, or a leading env axis);
    every value a new array, in the space's dtypes (Discrete: np.int64 scalars)."""
    as_int = lambda x: np.array(x, np.int64)[()]  # 0-d -> np.int64 scalar
    values = {
        "agents": instance.agents, "homes": instance.homes, "centers": instance.centers,
        "half_sizes": instance.half_sizes,
        "swath": instance.swath, "return_to_start": as_int(instance.return_to_start),
        "ready": instance.ready,
        "objective": as_int(np.full(np.shape(instance.swath), problem.OBJECTIVES.index(instance.objective))),
        "position": obs.position, "agent": as_int(obs.agent), "free": obs.mask,
        "step": as_int(obs.step), "first": as_int(obs.first), "last": as_int(obs.last),
        "own": as_int(obs.own),
    }
    out = {}
    for key, sub in space.spaces.items():
        value = values[key]
        out[key] = value if isinstance(value, np.integer) else np.array(value, sub.dtype)
    return out


def _reading(space: spaces.Dict, host_map: Instance, obs: env.Observation, total: Any, span: Any):
    """``(observation dict, info)`` after a reset or a step."""
    info = {"action_mask": np.asarray(obs.mask).astype(np.int8), "cost": total, "makespan": span}
    return _observation(space, host_map, obs), info


def _parse_action(action: Any) -> tuple[int, int, int]:
    a = np.asarray(action)
    if a.shape != (3,) or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"an action is 3 integers (area, corner, pattern), got {action!r}")
    return int(a[0]), int(a[1]), int(a[2])


def _illegal(action: tuple[int, int, int], free: np.ndarray) -> str | None:
    """Why ``action`` is illegal given the free areas, or None."""
    area, corner, pattern = action
    n = free.shape[0]
    if not 0 <= area < n:
        return f"area {area} is out of range 0..{n - 1}"
    if not 0 <= corner < problem.NUM_CORNERS:
        return f"corner {corner} is out of range 0..{problem.NUM_CORNERS - 1}"
    if not 0 <= pattern < problem.NUM_PATTERNS:
        return f"pattern {pattern} is out of range 0..{problem.NUM_PATTERNS - 1}"
    if not free[area]:
        return f"area {area} is already taken"
    return None


def _as_action(actions: np.ndarray) -> env.Action:
    actions = np.asarray(actions, np.int32)
    return env.Action(actions[..., 0], actions[..., 1], actions[..., 2])


def _no_generation_failure(ok: Any, m: int, n: int) -> None:
    if not np.all(np.asarray(ok)):
        raise RuntimeError(
            f"map generation failed for m={m}, n={n}: an area or agent was rejected "
            f"{generator.MAX_TRIES} times in a row (the map is too crowded)")


def _mid_mission(cut: Any) -> tuple[Instance, float]:
    """``(instance, executed cost)`` of a ``replan.Split``, or ``ValueError``."""
    from armata_jax import replan

    if not isinstance(cut, replan.Split):
        raise ValueError(f'options["mid_mission"] must be a replan.Split (replan.split(...)), got {type(cut).__name__}')
    if cut.num_left == 0:
        raise ValueError('options["mid_mission"] leaves no area to plan')
    return cut.instance, cut.executed_cost


def _after_reset(state: Any, what: str) -> Any:
    """``state``, or ``ResetNeeded`` (``what`` exists only after ``reset()``)."""
    if state is None:
        raise gymnasium.error.ResetNeeded(f"{what} before reset()")
    return state


def _can_render(render_mode: str | None, state: Any) -> bool:
    """False (with gymnasium's warning) without a render mode; ``ResetNeeded`` before reset."""
    if render_mode is None:
        gymnasium.logger.warn("render() without a render_mode; pass render_mode='rgb_array'")
        return False
    _after_reset(state, "nothing to render")
    return True


# ------------------------------------------------------------------- the core


def _take(tree: Any, i: int) -> Any:
    return jax.tree_util.tree_map(lambda x: x[i], tree)


class _Episodes:
    """``num_envs`` episodes in one ``jax.vmap``: their states, the maps they
    start on, and the check of actions against each env's free areas, written
    once for :class:`ArmataEnv` and :class:`ArmataVectorEnv`.

    ``single``: :class:`ArmataEnv`'s one env, whose action is one
    ``(area, corner, pattern)`` and whose messages name no env."""

    def __init__(self, num_envs: int, num_agents: int, num_areas: int, swath: float, return_to_start: bool,
                 objective: str, fixed: Instance | None, single: bool) -> None:
        self.num_envs, self.num_agents, self.num_areas = num_envs, num_agents, num_areas
        self.swath, self.return_to_start, self.objective, self.fixed = swath, return_to_start, objective, fixed
        self.single = single
        self.states: env.State | None = None
        self.host_maps: Instance | None = None  # the maps on the host, for observations and render
        self.free = np.zeros((num_envs, num_areas), bool)
        self.step = np.zeros(num_envs, np.int64)
        # Under "makespan", each env's env.objective_cost after its latest decision
        # (0 before the first): a reward is its increase, so a return telescopes to it.
        self.so_far = np.zeros(num_envs, np.float64)

    def maps(self, rngs: list[np.random.Generator | None], which: np.ndarray, given: Instance | None) -> Instance:
        """(num_envs,) maps: ``given`` (one map, or one per env), the fixed one,
        or generated from ``rngs`` for the envs in ``which`` (those generators
        advance; the other rows are placeholders)."""
        given = self.fixed if given is None else given
        if given is not None:
            if given.half_sizes.ndim == 1:
                given = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (self.num_envs,) + x.shape), given)
            return given
        dummy = np.zeros(2, np.uint32)
        keys = jnp.stack([_map_key(rngs[i]) if which[i] else jax.random.wrap_key_data(dummy, impl="threefry2x32")
                          for i in range(self.num_envs)])
        maps, ok = _vgenerate(keys, np.float32(self.swath), np.bool_(self.return_to_start),
                              self.num_agents, self.num_areas)
        _no_generation_failure(np.asarray(ok)[which], self.num_agents, self.num_areas)
        return problem.with_objective(maps, self.objective)

    def start(self, fresh: Instance, which: np.ndarray) -> tuple[env.Observation, np.ndarray, np.ndarray]:
        """Start the envs of ``which`` on their rows of ``fresh``; the host
        observation, (num_envs,) costs so far (a reset's: the flights of
        agents with no area, ``env.reset``) and makespans so far."""
        if self.states is None or which.all():
            self.states, obs, figures = _vstart(fresh)
        else:
            self.states, obs, figures = _vrestart(self.states, jnp.asarray(which), fresh)
        agent_cost, obs, (span, _) = jax.device_get((self.states.agent_cost, obs, figures))
        self.so_far[which] = 0.0
        return (self._read(obs, new_maps=True), np.sum(np.asarray(agent_cost, np.float64), axis=-1),
                np.asarray(span, np.float64))

    def check(self, actions: Any, skip: np.ndarray) -> np.ndarray:
        """``actions`` as (num_envs, 3) integers, each legal in its env but those
        of ``skip``; ``ResetNeeded`` before a reset, ``ValueError`` otherwise."""
        if self.states is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        acts = np.array([_parse_action(actions)]) if self.single else np.asarray(actions)
        if acts.shape != (self.num_envs, 3) or not np.issubdtype(acts.dtype, np.integer):
            raise ValueError(f"actions must be integers of shape ({self.num_envs}, 3), got {actions!r}")
        for i in np.flatnonzero(~skip):
            why = _illegal(tuple(int(x) for x in acts[i]), self.free[i])
            if why is not None:
                where = "" if self.single else f"env {i}: "
                raise ValueError(f"{where}illegal action {acts[i].tolist()} at decision {self.step[i]}: {why}")
        return acts

    def advance(self, acts: np.ndarray, restart: np.ndarray, rngs: list[np.random.Generator | None]):
        """One decision in every env (checked by :meth:`check`); the envs of
        ``restart`` start a new map instead (reward 0). Host ``(reward, total,
        makespan, obs)``: the reward minus the decision's cost under ``"sum"``,
        minus the increase of ``env.objective_cost`` under ``"makespan"``."""
        if restart.any():
            acts = np.where(restart[:, None], 0, acts)  # ignored; zeros keep the traced step in range
            fresh = self.maps(rngs, restart, None)
            self.states, cost, total, obs, figures = _vadvance_or_restart(
                self.states, _as_action(acts), jnp.asarray(restart), fresh)
        else:
            self.states, cost, total, obs, figures = _vadvance(self.states, _as_action(acts))
        cost, total, obs, (span, objective) = jax.device_get((cost, total, obs, figures))
        if self.objective == "sum":
            reward = -np.asarray(cost, np.float64)
        else:
            now = np.where(restart, 0.0, np.asarray(objective, np.float64))
            reward, self.so_far = self.so_far - now, now
            reward[restart] = 0.0
        return (reward, np.asarray(total, np.float64), np.asarray(span, np.float64),
                self._read(obs, restart.any()))

    def _read(self, obs: env.Observation, new_maps: bool) -> env.Observation:
        if new_maps:
            self.host_maps = jax.device_get(self.states.instance)
        self.free = np.asarray(obs.mask, bool)
        self.step = np.asarray(obs.step, np.int64)
        return obs

    def instances(self) -> Instance:
        return _after_reset(self.states, "no map").instance

    def solutions(self) -> Solution:
        return _vsolution(_after_reset(self.states, "no decisions"))


# -------------------------------------------------------------------- ArmataEnv


class ArmataEnv(gymnasium.Env):
    """ARMATA's decision process on one map per episode (see the module docstring).

    Args:
      num_agents, num_areas: ``m`` and ``n`` of the generated maps (default 5
        and 40); with ``instance``, the instance's (other values: ``ValueError``).
      instance: an unpadded, unbatched ``problem.Instance`` (e.g. from
        ``io.load_instance``) used by every episode; it carries its own swath
        and return_to_start (conflicting explicit values: ``ValueError``).
      swath, return_to_start: of the generated maps (default 0.01 and True).
      objective: ``"sum"`` or ``"makespan"``, of every episode's map (None:
        the instance's, else ``"sum"``); a map given to ``reset`` must have
        it (else ``ValueError``).
      render_mode: None or ``"rgb_array"`` (``render()`` draws the map and the
        decisions so far with ``plot.plan_image``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, num_agents: int | None = None, num_areas: int | None = None, *,
                 instance: Instance | None = None, swath: float | None = None,
                 return_to_start: bool | None = None, objective: str | None = None,
                 render_mode: str | None = None) -> None:
        self.num_agents, self.num_areas, self.swath, self.return_to_start, self.objective, fixed = _resolve(
            num_agents, num_areas, instance, swath, return_to_start, objective)
        self.render_mode = _check_render_mode(render_mode)
        self.observation_space = observation_space(self.num_agents, self.num_areas)
        self.action_space = action_space(self.num_areas)
        self._core = _Episodes(1, self.num_agents, self.num_areas, self.swath, self.return_to_start,
                               self.objective, fixed, single=True)
        self._done = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode: ``options={"instance": inst}`` sets its map (same m, n),
        ``{"mid_mission": cut}`` a mid-mission state (a ``replan.Split``; module
        docstring), else the constructor's instance, else a map generated from
        ``np_random``."""
        options = _check_options(options, ("instance", "mid_mission"))
        instance, executed = options.get("instance"), None
        if instance is not None and options.get("mid_mission") is not None:
            raise ValueError('reset options "instance" and "mid_mission" exclude each other')
        if options.get("mid_mission") is not None:
            instance, executed = _mid_mission(options["mid_mission"])
        if instance is not None:
            what = 'options["mid_mission"].instance' if executed is not None else 'options["instance"]'
            instance = _check_instance(instance, self.num_agents, self.num_areas, what, self.objective)
        super().reset(seed=seed)
        everyone = np.ones(1, bool)
        obs, total, span = self._core.start(self._core.maps([self.np_random], everyone, instance), everyone)
        observation, info = self._transition(obs, float(total[0]), float(span[0]))
        if executed is not None:
            info["executed_cost"] = executed
        return observation, info

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Apply ``(area, corner, pattern)``; the reward is the module docstring's."""
        if self._core.states is not None and self._done:
            raise gymnasium.error.ResetNeeded("the episode has terminated: call reset() before step()")
        acts = self._core.check(action, np.zeros(1, bool))
        reward, total, span, obs = self._core.advance(acts, np.zeros(1, bool), [self.np_random])
        observation, info = self._transition(obs, float(total[0]), float(span[0]))
        return observation, float(reward[0]), self._done, False, info

    def _transition(self, obs: env.Observation, total: float, span: float):
        obs = _take(obs, 0)
        self._done = bool(obs.done)
        return _reading(self.observation_space, _take(self._core.host_maps, 0), obs, total, span)

    @property
    def instance(self) -> Instance:
        """The current episode's map."""
        return _take(self._core.instances(), 0)

    @property
    def solution(self) -> Solution:
        """The decisions so far (rows of decisions not yet made hold -1)."""
        return _take(self._core.solutions(), 0)

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the map and the decisions so far, (512, 512, 3) uint8."""
        if not _can_render(self.render_mode, self._core.states):
            return None
        return plot.plan_image(_take(self._core.host_maps, 0), jax.device_get(self.solution), size=_RENDER_SIZE)


# -------------------------------------------------------------- ArmataVectorEnv


class ArmataVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` :class:`ArmataEnv` in one ``jax.vmap`` (next-step autoreset).

    The other arguments are :class:`ArmataEnv`'s. Env ``i`` draws its maps from
    its own generator: after ``reset(seed=s)`` it sees the maps of
    ``ArmataEnv(...).reset(seed=s + i)`` and of the resets after it (a list of
    seeds gives one per env). ``step(actions)`` takes (num_envs, 3); the step
    after an env terminates resets it and ignores its action (reward 0).
    ``reset(options=)``: ``"instance"`` (one map for every env, or a batch with
    a leading ``num_envs`` axis) and ``"reset_mask"`` (num_envs,) bool: reset
    only those envs, as ``gymnasium.vector.SyncVectorEnv`` does.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int, num_agents: int | None = None, num_areas: int | None = None, *,
                 instance: Instance | None = None, swath: float | None = None,
                 return_to_start: bool | None = None, objective: str | None = None,
                 render_mode: str | None = None) -> None:
        self.num_envs = checks.positive_int("num_envs", num_envs)
        self.num_agents, self.num_areas, self.swath, self.return_to_start, self.objective, fixed = _resolve(
            num_agents, num_areas, instance, swath, return_to_start, objective)
        self.render_mode = _check_render_mode(render_mode)
        self.single_observation_space = observation_space(self.num_agents, self.num_areas)
        self.single_action_space = action_space(self.num_areas)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._core = _Episodes(self.num_envs, self.num_agents, self.num_areas, self.swath, self.return_to_start,
                               self.objective, fixed, single=False)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, bool)

    def _seed(self, seed: int | list[int | None] | None, which: np.ndarray) -> None:
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        elif isinstance(seed, (list, tuple)) and len(seed) == self.num_envs:
            seeds = list(seed)
        else:
            raise ValueError(f"seed must be None, an int or a list of {self.num_envs} seeds, got {seed!r}")
        for i in np.flatnonzero(which):
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = gymnasium.utils.seeding.np_random(seeds[i])

    def _given(self, instance: Any) -> Instance:
        if isinstance(instance, Instance) and np.ndim(instance.half_sizes) == 2:
            if instance.half_sizes.shape[0] != self.num_envs:
                raise ValueError(f'options["instance"] holds {instance.half_sizes.shape[0]} maps; '
                                 f"expected one or num_envs={self.num_envs}")
            rows = [_check_instance(_take(instance, i), self.num_agents, self.num_areas,
                                    f'options["instance"][{i}]', self.objective) for i in range(self.num_envs)]
            return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *rows)
        return _check_instance(instance, self.num_agents, self.num_areas, 'options["instance"]', self.objective)

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Reset every env (or those of ``options["reset_mask"]``)."""
        options = _check_options(options, ("instance", "reset_mask"))
        which = np.ones(self.num_envs, bool)
        if "reset_mask" in options:
            which = options["reset_mask"]
            if not (isinstance(which, np.ndarray) and which.dtype == np.bool_ and which.shape == (self.num_envs,)):
                raise ValueError(f'options["reset_mask"] must be a ({self.num_envs},) bool numpy array')
            if not which.any():
                raise ValueError('options["reset_mask"] selects no env')
            if self._core.states is None and not which.all():
                raise ValueError('the first reset must reset every env (no "reset_mask")')
        given = None if options.get("instance") is None else self._given(options["instance"])
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
        self._seed(seed, which)
        obs, total, span = self._core.start(self._core.maps(self._rngs, which, given), which)
        self._autoreset[which] = False
        return self._transition(obs, total, span)

    def step(self, actions: Any) -> tuple[dict[str, Any], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One decision in every env; envs that terminated last step restart instead."""
        restart = self._autoreset.copy()
        acts = self._core.check(actions, restart)
        reward, total, span, obs = self._core.advance(acts, restart, self._rngs)
        observation, info = self._transition(obs, total, span)
        terminated = np.asarray(obs.done, bool) & ~restart
        self._autoreset = terminated.copy()
        return observation, reward, terminated, np.zeros(self.num_envs, bool), info

    def _transition(self, obs: env.Observation, total: np.ndarray, span: np.ndarray):
        observation, info = _reading(self.single_observation_space, self._core.host_maps, obs, total, span)
        # Gymnasium's vector infos mark with "_key" which envs hold "key": all of them.
        info.update({f"_{key}": np.ones(self.num_envs, bool) for key in list(info)})
        return observation, info

    instances = property(lambda self: self._core.instances(), doc="The current maps (leading axis num_envs).")
    solutions = property(lambda self: self._core.solutions(),
                         doc="The decisions so far in each env (leading axis num_envs; -1 rows not yet made).")

    def render(self) -> tuple[np.ndarray, ...] | None:
        """``rgb_array``: one image per env, as :meth:`ArmataEnv.render`."""
        if not _can_render(self.render_mode, self._core.states):
            return None
        maps, sols = self._core.host_maps, jax.device_get(self.solutions)
        return tuple(plot.plan_image(_take(maps, i), _take(sols, i), size=_RENDER_SIZE)
                     for i in range(self.num_envs))



if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="armata_jax.gym:ArmataEnv",
        vector_entry_point="armata_jax.gym:ArmataVectorEnv",
    )

__all__ = ["ENV_ID", "ArmataEnv", "ArmataVectorEnv", "ModelPolicy", "observation_space", "action_space"]
