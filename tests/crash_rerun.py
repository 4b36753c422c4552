"""Pass a session whose only failures were xdist workers dying, once each.

A worker process can die inside jaxlib (an abort or a segmentation fault
while XLA:CPU compiles or serialises a program), not in a test's own code;
xdist then reports the test it was running as failed, with no traceback, and
under ``--dist loadfile`` runs the file's unfinished tests, that one
included, on a fresh worker. At the end of the session a crashed test that
did not pass there is run again in one fresh serial pytest process. If every
failure of the session was such a crash and each crashed test then passed,
the session passes, and its summary names each one. Any other failure, or a
test that crashes or fails again, leaves the session failed as before.
(`pytest-rerunfailures` cannot put a crashed test back under loadfile.)

Registered by ``tests/conftest.py``; ``ARMATA_CRASH_RERUN=0`` turns it off
(the serial re-run itself runs with it off).
"""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

_CRASHED = "crashed while running"
RERUN_KEY = "crashed its worker, then passed"


def _enabled() -> bool:
    return os.environ.get("ARMATA_CRASH_RERUN", "1") != "0"


def _is_crash(report: pytest.TestReport) -> bool:
    return report.failed and report.when == "???" and _CRASHED in str(report.longrepr)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if not _enabled() or reporter is None or exitstatus != pytest.ExitCode.TESTS_FAILED:
        return
    failed = reporter.stats.get("failed", [])
    crashed = [r for r in failed if _is_crash(r)]
    if not crashed or len(crashed) != len(failed) or reporter.stats.get("error"):
        return
    ids = sorted({r.nodeid for r in crashed})
    passed = {r.nodeid for r in reporter.stats.get("passed", []) if r.when == "call"}
    again = [nodeid for nodeid in ids if nodeid not in passed]
    if again:
        reporter.write_sep("=", f"re-running alone {len(again)} test(s) whose worker crashed")
        env = dict(os.environ, ARMATA_CRASH_RERUN="0")
        # -n 0, not -p no:xdist: the project's addopts pass xdist's options.
        rerun = subprocess.run(
            [sys.executable, "-m", "pytest", "-n", "0", "-p", "no:cacheprovider", "-q", *again],
            cwd=session.config.rootpath, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
        reporter.write(rerun.stdout)
        if rerun.returncode != 0:
            reporter.write_line(f"the re-run failed too (exit {rerun.returncode}): the session stays failed")
            return
    reporter.stats["failed"] = []
    reporter.stats.setdefault(RERUN_KEY, []).extend(crashed)
    reporter.write_sep("=", "tests whose worker crashed")
    for nodeid in ids:
        where = "alone" if nodeid in again else "on a fresh worker"
        reporter.write_line(f"{nodeid}: its worker crashed; it then passed {where}")
    session.exitstatus = pytest.ExitCode.OK
