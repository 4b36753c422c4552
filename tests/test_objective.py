"""The objective (PROBLEM.md's Objective): files, checks, the makespan with
``ready``, best-of-K ranked by the objective, ``aj.solve(objective=)`` and
``armata solve --objective``."""

import json

import jax
import numpy as np
import pytest

import armata_jax as aj
from armata_jax import cli, env, generator, inference, io, problem
from armata_jax.io import InvalidInputError
from tests import reference


@pytest.fixture(scope="module")
def maps():
    """Six (3, 12) maps with each agent ready at a different time."""
    inst = generator.generate_batch(jax.random.PRNGKey(11), 3, 12, 6)
    ready = np.asarray(jax.random.uniform(jax.random.PRNGKey(12), (6, 3), maxval=0.8), np.float32)
    return problem.with_objective(inst.replace(ready=ready), "makespan")


def one(batch, b=0):
    return jax.tree_util.tree_map(lambda x: x[b], batch)


def test_json_and_npz_keep_the_objective_and_ready(tmp_path, maps):
    io.save_instance(tmp_path / "m.json", one(maps))
    data = json.loads((tmp_path / "m.json").read_text())
    assert data["objective"] == "makespan" and np.allclose(data["ready"], np.asarray(maps.ready[0]))
    back = io.load_instance(tmp_path / "m.json")
    assert back.objective == "makespan" and np.array_equal(back.ready, maps.ready[0])
    io.save_instances(tmp_path / "m.npz", maps)
    batch = io.load_instances(tmp_path / "m.npz")
    assert batch.objective == "makespan" and np.array_equal(batch.ready, maps.ready)
    # The paper's maps keep their files: no objective, no ready.
    plain = problem.with_objective(maps.replace(ready=np.zeros_like(maps.ready)), "sum")
    io.save_instance(tmp_path / "p.json", one(plain))
    assert set(json.loads((tmp_path / "p.json").read_text())) == {
        "agents", "centers", "half_sizes", "swath", "return_to_start"}
    io.save_instances(tmp_path / "p.npz", plain)
    with np.load(tmp_path / "p.npz") as f:
        assert "objective" not in f.files and "ready" not in f.files
    assert io.load_instances(tmp_path / "p.npz").objective == "sum"


@pytest.mark.parametrize("change, match", [
    ({"objective": "min-max"}, "objective must be one of 'sum', 'makespan', got 'min-max'"),
    ({"objective": 3}, "objective must be one of"),
    ({"ready": [0.0, -0.1, 0.0]}, "ready of agent 1 must be a finite time >= 0, got -0.1"),
    ({"ready": [0.0, "x", 0.0]}, "ready\\[1\\] must hold numbers"),
    ({"ready": [0.0, 0.0]}, "ready must have one entry per agent"),
    ({"ready": 1.0}, "ready must be a list"),
])
def test_bad_objective_or_ready_is_refused(tmp_path, maps, change, match):
    data = io.instance_json(one(maps))
    data.update(change)
    with pytest.raises(InvalidInputError, match=match):
        io.instance_from_json(data)


def test_nan_ready_and_bad_npz_objective_are_refused(tmp_path, maps):
    arrays = dict(np.load(_saved(tmp_path, maps)))
    for change, match in (({"ready": np.full((6, 3), np.nan, np.float32)}, "ready of agent 0 must be a finite"),
                          ({"ready": np.full((6, 3), np.inf, np.float32)}, "ready: agent 0 is not finite"),
                          ({"objective": np.array(["makespan", "sum"])}, "objective must be a 0-d string"),
                          ({"objective": np.array("fastest")}, "got 'fastest'")):
        np.savez(tmp_path / "bad.npz", **{**arrays, **change})
        with pytest.raises(InvalidInputError, match=match):
            io.load_instances(tmp_path / "bad.npz")


def _saved(tmp_path, maps):
    io.save_instances(tmp_path / "ok.npz", maps)
    return tmp_path / "ok.npz"


def test_makespan_counts_ready_as_the_reference_does(maps):
    sol = aj.solve(maps, "heuristic:nearest")
    for b in range(6):
        inst, s = one(maps, b), jax.tree_util.tree_map(lambda x: x[b], sol.solution)
        assert sol.makespan[b] == pytest.approx(reference.instance_makespan(inst, s), rel=1e-5)
        assert sol.cost[b] == pytest.approx(reference.instance_costs(inst, s).sum(), rel=1e-5)
    # Without ready, the makespan is the longest tour.
    zero = maps.replace(ready=np.zeros_like(maps.ready))
    assert np.all(aj.score(zero, sol.solution)[1] < sol.makespan)


def test_best_of_k_is_ranked_by_the_objective(maps):
    """The same eight candidates: under makespan the pick is the one of least
    makespan (ties: least total), under sum the one of least total."""
    model = aj.load_model()  # one model for both, so the candidates are the same
    by_span = aj.solve(maps, "augment:8+raw", model=model)
    by_total = aj.solve(maps, "augment:8+raw", model=model, objective="sum")
    assert np.all(by_span.makespan <= by_total.makespan + 1e-6)
    assert np.all(by_total.cost <= by_span.cost + 1e-6)
    assert np.any(by_span.makespan < by_total.makespan - 1e-4)
    ranks = [reference.instance_rank(one(maps, b), jax.tree_util.tree_map(lambda x: x[b], by_span.solution))
             for b in range(6)]
    assert all(r[0] == pytest.approx(s, rel=1e-5) for r, s in zip(ranks, by_span.makespan))


def test_policy_cost_under_makespan():
    inst = problem.with_objective(generator.generate(jax.random.PRNGKey(3), 2, 6), "makespan")
    inst = inst.replace(ready=np.array([0.5, 0.0], np.float32))
    from armata_jax import policies, rollout

    final = rollout.rollout(inst, policies.nearest_policy, jax.random.PRNGKey(0))
    total, span = problem.evaluate(inst, env.solution(final))
    assert float(env.objective_cost(final)) == pytest.approx(float(span + env.MAKESPAN_TIE_WEIGHT * total), rel=1e-6)
    assert float(env.reward(final)) == pytest.approx(-float(env.objective_cost(final)))
    plain = rollout.rollout(problem.with_objective(inst, "sum"), policies.nearest_policy, jax.random.PRNGKey(0))
    assert float(env.objective_cost(plain)) == pytest.approx(float(total), rel=1e-6)


def test_solution_files_carry_the_makespan(tmp_path, maps):
    sol = aj.solve(maps, "heuristic:nearest")
    aj.write_solutions(tmp_path / "s.npz", sol, maps)
    np.testing.assert_allclose(io.stored_makespan(tmp_path / "s.npz"), sol.makespan, rtol=1e-6)
    arrays = {k: v for k, v in np.load(tmp_path / "s.npz").items() if k != "makespan"}
    np.savez(tmp_path / "old.npz", **arrays)
    io.load_solutions(tmp_path / "old.npz", instances=problem.with_objective(maps, "sum"))  # sum: optional
    with pytest.raises(InvalidInputError, match="no makespan"):
        io.load_solutions(tmp_path / "old.npz", instances=maps)
    with pytest.raises(InvalidInputError, match="makespans, or the instances"):
        io.save_solutions(tmp_path / "x.npz", sol.solution, sol.cost)


def test_armata_solve_objective_overrides_the_file(tmp_path, capsys, maps):
    path = tmp_path / "sum.json"
    io.save_instance(path, one(problem.with_objective(maps, "sum")))
    ckpt = inference.SHIPPED_MODEL
    assert cli.main(["solve", str(path), "--out", str(tmp_path / "p.json"), "--objective", "makespan",
                     "--method", "augment:8+raw", "--checkpoint", ckpt]) == 0
    out = capsys.readouterr().out
    assert "under makespan" in out and "mean makespan" in out
    plan = json.loads((tmp_path / "p.json").read_text())
    expect = aj.solve(one(maps), "augment:8+raw", model=aj.load_model(ckpt))
    assert plan["makespan"] == pytest.approx(float(aj.score(one(problem.with_objective(maps, "sum")),
                                                           io.routes_to_solution(plan["routes"]))[1]), rel=1e-6)
    assert plan["routes"] == io.solution_to_routes(expect.solution, 3)
    assert cli.main(["score", str(path), str(tmp_path / "p.json"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["objective"] == "sum"  # the file's: --objective is solve's
    assert cli.main(["solve", str(path), "--out", str(tmp_path / "q.json"), "--objective", "fastest"]) == 2
    assert "invalid choice: 'fastest'" in capsys.readouterr().err


def test_makespan_maps_default_to_the_shipped_model_of_the_objective(maps):
    """Without a model, a makespan map is planned by ``shipped_model("makespan")``;
    the plans are valid and honestly scored."""
    shipped = inference.load_model(objective="makespan")
    default = aj.solve(maps, "greedy")
    assert default.solution.area.tolist() == aj.solve(maps, "greedy", model=shipped).solution.area.tolist()
    for b in range(6):
        sol = jax.tree_util.tree_map(lambda x: x[b], default.solution)
        io.validate_solutions(one(maps, b), sol)
        assert default.makespan[b] == pytest.approx(reference.instance_makespan(one(maps, b), sol), rel=1e-5)
