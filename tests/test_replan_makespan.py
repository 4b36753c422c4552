"""Replanning under "makespan" (PROBLEM.md, Objective and Replanning): the new
instance's ready times on one mission clock, the mission's makespan, a plan
re-made twice, and the objective carried by `armata replan` and the service."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import io, problem, replan
from tests import reference
from tests.commands import run

# Three agents, four areas of side 1/8 scanned in 2 lanes (swath 1/8): each
# scan is (2 + 1) * 1/8 = 3/8 long, and with 2 lanes (even) pattern 0 exits at
# the corner vertically adjacent to its entry. Every coordinate is a multiple
# of 1/16, so every length is exact. Homes are the starts; tours are closed.
#   agent 0: start (3/16, 1/16) -> area 0 (centre (1/4, 1/4)) from corner 0 (3/16, 3/16),
#            exit corner 3 (3/16, 5/16) -> area 1 (centre (1/4, 3/4)) from corner 0
#            (3/16, 11/16), exit corner 3 (3/16, 13/16) -> home (3/16, 1/16)
#            flight 1/8 [0, 1/8], scan [1/8, 1/2], flight 3/8 [1/2, 7/8],
#            scan [7/8, 5/4], home 3/4 [5/4, 2]
#   agent 1: start (13/16, 1/16) -> area 3 (centre (3/4, 3/4)) from corner 1 (13/16, 11/16),
#            exit corner 2 (13/16, 13/16) -> home (13/16, 1/16)
#            flight 5/8 [0, 5/8], scan [5/8, 1], home 3/4 [1, 7/4]
#   agent 2: start (7/16, 1/16) -> area 2 (centre (1/2, 1/4)) from corner 0 (7/16, 3/16),
#            exit corner 3 (7/16, 5/16) -> home (7/16, 1/16)
#            flight 1/8 [0, 1/8], scan [1/8, 1/2], home 1/4 [1/2, 3/4]
# Decisions in round-robin order: t=0 agent 0, t=1 agent 1, t=2 agent 2, t=3 agent 0.
MAP = problem.make_instance(
    [[0.1875, 0.0625], [0.8125, 0.0625], [0.4375, 0.0625]],
    [[0.25, 0.25], [0.25, 0.75], [0.5, 0.25], [0.75, 0.75]],
    [0.0625] * 4, swath=0.125, objective="makespan",
)
PLAN = problem.Solution(agent=jnp.array([0, 1, 2, 0], jnp.int32), area=jnp.array([0, 3, 2, 1], jnp.int32),
                        corner=jnp.array([0, 1, 0, 0], jnp.int32), pattern=jnp.array([0, 0, 0, 0], jnp.int32))
TOURS = [2.0, 1.75, 0.75]

# The first cut, at T1 = 9/8, with one arrived area B (centre (1/4, 1/2), side 1/8):
#   agent 0 is mid-scan of area 1 [7/8, 5/4]: it finishes it, free at its exit
#     (3/16, 13/16); executed 1/8 + 3/8 + 3/8 + 3/8 = 5/4; ready = max(9/8, 5/4) = 5/4
#   agent 1 is in flight home since 1: free at (13/16, 13/16 - (9/8 - 1)) = (13/16, 11/16);
#     executed 9/8; ready = 9/8
#   agent 2 finished its route at 3/4: free at its home (7/16, 1/16); executed 3/4;
#     ready = max(9/8, 3/4) = 9/8
T1 = 1.125
B = ([[0.25, 0.5]], [0.0625])
# The new plan (one area: agent 0's, round-robin): B from corner 3 (3/16, 9/16), pattern 0,
# exit corner 0 (3/16, 7/16). Agent 0 from (3/16, 13/16): flight 1/4, scan 3/8, home
# (3/16, 1/16) 3/8: tour 1, so it finishes at 5/4 + 1 = 9/4 (scan of B [3/2, 15/8],
# home flight [15/8, 9/4]). Agent 1 has no area: home 5/8 away, finishes at
# 9/8 + 5/8 = 7/4 (as in the first plan). Agent 2 has no area and is home: the new plan
# says 9/8 + 0; the mission counts 3/4, when it finished.
# Mission makespan: max(9/4, 7/4, 3/4) = 9/4.
PLAN_B = problem.Solution(agent=jnp.array([0], jnp.int32), area=jnp.array([0], jnp.int32),
                          corner=jnp.array([3], jnp.int32), pattern=jnp.array([0], jnp.int32))


def test_the_example_costs_what_it_says():
    np.testing.assert_allclose(reference.instance_costs(MAP, PLAN), TOURS)
    total, span = problem.evaluate(MAP, PLAN)
    assert float(total) == sum(TOURS) and float(span) == 2.0


def test_first_cut_mid_scan_in_flight_and_finished():
    cut = replan.split(MAP, PLAN, T1, B)
    np.testing.assert_array_equal(cut.instance.agents, [[0.1875, 0.8125], [0.8125, 0.6875], [0.4375, 0.0625]])
    np.testing.assert_array_equal(cut.executed, [1.25, 1.125, 0.75])
    np.testing.assert_array_equal(cut.reached, [1.25, 1.125, 0.75])
    np.testing.assert_array_equal(cut.done, [False, False, True])
    np.testing.assert_array_equal(cut.ready, [1.25, 1.125, 1.125])
    assert cut.instance.objective == "makespan"
    np.testing.assert_array_equal(cut.instance.ready, np.float32([1.25, 1.125, 1.125]))
    assert cut.finished == ((0, 1), (3,), (2,)) and cut.num_left == 1
    np.testing.assert_array_equal(cut.instance.centers, [[0.25, 0.5]])
    np.testing.assert_array_equal(cut.instance.homes, MAP.homes)
    np.testing.assert_allclose(reference.instance_costs(cut.instance, PLAN_B), [1.0, 0.625, 0.0])
    assert float(problem.evaluate(cut.instance, PLAN_B)[1]) == 2.25
    assert cut.mission_makespan(PLAN_B) == 2.25


def test_past_the_end_the_mission_makespan_is_when_the_last_agent_finished():
    # T = 5: every agent is home; nothing is left. The new plan (no area) says
    # ready + 0 = 5 for each; the mission counts each one's finish: max(2, 7/4, 3/4) = 2.
    cut = replan.split(MAP, PLAN, 5.0)
    assert cut.num_left == 0
    np.testing.assert_array_equal(cut.done, [True, True, True])
    np.testing.assert_array_equal(cut.reached, TOURS)
    np.testing.assert_array_equal(cut.ready, [5.0, 5.0, 5.0])
    assert cut.mission_makespan(None) == 2.0


def test_a_plan_re_made_twice_keeps_one_clock():
    first = replan.split(MAP, PLAN, T1, B)
    # The second cut, of the new plan, at T2 = 19/16 (mission clock):
    #   agent 0 sets off at 5/4 > T2: covered max(0, 19/16 - 5/4) = 0; free where it
    #     stands (3/16, 13/16); executed 0; reached 5/4; ready = max(19/16, 5/4) = 5/4 (carried)
    #   agent 1 set off at 9/8: covered 1/16 of its flight home, free at
    #     (13/16, 11/16 - 1/16) = (13/16, 5/8); executed 1/16; ready = 9/8 + 1/16 = 19/16
    #   agent 2 set off at 9/8 at home with no area: its route (length 0) is done;
    #     reached 9/8; ready = 19/16
    # B is not begun, so it is left, again agent 0's: 5/4 + 1 = 9/4. Agent 1 flies home
    # 5/8 - 1/16 = 9/16: 19/16 + 9/16 = 7/4. Mission makespan 9/4, as after the first cut.
    t2 = 1.1875
    second = replan.split(first.instance, PLAN_B, t2)
    np.testing.assert_array_equal(second.instance.agents, [[0.1875, 0.8125], [0.8125, 0.625], [0.4375, 0.0625]])
    np.testing.assert_array_equal(second.executed, [0.0, 0.0625, 0.0])
    np.testing.assert_array_equal(second.reached, [1.25, 1.1875, 1.125])
    np.testing.assert_array_equal(second.done, [False, False, True])
    np.testing.assert_array_equal(second.ready, [1.25, 1.1875, 1.1875])
    np.testing.assert_array_equal(second.instance.ready, np.float32([1.25, 1.1875, 1.1875]))
    assert second.finished == ((), (), ()) and second.left.tolist() == [0]
    assert second.mission_makespan(PLAN_B) == 2.25
    # A third cut at T3 = 7/4: agent 0 (set off at 5/4) covered 1/2: it is in B's scan
    # ([1/4, 5/8] of its route), free at B's exit (3/16, 7/16) at 5/4 + 5/8 = 15/8;
    # agent 1 (set off at 19/16) covered 9/16, its whole flight home: done at 7/4;
    # agent 2 done, reached 19/16. Nothing is left: agent 0 flies home 3/8, 15/8 + 3/8 = 9/4;
    # agents 1 and 2 count 7/4 and 19/16. Mission makespan 9/4.
    third = replan.split(second.instance, PLAN_B, 1.75)
    np.testing.assert_array_equal(third.executed, [0.625, 0.5625, 0.0])
    np.testing.assert_array_equal(third.reached, [1.875, 1.75, 1.1875])
    np.testing.assert_array_equal(third.done, [False, True, True])
    np.testing.assert_array_equal(third.ready, [1.875, 1.75, 1.75])
    assert third.num_left == 0 and third.finished == ((0,), (), ())
    assert third.mission_makespan(None) == 2.25


def test_under_sum_ready_stays_zero():
    summed = problem.with_objective(MAP, "sum")
    cut = replan.split(summed, PLAN, T1, B)
    assert cut.instance.objective == "sum"
    np.testing.assert_array_equal(cut.instance.ready, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(cut.executed, [1.25, 1.125, 0.75])
    # One number per agent, as missions under "sum" pass them: still no ready.
    cut = replan.split(summed, PLAN, [1.125, 0.5, 0.25])
    np.testing.assert_array_equal(cut.instance.ready, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(cut.executed, [1.25, 0.5, 0.5])


def test_replan_gives_the_mission_makespan():
    result = replan.replan(MAP, PLAN, T1, B, "heuristic:nearest")
    assert result.split.instance.objective == "makespan"
    span = float(problem.evaluate(result.split.instance, result.solution)[1])
    assert result.mission_makespan == pytest.approx(span)
    assert result.mission_makespan >= 2.25 - 1e-6  # B's best plan is the hand-made one
    done = replan.replan(MAP, PLAN, 5.0, None, "heuristic:nearest")
    assert done.solution is None and done.mission_makespan == 2.0


# ------------------------------------------------------------- the command and the service



@pytest.fixture
def files(tmp_path):
    io.save_instance(tmp_path / "map.json", MAP)
    io.save_solution_json(tmp_path / "plan.json", PLAN, sum(TOURS), 2.0, num_agents=3)
    (tmp_path / "b.json").write_text(json.dumps({"centers": B[0], "half_sizes": B[1]}))
    return tmp_path


def test_the_map_file_carries_the_objective(files):
    assert json.loads((files / "map.json").read_text())["objective"] == "makespan"


@pytest.mark.parametrize("suffix", ["json", "npz"])
def test_replan_command_keeps_the_objective_and_the_clock(files, capsys, suffix):
    out, new_map = files / f"new_plan.{suffix}", files / f"new_map.{suffix}"
    code, stdout, err = run(capsys, "replan", files / "map.json", files / "plan.json", "--at", T1,
                             "--add", files / "b.json", "--out", out, "--map-out", new_map,
                             "--method", "heuristic:nearest")
    assert code == 0, err
    instances, _ = io.read_instances(new_map)
    assert instances.objective == "makespan"
    np.testing.assert_array_equal(instances.ready[0], [1.25, 1.125, 1.125])
    if suffix == "json":
        data = json.loads(new_map.read_text())
        assert data["objective"] == "makespan" and data["ready"] == [1.25, 1.125, 1.125]
    solution = io.read_solutions(out, instances)[0]
    want = float(problem.evaluate(jax.tree.map(lambda x: x[0], instances), jax.tree.map(lambda x: x[0], solution))[1])
    span = json.loads(out.read_text())["makespan"] if suffix == "json" else io.stored_makespan(out)[0]
    assert float(span) == pytest.approx(want)
    assert f"mission makespan {want:.6f}" in stdout


def test_replan_command_with_nothing_left_gives_the_mission_makespan(files, capsys):
    code, stdout, err = run(capsys, "replan", files / "map.json", files / "plan.json", "--at", 5,
                             "--out", files / "new.json", "--method", "heuristic:nearest")
    assert code == 0, err
    assert "mission makespan 2.000000" in stdout


def test_replan_command_under_sum_writes_no_ready(files, capsys):
    io.save_instance(files / "sum.json", problem.with_objective(MAP, "sum"))
    code, stdout, err = run(capsys, "replan", files / "sum.json", files / "plan.json", "--at", T1,
                             "--add", files / "b.json", "--out", files / "new.json",
                             "--map-out", files / "new_map.json", "--method", "heuristic:nearest")
    assert code == 0, err
    data = json.loads((files / "new_map.json").read_text())
    assert "objective" not in data and "ready" not in data
    assert "mission makespan" not in stdout


def test_service_replan_keeps_the_objective_and_the_clock():
    """The /replan handler in-process (the HTTP server of tests/test_service.py
    warms the model for minutes; the handler is what this file is about)."""
    from armata_jax import service

    body = {"map": io.instance_json(MAP), "plan": io.solution_json(PLAN, sum(TOURS), 2.0, 3), "at": T1,
            "add": {"centers": B[0], "half_sizes": B[1]}, "method": "heuristic:nearest"}
    limits = service.Limits()
    engine = service.Engine(None, limits)
    answer = engine._replan(service.replan_job(body, limits, "greedy"))[0]
    assert answer["map"]["objective"] == "makespan" and answer["map"]["ready"] == [1.25, 1.125, 1.125]
    assert answer["mission_makespan"] == pytest.approx(answer["plan"]["makespan"])
    new_map = io.instance_from_json(answer["map"])
    new_plan = io.routes_to_solution(answer["plan"]["routes"])
    assert answer["plan"]["makespan"] == pytest.approx(float(problem.evaluate(new_map, new_plan)[1]))
    summed = engine._replan(service.replan_job({**body, "map": io.instance_json(problem.with_objective(MAP, "sum"))},
                                               limits, "greedy"))[0]
    assert "objective" not in summed["map"] and "ready" not in summed["map"]
    assert summed["mission_makespan"] is None
