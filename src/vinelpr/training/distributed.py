"""Data-parallel training over processes started by ``torchrun``.

``torchrun --nproc_per_node N -m vinelpr train ...`` sets ``RANK``, ``WORLD_SIZE`` and
``LOCAL_RANK``; :func:`init_distributed` joins the process group (``nccl`` on CUDA,
``gloo`` on CPU). Every rank processes its own contiguous share of each global batch;
the descriptors are all-gathered (with gradient) so the loss sees the whole batch, and
the model is wrapped in ``DistributedDataParallel``. Only rank 0 writes files.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor

from vinelpr.errors import ConfigError

__all__ = [
    "DistContext",
    "all_gather_rows",
    "broadcast_flag",
    "gather_with_grad",
    "init_distributed",
    "resolve_device",
    "shutdown_distributed",
]


@dataclass(frozen=True)
class DistContext:
    """Rank, number of processes and the device of this process."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    owns_group: bool = False

    @property
    def enabled(self) -> bool:
        """True when several processes train together."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """True on the process that logs and writes files (rank 0)."""
        return self.rank == 0

    def barrier(self) -> None:
        """Wait for every process (no-op when alone)."""
        if self.enabled:
            dist.barrier()


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> ``cuda:<local_rank>`` when CUDA is available, else ``cpu``."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        name = f"cuda:{local_rank}"
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise ConfigError(f"train.device: {exc}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"train.device is {name!r} but CUDA is not available")
    return device


def init_distributed(device: str = "auto") -> DistContext:
    """The context of this process; joins the process group when torchrun started it."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    resolved = resolve_device(device, local_rank)
    if world_size <= 1:
        return DistContext(device=resolved)
    owns = False
    if not dist.is_initialized():
        backend = "nccl" if resolved.type == "cuda" else "gloo"
        if resolved.type == "cuda":
            torch.cuda.set_device(resolved)
        dist.init_process_group(backend=backend)
        owns = True
    return DistContext(dist.get_rank(), dist.get_world_size(), local_rank, resolved, owns)


def shutdown_distributed(context: DistContext, wait_for_peers: bool = True) -> None:
    """Leave the process group if :func:`init_distributed` joined it.

    With ``wait_for_peers`` (a rank that finished normally) every rank first meets at a
    barrier: without it, gloo ranks that tore their group down while a peer's last
    collective was still in flight aborted at exit ("terminate called without an active
    exception") in 1 to 5 of 8 runs of the two-process test; with it, in none of 32. A
    rank leaving on an error does not wait.
    """
    if context.owns_group and dist.is_initialized():
        if wait_for_peers:
            context.barrier()
        dist.destroy_process_group()


def all_gather_rows(x: Tensor, sizes: Sequence[int]) -> Tensor:
    """Concatenate every rank's rows (rank order); ``sizes[r]`` rows come from rank r.

    Shares may differ in length: they are padded to the longest for the collective.
    """
    longest = max(sizes)
    padded = x.new_zeros((longest, *x.shape[1:]))
    padded[: x.shape[0]] = x
    parts = [torch.empty_like(padded) for _ in sizes]
    dist.all_gather(parts, padded.contiguous())
    return torch.cat([part[:n] for part, n in zip(parts, sizes, strict=True)])


class _GatherWithGrad(torch.autograd.Function):
    """All-gather whose backward sums the gradients of every rank and keeps this rank's
    rows; under DDP's gradient averaging this yields the single-process gradient."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, sizes: tuple[int, ...], rank: int) -> Tensor:
        ctx.sizes = sizes
        ctx.rank = rank
        return all_gather_rows(x, sizes)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None, None]:
        grad = grad.contiguous()
        dist.all_reduce(grad, op=dist.ReduceOp.SUM)
        start = sum(ctx.sizes[: ctx.rank])
        return grad[start : start + ctx.sizes[ctx.rank]], None, None


def gather_with_grad(x: Tensor, sizes: Sequence[int], rank: int) -> Tensor:
    """:func:`all_gather_rows` that back-propagates to this rank's rows."""
    return _GatherWithGrad.apply(x, tuple(int(s) for s in sizes), int(rank))


def broadcast_flag(value: bool, context: DistContext) -> bool:
    """Rank 0's ``value`` on every rank."""
    if not context.enabled:
        return value
    flag = torch.tensor([1 if value else 0], dtype=torch.int64, device=_comm_device(context))
    dist.broadcast(flag, src=0)
    return bool(flag.item())


def _comm_device(context: DistContext) -> torch.device:
    return context.device if dist.get_backend() == "nccl" else torch.device("cpu")
