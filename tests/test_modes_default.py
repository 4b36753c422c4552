"""Optimal modes by default: the model's area orders get DP-optimal corners and
patterns unless ``+raw`` / ``--raw-modes`` keeps the network's own."""

import jax
import numpy as np
import pytest

from armata_jax import cli, evaluation, generator, inference, io, pipeline, problem, refine, strategies


@pytest.fixture(scope="module")
def shipped():
    return inference.load_model(inference.SHIPPED_MODEL)


def solve(instances, model, method):
    solved = pipeline.solve(method, instances, model=model)
    return solved.solution, solved.cost


def test_raw_strings_parse():
    parse = pipeline.parse_method
    raw = parse("greedy+raw")
    assert (raw.decoder, raw.refine, raw.raw) == (strategies.Greedy(), None, True)
    assert parse("augment:8+sample:2+raw").decoder == strategies.Augment(samples=2)
    assert parse("greedy").optimal_modes and not parse("greedy+raw").optimal_modes
    assert not parse("greedy+refine").optimal_modes  # refine ends with the same DP
    assert not parse("heuristic:nearest").optimal_modes
    with pytest.raises(ValueError, match="give one"):
        parse("greedy+raw+refine")
    with pytest.raises(ValueError, match="unknown method"):
        parse("greedy+refine+raw")
    assert evaluation.parse_method("sample:4+raw").raw and not evaluation.parse_method("sample:4").raw
    with pytest.raises(ValueError, match="unknown method"):
        evaluation.parse_method("heuristic:greedy+raw")


def test_solve_gives_the_decoded_orders_optimal_modes(shipped):
    instances = generator.make_test_set("m4_n24", 4)
    raw, raw_cost = solve(instances, shipped, "greedy+raw")
    dp, dp_cost = solve(instances, shipped, "greedy")
    np.testing.assert_array_equal(np.asarray(dp.area), np.asarray(raw.area))
    io.validate_solutions(instances, dp)
    expected = refine.refine_modes(instances, raw)
    for field in ("corner", "pattern"):
        np.testing.assert_array_equal(np.asarray(getattr(dp, field)), np.asarray(getattr(expected, field)))
    np.testing.assert_allclose(dp_cost, jax.vmap(problem.evaluate)(instances, dp)[0], rtol=1e-6)
    assert np.all(np.asarray(dp_cost) <= np.asarray(raw_cost) + 1e-5)
    assert float(np.mean(dp_cost)) < float(np.mean(raw_cost))  # the DP finds something on 4 maps


def test_cli_raw_modes_is_checked(tmp_path, capsys):
    maps = tmp_path / "maps.npz"
    io.save_instances(maps, generator.make_test_set("m4_n24", 2))
    out = str(tmp_path / "s.npz")
    assert cli.main(["solve", str(maps), "--raw-modes", "--method", "greedy+refine", "--out", out]) == 2
    assert "give one" in capsys.readouterr().err
    assert cli.main(["solve", str(maps), "--method", "heuristic:nearest", "--raw-modes", "--out", out]) == 2
    assert "apply to the model's methods" in capsys.readouterr().err
    assert cli.main(["solve", str(maps), "--method", "greedy+raw+refine", "--out", out]) == 2
    assert "give one" in capsys.readouterr().err


def test_compare_models_greedy_gets_optimal_modes():
    # evaluation.compare_models (tools/compare_models.py): a strategy means what it means in armata solve.
    model = inference.load_model(str(inference.SHIPPED_MODEL))
    rows = list(evaluation.compare_models([model, model], ["m4_n24"], 8, ["greedy", "greedy+raw"]))
    assert [(r["tours"], r["method"]) for r in rows] == \
        [("closed", "greedy"), ("closed", "greedy+raw"), ("open", "greedy"), ("open", "greedy+raw")]
    cost = {(r["tours"], r["method"]): r["costs"] for r in rows}
    maps = generator.make_test_set("m4_n24", 8)
    _, greedy = solve(maps, model, "greedy")
    _, raw = solve(maps, model, "greedy+raw")
    np.testing.assert_allclose(cost["closed", "greedy"][0], greedy, rtol=1e-6)
    np.testing.assert_allclose(cost["closed", "greedy+raw"][0], raw, rtol=1e-6)
    assert np.mean(cost["closed", "greedy"][0]) < np.mean(cost["closed", "greedy+raw"][0])
    for r in rows:  # a model against itself
        np.testing.assert_array_equal(r["costs"][0], r["costs"][1])
        assert r["near"][0] == r["near"][1] and 0 <= r["near"][0] <= 100
