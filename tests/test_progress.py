"""Progress: a live line on a terminal, plain lines elsewhere."""

from __future__ import annotations

import io

from lwh.progress import ProgressLine


class FakeTty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_plain_lines_when_not_a_terminal():
    out = io.StringIO()
    line = ProgressLine("run", total=1000, stream=out, log_every_s=0.0)
    line.update(500, "eval success 0.50")
    line.close()
    text = out.getvalue()
    assert "\r" not in text and text.count("\n") == 2
    assert "run: 500/1,000 steps" in text and "ETA" in text and "eval success 0.50" in text


def test_live_line_on_a_terminal():
    out = FakeTty()
    line = ProgressLine("run", total=1000, stream=out)
    line.update(10)
    line.close()
    assert out.getvalue().startswith("\r\x1b[2K") and out.getvalue().endswith("\n")


def test_eta_never_negative_and_rate_excludes_resumed_steps(monkeypatch):
    clock = {"t": 100.0}
    monkeypatch.setattr("lwh.progress.time.perf_counter", lambda: clock["t"])
    line = ProgressLine("run", total=1000, stream=io.StringIO(), start=600)
    clock["t"] += 10.0
    # 200 steps in 10 s since the resume: 20/s, 200 left -> 10 s.
    assert "800/1,000 steps, 20/s, ETA 10s" in line.format(800)
    # Overshooting the total (the last iteration's steps) gives ETA 0s, not -0s.
    assert line.format(1040).endswith("ETA 0s")


def test_a_population_line_shows_the_rate_per_run_and_in_all(monkeypatch):
    clock = {"t": 0.0}
    monkeypatch.setattr("lwh.progress.time.perf_counter", lambda: clock["t"])
    line = ProgressLine("pop", total=1000, stream=io.StringIO(), runs=3)
    clock["t"] += 10.0
    assert "500/1,000 steps, 50/s per run, 150/s in all, ETA 10s" in line.format(500)
