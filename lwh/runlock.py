"""A run directory's lock: held by the process that trains the run, released when it ends
(however it ends: the kernel drops a dead process's locks, ``kill -9`` included)."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

#: The lock file in a run directory.
LOCK_NAME = ".lwh.lock"
#: Where a run's directory is not on this machine, a RUNNING run whose last heartbeat is
#: older than this counts as interrupted (heartbeats come every minute).
STALE_S = 600.0


class RunLock:
    """An exclusive, non-blocking ``flock`` on ``<run dir>/.lwh.lock``."""

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> bool:
        """Take the lock; False if another process holds it."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        self._fd = fd
        try:  # the holder's pid, for a person looking; the lock itself is the flock
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        except OSError:
            pass
        return True

    def release(self) -> None:
        """Let go of the lock (the file stays)."""
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def is_locked(run_dir: Path) -> bool:
    """Whether a process trains the run in ``run_dir`` now."""
    if not (Path(run_dir) / LOCK_NAME).is_file():
        return False
    lock = RunLock(run_dir)
    if lock.acquire():
        lock.release()
        return False
    return True
