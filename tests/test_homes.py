"""Homes apart from starts (PROBLEM.md): every solver and every scorer against
the independent homes-aware scorer of tests/reference.py."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import env, generator, policies, problem, refine, symmetries
from armata_jax.baselines import exact, modes, ortools_solver, pyvrp_solver
from tests import reference
from tests.conftest import take

# (m, n): n a multiple of m, n not a multiple of m, n < m (agents with no area).
SIZES = [(2, 6), (3, 7), (5, 3)]
_evaluate = jax.jit(jax.vmap(problem.evaluate))
_agent_costs = jax.jit(jax.vmap(problem.agent_costs, (0, 0, 0, 0)))


def mid_mission(m, n, count=4, seed=0, rts=True):
    """Generated maps as they look mid-mission: homes drawn anywhere, agent 0
    standing on a corner of area 0 and agent 1 (if any) at the centre of area 1."""
    maps = generator.generate_batch(jax.random.PRNGKey(seed), m, n, count, return_to_start=rts)
    rng = np.random.default_rng(seed)
    agents = np.array(maps.agents)
    agents[:, 0] = np.asarray(problem.corners(maps.centers[:, 0], maps.half_sizes[:, 0]))[:, 2]
    if m > 1 and n > 1:
        agents[:, 1] = np.asarray(maps.centers[:, 1])
    homes = rng.uniform(0.0, 1.0, (count, m, 2)).astype(np.float32)
    return maps.replace(agents=jnp.asarray(agents), homes=jnp.asarray(homes))


def reference_costs(maps, solution):
    """(B, m) per-agent float64 costs by tests/reference.py."""
    return np.stack([reference.instance_costs(take(maps, b), take(solution, b))
                     for b in range(maps.half_sizes.shape[0])])


def random_solution(maps, seed):
    b, n = maps.half_sizes.shape
    rng = np.random.default_rng(seed)
    area = np.stack([rng.permutation(n) for _ in range(b)]).astype(np.int32)
    m = maps.agents.shape[1]
    return problem.Solution(agent=jnp.asarray(np.broadcast_to(np.arange(n) % m, (b, n)).astype(np.int32)),
                            area=jnp.asarray(area), corner=jnp.asarray(rng.integers(0, 4, (b, n)), jnp.int32),
                            pattern=jnp.asarray(rng.integers(0, 2, (b, n)), jnp.int32))


def assert_scored(maps, solution, reported=None):
    """problem.evaluate (and ``reported``) equal the reference's cost."""
    want = reference_costs(maps, solution)
    np.testing.assert_allclose(np.asarray(_agent_costs(maps, solution.area, solution.corner, solution.pattern)),
                               want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(_evaluate(maps, solution)[0]), want.sum(1), rtol=1e-5)
    if reported is not None:
        np.testing.assert_allclose(np.asarray(reported), want.sum(1), rtol=1e-5)


@pytest.mark.parametrize("rts", [True, False])
@pytest.mark.parametrize("m,n", SIZES)
def test_scorer_and_environment_match_reference(m, n, rts):
    maps = mid_mission(m, n, rts=rts)
    sol = random_solution(maps, seed=m + n)
    assert_scored(maps, sol)

    def run(inst, s):
        state = jax.lax.fori_loop(0, n, lambda t, st: env.step(st, env.Action(s.area[t], s.corner[t], s.pattern[t])),
                                  env.reset(inst))
        return env.total_cost(state)

    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(run))(maps, sol)),
                               reference_costs(maps, sol).sum(1), rtol=1e-5)


def test_idle_agents_fly_home():
    maps = mid_mission(5, 3)
    sol = random_solution(maps, seed=1)
    costs = np.asarray(_agent_costs(maps, sol.area, sol.corner, sol.pattern))
    gap = np.linalg.norm(np.asarray(maps.agents, np.float64) - np.asarray(maps.homes, np.float64), axis=-1)
    np.testing.assert_allclose(costs[:, 3:], gap[:, 3:], rtol=1e-5)
    np.testing.assert_allclose(np.asarray(jax.vmap(problem.idle_costs)(maps))[:, :3], 0.0)
    open_maps = maps.replace(return_to_start=jnp.zeros_like(maps.return_to_start))
    np.testing.assert_array_equal(np.asarray(jax.vmap(problem.idle_costs)(open_maps)), 0.0)


@pytest.mark.parametrize("m,n", SIZES)
def test_heuristics_score_with_homes(m, n):
    maps = mid_mission(m, n)
    for name in ("nearest", "random"):
        assert_scored(maps, policies.solve_batch(maps, name, jax.random.PRNGKey(0)))


def test_nearest_heuristic_aims_its_last_exit_at_home():
    # One agent, one area: the pattern whose exit is nearer home.
    inst = problem.make_instance([[0.1, 0.1]], [[0.5, 0.5]], [0.02], homes=[[0.45, 0.95]])
    sol = policies.solve_batch(jax.tree.map(lambda x: x[None], inst), "nearest", jax.random.PRNGKey(0))
    exit_xy = np.asarray(problem.mode_table(inst).exit)[0, int(sol.corner[0, 0]), int(sol.pattern[0, 0])]
    assert exit_xy[1] > 0.5  # corner 0 (bottom left) and pattern 0 exit at the top, nearer the home


def _brute_force_route(inst, agent, areas):
    """The cheapest tour of ``agent`` over ``areas`` in this order, by the reference (every mode)."""
    c, r, w = np.asarray(inst.centers, np.float64), np.asarray(inst.half_sizes, np.float64), float(inst.swath)
    start, home = np.asarray(inst.agents[agent], np.float64), np.asarray(inst.homes[agent], np.float64)
    return min(reference.route_cost(start, [(j, mode // 2, mode % 2) for j, mode in zip(areas, modes_)], c, r, w,
                                    bool(inst.return_to_start), home)
               for modes_ in itertools.product(range(8), repeat=len(areas)))


@pytest.mark.parametrize("rts", [True, False])
def test_mode_dp_is_optimal_with_homes(rts):
    maps = mid_mission(2, 6, rts=rts)
    sol = random_solution(maps, seed=4)
    out = refine.refine_modes(maps, sol)
    got = reference_costs(maps, out)
    assert np.all(got.sum(1) <= reference_costs(maps, sol).sum(1) + 1e-6)
    for b in range(2):
        inst = take(maps, b)
        for a in range(2):
            areas = [int(j) for j in np.asarray(sol.area[b])[a::2]]
            np.testing.assert_allclose(got[b, a], _brute_force_route(inst, a, areas), rtol=2e-6)


@pytest.mark.parametrize("m,n", SIZES)
def test_refiner_scores_with_homes(m, n):
    maps = mid_mission(m, n)
    sol = random_solution(maps, seed=5)
    out = refine.refine(maps, sol, 10)
    assert_scored(maps, out)
    assert np.all(reference_costs(maps, out).sum(1) <= reference_costs(maps, sol).sum(1) + 1e-5)


def _optimum(inst):
    """The cheapest plan of a tiny map by the reference: every order, every mode."""
    n, m = inst.half_sizes.shape[0], inst.agents.shape[0]
    best = np.inf
    for order in itertools.permutations(range(n)):
        costs = [_brute_force_route(inst, a, list(order[a::m])) if order[a::m] else
                 reference.route_cost(inst.agents[a], [], None, None, None, bool(inst.return_to_start), inst.homes[a])
                 for a in range(m)]
        best = min(best, sum(costs))
    return best


@pytest.mark.parametrize("m,n", [(2, 4), (4, 3)])
def test_classical_solvers_match_the_reference_optimum(m, n):
    inst = take(mid_mission(m, n, count=1, seed=7), 0)
    want = _optimum(inst)
    one = jax.tree.map(lambda x: x[None], inst)
    graph = modes.build_mode_graph(inst)
    assert graph.homes_apart
    for name, (sol, cost) in (("exact", exact.solve(inst)), ("ortools", ortools_solver.solve(inst, 1.0)),
                              ("pyvrp", pyvrp_solver.solve(inst, 1.0))):
        sol = jax.tree.map(lambda x: x[None], sol)
        assert_scored(one, sol, [cost])
        np.testing.assert_allclose(cost, want, rtol=1e-5, err_msg=name)
        routes = [[int(v) for v in np.flatnonzero(
            (graph.area == int(sol.area[0, t])) & (graph.corner == int(sol.corner[0, t]))
            & (graph.pattern == int(sol.pattern[0, t])))[:1]] for t in range(n)]
        by_agent = [[routes[t][0] for t in range(a, n, m)] for a in range(m)]
        np.testing.assert_allclose(modes.route_cost(graph, by_agent), want, rtol=1e-5, err_msg=name)


def test_symmetries_and_renumbering_keep_the_cost():
    maps = mid_mission(3, 7)
    sol = random_solution(maps, seed=6)
    base = np.asarray(_evaluate(maps, sol)[0])
    for t in range(8):
        view = symmetries.transform_instance(maps, jnp.asarray(t))
        moved = jax.vmap(lambda s: symmetries.transform_solution(s, jnp.asarray(t)))(sol)
        np.testing.assert_allclose(np.asarray(_evaluate(view, moved)[0]), base, rtol=1e-5)
    perm = jax.vmap(problem.agent_renumbering)(jax.random.split(jax.random.PRNGKey(0), 4), maps)
    renamed, resol = jax.vmap(problem.renumber_agents)(maps, sol, perm)
    np.testing.assert_allclose(np.asarray(_evaluate(renamed, resol)[0]), base, rtol=1e-5)


def test_padding_keeps_homes():
    maps = mid_mission(3, 7)
    padded = problem.pad_instance(maps, 9, 5)
    np.testing.assert_array_equal(padded.homes[:, :3], maps.homes)
    sol = random_solution(maps, seed=8)
    pad_sol = jax.tree.map(lambda x: jnp.pad(x, ((0, 0), (0, 2)), constant_values=0), sol)
    pad_sol = pad_sol.replace(area=pad_sol.area.at[:, 7:].set(jnp.array([7, 8])))
    np.testing.assert_allclose(np.asarray(_evaluate(padded, pad_sol)[0]), np.asarray(_evaluate(maps, sol)[0]),
                               rtol=1e-6)


def test_model_reads_homes_and_scores_with_them():
    from armata_jax import decoding, inference, pipeline
    from armata_jax.nn.decoder import home_dynamics

    variables, config = inference.load_model(inference.SHIPPED_MODEL)
    maps = mid_mission(3, 7)
    cache, _ = decoding.encode(variables, config, take(maps, 0))
    np.testing.assert_array_equal(cache.home_xy, maps.homes[0])
    if config.dynamic_features:
        want = home_dynamics(maps.centers[0], maps.homes[0], maps.agent_mask[0])
        np.testing.assert_allclose(np.asarray(cache.homes), np.asarray(want), rtol=1e-6)
    plans = {}
    for strategy in ("greedy+raw", "greedy"):
        solved = pipeline.solve(strategy, maps, model=(variables, config))
        plans[strategy] = solved.solution
        assert_scored(maps, solved.solution, solved.cost)
    # The homes change the plans: the same maps with homes at the starts decode otherwise.
    at_starts = pipeline.solve("greedy+raw", maps.replace(homes=maps.agents), model=(variables, config)).solution
    assert not all(np.array_equal(np.asarray(getattr(at_starts, k)), np.asarray(getattr(plans["greedy+raw"], k)))
                   for k in ("area", "corner", "pattern"))


@pytest.mark.parametrize("m,n", [(3, 7), (5, 3)])
def test_gym_episode_with_homes(m, n):
    pytest.importorskip("gymnasium")
    from armata_jax import gym as agym

    maps = mid_mission(m, n, count=1)
    inst, sol = take(maps, 0), take(random_solution(maps, seed=9), 0)
    environment = agym.ArmataEnv(instance=inst, render_mode="rgb_array")
    obs, info = environment.reset(seed=0)
    assert obs in environment.observation_space
    np.testing.assert_array_equal(obs["homes"], np.asarray(inst.homes))
    idle = np.linalg.norm(np.asarray(inst.agents, np.float64) - np.asarray(inst.homes, np.float64), axis=-1)[n:]
    np.testing.assert_allclose(info["cost"], idle.sum(), rtol=1e-5)
    flown = 0.0
    for t in range(n):
        obs, reward, terminated, _, info = environment.step(
            np.array([int(sol.area[t]), int(sol.corner[t]), int(sol.pattern[t])]))
        flown -= reward
    assert terminated
    want = reference.instance_costs(inst, sol).sum()
    np.testing.assert_allclose([flown + idle.sum(), info["cost"]], [want, want], rtol=1e-5)
    assert environment.render().shape == (512, 512, 3)


def _outside_real_squares(points, instances):
    inside = np.all(np.abs(np.asarray(points)[:, :, None, :] - np.asarray(instances.centers)[:, None])
                    <= np.asarray(instances.half_sizes)[:, None, :, None], axis=-1)
    return ~np.any(inside & np.asarray(instances.area_mask)[:, None, :], axis=-1)


def test_training_maps_with_homes_apart():
    from armata_jax.train import config as config_lib, data as data_lib
    from armata_jax.train.schema import DataSection

    base = DataSection(min_agents=3, max_agents=5, min_areas=6, max_areas=20, return_to_start="mixed")
    key = jax.random.PRNGKey(3)
    starts, ok0 = data_lib.sample_batch(key, base, 64)
    mixed, ok1 = data_lib.sample_batch(key, base.__class__(**{**base.__dict__, "homes": "mixed"}), 64)
    assert bool(ok0) and bool(ok1)
    np.testing.assert_array_equal(np.asarray(starts.homes), np.asarray(starts.agents))
    # The same maps and starts; only the homes are new, on about half of them, outside every real square.
    for field in ("agents", "centers", "half_sizes", "return_to_start", "agent_mask"):
        np.testing.assert_array_equal(np.asarray(getattr(mixed, field)), np.asarray(getattr(starts, field)))
    moved = np.any(np.asarray(mixed.homes) != np.asarray(mixed.agents), axis=(1, 2))
    assert 16 < moved.sum() < 48
    real = np.asarray(mixed.agent_mask)
    assert np.all(_outside_real_squares(mixed.homes, mixed)[real])
    np.testing.assert_array_equal(np.asarray(mixed.homes)[~real], np.asarray(mixed.agents)[~real])
    with pytest.raises(config_lib.ConfigError, match="data.homes"):
        config_lib.from_dict({"data": {"homes": "elsewhere"}})


def test_label_store_maps_with_homes_apart():
    from armata_jax.train import labels
    from armata_jax.train.schema import DataSection, LabelsSection

    data = DataSection(min_agents=3, max_agents=5, min_areas=6, max_areas=20, homes="apart")
    maps = labels.shard_maps(data, LabelsSection(shard_size=8), 0)
    from armata_jax.io import validation
    for b in range(8):
        one = take(maps, b)
        validation.validate_instances(one.agents, one.centers, one.half_sizes, one.swath, one.return_to_start,
                                      one.homes)
    assert np.all(np.any(np.asarray(maps.homes) != np.asarray(maps.agents), axis=(1, 2)))
    assert np.all(_outside_real_squares(maps.homes, maps))
    plain = labels.shard_maps(DataSection(min_agents=3, max_agents=5, min_areas=6, max_areas=20),
                              LabelsSection(shard_size=8), 0)
    np.testing.assert_array_equal(np.asarray(plain.centers), np.asarray(maps.centers))
