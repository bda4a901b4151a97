"""The README's quick start runs: each of its commands, read from the README itself, at a tiny
training budget, in a fresh directory, one after another (so the UI and the analysis see the
runs the commands before them trained). The front page cannot go stale."""

from __future__ import annotations

import os
import re
import shlex
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from budget import TINY, tiny

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def quick_start() -> list[list[str]]:
    """The commands of the README's quick start block, as argument lists (comments dropped)."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, re.S)
    assert block, "the README's quick start has no bash block"
    return [shlex.split(line, comments=True) for line in block.group(1).splitlines() if line.strip()]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(argv: list[str], cwd: Path, env: dict[str, str]) -> None:
    """Start ``mlflow ui ...`` on a free port, wait until it answers, stop it."""
    port = _free_port()
    search = f"http://127.0.0.1:{port}/api/2.0/mlflow/experiments/search?max_results=5"
    proc = subprocess.Popen(
        [str(BIN / "mlflow"), *argv[1:], "--host", "127.0.0.1", "--port", str(port)],
        cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                with urllib.request.urlopen(search) as r:
                    assert r.status == 200 and b"lwh" in r.read()  # the runs' experiment is there
                    return
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    out = proc.stdout.read() if proc.stdout else ""
                    pytest.fail(f"mlflow ui did not answer on port {port}:\n{out[-3000:]}")
                time.sleep(1)
    finally:
        proc.terminate()
        proc.wait(timeout=30)


@pytest.mark.e2e
def test_the_readme_quick_start_runs_at_a_tiny_budget(tmp_path):
    commands = quick_start()
    assert [c[:2] for c in commands] == [
        ["make", "demo"],
        [".venv/bin/python", "run.py"],
        [".venv/bin/python", "run.py"],
        [".venv/bin/mlflow", "ui"],
        [".venv/bin/python", "-m"],
    ], commands
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    for argv in commands:
        if argv[:2] == ["make", "demo"]:  # the Makefile's target: python -m lwh.demo
            cmd = [sys.executable, "-m", "lwh.demo", "--steps", "1280", *tiny(steps=None)]
        elif argv[1] == "run.py":
            cmd = [sys.executable, str(ROOT / "run.py"), *argv[2:], *TINY]
        elif argv[0].endswith("mlflow"):
            _serve(argv, tmp_path, env)
            continue
        else:
            cmd = [sys.executable, *argv[1:]]
        done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
        output = done.stdout + done.stderr
        if argv[:2] == ["make", "demo"]:
            # At a tiny budget nothing is learned: the demo says so (exit 1) after training.
            assert done.returncode in (0, 1) and "success" in output, output[-3000:]
        else:
            assert done.returncode == 0, f"{shlex.join(argv)}:\n{output[-3000:]}"
    assert (tmp_path / "mlflow.db").exists()
    assert (tmp_path / "results" / "report" / "index.html").exists()
