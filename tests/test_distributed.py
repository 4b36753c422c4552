"""Data-parallel training as a user starts it: ``train.py`` in subprocesses on
XLA:CPU, over two host devices of one process or two processes joined on
127.0.0.1 (gloo collectives)."""

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest

from armata_jax import inference

ROOT = Path(__file__).resolve().parents[1]
SMOKE = str(ROOT / "configs" / "smoke.yaml")
# XLA:CPU compiles about four times faster without LLVM optimisation and
# fusion emitters (tests/test_train.py's FAST_COMPILE, here as flags), and
# every run of the same program after the first loads it from the cache.
FAST_FLAGS = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"
# Two epochs of two batches: every run below saves, validates and resumes at
# an epoch boundary at least once. No progress bar: a program with a host
# callback is not cached, and the runs after the first load theirs.
SHORT = ["--set", "train.epochs=2", "--set", "train.instances_per_epoch=64", "--set", "train.progress_updates=0"]

@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("xla_cache")


def _env(cache: Path, devices: int = 1) -> dict:
    flags = f"{os.environ.get('XLA_FLAGS', '')} {FAST_FLAGS}"
    if devices > 1:
        flags += f" --xla_force_host_platform_device_count={devices}"
    return dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(cache),
                JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")


def _start(args: list[str], log: Path, env: dict) -> subprocess.Popen:
    # Output to a file, not a pipe: a full pipe would stall the process.
    out = open(log, "w")
    process = subprocess.Popen([sys.executable, str(ROOT / "train.py"), "--config", SMOKE, *args],
                               stdout=out, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    process.log = log
    out.close()
    return process


def _wait(process: subprocess.Popen, timeout: float = 600) -> int:
    try:
        return process.wait(timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
        raise AssertionError(f"still running after {timeout} s:\n{process.log.read_text()[-3000:]}")


def _finish(*processes: subprocess.Popen) -> None:
    for process in processes:
        assert _wait(process) == 0, process.log.read_text()[-3000:]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _processes(run: Path, args: list[str], cache: Path, tag: str, count: int = 2, extra=()) -> list:
    """``count`` processes of one run, joined through a free port on 127.0.0.1."""
    port = _free_port()
    return [_start([*args, "--run-dir", str(run), "--coordinator", f"127.0.0.1:{port}",
                    "--num-processes", str(count), "--process-id", str(i), *extra],
                   run.parent / f"{tag}{i}.log", _env(cache)) for i in range(count)]


def _best(run: Path) -> list[np.ndarray]:
    variables, _ = inference.load_model(run / "best_model")
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(variables)]


def _records(run: Path) -> list[dict]:
    timing = ("samples_per_s", "wall_s")
    return [{k: v for k, v in json.loads(line).items() if k not in timing}
            for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def two_process_run(tmp_path_factory, cache):
    """An uninterrupted run of two processes, and one of one process with two
    host devices, of the same config, side by side."""
    root = tmp_path_factory.mktemp("two_processes")
    devices = _start([*SHORT, "--run-dir", str(root / "devices")], root / "devices.log", _env(cache, devices=2))
    _finish(*_processes(root / "processes", SHORT, cache, "processes"), devices)
    return root / "processes", root / "devices"


@pytest.mark.slow
def test_two_processes_match_two_host_devices(two_process_run):
    processes, devices = two_process_run
    for a, b in zip(_best(processes), _best(devices), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5)
    # Process 0 alone logs: one record per epoch.
    assert [r["epoch"] for r in _records(processes)] == [1, 2]
    for a, b in zip(_records(processes), _records(devices), strict=True):
        assert a.keys() == b.keys()
        np.testing.assert_allclose([a[k] for k in a], [b[k] for k in a], rtol=1e-5)


@pytest.mark.slow
def test_a_dead_peer_stops_the_run_and_a_resume_ends_as_the_uninterrupted_run(two_process_run, tmp_path, cache):
    run = tmp_path / "cut"
    # A shorter heartbeat than the default 100 s, long enough for a loaded CI
    # machine (5 s once ended a healthy process there).
    first, second = _processes(run, SHORT, cache, "cut", extra=["--heartbeat-timeout", "30"])
    try:
        deadline = time.monotonic() + 600
        while not (run / "checkpoints" / "1").is_dir():
            assert first.poll() is None and second.poll() is None, first.log.read_text()[-3000:]
            assert time.monotonic() < deadline, "no checkpoint after 600 s"
            time.sleep(0.2)
        second.send_signal(signal.SIGKILL)  # in epoch 2: process 1 dies
        killed = time.monotonic()
        code = _wait(first, timeout=120)
    finally:
        for p in (first, second):
            p.kill()
            p.wait()
    # Process 0 stopped by itself, with an error, within the heartbeat timeout
    # (its collective fails at once; the heartbeat catches a peer that hangs).
    assert code != 0 and time.monotonic() - killed < 30 + 30
    log = first.log.read_text()
    assert "train.py: error: a process of this run stopped" in log, log[-3000:]
    # Only whole checkpoints are listed (the resume below restores the last).
    manager = ocp.CheckpointManager(run.absolute() / "checkpoints")
    steps = manager.all_steps()
    manager.close()
    assert steps and steps[0] == 1 and set(steps) <= {1, 2}
    # Resumed on two processes: the uninterrupted run's end.
    _finish(*_processes(run, SHORT, cache, "resume", extra=["--resume"]))
    uninterrupted, _ = two_process_run
    for a, b in zip(_best(run), _best(uninterrupted), strict=True):
        np.testing.assert_array_equal(a, b)
    assert _records(run)[-1] == _records(uninterrupted)[-1]


@pytest.mark.slow
def test_two_host_devices_under_load_end_as_the_idle_run(two_process_run, tmp_path, cache):
    """The two-host-device run of the fixture, again beside two busy loops,
    ends with the idle run's model (the run once deadlocked there)."""
    loops = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        busy = _start([*SHORT, "--run-dir", str(tmp_path / "busy")], tmp_path / "busy.log", _env(cache, devices=2))
        _finish(busy)
    finally:
        for loop in loops:
            loop.kill()
            loop.wait()
    _, idle = two_process_run
    for a, b in zip(_best(tmp_path / "busy"), _best(idle), strict=True):
        np.testing.assert_array_equal(a, b)
    assert _records(tmp_path / "busy") == _records(idle)


@pytest.mark.parametrize("flags,match", [
    (["--process-id", "1"], "--process-id needs --coordinator and --num-processes"),
    (["--coordinator", "127.0.0.1:1", "--num-processes", "2", "--process-id", "2"], r"--process-id must be in 0\.\.1"),
    (["--coordinator", "127.0.0.1", "--num-processes", "2", "--process-id", "0"], "--coordinator must be HOST:PORT"),
    (["--coordinator", "a:1", "--num-processes", "0", "--process-id", "0"], "--num-processes must be at least 1"),
    (["--distributed", "--heartbeat-timeout", "0"], "--heartbeat-timeout must be at least 1"),
    (["--distributed", "--labels-only"],
     "--labels-only, --labels-pack, --labels-unpack and --labels-merge run on one process"),
    (["--distributed", "--labels-merge", "data/labels"], "--labels-merge run on one process"),
    (["--config", str(ROOT / "configs" / "supervised.yaml"), "--distributed"],
     "train.algorithm=supervised trains on one process"),
])
def test_bad_process_flags_are_refused_in_one_line(flags, match, capsys):
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import train

    assert train.main(["--config", SMOKE, *flags]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("train.py: error: ")
    assert re.search(match, err), err

