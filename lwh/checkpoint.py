"""Atomic checkpoint files: a crash while writing never leaves a broken ``last.pt``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

CHECKPOINT_NAME = "last.pt"


def save_checkpoint(state: dict[str, Any], directory: Path) -> Path:
    """Write ``state`` to ``directory/last.pt`` via a temporary file and an atomic rename."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / CHECKPOINT_NAME
    tmp = directory / f".{CHECKPOINT_NAME}.tmp"
    with open(tmp, "wb") as f:
        torch.save(state, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def find_checkpoint(location: str | Path) -> Path:
    """The checkpoint at ``location``: a file, a checkpoint directory, or a run directory.

    Raises:
        FileNotFoundError: naming where it looked.
    """
    loc = Path(location)
    for candidate in (loc, loc / CHECKPOINT_NAME, loc / "checkpoints" / CHECKPOINT_NAME):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f"no checkpoint at {loc} (looked for {CHECKPOINT_NAME} and checkpoints/{CHECKPOINT_NAME})"
    )


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`."""
    return torch.load(path, map_location="cpu", weights_only=False)
