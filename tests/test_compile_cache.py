"""The persistent compilation cache: where it lives, and that a warmed bucket is not compiled again."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

import armata_jax as aj
from armata_jax import compile_cache, io


@pytest.mark.parametrize("env, expected", [
    ({"JAX_COMPILATION_CACHE_DIR": "/mine"}, "/mine"),
    ({"JAX_COMPILATION_CACHE_DIR": "", "ARMATA_CACHE_DIR": "/ours"}, None),
    ({"ARMATA_CACHE_DIR": "/ours"}, "/ours"),
    ({"ARMATA_CACHE_DIR": "off"}, None),
    ({"ARMATA_CACHE_DIR": ""}, None),
    ({"XDG_CACHE_HOME": "/xdg"}, "/xdg/armata-jax/xla"),
])
def test_the_cache_folder_follows_the_environment(monkeypatch, env, expected):
    for name in ("JAX_COMPILATION_CACHE_DIR", "ARMATA_CACHE_DIR", "XDG_CACHE_HOME"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    assert compile_cache.resolve() == expected


def _programs(folder: Path) -> set[str]:
    """The cached model programs (jax names an entry after its function)."""
    return {p.name for p in folder.iterdir() if p.name.startswith("jit_solver")}


@pytest.mark.slow
def test_armata_warm_fills_the_cache_for_the_whole_bucket(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env["ARMATA_CACHE_DIR"] = str(tmp_path / "cache")
    run = lambda *args: subprocess.run([sys.executable, "-m", "armata_jax", *args], env=env,  # noqa: E731
                                       capture_output=True, text=True, timeout=600)
    warmed = run("warm", "--sizes", "5x40")
    assert warmed.returncode == 0, warmed.stderr
    assert "bucket 8x40" in warmed.stdout and str(tmp_path / "cache") in warmed.stdout
    before = _programs(tmp_path / "cache")
    assert before
    one = jax.tree_util.tree_map(lambda x: x[0], aj.generate(num_agents=6, num_areas=37, seed=5))
    io.save_instance(tmp_path / "one.json", one)
    solved = run("solve", str(tmp_path / "one.json"), "--out", str(tmp_path / "plan.json"))
    assert solved.returncode == 0, solved.stderr
    assert _programs(tmp_path / "cache") == before  # the (6, 37) map's program came from the cache
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert plan["cost"] == pytest.approx(float(aj.solve(one).cost), rel=1e-6)
    off = dict(env, ARMATA_CACHE_DIR="off")
    bad = subprocess.run([sys.executable, "-m", "armata_jax", "warm", "--sizes", "5by40"], env=off,
                         capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "MxN" in bad.stderr and "Traceback" not in bad.stderr
