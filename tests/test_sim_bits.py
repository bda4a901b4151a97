"""The numpy simulator's bits are pinned: SHA-256 digests of whole trajectories (every array
``reset`` and ``step`` return, a checkpoint round trip half-way) of every preset under the
sparse and the dense reward, recorded with the simulator of 07b3d76. A speed-up of the
simulator must leave them as they are; a change of its mathematics must say so here."""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np
import pytest

from lwh.envs import PRESETS, UavNavVectorEnv

STEPS = 200
#: (preset, reward, envs) -> the digest at 07b3d76.
DIGESTS = {
    ("gymuav_v1", "sparse", 1): "3f08e8eacb2c1dbd19a7486c41fc8f9a9344419767383a36cdff5483e96f946c",
    ("gymuav_v1", "sparse", 16): "54c79e4325686e5f64a965b96daa69eca7ccb83de5f5aae33a67e9eb9eb15c99",
    ("gymuav_v1", "sparse", 64): "beccc782173d2a85a47840c6c34251d40a5a5ef11b011074fa5ab58aa8b844d4",
    ("gymuav_v1", "dense", 1): "974b686fb1e7788b3ae24c279d0d7b84f5cf2b1a09a6e4b4015cf6b28c10a974",
    ("gymuav_v1", "dense", 16): "dbb38437b00e01cde5de34ee3d39d629f3f467d85896cf7a700ee7daafd085e6",
    ("gymuav_v1", "dense", 64): "e3b2d173dc4ab2e6f29e62f6b4bbe8a16545d64b67acbc3f2a090f3c8bc1cf4c",
    ("paper", "sparse", 1): "272991fb823cca478381cbbb3fdc1af97c951a6e6f2ec5f42144ba99b56d7855",
    ("paper", "sparse", 16): "b6ce880641bf764a7a857e6a6df70b46d04d6a55272d0ac79c115e736865e31c",
    ("paper", "sparse", 64): "ac298f52227296406de4ec7e9eaa5687c2e349fadf6440aff4448885436ea70e",
    ("paper", "dense", 1): "1fb9912dac9ac8cfa5a164174f153faca1919e5e0afe71a9ffcf33a04ac851b2",
    ("paper", "dense", 16): "b2bf57e98f7b8b59fecfa9fdb74b207c9cd9dfac0b4c1e18c9b55e257a5e7229",
    ("paper", "dense", 64): "533c5f8bf9ce46c49e616da84fbeabc6fc04d12905fc04990b34480296710b50",
    ("paper_text", "sparse", 1): "a34ca62be73682ce5a81e2282477a0ac340f055706b74eceb53a4a7724d13ed6",
    ("paper_text", "sparse", 16): "6e0383b1b85427b43a91b14ad7f1426585afe2cb6f6169d81a292636cb934145",
    ("paper_text", "sparse", 64): "d63b683244626c4ae23d491dcb26c194981f3ca9390631ec7196710b270df269",
    ("paper_text", "dense", 1): "35ac382a92844ff6beacebdc54f33abae8e9ba2379b18d1e7a18d48cf135c848",
    ("paper_text", "dense", 16): "81e737f8c65c903514553d7cf7c687ed31c41452312b77eb947143c7ce0ed3bf",
    ("paper_text", "dense", 64): "8b33d3ed9d422b025a3348e99660140954653cfc62c5fa241a1a47dc1e52985d",
}


def _feed(h: Any, x: Any) -> None:
    if isinstance(x, dict):
        for k in sorted(x):
            h.update(k.encode())
            _feed(h, x[k])
    elif isinstance(x, tuple | list):
        for v in x:
            _feed(h, v)
    else:
        a = np.asarray(x)
        h.update(str((a.dtype, a.shape)).encode())
        h.update(np.ascontiguousarray(a).tobytes())


def trajectory_digest(preset: str, reward: str, n: int, steps: int = STEPS) -> str:
    """SHA-256 of ``steps`` random-action steps of ``n`` envs (float64 and float32 actions),
    the envs moved to a fresh vector env through a checkpoint half-way."""
    h = hashlib.sha256()
    env = UavNavVectorEnv(n, preset=preset, reward=reward)
    rng = np.random.default_rng(n + 7)
    _feed(h, env.reset(seed=3))
    for t in range(steps):
        a = np.column_stack((rng.uniform(-1.2, 1.2, n), rng.uniform(-0.5, 1.2, n)))
        _feed(h, env.step(a.astype(np.float32) if t % 3 == 0 else a))
        if t == steps // 2:
            state = env.batch.state_dict()
            moved = UavNavVectorEnv(n, preset=preset, reward=reward)
            moved.reset(seed=99)
            moved.batch.load_state_dict(state)
            moved._needs_reset = env._needs_reset.copy()
            env = moved
    return h.hexdigest()


def test_every_preset_is_pinned():
    assert sorted({p for p, _, _ in DIGESTS}) == sorted(PRESETS)


@pytest.mark.parametrize(("preset", "reward", "n"), sorted(DIGESTS))
def test_the_numpy_simulator_computes_the_same_bits(preset, reward, n):
    assert trajectory_digest(preset, reward, n) == DIGESTS[(preset, reward, n)]
