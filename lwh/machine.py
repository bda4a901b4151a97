"""The machine a run trained on, as MLflow tags.

Float results depend on it. The network's matrix products run in numpy's OpenBLAS, whose
kernels are picked by CPU (``threadpoolctl``'s ``architecture``: Haswell on a Zen 3 EPYC,
others on AVX-512 CPUs), and torch's fused Adam step in torch's vector or scalar kernels
(``torch.backends.cpu.get_cpu_capability()``). Kernels of other widths round in another
order, so the same seed trained with other kernels agrees in distribution, not bit for bit
(``benchmarks/kernel_determinism.py``). A grid that spans machines records which run
started where; ``python -m analysis`` counts the machines of each artifact's runs.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

from lwh.tracking.tags import CPUS_TAG, PLATFORM_TAG, PYTHON_TAG

# Named in lwh.tracking.tags, re-exported here where their values are made: MACHINE_TAG names
# the machine a run started on (CPU, BLAS kernels, torch's kernels); RESUMED_ON_TAG the
# machines a resumed run was resumed on, each once, in the order first seen, joined by
# MACHINES_SEP (a run resumed twice on the machine it started on names that machine once).
from lwh.tracking.tags import MACHINE_TAG as MACHINE_TAG
from lwh.tracking.tags import RESUMED_ON_TAG as RESUMED_ON_TAG

#: What joins the machines of ``host.resumed_on``.
MACHINES_SEP = " | "


#: At most this many characters of ``host.resumed_on`` (MLflow refuses tag values over 8000).
RESUMED_ON_MAX = 5000


def resumed_on_tag(machines: list[str]) -> str:
    """``host.resumed_on``'s value: the machines joined by MACHINES_SEP; past RESUMED_ON_MAX
    characters, the newest that fit, after "..."."""
    kept = list(machines)
    while len(kept) > 1 and len(MACHINES_SEP.join(["...", *kept])) > RESUMED_ON_MAX:
        kept.pop(0)
    text = MACHINES_SEP.join(["...", *kept] if len(kept) < len(machines) else kept)
    return text[:RESUMED_ON_MAX]


def machines_in(resumed_on_value: str) -> list[str]:
    """The machines a ``host.resumed_on`` value names (without the "..." of a capped one)."""
    return [m for m in resumed_on_value.split(MACHINES_SEP) if m and m != "..."]


def resumed_on(before: list[str], machine: str) -> list[str]:
    """The machines a run was resumed on, ``before`` (from its checkpoint) and now
    ``machine``: each once, in the order first seen."""
    return list(before) if machine in before else [*before, machine]


def cpu_name(cpuinfo: str, machine: str = "") -> str:
    """The CPU of ``/proc/cpuinfo``'s text: its model name, with the x86 family and model
    numbers (the name alone, e.g. "AMD EPYC", is several generations) or the Arm implementer
    and part; else ``machine`` (``platform.machine()``), else "unknown"."""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() not in fields:
            fields[key.strip()] = value.strip()
    name = fields.get("model name") or fields.get("Model") or fields.get("cpu model") or ""
    if "cpu family" in fields and "model" in fields:
        name = f"{name} (family {fields['cpu family']} model {fields['model']})".strip()
    elif "CPU implementer" in fields and "CPU part" in fields:
        arm = f"Arm implementer {fields['CPU implementer']} part {fields['CPU part']}"
        name = f"{name} ({arm})" if name else arm
    return name or machine or "unknown"


def blas_kernels() -> str:
    """numpy's BLAS and the kernels it picked, e.g. "openblas 0.3.31.188.0 Haswell"."""
    from threadpoolctl import threadpool_info

    found = [
        f"{i.get('internal_api')} {i.get('version')} {i.get('architecture')}"
        for i in threadpool_info()
        if i.get("user_api") == "blas"
    ]
    return ", ".join(found) or "unknown"


def machine_tags() -> dict[str, str]:
    """``host.machine`` (e.g. "AMD EPYC (family 25 model 1); openblas 0.3.31.188.0 Haswell;
    torch 2.13.0+cpu AVX2"), ``host.cpus`` (the CPUs this process may use), ``host.platform``
    and ``host.python``."""
    import torch

    try:
        cpuinfo = Path("/proc/cpuinfo").read_text()
    except OSError:
        cpuinfo = ""
    try:
        capability = torch.backends.cpu.get_cpu_capability()
    except (AttributeError, RuntimeError):
        capability = "?"
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cpus = os.cpu_count() or 0
    machine = (
        f"{cpu_name(cpuinfo, platform.machine())}; {blas_kernels()}; torch {torch.__version__} {capability}"
    )
    return {
        MACHINE_TAG: machine,
        CPUS_TAG: str(cpus),
        PLATFORM_TAG: platform.platform(),
        PYTHON_TAG: platform.python_version(),
    }
