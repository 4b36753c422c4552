"""Decoding with untrained ARMATA parameters: feasibility, log-probs, strategies,
symmetries, padding and batch independence, compilation counts.

Compiling a decoding program takes seconds on CPU, so the tests share a few
programs: the padded batch ``P`` (greedy + sampling + re-scoring in one
program) and the unpadded batch ``U`` (the cached ``solver`` programs).
"""

from __future__ import annotations

import functools
import re
import subprocess
import sys

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax.traverse_util import flatten_dict

from armata_jax import decoding, env, pipeline, problem, solver, strategies, symmetries
from armata_jax.nn import ModelConfig, init_params
from tests.conftest import random_batch, take

CONFIG = ModelConfig(d=32, layers=2, heads=4, d_corner=16, d_pattern=16, k=4)

# The test programs below compile without LLVM optimisation and fusion emitters
# (XLA:CPU): several times faster, the same results up to rounding (see
# tests/test_train.py). The inference solvers compile as they ship.
FAST_COMPILE = (
    {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}
    if jax.default_backend() == "cpu" else {}
)
fast_jit = functools.partial(jax.jit, compiler_options=FAST_COMPILE)


def concat(*trees):
    return jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *trees)


@functools.lru_cache(maxsize=None)
def variables():
    return init_params(jax.random.PRNGKey(1), CONFIG, random_batch(0, 2, 3, 1))


@fast_jit
def evaluate(instances, solutions):
    return jax.vmap(lambda i, s: problem.evaluate(i, s)[0])(instances, solutions)


def check_solutions(instances, solution, cost, rtol=1e-5):
    """Every real area exactly once, round-robin agents, modes in range, -1 rows
    past the real decisions, and ``cost`` equal to ``problem.evaluate``."""
    sol = jax.tree_util.tree_map(np.asarray, solution)
    np.testing.assert_allclose(np.asarray(cost), np.asarray(evaluate(instances, solution)), rtol=rtol)
    for b in range(sol.area.shape[0]):
        n = int(instances.area_mask[b].sum())
        m = int(instances.agent_mask[b].sum())
        assert sorted(sol.area[b, :n].tolist()) == list(range(n))
        np.testing.assert_array_equal(sol.agent[b, :n], np.arange(n) % m)
        assert set(sol.corner[b, :n].tolist()) <= {0, 1, 2, 3}
        assert set(sol.pattern[b, :n].tolist()) <= {0, 1}
        for field in (sol.agent, sol.area, sol.corner, sol.pattern):
            assert (field[b, n:] == -1).all()


def assert_same_solution(a, b, rows):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x)[..., :rows], np.asarray(y)[..., :rows])


def unpadded_batch():
    """``U``: three (m=3, n=10) maps (n not a multiple of m)."""
    return random_batch(1, 3, 10, 3)


def padded_batch():
    """``P``: map 1 of ``U`` and (2, 7), (4, 4), (1, 5) maps, all padded to (m=4, n=12)."""
    parts = [take(unpadded_batch(), slice(1, 2))] + [
        random_batch(seed, m, n, 1) for seed, (m, n) in enumerate([(2, 7), (4, 4), (1, 5)])
    ]
    return concat(*(problem.pad_instance(p, 12, 4) for p in parts))


def solve(instances, method, key=None, **options):
    """``(solution, cost)`` of ``pipeline.solve`` with the test model."""
    solved = pipeline.solve(method, instances, model=(variables(), CONFIG), key=key, **options)
    return solved.solution, solved.cost


def solve_greedy(instances):
    """Greedy through the cached solver (one program per shape)."""
    return solve(instances, "greedy")


@functools.partial(fast_jit, static_argnums=1)
def sample_and_rescore(variables, config, instances, greedy_solution, key):
    """A sampled rollout, then the greedy and sampled solutions re-scored by
    teacher forcing (one scan over the doubled batch)."""
    s = decoding.rollout(variables, config, instances, key, temperature=0.7)
    both = decoding.score(
        variables, config, concat(instances, instances), concat(greedy_solution, s.solution)
    )
    b = instances.half_sizes.shape[0]
    return s, take(both, slice(0, b)), take(both, slice(b, 2 * b))


@functools.lru_cache(maxsize=None)
def decoded_padded(seed: int = 7):
    """``(greedy solution, greedy cost, sampled, greedy re-scored, sampled re-scored)`` on ``P``."""
    instances = padded_batch()
    g_sol, g_cost = solve_greedy(instances)
    s, g_again, s_again = sample_and_rescore(
        variables(), CONFIG, instances, g_sol, jax.random.PRNGKey(seed)
    )
    return g_sol, g_cost, s, g_again, s_again


def test_solve_one_compilation_per_input_shape_and_batch_independence(monkeypatch):
    # Fresh solvers (whatever ran before), whose greedy decoding fails when
    # traced more than twice: once for U's shape and once for P's, each needs one.
    solver._jitted.cache_clear()
    chex.clear_trace_counter()
    monkeypatch.setattr(strategies.Greedy, "decode", chex.assert_max_traces(strategies.Greedy.decode, n=2))
    u = unpadded_batch()
    sol, cost = solve_greedy(u)
    check_solutions(u, sol, cost)
    solve_greedy(random_batch(20, 3, 10, 3))
    solve_greedy(u)
    # Map 0 of P is map 1 of U (other companions, more areas and agents): the
    # same solution.
    sol_p, cost_p = solve_greedy(padded_batch())
    solve_greedy(padded_batch())
    assert_same_solution(take(sol, 1), take(sol_p, 0), 10)
    np.testing.assert_allclose(cost_p[0], cost[1], rtol=1e-6)


def test_greedy_and_sampled_solutions_are_feasible_and_rescored_exactly():
    instances = padded_batch()
    g_sol, g_cost, s, g_again, s_again = decoded_padded()
    check_solutions(instances, g_sol, g_cost)
    check_solutions(instances, s.solution, s.cost)
    check_solutions(instances, g_again.solution, g_again.cost)  # forcing reproduces them
    assert_same_solution(g_again.solution, g_sol, 12)
    assert_same_solution(s_again.solution, s.solution, 12)
    np.testing.assert_allclose(s_again.logp, s.logp, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(s_again.step_logp, s.step_logp, rtol=1e-5, atol=1e-4)
    n = np.asarray(instances.area_mask.sum(-1))
    for res in (s, g_again, s_again):
        assert np.isfinite(np.asarray(res.logp)).all() and (np.asarray(res.logp) < 0).all()
        assert (np.asarray(res.entropy) >= 0).all()
        for b in range(len(n)):  # decisions after the last real one score 0
            assert (np.asarray(res.step_logp)[b, n[b]:] == 0).all()
    assert (np.asarray(g_sol.area) != np.asarray(s.solution.area)).any()  # sampling explores


def test_greedy_is_deterministic_and_ignores_the_key():
    instances = padded_batch()
    a, cost_a = solve_greedy(instances)
    b, cost_b = solve(instances, "greedy", jax.random.PRNGKey(9))
    assert_same_solution(a, b, 12)
    np.testing.assert_array_equal(cost_a, cost_b)
    _, _, _, g_again, _ = decoded_padded(7)
    _, _, _, g_other, _ = decoded_padded(8)  # another sampling key: same greedy scores
    np.testing.assert_array_equal(g_again.logp, g_other.logp)


def step_logits(v, instance, solution, steps):
    """Logits of Networks I-III at each decision in ``steps`` after forcing the
    decisions before it (eval mode, one instance)."""
    cache, _ = decoding.encode(v, CONFIG, instance)

    def at(t):
        def forced(s, state):
            act = env.Action(solution.area[s], solution.corner[s], solution.pattern[s])
            return env.step(state, act)

        state = jax.lax.fori_loop(0, t, forced, env.reset(instance))
        return decoding.step_logits(
            v, CONFIG, cache, env.observation(state), solution.area[t], solution.corner[t])

    return jax.vmap(at)(steps)


def test_padding_does_not_change_first_or_later_step_logits():
    g_sol, *_ = decoded_padded()
    pad_sol = take(g_sol, 0)  # a solution of map 1 of U, padded with -1 rows
    sol = jax.tree_util.tree_map(lambda x: x[:10], pad_sol)
    steps = jnp.array([0, 1, 4, 9])
    both = fast_jit(lambda v, a, b: (step_logits(v, a, sol, steps), step_logits(v, b, pad_sol, steps)))
    ref, got = both(variables(), take(unpadded_batch(), 1), take(padded_batch(), 0))
    for x, y in zip(ref, got):
        np.testing.assert_allclose(np.asarray(y)[:, : x.shape[1]], x, rtol=1e-4, atol=1e-4)


def test_training_statistics_ignore_padding():
    v = variables()
    encode = fast_jit(lambda i: decoding.encode_batch(v, CONFIG, i, train=True, update_stats=True))
    batch = unpadded_batch()
    cache, stats = encode(batch)
    cache_pad, stats_pad = encode(problem.pad_instance(batch, 13, 4))
    leaves = jax.tree_util.tree_leaves(stats)
    assert all(not np.allclose(s, s0) for s, s0 in zip(leaves, jax.tree_util.tree_leaves(v["batch_stats"])))
    for s, s_pad in zip(leaves, jax.tree_util.tree_leaves(stats_pad)):
        np.testing.assert_allclose(s_pad, s, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(cache_pad.node_h[:, :10], cache.node_h, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(cache_pad.area.q_start[:, :3], cache.area.q_start, rtol=1e-4, atol=1e-4)


def test_training_rollout_gradients_are_finite_on_a_padded_batch():
    """REINFORCE-style loss through a whole training rollout (batch statistics,
    running averages updated), including finished steps of padded instances."""
    v = variables()
    instances = padded_batch()

    @fast_jit
    def loss_and_grad(params, key):
        def loss(p):
            res = decoding.rollout({"params": p, "batch_stats": v["batch_stats"]}, CONFIG,
                                   instances, key, train=True, update_stats=True)
            return jnp.mean(res.logp * jax.lax.stop_gradient(res.cost)), res
        return jax.value_and_grad(loss, has_aux=True)(params)

    (_, res), grads = loss_and_grad(v["params"], jax.random.PRNGKey(5))
    check_solutions(instances, res.solution, res.cost)
    for g in jax.tree_util.tree_leaves(grads):
        assert np.isfinite(np.asarray(g)).all()
    # Every parameter is used (the last layer's edge update is not even built),
    # except the attention-key biases of Networks II/III: ``b_1 . q`` is the
    # same for every candidate and cancels in the softmax, so the folded
    # networks drop it (its gradient was 0 up to rounding before).
    flat = flatten_dict(grads, sep="/")
    unused = {f"network_{i}/W_1/bias" for i in (2, 3)}
    assert {k for k, g in flat.items() if not float(jnp.abs(g).max()) > 0} == unused
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(res.batch_stats))


def test_symmetry_tables_match_the_geometry():
    inst = random_batch(4, 2, 6, 1)
    c = problem.corners(inst.centers, inst.half_sizes)
    for t in range(symmetries.NUM_SYMMETRIES):
        image = symmetries.transform_instance(inst, t)
        ct = problem.corners(image.centers, image.half_sizes)
        for k in range(4):
            np.testing.assert_allclose(
                ct[..., symmetries.CORNER_FORWARD[t, k], :],
                symmetries.transform_points(c[..., k, :], t), atol=1e-6,
            )
        np.testing.assert_array_equal(symmetries.CORNER_BACK[t][symmetries.CORNER_FORWARD[t]], np.arange(4))


def test_each_augmented_solution_is_valid_with_the_transformed_cost():
    instances = unpadded_batch()

    def per_symmetry(v, t):
        image = symmetries.transform_instance(instances, t)
        res = decoding.rollout(v, CONFIG, image, greedy=True)
        return res.cost, symmetries.restore_solution(res.solution, t)

    @fast_jit
    def run(v):  # one program: every symmetry's solution, and what augment:8 keeps
        every = jax.vmap(per_symmetry, in_axes=(None, 0))(v, jnp.arange(8))
        return every, strategies.best_of(v, CONFIG, instances, jax.random.PRNGKey(0), augment=8)

    (costs, sols), (best_sol, best) = run(variables())
    for t in range(8):
        sol = take(sols, t)
        restored = evaluate(instances, sol)
        check_solutions(instances, sol, restored)
        np.testing.assert_allclose(restored, costs[t], rtol=1e-5)
    # The symmetries really decode differently (an untrained model is not invariant).
    assert len({tuple(np.asarray(sols.area[t, 0])) for t in range(8)}) > 1
    # augment:8 keeps the cheapest of exactly these.
    check_solutions(instances, best_sol, best)
    np.testing.assert_allclose(best, np.min(np.asarray(costs), axis=0), rtol=1e-5)


def test_best_over_keeps_the_first_cheapest_across_chunks():
    table = jnp.array([[3.0, 1.0], [2.0, 5.0], [2.0, 0.5], [1.0, 4.0], [4.0, 0.5]])

    def fn(x):
        sol = problem.Solution(*(jnp.full((2, 3), x, jnp.int32) for _ in range(4)))
        return sol, table[x]

    for chunk in (1, 2, 3, 5, 8):
        sol, cost = strategies._best_over(jax.vmap(fn), jnp.arange(5), chunk, fn(0))
        np.testing.assert_array_equal(cost, [1.0, 0.5])
        np.testing.assert_array_equal(sol.area[:, 0], [3, 2])


@pytest.mark.parametrize("strategy", ["sample:1", "sample:5", "augment:8+sample:2"])
def test_sampling_strategies_are_valid_on_the_original_instances(strategy):
    instances = unpadded_batch()
    v = variables()
    key = jax.random.PRNGKey(3)
    # max_parallel=6 < candidates x B: several chunks are scanned, one padded.
    sol, cost = solve(instances, strategy, key, max_parallel=6)
    check_solutions(instances, sol, cost)
    again = solve(instances, strategy, key, max_parallel=6)
    np.testing.assert_array_equal(again[1], cost)
    other = solve(instances, strategy, jax.random.PRNGKey(4), max_parallel=6)
    assert not np.array_equal(np.asarray(other[0].area), np.asarray(sol.area))


def test_method_strings():
    S = strategies

    def parse(text):
        method = pipeline.parse_method(text)
        return method.decoder, method.refine, method.raw

    assert parse("greedy") == (S.Greedy(), None, False)
    assert parse("sample:12") == (S.Sample(samples=12), None, False)
    assert parse("augment:8") == (S.Augment(samples=0), None, False)
    assert parse("augment:8+sample:3") == (S.Augment(samples=3), None, False)
    assert pipeline.parse_method("augment:8+sample:3").decoder.candidates == 24
    assert parse("starts:6+raw") == (S.Starts(starts=6), None, True) and parse("starts:6")[0].candidates == 6
    assert parse("sample:2+refine") == (S.Sample(samples=2), S.Refine(rounds=10), False)
    assert parse("augment:8+sample:3+refine:4") == (S.Augment(samples=3), S.Refine(rounds=4), False)
    for text in ("greedy", "sample:12", "augment:8", "augment:8+sample:3", "starts:5"):
        assert str(parse(text)[0]) == text and pipeline.parse_method(text).arg == text
    assert str(parse("greedy+refine:4")[1]) == "refine:4"
    assert pipeline.parse_method("heuristic:random+refine:2").refine == S.Refine(rounds=2)
    assert parse("augment:8+refine:10/40") == (S.Augment(samples=0), S.Refine(rounds=10, kicks=40), False)
    assert str(parse("augment:8+refine:10/40")[1]) == "refine:10/40"
    with pytest.raises(ValueError, match="a number of kicks .R/K. or a budget .@S., not both"):
        parse("greedy+refine:4/2@0.1")
    assert pipeline.parse_method("heuristic:random").decoder is None
    for bad, message in ((lambda: S.Sample(samples=0), "samples must be >= 1"),
                         (lambda: S.Augment(samples=-1), "samples must be >= 0"),
                         (lambda: S.Refine(rounds=0), "rounds must be >= 1"),
                         (lambda: S.Refine(rounds=2, kicks=-1), "kicks must be an integer >= 0"),
                         (lambda: S.Refine(rounds=2, seconds=0.5, kicks=3), "not both"),
                         (lambda: S.Sample(samples=True), "samples must be an int"),
                         (lambda: pipeline.Method("x", "model", "greedy"), "has a decoder"),
                         (lambda: pipeline.Method("x", "heuristic", "nearest", raw=True), "a model's method alone"),
                         (lambda: pipeline.Method("x", "model", "greedy", refine=S.Refine(), raw=True,
                                                  decoder=S.Greedy()), "give one")):
        with pytest.raises(ValueError, match=message):
            bad()
    with pytest.raises(TypeError, match="strategies.Decoder"):
        solver.make_solver(CONFIG, "greedy")


@pytest.mark.parametrize("strategy", ["", "Greedy", "sample:0", "sample:-1", "sample:x",
                                      "augment:4", "augment:8+sample:0", "sample:2+augment:8",
                                      "greedy ", None, "refine", "+refine", "greedy+refine:0",
                                      "greedy+refine+refine", "greedy+Refine", "starts:0",
                                      "greedy+refine:4/0", "greedy+refine/4"])
def test_bad_strategy_is_refused(strategy):
    valid = re.escape(pipeline.usage())
    assert pipeline.usage().startswith("greedy, sample:K, augment:8, augment:8+sample:K or starts:K (the model; K a "
                                       "positive integer), each optionally followed by +raw")
    with pytest.raises(ValueError, match=f"unknown method {re.escape(repr(strategy))}; use {valid}"):
        solve(unpadded_batch(), strategy)


def test_one_parser_and_inference_imports_no_solving():
    # inference is model I/O: it imports neither the solve path nor the decoders.
    code = ("import sys, armata_jax.inference; "
            "assert not {'armata_jax.pipeline', 'armata_jax.strategies', 'armata_jax.solver'} & set(sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert not hasattr(pipeline.solver, "pipeline") and not hasattr(strategies, "pipeline")
    for name in ("parse", "Strategy", "usage", "split_refine", "split_raw", "parse_decoder", "forms"):
        assert not hasattr(strategies, name), name
    for name in ("solve", "make_solver"):
        from armata_jax import inference

        assert not hasattr(inference, name), name


@pytest.mark.parametrize("train", [False, True], ids=["eval", "train"])
def test_samples_share_one_encoding_and_equal_repeated_instances(train):
    """``samples=K`` (one encoding per instance, samples reading its cache) gives
    what decoding each instance repeated K times gives: the same solutions,
    log-probabilities and, in training mode, batch statistics; the parallel
    scorer agrees with both."""
    v, inst, k = variables(), padded_batch(), 3
    key = jax.random.PRNGKey(2)

    @fast_jit
    def both(v):
        shared = decoding.rollout(v, CONFIG, inst, key, train=train, update_stats=train, samples=k)
        repeated = decoding.rollout(v, CONFIG, decoding.repeat(inst, k), key, train=train, update_stats=train)
        scored = decoding.score(v, CONFIG, inst, shared.solution, train=train, samples=k)
        return shared, repeated, scored

    shared, repeated, scored = both(v)
    assert_same_solution(shared.solution, repeated.solution, 12)
    check_solutions(decoding.repeat(inst, k), shared.solution, shared.cost)
    for res in (repeated, scored):
        np.testing.assert_allclose(shared.step_logp, res.step_logp, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(shared.cost, res.cost, rtol=1e-6)
    for a, b in zip(jax.tree_util.tree_leaves(shared.batch_stats), jax.tree_util.tree_leaves(repeated.batch_stats)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_multi_start_forces_each_first_choice_and_never_loses_to_greedy():
    # P: padded, one map with only 4 real areas (fewer than the 6 starts).
    instances = padded_batch()
    v = variables()
    greedy_sol, greedy_cost = solve(instances, "greedy+raw")
    one_sol, one_cost = solve(instances, "starts:1+raw")
    assert_same_solution(one_sol, greedy_sol, 12)
    # max_parallel=8 < 6 starts x 4 maps: the starts are scanned in chunks.
    sol, cost = jax.jit(lambda: strategies.multi_start(v, CONFIG, instances, 6, max_parallel=8))()
    check_solutions(instances, sol, cost)
    assert np.all(np.asarray(cost) <= np.asarray(greedy_cost) + 1e-6)
    # Each start's first area is the policy's s-th choice: the best start's
    # is among the top 6 legal ones (or the greedy one when a map has fewer).
    first = jax.jit(lambda insts: jax.vmap(lambda c, inst: decoding.step_logits(
        v, CONFIG, c, env.observation(env.reset(inst)), jnp.int32(0), jnp.int32(0))[0]
    )(decoding.encode_batch(v, CONFIG, insts)[0], insts))(instances)
    for b in range(4):
        legal = int(instances.area_mask[b].sum())
        top = np.argsort(-np.asarray(first[b]), kind="stable")[:min(6, legal)]
        assert int(sol.area[b, 0]) in top
    assert (np.asarray(cost) < np.asarray(greedy_cost) - 1e-6).any()  # another start paid somewhere


def test_solvers_split_a_batch_over_threads_with_the_same_results():
    # 5 maps on 2 threads: the last part is padded. Sampling runs as one part.
    params = variables()
    instances = random_batch(5, 3, 8, 5)
    key = jax.random.PRNGKey(1)
    decoder = lambda text: pipeline.parse_method(text).decoder  # noqa: E731
    for strategy in ("greedy", "augment:8", "starts:3"):
        for route_len in (None, 3):  # the network's modes; the optimal ones in the same program
            one = solver.make_solver(CONFIG, decoder(strategy), threads=1, route_len=route_len)
            split = solver.make_solver(CONFIG, decoder(strategy), threads=2, route_len=route_len)
            assert hasattr(one, "lower") and not hasattr(split, "lower")
            for a, b in zip(jax.tree.leaves(one(params, instances, key, 0.5)),
                            jax.tree.leaves(split(params, instances, key, 0.5))):
                assert a.shape == b.shape
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert hasattr(solver.make_solver(CONFIG, decoder("sample:4"), threads=2), "lower")
    assert hasattr(solver.make_solver(CONFIG, decoder("augment:8+sample:2"), threads=2, route_len=3), "lower")
    with pytest.raises(ValueError, match="threads must be"):
        solver.make_solver(CONFIG, decoder("greedy"), threads=0)


@pytest.mark.parametrize("strategy", ["greedy", "sample:3"])
def test_one_program_decodes_gives_optimal_modes_and_costs(strategy):
    # The fused program's plans and costs are the three stages' apart, bit for bit, and it compiles once.
    params, instances, key = variables(), unpadded_batch(), jax.random.PRNGKey(2)
    decoder = pipeline.parse_method(strategy).decoder
    fused = solver.make_solver(CONFIG, decoder, threads=1, route_len=4)
    raw, _ = solver.make_solver(CONFIG, decoder, threads=1)(params, instances, key, 0.5)
    apart = jax.jit(strategies.optimal_modes, static_argnums=2)(instances, raw, 4)
    cost = jax.jit(decoding.evaluate_batch)(instances, apart)
    got, got_cost = fused(params, instances, key, 0.5)
    for field in ("agent", "area", "corner", "pattern"):
        np.testing.assert_array_equal(np.asarray(getattr(got, field)), np.asarray(getattr(apart, field)))
    np.testing.assert_array_equal(np.asarray(got_cost), np.asarray(cost))
    solved = pipeline.solve(strategy, instances, model=(params, CONFIG), key=key, threads=1, temperature=0.5)
    np.testing.assert_array_equal(np.asarray(solved.cost), np.asarray(cost))
    assert solved.steps == " + optimal modes"


@pytest.mark.parametrize("compile_apart", [False, True])
def test_a_model_method_traces_one_program(compile_apart):
    # A map of a shape no other test solves, on fresh solvers: the decoding, the optimal modes and
    # the cost are one program, traced and compiled once (compiled apart or not).
    solver._jitted.cache_clear()
    maps = random_batch(30 + compile_apart, 2, 13, 1)
    key, model = jax.random.PRNGKey(0), (variables(), CONFIG)
    jax.block_until_ready((maps, key))
    traced = []
    listener = lambda name, *_, **__: traced.append(name)  # noqa: E731
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        solved = pipeline.solve("augment:8", maps, model=model, key=key, compile_apart=compile_apart)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    assert traced.count("/jax/core/compile/jaxpr_trace_duration") == 1, traced
    assert (solved.compile_seconds > 0) == compile_apart and solved.steps == " + optimal modes"
