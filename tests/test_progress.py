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
