import functools
import json

import jax
import numpy as np
import pytest

from armata_jax import evaluation, inference, io, generator, pipeline, problem
from armata_jax.cli import main as armata_main
from tests import pictures

# Every test takes its m4_n24 maps from the first COUNT of the set (what
# evaluate(count=COUNT) solves), so that the programs compiled for one batch
# (generation, the shipped model's greedy decoding, the random policy) serve
# them all.
COUNT = 6


@functools.lru_cache(maxsize=None)
def _m4_n24():
    return generator.make_test_set("m4_n24", COUNT)


def m4_n24(count: int = COUNT):
    """The first ``count`` maps of the m4_n24 test set (``make_test_set("m4_n24", count)``)."""
    return jax.tree_util.tree_map(lambda x: x[:count], _m4_n24())


def test_evaluate_writes_consistent_results(tmp_path):
    methods = ["greedy", "augment:8", "heuristic:nearest", "heuristic:random+refine:2", "ortools:0.3", "pyvrp:0.3"]
    # A checkpoint given explicitly (the shipped model: the CLI test below
    # decodes the same batch with it, one compiled program for both).
    res = evaluation.evaluate(["m4_n24"], methods, tmp_path, count=COUNT, solver_count=3,
                              checkpoint=inference.SHIPPED_MODEL, log=lambda s: None)
    rows = res["sets"]["m4_n24"]
    assert res["checkpoint"] == inference.SHIPPED_MODEL
    assert json.loads((tmp_path / "results.json").read_text()) == res
    table = (tmp_path / "results.md").read_text()
    assert "| m4_n24 core-s/map |" in table  # every method's time in core-seconds per map
    instances = m4_n24()
    for m in methods:
        method = evaluation.parse_method(m)
        path = tmp_path / f"m4_n24__{method.file_stem}.npz"
        n = 3 if method.kind == "solver" else COUNT
        part = jax.tree_util.tree_map(lambda x: x[:n], instances)
        assert armata_main(["score", str(_save(tmp_path, part)), str(path)]) == 0
        sol, cost, seconds = io.load_solutions(path, instances=part)
        np.testing.assert_allclose(cost.mean(), rows[m]["mean_cost"], rtol=1e-9)
        np.testing.assert_allclose(jax.vmap(problem.evaluate)(part, sol)[0], cost, rtol=1e-6)
        assert f"| {m} | {rows[m]['mean_cost']:.3f}" in table
        assert rows[m]["mean_gap_pct"] >= 0.0 and rows[m]["gap_instances"] == 3
        assert 0.0 <= rows[m]["nearest_home_pct"] <= 100.0 and f"{rows[m]['nearest_home_pct']:.1f} |" in table
    assert (tmp_path / "gaps_m4_n24.png").is_file()


def _save(tmp_path, instances):
    path = tmp_path / f"inst_{instances.half_sizes.shape[0]}.npz"
    if not path.exists():
        io.save_instances(path, instances)
    return path


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"methods": ["gredy"]}, "unknown method 'gredy'"),
        ({"methods": ["ortools:0"]}, "unknown method 'ortools:0'"),
        ({"sets": ["m9_n99"]}, "unknown test set 'm9_n99'"),
        ({"count": 0}, "count must be in"),
    ],
)
def test_bad_arguments_fail_before_work(tmp_path, kwargs, match):
    args = {"sets": ["m4_n24"], "methods": ["heuristic:nearest"], **kwargs}
    with pytest.raises(ValueError, match=match):
        evaluation.evaluate(args["sets"], args["methods"], tmp_path / "out", count=kwargs.get("count", 4),
                            log=lambda s: None)
    assert not (tmp_path / "out").exists()


def test_missing_checkpoint_fails_before_work(tmp_path):
    with pytest.raises(FileNotFoundError, match="no model directory"):
        evaluation.evaluate(["m4_n24"], ["greedy"], tmp_path / "out", count=2,
                            checkpoint=str(tmp_path / "nope"), log=lambda s: None)
    assert not (tmp_path / "out").exists()


def test_cli_solves_with_the_shipped_model_by_default(tmp_path, capsys):
    inst = _save(tmp_path, m4_n24())
    out = tmp_path / "sol.npz"
    assert armata_main(["solve", str(inst), "--out", str(out), "--plot", str(tmp_path / "r.png")]) == 0
    assert "shipped model" in capsys.readouterr().out
    assert armata_main(["score", str(inst), str(out)]) == 0
    pictures.check_plan_picture(tmp_path / "r.png", jax.tree_util.tree_map(lambda x: x[0], m4_n24()))
    # return_to_start false and another size work too.
    open_inst = generator.generate_batch(jax.random.PRNGKey(2), 3, 11, 2, return_to_start=False)
    path = tmp_path / "open.npz"
    io.save_instances(path, open_inst)
    assert armata_main(["solve", str(path), "--out", str(tmp_path / "o.npz"), "--method", "augment:8"]) == 0
    assert armata_main(["score", str(path), str(tmp_path / "o.npz")]) == 0
    _, plain, _ = io.load_solutions(tmp_path / "o.npz")
    assert armata_main(["solve", str(path), "--out", str(tmp_path / "r.npz"),
                        "--method", "augment:8+refine:2"]) == 0
    assert armata_main(["score", str(path), str(tmp_path / "r.npz")]) == 0
    sol, refined, _ = io.load_solutions(tmp_path / "r.npz")
    assert np.all(refined <= plain + 1e-5)
    # The same refinement from pipeline.solve and from armata_jax.solve.
    variables, config = inference.load_model(inference.SHIPPED_MODEL)
    solved = pipeline.solve("augment:8+refine:2", open_inst, model=(variables, config))
    np.testing.assert_allclose(solved.cost, refined, rtol=1e-6)
    np.testing.assert_array_equal(solved.solution.area, sol.area)
    import armata_jax as aj

    solutions = aj.solve(open_inst, method="augment:8+refine:2", model=(variables, config))
    np.testing.assert_array_equal(solutions.cost, refined)
    np.testing.assert_array_equal(solutions.area, sol.area)
    assert "+ refine (2 rounds)" in capsys.readouterr().out


def test_cli_refuses_model_options_for_heuristics(tmp_path, capsys):
    inst = _save(tmp_path, m4_n24(2))
    code = armata_main(["solve", str(inst), "--out", str(tmp_path / "s.npz"), "--method", "heuristic:nearest",
                        "--raw-modes"])
    assert code == 2 and "apply to the model's methods, not heuristic:nearest" in capsys.readouterr().err
    code = armata_main(["solve", str(inst), "--out", str(tmp_path / "s.npz"), "--method", "heuristic:nearest",
                        "--checkpoint", str(tmp_path / "none")])
    assert code == 2 and "apply to the model's methods, not heuristic:nearest" in capsys.readouterr().err
    code = armata_main(["solve", str(inst), "--out", str(tmp_path / "s.npz"), "--checkpoint", str(tmp_path / "none")])
    assert code == 2 and "no model directory" in capsys.readouterr().err
    assert not (tmp_path / "s.npz").exists()


def test_split_statistics_against_a_hand_count():
    # Homes at (0, 0) and (1, 1); areas 0, 2 nearer the first, 1, 3 nearer the second.
    inst = problem.make_instance([[0.0, 0.0], [1.0, 1.0]], [[0.1, 0.1], [0.9, 0.9], [0.2, 0.3], [0.8, 0.8]],
                                 [0.02] * 4)
    # Decisions alternate agents 0, 1: agent 0 takes areas 0 and 1, agent 1 areas 2 and 3.
    sol = problem.Solution(agent=np.array([0, 1, 0, 1]), area=np.array([0, 2, 1, 3]),
                           corner=np.zeros(4, int), pattern=np.zeros(4, int))
    share, excess = evaluation.split_statistics(inst, sol)
    d = lambda p, q: float(np.hypot(p[0] - q[0], p[1] - q[1]))
    wrong = (d((0.2, 0.3), (1, 1)) - d((0.2, 0.3), (0, 0))) + (d((0.9, 0.9), (0, 0)) - d((0.9, 0.9), (1, 1)))
    assert float(share) == pytest.approx(0.5)
    assert float(excess) == pytest.approx(wrong / 4, rel=1e-5)


def test_split_statistics_match_a_loop_on_a_test_set():
    from armata_jax import policies

    instances = m4_n24()
    instances = instances.replace(homes=1.0 - instances.agents)  # the homes count, not the starts
    sol = policies.solve_batch(instances, "random", jax.random.PRNGKey(0))
    share, excess = jax.vmap(evaluation.split_statistics)(instances, sol)
    for b in range(COUNT):
        c, h = np.asarray(instances.centers[b]), np.asarray(instances.homes[b])
        near, extra = [], []
        for t in range(c.shape[0]):
            dist = np.linalg.norm(c[int(sol.area[b, t])] - h, axis=1)
            own = dist[int(sol.agent[b, t])]
            near.append(own <= dist.min())
            extra.append(own - dist.min())
        assert float(share[b]) == pytest.approx(np.mean(near))
        assert float(excess[b]) == pytest.approx(np.mean(extra), rel=1e-4, abs=1e-6)
