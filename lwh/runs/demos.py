"""Demonstrations from the priors (SPEC section 5): transitions of a prior acting in the
vector env, its noise and its failures included, stored once and reused.

A demonstration set is identified by everything that produced it (:class:`DemoSpec`: env
preset and overrides, reward, prior and its settings, seed, number of transitions and envs);
its file name carries a hash of that, and the file carries a SHA-256 digest of its arrays.
Loading checks both: a truncated or corrupt file is detected, never half-read, and a file
made for another env, preset or observation size is refused with the mismatch named.
``python -m lwh.demos`` (``lwh/demos.py``) makes and inspects them from the command line.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from lwh.envs.gym_task import GymTask
from lwh.envs.params import PRESETS, make_params
from lwh.envs.vector_env import UavNavVectorEnv
from lwh.priors import GYM_PRIORS, PRIORS, NaiveLegs, make_gym_prior, make_prior

#: Bumped when the file layout changes (older files are then regenerated).
FORMAT = 1
#: The arrays of a demonstration set, in file order.
ARRAYS = ("obs", "action", "reward", "next_obs", "terminated", "truncated", "episode")


class DemoError(ValueError):
    """A demonstration file is unreadable, corrupt or made for another setting."""


def default_cache_dir() -> Path:
    """``$LWH_DEMO_CACHE``, else ``~/.cache/lwh/demos``."""
    return Path(os.environ.get("LWH_DEMO_CACHE", Path.home() / ".cache" / "lwh" / "demos"))


@dataclass(frozen=True)
class DemoSpec:
    """Everything that determines a demonstration set."""

    prior: str
    sigma_h: float = 0.4
    sigma_is_variance: bool = False
    naive_legs: NaiveLegs = field(default_factory=NaiveLegs)
    env_preset: str = "paper"
    env_overrides: tuple[tuple[str, Any], ...] = ()
    reward: str = "sparse"
    seed: int = 0
    transitions: int = 1_000_000
    num_envs: int = 64

    def __post_init__(self) -> None:
        if self.prior not in PRIORS and self.prior not in GYM_PRIORS:
            choices = sorted([*PRIORS, *GYM_PRIORS])
            raise ValueError(f"prior={self.prior!r} has no demonstrations; choose one of {choices}")
        if self.transitions < 1:
            raise ValueError(f"transitions={self.transitions!r} must be >= 1")
        if self.num_envs < 1:
            raise ValueError(f"num_envs={self.num_envs!r} must be >= 1")
        if self.env_preset not in PRESETS and self.env_preset != "gym":
            raise ValueError(
                f"env={self.env_preset!r} is not a preset; choose one of {sorted([*PRESETS, 'gym'])}"
            )
        if self.env_preset == "gym" and "id" not in dict(self.env_overrides):
            raise ValueError("demonstrations on env=gym need the task's id in env_overrides")

    @property
    def task(self) -> GymTask | None:
        """The gymnasium task (env_preset ``gym``), else None."""
        return GymTask(dict(self.env_overrides)["id"]) if self.env_preset == "gym" else None

    def make_env_and_prior(self) -> tuple[Any, Any, int, int]:
        """A vector env of ``num_envs`` envs, the prior, and the observation and action sizes."""
        task = self.task
        if task is not None:
            prior = make_gym_prior(self.prior, task.id, self.sigma_h, self.sigma_is_variance)
            return task.make_vector(self.num_envs), prior, task.obs_dim, task.act_dim
        params = make_params(self.env_preset, **dict(self.env_overrides))
        prior = make_prior(self.prior, params, self.sigma_h, self.sigma_is_variance, self.naive_legs)
        env = UavNavVectorEnv(
            self.num_envs, preset=params, reward=self.reward, autoreset_mode=AutoresetMode.SAME_STEP
        )
        return env, prior, params.obs_dim, 2

    def as_dict(self) -> dict[str, Any]:
        """The spec as plain values (stored in the file and hashed into its name)."""
        out = dataclasses.asdict(self)
        out["env_overrides"] = {k: v for k, v in self.env_overrides}
        out["format"] = FORMAT
        task = self.task
        out["obs_dim"] = (
            task.obs_dim
            if task is not None
            else make_params(self.env_preset, **dict(self.env_overrides)).obs_dim
        )
        return out

    def key(self) -> str:
        """A short hash of :meth:`as_dict`."""
        text = json.dumps(self.as_dict(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def filename(self) -> str:
        """The cache file's name."""
        return f"{self.prior}-{self.env_preset}-s{self.seed}-n{self.transitions}-{self.key()}.npz"


@dataclass
class Demos:
    """Transitions in the order they were collected (all envs at each step).

    ``next_obs`` is the observation after the action, the episode's final observation where
    it ended (``terminated``: a true terminal; ``truncated``: the time limit). ``episode``
    numbers the episodes in the order they started.
    """

    spec: DemoSpec
    arrays: dict[str, np.ndarray]
    digest: str

    @property
    def size(self) -> int:
        """Number of transitions."""
        return int(self.arrays["reward"].shape[0])

    def summary(self) -> dict[str, Any]:
        """Counts and rates of the episodes that ended."""
        ended = self.arrays["terminated"] | self.arrays["truncated"]
        success = self.arrays["reward"][ended] > 0
        return {
            "transitions": self.size,
            "episodes_ended": int(ended.sum()),
            "success_rate_of_ended": float(success.mean()) if ended.any() else 0.0,
            "digest": self.digest,
        }


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in ARRAYS:
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def generate(spec: DemoSpec) -> Demos:
    """Run the prior (mean plus its Gaussian noise, as the behaviour of Sec. IV-B) for
    ``spec.transitions`` env steps over ``spec.num_envs`` envs."""
    env, prior, obs_dim, act_dim = spec.make_env_and_prior()
    n = spec.num_envs
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 0xDE30]))
    obs, _ = env.reset(seed=int(np.random.SeedSequence([spec.seed, 0xDE31]).generate_state(1)[0]))
    steps = -(-spec.transitions // n)
    out = {
        "obs": np.empty((steps, n, obs_dim), np.float32),
        "action": np.empty((steps, n, act_dim), np.float32),
        "reward": np.empty((steps, n), np.float32),
        "next_obs": np.empty((steps, n, obs_dim), np.float32),
        "terminated": np.empty((steps, n), bool),
        "truncated": np.empty((steps, n), bool),
        "episode": np.empty((steps, n), np.int64),
    }
    episode = np.arange(n)
    next_episode = n
    start = np.ones(n, dtype=bool)
    for t in range(steps):
        mean, std = prior(obs, start)
        action = np.clip(mean + std * rng.standard_normal(mean.shape), -1.0, 1.0)  # as executed
        out["obs"][t], out["action"][t], out["episode"][t] = obs, action, episode
        obs, reward, terminated, truncated, info = env.step(action)
        done = terminated | truncated
        nxt = obs.copy()
        if done.any():
            nxt[done] = info["final_obs"][done]
            episode = episode.copy()
            episode[done] = np.arange(next_episode, next_episode + int(done.sum()))
            next_episode += int(done.sum())
        out["reward"][t], out["next_obs"][t] = reward, nxt
        out["terminated"][t], out["truncated"][t] = terminated, truncated
        start = done
    arrays = {k: v.reshape(steps * n, *v.shape[2:])[: spec.transitions] for k, v in out.items()}
    return Demos(spec, arrays, _digest(arrays))


def save(demos: Demos, path: Path) -> Path:
    """Write atomically (temporary file, then rename), compressed, with spec and digest."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = json.dumps({"spec": demos.spec.as_dict(), "digest": demos.digest}, default=str)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".demos-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, meta=np.array(meta), **demos.arrays)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load(path: Path, spec: DemoSpec | None = None) -> Demos:
    """Read and verify a demonstration file.

    Raises:
        DemoError: the file is unreadable or truncated, its digest does not match its
            arrays, or (with ``spec``) it was made for another setting (the first
            differing field is named).
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            arrays = {name: f[name] for name in ARRAYS}
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise DemoError(f"demonstration file {path} is unreadable or truncated ({err})") from None
    if _digest(arrays) != meta.get("digest"):
        raise DemoError(f"demonstration file {path} is corrupt: its arrays do not match its digest")
    saved = meta["spec"]
    if spec is not None:
        wanted = spec.as_dict()
        for key in sorted(wanted):
            if json.dumps(saved.get(key), default=str) != json.dumps(wanted[key], default=str):
                raise DemoError(
                    f"demonstration file {path} was made for {key}={saved.get(key)!r}, not {wanted[key]!r}"
                )
    else:
        spec = _spec_from_dict(saved)
    return Demos(spec, arrays, meta["digest"])


def _spec_from_dict(d: dict[str, Any]) -> DemoSpec:
    fields = {f.name for f in dataclasses.fields(DemoSpec)}
    kwargs = {k: v for k, v in d.items() if k in fields}
    kwargs["naive_legs"] = NaiveLegs(**kwargs["naive_legs"])
    kwargs["env_overrides"] = tuple(sorted(kwargs["env_overrides"].items()))
    return DemoSpec(**kwargs)


def ensure(spec: DemoSpec, cache_dir: Path | None = None, log: Any = None) -> tuple[Demos, Path]:
    """The demonstrations of ``spec`` from the cache, generated (and stored) if missing;
    a corrupt cached file is replaced."""
    path = Path(cache_dir or default_cache_dir()) / spec.filename()
    if path.is_file():
        try:
            return load(path, spec), path
        except DemoError as err:
            if log is not None:
                log.warning("%s; generating it again", err)
    demos = generate(spec)
    return demos, save(demos, path)
