"""How much device memory a population needs, checked before it trains.

The estimate counts what lives on the device per member: the parameters, Adam's three
moment rows and the gradient buffer, one update's forward activations (every layer's input
and LeakyReLU mask at the update's batch), the rollout, and the simulator's state and
ray-block temporaries of its envs, plus a factor for the allocator's caching and the
temporaries of elementwise expressions. ``benchmarks/gpu_population.py`` reports the measured
peak next to it.
"""

from __future__ import annotations

import math

from lwh.engine import Engine

#: Float32 bytes; the simulator computes in float64.
F32, F64 = 4, 8
#: The caching allocator's and the elementwise temporaries' share over the counted tensors.
OVERHEAD = 2.0
#: The share of the free memory a population may plan to use.
HEADROOM = 0.9


def member_bytes(
    sizes: list[int], row: int, num_envs: int, t_max: int, grad_groups: int, block_cells: int, rays: int
) -> int:
    """Estimated device bytes of one member of an on-policy population.

    Args:
        sizes: the network's widths, observation to heads.
        row: a member's parameter row (padded).
        num_envs: J, the member's envs; t_max: the rollout's steps.
        grad_groups: gradient rows the update keeps at once (J for ``update=a3c``, else 1).
        block_cells: cells of the block around each UAV that the rays test; rays: range finders.
    """
    params = F32 * row * (1 + 3 + grad_groups)
    batch = num_envs * t_max
    activations = F32 * batch * (sum(sizes) + sum(sizes[1:-1]) + sizes[-1]) * 2  # forward + backward
    obs, act = sizes[0], (sizes[-1] - 1) // 2
    rollout = F32 * batch * (obs + 4 * act + 5)
    simulator = F64 * num_envs * (block_cells * rays * 8 + 4 * obs + 64)
    return int(OVERHEAD * (params + activations + rollout + simulator))


def free_bytes(engine: Engine) -> int | None:
    """Free memory of ``engine``'s device (None on the CPU: the host's memory is not checked)."""
    if not engine.device.startswith("cuda"):
        return None
    import torch

    return int(torch.cuda.mem_get_info(engine.device)[0])


def check_fits(engine: Engine, members: int, per_member: int) -> None:
    """Refuse a population that would not fit in its device's free memory.

    Raises:
        ValueError: naming the population, the estimate per member, the free memory and the
            largest population that fits.
    """
    free = free_bytes(engine)
    if free is None:
        return
    budget = HEADROOM * free
    if members * per_member > budget:
        fits = max(0, math.floor(budget / per_member))
        raise ValueError(
            f"a population of {members} members needs about {members * per_member / 2**20:,.0f} MiB on "
            f"{engine.device} ({per_member / 2**20:,.1f} MiB each, estimated); {free / 2**20:,.0f} MiB are "
            f"free there: at most {fits} members fit (hydra.launcher.max_members={fits})"
        )


def peak_bytes(engine: Engine) -> int | None:
    """The most memory this process has held on ``engine``'s CUDA device (None on the CPU)."""
    if not engine.device.startswith("cuda"):
        return None
    import torch

    return int(torch.cuda.max_memory_allocated(engine.device))
