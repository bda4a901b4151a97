"""POfD: with lambda_1 = 0 it is its base learner exactly; the discriminator's step moves D
the right way; rewards are reshaped as eq. 16-17 say; resumption and bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lwh.algos import ALGOS, RunContext
from lwh.algos.lwh import LwHRunner
from lwh.algos.onpolicy import Rollout
from lwh.algos.pofd import Discriminator, POfDConfig, POfDRunner, reshape_rewards
from lwh.envs import make_params
from lwh.priors import NaiveLegs


@pytest.fixture(autouse=True)
def _demo_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LWH_DEMO_CACHE", str(tmp_path / "demos"))


def _ctxs(seeds, prior: str = "senavo", num_envs: int = 4) -> list[RunContext]:
    base = RunContext(make_params("paper"), "sparse", prior, 0.4, False, NaiveLegs(), 5e-5, num_envs, 0)
    return [dataclasses.replace(base, seed=s) for s in seeds]


SMALL = POfDConfig(demo_transitions=2000, disc_hidden=[16])


def test_lambda_1_zero_is_exactly_the_base_learner():
    cfg = dataclasses.replace(SMALL, lambda_1=0.0)
    pofd = POfDRunner(cfg, _ctxs([0, 1]))
    base = LwHRunner(ALGOS["a3c"].defaults, [dataclasses.replace(c, prior="none") for c in _ctxs([0, 1])])
    for _ in range(30):
        got, want = pofd.iterate(), base.iterate()
        for g, w in zip(got, want, strict=True):
            assert {k: v for k, v in g.items() if k != "loss/discriminator"} == w
    np.testing.assert_array_equal(pofd.net.flat, base.net.flat)


def test_a_discriminator_step_raises_d_on_policy_pairs_and_lowers_it_on_demo_pairs():
    rng = np.random.default_rng(0)
    disc = Discriminator(SMALL, 6, 2, [np.random.default_rng(1), np.random.default_rng(2)])
    # Pairs a discriminator can tell apart: the policy turns left, the demonstrator right.
    obs = rng.standard_normal((2, 128, 6)).astype(np.float32)
    pol = (obs, np.full((2, 128, 2), -0.5, np.float32))
    demo = (obs + 0.5, np.full((2, 128, 2), 0.5, np.float32))
    before_p, before_d = disc.prob(*pol), disc.prob(*demo)
    disc.step(pol, demo)
    after_p, after_d = disc.prob(*pol), disc.prob(*demo)
    assert (after_p.mean(1) > before_p.mean(1)).all()
    assert (after_d.mean(1) < before_d.mean(1)).all()


def test_rewards_are_reshaped_by_minus_lambda_log_d_with_a_floor():
    T, K, J = 2, 1, 3
    zeros = np.zeros((T, K, J), np.float32)
    roll = Rollout(
        zeros[..., None], zeros[..., None], None, None, zeros + 1.0, zeros, zeros, zeros.astype(bool)
    )
    d = np.array([[[1.0, 0.5, 0.0]], [[0.25, 1.0, 1e-3]]])
    out = reshape_rewards(roll, d, 0.1)
    want = 1.0 - 0.1 * np.log(d + 1e-8)
    np.testing.assert_allclose(out.rewards, want, rtol=1e-6)
    assert out.rewards[0, 0, 2] == pytest.approx(1.0 + 0.1 * 18.420681, rel=1e-6)  # bounded at D = 0


def test_a_resumed_population_continues_exactly():
    pop = POfDRunner(SMALL, _ctxs([0, 1]))
    for _ in range(10):
        pop.iterate()
    states = [pop.state_dict(k) for k in range(2)]
    after = [pop.iterate() for _ in range(10)]
    again = POfDRunner(SMALL, _ctxs([0, 1]))
    again.load_state_dict(states)
    assert [again.iterate() for _ in range(10)] == after
    pop.remove([0])
    alone = POfDRunner(SMALL, _ctxs([1]))
    alone.load_state_dict([again.state_dict(1)])
    assert pop.iterate() == alone.iterate()


def test_pofd_without_a_demonstrator_is_refused():
    with pytest.raises(ValueError, match="prior=none gives none; set prior=senavo or prior=naive"):
        ALGOS["pofd"].check(SMALL, _ctxs([0], prior="none")[0])
    with pytest.raises(ValueError, match="use_prior=true is LwH"):
        ALGOS["pofd"].check(dataclasses.replace(SMALL, use_prior=True), _ctxs([0])[0])
    with pytest.raises(ValueError, match=r"algo.lambda_1=-1.0 must be >= 0"):
        POfDConfig(lambda_1=-1.0)
