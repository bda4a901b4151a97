"""A real ``mlflow server`` on 127.0.0.1 for the tracking tests: started, killed, restarted
on the same port and backend store."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

#: What the server must not inherit: the tests' own tracking settings.
_CLIENT_ENV = ("MLFLOW_TRACKING_URI", "MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD")


def free_port() -> int:
    """A port nothing listens on now (127.0.0.1)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class MlflowServer:
    """``mlflow server`` with an sqlite backend and proxied artifacts under ``root``;
    ``auth_config`` (a basic_auth.ini) makes it ``--app-name basic-auth``; ``env`` is added
    to the server's environment."""

    def __init__(self, root: Path, auth_config: Path | None = None, env: dict[str, str] | None = None):
        self.root, self.auth_config, self.env = root, auth_config, dict(env or {})
        self.port = free_port()
        self.uri = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        root.mkdir(parents=True, exist_ok=True)

    def start(self, timeout: float = 180) -> float:
        """Start it and wait until ``/health`` answers; returns the seconds that took."""
        if self.running:
            raise RuntimeError(f"the mlflow server on {self.uri} is running already")
        cmd = [
            sys.executable, "-m", "mlflow", "server",
            "--backend-store-uri", f"sqlite:///{self.root / 'backend.db'}",
            "--artifacts-destination", str(self.root / "artifacts"),
            "--host", "127.0.0.1", "--port", str(self.port), "--workers", "1",
        ]  # fmt: skip
        env = {k: v for k, v in os.environ.items() if k not in _CLIENT_ENV}
        env["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] = "false"  # no job-runner processes
        env.update(self.env)
        if self.auth_config is not None:
            cmd += ["--app-name", "basic-auth"]
            env["MLFLOW_AUTH_CONFIG_PATH"] = str(self.auth_config)
        t0 = time.monotonic()
        with open(self.root / "server.log", "a") as log:
            # Its own session: the server's uvicorn child is killed with it (killpg).
            self.proc = subprocess.Popen(
                cmd, cwd=self.root, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )
        while time.monotonic() - t0 < timeout:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mlflow server exited: {self.log()[-3000:]}")
            try:
                with urllib.request.urlopen(f"{self.uri}/health", timeout=2) as r:
                    if r.status == 200:
                        return time.monotonic() - t0
            except (urllib.error.URLError, OSError):
                pass
            time.sleep(0.3)
        self.kill()
        raise TimeoutError(f"mlflow server not up after {timeout} s: {self.log()[-3000:]}")

    @property
    def running(self) -> bool:
        """Its process was started and has not exited."""
        return self.proc is not None and self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL the server and its workers (an outage, not a shutdown)."""
        if self.proc is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)
        self.proc = None

    def log(self) -> str:
        path = self.root / "server.log"
        return path.read_text() if path.exists() else ""
