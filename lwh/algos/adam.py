"""Adam (amsgrad, as the released code) on the (K, P) parameter array of K members.

The array is shared with a torch tensor (no copy), or is a tensor (the torch engine, any
device), and each step is torch's fused Adam
kernel through its functional form: one call over all members' parameters (Adam is
elementwise, so one fused step over K rows is K members' steps), about half the
time of the same update written as numpy array operations, and without the per-step
bookkeeping of ``torch.optim.Optimizer.step`` (hooks, profiler records), which at one step
per 20 samples is a quarter of the cost.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.optim.adam import adam as adam_step

BETA1, BETA2, EPS = 0.9, 0.999, 1e-8  # torch's defaults, as the released code


class FlatAdam:
    """Adam over K members' float32 parameter rows, updated in place; per member the same
    arithmetic as ``torch.optim.Adam(fused=True)`` on its own vector.

    All members step together (one step count). Gradient clipping is per member. Each
    member has its own learning rate (:meth:`set_lr`, population-based training's): while
    all are equal a step is one fused call; otherwise one call a member, each from the
    shared step count, the arithmetic of one row of the fused call.

    Args:
        flat: the parameters, (K, P) or (P,), updated in place (numpy views of them stay
            valid): an array, or a tensor (a shared-memory one, for processes that step one
            optimizer).
        lr, amsgrad: Adam's settings.
        max_grad_norm: clip each member's gradient to this L2 norm first (0: no clipping).
        state: existing moments to use in place (another process's shared ones); fresh
            zeros otherwise, in shared memory if ``shared``.
        size: the parameters proper of a row (its first ``size`` values; the rest is
            padding): what :meth:`state_dict` saves and :meth:`load_state_dict` restores.
    """

    def __init__(
        self,
        flat: np.ndarray | torch.Tensor,
        lr: float,
        amsgrad: bool = True,
        max_grad_norm: float = 0.0,
        state: dict[str, torch.Tensor] | None = None,
        shared: bool = False,
        size: int | None = None,
    ):
        param = flat if isinstance(flat, torch.Tensor) else torch.from_numpy(flat)
        self.param = param.view(-1, param.shape[-1])
        self.size = self.param.shape[1] if size is None else size
        self.amsgrad, self.max_grad_norm = amsgrad, max_grad_norm
        self.lrs = [float(lr)] * self.param.shape[0]
        if state is None:
            state = {
                "step": torch.zeros((), dtype=torch.float32, device=self.param.device),
                "exp_avg": torch.zeros_like(self.param),
                "exp_avg_sq": torch.zeros_like(self.param),
                "max_exp_avg_sq": torch.zeros_like(self.param) if amsgrad else torch.zeros(0),
            }
            if shared:
                for tensor in state.values():
                    tensor.share_memory_()
        self.state = state

    def step(self, grad: np.ndarray | torch.Tensor) -> None:
        """One Adam step of every member with ``grad`` ((K, P) or (P,), C-contiguous, a
        numpy array or a tensor on the parameters' device; may be scaled in place)."""
        if isinstance(grad, torch.Tensor):
            grad = grad.reshape(self.param.shape)
            if self.max_grad_norm > 0:  # one reduction per row: each member's own norm
                norm = torch.linalg.vector_norm(grad, dim=1, keepdim=True)
                scale = torch.where(norm > self.max_grad_norm, self.max_grad_norm / (norm + 1e-6), 1.0)
                grad.mul_(scale)
        else:
            grad = grad.reshape(self.param.shape)
            if self.max_grad_norm > 0:
                for row in grad:  # row by row: the same sum as a member's vector alone
                    norm = float(np.sqrt(np.dot(row, row)))
                    if norm > self.max_grad_norm:
                        row *= self.max_grad_norm / (norm + 1e-6)
            grad = torch.from_numpy(grad)
        s = self.state
        with torch.no_grad():
            if len(set(self.lrs)) == 1:
                self._fused(
                    self.param,
                    grad,
                    s["exp_avg"],
                    s["exp_avg_sq"],
                    s["max_exp_avg_sq"],
                    s["step"],
                    self.lrs[0],
                )
                return
            before = s["step"].clone()
            for k, lr in enumerate(self.lrs):  # each row from the same count, as in one call
                step = before.clone()
                max_sq = s["max_exp_avg_sq"][k] if self.amsgrad else s["max_exp_avg_sq"]
                self._fused(self.param[k], grad[k], s["exp_avg"][k], s["exp_avg_sq"][k], max_sq, step, lr)
            s["step"].copy_(step)

    def _fused(
        self,
        param: torch.Tensor,
        grad: torch.Tensor,
        exp_avg: torch.Tensor,
        exp_avg_sq: torch.Tensor,
        max_exp_avg_sq: torch.Tensor,
        step: torch.Tensor,
        lr: float,
    ) -> None:
        """One fused Adam step of ``param`` (all rows, or one) at ``lr``; ``step`` counts it."""
        adam_step(
            [param],
            [grad],
            [exp_avg],
            [exp_avg_sq],
            [max_exp_avg_sq] if self.amsgrad else [],
            [step],
            fused=True,
            amsgrad=self.amsgrad,
            beta1=BETA1,
            beta2=BETA2,
            lr=lr,
            weight_decay=0.0,
            eps=EPS,
            maximize=False,
        )

    @property
    def lr(self) -> float:
        """The learning rate, while every member has the same one."""
        if len(set(self.lrs)) > 1:
            raise ValueError(f"members have different learning rates: {self.lrs}")
        return self.lrs[0]

    def set_lr(self, k: int, lr: float) -> None:
        """Member k's learning rate from the next step on."""
        if not lr > 0:
            raise ValueError(f"lr={lr!r} must be > 0")
        self.lrs[k] = float(lr)

    @property
    def steps(self) -> int:
        """Steps taken."""
        return int(self.state["step"])

    def state_dict(self, k: int = 0) -> dict[str, Any]:
        """Member k's moments and the step count (CPU tensors, copies, on every device): what
        a single run's optimizer holds."""
        return {
            key: (v if key == "step" or v.numel() == 0 else v[k, : self.size]).to("cpu", copy=True)
            for key, v in self.state.items()
        }

    def load_state_dict(self, state: dict[str, Any], k: int = 0) -> None:
        """Restore a :meth:`state_dict` into member k in place (shared moments stay shared).
        The step count is shared: every member of a population must bring the same one."""
        for key, tensor in self.state.items():
            saved = torch.as_tensor(state[key])
            target = tensor if key == "step" or tensor.numel() == 0 else tensor[k, : self.size]
            if saved.shape != target.shape:
                raise ValueError(
                    f"optimizer state {key!r} has shape {tuple(saved.shape)}, expected {tuple(target.shape)}"
                )
            target.copy_(saved)
