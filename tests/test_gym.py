"""armata_jax.gym: the Gymnasium environments and the model policy."""

import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

gymnasium = pytest.importorskip("gymnasium")

import jax
import numpy as np
from gymnasium.utils.env_checker import check_env

import armata_jax as aj
from armata_jax import generator, inference, io, model_policy, pipeline, plot, problem
from armata_jax import gym as agym
from tests.conftest import assert_valid_solution, take

M, N = 3, 8
EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "maps_m5_n40.npz"


def masked_sample(space, info):
    """A random legal action: one int8 mask per component of MultiDiscrete([n, 4, 2])."""
    return space.sample(mask=(info["action_mask"], np.ones(4, np.int8), np.ones(2, np.int8)))


def random_episode(env, seed):
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    ret, terminated, steps = 0.0, False, 0
    while not terminated:
        assert obs in env.observation_space
        obs, reward, terminated, truncated, info = env.step(masked_sample(env.action_space, info))
        assert truncated is False
        ret += reward
        steps += 1
    assert obs in env.observation_space
    return ret, steps, info


@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_check_env_passes_without_warnings(render_mode):
    # gymnasium.make gives the env a spec, without which check_env warns that
    # it cannot test the other render modes.
    env = gymnasium.make(agym.ENV_ID, num_agents=M, num_areas=N, render_mode=render_mode)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


def test_default_env_and_spaces():
    env = agym.ArmataEnv()
    assert (env.num_agents, env.num_areas) == (agym.DEFAULT_NUM_AGENTS, agym.DEFAULT_NUM_AREAS)
    assert env.action_space == gymnasium.spaces.MultiDiscrete([40, 4, 2])
    space = env.observation_space
    assert space["agent"] == gymnasium.spaces.Discrete(5)
    assert space["own"] == gymnasium.spaces.Discrete(41, start=-1)
    assert space["free"] == gymnasium.spaces.MultiBinary(40)
    obs, info = env.reset(seed=3)
    assert obs in space
    assert obs["step"] == 0 and obs["first"] == obs["last"] == obs["own"] == -1
    np.testing.assert_array_equal(obs["position"], obs["agents"])
    for key, sub in space.spaces.items():
        assert np.asarray(obs[key]).dtype == sub.dtype, key
    assert info["action_mask"].dtype == np.int8 and info["action_mask"].shape == (40,)
    assert info["cost"] == 0.0


def test_reset_seed_reproducible_and_seeds_differ():
    env = agym.ArmataEnv(M, N)
    a, _ = env.reset(seed=1)
    a_next, _ = env.reset()
    b, _ = env.reset(seed=1)
    b_next, _ = env.reset()
    c, _ = env.reset(seed=2)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
        np.testing.assert_array_equal(a_next[key], b_next[key])
    assert not np.array_equal(a["centers"], c["centers"])
    assert not np.array_equal(a["centers"], a_next["centers"])


def test_random_masked_episode_returns_minus_total_cost():
    env = agym.ArmataEnv(M, N, return_to_start=True)
    for seed in (0, 1):
        ret, steps, info = random_episode(env, seed)
        assert steps == N
        cost, _ = problem.evaluate(env.instance, env.solution)
        np.testing.assert_allclose(-ret, float(cost), rtol=1e-5)
        np.testing.assert_allclose(info["cost"], float(cost), rtol=1e-6)
        assert_valid_solution(env.solution, M, N)
        assert info["action_mask"].sum() == 0


def test_random_episode_without_return_to_start():
    env = agym.ArmataEnv(M, N, return_to_start=False)
    ret, _, _ = random_episode(env, 5)
    assert not bool(env.instance.return_to_start)
    np.testing.assert_allclose(-ret, float(problem.evaluate(env.instance, env.solution)[0]), rtol=1e-5)


def test_observation_follows_the_decisions():
    env = agym.ArmataEnv(M, N)
    obs, info = env.reset(seed=0)
    actions = [(2, 1, 0), (5, 3, 1), (0, 0, 1), (7, 2, 0)]
    for t, (area, corner, pattern) in enumerate(actions):
        assert obs["agent"] == t % M and obs["step"] == t
        obs, _, _, _, info = env.step(np.array([area, corner, pattern]))
        assert obs["free"][area] == 0 and info["action_mask"][area] == 0
        assert obs["first"] == actions[0][0] and obs["last"] == area
        exit_xy = np.asarray(problem.mode_table(env.instance).exit)[area, corner, pattern]
        np.testing.assert_array_equal(obs["position"][t % M], exit_xy)
    assert obs["own"] == actions[1][0]  # agent 1 moves at decision 4; its area is decision 1's
    sol = env.solution
    np.testing.assert_array_equal(np.asarray(sol.area), [2, 5, 0, 7, -1, -1, -1, -1])


def test_illegal_actions_raise():
    env = agym.ArmataEnv(M, N)
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(np.array([0, 0, 0]))
    env.reset(seed=0)
    env.step(np.array([3, 0, 0]))
    with pytest.raises(ValueError, match=r"illegal action \[3, 1, 1\] at decision 1: area 3 is already taken"):
        env.step(np.array([3, 1, 1]))
    with pytest.raises(ValueError, match="area 8 is out of range 0..7"):
        env.step(np.array([8, 0, 0]))
    with pytest.raises(ValueError, match="area -1 is out of range"):
        env.step(np.array([-1, 0, 0]))
    with pytest.raises(ValueError, match="corner 4 is out of range"):
        env.step(np.array([1, 4, 0]))
    with pytest.raises(ValueError, match="pattern 2 is out of range"):
        env.step(np.array([1, 0, 2]))
    with pytest.raises(ValueError, match="3 integers"):
        env.step(np.array([1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="3 integers"):
        env.step(np.array([1, 0]))
    # Nothing changed: the episode goes on from decision 1.
    obs, _, _, _, _ = env.step([1, 0, 0])
    assert obs["step"] == 2
    for area in (0, 2, 4, 5, 6, 7):
        _, _, terminated, _, _ = env.step([area, 0, 0])
    assert terminated
    with pytest.raises(gymnasium.error.ResetNeeded, match="terminated"):
        env.step([0, 0, 0])


def test_constructor_and_option_validation():
    for kwargs, message in [
        (dict(num_agents=0), "num_agents must be a positive int"),
        (dict(num_areas=2.5), "num_areas must be a positive int"),
        (dict(swath=-0.1), "swath must be a positive finite number"),
        (dict(swath=2.0), r"swath must be <= 1.0"),
        (dict(return_to_start="yes"), "return_to_start must be a bool"),
        (dict(render_mode="human"), "render_mode must be None or 'rgb_array'"),
        (dict(instance="map.json"), "instance must be a problem.Instance"),
    ]:
        with pytest.raises(ValueError, match=message):
            agym.ArmataEnv(**kwargs)
    env = agym.ArmataEnv(M, N)
    with pytest.raises(ValueError, match=re.escape("unknown reset option(s) ['map']")):
        env.reset(options={"map": None})


def test_user_instance():
    inst = generator.generate(jax.random.PRNGKey(7), M, N, swath=0.02)
    env = agym.ArmataEnv(instance=inst)
    assert (env.num_agents, env.num_areas, env.swath) == (M, N, pytest.approx(0.02))
    for seed in (0, 1):  # every episode uses the map
        obs, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(obs["centers"], np.asarray(inst.centers))
        np.testing.assert_allclose(obs["swath"], 0.02)
    ret, _, _ = random_episode(env, 0)
    np.testing.assert_allclose(-ret, float(problem.evaluate(inst, env.solution)[0]), rtol=1e-5)
    with pytest.raises(ValueError, match="m=3, n=8; this environment has m=4"):
        agym.ArmataEnv(num_agents=4, instance=inst)
    with pytest.raises(ValueError, match="swath=0.01 conflicts"):
        agym.ArmataEnv(instance=inst, swath=0.01)
    batch = generator.generate_batch(jax.random.PRNGKey(0), M, N, 2)
    with pytest.raises(ValueError, match="one unbatched instance"):
        agym.ArmataEnv(instance=batch)
    with pytest.raises(ValueError, match="padded"):
        agym.ArmataEnv(instance=problem.pad_instance(inst, N + 2, M))
    overlapping = problem.make_instance([[0.9, 0.9]], [[0.5, 0.5], [0.51, 0.5]], [0.02, 0.02])
    with pytest.raises(ValueError, match="overlaps"):
        agym.ArmataEnv(instance=overlapping)


def test_reset_option_instance_is_for_that_episode():
    env = agym.ArmataEnv(M, N)
    inst = generator.generate(jax.random.PRNGKey(11), M, N)
    generated, _ = env.reset(seed=0)
    obs, _ = env.reset(seed=0, options={"instance": inst})
    np.testing.assert_array_equal(obs["centers"], np.asarray(inst.centers))
    again, _ = env.reset(seed=0)
    np.testing.assert_array_equal(again["centers"], generated["centers"])
    with pytest.raises(ValueError, match=re.escape('options["instance"] has m=3, n=6')):
        env.reset(options={"instance": generator.generate(jax.random.PRNGKey(0), M, 6)})


def test_render_draws_partial_plans():
    env = agym.ArmataEnv(M, N, render_mode="rgb_array")
    _, info = env.reset(seed=0)
    first = env.render()
    assert first.shape == (512, 512, 3) and first.dtype == np.uint8
    env.step(masked_sample(env.action_space, info))
    second = env.render()
    assert second.shape == first.shape and not np.array_equal(first, second)
    sol = env.solution
    gap = sol.replace(area=sol.area.at[0].set(-1).at[1].set(2))  # a made row after a missing one
    with pytest.raises(ValueError, match="must come after the made ones"):
        plot.plan_image(env.instance, gap)
    with pytest.warns(UserWarning, match="render_mode"):  # no render_mode: warn, return None
        assert agym.ArmataEnv(M, N).render() is None


def test_vector_env_matches_single_envs_and_autoresets():
    num_envs, seed = 3, 10
    vec = agym.ArmataVectorEnv(num_envs, M, N)
    assert vec.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    assert vec.single_action_space == agym.action_space(N)
    assert vec.action_space.shape == (num_envs, 3)
    obs, info = vec.reset(seed=seed)
    assert obs in vec.observation_space
    assert obs["centers"].shape == (num_envs, N, 2) and obs["step"].shape == (num_envs,)
    assert info["action_mask"].shape == (num_envs, N) and info["action_mask"].dtype == np.int8
    singles = [agym.ArmataEnv(M, N) for _ in range(num_envs)]
    single_obs = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    for i in range(num_envs):  # env i's map: the single env's with seed + i
        np.testing.assert_array_equal(obs["centers"][i], single_obs[i]["centers"])
    rng = np.random.default_rng(0)
    returns = np.zeros(num_envs)
    for t in range(N):
        actions = np.stack([rng.permutation(np.flatnonzero(info["action_mask"][i]))[:1].tolist()
                            + [rng.integers(4), rng.integers(2)] for i in range(num_envs)])
        obs, rewards, terminated, truncated, info = vec.step(actions)
        assert obs in vec.observation_space
        assert rewards.shape == (num_envs,) and rewards.dtype == np.float64
        for i, e in enumerate(singles):
            o, r, term, _, _ = e.step(actions[i])
            np.testing.assert_allclose(rewards[i], r, rtol=1e-6)
            np.testing.assert_array_equal(obs["position"][i], o["position"])
            assert terminated[i] == term
        returns += rewards
        assert not truncated.any()
    assert terminated.all()
    sols = vec.solutions
    for i in range(num_envs):
        cost, _ = problem.evaluate(take(vec.instances, i), take(sols, i))
        np.testing.assert_allclose(-returns[i], float(cost), rtol=1e-5)
        np.testing.assert_allclose(info["cost"][i], float(cost), rtol=1e-6)
    # Next-step autoreset: the actions are ignored, reward 0, each env's next map.
    obs, rewards, terminated, _, info = vec.step(np.zeros((num_envs, 3), np.int64))
    assert not terminated.any() and np.all(rewards == 0.0) and np.all(obs["step"] == 0)
    assert np.all(info["action_mask"] == 1) and np.all(info["cost"] == 0.0)
    for i, e in enumerate(singles):
        np.testing.assert_array_equal(obs["centers"][i], e.reset()[0]["centers"])


def test_vector_env_errors_and_options():
    vec = agym.ArmataVectorEnv(2, M, N)
    with pytest.raises(gymnasium.error.ResetNeeded):
        vec.step(np.zeros((2, 3), np.int64))
    _, info = vec.reset(seed=0)
    vec.step(np.array([[0, 0, 0], [1, 0, 0]]))
    with pytest.raises(ValueError, match="env 1: illegal action \\[1, 0, 0\\] at decision 1: area 1 is already taken"):
        vec.step(np.array([[2, 0, 0], [1, 0, 0]]))
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        vec.step(np.zeros((3, 3), np.int64))
    # A partial reset restarts env 0 only; env 1 keeps its decision.
    obs, _ = vec.reset(options={"reset_mask": np.array([True, False])})
    np.testing.assert_array_equal(obs["step"], [0, 1])
    inst = generator.generate(jax.random.PRNGKey(3), M, N)
    obs, _ = vec.reset(options={"instance": inst})
    np.testing.assert_array_equal(obs["centers"], np.broadcast_to(np.asarray(inst.centers), (2, N, 2)))
    fixed = agym.ArmataVectorEnv(2, instance=inst)
    obs, _ = fixed.reset(seed=0)
    np.testing.assert_array_equal(obs["agents"][1], np.asarray(inst.agents))


def test_vector_env_from_make_vec_and_render():
    vec = gymnasium.make_vec(agym.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                             num_agents=M, num_areas=N, render_mode="rgb_array")
    assert isinstance(vec, agym.ArmataVectorEnv)
    vec.reset(seed=0)
    frames = vec.render()
    assert len(frames) == 2 and all(f.shape == (512, 512, 3) and f.dtype == np.uint8 for f in frames)


def policy_episode(policy, inst, decide=None):
    """``(actions (n, 3), return, last info, last observation)`` of an episode
    on ``inst`` driven by ``policy``, or by ``decide(policy, obs)`` where given."""
    env = agym.ArmataEnv(instance=inst)
    obs, _ = env.reset(seed=0)
    ret, terminated, actions = 0.0, False, []
    while not terminated:
        action = policy(obs) if decide is None else decide(policy, obs)
        assert action.shape == (3,) and action.dtype == np.int64
        actions.append(action)
        obs, reward, terminated, _, info = env.step(action)
        ret += reward
    return np.stack(actions), ret, info, obs


def plan_actions(solution):
    return np.stack([np.asarray(solution.area[0]), np.asarray(solution.corner[0]),
                     np.asarray(solution.pattern[0])], axis=1)


def test_model_policy_equals_greedy_solve():
    maps = io.load_instances(EXAMPLES)
    policy = agym.ModelPolicy()
    variables, config = inference.load_model(inference.SHIPPED_MODEL)
    # Off the plan, decision by decision: the model's greedy decisions.
    per_decision = lambda p, obs: p._decide(p._plan(obs), model_policy._as_observation(obs))  # noqa: E731
    for b in (0, 1):
        inst = take(maps, b)
        actions, ret, info, obs = policy_episode(policy, inst)
        # The network's own corners and patterns: what the episode's actions are.
        solved = pipeline.solve("greedy+raw", jax.tree_util.tree_map(lambda x: x[None], inst),
                                model=(variables, config))
        cost = float(solved.cost[0])
        np.testing.assert_array_equal(actions, plan_actions(solved.solution))
        np.testing.assert_array_equal(policy_episode(policy, inst, per_decision)[0], actions)
        np.testing.assert_allclose(-ret, cost, rtol=1e-5)
        np.testing.assert_allclose(info["cost"], cost, rtol=1e-5)
    assert len(policy._caches) == 2  # one plan per map
    with pytest.raises(ValueError, match="no decision left"):
        policy(obs)
    # A batch of observations (vector env): one action per env, the same decisions.
    vec = agym.ArmataVectorEnv(2, instance=take(maps, 0))
    obs, _ = vec.reset(options={"instance": jax.tree_util.tree_map(lambda x: x[:2], maps)})
    for t in range(vec.num_areas):
        batch = policy(obs)
        assert batch.shape == (2, 3)
        np.testing.assert_array_equal(batch[1], policy({k: v[1] for k, v in obs.items()}))
        obs, *_ = vec.step(batch)
    np.testing.assert_array_equal(policy(obs), np.zeros((2, 3)))  # finished envs: ignored zeros


def test_model_policy_plays_a_method_plan_and_decides_off_it():
    inst = take(io.load_instances(EXAMPLES), 0)
    policy, greedy = agym.ModelPolicy(method="augment:8"), agym.ModelPolicy()
    solved = pipeline.solve("augment:8", jax.tree_util.tree_map(lambda x: x[None], inst),
                            model=(policy.variables, policy.config))
    actions, ret, info, _ = policy_episode(policy, inst)
    np.testing.assert_array_equal(actions, plan_actions(solved.solution))
    np.testing.assert_allclose(-ret, float(solved.cost[0]), rtol=1e-5)
    np.testing.assert_allclose(info["cost"], float(solved.cost[0]), rtol=1e-5)
    assert not np.array_equal(actions, policy_episode(greedy, inst)[0])  # another plan than greedy's
    # Someone else's first decision (the plan's area, entered from another corner): the policy
    # then decides as the model does, decision by decision, until the observations meet the plan again.
    env = agym.ArmataEnv(instance=inst)
    obs, _ = env.reset(seed=0)
    first = actions[0].copy()
    first[1] = (first[1] + 1) % problem.NUM_CORNERS
    obs, *_ = env.step(first)
    terminated, own = False, []
    while not terminated:
        action = policy(obs)
        on_plan = policy._plan(obs).follows(model_policy._as_observation(obs))
        want = actions[int(obs["step"])] if on_plan else greedy(obs)
        np.testing.assert_array_equal(action, want)
        own.append(on_plan)
        obs, _, terminated, _, info = env.step(action)
    assert not own[0] and not all(own)
    io.validate_solutions(jax.tree_util.tree_map(lambda x: x[None], inst),
                          jax.tree_util.tree_map(lambda x: np.asarray(x)[None], env.unwrapped.solution))
    with pytest.raises(ValueError, match="unknown method"):
        agym.ModelPolicy(method="augment:4")


def test_module_docstring_examples_run(capsys):
    blocks = re.findall(r"::\n\n((?:    .*\n|\n)+)", agym.__doc__)
    assert len(blocks) == 2
    spaces = [{} for _ in blocks]
    for block, space in zip(blocks, spaces):
        exec(compile("\n".join(line[4:] for line in block.splitlines()), "<docstring>", "exec"), space)
    random_costs, model_cost = capsys.readouterr().out.split("\n")[:2]
    first, second = map(float, random_costs.split())
    assert first == pytest.approx(second, rel=1e-5)
    # The model's episode is the plan of greedy+raw on the episode's map, so its cost too.
    instance = jax.device_get(spaces[1]["env"].unwrapped.instance)
    assert float(model_cost) == pytest.approx(float(aj.solve(instance, "greedy+raw").cost), rel=1e-5)


def test_model_policy_is_the_gym_one_and_needs_no_gymnasium():
    assert agym.ModelPolicy is model_policy.ModelPolicy
    code = ("import sys; sys.modules['gymnasium'] = None; import armata_jax.model_policy; "
            "assert 'armata_jax.gym' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
