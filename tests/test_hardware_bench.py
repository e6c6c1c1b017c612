"""`run.py bench hardware` (apps/bench_hardware.py) refuses what it cannot do safely, with
one error line and before any namespace or process exists. Its multicast run itself is done
by hand (docs/hardware.md §Bench): tests use memq:// only."""
import os

import pytest

import run


def _one_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:"), err
    return err[0]


def test_bench_hardware_refuses_without_root(monkeypatch, capsys):
    monkeypatch.setattr(os, "geteuid", lambda: 1000)  # as an ordinary user
    assert run.main(["bench", "hardware", "--sim-robot", "--task", "reach", "--duration", "1"]) == 2
    assert "needs root" in _one_error(capsys)


@pytest.mark.parametrize("argv, words", [
    (["--task", "reach"], "--sim-robot"),
    (["--sim-robot", "--mode", "fly"], "--mode"),
    (["--sim-robot", "--duration", "0"], "--duration"),
])
def test_bench_hardware_bad_input_is_one_error_line(argv, words, capsys):
    assert run.main(["bench", "hardware", *argv]) == 2
    assert words in _one_error(capsys)
