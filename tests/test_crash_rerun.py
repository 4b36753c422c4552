"""tests/crash_rerun.py: a test whose xdist worker dies is re-run alone, and
only a session whose every failure was such a crash, passing alone, passes."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Crashes its worker the first time (the marker file does not exist yet), then passes.
CRASH_ONCE = """
import os
from pathlib import Path

def test_crashes_once(tmp_path_factory):
    marker = Path(__file__).with_name("crashed")
    if not marker.exists():
        marker.touch()
        os.abort()

def test_fine():
    assert True
"""
CRASH_ALWAYS = "import os\n\ndef test_crashes():\n    os.abort()\n"
FAILS = "def test_fails():\n    assert 1 == 2\n"


def _session(tmp_path, files, dist="loadfile"):
    (tmp_path / "pytest.ini").write_text(f"[pytest]\naddopts = -n 2 --dist {dist} -p no:cacheprovider\n")
    (tmp_path / "conftest.py").write_text("from tests.crash_rerun import pytest_sessionfinish  # noqa: F401\n")
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    env = dict(os.environ, PYTHONPATH=str(ROOT), ARMATA_CRASH_RERUN="1", PYTHONFAULTHANDLER="")
    run = subprocess.run([sys.executable, "-m", "pytest"], cwd=tmp_path, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=300)
    return run.returncode, run.stdout


# loadfile runs the crashed test again on the fresh worker; load does not, so
# the session's end runs it alone.
@pytest.mark.parametrize("dist,where,passed", [("loadfile", "on a fresh worker", 2), ("load", "alone", 1)])
def test_a_crash_that_then_passes_passes_the_session(tmp_path, dist, where, passed):
    code, out = _session(tmp_path, {"test_once.py": CRASH_ONCE}, dist)
    assert code == 0, out
    assert f"test_once.py::test_crashes_once: its worker crashed; it then passed {where}" in out
    assert f"{passed} passed, 1 crashed its worker, then passed" in out
    assert "FAILED" not in out


@pytest.mark.parametrize("files", [
    {"test_always.py": CRASH_ALWAYS},
    {"test_once.py": CRASH_ONCE, "test_fails.py": FAILS},
], ids=["crashes-again", "another-failure"])
def test_a_crash_with_any_other_failure_fails_the_session(tmp_path, files):
    code, out = _session(tmp_path, files)
    assert code == 1, out
    assert "FAILED" in out and "passed alone" not in out
