"""The machine a run trained on, as MLflow tags.

Float results depend on it: torch picks its CPU kernels by the instruction set it finds
(``torch.backends.cpu.get_cpu_capability()``: AVX2, AVX512, ...), and kernels of different
widths sum in different orders, so the same seed trained on two CPU models gives curves
that agree in distribution, not bit for bit. A grid that spans machines records which run
trained where; ``python -m analysis`` lists the machines of each artifact's runs.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

#: The tag that names the machine a run started on (CPU, cores, torch's kernel level).
MACHINE_TAG = "host.machine"
#: The machine a resumed run was last resumed on.
RESUMED_ON_TAG = "host.resumed_on"


def cpu_name(cpuinfo: str) -> str:
    """The CPU of ``/proc/cpuinfo``'s text: its model name, with the x86 family and model
    numbers where the name alone does not tell the generation ("AMD EPYC" is several)."""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() not in fields:
            fields[key.strip()] = value.strip()
    name = fields.get("model name") or fields.get("Model") or fields.get("cpu model") or ""
    if "cpu family" in fields and "model" in fields:
        name = f"{name} (family {fields['cpu family']} model {fields['model']})".strip()
    return name or platform.processor() or platform.machine() or "unknown"


def machine_tags() -> dict[str, str]:
    """``host.machine`` (e.g. "AMD EPYC (family 25 model 1), 2 CPUs, torch 2.13.0+cpu AVX2"),
    ``host.platform`` and ``host.python``."""
    import torch

    try:
        cpuinfo = Path("/proc/cpuinfo").read_text()
    except OSError:
        cpuinfo = ""
    try:
        capability = torch.backends.cpu.get_cpu_capability()
    except (AttributeError, RuntimeError):
        capability = "?"
    return {
        MACHINE_TAG: f"{cpu_name(cpuinfo)}, {os.cpu_count()} CPUs, torch {torch.__version__} {capability}",
        "host.platform": platform.platform(),
        "host.python": platform.python_version(),
    }
