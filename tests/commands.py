"""``armata`` run in-process for tests: its exit code and what it printed."""

from armata_jax import cli


def run(capsys, *argv) -> tuple[int, str, str]:
    """``(exit code, stdout, stderr)`` of ``armata *argv`` (arguments as strings)."""
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err
