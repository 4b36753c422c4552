"""The dynamic-arrivals simulation (``missions``) at a tiny size:
every plan valid, the mission's cost recomputed from the routes flown, no
arrival lost, each cut made at its arrival's moment on one clock; and
replan.split's per-agent moments."""

import numpy as np
import pytest

from armata_jax import io, missions, problem, replan
from tests import reference

M, N, COUNT, DYNAMISM = 3, 12, 2, 0.5
POLICIES = ("heuristic:nearest", "pyvrp:0.05")


@pytest.fixture(scope="module")
def simulated():
    maps = missions.generate_maps(M, N, COUNT, seed=7)
    scenarios = missions.make_scenarios(maps, DYNAMISM, seed=7, reference=missions.Planner("heuristic:nearest", N, M))
    return scenarios, {p: [missions.run_mission(s, missions.Planner(p, N, M)) for s in scenarios] for p in POLICIES}


def _walk(instance, plan, agent, moment):
    """Independently of problem.route_at: ``(executed, areas begun, scan starts)``
    of one agent flying its route of ``plan`` up to ``moment`` (a scan begun
    strictly before it is finished)."""
    w, rts = float(instance.swath), bool(instance.return_to_start)
    centers, half = np.asarray(instance.centers, np.float64), np.asarray(instance.half_sizes, np.float64)
    route = reference.routes_from_decisions(int(instance.agents.shape[0]), plan.area, plan.corner,
                                            plan.pattern)[agent]
    pos, clock, begun, starts = np.asarray(instance.agents[agent], np.float64), 0.0, [], []
    for j, k, z in route:
        entry = reference.corner_xy(centers[j], half[j], k)
        flight = float(np.linalg.norm(entry - pos))
        starts.append(clock + flight)
        if clock + flight >= moment:
            return moment, begun, starts
        clock += flight + (reference.lanes(half[j], w) + 1) * 2 * half[j]
        pos = reference.exit_xy(centers[j], half[j], w, k, z)
        begun.append(j)
        if clock >= moment:
            return clock, begun, starts
    home = np.asarray(instance.homes[agent], np.float64) if rts else pos
    return min(moment, clock + float(np.linalg.norm(home - pos))), begun, starts


def test_scenarios_are_fixed_and_arrive_in_the_first_half(simulated):
    scenarios, _ = simulated
    again = missions.make_scenarios(missions.generate_maps(M, N, 1, seed=7), DYNAMISM, seed=7,
                                   reference=missions.Planner("heuristic:nearest", N, M))[0]
    np.testing.assert_array_equal(again.arrivals, scenarios[0].arrivals)
    np.testing.assert_allclose(again.times, scenarios[0].times)
    for s in scenarios:
        assert len(s.arrivals) == round(DYNAMISM * N)
        assert sorted(np.concatenate([s.known, s.arrivals]).tolist()) == list(range(N))
        assert np.all(np.diff(s.times) >= 0) and s.times[0] >= 0
        assert s.times[-1] <= 0.5 * s.reference_makespan


@pytest.mark.parametrize("policy", POLICIES)
def test_every_plan_is_valid_and_the_last_scored_independently(simulated, policy):
    for mission in simulated[1][policy]:
        assert len(mission.plans) == len(mission.instances) == len(mission.cuts) + 1
        for instance, plan in zip(mission.instances, mission.plans):
            io.validate_solutions(instance, plan)
        last = float(np.sum(reference.instance_costs(mission.instances[-1], mission.plans[-1])))
        assert mission.final_cost == pytest.approx(last, rel=1e-5)


@pytest.mark.parametrize("policy", POLICIES)
def test_mission_cost_is_what_was_flown_plus_the_last_plan(simulated, policy):
    for mission in simulated[1][policy]:
        executed = 0.0
        for p, cut in enumerate(mission.cuts):
            for a in range(M):
                flown, begun, _ = _walk(mission.instances[p], mission.plans[p], a, mission.moments[p][a])
                assert flown == pytest.approx(cut.executed[a], abs=1e-5)
                executed += flown
        last = float(np.sum(reference.instance_costs(mission.instances[-1], mission.plans[-1])))
        assert mission.cost == pytest.approx(executed + last, rel=1e-5)


@pytest.mark.parametrize("policy", POLICIES)
def test_no_arrival_is_lost_and_each_area_is_flown_once(simulated, policy):
    scenarios, runs = simulated
    for s, mission in zip(scenarios, runs[policy]):
        flown = []
        for p, cut in enumerate(mission.cuts):
            flown += [int(mission.ids[p][j]) for done in cut.finished for j in done]
            instance, ids = mission.instances[p + 1], mission.ids[p + 1]
            # The arrived area is the new instance's last, exactly, and in no earlier instance.
            assert ids[-1] == s.arrivals[p]
            np.testing.assert_array_equal(np.asarray(instance.centers)[-1], np.asarray(s.instance.centers)[s.arrivals[p]])
            assert not any(s.arrivals[p] in earlier for earlier in mission.ids[:p + 1])
            np.testing.assert_array_equal(np.asarray(instance.centers),
                                          np.asarray(s.instance.centers)[ids])
        flown += [int(j) for j in mission.ids[-1]]
        assert sorted(flown) == list(range(N))


@pytest.mark.parametrize("policy", POLICIES)
def test_cuts_happen_at_the_arrivals_on_one_clock(simulated, policy):
    """Each agent's clock: a plan made at t starts for it at t + its delay; at
    the next arrival t', every area it began was begun before t' and the next
    one not, and its next delay is when it is free again, less t'."""
    scenarios, runs = simulated
    for s, mission in zip(scenarios, runs[policy]):
        np.testing.assert_allclose(mission.made_at, [0.0, *s.times])
        for p, cut in enumerate(mission.cuts):
            made, arrival = mission.made_at[p], mission.made_at[p + 1]
            for a in range(M):
                start = made + mission.delays[p][a]
                assert mission.moments[p][a] == pytest.approx(max(0.0, arrival - start))
                flown, begun, starts = _walk(mission.instances[p], mission.plans[p], a, mission.moments[p][a])
                assert [int(mission.ids[p][j]) for j in cut.finished[a]] == [int(mission.ids[p][j]) for j in begun]
                assert all(start + t < arrival for t in starts[:len(begun)])
                if len(starts) > len(begun):
                    assert start + starts[len(begun)] >= arrival - 1e-9
                assert mission.delays[p + 1][a] == pytest.approx(max(0.0, start + flown - arrival), abs=1e-6)
                np.testing.assert_allclose(np.asarray(mission.instances[p + 1].homes[a]), np.asarray(s.instance.homes[a]))


def test_split_with_one_moment_per_agent_is_each_agents_own_split(simulated):
    scenarios, runs = simulated
    mission = runs["heuristic:nearest"][0]
    instance, plan = mission.instances[0], mission.plans[0]
    moments = np.array([0.0, 0.3, 0.9])
    cut = replan.split(instance, plan, moments)
    for a, moment in enumerate(moments):
        alone = replan.split(instance, plan, float(moment))
        assert cut.finished[a] == alone.finished[a]
        assert cut.executed[a] == alone.executed[a]
        np.testing.assert_array_equal(np.asarray(cut.instance.agents)[a], np.asarray(alone.instance.agents)[a])
    np.testing.assert_array_equal(cut.at, moments)
    with pytest.raises(io.InvalidInputError, match="one per agent"):
        replan.split(instance, plan, [0.1, 0.2])
    with pytest.raises(io.InvalidInputError, match=">= 0"):
        replan.split(instance, plan, [0.1, -0.2, 0.3])


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="dynamism"):
        missions.make_scenarios([], 1.5)
    with pytest.raises(ValueError, match="pyvrp"):
        missions.Planner("pyvrp:fast", N, M)


def test_a_solver_without_a_plan_in_time_falls_back(simulated, monkeypatch):
    scenarios, _ = simulated
    solve = missions.pipeline.solve

    def no_plan(method, *args, **kwargs):
        if method.kind == "solver":
            raise RuntimeError("pyvrp failed on instance 0: PyVRP found no feasible solution in 0.05 s")
        return solve(method, *args, **kwargs)

    monkeypatch.setattr(missions.pipeline, "solve", no_plan)
    mission = missions.run_mission(scenarios[0], missions.Planner("pyvrp:0.05", N, M))
    assert mission.fallbacks == len(mission.plans)
    fallback = missions.run_mission(scenarios[0], missions.Planner(missions.FALLBACK, N, M))
    assert mission.cost == pytest.approx(fallback.cost)
    for instance, plan in zip(mission.instances, mission.plans):
        io.validate_solutions(instance, plan)


# ------------------------------------------------------------- under "makespan"


class _SumPlans(missions.Planner):
    """heuristic:nearest's plan of the map under "sum", whatever its objective:
    the same plans on both objectives, so that their missions must agree."""

    def __call__(self, instance):
        return super().__call__(problem.with_objective(instance, "sum"))


@pytest.fixture(scope="module")
def on_the_clock(simulated):
    scenarios, _ = simulated
    maps = missions.generate_maps(M, N, COUNT, seed=7, objective="makespan")
    timed = missions.make_scenarios(maps, DYNAMISM, seed=7, reference=missions.Planner("heuristic:nearest", N, M))
    summed = [missions.run_mission(s, _SumPlans("heuristic:nearest", N, M)) for s in scenarios]
    return timed, summed, [missions.run_mission(s, _SumPlans("heuristic:nearest", N, M)) for s in timed]


def test_makespan_missions_meet_the_same_events(simulated, on_the_clock):
    timed, _, _ = on_the_clock
    for s, t in zip(simulated[0], timed):
        assert t.instance.objective == "makespan" and missions.known_instance(t).objective == "makespan"
        np.testing.assert_array_equal(t.arrivals, s.arrivals)
        np.testing.assert_array_equal(t.times, s.times)


def test_makespan_missions_keep_one_clock(on_the_clock):
    """Each agent's start on the mission's clock, walked independently: the
    plan made at t starts for it at max(t, its last start + what it flew);
    every instance carries that start as its ready, and the mission's makespan
    is the last start plus the last tour, the largest over the agents."""
    timed, summed, clocked = on_the_clock
    for s, by_sum, mission in zip(timed, summed, clocked):
        assert all(i.objective == "makespan" for i in mission.instances)
        start = np.zeros(M)
        for p, cut in enumerate(mission.cuts):
            arrival = mission.made_at[p + 1]
            for a in range(M):
                flown = _walk(mission.instances[p], mission.plans[p], a, max(0.0, arrival - start[a]))[0]
                assert flown == pytest.approx(cut.executed[a], abs=1e-5)
                start[a] = max(arrival, start[a] + flown)
            np.testing.assert_allclose(np.asarray(mission.instances[p + 1].ready), start, rtol=1e-6)
        tours = reference.instance_costs(mission.instances[-1], mission.plans[-1])
        assert mission.makespan == pytest.approx(float(np.max(start + tours)), rel=1e-5)
        # The same plans, cut on the plan's clock (sum) or the mission's (makespan): one mission.
        assert mission.cost == pytest.approx(by_sum.cost, rel=1e-5)
        assert mission.makespan == pytest.approx(by_sum.makespan, rel=1e-5)
        assert mission.makespan >= s.times[-1]


def test_the_benchmark_compares_makespans_under_makespan():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "dynamic.py"
    spec = importlib.util.spec_from_file_location("dynamic_benchmark", path)
    dynamic = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dynamic)
    # Two maps; bound makespans 2 and 4. A policy of mission makespans 2.2 and 4.2
    # (gaps 10% and 5%: mean 7.5%) and mission costs 9 and 11 (mean 10).
    records = [{"setting": "m3_n12_d50", "policy": "p", "map": b, "cost": c, "makespan": s,
                "event_seconds": [0.1, 0.3], "fallbacks": 0} for b, c, s in ((0, 9.0, 2.2), (1, 11.0, 4.2))]
    bounds = {("m3_n12", 0): 2.0, ("m3_n12", 1): 4.0}
    row, = dynamic.summarise(records, bounds, ["p"], ["m3_n12_d50"], "makespan")
    assert row["mission_makespan"] == pytest.approx(3.2) and row["mission_cost"] == pytest.approx(10.0)
    assert row["gap_pct"] == pytest.approx(7.5) and row["bound"] == pytest.approx(3.0)
    assert "| mission makespan |" in dynamic.markdown([row], "pyvrp:10", "makespan")
    assert "| 3.200 | 7.50% |" in dynamic.markdown([row], "pyvrp:10", "makespan")
    summed, = dynamic.summarise(records, {k: 9.0 for k in bounds}, ["p"], ["m3_n12_d50"])
    assert "mission_makespan" not in summed and summed["gap_pct"] == pytest.approx(100 * (10 / 9 - 1))
