"""The ``armata`` command, run in-process through ``main`` (and once as ``python -m``)."""

import json
import math
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from armata_jax import cli, generator, io, timing
from armata_jax.problem import Solution
from tests import pictures
from tests.commands import run



# ------------------------------------------- an independent cost (PROBLEM.md)


def reference_costs(agents, centers, half_sizes, swath, return_to_start, area, corner, pattern):
    """Per-agent tour lengths in float64, written from PROBLEM.md's text alone."""
    m, n = len(agents), len(area)
    signs = [(-1, -1), (1, -1), (1, 1), (-1, 1)]  # counter-clockwise from bottom-left
    costs = np.zeros(m)
    position = [np.asarray(p, np.float64) for p in agents]
    for t in range(n):
        a, j, k, z = t % m, int(area[t]), int(corner[t]), int(pattern[t])
        (cx, cy), r = centers[j], float(half_sizes[j])
        s = 2 * r
        lanes = max(2, math.ceil(s / swath - 1e-6))
        x0, y0 = cx + signs[k][0] * r, cy + signs[k][1] * r
        x1, y1 = 2 * cx - x0, 2 * cy - y0  # the opposite sides
        if z == 0:  # horizontal lanes: end on the opposite horizontal edge
            exit_ = (x1 if lanes % 2 else x0, y1)
        else:  # vertical lanes: end on the opposite vertical edge
            exit_ = (x1, y1 if lanes % 2 else y0)
        costs[a] += math.dist(position[a], (x0, y0)) + (lanes + 1) * s
        position[a] = np.asarray(exit_)
    if return_to_start:
        for a in range(min(m, n)):
            costs[a] += math.dist(position[a], agents[a])
    return costs


def test_reference_matches_worked_example():
    # PROBLEM.md: c=(0.5, 0.5), r=0.02, w=0.01 -> L=4, scan 0.2; from k=0 exit at
    # corner 3 with z=0 and corner 1 with z=1.
    start = [0.48, 0.48]
    for z, exit_ in ((0, (0.48, 0.52)), (1, (0.52, 0.48))):
        c = reference_costs([start], [(0.5, 0.5)], [0.02], 0.01, True, [0], [0], [z])
        assert c[0] == pytest.approx(0.2 + math.dist(exit_, start))


def hand_solution(count, m, n):
    """Round robin with areas in order, corner 0, pattern 0."""
    t = np.arange(n)
    tile = lambda v: np.broadcast_to(v, (count, n)).astype(np.int32).copy()
    return Solution(agent=tile(t % m), area=tile(t), corner=tile(0 * t), pattern=tile(0 * t))


@pytest.fixture(scope="module")
def instances_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("inst") / "inst.npz"
    assert cli.main(["generate", "--m", "3", "--n", "7", "--count", "4", "--seed", "5", "--out", str(path)]) == 0
    return path


def expected_costs(path):
    with np.load(path) as f:
        data = {k: f[k] for k in f.files}
    count, n = data["half_sizes"].shape
    m = data["agents"].shape[1]
    t = np.arange(n)
    per_agent = [
        reference_costs(
            data["agents"][b].astype(np.float64), data["centers"][b].astype(np.float64),
            data["half_sizes"][b].astype(np.float64), float(data["swath"]), bool(data["return_to_start"]),
            t, 0 * t, 0 * t,
        )
        for b in range(count)
    ]
    return np.array([c.sum() for c in per_agent]), np.array([c.max() for c in per_agent])


# ------------------------------------------------------------------- generate


def test_generate_writes_a_valid_batch(instances_file):
    inst = io.load_instances(instances_file)
    assert inst.agents.shape == (4, 3, 2) and inst.half_sizes.shape == (4, 7)
    assert bool(inst.return_to_start.all())


def test_generate_open_and_swath(tmp_path, capsys):
    out = tmp_path / "open.npz"
    code, stdout, _ = run(capsys, "generate", "--m", 2, "--n", 3, "--count", 2, "--seed", 0, "--out", out,
                          "--swath", 0.02, "--open")
    assert code == 0 and str(out) in stdout
    with np.load(out) as f:
        assert not bool(f["return_to_start"]) and float(f["swath"]) == pytest.approx(0.02)


def test_generate_clustered(tmp_path, capsys):
    out = tmp_path / "clustered.npz"
    code, stdout, _ = run(capsys, "generate", "--m", 2, "--n", 6, "--count", 2, "--seed", 0, "--out", out,
                          "--clusters", 2)
    assert code == 0 and "2 clusters" in stdout
    expected = generator.generate_batch(jax.random.PRNGKey(0), 2, 6, 2, clusters=2)
    with np.load(out) as f:
        np.testing.assert_array_equal(f["centers"], np.asarray(expected.centers))


@pytest.mark.parametrize(
    "argv,match",
    [
        (["generate", "--m", "2", "--n", "3", "--count", "1", "--seed", "0", "--out", "x.npz", "--clusters", "-1"],
         r"argument --clusters: expected a non-negative integer"),
        (["generate", "--m", "0", "--n", "3", "--count", "1", "--seed", "0", "--out", "x.npz"], r"argument --m: expected a positive integer, got 0"),
        (["generate", "--m", "2", "--n", "3", "--count", "1", "--seed", "0", "--out", "x.npz", "--swath", "-1"], r"argument --swath"),
        (["generate", "--m", "2", "--n", "3", "--count", "1", "--out", "x.npz"], r"required: --seed"),
        (["frobnicate"], r"invalid choice: 'frobnicate'"),
        ([], r"required: COMMAND"),
        (["solve", "x.npz", "--out", "y.npz", "--frobnicate"], r"unrecognized arguments: --frobnicate"),
        (["replan", "x.json", "p.json", "--at", "0", "--out", "q.json", "--policy", "pyvrp"],
         r"unrecognized arguments: --policy"),
        (["testsets", "--out", "DIR", "--only", "m3_n3"], r"unknown test set\(s\) m3_n3"),
    ],
)
def test_bad_arguments(tmp_path, capsys, monkeypatch, argv, match):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert err.startswith("armata: error:") and len(err.strip().splitlines()) == 1
    assert __import__("re").search(match, err), err
    assert "Traceback" not in err and os.listdir(tmp_path) == []


# ------------------------------------------------------------------- testsets


def test_testsets_only(tmp_path, capsys, monkeypatch):
    real = generator.make_test_set
    monkeypatch.setattr(generator, "make_test_set", lambda name: real(name, count=3))  # speed
    out = tmp_path / "sets"
    code, stdout, _ = run(capsys, "testsets", "--out", out, "--only", "m5_n40", "--only", "m4_n24")
    assert code == 0
    assert sorted(os.listdir(out)) == ["test_m4_n24.npz", "test_m5_n40.npz"]
    inst = io.load_instances(out / "test_m5_n40.npz")
    assert inst.agents.shape == (3, 5, 2) and inst.half_sizes.shape == (3, 40)
    np_real = real("m5_n40", count=3)
    np.testing.assert_array_equal(np.asarray(inst.centers), np.asarray(np_real.centers))
    assert "seed=5040" in stdout


# ---------------------------------------------------------------------- score


def test_score_hand_made_solution(tmp_path, capsys, instances_file):
    cost, span = expected_costs(instances_file)
    sol_path = tmp_path / "sol.npz"
    io.save_solutions(sol_path, hand_solution(4, 3, 7), cost, makespan=span)
    code, out, err = run(capsys, "score", instances_file, sol_path)
    assert code == 0 and err == ""
    lines = out.strip().splitlines()
    assert len(lines) == 5
    for b in range(4):
        words = lines[b].split()
        assert words[:2] == ["instance", f"{b}:"]
        assert float(words[3]) == pytest.approx(cost[b], rel=1e-5)
        assert float(words[5]) == pytest.approx(span[b], rel=1e-5)
    assert lines[4].startswith("mean over 4 instances:")
    assert float(lines[4].split()[5]) == pytest.approx(cost.mean(), rel=1e-5)


def test_score_json(tmp_path, capsys, instances_file):
    cost, span = expected_costs(instances_file)
    sol_path = tmp_path / "sol.npz"
    io.save_solutions(sol_path, hand_solution(4, 3, 7), cost, seconds=np.full(4, 0.5), makespan=span)
    code, out, err = run(capsys, "score", instances_file, sol_path, "--json")
    assert code == 0 and err == ""
    data = json.loads(out)
    assert data["count"] == 4
    np.testing.assert_allclose(data["cost"], cost, rtol=1e-5)
    np.testing.assert_allclose(data["makespan"], span, rtol=1e-5)
    assert data["mean_cost"] == pytest.approx(cost.mean(), rel=1e-5)
    assert data["mean_makespan"] == pytest.approx(span.mean(), rel=1e-5)
    assert data["mean_seconds"] == pytest.approx(0.5)


def test_score_warns_on_stored_cost_mismatch(tmp_path, capsys, instances_file):
    cost, span = expected_costs(instances_file)
    stored = cost.copy()
    stored[2] *= 1.01
    stored[3] *= 1.01
    sol_path = tmp_path / "sol.npz"
    io.save_solutions(sol_path, hand_solution(4, 3, 7), stored, makespan=span)
    code, out, err = run(capsys, "score", instances_file, sol_path)
    assert code == 0
    assert err.startswith("armata: warning:") and "instance 2" in err and "2 of 4" in err
    assert len(out.strip().splitlines()) == 5


@pytest.mark.parametrize(
    "field,index,value,match",
    [
        ("area", (2, 5), 0, r"instance 2: not a permutation .*decision 5 assigns area 0, already assigned at decision 0; area 5 is never assigned"),
        ("agent", (1, 3), 1, r"instance 1: decision 3 belongs to agent 1, breaking the round-robin order"),
        ("corner", (3, 6), 7, r"instance 3: decision 6 has corner 7"),
        ("pattern", (0, 0), -1, r"instance 0: decision 0 has pattern -1"),
    ],
)
def test_score_refuses_invalid_solution(tmp_path, capsys, instances_file, field, index, value, match):
    sol = hand_solution(4, 3, 7)
    arrays = {k: np.asarray(getattr(sol, k)).copy() for k in ("agent", "area", "corner", "pattern")}
    arrays[field][index] = value
    path = tmp_path / "bad.npz"
    np.savez(path, cost=np.ones(4), **arrays)
    code, out, err = run(capsys, "score", instances_file, path)
    assert code == 2 and out == ""
    assert err.startswith("armata: error:") and len(err.strip().splitlines()) == 1
    assert str(path) in err and __import__("re").search(match, err), err


def test_score_refuses_mismatched_files_and_missing_files(tmp_path, capsys, instances_file):
    path = tmp_path / "short.npz"
    io.save_solutions(path, hand_solution(3, 3, 7), np.ones(3), makespan=np.ones(3))
    code, _, err = run(capsys, "score", instances_file, path)
    assert code == 2 and "B=3 instances, but there are B=4" in err
    code, _, err = run(capsys, "score", instances_file, tmp_path / "absent.npz")
    assert code == 1 and err.startswith("armata: error:") and "absent.npz" in err
    assert "No such file" in err and "Traceback" not in err
    code, _, err = run(capsys, "score", path, path)  # a solutions file is not an instances file
    assert code == 2 and "missing key(s) agents" in err


# ---------------------------------------------------------------------- solve


@pytest.mark.parametrize("policy", ["nearest", "random"])
def test_solve_then_score(tmp_path, capsys, instances_file, policy):
    out = tmp_path / f"{policy}.npz"
    code, stdout, err = run(capsys, "solve", instances_file, "--method", f"heuristic:{policy}", "--out", out,
                            "--seed", 3)
    assert code == 0 and err == "", err
    assert "mean cost" in stdout
    inst = io.load_instances(instances_file)
    sol, cost, seconds = io.load_solutions(out, instances=inst)
    assert cost.shape == (4,) and seconds.shape == (4,) and np.all(seconds >= 0)
    code, score_out, err = run(capsys, "score", instances_file, out, "--json")
    assert code == 0 and err == ""  # stored costs agree with the scorer
    np.testing.assert_allclose(json.loads(score_out)["cost"], cost, rtol=1e-6)
    ref = np.array([
        reference_costs(
            np.asarray(inst.agents[b], np.float64), np.asarray(inst.centers[b], np.float64),
            np.asarray(inst.half_sizes[b], np.float64), float(inst.swath[b]), True,
            np.asarray(sol.area[b]), np.asarray(sol.corner[b]), np.asarray(sol.pattern[b]),
        ).sum()
        for b in range(4)
    ])
    np.testing.assert_allclose(cost, ref, rtol=1e-5)


def test_solve_refuses_invalid_instances(tmp_path, capsys):
    path = tmp_path / "bad.npz"
    np.savez(path, agents=np.full((1, 1, 2), 0.1), centers=np.full((1, 2, 2), 0.5),
             half_sizes=np.full((1, 2), 0.1), swath=np.asarray(0.01), return_to_start=np.asarray(True))
    code, _, err = run(capsys, "solve", path, "--method", "heuristic:nearest", "--out", tmp_path / "s.npz")
    assert code == 2 and err.startswith("armata: error:") and "instance 0: area 0" in err and "overlaps area 1" in err
    assert sorted(os.listdir(tmp_path)) == ["bad.npz"]


# --------------------------------------------------------------- python -m


def test_python_m_help():
    result = subprocess.run([sys.executable, "-m", "armata_jax", "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    for command in ("generate", "testsets", "score", "solve"):
        assert command in result.stdout
    assert cli.main(["score", "--help"]) == 0


def test_module_docstring_lists_every_command_and_option():
    parser = cli.build_parser()
    (sub,) = [a for a in parser._actions if a.dest == "command"]
    for name, command in sub.choices.items():
        assert f"armata {name} " in cli.__doc__, name
        for action in command._actions:
            for option in action.option_strings:
                assert option in cli.__doc__, (name, option)


def test_solve_refuses_bad_methods_before_work(tmp_path, capsys, instances_file):
    out = tmp_path / "s.npz"
    for args, match in (
        (["--method", "sample:0"], "unknown method 'sample:0'; use greedy, sample:K, augment:8, "),
        (["--method", "heuristic:best"], "unknown method 'heuristic:best'"),
        (["--method", "pyvrp:0"], "unknown method 'pyvrp:0'"),
        (["--method", "greedy+raw+refine"], "give one"),
        (["--method", "pyvrp:1", "--checkpoint", "x"], "--checkpoint and --raw-modes apply to the model's methods"),
        (["--method", "heuristic:nearest", "--raw-modes"], "apply to the model's methods, not heuristic:nearest"),
        (["--method", "greedy", "--workers", "2"], "--workers applies to the classical solvers"),
        (["--method", "heuristic:greedy"], "unknown method 'heuristic:greedy'; use "),
    ):
        code, stdout, err = run(capsys, "solve", instances_file, "--out", out, *args)
        assert code == 2 and stdout == "" and err.startswith("armata: error:") and match in err, err
        assert len(err.strip().splitlines()) == 1, err
    assert not out.exists()


@pytest.mark.parametrize("flags,use", [
    (["--policy", "pyvrp"], "--method pyvrp:S (S seconds per map)"),
    (["--policy", "greedy"], "--method heuristic:nearest"),
    (["--policy"], "pyvrp:S"),
    (["--strategy", "augment:8"], "--method augment:8"),
    (["--seconds", "1"], "--method ortools:S or pyvrp:S"),
    (["--refine"], "+refine@0.05"),
    (["--method", "greedy", "--refine"], "+refine@0.05"),
    (["--rounds", "3"], "+refine:R"),
    (["--time-limit", "0.1"], "+refine@S"),
    (["--time-limit=0.1"], "+refine@S"),
])
def test_removed_flags_are_refused_with_their_method(tmp_path, capsys, instances_file, flags, use):
    out = tmp_path / "s.npz"
    code, stdout, err = run(capsys, "solve", instances_file, "--out", out, *flags)
    flag = next(f for f in flags if f.startswith("--") and f != "--method").split("=")[0]
    assert code == 2 and stdout == "" and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"armata: error: {flag} was removed; use "), err
    assert use in err and "see --method in 'armata solve --help'" in err, err
    assert not out.exists()


def test_solve_help_leaves_out_the_removed_flags(capsys):
    assert cli.main(["solve", "--help"]) == 0
    text = capsys.readouterr().out
    assert "--method" in text
    for flag in cli.REMOVED:
        assert flag not in text, flag


def test_timed_compiles_then_times():
    import jax.numpy as jnp

    calls = []

    def double(x):
        calls.append(x)
        return 2 * x

    run = timing.timed(double, 3.0, repeats=2, warmup=1)
    assert run.result == 6.0 and len(calls) == 4 and 0 <= run.seconds and 0 <= run.compile_seconds
    jitted = jax.jit(lambda x: x + 1)
    run = timing.timed(jitted, jnp.arange(4))
    np.testing.assert_array_equal(run.result, np.arange(1, 5))
    np.testing.assert_allclose(run.per_instance(4), np.full(4, run.seconds / 4))
    with pytest.raises(ValueError, match="repeats >= 1"):
        timing.timed(double, 1.0, repeats=0)


def test_unwritable_destination_is_a_clean_error(tmp_path, capsys):
    out = tmp_path / "no" / "such" / "dir.npz"
    code, _, err = run(capsys, "generate", "--m", 2, "--n", 3, "--count", 1, "--seed", 0, "--out", out)
    assert code == 1 and err.strip() == f"armata: error: {out}: No such file or directory"
    code, _, err = run(capsys, "generate", "--m", 2, "--n", 3, "--count", 1, "--seed", 0, "--out", tmp_path)
    assert code == 1 and err.startswith(f"armata: error: {tmp_path}:")
    assert os.listdir(tmp_path) == []


def test_compare_runs_draws_runs_against_time(tmp_path, capsys):
    for name, costs in (("a", [3.0, 2.5, 2.4]), ("b", [2.9, 2.8])):
        (tmp_path / name).mkdir()
        rows = [{"epoch": i + 1, "val_greedy_cost": c, "wall_s": 30.0} for i, c in enumerate(costs)]
        (tmp_path / name / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = tmp_path / "cmp.png"
    code, text, _ = run(capsys, "compare-runs", f"first={tmp_path / 'a'}", f"second={tmp_path / 'b'}",
                        "--start", "3.1", "--until", "1.2", "--out", out)
    assert code == 0 and str(out) in text
    pictures.check_series_picture(out, [pictures.tab10(0), pictures.tab10(1)], (400, 600))  # one line per run
    code, _, err = run(capsys, "compare-runs", str(tmp_path / "a"), "--out", out)
    assert code != 0 and "LABEL=RUN_DIR" in err
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "metrics.jsonl").write_text("")
    code, _, err = run(capsys, "compare-runs", f"e={tmp_path / 'empty'}", "--out", out)
    assert code != 0 and "no epochs yet" in err


def test_compare_runs_offsets_a_run_by_its_label_time(tmp_path, capsys, monkeypatch):
    (tmp_path / "a").mkdir()
    rows = [{"epoch": i + 1, "val_greedy_cost": c, "wall_s": 60.0} for i, c in enumerate([3.0, 2.5, 2.4])]
    (tmp_path / "a" / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    from armata_jax import plot

    drawn = {}
    real = plot.plot_runs_against_time
    monkeypatch.setattr(plot, "plot_runs_against_time",
                        lambda runs, out, start, **kw: drawn.update(kw) or real(runs, out, start, **kw))
    out = tmp_path / "cmp.png"
    code, _, _ = run(capsys, "compare-runs", f"a={tmp_path / 'a'}", "--offset", "a=190", "--until", "2",
                     "--out", out)
    assert code == 0 and drawn["offsets"] == {"a": 190.0}
    pictures.check_series_picture(out, [pictures.tab10(0)], (400, 600))
    for bad in ("a=-1", "a=x", "=3", "a"):
        code, _, err = run(capsys, "compare-runs", f"a={tmp_path / 'a'}", "--offset", bad, "--out", out)
        assert code != 0 and "LABEL=MINUTES" in err, bad
    code, _, err = run(capsys, "compare-runs", f"a={tmp_path / 'a'}", "--offset", "b=3", "--out", out)
    assert code != 0 and "offsets for runs not drawn: b" in err
