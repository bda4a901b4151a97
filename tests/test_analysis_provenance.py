"""Provenance: which machines an artifact's runs trained on."""

from __future__ import annotations

import pandas as pd

from analysis.load import Dataset
from analysis.provenance import caption, machines


def _ds(tags: list[tuple[str, str, str]]) -> Dataset:
    kv = pd.DataFrame(tags, columns=["run_id", "key", "value"])
    empty = pd.DataFrame({"run_id": []})
    return Dataset(empty, kv.iloc[:0], kv, empty)


def test_machines_count_the_runs_per_machine_and_the_unrecorded_ones():
    ds = _ds(
        [
            ("a", "host.machine", "AMD EPYC (family 25 model 1), 2 CPUs, torch 2.13.0+cpu AVX2"),
            ("b", "host.machine", "AMD EPYC (family 25 model 17), 2 CPUs, torch 2.13.0+cpu AVX512"),
            ("c", "host.machine", "AMD EPYC (family 25 model 1), 2 CPUs, torch 2.13.0+cpu AVX2"),
            ("d", "git.commit", "c0ffee"),
            ("e", "host.machine", "AMD EPYC (family 25 model 1), 2 CPUs, torch 2.13.0+cpu AVX2"),
            ("e", "host.resumed_on", "AMD EPYC (family 25 model 17), 2 CPUs, torch 2.13.0+cpu AVX512"),
            ("f", "host.machine", "Intel Xeon (family 6 model 106)"),
            (
                "f",
                "host.resumed_on",
                "AMD EPYC (family 25 model 1), 2 CPUs, torch 2.13.0+cpu AVX2 | "
                "Intel Xeon (family 6 model 106)",
            ),
        ]
    )
    assert machines(ds, ["a", "b", "c", "d"]) == {
        "AMD EPYC (family 25 model 1), 2 CPUs, torch 2.13.0+cpu AVX2": 2,
        "AMD EPYC (family 25 model 17), 2 CPUs, torch 2.13.0+cpu AVX512": 1,
        "not recorded": 1,
    }
    assert machines(ds, ["b"]) == {"AMD EPYC (family 25 model 17), 2 CPUs, torch 2.13.0+cpu AVX512": 1}
    # Started on one machine, resumed on another: counted on both.
    assert machines(ds, ["e"]) == {
        "AMD EPYC (family 25 model 1), 2 CPUs, torch 2.13.0+cpu AVX2": 1,
        "AMD EPYC (family 25 model 17), 2 CPUs, torch 2.13.0+cpu AVX512": 1,
    }
    # Resumed on two machines, one of them the first: each machine once.
    assert machines(ds, ["f"]) == {
        "AMD EPYC (family 25 model 1), 2 CPUs, torch 2.13.0+cpu AVX2": 1,
        "Intel Xeon (family 6 model 106)": 1,
    }


def _rec(machine_counts: dict[str, int]) -> dict:
    return {
        "source": {"export": "f.zip"},
        "statuses": {"FINISHED": 4},
        "cells": [],
        "git_commits": {},
        "budget": [14_000_000],
        "experiments": ["fig6"],
        "runs": 4,
        "made_at": "2026-12-18T05:00:00+00:00",
        "made_with": "analysis abc1234",
        "excluded": [],
        "machines": machine_counts,
    }


def test_the_caption_says_when_the_runs_trained_on_several_machines():
    assert "trained on 2 machines (provenance.json)" in caption(_rec({"x": 2, "y": 1}))
    assert "trained on 2 machines, 1 runs unrecorded (provenance.json)" in caption(
        _rec({"x": 2, "y": 1, "not recorded": 1})
    )
    assert "trained on 1 machine, 54 runs unrecorded" in caption(_rec({"x": 24, "not recorded": 54}))
    assert "machine" not in caption(_rec({"x": 3}))
    assert "machine" not in caption(_rec({"not recorded": 4}))
