"""The non-expert helpers (SPEC section 3): SenAvo-Pri and Naive-Pri, batched over envs.

Each prior reads only the observation (plus the simulator's fixed scales) and returns a
diagonal Gaussian per action dimension (steer, throttle): its mean and its standard
deviation, as arrays of the observation's engine (numpy or torch, any device: the rules
are written against the array API standard, as the simulator is).

Call a prior exactly once per env step, passing which envs just started an
episode: Naive-Pri keeps a per-env leg state that advances on every call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from lwh.engine import device_of, namespace, to_numpy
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


_DEGREES = 180.0 / np.pi


def steer_to_target(heading: Any, target: Any) -> Any:
    """Proportional steer toward ``target`` (radians, clockwise from north), in [-1, 1].

    With e = (heading - target) mod 360 degrees: -e/180 if e < 180, else (360 - e)/180.
    """
    xp = namespace(heading)
    err = xp.remainder(heading * _DEGREES - target * _DEGREES, 360.0)
    return xp.where(err < 180.0, -err / 180.0, (360.0 - err) / 180.0)


def _angles(obs: Any, n_basic: int) -> tuple[Any, Any]:
    """Heading and goal bearing (radians, clockwise from north) from the observation."""
    xp = namespace(obs)
    bearing = xp.atan2(obs[:, n_basic + 1], obs[:, n_basic + 2])
    heading = xp.atan2(obs[:, n_basic + 3], obs[:, n_basic + 4])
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

    def target_bearing(self, obs: Any, episode_start: Any) -> Any:
        """Bearing to steer toward, (N,) radians."""
        raise NotImplementedError

    def state_dict(self) -> dict[str, np.ndarray]:
        """The per-env state the rules carry between calls (none for a memoryless prior)."""
        return {}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore a :meth:`state_dict`."""

    def __call__(self, obs: Any, episode_start: Any) -> tuple[Any, Any]:
        """Mean and standard deviation of the prior, each (N, 2), float64 arrays of the
        observation's engine.

        Args:
            obs: (N, obs_dim) observations (numpy array, or a tensor of any device).
            episode_start: (N,) bool, True where ``obs`` is the first of an episode.
        """
        if not hasattr(obs, "device"):
            obs = np.asarray(obs)
        xp = namespace(obs)
        obs = xp.astype(obs, xp.float64)
        if obs.ndim != 2 or obs.shape[1] != self.params.obs_dim:
            raise ValueError(f"obs must have shape (N, {self.params.obs_dim}), got {tuple(obs.shape)}")
        device = device_of(obs)
        start = episode_start if hasattr(episode_start, "device") else np.asarray(episode_start, dtype=bool)
        episode_start = xp.broadcast_to(xp.asarray(start, dtype=xp.bool, device=device), obs.shape[:1])
        n_basic = self.params.num_basic_rays
        heading, _ = _angles(obs, n_basic)
        steer = steer_to_target(heading, self.target_bearing(obs, episode_start))
        basic = obs[:, :n_basic]
        near = xp.min(basic, axis=1) < AVOID_READING
        # The nearest obstacle on the left half (or dead ahead) -> turn right, else left.
        turn_right = xp.argmin(basic, axis=1) <= (n_basic - 1) // 2
        steer = xp.where(near, xp.where(turn_right, AVOID_STEER, -AVOID_STEER), steer)
        speed = (obs[:, n_basic + 5] / 2.0 + 0.5) * self.params.max_speed_mps
        throttle = xp.clip(PRIOR_SPEED_MPS - speed, -THROTTLE_LIMIT, THROTTLE_LIMIT)
        mean = xp.stack((steer, throttle), axis=1)
        return mean, xp.full(mean.shape, self.std, dtype=xp.float64, device=device)


class SenAvoPrior(RulePrior):
    """SenAvo-Pri: steer straight at the goal, avoiding what the range finders see."""

    name = "senavo"

    def target_bearing(self, obs: Any, episode_start: Any) -> Any:
        """The goal bearing."""
        return _angles(obs, self.params.num_basic_rays)[1]


@dataclass(frozen=True)
class NaiveLegs:
    """Naive-Pri's leg rule and the switches back to the released code's variant.

    Attributes:
        tolerance_m: start tolerance of each axis, metres.
        shrink_m: shrink of a tolerance at a switch, metres.
        first_leg: ``"north_south"`` (the paper's Sec. I order, default) or
            ``"east_west"`` (the released code's order).
        reset_each_episode: reset legs and tolerances at every episode start (default);
            False keeps them across episodes, as the released code does.
        map_size_m: side of the map used to turn observation index 9 back into metres;
            None (default) uses the simulator's own ``period * num_cells``; the released
            code assumes 3000.
    """

    tolerance_m: float = 50.0
    shrink_m: float = 5.0
    first_leg: str = "north_south"
    reset_each_episode: bool = True
    map_size_m: float | None = None

    def __post_init__(self) -> None:
        if self.first_leg not in ("north_south", "east_west"):
            raise ValueError(f"first_leg must be 'north_south' or 'east_west', got {self.first_leg!r}")
        if self.map_size_m is not None and not self.map_size_m > 0:
            raise ValueError(f"map_size_m must be positive or None, got {self.map_size_m!r}")

    @classmethod
    def released(cls) -> NaiveLegs:
        """The released LwH code's variant."""
        return cls(first_leg="east_west", reset_each_episode=False, map_size_m=3000.0)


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
    With ``legs.first_leg="east_west"`` the two axes swap roles (the released code).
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

    def state_dict(self) -> dict[str, np.ndarray]:
        """Each env's current leg and tolerances (numpy copies, whatever the engine)."""
        return {
            "east_leg": to_numpy(self.east_leg).copy(),
            "tol_ns_m": to_numpy(self.tol_ns_m).copy(),
            "tol_ew_m": to_numpy(self.tol_ew_m).copy(),
        }

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore a :meth:`state_dict` (onto the engine of the next observations)."""
        self.east_leg = np.array(state["east_leg"], dtype=bool)
        self.tol_ns_m = np.array(state["tol_ns_m"], dtype=np.float64)
        self.tol_ew_m = np.array(state["tol_ew_m"], dtype=np.float64)

    def target_bearing(self, obs: Any, episode_start: Any) -> Any:
        """Due north/south or due east/west, by the leg rule above."""
        xp = namespace(obs)
        device = device_of(obs)
        n = obs.shape[0]
        legs = self.legs
        if tuple(self.east_leg.shape) != (n,):
            self.east_leg = xp.zeros(n, dtype=xp.bool, device=device)
            self.tol_ns_m = xp.zeros(n, dtype=xp.float64, device=device)
            self.tol_ew_m = xp.zeros(n, dtype=xp.float64, device=device)
            episode_start = xp.ones(n, dtype=xp.bool, device=device)
        elif not legs.reset_each_episode:
            episode_start = xp.zeros(n, dtype=xp.bool, device=device)
        if namespace(self.east_leg) is not xp:  # restored from a checkpoint: onto this engine
            self.east_leg, self.tol_ns_m, self.tol_ew_m = (
                xp.asarray(v, device=device) for v in (self.east_leg, self.tol_ns_m, self.tol_ew_m)
            )
        first_is_ns = legs.first_leg == "north_south"
        self.east_leg = xp.where(episode_start, not first_is_ns, self.east_leg)
        self.tol_ns_m = xp.where(episode_start, legs.tolerance_m, self.tol_ns_m)
        self.tol_ew_m = xp.where(episode_start, legs.tolerance_m, self.tol_ew_m)

        n_basic = self.params.num_basic_rays
        scale = self.params.distance_scale_m
        if legs.map_size_m is not None:
            scale = math.sqrt(2.0) * legs.map_size_m
        dist = (obs[:, n_basic] / 2.0 + 0.5) * scale
        east = dist * obs[:, n_basic + 1]
        north = dist * obs[:, n_basic + 2]
        if first_is_ns:
            first_off, second_off = north, east
            tol_first, tol_second, on_second = self.tol_ns_m, self.tol_ew_m, self.east_leg
        else:
            first_off, second_off = east, north
            tol_first, tol_second, on_second = self.tol_ew_m, self.tol_ns_m, ~self.east_leg
        far_first = xp.abs(first_off) > tol_first
        far_second = xp.abs(second_off) > tol_second
        to_second = ~far_first & far_second
        in_box = ~far_first & ~far_second
        tol_second = tol_second - xp.where(to_second & ~on_second, legs.shrink_m, 0.0)
        tol_first = tol_first - xp.where(in_box & on_second, legs.shrink_m, 0.0)
        if first_is_ns:
            self.tol_ns_m, self.tol_ew_m = tol_first, tol_second
        else:
            self.tol_ew_m, self.tol_ns_m = tol_first, tol_second
        self.east_leg = to_second if first_is_ns else ~to_second

        north_south = xp.where(north >= 0.0, 0.0, np.pi)
        east_west = xp.where(east >= 0.0, 0.5 * np.pi, 1.5 * np.pi)
        return xp.where(self.east_leg, east_west, north_south)


PRIORS: dict[str, type[RulePrior]] = {"senavo": SenAvoPrior, "naive": NaivePrior}


def make_prior(
    name: str,
    params: NavParams,
    sigma_h: float = 0.4,
    sigma_is_variance: bool = False,
    naive_legs: NaiveLegs | None = None,
) -> RulePrior:
    """The prior called ``name`` (``senavo`` or ``naive``).

    Raises:
        ValueError: for an unknown name, listing the valid ones.
    """
    if name not in PRIORS:
        raise ValueError(f"unknown prior {name!r}; valid priors: {sorted(PRIORS)}")
    if name == "naive":
        return NaivePrior(params, sigma_h, sigma_is_variance, naive_legs or NaiveLegs())
    return PRIORS[name](params, sigma_h, sigma_is_variance)
