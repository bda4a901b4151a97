"""The on-policy learner (LwH, A3C, PPO, POfD's policy) in autograd, for K members at once.

A network module (``lwh.algos.network``), a loss function (``lwh.algos.losses``) and Adam:
member k's gradient is ``torch.func.grad`` of its loss with respect to its parameters,
``torch.func.vmap`` computes all K members' in one pass (and, for the ``a3c`` schedule,
every worker segment's at the collecting parameters, in one more vmap over segments), and
one fused Adam step (``lwh.algos.adam.FlatAdam``, each member at its own learning rate)
updates every row of the ``(K, R)`` parameter buffer. Changing the network or the loss
changes no gradient code.

With ``compile`` an update (the gradient of every step and its Adam step, fused into one
graph) and the acting forward pass are compiled graphs: on the CPU traced once per input
shape and called directly (``lwh.algos.graphs.DirectGraph``), on CUDA ``torch.compile``'s
CUDA graphs. The members' learning rates and entropy coefficients are (K,) tensor inputs,
so population-based training changes them without recompiling; a population that loses
members compiles each graph once more, for its new member count.

A member's arithmetic is the same alone and in a population of any size, in eager mode bit
for bit: every batched matrix product of K >= 2 members computes each member's product as
it would alone in a batch of two, but torch's CPU ``bmm`` hands a batch of one to MKL's
plain GEMM, which rounds differently from its batched GEMM. Eager mode therefore computes a
population of one as a population of two whose second member is a copy of the first, and
drops the copy's results. Compiled graphs are not padded (the single-run speed counts);
there a run alone agrees with its member of a population within float32 rounding.
"""

from __future__ import annotations

import ctypes
import functools
import itertools
import math
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, grad, vmap

from lwh.algos.adam import FlatAdam
from lwh.algos.graphs import DirectGraph
from lwh.algos.network import Heads, ParamLayout, row_of

#: Batch fields, in the order ``lwh.algos.lwh.Batch`` holds them.
FIELDS = ("obs", "actions", "prior_mu", "prior_var", "advantages", "returns", "old_logp")

Tensors = dict[str, torch.Tensor]
LossFn = Callable[..., tuple[torch.Tensor, dict[str, torch.Tensor]]]


def as_tensor(x: Any, device: torch.device | str = "cpu") -> torch.Tensor:
    """``x`` as a tensor on ``device``: a numpy array's memory is shared (no copy)."""
    if isinstance(x, torch.Tensor):
        return x.to(device)
    return torch.from_numpy(np.ascontiguousarray(x)).to(device)


def batch_dict(batch: Any, device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """A ``lwh.algos.lwh.Batch`` (K, B, ...) as the losses' dict of tensors, absent fields left out."""
    return {k: as_tensor(v, device) for k, v in zip(FIELDS, batch, strict=False) if v is not None}


def check_loss(module: nn.Module, loss: LossFn, obs_dim: int, act_dim: int) -> None:
    """Refuse, before anything is written, a network that does not take the observation and
    a loss that does not return a scalar total and scalar metrics: the loss is run once,
    eager, on a batch of 3 placeholder samples of one member.

    Raises:
        ValueError: naming what is wrong (the network's input width, the total's shape, a
            metric's name and shape, a total that does not depend on the parameters).
    """
    from lwh.algos.network import check_observation

    check_observation(module, obs_dim)
    n = 3
    batch = {
        "obs": torch.zeros(n, obs_dim), "actions": torch.zeros(n, act_dim),
        "prior_mu": torch.zeros(n, act_dim), "prior_var": torch.ones(n, act_dim),
        "advantages": torch.zeros(n), "returns": torch.zeros(n),
        "old_logp": torch.zeros(n, dtype=torch.float64),
    }  # fmt: skip
    out = loss(module(batch["obs"]), batch, torch.tensor(0.01))
    if not (isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict)):
        raise ValueError(f"the loss must return (total, metrics dict), got {type(out).__name__}")
    total, info = out
    if not isinstance(total, torch.Tensor) or total.ndim != 0:
        shape = tuple(total.shape) if isinstance(total, torch.Tensor) else type(total).__name__
        raise ValueError(
            f"the loss's total must be a scalar (a 0-dim tensor), got {shape}: "
            "sum or average it over the batch"
        )
    if not total.requires_grad:
        raise ValueError("the loss's total does not depend on the network's parameters")
    for key, value in info.items():
        if not isinstance(value, torch.Tensor) or value.ndim != 0:
            shape = tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
            raise ValueError(f"the loss's metric {key!r} must be a scalar (a 0-dim tensor), got {shape}")


#: glibc's ``mallopt`` parameters.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


@functools.cache
def keep_freed_memory() -> bool:
    """Have glibc keep freed blocks of up to 1 GiB for reuse instead of unmapping them
    (``mallopt``: mmap and trim thresholds 1 GiB), once per process; False where that is not
    glibc's to set. Autograd allocates its gradients anew at every step (a population's
    per-segment weight gradients are tens of MB); glibc serves blocks over its mmap threshold
    with fresh pages and returns them on free, so every step paid its page faults again:
    with ``algo.update=a3c`` at K = 8, half of the update's time (109 of 123 ms here; 46 of
    60 ms with freed memory kept). The hand-derived learner avoided it by reusing buffers."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    size = 1 << 30
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, size)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, size))


class AutogradLearner:
    """K members' parameters of one network module, their Adam state, and the updates.

    Args:
        module: the network (one member's; its own parameter values are not used).
        rows: the members' initial parameter rows, (K, R) float32 (``network.initial_rows``).
        loss: ``f(heads, batch, entropy_coef) -> (total, metrics)`` for one member's batch
            (:func:`lwh.algos.losses.lwh_loss` with the algorithm's settings bound).
        lr, amsgrad, max_grad_norm: Adam's settings (``lr`` each member's to begin with).
        compile: compile the gradient and the acting forward pass (eager otherwise).
        device: where the parameters live.
        exact_alone: in eager mode, compute a population of one as one of two, so that a
            run alone is its member of a population to the bit (the module docstring);
            False: as one (an async worker's, which no population shares).
        shared: parameters and Adam moments in shared memory (the async runner's, which its
            worker processes step).
    """

    def __init__(
        self,
        module: nn.Module,
        rows: np.ndarray | torch.Tensor,
        loss: LossFn,
        lr: float,
        amsgrad: bool = True,
        max_grad_norm: float = 0.0,
        compile: bool = False,
        device: torch.device | str = "cpu",
        exact_alone: bool = True,
        shared: bool = False,
    ):
        keep_freed_memory()
        self.exact_alone = exact_alone
        self.device = torch.device(device)
        self.module = module.to(self.device)
        self.layout = ParamLayout(module)
        flat = as_tensor(rows, self.device).to(torch.float32)
        if flat.ndim != 2 or flat.shape[1] != self.layout.width:
            raise ValueError(f"rows must be (K, {self.layout.width}), got {tuple(flat.shape)}")
        self.flat = flat.clone().share_memory_() if shared else flat.clone()
        self.loss, self.compile = loss, compile
        self.amsgrad, self.max_grad_norm = amsgrad, max_grad_norm
        self.opt = FlatAdam(self.flat, lr, amsgrad, max_grad_norm, shared=shared, size=self.layout.size)
        #: The loss's metric names, in the order the gradient functions return them.
        self._metric_keys: list[str] = []
        #: Called with every Adam step's gradient rows (K, R) where set (what a test records).
        self.on_grads: Callable[[torch.Tensor], None] | None = None
        self._build()

    def _build(self) -> None:
        """The vmapped (and maybe compiled) functions, for the current parameter buffer."""
        module, layout, loss = self.module, self.layout, self.loss
        pad = layout.width - layout.size

        def member_forward(params: dict[str, torch.Tensor], obs: torch.Tensor) -> Heads:
            return functional_call(module, params, (obs,))

        def member_loss(params: Tensors, batch: Tensors, coef: torch.Tensor) -> Any:
            return loss(member_forward(params, batch["obs"]), batch, coef)

        member_grad = grad(member_loss, has_aux=True)
        members = vmap(member_grad)  # each member's gradient on its batch
        segments = vmap(vmap(member_grad, in_dims=(None, 0, None)))  # each segment's, per member

        def rows_of(grads: dict[str, torch.Tensor], lead: tuple[int, ...]) -> torch.Tensor:
            parts = [grads[n].reshape(*lead, -1) for n in layout.names]
            if pad:
                parts.append(grads[layout.names[0]].new_zeros(*lead, pad))
            return torch.cat(parts, -1)

        keys = self._metric_keys

        def step_grads(
            flat: torch.Tensor, coef: torch.Tensor, names: tuple[str, ...], *fields: torch.Tensor
        ) -> Any:
            grads, info = members(layout.unflatten(flat), dict(zip(names, fields, strict=True)), coef)
            keys[:] = info
            return (rows_of(grads, (flat.shape[0],)), *info.values())

        def segment_grads(
            flat: torch.Tensor, coef: torch.Tensor, names: tuple[str, ...], *fields: torch.Tensor
        ) -> Any:
            grads, info = segments(layout.unflatten(flat), dict(zip(names, fields, strict=True)), coef)
            keys[:] = info
            # One (K, R) block of rows a segment: what each Adam step reads, contiguous.
            blocks = [
                rows_of({n: g[:, s] for n, g in grads.items()}, (flat.shape[0],))
                for s in range(fields[0].shape[1])
            ]
            return (*blocks, *info.values())

        def act(flat: torch.Tensor, obs: torch.Tensor) -> tuple[torch.Tensor, ...]:
            with torch.no_grad():
                return tuple(vmap(member_forward)(layout.unflatten(flat), obs))

        def member_act(row: torch.Tensor, obs: torch.Tensor) -> tuple[torch.Tensor, ...]:
            with torch.no_grad():
                return tuple(member_forward(layout.unflatten(row), obs))

        # One member's forward pass, the same graph for every member (the evaluation's): a
        # member alone and in a population act on its tasks with the same arithmetic.
        one = DirectGraph(member_act) if self.compile and self.device.type == "cpu" else member_act

        def act_each(flat: torch.Tensor, obs: torch.Tensor) -> tuple[torch.Tensor, ...]:
            heads = [one(row, o) for row, o in zip(flat, obs, strict=True)]
            return tuple(torch.stack(h) for h in zip(*heads, strict=True))

        self._act_each, self._member_act = act_each, one
        if not self.compile:
            wrap: Callable[[Callable[..., Any]], Callable[..., Any]] = _padded if self.exact_alone else _plain
        elif self.device.type == "cpu":
            wrap = DirectGraph
        else:  # on CUDA the graphs are captured as CUDA graphs (replayed with one launch)
            wrap = functools.partial(torch.compile, mode="reduce-overhead")
        self._step_grads, self._segment_grads, self._act = wrap(step_grads), wrap(segment_grads), wrap(act)

    @property
    def members(self) -> int:
        """K."""
        return self.flat.shape[0]

    @property
    def lrs(self) -> list[float]:
        """Each member's learning rate."""
        return self.opt.lrs

    def set_lr(self, k: int, lr: float) -> None:
        """Member k's learning rate from the next step on."""
        self.opt.set_lr(k, lr)

    # ------------------------------------------------------------------ acting
    def forward(self, obs: Any, each: bool = False) -> Heads:
        """Every member's heads on its observations (K, B, D), no gradient: numpy arrays
        for numpy observations (views of the tensors), tensors otherwise. ``each``: member
        by member, each a plain matrix product a layer, compiled on the CPU as one graph of
        one member's pass that every member calls (the evaluation: a member alone and in a
        population then act on its tasks with the same arithmetic; eager vmap's batched
        linear layers are slow at its batches of 100)."""
        act = self._act_each if each else self._act
        out = act(self.flat, as_tensor(obs, self.device))
        if isinstance(obs, np.ndarray):
            return Heads(*(h.numpy() for h in out))
        return Heads(*out)

    # ------------------------------------------------------------------ updates
    def grads(self, batch: Tensors, coef: torch.Tensor) -> tuple[torch.Tensor, Tensors]:
        """Each member's gradient on its batch at the current parameters, (K, R), and the
        loss's metrics, (K,) each."""
        grads, *info = self._step_grads(self.flat, coef, tuple(batch), *batch.values())
        return grads, dict(zip(self._metric_keys, info, strict=True))

    def update(
        self, batch: dict[str, torch.Tensor], groups: int, schedule: str, t_max: int, entropy_coef: Any
    ) -> dict[str, np.ndarray]:
        """A3C's optimizer-step count: ``groups`` Adam steps on each member's batch of worker
        segments (B = segments x ``t_max``), one block of segments each.

        ``sequential``: block g's gradient at the parameters step g - 1 left; ``a3c``: every
        block's gradient at the collecting parameters (one vmap over the blocks), applied
        one after another. ``entropy_coef``: each member's, (K,).

        Returns:
            The metrics, (K,) host arrays: per-step sums, averaged over the steps.
        """
        coef = self.coefs(entropy_coef)
        n = batch["obs"].shape[1]
        if schedule == "a3c":
            if n % groups:
                raise ValueError(f"{groups} groups do not divide a batch of {n}")
            blocks = {k: v.reshape(v.shape[0], groups, n // groups, *v.shape[2:]) for k, v in batch.items()}
            out = self._segment_grads(self.flat, coef, tuple(blocks), *blocks.values())
            for grads in out[:groups]:
                self._step(grads)
            return {k: v.mean(1).cpu().numpy() for k, v in zip(self._metric_keys, out[groups:], strict=True)}
        segments = n // t_max
        infos = []
        for lo, hi in itertools.pairwise(np.linspace(0, segments, groups + 1).astype(int) * t_max):
            grads, info = self.grads({k: v[:, lo:hi].contiguous() for k, v in batch.items()}, coef)
            self._step(grads)
            infos.append(info)
        return mean_over_steps(infos)

    def _step(self, grads: torch.Tensor) -> None:
        """One Adam step on the gradient rows (K, R); :attr:`on_grads` sees them first."""
        if self.on_grads is not None:
            self.on_grads(grads)
        self.opt.step(grads)

    def ppo_update(
        self,
        batch: dict[str, torch.Tensor],
        groups: int,
        epochs: int,
        normalize: bool,
        rngs: list[np.random.Generator],
        entropy_coef: Any,
        old_logp: Callable[[Heads, dict[str, torch.Tensor]], torch.Tensor],
    ) -> dict[str, np.ndarray]:
        """PPO: ``epochs`` passes over each member's rollout, each a fresh permutation
        (member k's from ``rngs[k]``) cut into ``groups`` minibatches, one Adam step each;
        pi_old is the collecting parameters' policy (``old_logp(heads, batch)``, float64)."""
        coef = self.coefs(entropy_coef)
        with torch.no_grad():
            heads = Heads(*self._act(self.flat, batch["obs"]))
            batch = {**batch, "old_logp": old_logp(heads, batch)}
        n = batch["obs"].shape[1]
        bounds = np.linspace(0, n, groups + 1).astype(int)
        infos = []
        for _ in range(epochs):
            order = torch.from_numpy(np.stack([rng.permutation(n) for rng in rngs])).to(self.device)
            for lo, hi in itertools.pairwise(bounds):
                idx = order[:, lo:hi]
                part = {k: _take(v, idx) for k, v in batch.items()}
                if normalize:
                    adv = part["advantages"].double()
                    ones = torch.ones_like(adv[:, :1])
                    std = adv.std(-1, keepdim=True, correction=0) if adv.shape[1] > 1 else ones
                    adv = (adv - adv.mean(-1, keepdim=True)) / (std + 1e-8)
                    part["advantages"] = adv.to(batch["advantages"].dtype)
                grads, info = self.grads(part, coef)
                self._step(grads)
                infos.append(info)
        return mean_over_steps(infos)

    def coefs(self, entropy_coef: Any) -> torch.Tensor:
        """Each member's entropy coefficient, a (K,) tensor on the parameters' device."""
        coef = np.asarray(entropy_coef, dtype=np.float32).reshape(self.members)
        return torch.from_numpy(coef).to(self.device)

    # ------------------------------------------------------------------ members
    def finite(self) -> np.ndarray:
        """(K,) whether each member's parameters are all finite (host booleans)."""
        params = self.flat[:, : self.layout.size]
        if params.device.type == "cpu":  # numpy's: one pass (torch's isfinite(...).all() is 18x slower)
            return np.isfinite(params.numpy()).all(axis=1)
        return torch.isfinite(params).all(dim=1).cpu().numpy()

    def keep(self, members: list[int]) -> None:
        """Go on with ``members`` only (indices, in order)."""
        states = [self.opt.state_dict(m) for m in members]
        lrs = [self.opt.lrs[m] for m in members]
        idx = torch.as_tensor(members, dtype=torch.long, device=self.device)
        self.flat = self.flat[idx].contiguous()
        self.opt = FlatAdam(self.flat, lrs[0], self.amsgrad, self.max_grad_norm, size=self.layout.size)
        for m, (state, lr) in enumerate(zip(states, lrs, strict=True)):
            self.opt.load_state_dict(state, m)
            self.opt.set_lr(m, lr)

    def copy_member(self, src: int, dst: int) -> None:
        """Member ``dst`` takes member ``src``'s parameters and Adam moments."""
        self.load_member(dst, *self.member_state(src))

    def member_state(self, k: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Member k's parameters (``{"params": {name: array}}``, numpy copies, by name) and
        Adam state (CPU tensors): a single run's checkpoint entries."""
        row = self.flat[k].detach().cpu().numpy()
        params = {
            name: np.array(row[o : o + math.prod(shape)].reshape(shape))
            for name, shape, o in zip(self.layout.names, self.layout.shapes, self.layout.offsets, strict=True)
        }
        return {"params": params}, self.opt.state_dict(k)

    def load_member(self, k: int, net_state: dict[str, Any], opt_state: dict[str, Any]) -> None:
        """Load a :meth:`member_state` into member k in place.

        Raises:
            ValueError: a parameter missing or of another shape, naming it.
        """
        params = net_state.get("params")
        if not isinstance(params, dict):
            raise ValueError(
                "this checkpoint holds no named parameters (it is not the autograd learner's); "
                "resume it with the learner that wrote it (algo.learner) or train anew"
            )
        row = row_of(self.layout, params)
        self.flat[k] = row.to(self.device)
        self.opt.load_state_dict(opt_state, k)


def _padded(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn(flat, *args)`` for (K, ...) inputs, a population of one computed as one of two
    (see the module docstring): inputs doubled, results of the first member kept."""

    def call(flat: torch.Tensor, *args: Any) -> Any:
        if flat.shape[0] != 1:
            return fn(flat, *args)
        doubled = [torch.cat([x, x]) if isinstance(x, torch.Tensor) and x.ndim else x for x in (flat, *args)]
        return tuple(x[:1] for x in fn(*doubled))

    return call


def _plain(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` itself (eager, no padding)."""
    return fn


def _take(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Each member's rows ``idx[k]`` of ``x`` (K, n, ...), a contiguous (K, m, ...) copy."""
    return torch.take_along_dim(x, idx.reshape(*idx.shape, *(1,) * (x.ndim - 2)), dim=1).contiguous()


def mean_over_steps(infos: list[dict[str, torch.Tensor]]) -> dict[str, np.ndarray]:
    """Each metric's mean over the optimizer steps, (K,) host arrays, the steps summed one
    after another (so a member's means are its run alone's to the bit)."""
    out = {}
    for key in infos[0]:
        total = infos[0][key].detach().clone()
        for info in infos[1:]:
            total += info[key].detach()
        out[key] = (total / len(infos)).cpu().numpy()
    return out
