"""The non-expert helpers (SPEC section 3): SenAvo-Pri and Naive-Pri, batched over envs.

Each prior reads only the observation (plus the simulator's fixed scales) and returns a
diagonal Gaussian per action dimension (steer, throttle): its mean and its standard
deviation. Call a prior exactly once per env step, passing which envs just started an
episode: Naive-Pri keeps a per-env leg state that advances on every call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lwh.envs.params import NavParams

#: Steering command of the avoidance turn: 45 degrees / 180 degrees (released code).
AVOID_STEER = 0.25
#: Avoidance triggers when a basic range finder reads below this (15 m of 100 m).
AVOID_READING = 0.15
#: Speed the priors hold, m/s (Sec. IV-A).
PRIOR_SPEED_MPS = 2.5
THROTTLE_LIMIT = 0.5


def prior_std(sigma_h: float, sigma_is_variance: bool = False) -> float:
    """The prior's standard deviation for the ``sigma_h`` setting.

    SPEC section 3: sigma_h is a standard deviation. The released LwH code uses it as a
    variance (``sigma_is_variance=True`` restores that reading).
    """
    if not (math.isfinite(sigma_h) and sigma_h >= 0.0):
        raise ValueError(f"sigma_h must be a finite number >= 0, got {sigma_h!r}")
    return math.sqrt(sigma_h) if sigma_is_variance else float(sigma_h)


def steer_to_target(heading: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Proportional steer toward ``target`` (radians, clockwise from north), in [-1, 1].

    With e = (heading - target) mod 360 degrees: -e/180 if e < 180, else (360 - e)/180.
    """
    err = np.mod(np.degrees(heading) - np.degrees(target), 360.0)
    return np.where(err < 180.0, -err / 180.0, (360.0 - err) / 180.0)


def _angles(obs: np.ndarray, n_basic: int) -> tuple[np.ndarray, np.ndarray]:
    """Heading and goal bearing (radians, clockwise from north) from the observation."""
    bearing = np.arctan2(obs[:, n_basic + 1], obs[:, n_basic + 2])
    heading = np.arctan2(obs[:, n_basic + 3], obs[:, n_basic + 4])
    return heading, bearing


class RulePrior:
    """Shared rules: obstacle avoidance, proportional steering, constant-speed throttle.

    Subclasses choose the target bearing.

    Args:
        params: the simulator's parameters (for the observation's scales).
        sigma_h: the prior's spread (a standard deviation unless ``sigma_is_variance``).
        sigma_is_variance: read ``sigma_h`` as a variance (the released code's reading).
    """

    name = "rule"

    def __init__(self, params: NavParams, sigma_h: float = 0.4, sigma_is_variance: bool = False):
        self.params = params
        self.std = prior_std(sigma_h, sigma_is_variance)

    def target_bearing(self, obs: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        """Bearing to steer toward, (N,) radians."""
        raise NotImplementedError

    def __call__(self, obs: np.ndarray, episode_start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation of the prior, each (N, 2).

        Args:
            obs: (N, obs_dim) observations.
            episode_start: (N,) bool, True where ``obs`` is the first of an episode.
        """
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != self.params.obs_dim:
            raise ValueError(f"obs must have shape (N, {self.params.obs_dim}), got {obs.shape}")
        episode_start = np.broadcast_to(np.asarray(episode_start, dtype=bool), obs.shape[:1])
        n_basic = self.params.num_basic_rays
        heading, _ = _angles(obs, n_basic)
        steer = steer_to_target(heading, self.target_bearing(obs, episode_start))
        basic = obs[:, :n_basic]
        near = basic.min(axis=1) < AVOID_READING
        # The nearest obstacle on the left half (or dead ahead) -> turn right, else left.
        turn_right = np.argmin(basic, axis=1) <= (n_basic - 1) // 2
        steer = np.where(near, np.where(turn_right, AVOID_STEER, -AVOID_STEER), steer)
        speed = (obs[:, n_basic + 5] / 2.0 + 0.5) * self.params.max_speed_mps
        throttle = np.clip(PRIOR_SPEED_MPS - speed, -THROTTLE_LIMIT, THROTTLE_LIMIT)
        mean = np.stack((steer, throttle), axis=1)
        return mean, np.full_like(mean, self.std)


class SenAvoPrior(RulePrior):
    """SenAvo-Pri: steer straight at the goal, avoiding what the range finders see."""

    name = "senavo"

    def target_bearing(self, obs: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        """The goal bearing."""
        return _angles(obs, self.params.num_basic_rays)[1]


@dataclass(frozen=True)
class NaiveLegs:
    """Naive-Pri's leg rule: start tolerance and its shrink per switch, metres."""

    tolerance_m: float = 50.0
    shrink_m: float = 5.0


class NaivePrior(RulePrior):
    """Naive-Pri: an axis-aligned two-leg route (Sec. I of the paper).

    "Heading north while avoiding obstacles until the target is on the east, then heading
    east": fly due north or south (whichever reduces the north-south offset) until that
    offset is within a tolerance, then due east or west; switch back when the offset grows
    past its tolerance again. The rule is the released code's, with the legs in the
    paper's order (SPEC section 3). Each axis has a tolerance, 50 m at every episode start:

    1. |north offset| > tol_ns: north-south leg.
    2. else |east offset| > tol_ew: east-west leg; entering it from the north-south leg
       shrinks tol_ew by 5 m.
    3. else (inside the tolerance box, goal not reached): north-south leg; entering it from
       the east-west leg shrinks tol_ns by 5 m.

    Inside the box the route zig-zags with shrinking tolerances until it meets the goal.
    """

    name = "naive"

    def __init__(
        self,
        params: NavParams,
        sigma_h: float = 0.4,
        sigma_is_variance: bool = False,
        legs: NaiveLegs = NaiveLegs(),
    ):
        super().__init__(params, sigma_h, sigma_is_variance)
        self.legs = legs
        self.east_leg = np.zeros(0, dtype=bool)
        self.tol_ns_m = np.zeros(0)
        self.tol_ew_m = np.zeros(0)

    def target_bearing(self, obs: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        """Due north/south or due east/west, by the leg rule above."""
        n = obs.shape[0]
        if self.east_leg.shape != (n,):
            self.east_leg = np.zeros(n, dtype=bool)
            self.tol_ns_m = np.zeros(n)
            self.tol_ew_m = np.zeros(n)
            episode_start = np.ones(n, dtype=bool)
        self.east_leg[episode_start] = False
        self.tol_ns_m[episode_start] = self.legs.tolerance_m
        self.tol_ew_m[episode_start] = self.legs.tolerance_m

        n_basic = self.params.num_basic_rays
        dist = (obs[:, n_basic] / 2.0 + 0.5) * self.params.distance_scale_m
        east = dist * obs[:, n_basic + 1]
        north = dist * obs[:, n_basic + 2]
        far_ns = np.abs(north) > self.tol_ns_m
        far_ew = np.abs(east) > self.tol_ew_m
        to_east_leg = ~far_ns & far_ew
        in_box = ~far_ns & ~far_ew
        self.tol_ew_m -= np.where(to_east_leg & ~self.east_leg, self.legs.shrink_m, 0.0)
        self.tol_ns_m -= np.where(in_box & self.east_leg, self.legs.shrink_m, 0.0)
        self.east_leg = to_east_leg

        north_south = np.where(north >= 0.0, 0.0, np.pi)
        east_west = np.where(east >= 0.0, 0.5 * np.pi, 1.5 * np.pi)
        return np.where(self.east_leg, east_west, north_south)


PRIORS: dict[str, type[RulePrior]] = {"senavo": SenAvoPrior, "naive": NaivePrior}


def make_prior(
    name: str, params: NavParams, sigma_h: float = 0.4, sigma_is_variance: bool = False
) -> RulePrior:
    """The prior called ``name`` (``senavo`` or ``naive``).

    Raises:
        ValueError: for an unknown name, listing the valid ones.
    """
    if name not in PRIORS:
        raise ValueError(f"unknown prior {name!r}; valid priors: {sorted(PRIORS)}")
    return PRIORS[name](params, sigma_h, sigma_is_variance)
