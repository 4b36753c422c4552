"""Iterated local search and time budgets: ``refine.perturb``, ``refine(kicks=)``,
``refine.refine_within`` and the ``+refine@S`` forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import cli, generator, io, policies, problem, refine, strategies
from armata_jax.refine import mode_dp

M, N = 3, 10  # n % m != 0: routes of different lengths


@pytest.fixture(scope="module")
def batch():
    instances = generator.generate_batch(jax.random.PRNGKey(7), M, N, 4)
    start = policies.solve_batch(instances, "nearest", jax.random.PRNGKey(0))
    return instances, start


def _costs(instances, solution):
    return np.asarray(jax.vmap(problem.evaluate)(instances, solution)[0], np.float64)


@pytest.mark.parametrize("m,n", [(3, 10), (1, 5), (4, 3)])
def test_perturb_permutes_areas_and_keeps_every_agents_count(m, n):
    instance = generator.generate(jax.random.PRNGKey(m * 10 + n), m, n)
    route_len = -(-n // m)
    t, real = mode_dp.slots(instance, route_len)
    routes = mode_dp.to_routes(jnp.arange(n, dtype=jnp.int32), t, real)
    lengths = jnp.sum(real.astype(jnp.int32), axis=-1)
    kick = jax.jit(lambda r, k: refine.perturb(r, lengths, instance.num_agents, k))
    changed = 0
    for seed in range(20):
        out = np.asarray(kick(routes, jax.random.PRNGKey(seed)))
        held = np.asarray(real)
        # The same areas, each agent holding as many as before, nothing in unreal slots.
        assert sorted(out[held].tolist()) == list(range(n))
        np.testing.assert_array_equal(out[~held], np.asarray(routes)[~held])
        changed += int(np.any(out != np.asarray(routes)))
        if m == 1:  # one agent: only its own order may change
            assert sorted(out[0, :n].tolist()) == list(range(n))
    assert changed > 0


def test_kicks_never_cost_more_and_stay_valid(batch):
    instances, start = batch
    plain = refine.refine(instances, start, 10)
    kicked = refine.refine(instances, start, 10, kicks=8, key=jax.random.PRNGKey(1))
    io.validate_solutions(instances, kicked)
    assert np.all(_costs(instances, kicked) <= _costs(instances, plain) + 1e-5)
    assert np.all(_costs(instances, kicked) <= _costs(instances, start) + 1e-5)
    # Deterministic in its key; kicks of fewer rounds are a program argument, not a new one.
    again = refine.refine(instances, start, 10, kicks=8, key=jax.random.PRNGKey(1))
    np.testing.assert_array_equal(np.asarray(again.area), np.asarray(kicked.area))
    fewer = refine.refine(instances, start, 10, kicks=8, kick_rounds=2, key=jax.random.PRNGKey(1))
    io.validate_solutions(instances, fewer)
    with pytest.raises(ValueError, match="kicks must be an integer"):
        refine.refine(instances, start, 10, kicks=-1)


def test_rounds_per_instance(batch):
    instances, start = batch
    rounds = [0, 3, 10, 1]
    together = refine.refine(instances, start, jnp.asarray(rounds))
    for b, r in enumerate(rounds):
        alone = refine.refine(instances, start, r)  # the same program: rounds are traced
        np.testing.assert_array_equal(np.asarray(together.area)[b], np.asarray(alone.area)[b])


def test_refine_within_is_valid_and_never_costlier(batch):
    instances, start = batch
    refine.refine_within(instances, start, 0.0)  # compile outside the budget
    # Without max_kicks only the clock ends the search: this returns only if it is read.
    solution, kicks = refine.refine_within(instances, start, 0.2, key=jax.random.PRNGKey(2))
    io.validate_solutions(instances, solution)
    assert kicks.shape == (4,) and np.all(kicks >= 0) and np.all(kicks < 2**30)
    assert np.all(_costs(instances, solution) <= _costs(instances, start) + 1e-5)
    # A budget already spent gives each map one round.
    solution, kicks = refine.refine_within(instances, start, 0.0)
    np.testing.assert_array_equal(kicks, 0)
    np.testing.assert_array_equal(np.asarray(solution.area), np.asarray(refine.refine(instances, start, 1).area))


@pytest.mark.parametrize("chunk", [1, 2])
def test_refine_within_a_large_budget_is_refine_with_kicks(batch, chunk):
    # The same program as refine(kicks=...), deadlines aside: chunks of one are
    # a scan, larger ones vmapped (where every round reads the clock).
    instances, start = batch
    key = jax.random.PRNGKey(3)
    kicked = refine.refine(instances, start, 4, kicks=3, key=key, chunk=chunk)
    within, kicks = refine.refine_within(instances, start, 600.0, 4, max_kicks=3, key=key, chunk=chunk)
    np.testing.assert_array_equal(kicks, 3)
    for a, b in zip(jax.tree.leaves(kicked), jax.tree.leaves(within)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("threads", [2, 3])
def test_threads_split_the_batch_without_changing_results(threads):
    # 5 maps: the last part is padded with copies of the last map.
    instances = generator.generate_batch(jax.random.PRNGKey(8), M, N, 5)
    start = policies.solve_batch(instances, "nearest", jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(4)
    one = refine.refine(instances, start, 4, kicks=2, key=key, threads=1)
    split = refine.refine(instances, start, 4, kicks=2, key=key, threads=threads)
    within, kicks = refine.refine_within(instances, start, 600.0, 4, max_kicks=2, key=key, threads=threads)
    np.testing.assert_array_equal(kicks, 2)
    for a, b, c in zip(jax.tree.leaves(one), jax.tree.leaves(split), jax.tree.leaves(within)):
        assert b.shape == a.shape
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))


def test_the_clock_is_read_at_the_pace_of_the_rounds(monkeypatch):
    # A fake clock that loses 1/16 s a round (exact in float32): 1 s lasts
    # exactly 16 rounds. Each reading plans the next for when half of what is
    # left may be spent: rounds 1 (no pace yet), 2 (14/16 left: 7 rounds
    # ahead), 10 (6/16: 3 ahead), 14 (2/16: 1 ahead), and 16, when it has run out.
    from armata_jax.refine import search

    reads = []

    def fake(deadline, total):
        reads.append(int(total))
        return np.asarray(1.0 - np.asarray(total, np.float64) / 16, np.float32)

    monkeypatch.setattr(search, "_seconds_left", fake)
    jax.clear_caches()  # trace anew, with the fake
    instances = generator.generate_batch(jax.random.PRNGKey(9), 2, 7, 1)
    start = policies.solve_batch(instances, "nearest", jax.random.PRNGKey(0))
    refine.refine_within(instances, start, 1.0, threads=1)
    jax.clear_caches()  # no later test may run the fake
    assert reads == [1, 2, 10, 14, 16]


def test_refine_within_refuses_bad_arguments(batch):
    instances, start = batch
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="seconds must be"):
            refine.refine_within(instances, start, bad)
    with pytest.raises(ValueError, match="max_kicks must be"):
        refine.refine_within(instances, start, 0.1, max_kicks=-1)
    with pytest.raises(TypeError, match="unknown refine knobs"):
        refine.refine_within(instances, start, 0.1, windows=3)
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="threads must be"):
            refine.refine(instances, start, 1, threads=bad)


def test_a_budget_the_decoding_spent_gives_one_round(batch):
    # pipeline.solve's first call, not compiled apart, compiles the decoding inside the budget.
    instances, start = batch
    out = strategies.Refine(10, 1e-6).apply(instances, start, spent=1.0)
    np.testing.assert_array_equal(np.asarray(out.area), np.asarray(refine.refine(instances, start, 1).area))


def test_a_budget_is_core_seconds_per_map():
    # S core-seconds per map: a batch of B maps split over T threads gets S * B / T of wall time.
    budget = strategies.Refine(10, 0.05)
    assert budget.wall_budget(16, threads=2) == pytest.approx(0.4)
    assert budget.wall_budget(16, threads=1) == pytest.approx(0.8)
    assert budget.wall_budget(3, threads=4) == pytest.approx(0.05)  # three maps hold three threads
    assert budget.wall_budget(1, threads=4) == pytest.approx(0.05)
    assert budget.wall_budget(16, 0.3, threads=2) == pytest.approx(0.25)  # what the first plan spent
    assert budget.wall_budget(16, 10.0, threads=2) == 0.0  # all spent: one round


def test_a_budget_reserves_the_round_after_its_deadline(batch):
    # Compiling a budget's program times a zero-budget search; a budget then
    # keeps a thread's last map's share of it for the round that ends late.
    instances, start = batch
    budget = strategies.Refine(10, 0.05)
    route_len = refine.max_route_length(instances)
    other = jax.tree_util.tree_map(lambda x: x[:1], (instances, start))
    assert budget.reserve(instances, start, route_len, threads=2) == 0.0  # not compiled yet
    budget.compile(instances, start, route_len, threads=2)
    reserve = budget.reserve(instances, start, route_len, threads=2)
    assert reserve > 0.0
    assert budget.reserve(*other, route_len, threads=2) == 0.0  # another program
    assert budget.wall_budget(4, threads=2, reserve=reserve) == pytest.approx(0.1 - reserve)
    assert budget.wall_budget(4, 1.0, threads=2, reserve=reserve) == 0.0


def test_the_pipeline_counts_core_seconds(batch):
    from armata_jax import pipeline

    instances, _ = batch
    solved = pipeline.solve("heuristic:nearest+refine@0.05", instances, threads=2, compile_apart=True)
    assert solved.threads == 2
    np.testing.assert_allclose(solved.seconds, solved.wall * 2 / 4)  # the wall time on 2 cores, over 4 maps
    assert np.all(solved.seconds >= 0.9 * 0.05)  # the budget is spent
    np.testing.assert_allclose(solved.cost, _costs(instances, solved.solution), rtol=1e-6)


def test_fixed_kicks_in_the_pipeline_are_refine_with_kicks(batch):
    # +refine:R/K is refine(kicks=K) after the first plan: no clock, so the same plans however busy.
    from armata_jax import pipeline

    instances, start = batch
    solved = pipeline.solve("heuristic:nearest+refine:4/3", instances, threads=1)
    first = pipeline.solve("heuristic:nearest", instances, threads=1).solution
    kicked = refine.refine(instances, first, 4, kicks=3, threads=1)
    np.testing.assert_array_equal(np.asarray(solved.solution.area), np.asarray(kicked.area))
    np.testing.assert_allclose(solved.cost, _costs(instances, kicked), rtol=1e-6)
    assert "3 kicks" in solved.steps


def test_budget_strings_parse():
    from armata_jax import pipeline

    method = pipeline.parse_method("augment:8+refine@0.05")
    assert method.refine == strategies.Refine(10, 0.05) and str(method.refine) == "refine:10@0.05"
    assert method.decoder == strategies.Augment() and not method.raw
    assert pipeline.parse_method("greedy+refine:3@2").refine == strategies.Refine(3, 2.0)
    again = pipeline.parse_method("sample:4+" + str(pipeline.parse_method("sample:4+refine:3@0.5").refine))
    assert again.refine == strategies.Refine(3, 0.5)
    assert pipeline.parse_method("heuristic:nearest+refine@0.5").refine == strategies.Refine(10, 0.5)
    for bad in ("greedy+refine@0", "greedy+refine@x", "greedy+refine@"):
        with pytest.raises(ValueError):
            pipeline.parse_method(bad)


def test_cli_time_limit(tmp_path, capsys, batch):
    instances, _ = batch
    maps = tmp_path / "maps.npz"
    io.save_instances(maps, instances)
    out = tmp_path / "s.npz"
    assert cli.main(["solve", str(maps), "--method", "heuristic:nearest+refine@0.05", "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    assert "iterated to 0.05 core-s per map" in stdout
    solution, cost, seconds = io.load_solutions(out, instances=instances)
    np.testing.assert_allclose(cost, _costs(instances, solution), rtol=1e-6)
    # +refine:R alone: that descent and no budget.
    assert cli.main(["solve", str(maps), "--method", "heuristic:nearest+refine:3", "--out", str(out)]) == 0
    assert "+ refine (3 rounds)" in capsys.readouterr().out
    solution, _, _ = io.load_solutions(out, instances=instances)
    np.testing.assert_array_equal(
        solution.area, refine.refine(instances, policies.solve_batch(instances, "nearest", jax.random.PRNGKey(0)), 3).area)
