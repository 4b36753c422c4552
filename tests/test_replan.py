"""Replanning (PROBLEM.md): the split of a plan at a moment T against a
hand-worked example, the re-made plan, and bad input refused."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import io, problem, replan
from tests import reference
from tests.commands import run

# Two agents, four areas of side 1/8 scanned in 2 lanes (swath 1/8): each scan
# is 3/8 long. Every coordinate is a multiple of 1/16, so every length is exact.
#   agent 0: start (3/16, 1/16) -> area 0 from corner 0, pattern 0 (exit corner 3)
#            -> area 1 from corner 0, pattern 0 (exit corner 3) -> home (1/16, 13/16)
#            flight 1/8 [0, 1/8], scan [1/8, 1/2], flight 3/8 [1/2, 7/8],
#            scan [7/8, 5/4], home 1/8 [5/4, 11/8]
#   agent 1: start (13/16, 1/16) -> area 2 from corner 1, pattern 0 (exit corner 2)
#            -> area 3 from corner 2, pattern 1 (exit corner 3) -> home (11/16, 15/16)
#            flight 1/8 [0, 1/8], scan [1/8, 1/2], flight 1/2 [1/2, 1],
#            scan [1, 11/8], home 1/8 [11/8, 3/2]
MAP = problem.make_instance(
    [[0.1875, 0.0625], [0.8125, 0.0625]],
    [[0.25, 0.25], [0.25, 0.75], [0.75, 0.25], [0.75, 0.75]],
    [0.0625] * 4, swath=0.125, homes=[[0.0625, 0.8125], [0.6875, 0.9375]],
)
PLAN = problem.Solution(agent=jnp.array([0, 1, 0, 1], jnp.int32), area=jnp.array([0, 2, 1, 3], jnp.int32),
                        corner=jnp.array([0, 1, 0, 2], jnp.int32), pattern=jnp.array([0, 0, 0, 1], jnp.int32))
TOTAL = 1.375 + 1.5

# T -> (free points, executed per agent, finished per agent, areas left)
CASES = {
    0.0625: ([[0.1875, 0.125], [0.8125, 0.125]], [0.0625, 0.0625], ((), ()), [0, 1, 2, 3]),  # in flight
    0.25: ([[0.1875, 0.3125], [0.8125, 0.3125]], [0.5, 0.5], ((0,), (2,)), [1, 3]),  # mid-scan: at the exits
    0.5: ([[0.1875, 0.3125], [0.8125, 0.3125]], [0.5, 0.5], ((0,), (2,)), [1, 3]),  # scans just ended
    0.75: ([[0.1875, 0.5625], [0.8125, 0.5625]], [0.75, 0.75], ((0,), (2,)), [1, 3]),  # flying on
    # Agent 0 mid-scan; agent 1 reaches its entry corner exactly at T: not begun.
    1.0: ([[0.1875, 0.8125], [0.8125, 0.8125]], [1.25, 1.0], ((0, 1), (2,)), [3]),
    # Agent 0 after its last area, flying home; agent 1 mid-scan of its last.
    1.3125: ([[0.125, 0.8125], [0.6875, 0.8125]], [1.3125, 1.375], ((0, 1), (2, 3)), []),
    # Agent 0 home; agent 1 flying home.
    1.4375: ([[0.0625, 0.8125], [0.6875, 0.875]], [1.375, 1.4375], ((0, 1), (2, 3)), []),
    5.0: ([[0.0625, 0.8125], [0.6875, 0.9375]], [1.375, 1.5], ((0, 1), (2, 3)), []),  # past the makespan
}


def test_the_example_costs_what_it_says():
    np.testing.assert_allclose(reference.instance_costs(MAP, PLAN), [1.375, 1.5])
    assert float(problem.evaluate(MAP, PLAN)[0]) == TOTAL


@pytest.mark.parametrize("at", sorted(CASES))
def test_split_matches_the_hand_worked_example(at):
    free, executed, finished, left = CASES[at]
    cut = replan.split(MAP, PLAN, at)
    np.testing.assert_array_equal(cut.instance.agents, np.float32(free))
    np.testing.assert_array_equal(cut.executed, executed)
    assert cut.executed_cost == sum(executed)
    assert cut.finished == finished
    np.testing.assert_array_equal(cut.left, left)
    assert cut.num_left == len(left) and cut.num_arrived == 0
    np.testing.assert_array_equal(cut.instance.centers, MAP.centers[np.asarray(left, int)].reshape(-1, 2))
    np.testing.assert_array_equal(cut.instance.homes, MAP.homes)
    assert float(cut.instance.swath) == 0.125 and bool(cut.instance.return_to_start)


def test_open_tours_stay_at_their_last_exit():
    cut = replan.split(MAP.replace(return_to_start=jnp.asarray(False)), PLAN, 5.0)
    np.testing.assert_array_equal(cut.instance.agents, [[0.1875, 0.8125], [0.6875, 0.8125]])
    np.testing.assert_array_equal(cut.executed, [1.25, 1.375])


def test_at_zero_the_new_instance_is_the_map():
    cut = replan.split(MAP, PLAN, 0.0)
    for got, want in zip(jax.tree.leaves(cut.instance), jax.tree.leaves(MAP)):
        np.testing.assert_array_equal(got, want)
        assert got.dtype == want.dtype
    assert cut.executed_cost == 0.0 and cut.finished == ((), ())
    # An agent starting on its first entry corner has not begun it at T = 0 either.
    on_corner = MAP.replace(agents=MAP.agents.at[0].set(jnp.array([0.1875, 0.1875])))
    assert replan.split(on_corner, PLAN, 0.0).num_left == 4


def test_past_the_makespan_nothing_is_left():
    result = replan.replan(MAP, PLAN, 5.0, method="heuristic:nearest")
    assert result.split.num_left == 0 and result.solution is None
    assert result.split.executed_cost == TOTAL and result.cost == 0.0 and result.mission_cost == TOTAL


def test_continuing_the_plan_costs_the_plan():
    # With nothing left, the new plan is the flights home: the mission costs the plan.
    result = replan.replan(MAP, PLAN, 1.3125, method="heuristic:nearest")
    assert result.solution is None
    assert result.cost == pytest.approx(0.0625 + 0.125) and result.mission_cost == pytest.approx(TOTAL)


@pytest.mark.parametrize("method", ["heuristic:nearest", "exact", "greedy+refine"])
def test_replan_with_arrived_areas(method):
    arrived = ([[0.5, 0.5], [0.5, 0.125]], [0.0625, 0.0625])
    result = replan.replan(MAP, PLAN, 0.25, arrived, method)
    cut = result.split
    assert cut.num_arrived == 2 and cut.num_left == 4
    np.testing.assert_array_equal(cut.instance.centers, [[0.25, 0.75], [0.75, 0.75], [0.5, 0.5], [0.5, 0.125]])
    io.validate_solutions(cut.instance, result.solution)
    want = reference.instance_costs(cut.instance, result.solution).sum()
    assert result.cost == pytest.approx(want, rel=1e-6)
    assert result.mission_cost == pytest.approx(1.0 + want, rel=1e-6)


def test_arrived_areas_may_cover_finished_ones():
    cut = replan.split(MAP, PLAN, 0.25, ([[0.26, 0.26]], [0.0625]))  # over area 0, finished
    assert cut.num_left == 3


@pytest.mark.parametrize("at,arrived,plan,match", [
    (-0.5, None, PLAN, r"the moment T must be a finite number >= 0, got -0.5"),
    (float("nan"), None, PLAN, r"the moment T must be a finite number >= 0"),
    ("soon", None, PLAN, r"the moment T must be a number, got 'soon'"),
    (0.25, ([[0.3, 0.75]], [0.0625]), PLAN,
     r"arrived area 0 \(centre \[0.3, 0.75\], half size 0.0625\) overlaps area 1 of the map .*which is not begun"),
    (0.25, ([[0.5, 0.5], [0.52, 0.5]], [0.0625, 0.0625]), PLAN, r"arrived areas: area 0 .*overlaps area 1"),
    (0.25, ([[0.99, 0.5]], [0.0625]), PLAN, r"arrived areas: area 0 .*is not inside the unit square"),
    (0.25, ([[0.5, 0.5]], [0.0625, 0.1]), PLAN, r"arrived areas: centers must be \(k, 2\) and half_sizes \(k,\)"),
    (0.25, None, jax.tree.map(lambda x: x[:3], PLAN), r"the plan does not fit the map: the solutions have n=3"),
    (0.25, None, PLAN.replace(agent=jnp.array([0, 0, 1, 1], jnp.int32)),
     r"the plan does not fit the map: decision 1 belongs to agent 0, breaking the round-robin order"),
])
def test_bad_input_refused(at, arrived, plan, match):
    with pytest.raises(io.InvalidInputError, match=match):
        replan.split(MAP, plan, at, arrived)


def test_gym_resets_from_a_mid_mission_state():
    pytest.importorskip("gymnasium")
    from armata_jax import gym as agym

    cut = replan.split(MAP, PLAN, 0.75, ([[0.5, 0.5]], [0.0625]))
    environment = agym.ArmataEnv(num_agents=2, num_areas=3)
    obs, info = environment.reset(options={"mid_mission": cut})
    np.testing.assert_array_equal(obs["agents"], np.float32(CASES[0.75][0]))
    np.testing.assert_array_equal(obs["position"], obs["agents"])
    np.testing.assert_array_equal(obs["homes"], MAP.homes)
    assert info["executed_cost"] == 1.5 and info["cost"] == 0.0
    terminated, flown = False, 0.0
    while not terminated:
        area = int(np.flatnonzero(info["action_mask"])[0])
        obs, reward, terminated, _, info = environment.step(np.array([area, 0, 0]))
        flown -= reward
    want = reference.instance_costs(cut.instance, environment.solution).sum()
    assert flown == pytest.approx(want, rel=1e-6) and info["cost"] == pytest.approx(want, rel=1e-6)
    with pytest.raises(ValueError, match=r"has m=2, n=2; this environment has m=2, n=3"):
        environment.reset(options={"mid_mission": replan.split(MAP, PLAN, 0.75)})
    with pytest.raises(ValueError, match=r"must be a replan.Split"):
        environment.reset(options={"mid_mission": MAP})
    with pytest.raises(ValueError, match=r"leaves no area to plan"):
        environment.reset(options={"mid_mission": replan.split(MAP, PLAN, 5.0)})


# ------------------------------------------------------------- the command



@pytest.fixture
def files(tmp_path):
    """The example's map and plan as JSON files, and one arrived area."""
    io.save_instance(tmp_path / "map.json", MAP)
    io.save_solution_json(tmp_path / "plan.json", PLAN, TOTAL, 1.5, num_agents=2)
    (tmp_path / "new.json").write_text('{"centers": [[0.5, 0.5]], "half_sizes": [0.0625]}')
    return tmp_path


@pytest.mark.parametrize("suffix", ["json", "npz"])
def test_replan_command(files, capsys, suffix):
    out, new_map = files / f"new_plan.{suffix}", files / f"new_map.{suffix}"
    code, stdout, err = run(capsys, "replan", files / "map.json", files / "plan.json", "--at", 0.25,
                             "--add", files / "new.json", "--out", out, "--map-out", new_map,
                             "--method", "heuristic:nearest+refine")
    assert code == 0, err
    assert "at T=0.25: executed cost 1.000000; 2 areas not begun, 1 arrived" in stdout
    instances, _ = io.read_instances(new_map)
    np.testing.assert_array_equal(instances.centers[0], [[0.25, 0.75], [0.75, 0.75], [0.5, 0.5]])
    np.testing.assert_array_equal(instances.agents[0], [[0.1875, 0.3125], [0.8125, 0.3125]])
    np.testing.assert_array_equal(instances.homes[0], MAP.homes)
    solution, cost, _, _ = io.read_solutions(out, instances)
    want = reference.instance_costs(take0(instances), take0(solution)).sum()
    assert float(cost[0]) == pytest.approx(want, rel=1e-6)
    assert f"cost {want:.6f}" in stdout and f"mission cost {1.0 + want:.6f}" in stdout
    code, stdout, err = run(capsys, "score", new_map, out)
    assert code == 0, err


def take0(tree):
    return jax.tree.map(lambda x: x[0], tree)


def test_replan_command_with_nothing_left(files, capsys):
    code, stdout, _ = run(capsys, "replan", files / "map.json", files / "plan.json", "--at", 9,
                           "--out", files / "new.json.npz", "--method", "heuristic:nearest")
    assert code == 0
    assert f"no area is left: the flights home cost 0.000000; mission cost {TOTAL:.6f}; wrote nothing" in stdout
    assert not (files / "new.json.npz").exists()


@pytest.mark.parametrize("argv,match", [
    (["--at", "-1"], r"the moment T must be a finite number >= 0, got -1.0"),
    (["--at", "nan"], r"the moment T must be a finite number >= 0"),
    (["--at", "soon"], r"argument --at: invalid float value: 'soon'"),
    (["--at", "0.25", "--add", "overlap.json"], r"arrived area 0 .*overlaps area 1 of the map"),
    (["--at", "0.25", "--add", "overlap2.json"], r"overlap2.json: area 0 .*overlaps area 1"),
    (["--at", "0.25", "--plan", "other.json"], r"other.json: there are 3 routes, but the instance has m=2 agents"),
    (["--at", "0.25", "--method", "heuristic:nearest", "--checkpoint", "x"],
     r"--checkpoint and --raw-modes apply to the model's methods, not heuristic:nearest"),
    (["--at", "0.25", "--method", "exact+sample:3"], r"unknown method"),
])
def test_replan_command_refuses_bad_input(files, capsys, argv, match):
    (files / "overlap.json").write_text('{"centers": [[0.3, 0.75]], "half_sizes": [0.0625]}')
    (files / "overlap2.json").write_text('{"centers": [[0.5, 0.5], [0.52, 0.5]], "half_sizes": [0.0625, 0.0625]}')
    (files / "other.json").write_text('{"routes": [[[0, 0, 0]], [[1, 0, 0]], [[2, 0, 0]]]}')
    plan = files / "plan.json"
    if "--plan" in argv:
        i = argv.index("--plan")
        plan, argv = files / argv[i + 1], argv[:i] + argv[i + 2:]
    argv = [files / a if a.endswith(".json") else a for a in argv]
    code, stdout, err = run(capsys, "replan", files / "map.json", plan, "--out", files / "out.json", *argv)
    assert code == 2
    assert err.startswith("armata: error: ") and err.count("\n") == 1, err
    assert re.search(match, err), err
    assert not (files / "out.json").exists()


def test_solve_accepts_mid_mission_maps(tmp_path, capsys):
    """Held-out maps as a replan makes them (agents on and inside areas, homes
    apart, arrived areas), solved by `armata solve` as a new user would: valid
    plans whose reported costs are the independent scorer's."""
    from armata_jax import generator, policies

    maps = generator.generate_batch(jax.random.PRNGKey(11), 4, 16, 2)
    plans = policies.solve_batch(maps, "nearest", jax.random.PRNGKey(0))
    for b in range(2):
        one, plan = take_b(maps, b), take_b(plans, b)
        span = float(problem.evaluate(one, plan)[1])
        cut = replan.split(one, plan, 0.4 * span, ([[0.5 + 0.03 * b, 0.02]], [0.015]))
        assert cut.num_arrived == 1 and cut.num_left >= 2
        io.save_instance(tmp_path / f"mid{b}.json", cut.instance)
        for method in ("greedy", "heuristic:nearest+refine@0.05"):
            out = tmp_path / f"plan{b}_{method.replace(':', '_')}.json"
            code, _, err = run(capsys, "solve", tmp_path / f"mid{b}.json", "--out", out, "--method", method)
            assert code == 0, err
            solution, cost, _, _ = io.read_solutions(out, jax.tree.map(lambda x: x[None], cut.instance))
            want = reference.instance_costs(cut.instance, take0(solution)).sum()
            assert float(cost[0]) == pytest.approx(want, rel=1e-5)


def take_b(tree, b):
    return jax.tree.map(lambda x: x[b], tree)


def test_areas_file(tmp_path):
    path = tmp_path / "a.json"
    path.write_text('{"centers": [[0.5, 0.5], [0.2, 0.2]], "half_sizes": [0.01, 0.02]}')
    centers, half = io.load_areas(path)
    np.testing.assert_array_equal(centers, [[0.5, 0.5], [0.2, 0.2]])
    np.testing.assert_array_equal(half, [0.01, 0.02])
    for text, match in (('{"centers": [[0.5, 0.5]]}', r"missing key\(s\) half_sizes"),
                        ('{"centers": [[0.5, 0.5]], "half_sizes": [0.01], "agents": []}', r"unknown key\(s\) agents"),
                        ('{"centers": [[0.5, 0.5]], "half_sizes": [-0.01]}', r"non-positive half size"),
                        ('[1]', r"must hold a JSON object")):
        path.write_text(text)
        with pytest.raises(io.InvalidInputError, match=match):
            io.load_areas(path)


def test_python_api():
    import armata_jax as aj

    plan = aj.solve(MAP, method="heuristic:nearest")
    cut, want = aj.split_plan(MAP, plan, 0.25), replan.split(MAP, plan.solution, 0.25)
    assert cut.finished == want.finished and cut.executed_cost == want.executed_cost
    later = aj.remake_plan(jax.tree.map(lambda x: x[None], MAP), plan, 0.25, ([[0.5, 0.5]], [0.0625]),
                           "heuristic:nearest+refine", key=3)
    assert later.split.num_left == 3
    assert later.mission_cost == pytest.approx(later.split.executed_cost + later.cost)
    assert later.cost == pytest.approx(reference.instance_costs(later.split.instance, later.solution).sum(), rel=1e-6)


def test_an_agent_with_no_area_flies_home():
    idle = problem.make_instance(
        [[0.1875, 0.0625], [0.8125, 0.0625], [0.5, 0.0625]], [[0.25, 0.25], [0.75, 0.25]], [0.0625] * 2,
        swath=0.125, homes=[[0.1875, 0.0625], [0.8125, 0.0625], [0.5, 0.3125]])
    plan = problem.Solution(agent=jnp.array([0, 1], jnp.int32), area=jnp.array([0, 1], jnp.int32),
                            corner=jnp.array([0, 1], jnp.int32), pattern=jnp.array([0, 0], jnp.int32))
    cut = replan.split(idle, plan, 0.125)  # agents 0 and 1 reach their entries exactly now
    np.testing.assert_array_equal(cut.instance.agents, [[0.1875, 0.1875], [0.8125, 0.1875], [0.5, 0.1875]])
    np.testing.assert_array_equal(cut.executed, [0.125] * 3)
    assert cut.finished == ((), (), ()) and cut.num_left == 2
    cut = replan.split(idle, plan, 1.0)
    np.testing.assert_array_equal(cut.instance.agents[2], [0.5, 0.3125])
    assert cut.executed[2] == 0.25 and cut.executed_cost == pytest.approx(float(problem.evaluate(idle, plan)[0]))
