"""Demonstrations from the priors: deterministic, exact episode ends, verified on load."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lwh.runs.demos import DemoError, DemoSpec, ensure, generate, load, save

SMALL = DemoSpec("naive", transitions=3000, num_envs=8, env_overrides=(("max_steps", 60),))


def test_generation_is_deterministic_and_records_episode_ends_exactly():
    a, b = generate(SMALL), generate(SMALL)
    assert a.size == 3000 and a.digest == b.digest
    d = a.arrays
    assert d["obs"].shape == (3000, 22) and d["action"].shape == (3000, 2)
    assert np.abs(d["action"]).max() <= 1.0  # the executed (clipped) action
    ended = d["terminated"] | d["truncated"]
    assert d["truncated"].any() and d["terminated"].any()  # 60-step limit; crashes and successes
    # Inside an episode the next observation is the following step's observation of that env.
    n = SMALL.num_envs
    inside = ~ended[:-n]
    np.testing.assert_array_equal(d["next_obs"][:-n][inside], d["obs"][n:][inside])
    # Where an episode ended, the env's next transition belongs to a new episode.
    np.testing.assert_array_equal(d["episode"][:-n][ended[:-n]] != d["episode"][n:][ended[:-n]], True)
    other = generate(dataclasses.replace(SMALL, seed=1))
    assert other.digest != a.digest


def test_files_round_trip_and_bad_files_are_refused(tmp_path):
    demos = generate(SMALL)
    path = save(demos, tmp_path / SMALL.filename())
    back = load(path, SMALL)
    assert back.digest == demos.digest
    for name, arr in demos.arrays.items():
        np.testing.assert_array_equal(back.arrays[name], arr)
    with pytest.raises(DemoError, match=r"made for sigma_h=0\.4, not 0\.3"):
        load(path, dataclasses.replace(SMALL, sigma_h=0.3))
    with pytest.raises(DemoError, match=r"made for env_preset='paper', not 'gymuav_v1'"):
        load(path, dataclasses.replace(SMALL, env_preset="gymuav_v1"))
    raw = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DemoError, match="unreadable or truncated"):
        load(tmp_path / "cut.npz")
    # The same arrays saved with a wrong digest: detected as corrupt.
    forged = dataclasses.replace(demos, digest="0" * 64)
    save(forged, tmp_path / "forged.npz")
    with pytest.raises(DemoError, match="corrupt"):
        load(tmp_path / "forged.npz")


def test_ensure_reuses_the_cache_and_replaces_a_damaged_file(tmp_path):
    demos, path = ensure(SMALL, tmp_path)
    mtime = path.stat().st_mtime_ns
    again, same = ensure(SMALL, tmp_path)
    assert same == path and again.digest == demos.digest and path.stat().st_mtime_ns == mtime
    path.write_bytes(path.read_bytes()[:100])
    fixed, _ = ensure(SMALL, tmp_path)
    assert fixed.digest == demos.digest and load(path, SMALL).digest == demos.digest


def test_a_spec_without_a_demonstrator_is_refused():
    with pytest.raises(
        ValueError,
        match=r"prior='none' has no demonstrations; choose one of \['momentum', 'naive', 'senavo'\]",
    ):
        DemoSpec("none")
