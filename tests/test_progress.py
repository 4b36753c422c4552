"""Progress bars of long work: shown on a terminal, quiet otherwise."""

import io as stdio
import sys

import pytest

from armata_jax.baselines import run
from armata_jax.train import loop


class Terminal(stdio.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize("tty", [False, True])
def test_classical_solvers_show_progress_on_a_terminal_only(make_batch, monkeypatch, tty):
    stream = Terminal() if tty else stdio.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    run.solve_instances(make_batch(2, 5, count=3, seed=0), "exact", 1.0, 1)
    text = stream.getvalue()
    assert ("/3" in text and "exact" in text) if tty else text == ""


@pytest.mark.parametrize("tty", [False, True])
def test_training_epochs_show_progress_on_a_terminal_only(tty):
    stream = Terminal() if tty else stdio.StringIO()
    progress = loop.Progress(10, stream)
    progress.begin(0, 2)
    for done in (5, 10):
        progress(done)
    progress.close()
    text = stream.getvalue()
    assert ("epoch 1/2" in text and "/10" in text) if tty else text == ""
    silent = loop.Progress(10, None)  # a process other than the first
    silent.begin(0, 2)
    silent(10)
    assert silent.bar is None


@pytest.mark.parametrize("tty", [False, True])
def test_evaluate_shows_progress_on_a_terminal_only(make_batch, tmp_path, monkeypatch, tty):
    from armata_jax import evaluation, io

    maps = tmp_path / "maps.npz"
    io.save_instances(maps, make_batch(2, 5, count=2, seed=1))
    stream = Terminal() if tty else stdio.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    evaluation.evaluate([], ["heuristic:nearest", "exact"], tmp_path / "out", instances=[maps],
                        log=lambda line: None)
    text = stream.getvalue()
    assert ("evaluate" in text and "/2" in text) if tty else text == ""
