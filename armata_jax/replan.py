"""Re-making a plan mid-mission (PROBLEM.md, "Replanning").

:func:`split` cuts a plan being carried out at a moment ``T`` of the
mission's clock (at unit speed, an agent that set off at its ``ready`` has
covered ``T - ready`` by then): what each agent has finished or is
finishing, where it is free, what has been flown so far, and the new instance
(agents where they are free, the original homes, the areas not begun and then
the arrived ones). :func:`replan` then solves the new instance with any method
of :mod:`armata_jax.pipeline` (``armata solve --method``: the model, a
heuristic, a classical solver, each optionally ``+refine``) and gives the
mission's cost and makespan.

Where PROBLEM.md is silent:

- a scan has begun by ``T`` when it started strictly before ``T``: at ``T = 0``
  nothing has begun, even for an agent that starts on an entry corner, so the
  new instance is the map itself; an agent that reaches an entry corner exactly
  at ``T`` is free there and the area is left to the new plan;
- an agent with no area flies from its start to its home (when
  ``return_to_start``): it is in flight until it arrives;
- an area that is not begun is kept whatever its agent's plan was; the areas
  the agents finish are gone from the new instance, and arrived areas may
  overlap them (not the areas left, nor each other);
- the moment may also be one per agent (``T_a``), for a plan whose agents did
  not all start it at once (an agent finishing a scan when the plan was made
  starts it only then, as in a mission re-planned several times under
  ``"sum"``: ``benchmarks/dynamic.py``);
- an agent sets off at its ``ready`` under either objective (by ``T_a`` it has
  covered ``max(0, T_a - ready[a])``), but only a ``"makespan"`` instance
  passes a ``ready`` on to the new instance: a ``"sum"`` one leaves it 0;
- an agent "had finished its route by ``T``" when it has covered all of it
  (the flight home included when ``return_to_start``) by ``T_a``; its moment
  is ``ready[a]`` plus its route's length.

Positions and lengths are computed in float64 from the map's float32 values;
the new instance is float32 like every loaded map.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from armata_jax import io, pipeline, problem
from armata_jax.io import overlaps
from armata_jax.problem import Instance, Solution


@dataclasses.dataclass(frozen=True)
class Split:
    """A plan cut at moment ``at`` (see :func:`split`).

    Attributes:
      instance: the new instance (unpadded, one map): agents where they are
        free, the original homes, the areas in ``left`` and then the arrived
        ones. It may hold no area (``num_left == 0``): nothing is left to plan.
      at: the moment ``T`` (a float), or (m,) float64 moments, one per agent.
      executed: (m,) float64, what each agent has flown and scanned up to the
        point where it is free.
      reached: (m,) float64, the moment each agent is at that point: its
        ``ready`` in the old instance plus ``executed``.
      done: (m,) bool, the agents that had finished their routes by ``at``.
      finished: per agent, the map's areas it has finished or is finishing, in
        the order it scans them.
      left: (k,) int64, the map's areas not begun (ascending): area ``i`` of the
        new instance is area ``left[i]`` of the map, for ``i < k``.
      num_arrived: how many arrived areas follow them.
    """

    instance: Instance
    at: float | np.ndarray
    executed: np.ndarray
    reached: np.ndarray
    done: np.ndarray
    finished: tuple[tuple[int, ...], ...]
    left: np.ndarray
    num_arrived: int

    @property
    def executed_cost(self) -> float:
        """What all the agents have flown and scanned up to where they are free."""
        return float(np.sum(self.executed))

    @property
    def num_left(self) -> int:
        """Areas in the new instance: those not begun plus the arrived ones."""
        return int(self.left.shape[0]) + self.num_arrived

    @property
    def ready(self) -> np.ndarray:
        """(m,) float64, when each agent is free to start the new plan: ``at``
        or :attr:`reached`, whichever is later (the new instance's ``ready``
        under ``"makespan"``)."""
        return np.maximum(np.asarray(self.at, np.float64), self.reached)

    def mission_makespan(self, plan: Solution | None) -> float:
        """The mission's makespan when the new instance is flown with ``plan``
        (None: no area is left): each agent's :attr:`ready` plus its new tour,
        but :attr:`reached` for an agent that had finished its route and
        gets no area (PROBLEM.md, Replanning)."""
        new = self.instance
        if plan is None:
            tours = problem.idle_costs(new)
        else:
            tours = problem.agent_costs(new, jnp.asarray(plan.area), jnp.asarray(plan.corner),
                                        jnp.asarray(plan.pattern))
        finish = self.ready + np.asarray(tours, np.float64)
        idle = np.arange(finish.shape[0]) >= self.num_left
        return float(np.max(np.where(self.done & idle, self.reached, finish)))


@dataclasses.dataclass(frozen=True)
class Replan:
    """A re-made plan (:func:`replan`).

    Attributes:
      split: the cut of the old plan.
      solution: the new instance's plan (decision order, (n',) int32), None
        when no area is left.
      cost: the new plan's cost (``problem.evaluate``; with no area left, the
        flights home of :func:`problem.idle_costs`).
      seconds: the new plan's core-seconds (``pipeline.Solved.seconds``; 0 with
        no area left).
    """

    split: Split
    solution: Solution | None
    cost: float
    seconds: float

    @property
    def mission_cost(self) -> float:
        """What was flown before the moment, plus the new plan."""
        return self.split.executed_cost + self.cost

    @property
    def mission_makespan(self) -> float:
        """The mission's makespan (:meth:`Split.mission_makespan` of the new plan)."""
        return self.split.mission_makespan(self.solution)


def _one_map(instance: Instance) -> dict[str, np.ndarray]:
    """The arrays of one unpadded map, or ``InvalidInputError``."""
    half = np.asarray(instance.half_sizes)
    if half.ndim == 2 and half.shape[0] == 1:
        instance = jax.tree_util.tree_map(lambda x: x[0], instance)
        half = half[0]
    if half.ndim != 1:
        raise io.InvalidInputError(f"replanning takes one map, got half_sizes of shape {half.shape}")
    if not (np.all(np.asarray(instance.area_mask)) and np.all(np.asarray(instance.agent_mask))):
        raise io.InvalidInputError("replanning takes an unpadded map (a mask is False)")
    arrays = {k: np.asarray(getattr(instance, k)) for k in ("agents", "homes", "centers", "half_sizes",
                                                             "swath", "return_to_start", "ready")}
    io.validate_instances(arrays["agents"], arrays["centers"], arrays["half_sizes"], arrays["swath"],
                          arrays["return_to_start"], arrays["homes"], arrays["ready"], instance.objective)
    return arrays


def _one_plan(plan: Solution, instance: Instance) -> Solution:
    """``plan`` as one (n,) solution of ``instance``, validated (``InvalidInputError``)."""
    area = np.asarray(plan.area)
    if area.ndim == 2 and area.shape[0] == 1:
        plan = jax.tree_util.tree_map(lambda x: x[0], plan)
    try:
        io.validate_solutions(instance, plan)
    except io.InvalidInputError as e:
        raise io.InvalidInputError(f"the plan does not fit the map: {e}") from None
    return plan


def _arrived_areas(arrived: Any, dtype) -> tuple[np.ndarray, np.ndarray]:
    """``(centers (k, 2), half_sizes (k,))`` of ``arrived``: None, an Instance
    (its areas), or a ``(centers, half_sizes)`` pair."""
    if arrived is None:
        return np.zeros((0, 2), dtype), np.zeros((0,), dtype)
    if isinstance(arrived, Instance):
        centers, half = arrived.centers, arrived.half_sizes
    else:
        centers, half = arrived
    centers, half = np.asarray(centers), np.asarray(half)
    if centers.ndim == 3 and centers.shape[0] == 1 and half.ndim == 2:
        centers, half = centers[0], half[0]
    if centers.ndim != 2 or centers.shape[-1] != 2 or half.shape != centers.shape[:1]:
        raise io.InvalidInputError(
            f"arrived areas: centers must be (k, 2) and half_sizes (k,), got {centers.shape} and {half.shape}")
    return centers, half


def _moment(at: Any) -> float:
    try:
        value = float(at)
    except (TypeError, ValueError):
        raise io.InvalidInputError(f"the moment T must be a number, got {at!r}") from None
    if not math.isfinite(value) or value < 0:
        raise io.InvalidInputError(f"the moment T must be a finite number >= 0, got {at!r}")
    return value


def _moments(at: Any, num_agents: int) -> tuple[float | np.ndarray, np.ndarray]:
    """``(at as Split keeps it, (m,) float64 moments)``: one number for every
    agent, or one per agent (``InvalidInputError`` otherwise)."""
    if np.ndim(at) == 0:
        value = _moment(at)
        return value, np.full(num_agents, value)
    try:
        values = np.asarray(at, np.float64)
    except (TypeError, ValueError):
        raise io.InvalidInputError(f"the moments must be numbers, got {at!r}") from None
    if values.shape != (num_agents,):
        raise io.InvalidInputError(
            f"the moments must be one number or one per agent ({num_agents}), got shape {values.shape}")
    for value in values:
        _moment(value)
    return values, values


def split(instance: Instance, plan: Solution, at: float | np.ndarray, arrived: Any = None) -> Split:
    """Cut ``plan`` (a solution of the map ``instance``) at the moment ``at``
    (a number, or (m,) numbers: one per agent) and add the ``arrived`` areas (None, an Instance whose areas arrive, or a
    ``(centers, half_sizes)`` pair), under PROBLEM.md's Replanning rules (see
    the module docstring for the cases it leaves open).

    One map and one plan (a batch of one is taken too). Raises
    ``io.InvalidInputError`` for a moment below 0, a plan that does not fit
    the map, or arrived areas that are invalid, overlap each other or overlap
    an area not begun.

    The moments are on the clock of the map's ``ready``: agent ``a`` sets off
    at ``ready[a]``. The new instance has the map's objective; under
    ``"makespan"`` its ``ready`` is :attr:`Split.ready`, on the same clock.
    """
    objective = instance.objective
    arrays = _one_map(instance)
    at, moments = _moments(at, arrays["agents"].shape[0])
    one = problem.make_instance(arrays["agents"], arrays["centers"], arrays["half_sizes"],
                                float(arrays["swath"]), bool(arrays["return_to_start"]),
                                homes=arrays["homes"])
    plan = _one_plan(plan, one)
    rts = bool(arrays["return_to_start"])
    table = jax.device_get(problem.mode_table(one))
    entry, exit_, scan = (np.asarray(x, np.float64) for x in (table.entry, table.exit, table.scan))
    starts, homes = (np.asarray(arrays[k], np.float64) for k in ("agents", "homes"))
    n, m = arrays["half_sizes"].shape[0], starts.shape[0]
    area, corner, pattern = (np.asarray(getattr(plan, k)) for k in ("area", "corner", "pattern"))
    ready = np.asarray(arrays["ready"], np.float64)
    covered = np.maximum(0.0, moments - ready)
    free, executed, done, finished = np.zeros((m, 2)), np.zeros(m), np.zeros(m, bool), []
    for a, steps in enumerate(problem.agent_decisions(n, m)):
        route = (starts[a], homes[a], entry[area[steps], corner[steps], pattern[steps]],
                 exit_[area[steps], corner[steps], pattern[steps]], scan[area[steps]], rts)
        free[a], executed[a], count = problem.route_at(*route, float(covered[a]))
        done[a] = covered[a] >= problem.route_at(*route, math.inf)[1]
        finished.append(tuple(int(x) for x in area[steps][:count]))
    begun = np.zeros(n, bool)
    begun[[j for areas in finished for j in areas]] = True
    left = np.flatnonzero(~begun)

    dtype = arrays["centers"].dtype
    new_centers, new_half = _arrived_areas(arrived, dtype)
    centers = np.concatenate([arrays["centers"][left], new_centers.astype(dtype)])
    half = np.concatenate([arrays["half_sizes"][left], new_half.astype(dtype)])
    _check_arrived(arrays, left, new_centers, new_half, centers, half)
    positions = free.astype(np.float32)
    reached = ready + executed
    new_ready = np.maximum(moments, reached) if objective == "makespan" else None
    new = problem.make_instance(positions, centers, half, float(arrays["swath"]), rts,
                                homes=arrays["homes"], ready=new_ready, objective=objective)
    return Split(instance=new, at=at, executed=executed, reached=reached, done=done, finished=tuple(finished),
                 left=left, num_arrived=int(new_half.shape[0]))


def _check_arrived(arrays, left, new_centers, new_half, centers, half) -> None:
    """Refuse arrived areas that break the map's rules: each on its own, among
    themselves, then against the areas not begun (``InvalidInputError``)."""
    if new_half.shape[0] == 0:
        return
    one_agent = np.full((1, 2), 0.5)
    try:
        io.validate_instances(one_agent, np.asarray(new_centers, np.float64), np.asarray(new_half, np.float64),
                              float(arrays["swath"]), True)
    except io.InvalidInputError as e:
        raise io.InvalidInputError(f"arrived areas: {e}") from None
    if left.size == 0:
        return
    pair = overlaps.first_overlap(np.asarray(centers, np.float64), np.asarray(half, np.float64),
                                  io.GEOMETRY_TOLERANCE)
    if pair is not None:  # the areas left come first and do not overlap each other
        i, j = pair
        k = j - left.size
        raise io.InvalidInputError(
            f"arrived area {k} (centre {np.asarray(new_centers[k]).tolist()}, half size {float(new_half[k])}) "
            f"overlaps area {int(left[i])} of the map (centre {arrays['centers'][left[i]].tolist()}, "
            f"half size {float(arrays['half_sizes'][left[i]])}), which is not begun")


def replan(
    instance: Instance,
    plan: Solution,
    at: float | np.ndarray,
    arrived: Any = None,
    method: str | pipeline.Method = "greedy",
    *,
    model: tuple[Any, Any] | None = None,
    key: jax.Array | None = None,
    workers: int = 1,
) -> Replan:
    """:func:`split` the plan at ``at``, then solve the new instance with
    ``method`` (a string of :func:`armata_jax.pipeline.parse_method`, e.g.
    ``greedy``, ``augment:8+refine@0.05``, ``heuristic:nearest``,
    ``pyvrp:1``). ``model``: ``(variables, config)`` for the model's methods
    (None: the shipped model for the map's objective); ``key``, ``workers``:
    as ``pipeline.solve``'s."""
    parsed = pipeline.parse_method(method) if isinstance(method, str) else method
    cut = split(instance, plan, at, arrived)
    if cut.num_left == 0:
        idle = float(np.sum(np.asarray(problem.idle_costs(cut.instance), np.float64)))
        return Replan(split=cut, solution=None, cost=idle, seconds=0.0)
    if parsed.kind == "model" and model is None:
        from armata_jax import inference

        model = inference.shipped(cut.instance.objective)
    batch = jax.tree_util.tree_map(lambda x: x[None], cut.instance)
    solved = pipeline.solve(parsed, batch, model=model if parsed.kind == "model" else None, key=key,
                            workers=workers, compile_apart=True, bucket=True)
    io.validate_solutions(batch, solved.solution)
    return Replan(split=cut, solution=jax.tree_util.tree_map(lambda x: x[0], solved.solution),
                  cost=float(solved.cost[0]), seconds=float(np.sum(solved.seconds)))


__all__ = ["Split", "Replan", "split", "replan"]
