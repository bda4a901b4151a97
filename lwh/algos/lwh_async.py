"""Asynchronous LwH/A3C runner: the paper's literal A3C. J worker processes, each with its
own env and a local copy of the network; the parameters and Adam's moments live in shared
memory. Each worker copies the shared weights, collects up to t_max steps (its segment ends
with its episode), computes its gradient at the weights it collected with, and applies it
to the shared parameters with the shared Adam (Hogwild-style, as the released code).

Collection, network, loss and gradient are the synchronous runner's: ``onpolicy.Collector``,
and with ``algo.learner=autograd`` the network module and loss function of
``lwh.algos.learner`` (eager, each worker's gradient ``torch.func.grad`` of its segment's
loss), with ``handwritten`` ``lwh.algos.handwritten.lwh_loss_grad`` and ``ActorCritic.backward``. Runs are
not bit-reproducible (the interleaving of workers is up to the OS); a resumed run restores
the parameters, the optimizer and the step counter, and restarts the workers' envs.
"""

from __future__ import annotations

import os
import queue
import time
from typing import Any

import numpy as np
import torch
import torch.multiprocessing as mp
from threadpoolctl import threadpool_limits

from lwh.algos.actor_critic import ActorCritic
from lwh.algos.adam import FlatAdam
from lwh.algos.handwritten import lwh_loss_grad
from lwh.algos.learner import AutogradLearner, batch_dict
from lwh.algos.lwh import LwHConfig, decayed_prior_std, loss_of, network, prior_variance_scale, segment_major
from lwh.algos.network import ParamLayout, initial_rows
from lwh.algos.onpolicy import Collector, env_base_seed
from lwh.algos.registry import seed_stream
from lwh.priors import prior_std
from lwh.runs.context import RunContext
from lwh.runs.rollout import BatchPolicy

#: Seconds ``close`` waits for the workers to finish their segment and exit.
CLOSE_TIMEOUT_S = 5.0


def _worker(
    rank: int,
    cfg: LwHConfig,
    ctx: RunContext,
    shared_flat: torch.Tensor,
    shared_state: dict[str, torch.Tensor],
    counter: Any,
    stop: Any,
    reports: Any,
) -> None:
    torch.set_num_threads(1)
    threadpool_limits(1)  # spawned children do not inherit the parent's BLAS limit
    parent = os.getppid()
    shared = shared_flat.numpy()
    opt = FlatAdam(shared_flat, cfg.lr, cfg.amsgrad, cfg.max_grad_norm, state=shared_state)
    autograd = cfg.learner == "autograd"
    if autograd:
        local: Any = _learner(cfg, ctx, shared_flat.clone())
        coef = local.coefs(cfg.entropy_coef)
    else:
        local = ActorCritic(ctx.obs_dim, ctx.act_dim, rng=np.random.default_rng(0))
    prior = ctx.make_prior() if cfg.use_prior else None
    var0 = prior_std(ctx.sigma_h, ctx.sigma_is_variance) ** 2 if cfg.use_prior else 0.0
    collector = Collector(
        ctx,
        1,
        prior,
        np.array([var0]),
        # decay_clock="worker": t = T / J from the shared counter, as the sync runner.
        lambda k: np.array([prior_variance_scale(cfg, ctx.beta, counter.get_obj().value + k, ctx.num_envs)]),
        [seed_stream(ctx.seed, 0xA5C, rank)],
        [env_base_seed(ctx.seed) + rank],
    )
    window = collector.windows[0]
    while not stop.is_set() and os.getppid() == parent:  # a parent killed with -9 leaves no stop
        np.copyto(local.flat.numpy() if autograd else local.flat, shared)  # pull the shared weights
        rollout = collector.collect(local, cfg.t_max, stop_at_episode_end=True)
        with counter.get_lock():  # only increments take the lock
            counter.get_obj().value += rollout.rewards.size
        batch = segment_major(rollout, cfg)
        if autograd:
            grad, info = local.grads(batch_dict(batch), coef)
        else:
            cache = local.forward_train(batch.obs)
            d_out, info = lwh_loss_grad(cache.out, batch, cfg)
            grad = local.backward(cache, d_out, 1)[0]
        opt.step(grad)  # the local gradient, on the shared weights
        reports.put(("loss", {k: float(v[0]) for k, v in info.items()}))
        if window.returns:
            reports.put(("episodes", window.returns, window.successes))
            window.returns, window.successes = [], []
    if os.getppid() != parent:
        reports.cancel_join_thread()  # nobody will read them: exit without flushing


def _learner(cfg: LwHConfig, ctx: RunContext, rows: Any, shared: bool = False) -> AutogradLearner:
    """One member's autograd learner on ``rows`` (1, R), eager and unpadded."""
    return AutogradLearner(
        network(cfg, ctx), rows, loss_of(cfg), cfg.lr, cfg.amsgrad, cfg.max_grad_norm,
        exact_alone=False, shared=shared,
    )  # fmt: skip


class AsyncLwHRunner:
    """J asynchronous A3C workers of one run (a :class:`~lwh.algos.registry.SoloRunner`;
    ``Lockstep`` makes the population interface of it)."""

    def __init__(self, cfg: LwHConfig, ctx: RunContext):
        self.cfg, self.ctx = cfg, ctx
        rng = seed_stream(ctx.seed, 0x1417)
        #: The autograd learner on the shared parameters (``algo.learner=autograd``), else
        #: None and ``net`` is the hand-derived network on them.
        self.learner: AutogradLearner | None = None
        if cfg.learner == "autograd":
            module = network(cfg, ctx)
            self.learner = _learner(cfg, ctx, initial_rows(module, ParamLayout(module), [rng]), shared=True)
            self.shared_flat, self.opt = self.learner.flat, self.learner.opt
        else:
            init = ActorCritic(ctx.obs_dim, ctx.act_dim, rng=rng)
            self.shared_flat = torch.from_numpy(init.flat.copy()).share_memory_()
            self.net = ActorCritic(ctx.obs_dim, ctx.act_dim, flat=self.shared_flat.numpy())
            adam = (cfg.lr, cfg.amsgrad, cfg.max_grad_norm)
            self.opt = FlatAdam(self.shared_flat, *adam, shared=True, size=self.net.num_params)
        self._ctx = mp.get_context("spawn")
        self._counter = self._ctx.Value("q", 0)
        self._stop = self._ctx.Event()
        self._reports = self._ctx.Queue()
        self._procs: list[Any] = []
        self._returns: list[float] = []
        self._successes: list[bool] = []

    @property
    def global_steps(self) -> int:
        """Env steps taken by all workers."""
        # Read without the lock: a main process killed while holding it would leave the
        # workers blocked forever on their next increment.
        return int(self._counter.get_obj().value)

    def _start(self) -> None:
        for rank in range(self.ctx.num_envs):
            args = (
                rank, self.cfg, self.ctx, self.shared_flat, self.opt.state,
                self._counter, self._stop, self._reports,
            )  # fmt: skip
            proc = self._ctx.Process(target=_worker, args=args, daemon=True)
            proc.start()
            self._procs.append(proc)

    def iterate(self) -> dict[str, float]:
        """Wait for about one synchronous rollout's worth of steps; the workers' mean losses."""
        if self._stop.is_set():
            raise RuntimeError("the async runner was closed")
        if not self._procs:
            self._start()
        target = self.global_steps + self.ctx.num_envs * self.cfg.t_max
        losses: list[dict[str, float]] = []
        while self.global_steps < target:
            failed = [(rank, p.exitcode) for rank, p in enumerate(self._procs) if p.exitcode not in (None, 0)]
            if failed:
                rank, code = failed[0]
                raise RuntimeError(f"async worker {rank} exited with code {code}; see its output above")
            try:
                self._handle(self._reports.get(timeout=0.05), losses)
            except queue.Empty:
                continue
        self._drain(losses)
        if not losses:  # the counter moves before a worker's report arrives
            return {}
        return {k: float(np.mean([x[k] for x in losses])) for k in losses[0]}

    def _handle(self, item: tuple, losses: list[dict[str, float]]) -> None:
        if item[0] == "loss":
            losses.append(item[1])
        else:
            self._returns += item[1]
            self._successes += item[2]

    def _drain(self, losses: list[dict[str, float]]) -> None:
        while True:
            try:
                self._handle(self._reports.get_nowait(), losses)
            except queue.Empty:
                return

    def log_metrics(self) -> dict[str, float]:
        """Episodes the workers finished since the last call, and the prior's spread."""
        out: dict[str, float] = {}
        if self._returns:
            out = {
                "train/episode_return": float(np.mean(self._returns)),
                "train/success_rate": float(np.mean(self._successes)),
                "train/episodes": float(len(self._returns)),
            }
        self._returns, self._successes = [], []
        return {**out, "train/prior_std": decayed_prior_std(self.cfg, self.ctx, self.global_steps)}

    def eval_policy(self) -> BatchPolicy:
        """The mean action of a snapshot of the shared weights (workers go on updating them)."""
        if self.learner is not None:
            frozen = _learner(self.cfg, self.ctx, self.shared_flat.clone())
            return lambda obs, start: frozen.forward(obs[None]).mu[0]
        snapshot = ActorCritic(self.ctx.obs_dim, self.ctx.act_dim, flat=self.net.flat.copy())
        return lambda obs, start: snapshot.forward(obs[None]).mu[0]

    def datasets(self) -> list[dict[str, Any]]:
        """None: it learns from its own experience only."""
        return []

    def close(self) -> None:
        """Stop the workers and wait for them to exit (idempotent).

        A worker that has put reports on the queue exits only once they are read off the
        pipe, so the queue is drained while waiting; stragglers are terminated.
        """
        if not self._procs:
            return
        self._stop.set()
        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        losses: list[dict[str, float]] = []
        while any(p.is_alive() for p in self._procs) and time.monotonic() < deadline:
            self._drain(losses)
            for proc in self._procs:
                proc.join(timeout=0.01)
        for proc in self._procs:
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=1.0)
        self._procs = []

    def state_dict(self) -> dict[str, Any]:
        """Parameters, optimizer and step counter (workers' envs restart on resume)."""
        if self.learner is not None:
            net, optimizer = self.learner.member_state(0)
        else:
            net, optimizer = self.net.state_dict(), self.opt.state_dict()
        return {"net": net, "optimizer": optimizer, "global_steps": self.global_steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` snapshot before the workers start (in place: the
        workers share these tensors)."""
        if self.learner is not None:
            self.learner.load_member(0, state["net"], state["optimizer"])
        else:
            if "flat" not in state["net"]:
                raise ValueError(
                    "this checkpoint was written by the autograd learner; resume it with "
                    "algo.learner=autograd (the learner that wrote it) or train anew"
                )
            self.net.load_state_dict(state["net"])
            self.opt.load_state_dict(state["optimizer"])
        self._counter.value = int(state["global_steps"])
