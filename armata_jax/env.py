"""The decision process of PROBLEM.md as a pure-functional environment.

``reset(instance) -> State``; ``step(state, action) -> State``. Decision ``t``
belongs to agent ``t mod m`` and assigns it one free area, a start corner and a
pattern. Shapes never change, so padded instances (masks in the instance) run in
the same compiled program as full ones: padded areas are never legal, padded
agents never get a turn, and ``step`` on a finished state returns it unchanged,
so a ``lax.scan`` over the padded length ends with the same state as one over
the real length.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from armata_jax import problem
from armata_jax.problem import Instance


@struct.dataclass
class Action:
    """One decision: an area, a start corner (0..3) and a pattern (0..1)."""

    area: jax.Array
    corner: jax.Array
    pattern: jax.Array


@struct.dataclass
class State:
    """Everything the decision process knows after ``step`` decisions.

    Attributes:
      instance: the (possibly padded) map being solved.
      position: (M, 2) each agent's current position (its last exit point, or
        its start before its first area).
      assigned: (N,) bool, areas already taken.
      step: () int32, decisions made so far; the agent to move is ``step mod m``.
      agent_cost: (M,) cost accumulated by each agent, including the flight home
        once its last area is assigned (when ``return_to_start``); an agent
        with no area holds its ``problem.idle_costs`` from the start.
      first_area, last_area: (M,) int32 first and latest area of each agent, -1 if none.
      area, corner, pattern: (N,) int32 the decisions so far in decision order
        (row ``t`` is decision ``t``), -1 where not yet made.
    """

    instance: Instance
    position: jax.Array
    assigned: jax.Array
    step: jax.Array
    agent_cost: jax.Array
    first_area: jax.Array
    last_area: jax.Array
    area: jax.Array
    corner: jax.Array
    pattern: jax.Array

    @property
    def current_agent(self) -> jax.Array:
        """The agent whose turn it is, ``step mod m``."""
        return problem.agent_of_step(self.step, self.instance.num_agents)

    @property
    def done(self) -> jax.Array:
        """True once every real area is assigned."""
        return self.step >= self.instance.num_areas


@struct.dataclass
class Observation:
    """What a policy reads of a state (one state; a leading axis for many).

    Attributes:
      mask: (N,) bool, the areas the agent to move may take (none once done).
      step: () int32, decisions made so far.
      agent: () int32, the agent to move (``step mod m``).
      first, last: () int32, the tour's first and latest area (decisions 0 and
        ``step - 1``), -1 before the first decision.
      own: () int32, the moving agent's own latest area, -1 if none.
      position: (M, 2) each agent's current position.
      done: () bool, every real area assigned.
      finish: (M,) when each agent would be done so far, ``ready`` plus its
        cost so far (``problem.finish_times``; 0 for padded agents), or None
        where unknown (a model with ``time_features`` needs it).
    """

    mask: jax.Array
    step: jax.Array
    agent: jax.Array
    first: jax.Array
    last: jax.Array
    own: jax.Array
    position: jax.Array
    done: jax.Array
    finish: jax.Array | None = None


def observation(state: State) -> Observation:
    """The :class:`Observation` of ``state``."""
    t = state.step
    a = state.current_agent
    started = t > 0
    return Observation(
        mask=action_mask(state),
        step=t,
        agent=a,
        first=jnp.where(started, state.area[0], -1),
        last=jnp.where(started, state.area[jnp.maximum(t - 1, 0)], -1),
        own=state.last_area[a],
        position=state.position,
        done=state.done,
        finish=problem.finish_times(state.instance, state.agent_cost),
    )


def trajectory(instance: Instance, action: Action) -> Observation:
    """The observations before each of the N (padded) decisions of ``action``
    (arrays (N,) in decision order), computed for all steps at once: the same as
    ``observation`` of the states an ``env.step`` scan visits (tested), with no
    sequential loop. Rows ``t >= n`` are the finished state's; ``action`` must
    be a legal sequence (rows ``t >= n`` are ignored).
    """
    n_pad = num_steps(instance)
    n, m = instance.num_areas, instance.num_agents
    t = jnp.arange(n_pad)
    real = t < n
    area = jnp.where(real, action.area, -1)
    steps = jnp.minimum(t, n)  # decisions made before step t (frozen once done)
    # Area i is free before step t iff it is taken at step >= t (or never).
    taken_at = jnp.full((n_pad,), n_pad, jnp.int32).at[jnp.where(real, area, n_pad)].set(
        t.astype(jnp.int32), mode="drop")
    done = steps >= n
    mask = instance.area_mask[None] & (taken_at[None] >= steps[:, None]) & ~done[:, None]
    agent = problem.agent_of_step(steps, m)
    at = lambda x, i: jnp.where(i >= 0, x[jnp.clip(i, 0, n_pad - 1)], -1)
    started = steps > 0
    own = at(area, problem.previous_of_agent(steps, m))
    # Each agent's position before step t: the exit of its latest decision < t.
    corner = jnp.clip(action.corner, 0, problem.NUM_CORNERS - 1)
    pattern = jnp.clip(action.pattern, 0, problem.NUM_PATTERNS - 1)
    exits = problem.mode_table(instance).exit  # (N, 4, 2, 2)
    exit_xy = exits[jnp.clip(area, 0, n_pad - 1), corner, pattern]  # (N, 2), decision order
    agents = jnp.arange(instance.agents.shape[-2])
    # Latest decision of agent b before step s: s - 1 - d, where d = (s - 1 - b)
    # mod m is the agent of decision s - 1 - b in the round-robin order.
    latest = steps[:, None] - 1 - problem.agent_of_step(steps[:, None] - 1 - agents[None], m)  # (N, M)
    moved = (latest >= 0) & (agents[None] < m)
    position = jnp.where(moved[..., None], exit_xy[jnp.clip(latest, 0, n_pad - 1)], instance.agents[None])
    # Each agent's cost before step t: its idle cost and its decisions' costs before t.
    costs = problem.decision_costs(instance, jnp.clip(area, 0, n_pad - 1), corner, pattern)  # (N,), 0 past n
    owned = jnp.where((problem.agent_of_step(t, m)[:, None] == agents[None]) & real[:, None], costs[:, None], 0.0)
    before = jnp.concatenate([jnp.zeros((1, owned.shape[1]), owned.dtype), jnp.cumsum(owned, axis=0)])[steps]
    tours = before + problem.idle_costs(instance).astype(owned.dtype)[None]
    return Observation(
        mask=mask,
        step=steps.astype(jnp.int32),
        agent=agent.astype(jnp.int32),
        first=jnp.where(started, area[0], -1),
        last=jnp.where(started, at(area, steps - 1), -1),
        own=own.astype(jnp.int32),
        position=position,
        done=done,
        finish=jax.vmap(lambda tour: problem.finish_times(instance, tour))(tours),
    )


def reset(instance: Instance) -> State:
    """The state before the first decision."""
    n = instance.half_sizes.shape[-1]
    m = instance.agents.shape[-2]
    dtype = instance.agents.dtype
    none = jnp.full((n,), -1, jnp.int32)
    return State(
        instance=instance,
        position=instance.agents,
        assigned=jnp.zeros((n,), bool),
        step=jnp.zeros((), jnp.int32),
        agent_cost=problem.idle_costs(instance).astype(dtype),
        first_area=jnp.full((m,), -1, jnp.int32),
        last_area=jnp.full((m,), -1, jnp.int32),
        area=none,
        corner=none,
        pattern=none,
    )


def action_mask(state: State) -> jax.Array:
    """(N,) bool: the areas the current agent may take (real and free; none once done)."""
    return state.instance.area_mask & ~state.assigned & ~state.done


def is_legal(state: State, action: Action) -> jax.Array:
    """Whether ``action`` is a legal decision in ``state``."""
    n = state.assigned.shape[-1]
    area = jnp.asarray(action.area)
    in_range = (
        (area >= 0)
        & (area < n)
        & (action.corner >= 0)
        & (action.corner < problem.NUM_CORNERS)
        & (action.pattern >= 0)
        & (action.pattern < problem.NUM_PATTERNS)
    )
    return in_range & action_mask(state)[jnp.clip(area, 0, n - 1)]


def _mode(instance: Instance, action: Action) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(entry (2,), exit (2,), scan ())`` of ``action``'s mode, from the
    :func:`~armata_jax.problem.mode_table` of its area alone."""
    area = jnp.asarray(action.area, jnp.int32)
    one_area = instance.replace(centers=instance.centers[area][None], half_sizes=instance.half_sizes[area][None])
    table = problem.mode_table(one_area)
    k, z = jnp.asarray(action.corner, jnp.int32), jnp.asarray(action.pattern, jnp.int32)
    return table.entry[0, k, z], table.exit[0, k, z], table.scan[0]


def _step_cost(state: State, entry_xy: jax.Array, exit_xy: jax.Array, scan: jax.Array) -> jax.Array:
    inst = state.instance
    a = state.current_agent
    goes_home = inst.return_to_start & problem.is_last_of_agent(state.step, inst.num_areas, inst.num_agents)
    return problem.decision_cost(state.position[a], entry_xy, scan, exit_xy, inst.homes[a], goes_home)


def step_cost(state: State, action: Action) -> jax.Array:
    """What ``action`` adds to the current agent's tour: ``problem.decision_cost``
    (the flight to the entry corner, the scan, and the flight home if it is the
    agent's last area and ``return_to_start``), as in ``problem.decision_costs``."""
    return _step_cost(state, *_mode(state.instance, action))


def step(state: State, action: Action) -> State:
    """Apply one decision. On a finished state this is the identity.

    ``action`` must be legal (see :func:`is_legal`; policies sample from
    :func:`action_mask`): jitted code cannot raise, and an illegal action gives
    a state that is not a solution (``armata score`` refuses it).
    """
    a = state.current_agent
    area = jnp.asarray(action.area, jnp.int32)
    corner = jnp.asarray(action.corner, jnp.int32)
    pattern = jnp.asarray(action.pattern, jnp.int32)
    entry_xy, exit_xy, scan = _mode(state.instance, action)
    t = state.step
    new = state.replace(
        position=state.position.at[a].set(exit_xy),
        assigned=state.assigned.at[area].set(True),
        step=t + 1,
        agent_cost=state.agent_cost.at[a].add(_step_cost(state, entry_xy, exit_xy, scan)),
        first_area=state.first_area.at[a].set(
            jnp.where(state.first_area[a] < 0, area, state.first_area[a])
        ),
        last_area=state.last_area.at[a].set(area),
        area=state.area.at[t].set(area),
        corner=state.corner.at[t].set(corner),
        pattern=state.pattern.at[t].set(pattern),
    )
    return jax.tree_util.tree_map(lambda x, y: jnp.where(state.done, x, y), state, new)


def total_cost(state: State) -> jax.Array:
    """Sum of the agents' accumulated costs (the objective once ``done``)."""
    return jnp.sum(state.agent_cost, axis=-1)


# Under "makespan", the weight of the total length in the one figure a policy
# learns from: small, so that it only breaks near-ties of the makespan (PROBLEM.md
# ranks equal makespans by the total).
MAKESPAN_TIE_WEIGHT = 0.01


def makespan(state: State) -> jax.Array:
    """When the last agent is done so far, ``max_a (ready[a] + agent_cost[a])``."""
    return jnp.max(problem.finish_times(state.instance, state.agent_cost), axis=-1)


def objective_cost(state: State) -> jax.Array:
    """The figure a policy minimises: the total cost under ``"sum"``; under
    ``"makespan"`` the makespan plus :data:`MAKESPAN_TIE_WEIGHT` times the total."""
    if state.instance.objective == "sum":
        return total_cost(state)
    return makespan(state) + MAKESPAN_TIE_WEIGHT * total_cost(state)


def reward(state: State) -> jax.Array:
    """``-objective_cost`` on a finished state, 0 before."""
    return jnp.where(state.done, -objective_cost(state), 0.0)


def num_steps(instance: Instance) -> int:
    """Static number of decisions to scan over: the (padded) number of areas."""
    return instance.half_sizes.shape[-1]


def as_solution(instance: Instance, action: Action, made: jax.Array) -> problem.Solution:
    """Decisions ``action`` ((N,) arrays in decision order) as a
    :class:`~armata_jax.problem.Solution`, with its agents; rows where ``made``
    (N,) is False hold -1."""
    t = jnp.arange(made.shape[-1])
    agent = jnp.where(made, problem.agent_of_step(t, instance.num_agents), -1)
    keep = lambda x: jnp.where(made, x, -1)
    return problem.Solution(agent=agent, area=keep(action.area), corner=keep(action.corner),
                            pattern=keep(action.pattern))


def solution(state: State) -> problem.Solution:
    """The decisions of ``state`` as a :class:`~armata_jax.problem.Solution`
    (rows of padded or not-yet-made decisions hold -1)."""
    made = jnp.arange(state.area.shape[-1]) < state.step
    return as_solution(state.instance, Action(state.area, state.corner, state.pattern), made)
