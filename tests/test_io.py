"""File formats and validation of armata_jax.io (instances built by hand)."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armata_jax import io, problem
from armata_jax.io import InvalidInputError, formats
from armata_jax.problem import Solution

M, N, B = 3, 5, 2


def arrays(batch=B, dtype=np.float64):
    """A valid batch: five squares in a row, three agents away from them."""
    centers = np.array([[0.1 + 0.2 * i, 0.5] for i in range(N)])
    half_sizes = np.array([0.05, 0.04, 0.03, 0.02, 0.05])
    agents = np.array([[0.1, 0.1], [0.5, 0.9], [0.9, 0.2]])
    shift = np.arange(batch)[:, None, None] * 0.01  # instances differ
    return dict(
        agents=(agents[None] + shift).astype(dtype),
        centers=(centers[None] + shift).astype(dtype),
        half_sizes=np.broadcast_to(half_sizes, (batch, N)).astype(dtype).copy(),
        swath=np.asarray(0.01, dtype),
        return_to_start=np.asarray(True),
    )


def batch_instance(**kw):
    a = arrays(**kw)
    return problem.make_instance(a["agents"], a["centers"], a["half_sizes"], a["swath"], a["return_to_start"])


def one_instance():
    return jax.tree_util.tree_map(lambda x: x[1], batch_instance())


def decisions(batch=B, n=N, m=M):
    t = np.arange(n)
    area = np.stack([np.roll(t, b) for b in range(batch)]).astype(np.int32)
    return dict(
        agent=np.broadcast_to(t % m, (batch, n)).astype(np.int32).copy(),
        area=area,
        corner=(area * 3 + 1) % 4,
        pattern=area % 2,
    )


def solution(batch=B, n=N, m=M, **overrides):
    d = decisions(batch, n, m)
    d.update(overrides)
    return Solution(**d)


def as_np(x):
    return np.asarray(x)


def assert_instances_equal(a, b):
    for field in ("agents", "centers", "half_sizes", "swath", "return_to_start", "area_mask", "agent_mask"):
        x, y = as_np(getattr(a, field)), as_np(getattr(b, field))
        assert x.dtype == y.dtype and x.shape == y.shape, field
        np.testing.assert_array_equal(x, y, err_msg=field)


def assert_solutions_equal(a, b):
    for field in ("agent", "area", "corner", "pattern"):
        np.testing.assert_array_equal(as_np(getattr(a, field)), as_np(getattr(b, field)), err_msg=field)


# ---------------------------------------------------------------- round trips


def test_instance_json_round_trip(tmp_path):
    inst = one_instance().replace(swath=jnp.float32(0.013), return_to_start=jnp.asarray(False))
    path = tmp_path / "one.json"
    io.save_instance(path, inst)
    loaded = io.load_instance(path)
    assert_instances_equal(inst, loaded)
    assert loaded.agents.dtype == jnp.float32
    data = json.loads(path.read_text())
    assert set(data) == {"agents", "centers", "half_sizes", "swath", "return_to_start"}
    assert data["return_to_start"] is False
    io.save_instance(path, loaded)  # overwriting is fine
    assert_instances_equal(inst, io.load_instance(path))


def test_instance_json_defaults_and_integer_coordinates(tmp_path):
    path = tmp_path / "hand.json"
    path.write_text(json.dumps({"agents": [[0, 0], [1, 1]], "centers": [[0.5, 0.5]], "half_sizes": [0.25]}))
    inst = io.load_instance(path)
    assert float(inst.swath) == pytest.approx(0.01) and bool(inst.return_to_start)
    np.testing.assert_array_equal(inst.agents, [[0, 0], [1, 1]])
    assert inst.agents.shape == (2, 2) and inst.half_sizes.shape == (1,)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_instances_npz_round_trip(tmp_path, dtype):
    a = arrays(dtype=dtype)
    src = tmp_path / "src.npz"
    np.savez(src, **a)
    loaded = io.load_instances(src)
    for key in ("agents", "centers", "half_sizes"):
        assert getattr(loaded, key).dtype == jnp.float32
        np.testing.assert_array_equal(as_np(getattr(loaded, key)), a[key].astype(np.float32))
    assert loaded.swath.shape == (B,) and loaded.return_to_start.shape == (B,)
    out = tmp_path / "out.npz"
    io.save_instances(out, loaded)
    again = io.load_instances(out)
    assert_instances_equal(loaded, again)
    with np.load(out) as f:
        assert sorted(f.files) == ["agents", "centers", "half_sizes", "return_to_start", "swath"]
        assert f["swath"].shape == () and f["return_to_start"].dtype == bool


def test_instances_npz_accepts_integer_return_to_start_and_extra_keys(tmp_path):
    a = arrays()
    a["return_to_start"] = np.asarray(0)
    a["seed"] = np.asarray(7)
    np.savez(tmp_path / "x.npz", **a)
    assert not bool(io.load_instances(tmp_path / "x.npz").return_to_start[0])


@pytest.mark.parametrize("with_seconds", [False, True])
def test_solutions_npz_round_trip(tmp_path, with_seconds):
    sol = solution()
    cost = np.array([1.25, 2.5], np.float32)
    seconds = np.array([0.1, 0.2]) if with_seconds else None
    path = tmp_path / "sol.npz"
    io.save_solutions(path, sol, cost, seconds, instances=batch_instance())
    assert os.listdir(tmp_path) == ["sol.npz"]  # no ".npz.npz", no temp file
    loaded, loaded_cost, loaded_seconds = io.load_solutions(path, instances=batch_instance())
    assert_solutions_equal(sol, loaded)
    assert loaded.area.dtype == jnp.int32
    np.testing.assert_array_equal(loaded_cost, cost)
    if with_seconds:
        np.testing.assert_array_equal(loaded_seconds, seconds)
    else:
        assert loaded_seconds is None
    # Loading without instances runs the instance-free checks only.
    assert_solutions_equal(sol, io.load_solutions(path)[0])


def test_solutions_npz_without_cost_loads_with_cost_none(tmp_path):
    np.savez(tmp_path / "s.npz", **decisions())
    sol, cost, seconds = io.load_solutions(tmp_path / "s.npz", instances=batch_instance())
    assert cost is None and seconds is None
    assert_solutions_equal(sol, solution())


@pytest.mark.parametrize("m,n", [(3, 5), (3, 6), (4, 10), (1, 4), (5, 3)])
def test_solution_json_routes_round_trip(tmp_path, m, n):
    rng = np.random.default_rng(n * 10 + m)
    t = np.arange(n)
    sol = Solution(
        agent=jnp.asarray(t % m, jnp.int32),
        area=jnp.asarray(rng.permutation(n), jnp.int32),
        corner=jnp.asarray(rng.integers(0, 4, n), jnp.int32),
        pattern=jnp.asarray(rng.integers(0, 2, n), jnp.int32),
    )
    path = tmp_path / "sol.json"
    io.save_solution_json(path, sol, 3.5, np.float32(1.5), num_agents=m)
    data = json.loads(path.read_text())
    assert data["cost"] == 3.5 and data["makespan"] == 1.5
    routes = data["routes"]
    assert [len(r) for r in routes] == problem.areas_per_agent(n, m)
    for s in range(n):  # decision t is the (t // m)-th entry of agent t mod m's route
        assert routes[s % m][s // m] == [int(sol.area[s]), int(sol.corner[s]), int(sol.pattern[s])]
    assert_solutions_equal(sol, io.load_solution_json(path, m))
    assert io.solution_to_routes(sol, m) == routes
    assert_solutions_equal(sol, io.routes_to_solution(routes))


def test_solution_json_infers_num_agents():
    sol = solution(batch=1)
    one = jax.tree_util.tree_map(lambda x: x[0], sol)
    assert len(io.solution_to_routes(one, M)) == M


def test_solution_json_hand_written(tmp_path):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"routes": [[[2, 0, 1], [0, 3, 0]], [[1, 1, 1]]]}))
    sol = io.load_solution_json(path, 2)
    np.testing.assert_array_equal(sol.agent, [0, 1, 0])
    np.testing.assert_array_equal(sol.area, [2, 1, 0])
    np.testing.assert_array_equal(sol.corner, [0, 1, 3])
    np.testing.assert_array_equal(sol.pattern, [1, 1, 0])


# ------------------------------------------------------ invalid instances


def bad(**changes):
    """Valid arrays with some entries changed: changes maps key -> fn(array) -> array."""
    a = arrays()
    for key, fn in changes.items():
        a[key] = fn(a[key].copy()) if callable(fn) else fn
    return a


def setitem(index, value):
    def fn(x):
        x[index] = value
        return x

    return fn


BAD_INSTANCES = [
    ("nan agent", bad(agents=setitem((1, 2, 0), np.nan)), r"instance 1: agents: agent 2 is not finite"),
    ("inf centre", bad(centers=setitem((0, 3, 1), np.inf)), r"instance 0: centers: area 3 is not finite"),
    ("nan size", bad(half_sizes=setitem((1, 4), np.nan)), r"instance 1: half_sizes: area 4 is not finite"),
    ("nan swath", bad(swath=np.asarray(np.nan)), r"swath is not finite"),
    ("int agents", bad(agents=lambda x: (x * 10).astype(np.int64)), r"agents must be float32 or float64, got dtype int64"),
    ("complex centres", bad(centers=lambda x: x.astype(np.complex128)), r"centers must be float32 or float64, got dtype complex128"),
    ("float16 sizes", bad(half_sizes=lambda x: x.astype(np.float16)), r"half_sizes must be float32 or float64"),
    ("int swath", bad(swath=np.asarray(1)), r"swath must be float32 or float64"),
    ("vector swath", bad(swath=np.full(B, 0.01)), r"swath must be a scalar"),
    ("float return", bad(return_to_start=np.asarray(0.5)), r"return_to_start must be a bool"),
    ("int 2 return", bad(return_to_start=np.asarray(2)), r"return_to_start must be a bool"),
    ("B mismatch", bad(agents=lambda x: x[:1]), r"batch sizes differ: agents has B=1, centers has B=2"),
    ("n mismatch", bad(half_sizes=lambda x: x[:, :4]), r"centers has n=5 areas but half_sizes has n=4"),
    ("agents last dim", bad(agents=lambda x: np.concatenate([x, x[..., :1]], -1)), r"agents must have shape \(B, m, 2\), got \(2, 3, 3\)"),
    ("centres ndim", bad(centers=lambda x: x[..., 0]), r"centers must have shape \(B, n, 2\), got \(2, 5\)"),
    ("sizes ndim", bad(half_sizes=lambda x: x[..., None]), r"half_sizes must have shape .*\(B, n\).*got \(2, 5, 1\)"),
    ("no agents", bad(agents=lambda x: x[:, :0]), r"at least one agent \(m >= 1\)"),
    ("no areas", bad(centers=lambda x: x[:, :0], half_sizes=lambda x: x[:, :0]), r"at least one area \(n >= 1\)"),
    ("empty batch", {k: (v[:0] if v.ndim else v) for k, v in arrays().items()}, r"the batch is empty"),
    ("zero size", bad(half_sizes=setitem((1, 2), 0.0)), r"instance 1: area 2 has non-positive half size 0.0"),
    ("negative size", bad(half_sizes=setitem((0, 1), -0.01)), r"instance 0: area 1 has non-positive half size"),
    ("zero swath", bad(swath=np.asarray(0.0)), r"swath must be positive, got 0.0"),
    ("negative swath", bad(swath=np.asarray(-0.01)), r"swath must be positive"),
    ("area off the right", bad(centers=setitem((1, 4), [0.97, 0.5])), r"instance 1: area 4 .*is not inside the unit square"),
    ("area off the bottom", bad(centers=setitem((0, 0), [0.1, 0.01])), r"instance 0: area 0 .*is not inside the unit square"),
    ("agent outside", bad(agents=setitem((1, 1), [0.5, 1.2])), r"instance 1: agent 1 at \[0.5, 1.2\] is outside the unit square"),
    ("agent negative", bad(agents=setitem((0, 2), [-0.1, 0.5])), r"instance 0: agent 2 .*outside the unit square"),
    ("overlap", bad(centers=setitem((1, 3), [0.55, 0.5])), r"instance 1: area 2 .*overlaps area 3"),
    ("overlap corner", bad(centers=setitem((0, 0), [0.26, 0.56])), r"instance 0: area 0 .*overlaps area 1"),
    ("home outside", bad(homes=np.full((B, M, 2), 0.5) + [[[0, 0], [0, 0], [1.1, 0]]]),
     r"instance 0: home of agent 2 at \[1.6, 0.5\] is outside the unit square"),
    ("nan home", bad(homes=np.full((B, M, 2), np.nan)), r"instance 0: homes: agent 0 is not finite"),
    ("homes shape", bad(homes=np.full((B, M + 1, 2), 0.5)), r"homes must have the shape of agents \(2, 3, 2\), got \(2, 4, 2\)"),
    ("int homes", bad(homes=np.ones((B, M, 2), np.int64)), r"homes must be float32 or float64"),
]


@pytest.mark.parametrize("arrs,match", [b[1:] for b in BAD_INSTANCES], ids=[b[0] for b in BAD_INSTANCES])
def test_invalid_instances_refused(tmp_path, arrs, match):
    with pytest.raises(InvalidInputError, match=match):
        io.validate_instances(**arrs)
    path = tmp_path / "bad.npz"
    np.savez(path, **arrs)
    with pytest.raises(InvalidInputError, match=match) as info:
        io.load_instances(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, ValueError)


def test_agents_and_homes_on_or_inside_areas_accepted(tmp_path):
    # PROBLEM.md: in a user's map an agent may stand anywhere in the square, as
    # it does after finishing an area; only the generator keeps them outside.
    a = {k: v[0] for k, v in arrays().items() if v.ndim}
    a["agents"][0] = [0.5 + 0.0625, 0.5]
    a["centers"][2] = [0.5, 0.5]
    a["half_sizes"][2] = 0.0625  # agent 0 exactly on the right edge of area 2
    a["agents"][1] = a["centers"][0]  # agent 1 at the centre of area 0
    homes = a["agents"][::-1].copy()
    io.validate_instances(a["agents"], a["centers"], a["half_sizes"], 0.01, True, homes)
    inst = problem.make_instance(a["agents"], a["centers"], a["half_sizes"], homes=homes)
    io.save_instance(tmp_path / "m.json", inst)
    assert "homes" in json.loads((tmp_path / "m.json").read_text())
    back = io.load_instance(tmp_path / "m.json")
    np.testing.assert_array_equal(back.agents, np.float32(a["agents"]))
    np.testing.assert_array_equal(back.homes, np.float32(homes))
    io.save_instances(tmp_path / "m.npz", jax.tree_util.tree_map(lambda x: x[None], inst))
    np.testing.assert_array_equal(io.load_instances(tmp_path / "m.npz").homes[0], np.float32(homes))


def test_homes_absent_means_the_starts_and_stay_absent(tmp_path):
    inst = one_instance()
    np.testing.assert_array_equal(inst.homes, inst.agents)
    io.save_instance(tmp_path / "m.json", inst)
    assert "homes" not in json.loads((tmp_path / "m.json").read_text())
    np.testing.assert_array_equal(io.load_instance(tmp_path / "m.json").homes, inst.agents)
    io.save_instances(tmp_path / "m.npz", batch_instance())
    with np.load(tmp_path / "m.npz") as f:
        assert "homes" not in f.files
    loaded = io.load_instances(tmp_path / "m.npz")
    np.testing.assert_array_equal(loaded.homes, loaded.agents)


def test_bad_homes_in_json_refused(tmp_path):
    data = {k: np.asarray(v).tolist() for k, v in arrays(batch=1).items() if np.ndim(v)}
    data = {k: v[0] for k, v in data.items()}
    for homes, match in (([[0.5, 0.5]], r"homes must have the shape of agents \(3, 2\), got \(1, 2\)"),
                         ("home", r"homes must be a list of \[x, y\] pairs"),
                         ([[0.5, 0.5], [0.5, 0.5], [0.5, 1.5]], r"home of agent 2 at \[0.5, 1.5\] is outside")):
        (tmp_path / "m.json").write_text(json.dumps({**data, "homes": homes}))
        with pytest.raises(InvalidInputError, match=match):
            io.load_instance(tmp_path / "m.json")


def test_touching_areas_allowed_and_single_instance_messages():
    # Binary fractions, so touching is exact: 0|1 share an edge, 2 and 3 touch 0
    # and each other on edges, 4 touches 1 on an edge and 0 and 3 at corners.
    centers = np.array([[0.25, 0.5], [0.75, 0.5], [0.25, 0.125], [0.4375, 0.0625], [0.5625, 0.1875]])
    half_sizes = np.array([0.25, 0.25, 0.125, 0.0625, 0.0625])
    agents = np.array([[0.9, 0.1]])
    io.validate_instances(agents, centers, half_sizes, 0.01, True)
    # Squares flush against the border of the map are inside.
    io.validate_instances(np.array([[0.5, 0.5]]), np.array([[0.03, 0.97]]), np.array([0.03]), 0.01, False)
    # One instance: no "instance b:" prefix.
    centers[1] = [0.74, 0.5]
    with pytest.raises(InvalidInputError, match=r"^area 0 .*overlaps area 1"):
        io.validate_instances(agents, centers, half_sizes, 0.01, True)


def test_missing_keys_and_bad_files(tmp_path):
    a = arrays()
    del a["swath"], a["centers"]
    np.savez(tmp_path / "m.npz", **a)
    with pytest.raises(InvalidInputError, match=r"missing key\(s\) centers, swath"):
        io.load_instances(tmp_path / "m.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip at all")
    with pytest.raises(InvalidInputError, match=r"junk.npz: not a valid .npz file"):
        io.load_instances(tmp_path / "junk.npz")
    np.save(tmp_path / "single.npy", np.zeros(3))
    with pytest.raises(InvalidInputError, match=r"not an .npz archive"):
        io.load_instances(tmp_path / "single.npy")
    np.savez(tmp_path / "obj.npz", agents=np.array([None, 1], dtype=object))
    with pytest.raises(InvalidInputError, match=r"not a valid .npz file"):
        io.load_instances(tmp_path / "obj.npz")
    with pytest.raises(FileNotFoundError):
        io.load_instances(tmp_path / "absent.npz")
    np.savez(tmp_path / "one.npz", **{k: (v[0] if v.ndim else v) for k, v in arrays().items()})
    with pytest.raises(InvalidInputError, match=r"half_sizes must have shape \(B, n\) in a batch file"):
        io.load_instances(tmp_path / "one.npz")


JSON_OK = {"agents": [[0.1, 0.1]], "centers": [[0.5, 0.5]], "half_sizes": [0.1], "swath": 0.01, "return_to_start": True}


@pytest.mark.parametrize(
    "change,match",
    [
        ({"agents": [[0.1]]}, r"agents\[0\] must be \[x, y\]"),
        ({"centers": [[0.5, "0.5"]]}, r"centers\[0\] must hold numbers"),
        ({"half_sizes": [True]}, r"half_sizes\[0\] must hold numbers"),
        ({"half_sizes": 0.1}, r"half_sizes must be a list"),
        ({"swath": "0.01"}, r"swath must be a number"),
        ({"return_to_start": 1}, r"return_to_start must be true or false"),
        ({"retrun_to_start": True}, r"unknown key\(s\) retrun_to_start"),
        ({"centers": None}, r"centers must be a list"),
        ({"homes": [[0.5, -0.5]]}, r"home of agent 0 at \[0.5, -0.5\] is outside the unit square"),
        ({"half_sizes": [float("nan")]}, r"half_sizes: area 0 is not finite"),
        ({"agents": [], "centers": [[0.5, 0.5]]}, r"at least one agent"),
        ({"half_sizes": [0.1, 0.2]}, r"centers has n=1 areas but half_sizes has n=2"),
    ],
)
def test_invalid_instance_json_refused(tmp_path, change, match):
    data = dict(JSON_OK, **change)
    path = tmp_path / "i.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InvalidInputError, match=match):
        io.load_instance(path)


def test_instance_json_syntax_and_missing(tmp_path):
    path = tmp_path / "i.json"
    path.write_text("{")
    with pytest.raises(InvalidInputError, match=r"invalid JSON"):
        io.load_instance(path)
    path.write_text(json.dumps([1, 2]))
    with pytest.raises(InvalidInputError, match=r"must hold a JSON object"):
        io.load_instance(path)
    path.write_text(json.dumps({"agents": [[0.1, 0.1]]}))
    with pytest.raises(InvalidInputError, match=r"missing key\(s\) centers, half_sizes"):
        io.load_instance(path)


# ------------------------------------------------------ invalid solutions


def dup_area():
    d = decisions()
    d["area"][1, 4] = d["area"][1, 0]  # instance 1: decision 4 repeats decision 0's area
    return d


def with_(key, index, value):
    d = decisions()
    d[key] = d[key].copy()
    d[key][index] = value
    return d


BAD_SOLUTIONS = [
    ("duplicate", dup_area(), r"instance 1: not a permutation .*decision 4 assigns area 4, already assigned at decision 0; area 3 is never assigned"),
    ("area range", with_("area", (0, 2), 5), r"instance 0: decision 2 assigns area 5, not in 0\.\.4"),
    ("negative area", with_("area", (1, 3), -1), r"instance 1: decision 3 assigns area -1"),
    ("round robin", with_("agent", (1, 4), 0), r"instance 1: decision 4 belongs to agent 0, breaking the round-robin order \(expected agent 1"),
    ("corner", with_("corner", (0, 3), 4), r"instance 0: decision 3 has corner 4, not in 0\.\.3"),
    ("negative corner", with_("corner", (1, 0), -1), r"instance 1: decision 0 has corner -1"),
    ("pattern", with_("pattern", (1, 1), 2), r"instance 1: decision 1 has pattern 2, not in 0\.\.1"),
    ("float area", dict(decisions(), area=decisions()["area"].astype(np.float64)), r"area must be an integer dtype, got dtype float64"),
    ("bool pattern", dict(decisions(), pattern=decisions()["pattern"].astype(bool)), r"pattern must be an integer dtype"),
    ("shapes differ", dict(decisions(), corner=decisions()["corner"][:, :4]), r"corner has shape \(2, 4\) but area has shape \(2, 5\)"),
    ("batch size", decisions(batch=3), r"the solutions are for B=3 instances, but there are B=2"),
    ("n", {k: v[:, :4] for k, v in decisions(n=4).items()}, r"the solutions have n=4 decisions, but the instances have n=5"),
]


@pytest.mark.parametrize("d,match", [b[1:] for b in BAD_SOLUTIONS], ids=[b[0] for b in BAD_SOLUTIONS])
def test_invalid_solutions_refused(tmp_path, d, match):
    with pytest.raises(InvalidInputError, match=match):
        io.validate_solutions(batch_instance(), Solution(**d))
    path = tmp_path / "bad.npz"
    np.savez(path, cost=np.ones(len(d["area"])), **d)
    with pytest.raises(InvalidInputError, match=match):
        io.load_solutions(path, instances=batch_instance())
    with pytest.raises(InvalidInputError, match=match):
        io.save_solutions(tmp_path / "out.npz", Solution(**d), np.ones(len(d["area"])), instances=batch_instance())
    assert not (tmp_path / "out.npz").exists()


def test_solution_checks_without_instances():
    with pytest.raises(InvalidInputError, match=r"instance 1: not a permutation"):
        io.validate_solutions(None, Solution(**dup_area()))
    # The agent column must be round robin for *some* m.
    with pytest.raises(InvalidInputError, match=r"instance 1: decision 4 belongs to agent 0"):
        io.validate_solutions(None, Solution(**with_("agent", (1, 4), 0)))
    io.validate_solutions(None, solution())
    io.validate_solutions(batch_instance(), solution())


def test_single_solution_against_single_instance():
    one = jax.tree_util.tree_map(lambda x: jnp.asarray(x[0]), solution())
    io.validate_solutions(one_instance(), one)
    bad = one.replace(area=one.area.at[2].set(one.area[0]))
    with pytest.raises(InvalidInputError, match=r"^not a permutation .*decision 2 assigns area 0, already assigned at decision 0"):
        io.validate_solutions(one_instance(), bad)


@pytest.mark.parametrize(
    "cost,seconds,match",
    [
        (np.array([1.0, np.nan]), None, r"instance 1: cost is not finite"),
        (np.array([1.0]), None, r"cost must have shape \(B,\) = \(2,\), got \(1,\)"),
        (np.array([1, 2]), None, r"cost must be float32 or float64"),
        (np.array([1.0, 2.0]), np.array([0.1, -1.0]), r"instance 1: seconds is negative"),
        (np.array([1.0, 2.0]), np.array([np.inf, 1.0]), r"instance 0: seconds is not finite"),
    ],
)
def test_bad_cost_and_seconds(tmp_path, cost, seconds, match):
    with pytest.raises(InvalidInputError, match=match):
        io.save_solutions(tmp_path / "s.npz", solution(), cost, seconds)
    assert os.listdir(tmp_path) == []
    extra = {} if seconds is None else {"seconds": seconds}
    np.savez(tmp_path / "f.npz", cost=cost, **extra, **decisions())
    with pytest.raises(InvalidInputError, match=match):
        io.load_solutions(tmp_path / "f.npz")


def test_solutions_file_missing_keys(tmp_path):
    d = decisions()
    del d["pattern"]
    np.savez(tmp_path / "s.npz", **d)
    with pytest.raises(InvalidInputError, match=r"missing key\(s\) pattern in the solutions file"):
        io.load_solutions(tmp_path / "s.npz")


@pytest.mark.parametrize(
    "data,m,match",
    [
        ({"routes": [[[0, 0, 0]], [[0, 1, 1]]]}, 2, r"decision 1 assigns area 0, already assigned at decision 0; area 1 is never assigned"),
        ({"routes": [[[0, 0, 0], [1, 0, 0]], [[2, 0, 0], [3, 0, 0]], [[4, 0, 0]], []]}, 4, r"agent 1 has 2 areas, but with n=5 areas and m=4 agents the round-robin order gives it 1"),
        ({"routes": [[[0, 0, 0]], [[1, 0, 0]]]}, 3, r"there are 2 routes, but the instance has m=3 agents"),
        ({"routes": [[[0, 0.0, 0]]]}, 1, r"agent 0, route entry 0: must be \[area, corner, pattern\] integers"),
        ({"routes": [[[0, 0]]]}, 1, r"agent 0, route entry 0"),
        ({"routes": [[[0, 4, 0]]]}, 1, r"decision 0 has corner 4"),
        ({"routes": [[[0, 0, 0]]], "cost": "x"}, 1, r"cost must be a finite number"),
        ({"routes": [[[0, 0, 0]]], "extra": 1}, 1, r"unknown key\(s\) extra"),
        ({"cost": 1.0}, 1, r"missing key\(s\) routes"),
        ({"routes": [[]]}, 1, r"the routes hold no areas"),
    ],
)
def test_invalid_solution_json_refused(tmp_path, data, m, match):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InvalidInputError, match=match):
        io.load_solution_json(path, m)


def test_save_solution_json_refuses_bad_input(tmp_path):
    one = jax.tree_util.tree_map(lambda x: x[0], solution())
    with pytest.raises(InvalidInputError, match=r"cost is not finite"):
        io.save_solution_json(tmp_path / "s.json", one, float("nan"), 1.0)
    with pytest.raises(InvalidInputError, match=r"expected one instance's solution"):
        io.save_solution_json(tmp_path / "s.json", solution(), 1.0, 1.0)
    with pytest.raises(InvalidInputError, match=r"breaking the round-robin order"):
        io.save_solution_json(tmp_path / "s.json", one, 1.0, 1.0, num_agents=2)
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------ nothing half-written


def test_saving_invalid_data_writes_nothing(tmp_path):
    a = bad(agents=setitem((1, 0), [0.31, 1.52]))  # agent outside the map
    inst = problem.make_instance(a["agents"], a["centers"], a["half_sizes"])
    with pytest.raises(InvalidInputError, match=r"instance 1: agent 0"):
        io.save_instances(tmp_path / "x.npz", inst)
    with pytest.raises(InvalidInputError, match=r"^agent 0"):
        io.save_instance(tmp_path / "x.json", jax.tree_util.tree_map(lambda x: x[1], inst))
    with pytest.raises(InvalidInputError, match=r"instance 1: not a permutation"):
        io.save_solutions(tmp_path / "s.npz", Solution(**dup_area()), np.ones(2))
    with pytest.raises(InvalidInputError, match=r"use save_instance for one instance"):
        io.save_instances(tmp_path / "x.npz", one_instance())
    with pytest.raises(InvalidInputError, match=r"use save_instances for a batch"):
        io.save_instance(tmp_path / "x.json", batch_instance())
    padded = problem.pad_instance(batch_instance(), N + 2, M)
    with pytest.raises(InvalidInputError, match=r"padded instance"):
        io.save_instances(tmp_path / "x.npz", padded)
    mixed = batch_instance().replace(swath=jnp.array([0.01, 0.02], jnp.float32))
    with pytest.raises(InvalidInputError, match=r"instance 1: swath .* differs from instance 0"):
        io.save_instances(tmp_path / "x.npz", mixed)
    assert os.listdir(tmp_path) == []


class Crash(RuntimeError):
    pass


@pytest.mark.parametrize("where", ["savez", "fsync", "replace"])
def test_crash_mid_write_leaves_destination_untouched(tmp_path, monkeypatch, where):
    path = tmp_path / "sol.npz"
    io.save_solutions(path, solution(), np.array([1.0, 2.0]), makespan=np.array([1.0, 2.0]))
    before = path.read_bytes()

    if where == "savez":
        def savez(f, **kw):
            f.write(b"PK\x03\x04 half an archive")
            raise Crash("disk full")

        monkeypatch.setattr(formats.np, "savez", savez)
    elif where == "fsync":
        def fsync(fd):
            raise Crash("io error")

        monkeypatch.setattr(formats.os, "fsync", fsync)
    else:
        def replace(src, dst):
            raise Crash("rename failed")

        monkeypatch.setattr(formats.os, "replace", replace)

    with pytest.raises(Crash):
        io.save_solutions(path, solution(), np.array([3.0, 4.0]), makespan=np.array([3.0, 4.0]))
    with pytest.raises(Crash):
        io.save_instances(tmp_path / "new.npz", batch_instance())
    if where != "savez":
        with pytest.raises(Crash):
            io.save_instance(tmp_path / "new.json", one_instance())
        with pytest.raises(Crash):
            io.save_solution_json(tmp_path / "new.json", jax.tree_util.tree_map(lambda x: x[0], solution()), 1.0, 1.0)
    assert os.listdir(tmp_path) == ["sol.npz"]
    assert path.read_bytes() == before
    monkeypatch.undo()
    np.testing.assert_array_equal(io.load_solutions(path)[1], [1.0, 2.0])


def test_saved_file_permissions_follow_umask(tmp_path):
    io.save_instances(tmp_path / "x.npz", batch_instance())
    umask = os.umask(0)
    os.umask(umask)
    assert (os.stat(tmp_path / "x.npz").st_mode & 0o777) == (0o666 & ~umask)


# ------------------------------------------------------ generated instances


def test_generated_batch_round_trips_and_validates(tmp_path, make_batch):
    inst = make_batch(4, 12, count=16, seed=3)
    io.save_instances(tmp_path / "g.npz", inst)
    assert_instances_equal(make_batch(4, 12, count=16, seed=3), io.load_instances(tmp_path / "g.npz"))
