"""Checkpoint files: plain content, safe loading, torn writes, clear errors."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from train_helpers import TINY, make_cfg

from lwh.checkpoint import (
    CheckpointError,
    find_checkpoint,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from lwh.config import ConfigError
from lwh.train import train


def _state() -> dict:
    return {
        "net": {"flat": np.arange(5, dtype=np.float32)},
        "arrays": [np.array([True, False]), np.array([2**63 + 5], dtype=np.uint64), np.zeros((2, 3))],
        "rng": np.random.default_rng(1).bit_generator.state,
        "tensor": torch.arange(3),
        "scalar": np.float64(2.5),
        "pair": (1, "a"),
    }


def test_round_trip_restores_arrays_and_loads_with_weights_only(tmp_path):
    path = save_checkpoint(_state(), tmp_path)
    raw = torch.load(path, weights_only=True)  # no allow-list needed: tensors and plain values
    assert raw["format"] == 2
    back = read_checkpoint(path)
    np.testing.assert_array_equal(back["net"]["flat"], np.arange(5, dtype=np.float32))
    assert back["net"]["flat"].dtype == np.float32
    assert back["arrays"][0].dtype == bool and back["arrays"][1][0] == 2**63 + 5
    assert back["rng"] == np.random.default_rng(1).bit_generator.state
    assert torch.equal(back["tensor"], torch.arange(3)) and back["scalar"] == 2.5 and back["pair"] == (1, "a")


class _Evil:
    def __reduce__(self):
        return (os.system, ("touch pwned",))


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "last.pt"
    torch.save({"format": 2, "state": {"x": _Evil()}}, path, pickle_module=pickle)
    with pytest.raises(CheckpointError, match=f"checkpoint {path} cannot be read"):
        read_checkpoint(path)
    assert not (tmp_path / "pwned").exists()


def test_the_previous_checkpoint_survives_a_torn_write(tmp_path):
    save_checkpoint({"step": 1}, tmp_path)
    save_checkpoint({"step": 2}, tmp_path)
    assert read_checkpoint(tmp_path / "prev.pt") == {"step": 1}
    last = tmp_path / "last.pt"
    last.write_bytes(last.read_bytes()[:100])  # torn
    state, used = load_checkpoint(last)
    assert state == {"step": 1} and used == tmp_path / "prev.pt"
    (tmp_path / "prev.pt").unlink()
    with pytest.raises(CheckpointError, match=f"checkpoint {last} cannot be read"):
        load_checkpoint(last)
    # Between the two renames of a save only prev.pt exists: it is found.
    save_checkpoint({"step": 3}, tmp_path)
    save_checkpoint({"step": 4}, tmp_path)
    last.unlink()
    assert find_checkpoint(tmp_path) == tmp_path / "prev.pt"


def test_other_format_is_named(tmp_path):
    path = tmp_path / "old.pt"
    torch.save({"runner": {}}, path)
    with pytest.raises(CheckpointError, match="has format none; this version reads format 2"):
        read_checkpoint(path)
    # The first build pickled numpy arrays: refused by weights_only, and said so.
    torch.save({"runner": {"obs": np.zeros(3)}}, path)
    with pytest.raises(CheckpointError, match=r"not a format-2 checkpoint.*first build"):
        read_checkpoint(path)


def test_zero_dimensional_arrays_and_nested_tuples_round_trip(tmp_path):
    save_checkpoint({"z": np.array(3.0), "t": (1, (2, np.zeros(2, np.int64)))}, tmp_path)
    back = read_checkpoint(tmp_path / "last.pt")
    assert back["z"].shape == () and back["z"] == 3.0
    assert back["t"][0] == 1 and back["t"][1][1].dtype == np.int64
    with pytest.raises(TypeError, match="numeric arrays only"):
        save_checkpoint({"s": np.array(["a"])}, tmp_path)


def test_resume_from_a_truncated_checkpoint(tmp_path):
    cfg = make_cfg(*TINY, "tracking=none", "train.total_steps=4800")
    train(cfg, run_dir=tmp_path / "run", launch_dir=tmp_path)
    ckpt = tmp_path / "run" / "checkpoints"
    (ckpt / "prev.pt").unlink()
    last = ckpt / "last.pt"
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])
    resume = make_cfg(*TINY, "tracking=none", "train.total_steps=6400", f"train.resume_from={last}")
    with pytest.raises(ConfigError, match=f"checkpoint {last} cannot be read"):
        train(resume, launch_dir=tmp_path)


def test_resume_falls_back_to_the_previous_checkpoint(tmp_path):
    cfg = make_cfg(*TINY, "tracking=none", "train.total_steps=6400")
    train(cfg, run_dir=tmp_path / "run", launch_dir=tmp_path)
    last = tmp_path / "run" / "checkpoints" / "last.pt"
    last.write_bytes(b"")  # an empty file: the write was torn before any byte
    prev = read_checkpoint(last.parent / "prev.pt")
    assert not prev.get("finished")  # the periodic checkpoint before the final one
    resume = make_cfg(
        *TINY, "tracking=none", "train.total_steps=8000", f"train.resume_from={last.parent.parent}"
    )
    result = train(resume, launch_dir=tmp_path)
    assert "eval/success_rate" in result
    assert read_checkpoint(last)["runner"]["global_steps"] == 8000


def test_find_checkpoint_in_a_run_dir(tmp_path: Path):
    save_checkpoint({"a": 1}, tmp_path / "run" / "checkpoints")
    assert find_checkpoint(tmp_path / "run") == tmp_path / "run" / "checkpoints" / "last.pt"


def test_evaluating_a_checkpoint_reproduces_the_final_evaluation(tmp_path, capsys):
    import json

    from lwh.evaluation import main

    cfg = make_cfg(*TINY, "tracking=none", "prior=naive", "eval.episodes=6")
    final = train(cfg, run_dir=tmp_path / "run", launch_dir=tmp_path)
    main([str(tmp_path / "run"), "--episodes", "6"])
    out = json.loads(capsys.readouterr().out)
    assert (out["episodes"], out["steps"], out["prior"]) == (6, 3200, "naive")
    assert out["success_rate"] == final["eval/success_rate"]
    assert out["mean_length"] == final["eval/episode_length"]
    with pytest.raises(SystemExit, match="no checkpoint at"):
        main([str(tmp_path / "nothing")])
