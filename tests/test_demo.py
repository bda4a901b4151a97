"""``python -m lwh.demo`` (``make demo``): it says its budget and expected duration first,
shows the ETA while it trains (in a pipe and on a terminal), and ends with where things are."""

from __future__ import annotations

import io

import pytest
from budget import budget

from lwh import demo

#: The demo at a tiny budget: 640 steps, 2 evaluation episodes of at most 40 steps.
ARGS = ["--steps", "640", *budget(episodes=2, trajectories=1, max_steps=40), "tracking=none"]


class FakeTty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_expected_duration_scales_the_measured_runs():
    assert demo.expected_minutes(3_000_000) == (3.0, 10.8)
    assert demo.expected_minutes(1_500_000) == (1.5, 5.4)
    assert demo.start_line(3_000_000) == (
        "demo: LwH + SenAvo-Pri for 3,000,000 env steps; expected 3.0 min (AMD EPYC family 25) "
        "to 10.8 min (AMD EPYC family 23); the progress line below gives the ETA"
    )
    with pytest.raises(ValueError, match="steps=0 must be >= 1"):
        demo.expected_minutes(0)


def test_bad_steps_are_refused_before_training(capsys):
    with pytest.raises(SystemExit):
        demo.main(["--steps", "-5"])
    assert "--steps=-5 must be >= 1" in capsys.readouterr().err


def test_the_demo_says_its_budget_first_and_shows_the_eta_in_a_pipe(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = demo.main([*ARGS, "--out", str(tmp_path / "out")])
    out, err = capsys.readouterr()
    assert code in (0, 1)  # 640 steps do not learn: 1 says so
    lines = out.splitlines()
    assert lines[0] == demo.start_line(640)
    assert lines[1].startswith(
        "demo: algo=lwh prior=senavo seed=0 tracking.experiment=demo train.total_steps=640"
    )
    # Not a terminal: plain progress lines, each with its ETA, none redrawn.
    progress = [ln for ln in err.splitlines() if ln.startswith("lwh/senavo seed 0: ")]
    assert progress and all(", ETA " in ln for ln in progress) and "\r" not in err
    assert progress[-1].startswith("lwh/senavo seed 0: 640/640 steps")
    assert "final success: " in out and "on 2 evaluation tasks" in out
    (run_dir,) = (tmp_path / "out").iterdir()
    assert f"run directory: {run_dir}" in out and (run_dir / "result.json").is_file()


def test_the_demo_redraws_its_eta_on_a_terminal(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    tty = FakeTty()
    monkeypatch.setattr("sys.stderr", tty)
    demo.main([*ARGS, "--out", str(tmp_path / "out")])
    text = tty.getvalue()
    assert "\r\x1b[2Klwh/senavo seed 0: " in text and ", ETA " in text
    # Redrawn in place (at least its first state and its last, which ends the line).
    assert text.count("\r\x1b[2K") >= 2 and "\r\x1b[2Klwh/senavo seed 0: 640/640 steps" in text
