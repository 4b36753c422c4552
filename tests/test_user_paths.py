"""What a user types, checked as they would hit it (``cli.main`` and
``evaluate.main`` in-process): no command overwrites its input, JSON maps and
plans on the command line, the classical solvers as ``--method``, and
``evaluate.py --instances``."""

import hashlib
import importlib.util
import json
import os
from pathlib import Path

import jax
import numpy as np
import pytest

from armata_jax import generator, io, problem
from tests import pictures
from tests.commands import run

ROOT = Path(__file__).resolve().parents[1]



def digest(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def maps(tmp_path_factory):
    """Two small maps as .npz, and the first as a one-instance JSON map."""
    folder = tmp_path_factory.mktemp("maps")
    batch = generator.generate_batch(jax.random.PRNGKey(5), 3, 8, 2)
    io.save_instances(folder / "maps.npz", batch)
    io.save_instance(folder / "one.json", jax.tree_util.tree_map(lambda x: x[0], batch))
    return folder


# ------------------------------------------------ no command destroys its input


def test_solve_refuses_to_write_over_its_input(tmp_path, capsys, maps):
    path = tmp_path / "maps.npz"
    path.write_bytes((maps / "maps.npz").read_bytes())
    before = digest(path)
    os.symlink(path, tmp_path / "link.npz")
    os.link(path, tmp_path / "hard.npz")
    cases = [
        ("--out", path),  # the same name
        ("--out", tmp_path / "sub" / ".." / "maps.npz"),  # another spelling
        ("--out", tmp_path / "link.npz"),  # a symbolic link to it
        ("--out", tmp_path / "hard.npz"),  # a hard link to it
    ]
    for flag, out in cases:
        code, stdout, err = run(capsys, "solve", path, "--method", "heuristic:nearest", flag, out)
        assert code == 2 and "is the input MAPS" in err and stdout == "", (out, err)
    code, _, err = run(capsys, "solve", path, "--method", "heuristic:nearest", "--out", tmp_path / "s.npz", "--plot", path)
    assert code == 2 and "--plot" in err and "is the input MAPS" in err
    code, _, err = run(capsys, "solve", path, "--method", "heuristic:nearest", "--out", tmp_path / "s.npz",
                       "--plot", tmp_path / "s.npz")
    assert code == 2 and "also the output --out" in err
    assert digest(path) == before
    assert sorted(os.listdir(tmp_path)) == ["hard.npz", "link.npz", "maps.npz"]


def test_plot_run_refuses_to_write_over_the_metrics(tmp_path, capsys):
    metrics = tmp_path / "metrics.jsonl"
    metrics.write_text('{"epoch": 1, "val_cost": 3.0, "epoch_seconds": 1.0}\n')
    before = digest(metrics)
    code, _, err = run(capsys, "plot-run", tmp_path, "--out", metrics)
    assert code == 2 and "is the input RUN_DIR" in err
    code, _, err = run(capsys, "compare-runs", f"a={tmp_path}", "--out", metrics)
    assert code == 2 and "is the input run a" in err
    assert digest(metrics) == before


# --------------------------------------------------------------- JSON files


def test_solve_a_json_map_to_a_json_plan_and_score_it(tmp_path, capsys, maps):
    plan = tmp_path / "plan.json"
    code, stdout, err = run(capsys, "solve", maps / "one.json", "--out", plan, "--plot", tmp_path / "p.png")
    assert code == 0, err
    reported = float(stdout.split("mean cost ")[1].split(";")[0])
    data = json.loads(plan.read_text())
    assert sorted(data) == ["cost", "makespan", "routes"] and len(data["routes"]) == 3
    code, stdout, err = run(capsys, "score", maps / "one.json", plan, "--json")
    assert code == 0 and err == ""
    scored = json.loads(stdout)
    np.testing.assert_allclose(scored["cost"], [reported], rtol=1e-6)
    # The plan is the JSON form of the .npz one for the same map, and scores the same.
    code, _, err = run(capsys, "solve", maps / "one.json", "--out", tmp_path / "plan.npz")
    assert code == 0, err
    instance = io.load_instance(maps / "one.json")
    from_npz, cost, _ = io.load_solutions(tmp_path / "plan.npz")
    first = jax.tree_util.tree_map(lambda x: x[0], from_npz)
    assert io.solution_to_routes(first, 3) == data["routes"]
    np.testing.assert_allclose(float(problem.evaluate(instance, first)[0]), cost[0], rtol=1e-6)
    pictures.check_plan_picture(tmp_path / "p.png", instance)


def test_json_and_npz_mix_and_are_told_apart_by_content(tmp_path, capsys, maps):
    # A JSON map under an .npz name, and an .npz batch under no suffix, still load.
    (tmp_path / "map.npz").write_bytes((maps / "one.json").read_bytes())
    (tmp_path / "batch").write_bytes((maps / "maps.npz").read_bytes())
    code, _, err = run(capsys, "solve", tmp_path / "map.npz", "--method", "heuristic:nearest", "--out", tmp_path / "a.json")
    assert code == 0, err
    code, _, err = run(capsys, "score", maps / "one.json", tmp_path / "a.json")
    assert code == 0 and err == ""
    code, _, err = run(capsys, "solve", tmp_path / "batch", "--method", "heuristic:nearest", "--out", tmp_path / "b.npz")
    assert code == 0, err
    # A batch of two cannot become one JSON plan: refused before any work.
    code, _, err = run(capsys, "solve", maps / "maps.npz", "--method", "heuristic:nearest", "--out", tmp_path / "c.json")
    assert code == 2 and "holds 2 maps" in err and not (tmp_path / "c.json").exists()
    code, _, err = run(capsys, "score", maps / "maps.npz", tmp_path / "a.json")
    assert code == 2 and "one instance's solution, but there are 2" in err


def test_files_in_neither_format_are_refused_naming_the_formats(tmp_path, capsys, maps):
    (tmp_path / "notes.txt").write_text("agents: 3\n")
    code, _, err = run(capsys, "solve", tmp_path / "notes.txt", "--method", "heuristic:nearest", "--out", tmp_path / "s.npz")
    assert code == 2 and "neither an .npz archive nor a JSON object" in err and "one map as JSON" in err
    code, _, err = run(capsys, "score", maps / "one.json", tmp_path / "notes.txt")
    assert code == 2 and "neither an .npz archive nor a JSON object" in err
    # A damaged file keeps its format's own message.
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    code, _, err = run(capsys, "solve", tmp_path / "bad.npz", "--method", "heuristic:nearest", "--out", tmp_path / "s.npz")
    assert code == 2 and "not a valid .npz file" in err
    (tmp_path / "bad.json").write_text("{ nope")
    code, _, err = run(capsys, "solve", tmp_path / "bad.json", "--method", "heuristic:nearest", "--out", tmp_path / "s.npz")
    assert code == 2 and "invalid JSON" in err
    assert not (tmp_path / "s.npz").exists()


# ------------------------------------------------------ classical solvers


@pytest.mark.parametrize("method", ["pyvrp:1", "ortools:0.2", "exact"])
def test_solve_with_a_classical_solver(tmp_path, capsys, maps, method):
    policy = method.split(":")[0]
    out = tmp_path / "s.npz"
    code, stdout, err = run(capsys, "solve", maps / "maps.npz", "--method", method, "--out", out)
    assert code == 0, err
    instances = io.load_instances(maps / "maps.npz")
    solution, cost, seconds = io.load_solutions(out, instances=instances)  # validates
    recomputed = np.asarray(jax.vmap(problem.evaluate)(instances, solution)[0])
    np.testing.assert_allclose(cost, recomputed, rtol=1e-6)
    assert seconds.shape == (2,) and np.all(seconds > 0)
    assert f"with {policy}" in stdout
    if policy == "exact":
        exact_costs = cost
        code, _, err = run(capsys, "solve", maps / "maps.npz", "--method", "heuristic:nearest", "--out", tmp_path / "g.npz")
        _, greedy_costs, _ = io.load_solutions(tmp_path / "g.npz")
        assert np.all(exact_costs <= greedy_costs + 1e-5)


def test_classical_options_are_checked_before_work(tmp_path, capsys, maps):
    out = tmp_path / "s.npz"
    for argv, match in [
        (["--method", "exact:1"], "unknown method 'exact:1'"),
        (["--method", "pyvrp:0"], "unknown method 'pyvrp:0'"),
        (["--method", "heuristic:nearest", "--workers", "2"], "--workers applies to"),
        (["--method", "pyvrp:1", "--checkpoint", "x"], "apply to the model's methods, not pyvrp:1"),
    ]:
        code, _, err = run(capsys, "solve", maps / "maps.npz", *argv, "--out", out)
        assert code == 2 and match in err, (argv, err)
    big = tmp_path / "big.json"
    io.save_instance(big, generator.generate(jax.random.PRNGKey(0), 2, 12))
    code, _, err = run(capsys, "solve", big, "--method", "exact", "--out", out)
    assert code == 2 and "at most" in err
    assert not out.exists()


# ------------------------------------------------------ evaluate.py --instances


def _evaluate_main():
    spec = importlib.util.spec_from_file_location("evaluate_script", ROOT / "evaluate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_evaluate_any_map_file(tmp_path, capsys, maps):
    main = _evaluate_main()
    out = tmp_path / "res"
    assert main(["--instances", str(maps / "maps.npz"), "--instances", str(maps / "one.json"),
                 "--methods", "greedy,pyvrp:1", "--out", str(out)]) == 0
    table = (out / "results.md").read_text()
    # One panel per source, one point per method in the method's tab10 colour, legend below.
    pictures.check_series_picture(out / "front.png", [pictures.tab10(0), pictures.tab10(1)], (400, 800))
    assert (out / "gaps_maps.png").is_file()
    assert "maps cost" in table and "one cost" in table and "| pyvrp:1 |" in table
    results = json.loads((out / "results.json").read_text())
    assert results["sizes"] == {"maps": 2, "one": 1}
    assert results["files"] == {"maps": str(maps / "maps.npz"), "one": str(maps / "one.json")}
    rows = results["sets"]["maps"]
    instances = io.load_instances(maps / "maps.npz")
    solution, cost, _ = io.load_solutions(out / "maps__pyvrp_1.npz", instances=instances)
    assert rows["pyvrp:1"]["mean_cost"] == pytest.approx(float(np.mean(cost)))
    assert rows["pyvrp:1"]["mean_cost"] <= rows["greedy"]["mean_cost"]
    # An output that is one of the inputs is refused before any work.
    (tmp_path / "in").mkdir()
    victim = tmp_path / "in" / "results.json"
    victim.write_bytes((maps / "one.json").read_bytes())
    before = digest(victim)
    assert main(["--instances", str(victim), "--methods", "heuristic:nearest", "--out", str(tmp_path / "in")]) == 2
    assert "would overwrite the input" in capsys.readouterr().err
    assert digest(victim) == before


# ------------------------------------------------------------- Gymnasium


def test_a_model_episode_in_gymnasium_costs_what_armata_solve_reports(tmp_path, capsys):
    """The episode is the network's own decisions: ``armata solve --raw-modes``."""
    armata_gym = pytest.importorskip("armata_jax.gym")
    environment, policy = armata_gym.ArmataEnv(num_agents=3, num_areas=8), armata_gym.ModelPolicy()
    obs, info = environment.reset(seed=4)
    terminated, episode_return = False, 0.0
    while not terminated:
        obs, reward, terminated, truncated, info = environment.step(policy(obs))
        episode_return += reward
    io.save_instance(tmp_path / "map.json", environment.unwrapped.instance)
    code, stdout, err = run(capsys, "solve", tmp_path / "map.json", "--raw-modes", "--out", tmp_path / "plan.json")
    assert code == 0, err
    reported = float(stdout.split("mean cost ")[1].split(";")[0])
    np.testing.assert_allclose(-episode_return, reported, rtol=1e-5)
    # By default the same area orders get optimal corners and patterns: never costlier.
    code, stdout, err = run(capsys, "solve", tmp_path / "map.json", "--out", tmp_path / "dp.json")
    assert code == 0 and "+ optimal modes" in stdout
    assert float(stdout.split("mean cost ")[1].split(";")[0]) <= reported + 1e-5
    dp_routes = json.loads((tmp_path / "dp.json").read_text())["routes"]
    raw_routes = json.loads((tmp_path / "plan.json").read_text())["routes"]
    assert [[e[0] for e in r] for r in dp_routes] == [[e[0] for e in r] for r in raw_routes]
    np.testing.assert_allclose(info["cost"], reported, rtol=1e-5)
    plan = json.loads((tmp_path / "plan.json").read_text())["routes"]
    assert io.solution_to_routes(environment.unwrapped.solution, 3) == plan
