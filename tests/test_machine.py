"""``lwh.machine``: which machine a run trained on, as its tags name it."""

from __future__ import annotations

from lwh.machine import cpu_name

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
"""


def test_an_x86_cpu_is_named_with_its_family_and_model():
    assert cpu_name(EPYC) == "AMD EPYC (family 25 model 1)"


def test_a_cpu_without_a_model_name_falls_back_to_the_platform():
    assert cpu_name(ARM) != "" and "family" not in cpu_name(ARM)
    assert cpu_name("") != ""
