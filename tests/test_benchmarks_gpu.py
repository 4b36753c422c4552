"""The prepared accelerator check, ``benchmarks/gpu_check.sh``, in its tiny
CPU mode: every part runs and prints what it should, its figures numbers
that are finite and positive, so that the check works the first time a GPU
is lent."""

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NUMBER = r"(-?[0-9.]+(?:e[+-]?[0-9]+)?|nan|inf)"


def _table(out: str, header: str) -> list[list[str]]:
    """The cells of the rows of the markdown table under ``header``."""
    lines = out.splitlines()
    start = lines.index(header) + 2  # the header, then its |---| line
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def _positive(value: float, what: str) -> None:
    assert math.isfinite(value) and value > 0, f"{what}: {value}"


def _check_figures(out: str) -> None:
    _positive(float(re.search(rf"float32 matmul: {NUMBER} GFLOP/s", out).group(1)), "matmul GFLOP/s")
    train = _table(out, "| setup | compile (s) | instances / s | solutions / s | GFLOP / instance | GFLOP/s "
                        "| % of matmul |")
    assert len(train) == 2
    for row in train:
        compile_s, instances, solutions, gflop, gflops, share = (float(c.rstrip("%")) for c in row[1:])
        for value, what in ((compile_s, "compile s"), (instances, "instances/s"), (solutions, "solutions/s")):
            _positive(value, f"{row[0]} {what}")
        assert solutions >= instances  # k solutions per instance
        # The tiny model's FLOPs round to 0.00 GFLOP at two decimals.
        assert all(math.isfinite(v) and v >= 0 for v in (gflop, gflops, share)), row
    epoch = re.search(rf"compile {NUMBER} s, run {NUMBER} s, {NUMBER} maps/s", out)
    compile_s, run_s, rate = (float(x) for x in epoch.groups())
    for value, what in ((compile_s, "epoch compile s"), (run_s, "epoch run s"), (rate, "epoch maps/s")):
        _positive(value, what)
    # 8 maps in the tiny epoch; run s printed to 0.01, maps/s to 0.1, hours to 0.01.
    assert 8 / (run_s + 0.005) - 0.05 <= rate <= 8 / max(run_s - 0.005, 1e-9) + 0.05
    hours = float(re.search(rf"at this rate: {NUMBER} h of training", out).group(1))
    schedule = 100 * 128_000 / 3600
    assert schedule / (rate + 0.05) - 0.005 <= hours <= schedule / max(rate - 0.05, 1e-9) + 0.005
    greedy = _table(out, "| model | batch | compile (s) | ms / map |")
    assert [r[:2] for r in greedy] == [["configs/gpu.yaml model", "1"], ["configs/gpu.yaml model", "4"]]
    for row in greedy:
        _positive(float(row[2]), "greedy compile s")
        _positive(float(row[3]), "greedy ms/map")
    seconds = [float(s) for s in re.findall(r"^## \w+(?: parts)?: ([0-9]+) s", out, re.M)]
    assert len(seconds) == 5 and all(s >= 0 for s in seconds)
    assert not re.search(r"\b(nan|inf)\b", out, re.I)


@pytest.mark.slow
def test_gpu_check_runs_tiny_on_cpu():
    env = dict(os.environ, PYTHON=sys.executable, JAX_PLATFORMS="cpu")
    done = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_check.sh"), "--tiny"], capture_output=True,
                          text=True, env=env, cwd=ROOT)
    out = done.stdout
    assert done.returncode == 0, out[-3000:] + done.stderr[-3000:]
    for line in ("backend cpu", "| paper model, agents encoder on, (3, 6) |",
                 "| paper model, agents encoder off, (3, 6) |", "configs/gpu.yaml (tiny), one epoch of 8 maps",
                 "peak device memory: not reported on cpu", "the paper's schedule (100 epochs x 128000 maps)",
                 "| configs/gpu.yaml model | 1 |", "| configs/gpu.yaml model | 4 |"):
        assert line in out, line
    assert "FAILED" not in out
    _check_figures(out)
