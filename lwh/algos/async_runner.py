"""Asynchronous runner: the paper's A3C. J worker processes, each with its own env, a
shared model and a shared Adam (state and step counter in shared memory); each worker
pulls the shared weights, collects up to t_max steps, and applies its own gradient.

The main process evaluates, logs and checkpoints the shared model while workers run; the
loss and the behaviour policy are the same code as the synchronous runner's. Runs are not
bit-reproducible (the interleaving of workers is up to the OS); a resumed run restores the
model, the optimizer and the step counter, and restarts the workers' envs.
"""

from __future__ import annotations

import queue
from typing import Any

import numpy as np
import torch
import torch.multiprocessing as mp
from gymnasium.vector import AutoresetMode

from lwh.algos.lwh import (
    ActorCritic,
    LwHConfig,
    Segment,
    lwh_loss,
    numpy_forward,
    numpy_weights,
    prior_variance_scale,
    segment_targets,
)
from lwh.algos.sync_runner import EpisodeWindow, env_base_seed
from lwh.envs.params import NavParams
from lwh.envs.vector_env import UavNavVectorEnv
from lwh.priors import NaiveLegs, make_prior


class SharedAdam(torch.optim.Adam):
    """Adam whose per-parameter state lives in shared memory, created up front."""

    def __init__(self, params: Any, lr: float, amsgrad: bool):
        super().__init__(params, lr=lr, amsgrad=amsgrad, foreach=False)
        for group in self.param_groups:
            for p in group["params"]:
                state = self.state[p]
                state["step"] = torch.zeros((), dtype=torch.float32).share_memory_()
                state["exp_avg"] = torch.zeros_like(p).share_memory_()
                state["exp_avg_sq"] = torch.zeros_like(p).share_memory_()
                if amsgrad:
                    state["max_exp_avg_sq"] = torch.zeros_like(p).share_memory_()

    def load_shared_state(self, state_dict: dict[str, Any]) -> None:
        """Load a saved optimizer state into the shared tensors, in place."""
        saved = state_dict["state"]
        params = [p for g in self.param_groups for p in g["params"]]
        for idx, p in enumerate(params):
            for key, tensor in self.state[p].items():
                tensor.copy_(saved[idx][key])


def _worker(
    rank: int,
    cfg: LwHConfig,
    params: NavParams,
    reward: str,
    prior_name: str,
    naive_legs: NaiveLegs | None,
    seed: int,
    num_workers: int,
    shared: ActorCritic,
    optimizer: SharedAdam,
    counter: Any,
    stop: Any,
    reports: Any,
) -> None:
    torch.set_num_threads(1)
    local = ActorCritic(params.obs_dim)
    env = UavNavVectorEnv(1, preset=params, reward=reward, autoreset_mode=AutoresetMode.SAME_STEP)
    obs, _ = env.reset(seed=env_base_seed(seed) + rank)
    prior = (
        make_prior(prior_name, params, cfg.sigma_h, cfg.sigma_is_variance, naive_legs)
        if cfg.use_prior
        else None
    )
    noise = np.random.default_rng(np.random.SeedSequence([seed, 0xA5C, rank]))
    start = np.ones(1, dtype=bool)
    running_return = 0.0
    while not stop.is_set():
        local.load_state_dict(shared.state_dict())
        weights = numpy_weights(local)
        rows: list[tuple] = []
        for _ in range(cfg.t_max):
            value, mu, var = numpy_forward(weights, obs)
            pmu = pvar = np.zeros((1, 2), dtype=np.float32)
            if prior is not None:
                mu_h, std_h = prior(obs, start)
                # decay_clock="worker": this worker's steps; "global": the shared counter.
                scale = prior_variance_scale(cfg, counter.value, num_workers)
                pmu, pvar = mu_h, std_h * std_h * scale
                total = var + pvar
                mu, var = (var * pmu + pvar * mu) / total, pvar * var / total
            action = mu + np.sqrt(var) * noise.standard_normal(mu.shape)
            next_obs, r, term, trunc, info = env.step(action)
            with counter.get_lock():
                counter.value += 1
            boot = 0.0
            if trunc[0]:
                boot = float(numpy_forward(weights, info["final_obs"])[0][0])
            rows.append((obs[0], action[0], pmu[0], pvar[0], r[0], value[0], bool(term[0] or trunc[0]), boot))
            running_return += float(r[0])
            start = term | trunc
            obs = next_obs
            if start[0]:
                reports.put(("episode", running_return, bool(info["success"][0])))
                running_return = 0.0
                break  # A3C: the segment ends with the episode
        last_value = float(numpy_forward(weights, obs)[0][0])
        o, a, m, v, rew, val, end, boot = (np.array(x) for x in zip(*rows, strict=True))
        values = torch.tensor(val, dtype=torch.float32)[:, None]
        nxt = np.append(val[1:], last_value)
        nxt = np.where(end, boot, nxt)
        adv, ret = segment_targets(
            torch.tensor(rew, dtype=torch.float32)[:, None],
            values,
            torch.tensor(nxt, dtype=torch.float32)[:, None],
            torch.tensor(end)[:, None],
            cfg,
        )
        seg = Segment(
            torch.tensor(o, dtype=torch.float32)[:, None],
            torch.tensor(a, dtype=torch.float32)[:, None],
            torch.tensor(m, dtype=torch.float32)[:, None] if prior is not None else None,
            torch.tensor(v, dtype=torch.float32)[:, None] if prior is not None else None,
            adv,
            ret,
        )
        loss, info_loss = lwh_loss(local, seg, cfg)
        local.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.max_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(local.parameters(), cfg.max_grad_norm)
        for sp, lp in zip(shared.parameters(), local.parameters(), strict=True):
            sp._grad = lp.grad
        optimizer.step()
        reports.put(("loss", info_loss))


class AsyncRunner:
    """J asynchronous A3C workers behind the synchronous runner's interface."""

    def __init__(
        self,
        cfg: LwHConfig,
        params: NavParams,
        reward: str,
        prior: str,
        num_envs: int,
        seed: int,
        naive_legs: NaiveLegs | None = None,
    ):
        self.cfg, self.params, self.reward, self.prior_name = cfg, params, reward, prior
        self.num_envs, self.seed, self.naive_legs = num_envs, seed, naive_legs
        torch.manual_seed(seed)
        self.model = ActorCritic(params.obs_dim)
        self.model.share_memory()
        self.optimizer = SharedAdam(self.model.parameters(), cfg.lr, cfg.amsgrad)
        self._ctx = mp.get_context("spawn")
        self._counter = self._ctx.Value("q", 0)
        self._stop = self._ctx.Event()
        self._reports = self._ctx.Queue()
        self._procs: list[Any] = []
        self.window = EpisodeWindow(1)
        self._base_steps = 0

    @property
    def global_steps(self) -> int:
        """Env steps taken by all workers."""
        return int(self._counter.value)

    def prior_std(self) -> float:
        """The prior's current standard deviation (0 without a prior)."""
        if not self.cfg.use_prior:
            return 0.0
        base = self.cfg.sigma_h**0.5 if self.cfg.sigma_is_variance else self.cfg.sigma_h
        return base * float(np.sqrt(prior_variance_scale(self.cfg, self.global_steps, self.num_envs)))

    def _start(self) -> None:
        for rank in range(self.num_envs):
            args = (
                rank, self.cfg, self.params, self.reward, self.prior_name, self.naive_legs, self.seed,
                self.num_envs, self.model, self.optimizer, self._counter, self._stop, self._reports,
            )  # fmt: skip
            proc = self._ctx.Process(target=_worker, args=args, daemon=True)
            proc.start()
            self._procs.append(proc)

    def iterate(self) -> dict[str, float]:
        """Wait for about one synchronous rollout's worth of steps; return the workers' losses."""
        if not self._procs:
            self._start()
        target = self.global_steps + self.num_envs * self.cfg.t_max
        losses: list[dict[str, float]] = []
        while self.global_steps < target:
            if not any(p.is_alive() for p in self._procs):
                raise RuntimeError("all async workers died; see their output above")
            try:
                item = self._reports.get(timeout=0.05)
            except queue.Empty:
                continue
            self._handle(item, losses)
        while True:
            try:
                self._handle(self._reports.get_nowait(), losses)
            except queue.Empty:
                break
        if not losses:
            return {"loss/policy": float("nan"), "loss/value": float("nan"), "loss/entropy": float("nan")}
        return {k: float(np.mean([x[k] for x in losses])) for k in losses[0]}

    def _handle(self, item: tuple, losses: list[dict[str, float]]) -> None:
        if item[0] == "loss":
            losses.append(item[1])
        else:
            self.window.returns.append(item[1])
            self.window.successes.append(item[2])

    def close(self) -> None:
        """Stop and join the workers."""
        self._stop.set()
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
        self._procs = []

    def state_dict(self) -> dict[str, Any]:
        """Model, optimizer and step counter (workers' envs restart on resume)."""
        return {
            "model": {k: v.clone() for k, v in self.model.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            "global_steps": self.global_steps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` snapshot before the workers start."""
        with torch.no_grad():
            for k, v in self.model.state_dict().items():
                v.copy_(state["model"][k])
        self.optimizer.load_shared_state(state["optimizer"])
        self._counter.value = int(state["global_steps"])
