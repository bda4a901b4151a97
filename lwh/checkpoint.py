"""Checkpoint files: atomic writes, the previous checkpoint kept, safe loading.

A checkpoint holds only tensors, numpy arrays and plain Python values. Arrays are stored as
tensors (marked, and turned back into arrays on load), so files load with
``torch.load(weights_only=True)``: a checkpoint received from someone else cannot run code.
Every write goes to a temporary file that replaces ``last.pt`` atomically, after the
previous ``last.pt`` became ``prev.pt``: a torn write or a damaged file costs one checkpoint
interval, not the run.
"""

from __future__ import annotations

import logging
import os
import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

log = logging.getLogger(__name__)

CHECKPOINT_NAME = "last.pt"
PREVIOUS_NAME = "prev.pt"
#: Bumped when the layout of what runners save changes.
FORMAT_VERSION = 2
_ARRAY = "__ndarray__"


class CheckpointError(ValueError):
    """A checkpoint file cannot be read; the message names it."""


def _encode(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            raise TypeError(f"checkpoints hold numeric arrays only, got dtype {value.dtype}")
        return {_ARRAY: torch.from_numpy(np.array(value, order="C", copy=True))}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {k: _encode(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        # Plain lists and tuples only (a NamedTuple would need an allow-listed class to load).
        return [_encode(v) for v in value] if isinstance(value, list) else tuple(_encode(v) for v in value)
    return value


def _decode(value: Any) -> Any:
    if isinstance(value, dict):
        if set(value) == {_ARRAY}:
            return value[_ARRAY].numpy()
        return {k: _decode(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v) for v in value]
    if isinstance(value, tuple):
        return tuple(_decode(v) for v in value)
    return value


def save_checkpoint(state: dict[str, Any], directory: Path) -> Path:
    """Write ``state`` to ``directory/last.pt`` (temporary file, fsync, atomic rename), keeping
    the one before as ``prev.pt``."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / CHECKPOINT_NAME
    tmp = directory / f".{CHECKPOINT_NAME}.tmp"
    with open(tmp, "wb") as f:
        torch.save({"format": FORMAT_VERSION, "state": _encode(state)}, f)
        f.flush()
        os.fsync(f.fileno())
    if path.is_file():
        os.replace(path, directory / PREVIOUS_NAME)
    os.replace(tmp, path)
    return path


def find_checkpoint(location: str | Path) -> Path:
    """The checkpoint at ``location``: a file, a checkpoint directory, or a run directory
    (``last.pt``, or ``prev.pt`` if a crash came between the two renames of a save).

    Raises:
        FileNotFoundError: naming where it looked.
    """
    loc = Path(location)
    for directory in (loc, loc / "checkpoints"):
        for name in (CHECKPOINT_NAME, PREVIOUS_NAME):
            if (directory / name).is_file():
                return directory / name
    if loc.is_file():
        return loc
    raise FileNotFoundError(
        f"no checkpoint at {loc} (looked for {CHECKPOINT_NAME} and checkpoints/{CHECKPOINT_NAME})"
    )


def read_checkpoint(path: Path) -> dict[str, Any]:
    """Read one checkpoint file.

    Raises:
        CheckpointError: the file is damaged, not a checkpoint, or of another format.
    """
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        # What weights_only refuses: code, or the first build's pickled numpy objects.
        unsupported = re.search(r"Unsupported global: GLOBAL (\S+)", str(err))
        what = f" (it needs {unsupported.group(1)})" if unsupported else ""
        raise CheckpointError(
            f"checkpoint {path} cannot be read: it is not a format-{FORMAT_VERSION} checkpoint of "
            f"tensors, arrays and plain values{what}; files of the first build (format 1) or from "
            "elsewhere are not loaded"
        ) from None
    except (OSError, RuntimeError, EOFError, zipfile.BadZipFile, ValueError) as err:
        text = re.sub(r"\x1b\[[0-9;]*m", "", str(err)).strip()
        first = text.splitlines()[0] if text else type(err).__name__
        raise CheckpointError(
            f"checkpoint {path} cannot be read: damaged or incomplete ({first[:200]})"
        ) from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT_VERSION:
        found = raw.get("format", "none") if isinstance(raw, dict) else type(raw).__name__
        raise CheckpointError(
            f"checkpoint {path} has format {found}; this version reads format {FORMAT_VERSION}"
        )
    return _decode(raw["state"])


def load_checkpoint(path: Path) -> tuple[dict[str, Any], Path]:
    """Read ``path``; if it is damaged and ``prev.pt`` beside it is not, fall back to that
    one (logged), losing one checkpoint interval.

    Returns:
        The state and the file it came from.

    Raises:
        CheckpointError: naming the file(s) that could not be read.
    """
    try:
        return read_checkpoint(path), path
    except CheckpointError as err:
        previous = path.parent / PREVIOUS_NAME
        if path.name == PREVIOUS_NAME or not previous.is_file():
            raise
        try:
            state = read_checkpoint(previous)
        except CheckpointError as err_prev:
            raise CheckpointError(f"{err}; and {err_prev}") from None
        log.warning("%s; resuming from the previous checkpoint %s", err, previous)
        return state, previous
