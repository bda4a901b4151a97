"""``python -m analysis`` and ``python -m experiments``, run in process as ``-m`` runs them
(``runpy``): their usage, and a bad command refused with exit code 2."""

from __future__ import annotations

import runpy

import pytest


def _run_module(name: str, args: list[str], monkeypatch) -> int:
    """``python -m name *args`` in this process; its exit code."""
    monkeypatch.setattr("sys.argv", [name, *args])
    with pytest.raises(SystemExit) as end:
        runpy.run_module(name, run_name="__main__", alter_sys=True)
    return end.value.code


def test_python_m_experiments_prints_its_usage_and_refuses_an_unknown_command(monkeypatch, capsys):
    assert _run_module("experiments", ["--help"], monkeypatch) == 0
    assert capsys.readouterr().out.startswith("usage:\n  python -m experiments status <preset>")
    assert _run_module("experiments", ["statuss"], monkeypatch) == 2
    assert "error: unknown command 'statuss'" in capsys.readouterr().err


def test_python_m_analysis_prints_its_usage_and_refuses_a_bad_argument(monkeypatch, capsys):
    assert _run_module("analysis", ["--help"], monkeypatch) == 0
    assert capsys.readouterr().out.startswith("usage: python -m analysis")
    assert _run_module("analysis", ["--no-such-option"], monkeypatch) == 2
    assert "unrecognized arguments: --no-such-option" in capsys.readouterr().err
