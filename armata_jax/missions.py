"""Missions with dynamic arrivals: a policy re-plans its map at every arrival.

A :class:`Scenario` is one map whose areas partly arrive while it is flown;
:func:`make_scenarios` draws them, :func:`run_mission` flies one with a
:class:`Planner`, cutting the plan being flown at each arrival
(``replan.split``) and planning the rest; the mission's cost is what was flown
before each cut plus the last plan's cost (PROBLEM.md, Replanning).
``benchmarks/dynamic.py`` runs them over policies and settings.

A map's objective is the mission's: under ``"makespan"`` every plan's instance
carries each agent's ``ready`` on the mission's clock (``replan.split`` sets
it), each cut is made at the arrival's moment itself, and the mission reports
its makespan (:attr:`Mission.makespan`, under either objective). The moments
of arrival come from a plan made under ``"sum"`` whatever the objective, so
that both objectives meet the same events.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Sequence

import jax
import numpy as np

from armata_jax import generator, io, pipeline, problem, replan
from armata_jax.problem import Instance, Solution
from armata_jax.train import labels

REFERENCE = "greedy"  # the static plan whose makespan the arrivals are drawn in
SEED = 25_000


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One dynamic map.

    Attributes:
      instance: the whole map (unpadded, one map, homes at the starts).
      known: (n - k,) the areas known at the start (ascending).
      arrivals: (k,) the areas that arrive, in order of arrival.
      times: (k,) their moments, ascending.
      reference_makespan: the makespan the moments are drawn in half of.
      index: the map's number in its setting.
    """

    instance: Instance
    known: np.ndarray
    arrivals: np.ndarray
    times: np.ndarray
    reference_makespan: float
    index: int = 0

    @property
    def num_agents(self) -> int:
        return int(self.instance.agents.shape[0])

    @property
    def num_areas(self) -> int:
        return int(self.instance.half_sizes.shape[0])


def _areas(instance: Instance, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(instance.centers)[ids], np.asarray(instance.half_sizes)[ids]


def known_instance(scenario: Scenario) -> Instance:
    """The map of the known areas, agents at their starts, under the map's objective."""
    centers, half = _areas(scenario.instance, scenario.known)
    i = scenario.instance
    return problem.make_instance(np.asarray(i.agents), centers, half, float(i.swath), bool(i.return_to_start),
                                 homes=np.asarray(i.homes), objective=i.objective)


def generate_maps(m: int, n: int, count: int, seed: int = SEED, objective: str = "sum") -> list[Instance]:
    """``count`` unpadded maps of the setting ``(m, n)`` under ``objective``
    (module docstring; the maps do not depend on it)."""
    base = jax.random.PRNGKey(seed + 1000 * m + n)
    return [problem.with_objective(
        jax.tree_util.tree_map(lambda x: x[0], generator.generate_batch(jax.random.fold_in(base, b), m, n, 1)),
        objective) for b in range(count)]


FALLBACK = "heuristic:nearest"  # a classical solver's plan when it finds none within its limit


class Planner:
    """A policy: a ``pipeline`` method that plans one unpadded map at a time.

    The JAX methods (the model's, the heuristics) plan it padded to
    ``num_areas`` areas on one host thread, so that every map of a setting runs
    one program; the classical solvers plan it as it is. A classical solver
    that finds no feasible plan within its limit (PyVRP at 0.1 s on a loaded
    core can) is not retried: the agents fly the :data:`FALLBACK` plan, its
    time added to the solver's, and :attr:`fallbacks` counts it.
    ``model`` None: the shipped model for ``objective``.
    """

    def __init__(self, method: str, num_areas: int, num_agents: int, model: Any = None,
                 objective: str = "sum") -> None:
        self.method = pipeline.parse_method(method)
        self.num_areas, self.num_agents = int(num_areas), int(num_agents)
        self.padded = self.method.kind in ("model", "heuristic")
        if self.method.kind == "model" and model is None:
            from armata_jax import inference

            model = inference.shipped(objective)
        self.model = model if self.method.kind == "model" else None
        self.fallbacks = 0
        self._fallback: Planner | None = None

    def __call__(self, instance: Instance) -> tuple[Solution, float]:
        """``(plan (n',), core-seconds)`` of the unpadded map ``instance``."""
        n, m = int(instance.half_sizes.shape[0]), int(instance.agents.shape[0])
        if n > self.num_areas or m != self.num_agents:
            raise ValueError(f"planner for m={self.num_agents}, n<={self.num_areas} got m={m}, n={n}")
        batch = jax.tree_util.tree_map(lambda x: x[None], instance)
        if self.padded:
            padded = labels.pad_maps(batch, self.num_areas, self.num_agents)
            solved = pipeline.solve(self.method, padded, model=self.model, threads=1, compile_apart=True,
                                    route_len=int(problem.route_length(self.num_areas, m)))
            plan = jax.tree_util.tree_map(lambda x: np.asarray(x)[0, :n], solved.solution)
        else:
            began = time.perf_counter()
            try:
                solved = pipeline.solve(self.method, batch, workers=1)
            except RuntimeError as e:
                if "no feasible solution" not in str(e):
                    raise
                spent = time.perf_counter() - began
                if self._fallback is None:
                    self._fallback = Planner(FALLBACK, self.num_areas, self.num_agents)
                self.fallbacks += 1
                plan, seconds = self._fallback(instance)
                return plan, spent + seconds
            plan = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], solved.solution)
        io.validate_solutions(instance, plan)
        return plan, float(solved.seconds[0])


def _cost(instance: Instance, plan: Solution) -> tuple[float, float]:
    cost, span = problem.evaluate(instance, plan)
    return float(cost), float(span)


def make_scenarios(maps: Sequence[Instance], dynamism: float, seed: int = SEED,
                   reference: Planner | None = None) -> list[Scenario]:
    """The dynamic maps of ``maps`` at degree ``dynamism`` (module docstring);
    ``reference``: the planner of the static plan (None: the shipped model, greedy)."""
    if not 0.0 < dynamism < 1.0:
        raise ValueError(f"the degree of dynamism must be in (0, 1), got {dynamism!r}")
    scenarios = []
    for b, instance in enumerate(maps):
        n, m = int(instance.half_sizes.shape[0]), int(instance.agents.shape[0])
        k = int(round(dynamism * n))
        if not 0 < k < n:
            raise ValueError(f"dynamism {dynamism} leaves {n - k} of {n} areas known: need 1 to {n - 1}")
        if reference is None:
            reference = Planner(REFERENCE, n, m)
        rng = np.random.default_rng([seed, m, n, int(round(1000 * dynamism)), b])
        arriving = rng.permutation(n)[:k]
        known = np.setdiff1d(np.arange(n), arriving)
        fractions = np.sort(rng.uniform(0.0, 0.5, size=k))
        draft = Scenario(instance, known, arriving, np.zeros(k), 0.0, b)
        static = problem.with_objective(known_instance(draft), "sum")
        plan, _ = reference(static)
        span = _cost(static, plan)[1]
        scenarios.append(dataclasses.replace(draft, times=fractions * span, reference_makespan=span))
    return scenarios


@dataclasses.dataclass
class Mission:
    """One policy's mission on one scenario.

    Attributes:
      instances: the instance planned at moment 0, then at each event.
      plans: their plans.
      ids: per instance, each of its areas' number in the whole map.
      cuts: per event, ``replan.split`` of the plan being flown.
      moments: per event, (m,) each agent's moment on the plan being flown.
      delays: per plan, (m,) how long after the plan is made each agent is
        free to start it (0 for the first; under ``"makespan"`` its instance's
        ``ready`` less the moment it is made).
      seconds: per plan, the policy's core-seconds (the first is not an event).
      made_at: per plan, the moment it is made (0, then the arrival times).
      fallbacks: the plans that are the fallback's (see :class:`Planner`).
    """

    policy: str
    instances: list = dataclasses.field(default_factory=list)
    plans: list = dataclasses.field(default_factory=list)
    ids: list = dataclasses.field(default_factory=list)
    cuts: list = dataclasses.field(default_factory=list)
    moments: list = dataclasses.field(default_factory=list)
    delays: list = dataclasses.field(default_factory=list)
    seconds: list = dataclasses.field(default_factory=list)
    made_at: list = dataclasses.field(default_factory=list)
    fallbacks: int = 0

    @property
    def executed(self) -> float:
        """What was flown before the cuts, summed."""
        return float(sum(cut.executed_cost for cut in self.cuts))

    @property
    def final_cost(self) -> float:
        return _cost(self.instances[-1], self.plans[-1])[0]

    @property
    def cost(self) -> float:
        """The mission's cost: what was flown before, plus the last plan's cost."""
        return self.executed + self.final_cost

    @property
    def objective(self) -> str:
        return self.instances[0].objective

    @property
    def makespan(self) -> float:
        """The mission's makespan on its clock: when the last agent is done
        (under ``"makespan"``, :meth:`replan.Split.mission_makespan` of the last
        plan; under ``"sum"``, each agent's start of the last plan plus its tour,
        which is the same figure, as the last plan has an area)."""
        if not self.cuts:
            return _cost(self.instances[0], self.plans[0])[1]
        if self.objective == "makespan":
            return self.cuts[-1].mission_makespan(self.plans[-1])
        last, plan = self.instances[-1], self.plans[-1]
        tours = np.asarray(problem.agent_costs(last, plan.area, plan.corner, plan.pattern), np.float64)
        return float(np.max(self.made_at[-1] + self.delays[-1] + tours))

    @property
    def event_seconds(self) -> np.ndarray:
        return np.asarray(self.seconds[1:], np.float64)


def run_mission(scenario: Scenario, planner: Planner) -> Mission:
    """Fly ``scenario`` with ``planner``, re-planning at every arrival (module docstring)."""
    fallbacks = planner.fallbacks
    first = known_instance(scenario)
    plan, seconds = planner(first)
    mission = Mission(planner.method.name, [first], [plan], [scenario.known.copy()], seconds=[seconds],
                      delays=[np.zeros(scenario.num_agents)], made_at=[0.0])
    centers, half = _areas(scenario.instance, scenario.arrivals)
    clock = first.objective == "makespan"
    for e, moment in enumerate(scenario.times):
        arrived = (centers[e:e + 1], half[e:e + 1])
        if clock:  # the instance's ready is each agent's start on the mission's clock: cut at the moment
            ready = np.asarray(mission.instances[-1].ready, np.float64)
            moments = np.maximum(0.0, float(moment) - ready)
            cut = replan.split(mission.instances[-1], mission.plans[-1], float(moment), arrived)
            delay = np.maximum(0.0, np.asarray(cut.instance.ready, np.float64) - float(moment))
        else:
            since = float(moment) - mission.made_at[-1]
            delays = mission.delays[-1]
            moments = np.maximum(0.0, since - delays)
            cut = replan.split(mission.instances[-1], mission.plans[-1], moments, arrived)
            # Free at (made_at + delay + executed) on the clock; whoever is free before the moment waits.
            delay = np.maximum(0.0, delays + cut.executed - since)
        plan, seconds = planner(cut.instance)
        mission.cuts.append(cut)
        mission.moments.append(moments)
        mission.instances.append(cut.instance)
        mission.plans.append(plan)
        mission.ids.append(np.concatenate([mission.ids[-1][cut.left], scenario.arrivals[e:e + 1]]))
        mission.delays.append(delay)
        mission.seconds.append(seconds)
        mission.made_at.append(float(moment))
    mission.fallbacks = planner.fallbacks - fallbacks
    return mission
