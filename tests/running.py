"""Start ``run.py`` in the background and wait until it trains (for signal and kill tests)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Every run started here, for ``stop_leftovers`` (a failed test must not leave one training).
STARTED: list[subprocess.Popen] = []


def _default_sigint() -> None:
    """In the child: Ctrl-C's default, even where the suite itself ignores SIGINT (a shell's
    background job does, and a Python started so never turns it into KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def stop_leftovers() -> None:
    """Kill whatever a test started and left running: its process group, which holds its
    workers too (even after the run itself ended)."""
    while STARTED:
        proc = STARTED.pop()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def start_training(args: list[str], cwd: Path, lines: int = 2) -> tuple[subprocess.Popen, Path]:
    """``run.py *args`` with its output in ``cwd/log.txt``, once ``lines`` progress lines
    (10 s apart) have appeared; asserts it is still running then."""
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    log = cwd / "log.txt"
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, str(ROOT / "run.py"), *args],
            cwd=cwd,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own group: stop_leftovers takes its workers too
            preexec_fn=_default_sigint,
        )
    STARTED.append(proc)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and proc.poll() is None and log.read_text().count(", ETA ") < lines:
        time.sleep(0.2)
    assert proc.poll() is None, log.read_text()[-2000:]
    return proc, log
