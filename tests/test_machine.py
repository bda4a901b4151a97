"""``lwh.machine``: which machine a run trained on, as its tags name it."""

from __future__ import annotations

from lwh.machine import RESUMED_ON_MAX, cpu_name, resumed_on, resumed_on_tag

EPYC = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 1
model name\t: AMD EPYC
flags\t\t: fpu avx2

processor\t: 1
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 1
model name\t: AMD EPYC
"""

ARM = """processor\t: 0
BogoMIPS\t: 50.00
CPU implementer\t: 0x41
CPU part\t: 0xd0c
"""


def test_an_x86_cpu_is_named_with_its_family_and_model():
    assert cpu_name(EPYC) == "AMD EPYC (family 25 model 1)"


def test_an_arm_cpu_is_named_by_its_implementer_and_part():
    assert cpu_name(ARM, "aarch64") == "Arm implementer 0x41 part 0xd0c"


def test_without_cpuinfo_the_platform_names_it():
    assert cpu_name("", "aarch64") == "aarch64"
    assert cpu_name("") == "unknown"


def test_the_machine_tag_names_the_cpu_the_blas_kernels_and_torchs():
    import torch

    from lwh.machine import blas_kernels, machine_tags

    tags = machine_tags()
    assert tags["host.machine"].endswith(
        f"; {blas_kernels()}; torch {torch.__version__} {torch.backends.cpu.get_cpu_capability()}"
    )
    assert "openblas" in blas_kernels()  # numpy's wheel bundles OpenBLAS
    assert int(tags["host.cpus"]) >= 1


def test_the_analysis_reads_the_tags_training_writes():
    import analysis.provenance as prov
    import lwh.machine as machine

    assert (prov.MACHINE_TAG, prov.RESUMED_ON_TAG) == (machine.MACHINE_TAG, machine.RESUMED_ON_TAG)
    assert prov.MACHINES_SEP == machine.MACHINES_SEP
    # What training writes for a run resumed on many machines (capped, "..." first) is what
    # the analysis counts: each machine the tag kept, once, and no "..." machine.
    import pandas as pd

    from analysis.load import Dataset

    many = [f"machine {i:03d} " + "x" * 90 for i in range(100)]
    tag = resumed_on_tag(many)
    kept = machine.machines_in(tag)
    assert tag.startswith("... | ") and 1 < len(kept) < len(many) and kept == many[-len(kept) :]
    kv = pd.DataFrame(
        [("r", machine.MACHINE_TAG, many[0]), ("r", machine.RESUMED_ON_TAG, tag)],
        columns=["run_id", "key", "value"],
    )
    empty = pd.DataFrame({"run_id": []})
    counted = prov.machines(Dataset(empty, kv.iloc[:0], kv, empty), ["r"])
    assert counted == dict.fromkeys(sorted([many[0], *kept]), 1)


def test_a_run_resumed_again_keeps_every_machine_it_was_resumed_on_once():
    assert resumed_on([], "A") == ["A"]
    assert resumed_on(["A"], "B") == ["A", "B"]
    assert resumed_on(["A", "B"], "A") == ["A", "B"]


def test_the_resumed_on_tag_keeps_the_newest_machines_that_fit():
    assert resumed_on_tag(["A", "B"]) == "A | B"
    many = [f"machine {i:03d} " + "x" * 90 for i in range(100)]
    tag = resumed_on_tag(many)
    assert len(tag) <= RESUMED_ON_MAX and tag.startswith("... | ") and tag.endswith(many[-1])
    kept = tag.split(" | ")[1:]
    assert (
        kept == many[-len(kept) :] and len(" | ".join(["...", many[-len(kept) - 1], *kept])) > RESUMED_ON_MAX
    )


def test_a_checkpoint_from_before_the_list_takes_the_machines_from_the_runs_tag():
    from types import SimpleNamespace

    from lwh.train.member_checkpoint import MemberCheckpoint
    from lwh.train.tracked import resumed_before as _resumed_before

    def ckpt(state):
        return MemberCheckpoint.from_state(
            {"runner": {"global_steps": 0}, "next": (0, 0, 0), "config": {}, **state}, "f"
        )

    tracker = SimpleNamespace(previous_tags={"host.resumed_on": "A | B"})
    assert _resumed_before(SimpleNamespace(ckpt=ckpt({"run_id": "r"}), tracker=tracker)) == ["A", "B"]
    assert _resumed_before(SimpleNamespace(ckpt=ckpt({"resumed_on": ["C"]}), tracker=tracker)) == ["C"]
    assert _resumed_before(SimpleNamespace(ckpt=ckpt({}), tracker=SimpleNamespace())) == []
