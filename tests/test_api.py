"""The Python API, ``import armata_jax as aj``: the README's snippet as written,
against ``armata solve``; the other functions; the missing extras' messages."""

import builtins
import json
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import armata_jax as aj
from armata_jax import cli, inference, io
from armata_jax.nn.model import ModelConfig
from tests import reference

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = "examples/maps_m5_n40.npz"


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """The README's two lines, run from the repository root, and ``armata solve`` on the same maps."""
    out = tmp_path_factory.mktemp("api") / "solutions.npz"
    here = Path.cwd()
    try:
        import os

        os.chdir(ROOT)
        sol = aj.solve(aj.read_instances("examples/maps_m5_n40.npz"))
        assert cli.main(["solve", EXAMPLE, "--out", str(out)]) == 0
    finally:
        os.chdir(here)
    return sol, io.load_solutions(out)


def test_the_readme_snippet_costs_what_armata_solve_reports(solved):
    sol, (cli_solution, cli_cost, _) = solved
    np.testing.assert_array_equal(sol.cost, cli_cost)
    for field in ("agent", "area", "corner", "pattern"):
        assert isinstance(getattr(sol, field), np.ndarray)
        np.testing.assert_array_equal(getattr(sol, field), np.asarray(getattr(cli_solution, field)))
    assert sol.method == "greedy" and sol.seconds.shape == sol.cost.shape == (16,)


def test_the_readme_snippet_solves_validly(solved):
    sol, _ = solved
    maps = aj.read_instances(ROOT / EXAMPLE)
    io.validate_solutions(maps, sol.solution)  # PROBLEM.md's rules
    for b in range(sol.cost.shape[0]):  # an independent float64 cost
        one = jax.tree_util.tree_map(lambda x: x[b], maps)
        per_agent = reference.instance_costs(one, jax.tree_util.tree_map(lambda x: x[b], sol.solution))
        assert sol.cost[b] == pytest.approx(per_agent.sum(), rel=1e-5)
        assert sol.makespan[b] == pytest.approx(per_agent.max(), rel=1e-5)
    cost, makespan = aj.score(maps, sol)
    np.testing.assert_array_equal(cost, sol.cost)
    np.testing.assert_array_equal(makespan, sol.makespan)


def test_methods_models_one_map_and_files(tmp_path, capsys):
    maps = aj.generate(num_agents=3, num_areas=7, count=2, seed=4)
    assert maps.half_sizes.shape == (2, 7)
    for method in ("heuristic:nearest+refine:2", "pyvrp:0.2", "greedy+raw"):
        sol = aj.solve(maps, method=method)
        np.testing.assert_allclose(aj.score(maps, sol)[0], sol.cost, rtol=1e-6)
    nearest = aj.solve(maps, method="heuristic:nearest")
    refined = aj.solve(maps, method="heuristic:nearest+refine:2")
    assert np.all(refined.cost <= nearest.cost + 1e-5)
    # A model given as a loaded model or a path: the shipped one, the same plans.
    model = aj.load_model()
    assert set(model.variables) == {"params", "batch_stats"} and isinstance(model.config, ModelConfig)
    default = aj.solve(maps)
    for given in (model, inference.SHIPPED_MODEL):
        np.testing.assert_array_equal(aj.solve(maps, model=given).area, default.area)
    # One map in, one map out.
    one = jax.tree_util.tree_map(lambda x: x[1], maps)
    single = aj.solve(one)
    assert single.area.shape == (7,) and single.cost.shape == ()
    assert float(single.cost) == pytest.approx(float(default.cost[1]), rel=1e-6)
    assert float(aj.score(one, single)[0]) == pytest.approx(float(single.cost))
    # Written as PROBLEM.md's files, scored by armata score.
    io.save_instances(tmp_path / "maps.npz", maps)
    aj.write_solutions(tmp_path / "s.npz", default, maps)
    io.save_instance(tmp_path / "one.json", one)
    aj.write_solutions(tmp_path / "one_plan.json", single, one)
    capsys.readouterr()
    assert cli.main(["score", str(tmp_path / "maps.npz"), str(tmp_path / "s.npz"), "--json"]) == 0
    np.testing.assert_allclose(json.loads(capsys.readouterr().out)["cost"], default.cost, rtol=1e-6)
    assert cli.main(["score", str(tmp_path / "one.json"), str(tmp_path / "one_plan.json")]) == 0
    assert capsys.readouterr().err == ""


def test_bad_calls_are_refused(tmp_path):
    maps = aj.generate(num_agents=2, num_areas=3)
    with pytest.raises(ValueError, match="unknown method 'best'"):
        aj.solve(maps, method="best")
    sol = aj.solve(maps, method="heuristic:nearest")
    broken = sol.solution.replace(area=np.zeros_like(sol.area))
    with pytest.raises(io.InvalidInputError, match="not a permutation"):
        aj.score(maps, broken)
    with pytest.raises(FileNotFoundError, match="no model directory"):
        aj.load_model(tmp_path / "none")


def test_import_is_cheap():
    code = "import sys, armata_jax as aj; assert 'jax' not in sys.modules; print(sorted(aj.__all__))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert result.returncode == 0, result.stderr
    assert "solve" in result.stdout and "Solutions" in result.stdout
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        aj.nope  # noqa: B018


@pytest.mark.parametrize("module,extra,call", [
    ("pyvrp", "eval", lambda maps: aj.solve(maps, method="pyvrp:0.1")),
    ("ortools", "eval", lambda maps: aj.solve(maps, method="ortools:0.1")),
])
def test_a_missing_extra_names_its_pip_install(monkeypatch, module, extra, call):
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == module else find_spec(name, *a))
    message = rf'needs {module}, which is not installed: pip install "armata-jax\[{extra}\]"'
    with pytest.raises(ImportError, match=message):
        call(aj.generate(num_agents=2, num_areas=3))


def test_missing_matplotlib_and_gymnasium_name_their_pip_install(tmp_path, monkeypatch, capsys):
    real_import = builtins.__import__

    def no(names):
        def fake(name, *args, **kwargs):
            if name.split(".")[0] in names:
                raise ImportError(f"No module named {name!r}")
            return real_import(name, *args, **kwargs)
        return fake

    from armata_jax import plot

    monkeypatch.setattr(builtins, "__import__", no({"matplotlib"}))
    installing = r'which is not installed: pip install "armata-jax\[{}\]"'
    with pytest.raises(ImportError, match="plotting needs matplotlib, " + installing.format("eval")):
        plot.plot_solution(None, None, tmp_path / "x.png")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "metrics.jsonl").write_text('{"epoch": 1, "val_greedy_cost": 3.0, "wall_s": 1.0}\n')
    assert cli.main(["plot-run", str(tmp_path / "run"), "--out", str(tmp_path / "c.png")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("armata: error: plotting needs matplotlib") and len(err.strip().splitlines()) == 1
    monkeypatch.setattr(builtins, "__import__", no({"gymnasium"}))
    monkeypatch.delitem(sys.modules, "armata_jax.gym", raising=False)
    with pytest.raises(ImportError, match="armata_jax.gym needs gymnasium, " + installing.format("gym")):
        import armata_jax.gym  # noqa: F401
