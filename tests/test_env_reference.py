"""The batched core against the scalar reference (tests/reference_sim.py) on random tasks."""

from __future__ import annotations

import numpy as np
import pytest
import reference_sim as ref
from gymnasium.vector import AutoresetMode

from lwh.envs import PRESETS, UavNavVectorEnv, sample_task


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_core_matches_reference_step_by_step(preset):
    p = PRESETS[preset]
    n = 24
    rng = np.random.default_rng(42)
    scenarios = [sample_task(rng, p) for _ in range(n)]
    env = UavNavVectorEnv(n, preset=preset, autoreset_mode=AutoresetMode.DISABLED)
    obs, _ = env.reset(options={"scenarios": scenarios})
    state = [[*sc.start, sc.heading % (2 * np.pi), sc.speed] for sc in scenarios]
    for i, sc in enumerate(scenarios):
        expect = ref.observation(sc.heights, *state[i], sc.goal, p)
        np.testing.assert_allclose(obs[i], expect, atol=1e-5)
    alive = np.ones(n, dtype=bool)
    outcomes = {"success": 0, "crash": 0, "lost": 0}
    for _ in range(p.max_steps):
        # Mostly forward flight with random steering, so that episodes meet obstacles.
        actions = np.column_stack((rng.uniform(-0.6, 0.6, n), rng.uniform(-0.3, 1.0, n)))
        obs, reward, term, trunc, info = env.step(actions)
        for i in np.flatnonzero(alive):
            sc = scenarios[i]
            x, y, h, v, outcome = ref.step(sc.heights, *state[i], sc.goal, actions[i], p)
            state[i] = [x, y, h, v]
            np.testing.assert_allclose(info["position"][i], (x, y), atol=1e-6)
            np.testing.assert_allclose(obs[i], ref.observation(sc.heights, x, y, h, v, sc.goal, p), atol=1e-5)
            for key in outcomes:
                assert info[key][i] == (outcome == key), (i, key)
            if outcome:
                outcomes[outcome] += 1
        done = term | trunc
        alive &= ~done
        if not alive.any():
            break
        if done.any():
            env.reset(options={"reset_mask": done, "scenarios": [scenarios[i] for i in np.flatnonzero(done)]})
            # Parked envs restart; they are no longer compared.
    assert outcomes["crash"] > 0
