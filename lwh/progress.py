"""Progress reporting: a live line on a terminal, plain periodic lines otherwise."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressLine:
    """Shows ``label: done/total unit, rate, ETA, extra`` on ``stream`` (stderr).

    On a terminal the line is redrawn in place at most 10 times a second; elsewhere
    (logs, CI) a plain line is written at most every ``log_every_s`` seconds.
    """

    def __init__(
        self,
        label: str,
        total: float,
        unit: str = "steps",
        stream: TextIO | None = None,
        log_every_s: float = 10.0,
        start: float = 0.0,
        runs: int = 1,
    ):
        """``start``: units already done before this line began (a resumed run); the rate
        counts only what is done from here on. ``runs``: runs that each do ``done`` units
        (a population); the line then shows their rate in all as well."""
        self.label, self.total, self.unit, self.start = label, total, unit, start
        self.runs = runs
        self.stream = stream if stream is not None else sys.stderr
        self.live = bool(getattr(self.stream, "isatty", lambda: False)())
        self.log_every_s = log_every_s
        self.t0 = time.perf_counter()
        self._last = -1e9
        self._done = 0.0
        self._extra = ""

    def format(self, done: float, extra: str = "") -> str:
        """The text of the line for ``done`` units."""
        elapsed = time.perf_counter() - self.t0
        rate = (done - self.start) / elapsed if elapsed > 0 else 0.0
        left = max(self.total - done, 0.0)
        eta = left / rate if rate > 0 else (0.0 if left == 0 else float("inf"))
        eta_txt = f"{eta:,.0f}s" if eta != float("inf") else "?"
        shown = (
            f"{rate:,.0f}/s" if self.runs == 1 else f"{rate:,.0f}/s per run, {rate * self.runs:,.0f}/s in all"
        )
        text = f"{self.label}: {done:,.0f}/{self.total:,.0f} {self.unit}, {shown}, ETA {eta_txt}"
        return f"{text}, {extra}" if extra else text

    def update(self, done: float, extra: str = "") -> None:
        """Report progress; cheap to call often."""
        self._done, self._extra = done, extra
        now = time.perf_counter()
        every = 0.1 if self.live else self.log_every_s
        if now - self._last < every:
            return
        self._last = now
        self._write()

    def _write(self) -> None:
        text = self.format(self._done, self._extra)
        if self.live:
            self.stream.write("\r\x1b[2K" + text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        """Write the final state and end the line."""
        self._write()
        if self.live:
            self.stream.write("\n")
        self.stream.flush()
