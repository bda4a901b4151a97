"""Prioritized replay with demonstrations kept forever, and n-step returns (DDPGfD).

One memory per population member, all stacked on a leading K axis: slots ``[0, D)`` hold
the member's demonstrations (never evicted), slots ``[D, D + C)`` its own transitions in a
ring, row by row (row r holds step r of each of the J envs). Both regions are time-major
blocks, so the next step of a slot's episode is ``stride`` slots on (the demonstrations'
env count, or J), which is how n-step returns are read at sample time without storing them.

Priorities live in a :class:`SumTree` per member; new transitions get the largest priority
seen so far (Schaul et al. 2016); sampling is stratified; importance weights are
``(p_i / p_min) ** -beta`` (``(N P(i)) ** -beta`` normalised by its maximum).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from lwh.algos.sumtree import SumTree

#: Arrays of a transition, as stored.
FIELDS = ("obs", "action", "reward", "next_obs", "terminated", "ended")


class Sample(NamedTuple):
    """A batch of every member, (K, B, ...)."""

    index: np.ndarray  # slots
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray  # a true terminal after this step (no bootstrap)
    nstep_return: np.ndarray  # sum of gamma^i r over the n steps (fewer at an episode end)
    nstep_obs: np.ndarray  # the observation to bootstrap the n-step target from
    nstep_discount: np.ndarray  # gamma^m, 0 if the m-th step was a true terminal
    weight: np.ndarray  # importance weights
    demo: np.ndarray  # whether the slot is a demonstration


class PrioritizedReplay:
    """K members' replay memories (see the module docstring).

    Args:
        members: K.
        obs_dim, act_dim: sizes of a transition.
        capacity: C, agent transitions kept per member (a multiple of ``num_envs``).
        num_envs: J, envs per member (the agent region's stride).
        demos: each member's demonstrations (dicts of arrays as ``lwh.demos`` stores them,
            in collection order), all of one size; ``None``: no demonstration region.
        demo_stride: envs the demonstrations were collected with (their stride).
        alpha: priority exponent (0: uniform).
    """

    def __init__(
        self,
        members: int,
        obs_dim: int,
        act_dim: int,
        capacity: int,
        num_envs: int,
        demos: list[dict[str, np.ndarray]] | None = None,
        demo_stride: int = 1,
        alpha: float = 0.4,
    ):
        self.K, self.J, self.alpha = members, num_envs, alpha
        self.rows = max(1, capacity // num_envs)
        self.capacity = self.rows * num_envs
        self.demo_size = 0 if not demos else int(demos[0]["reward"].shape[0])
        if demos and len(demos) != members:
            raise ValueError(f"got {len(demos)} demonstration sets for {members} members")
        if demos and any(int(d["reward"].shape[0]) != self.demo_size for d in demos):
            raise ValueError("every member's demonstration set must have the same size")
        self.demo_stride = demo_stride
        n = self.demo_size + self.capacity
        K = members
        self.obs = np.zeros((K, n, obs_dim), np.float32)
        self.action = np.zeros((K, n, act_dim), np.float32)
        self.reward = np.zeros((K, n), np.float32)
        self.next_obs = np.zeros((K, n, obs_dim), np.float32)
        self.terminated = np.zeros((K, n), bool)
        self.ended = np.zeros((K, n), bool)
        self.tree = SumTree(n, trees=K)
        self.max_priority = np.ones(K)
        self.row = 0  # next row of the agent region to write
        self.full = False
        if demos:
            D = self.demo_size
            for k, d in enumerate(demos):
                if d["obs"].shape[1] != obs_dim:
                    raise ValueError(
                        f"demonstrations have observations of {d['obs'].shape[1]}, the env {obs_dim}"
                    )
                self.obs[k, :D], self.action[k, :D] = d["obs"], d["action"]
                self.reward[k, :D], self.next_obs[k, :D] = d["reward"], d["next_obs"]
                self.terminated[k, :D] = d["terminated"]
                self.ended[k, :D] = d["terminated"] | d["truncated"]
            self.tree.update_range(0, D, 1.0)

    @property
    def agent_size(self) -> int:
        """Agent transitions held per member."""
        return self.capacity if self.full else self.row * self.J

    def add(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray, next_obs: np.ndarray,
            terminated: np.ndarray, ended: np.ndarray) -> None:  # fmt: skip
        """One step of every member's J envs, (K, J, ...) each, at the largest priority so far."""
        lo = self.demo_size + self.row * self.J
        cols = slice(lo, lo + self.J)
        self.obs[:, cols], self.action[:, cols], self.reward[:, cols] = obs, action, reward
        self.next_obs[:, cols], self.terminated[:, cols], self.ended[:, cols] = next_obs, terminated, ended
        self.tree.update_range(
            lo, lo + self.J, np.repeat(self.max_priority[:, None] ** self.alpha, self.J, axis=1)
        )
        self.row = (self.row + 1) % self.rows
        self.full = self.full or self.row == 0

    def sample(self, batch: int, rngs: list[np.random.Generator], n: int, gamma: float,
               beta: float) -> Sample:  # fmt: skip
        """``batch`` transitions per member in proportion to priority, with n-step targets."""
        idx = np.atleast_2d(self.tree.sample(batch, rngs))
        K = np.arange(self.K)[:, None]
        prio = self.tree.get(idx)
        weight = (prio / np.atleast_1d(self.tree.min)[:, None]) ** -beta if beta > 0 else np.ones_like(prio)
        ret, last, disc = self._nstep(idx, n, gamma)
        return Sample(
            idx, self.obs[K, idx], self.action[K, idx], self.reward[K, idx], self.next_obs[K, idx],
            self.terminated[K, idx], ret, self.next_obs[K, last], disc, weight.astype(np.float32),
            idx < self.demo_size,
        )  # fmt: skip

    def _nstep(self, idx: np.ndarray, n: int, gamma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """n-step return, the slot to bootstrap from and its discount, for slots (K, B)."""
        steps = np.arange(n)
        demo = idx < self.demo_size
        d_next = idx[..., None] + steps * self.demo_stride
        d_valid = d_next < self.demo_size
        a = idx - self.demo_size
        row, col = a // self.J, a % self.J
        ahead = (self.row - 1 - row) % self.rows if self.full else self.row - 1 - row
        a_next = self.demo_size + ((row[..., None] + steps) % self.rows) * self.J + col[..., None]
        a_valid = steps <= ahead[..., None]
        nxt = np.where(demo[..., None], d_next, a_next)
        valid = np.where(demo[..., None], d_valid, a_valid)
        nxt = np.where(valid, nxt, idx[..., None])
        K = np.arange(self.K)[:, None, None]
        ended = self.ended[K, nxt]
        before = np.cumsum(ended, axis=-1) - ended > 0  # an episode end at an earlier step
        include = valid & ~before  # a prefix of the n steps
        m = include.sum(-1)  # >= 1
        ret = (include * gamma**steps * self.reward[K, nxt]).sum(-1, dtype=np.float32)
        last = np.take_along_axis(nxt, (m - 1)[..., None], -1)[..., 0]
        Kk = np.arange(self.K)[:, None]
        disc = (gamma**m * ~self.terminated[Kk, last]).astype(np.float32)
        return ret.astype(np.float32), last, disc

    def update_priorities(self, idx: np.ndarray, priority: np.ndarray) -> None:
        """New priorities (before the exponent) of sampled slots, (K, B)."""
        self.max_priority = np.maximum(self.max_priority, priority.max(axis=1))
        self.tree.update(idx, priority**self.alpha)

    # ------------------------------------------------------------------ state
    def state_dict(self, k: int) -> dict[str, Any]:
        """Member k's agent transitions held, every held slot's priority, and the ring's
        position (the demonstrations themselves are reloaded from their file)."""
        held = self.demo_size + self.agent_size
        agent = slice(self.demo_size, held)
        return {
            **{f: getattr(self, f)[k, agent].copy() for f in FIELDS},
            "priority": self.tree.get(np.arange(held)[None].repeat(self.K, 0))[k].copy(),
            "max_priority": float(self.max_priority[k]),
            "row": self.row,
            "full": self.full,
        }

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        """Continue every member from its :meth:`state_dict` (one per member)."""
        if len(states) != self.K:
            raise ValueError(f"got {len(states)} replay states for {self.K} members")
        rows = {(int(s["row"]), bool(s["full"])) for s in states}
        if len(rows) > 1:
            raise ValueError("members' replay memories are at different positions")
        self.row, self.full = rows.pop()
        held = self.demo_size + self.agent_size
        for k, s in enumerate(states):
            for f in FIELDS:
                getattr(self, f)[k, self.demo_size : held] = s[f]
            if len(s["priority"]) != held:
                raise ValueError(f"replay state holds {len(s['priority'])} priorities, expected {held}")
            self.max_priority[k] = s["max_priority"]
        if held:
            prio = np.stack([np.asarray(s["priority"], dtype=np.float64) for s in states])
            self.tree.update_range(0, held, prio)

    def end_episodes(self) -> None:
        """Mark the newest row's transitions as episode ends (truncations: still
        bootstrapped from their stored next observation), so that n-step returns do not run
        into the fresh episodes of envs that were restarted (gym tasks on resume)."""
        if self.agent_size == 0:
            return
        lo = self.demo_size + ((self.row - 1) % self.rows) * self.J
        self.ended[:, lo : lo + self.J] = True

    def keep(self, members: list[int]) -> None:
        """Go on with only these members."""
        for f in FIELDS:
            setattr(self, f, np.ascontiguousarray(getattr(self, f)[members]))
        n = self.demo_size + self.capacity
        old = self.tree
        self.tree = SumTree(n, trees=len(members))
        held = self.demo_size + self.agent_size
        if held:
            prio = old.get(np.arange(held)[None].repeat(old.trees, 0))[members]
            self.tree.update_range(0, held, prio)
        self.max_priority = self.max_priority[members]
        self.K = len(members)
