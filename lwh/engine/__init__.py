"""The array library a run computes with: ``numpy`` (the default, CPU) or ``torch`` (CPU or CUDA).

The simulator and the priors are written once against the array API standard: each function
takes its namespace from its inputs (:func:`namespace`: numpy itself for numpy arrays, which
implements the standard, and ``array_api_compat``'s wrapper for torch tensors), so the same
lines run on numpy arrays and on torch tensors on any device. An :class:`Engine` says which
library and device to make new arrays with; :func:`resolve_engine` checks a requested one
against what this machine has before anything is built.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

#: The engines, by config name (``engine=auto`` picks torch on CUDA where a GPU is present).
ENGINES = ("numpy", "torch")


_NUMPY_TYPES = (np.ndarray, np.generic)


def namespace(*arrays: Any) -> Any:
    """The array namespace of ``arrays``: ``numpy`` for numpy arrays, else array_api_compat's."""
    # A loop, not all(...): this runs a dozen times a simulator step.
    for a in arrays:
        if not isinstance(a, _NUMPY_TYPES):
            import array_api_compat

            return array_api_compat.array_namespace(*arrays)
    return np


def is_numpy(x: Any) -> bool:
    """Whether ``x`` is a numpy array (or scalar)."""
    return isinstance(x, (np.ndarray, np.generic))


def to_numpy(x: Any) -> np.ndarray:
    """``x`` as a numpy array (a tensor is copied to the host)."""
    if is_numpy(x):
        return np.asarray(x)
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def device_of(x: Any) -> Any:
    """The device ``x`` lives on (``"cpu"`` for numpy arrays)."""
    return "cpu" if is_numpy(x) else x.device


def cuda_devices() -> list[str]:
    """The CUDA devices torch sees here (empty without a GPU or without torch's CUDA build)."""
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        return []
    if not torch.cuda.is_available():
        return []
    return [f"cuda:{i}" for i in range(torch.cuda.device_count())]


def available_devices(engine: str) -> list[str]:
    """The devices ``engine`` can run on here."""
    return ["cpu"] if engine == "numpy" else ["cpu", *cuda_devices()]


def resolve_engine(name: str = "numpy", device: str = "cpu") -> Engine:
    """The engine ``name`` on ``device``, checked against this machine.

    ``name="auto"`` picks ``torch`` on ``cuda:0`` where a GPU is present and numpy otherwise
    (with ``device="auto"``); ``auto`` on ``cpu`` is numpy, on ``cuda``/``cuda:N`` torch
    there. ``device="cuda"`` means ``cuda:0``.

    Raises:
        ValueError: an unknown engine, or a device that this engine cannot use here (no GPU,
            a GPU index past the ones present, numpy on a GPU), naming what is available.
    """
    if name == "auto":
        if device == "cpu" or (device == "auto" and not cuda_devices()):
            return Engine("numpy", "cpu")
        return resolve_engine("torch", "cuda:0" if device == "auto" else device)
    if name not in ENGINES:
        raise ValueError(f"unknown engine {name!r}; valid engines: {[*ENGINES, 'auto']}")
    device = str(device)
    if device == "auto":
        device = (cuda_devices() or ["cpu"])[0] if name == "torch" else "cpu"
    if device == "cuda":
        device = "cuda:0"
    available = available_devices(name)
    if device not in available:
        if name == "numpy" and device.startswith("cuda"):
            raise ValueError(
                f"engine=numpy runs on the CPU only, got device {device!r}; use engine=torch for CUDA"
            )
        gpus = "no GPU is present" if len(available) == 1 else f"{len(available) - 1} GPU(s) present"
        raise ValueError(
            f"device {device!r} is not available for engine={name} ({gpus}); available: {available}"
        )
    return Engine(name, device)


@dataclass(frozen=True)
class Engine:
    """Which array library new arrays are made with, and on which device.

    Attributes:
        name: ``numpy`` or ``torch``.
        device: ``cpu`` or ``cuda:N`` (torch only).
    """

    name: str = "numpy"
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.name not in ENGINES:
            raise ValueError(f"unknown engine {self.name!r}; valid engines: {list(ENGINES)}")
        if self.name == "numpy" and self.device != "cpu":
            raise ValueError(f"engine=numpy runs on the CPU only, got device {self.device!r}")

    @property
    def xp(self) -> Any:
        """The array namespace (numpy, or array_api_compat's torch)."""
        return _torch_namespace() if self.name == "torch" else np

    @property
    def is_numpy(self) -> bool:
        """Whether this is the numpy engine."""
        return self.name == "numpy"

    def asarray(self, x: Any, dtype: Any = None) -> Any:
        """``x`` as an array of this engine (copied to its device where needed)."""
        if self.name == "numpy":
            return np.asarray(x if isinstance(x, _NUMPY_TYPES) else to_numpy(x), dtype=dtype)
        import torch

        if isinstance(x, torch.Tensor):
            return x.to(device=self.device, dtype=dtype)
        return torch.as_tensor(np.asarray(x), device=self.device, dtype=dtype)

    def zeros(self, shape: Any, dtype: Any = None) -> Any:
        """A zero array of ``shape`` (float64 by default)."""
        xp = self.xp
        return xp.zeros(shape, dtype=xp.float64 if dtype is None else dtype, device=self.device)

    def full(self, shape: Any, value: Any, dtype: Any = None) -> Any:
        """An array of ``shape`` filled with ``value`` (float64 by default)."""
        xp = self.xp
        return xp.full(shape, value, dtype=xp.float64 if dtype is None else dtype, device=self.device)


NUMPY = Engine()


@cache
def _torch_namespace() -> Any:
    import array_api_compat.torch

    return array_api_compat.torch
