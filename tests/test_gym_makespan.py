"""armata_jax.gym under the "makespan" objective: rewards, infos, refusals, the policy."""

import re
import warnings

import pytest

gymnasium = pytest.importorskip("gymnasium")

import jax
import numpy as np
from gymnasium.utils.env_checker import check_env

from armata_jax import env as aenv
from armata_jax import generator, inference, pipeline, problem, replan
from armata_jax import gym as agym
from tests.conftest import assert_valid_solution, take

M, N = 3, 8
READY = np.array([0.0, 0.4, 1.5], np.float32)  # agent 2 is free late: it sets the makespan


def makespan_map(seed=7, ready=READY):
    inst = generator.generate(jax.random.PRNGKey(seed), M, N)
    return problem.with_objective(inst.replace(ready=jax.numpy.asarray(ready)), "makespan")


def masked_sample(space, info):
    return space.sample(mask=(info["action_mask"], np.ones(4, np.int8), np.ones(2, np.int8)))


def final_state(inst, sol):
    """The env state after the decisions of ``sol``."""
    state = aenv.reset(inst)
    for t in range(int(np.sum(np.asarray(sol.area) >= 0))):
        state = aenv.step(state, aenv.Action(sol.area[t], sol.corner[t], sol.pattern[t]))
    return state


def random_episode(environment, seed):
    """``(rewards, infos)`` of a random legal episode, reset's info first."""
    environment.action_space.seed(seed)
    obs, info = environment.reset(seed=seed)
    rewards, infos, terminated = [], [info], False
    while not terminated:
        assert obs in environment.observation_space
        obs, reward, terminated, _, info = environment.step(masked_sample(environment.action_space, info))
        rewards.append(reward)
        infos.append(info)
    return np.array(rewards), infos


def test_return_is_minus_the_objective_cost_and_info_reports_both_figures():
    inst = makespan_map()
    environment = agym.ArmataEnv(instance=inst)
    assert environment.objective == "makespan"
    for seed in (0, 1):
        rewards, infos = random_episode(environment, seed)
        sol = environment.solution
        assert_valid_solution(sol, M, N)
        total, span = (float(x) for x in problem.evaluate(inst, sol))
        state = final_state(environment.instance, sol)
        np.testing.assert_allclose(-rewards.sum(), float(aenv.objective_cost(state)), rtol=1e-6)
        np.testing.assert_allclose(-rewards.sum(), span + aenv.MAKESPAN_TIE_WEIGHT * total, rtol=1e-5)
        np.testing.assert_allclose(infos[-1]["makespan"], span, rtol=1e-6)
        np.testing.assert_allclose(infos[-1]["cost"], total, rtol=1e-6)
        # Each reward is minus the decision's increase of the objective cost, from 0 before the first.
        so_far = np.array([0.0] + [info["makespan"] + aenv.MAKESPAN_TIE_WEIGHT * info["cost"]
                                   for info in infos[1:]])
        np.testing.assert_allclose(rewards, -np.diff(so_far), rtol=1e-5, atol=1e-6)


def test_ready_times_count_in_the_makespan():
    inst = makespan_map()
    environment = agym.ArmataEnv(instance=inst)
    obs, info = environment.reset(seed=0)
    np.testing.assert_array_equal(obs["ready"], READY)
    assert obs["objective"] == problem.OBJECTIVES.index("makespan")
    assert info["makespan"] == pytest.approx(float(READY.max())) and info["cost"] == 0.0
    actions = [(t, 0, 0) for t in range(N)]  # agent a takes the areas a, a + m, ...
    for action in actions:
        obs, _, _, _, info = environment.step(np.array(action))
    tours = np.asarray(problem.agent_costs(inst, *(np.array(actions, np.int32).T)), np.float64)
    np.testing.assert_allclose(info["makespan"], np.max(READY + tours), rtol=1e-6)
    # The same decisions on the map with every agent free at 0: a smaller makespan, the same total.
    at_zero = agym.ArmataEnv(instance=makespan_map(ready=np.zeros(M, np.float32)))
    at_zero.reset(seed=0)
    for action in actions:
        _, _, _, _, zero_info = at_zero.step(np.array(action))
    assert zero_info["cost"] == pytest.approx(info["cost"], rel=1e-6)
    np.testing.assert_allclose(zero_info["makespan"], np.max(tours), rtol=1e-6)
    assert zero_info["makespan"] < info["makespan"]


def test_generated_maps_get_the_objective_and_check_env_passes():
    environment = gymnasium.make(agym.ENV_ID, num_agents=M, num_areas=N, objective="makespan")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(environment.unwrapped)
    assert [str(w.message) for w in caught] == []
    environment = agym.ArmataEnv(M, N, objective="makespan")
    rewards, infos = random_episode(environment, 3)
    inst = environment.instance
    assert inst.objective == "makespan" and not np.any(np.asarray(inst.ready))
    total, span = problem.evaluate(inst, environment.solution)
    np.testing.assert_allclose(-rewards.sum(), float(span) + aenv.MAKESPAN_TIE_WEIGHT * float(total), rtol=1e-5)
    # The same map and decisions under "sum": its rewards, its info["makespan"] too.
    summed = agym.ArmataEnv(M, N)
    sum_rewards, sum_infos = random_episode(summed, 3)
    np.testing.assert_allclose(-sum_rewards.sum(), float(total), rtol=1e-5)
    np.testing.assert_allclose(sum_infos[-1]["makespan"], infos[-1]["makespan"], rtol=1e-6)
    assert summed.objective == "sum" and sum_infos[0]["makespan"] == 0.0


def test_a_map_of_another_objective_is_refused():
    inst = makespan_map()
    summed = problem.with_objective(inst, "sum")
    with pytest.raises(ValueError, match="objective must be one of 'sum', 'makespan', got 'max'"):
        agym.ArmataEnv(M, N, objective="max")
    with pytest.raises(ValueError, match="objective must be one of"):
        agym.ArmataVectorEnv(2, M, N, objective=3)
    with pytest.raises(ValueError, match="objective='sum' conflicts with the instance's 'makespan'"):
        agym.ArmataEnv(instance=inst, objective="sum")
    assert agym.ArmataEnv(instance=inst, objective="makespan").objective == "makespan"
    with pytest.raises(ValueError, match=re.escape(
            """options["instance"] has objective 'makespan'; this environment's is 'sum'""")):
        agym.ArmataEnv(M, N).reset(options={"instance": inst})
    with pytest.raises(ValueError, match=re.escape(
            """options["instance"] has objective 'sum'; this environment's is 'makespan'""")):
        agym.ArmataEnv(M, N, objective="makespan").reset(options={"instance": summed})
    with pytest.raises(ValueError, match=re.escape("""options["instance"] has objective 'makespan'""")):
        agym.ArmataVectorEnv(2, M, N).reset(options={"instance": inst})
    batch = jax.tree_util.tree_map(lambda *xs: np.stack(xs), inst, inst)
    with pytest.raises(ValueError, match=re.escape("""options["instance"][0] has objective 'makespan'""")):
        agym.ArmataVectorEnv(2, M, N).reset(options={"instance": batch})
    plan = take(pipeline.solve("heuristic:nearest", jax.tree_util.tree_map(lambda x: x[None], summed)).solution, 0)
    cut = replan.split(summed, plan, 0.0)
    with pytest.raises(ValueError, match=re.escape(
            """options["mid_mission"].instance has objective 'sum'; this environment's is 'makespan'""")):
        agym.ArmataEnv(M, N, objective="makespan").reset(options={"mid_mission": cut})


def test_mid_mission_under_makespan_starts_at_the_cut_ready():
    inst = makespan_map(ready=np.zeros(M, np.float32))
    plan = take(pipeline.solve("heuristic:nearest", jax.tree_util.tree_map(lambda x: x[None], inst)).solution, 0)
    cut = replan.split(inst, plan, 0.3)
    environment = agym.ArmataEnv(M, cut.num_left, objective="makespan")
    obs, info = environment.reset(options={"mid_mission": cut})
    np.testing.assert_allclose(obs["ready"], cut.ready, rtol=1e-6)
    assert np.all(cut.ready >= 0.3) and info["makespan"] >= 0.3
    terminated, ret = False, 0.0
    while not terminated:
        obs, reward, terminated, _, info = environment.step(masked_sample(environment.action_space, info))
        ret += reward
    total, span = (float(x) for x in problem.evaluate(cut.instance, environment.solution))
    np.testing.assert_allclose([-ret, info["makespan"]], [span + aenv.MAKESPAN_TIE_WEIGHT * total, span], rtol=1e-5)


def test_vector_env_under_makespan_matches_single_envs_across_autoresets():
    num_envs, seed = 3, 4
    vec = agym.ArmataVectorEnv(num_envs, M, N, objective="makespan")
    singles = [agym.ArmataEnv(M, N, objective="makespan") for _ in range(num_envs)]
    obs, info = vec.reset(seed=seed)
    for i, e in enumerate(singles):
        _, single_info = e.reset(seed=seed + i)
        assert info["makespan"][i] == single_info["makespan"]
    assert np.all(info["_makespan"]) and np.all(obs["objective"] == 1)
    rng = np.random.default_rng(0)
    for episode in range(2):  # the second after the next-step autoreset (reward 0)
        returns = np.zeros(num_envs)
        for t in range(N):
            actions = np.stack([[rng.choice(np.flatnonzero(info["action_mask"][i])), rng.integers(4),
                                 rng.integers(2)] for i in range(num_envs)])
            obs, rewards, terminated, _, info = vec.step(actions)
            for i, e in enumerate(singles):
                _, r, term, _, single_info = e.step(actions[i])
                np.testing.assert_allclose(rewards[i], r, rtol=1e-6, atol=1e-7)
                np.testing.assert_allclose(info["makespan"][i], single_info["makespan"], rtol=1e-6)
                assert terminated[i] == term
            returns += rewards
        assert terminated.all()
        sols = vec.solutions
        for i in range(num_envs):
            inst_i = take(vec.instances, i)
            total, span = (float(x) for x in problem.evaluate(inst_i, take(sols, i)))
            np.testing.assert_allclose(-returns[i], span + aenv.MAKESPAN_TIE_WEIGHT * total, rtol=1e-5)
            np.testing.assert_allclose(info["makespan"][i], span, rtol=1e-6)
        obs, rewards, terminated, _, info = vec.step(np.zeros((num_envs, 3), np.int64))
        assert np.all(rewards == 0.0) and not terminated.any() and np.all(obs["step"] == 0)
        for e in singles:
            e.reset()


def test_model_policy_plans_under_the_map_objective():
    inst = makespan_map()
    one = jax.tree_util.tree_map(lambda x: x[None], inst)
    policy = agym.ModelPolicy(inference.SHIPPED_MODEL, method="augment:8")
    solved = pipeline.solve("augment:8", one, model=(policy.variables, policy.config))
    want = np.stack([np.asarray(solved.solution.area[0]), np.asarray(solved.solution.corner[0]),
                     np.asarray(solved.solution.pattern[0])], axis=1)
    environment = agym.ArmataEnv(instance=inst)
    obs, _ = environment.reset(seed=0)
    terminated, actions, ret = False, [], 0.0
    while not terminated:
        actions.append(policy(obs))
        obs, reward, terminated, _, info = environment.step(actions[-1])
        ret += reward
    np.testing.assert_array_equal(np.stack(actions), want)
    total, span = (float(x) for x in problem.evaluate(inst, take(solved.solution, 0)))
    np.testing.assert_allclose([-ret, info["makespan"]], [span + aenv.MAKESPAN_TIE_WEIGHT * total, span], rtol=1e-5)
    # The same geometry under "sum" is another map: its own plan (on this map, another one).
    summed = agym.ArmataEnv(instance=problem.with_objective(inst, "sum"))
    sum_obs, _ = summed.reset(seed=0)
    policy(sum_obs)
    plans = {plan.instance.objective: plan.actions for plan in policy._caches.values()}
    assert sorted(plans) == ["makespan", "sum"] and not np.array_equal(plans["sum"], plans["makespan"])


def test_model_policy_without_checkpoint_uses_the_shipped_model_of_the_objective():
    obs, _ = agym.ArmataEnv(instance=makespan_map()).reset(seed=0)
    policy = agym.ModelPolicy()
    variables, config = inference.load_model(objective="makespan")
    solved = pipeline.solve("greedy+raw", jax.tree_util.tree_map(lambda x: x[None], makespan_map()),
                            model=(variables, config))
    np.testing.assert_array_equal(policy(obs), [int(solved.solution.area[0, 0]), int(solved.solution.corner[0, 0]),
                                                int(solved.solution.pattern[0, 0])])
