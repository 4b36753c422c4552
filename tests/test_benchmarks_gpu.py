"""The prepared accelerator check, ``benchmarks/gpu_check.sh``, in its tiny
CPU mode: every part runs and prints what it should, so that the check works
the first time a GPU is lent."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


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
