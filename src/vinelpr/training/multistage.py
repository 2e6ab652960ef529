"""One optimisation step's gradients, in a single pass or by multistage backpropagation.

Multistage backpropagation (as in MinkLoc3Dv2) lets a large batch fit in memory:

1. forward every chunk without gradients and collect the descriptors;
2. compute the loss on the whole batch and its gradient with respect to the
   descriptors only;
3. forward each chunk again, now with gradients, and back-propagate that chunk's
   slice of the descriptor gradient.

The parameter gradients equal those of one pass over the same chunks: the random
state is replayed for every chunk (so dropout draws the same masks) and normalisation
running statistics are updated once, by the second pass. With models whose samples do
not interact (no batch statistics, or in eval mode), that is also the gradient of a
single forward of the whole batch.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from vinelpr.training.distributed import DistContext, all_gather_rows, gather_with_grad

__all__ = ["StepOutput", "compute_gradients", "preserved_norm_statistics"]

LossFn = Callable[[Tensor, Tensor, Tensor], tuple[Tensor, dict[str, float]]]


@dataclass(frozen=True)
class StepOutput:
    """Loss value, the loss's statistics and the whole batch's descriptors (detached)."""

    loss: float
    stats: dict[str, float]
    embeddings: Tensor


@contextlib.contextmanager
def preserved_norm_statistics(model: nn.Module) -> Iterator[None]:
    """Restore every batch-norm running statistic on exit (the no-gradient pass must not
    update them a second time)."""
    saved = []
    for module in model.modules():
        if isinstance(module, nn.modules.batchnorm._NormBase) and module.track_running_stats:
            buffers = (module.running_mean, module.running_var, module.num_batches_tracked)
            saved.append((buffers, [b.clone() if b is not None else None for b in buffers]))
    try:
        yield
    finally:
        with torch.no_grad():
            for buffers, copies in saved:
                for buffer, copy in zip(buffers, copies, strict=True):
                    if buffer is not None and copy is not None:
                        buffer.copy_(copy)


def _rng_state(device: torch.device) -> tuple[Tensor, Tensor | None]:
    cuda = torch.cuda.get_rng_state(device) if device.type == "cuda" else None
    return torch.get_rng_state(), cuda


def _set_rng_state(state: tuple[Tensor, Tensor | None], device: torch.device) -> None:
    torch.set_rng_state(state[0])
    if state[1] is not None:
        torch.cuda.set_rng_state(state[1], device)


def _no_sync(model: nn.Module, skip: bool) -> contextlib.AbstractContextManager[Any]:
    if skip and hasattr(model, "no_sync"):
        return model.no_sync()
    return contextlib.nullcontext()


def compute_gradients(
    model: nn.Module,
    chunks: Sequence[Any],
    loss_fn: LossFn,
    positives_mask: Tensor,
    negatives_mask: Tensor,
    *,
    multistage: bool = True,
    context: DistContext | None = None,
    share_sizes: Sequence[int] | None = None,
) -> StepOutput:
    """Accumulate into ``.grad`` the gradient of ``loss_fn`` over the whole batch.

    ``chunks`` are this process's collated model batches, in order; their descriptors,
    gathered over processes in rank order (``share_sizes[r]`` rows from rank r), form
    the batch the masks (B, B) describe. Under ``DistributedDataParallel`` the gradient
    is synchronised once, after the last chunk. Without multistage, every chunk is
    forwarded with gradients at once (under DDP: a single chunk). A batch that fits in
    one chunk takes that single pass too: its gradient is the same, for a third less work.
    """
    context = context or DistContext()
    device = context.device
    if not chunks:
        raise ValueError("compute_gradients needs at least one chunk")
    distributed = context.enabled
    scale = float(context.world_size) if hasattr(model, "no_sync") else 1.0
    if distributed and share_sizes is None:
        raise ValueError("distributed gradients need every rank's share size")

    if not multistage or len(chunks) == 1:
        if distributed and len(chunks) != 1 and hasattr(model, "no_sync"):
            raise ValueError("a single pass under DistributedDataParallel takes one chunk")
        local = torch.cat([model(chunk)["global"] for chunk in chunks])
        full = gather_with_grad(local, share_sizes, context.rank) if distributed else local
        loss, stats = loss_fn(full, positives_mask, negatives_mask)
        loss.backward()
        return StepOutput(float(loss.detach()), stats, full.detach())

    states = []
    pieces = []
    with torch.no_grad(), preserved_norm_statistics(model):
        for chunk in chunks:
            states.append(_rng_state(device))
            pieces.append(model(chunk)["global"])
    after = _rng_state(device)
    local = torch.cat(pieces)
    full = all_gather_rows(local, share_sizes) if distributed else local
    full = full.detach().requires_grad_(True)
    loss, stats = loss_fn(full, positives_mask, negatives_mask)
    (grad_full,) = torch.autograd.grad(loss, full)
    start = sum(share_sizes[: context.rank]) if distributed else 0
    grad_local = grad_full[start : start + local.shape[0]] * scale

    offset = 0
    for i, (chunk, state) in enumerate(zip(chunks, states, strict=True)):
        _set_rng_state(state, device)
        n = pieces[i].shape[0]
        with _no_sync(model, skip=i < len(chunks) - 1):
            out = model(chunk)["global"]
            out.backward(grad_local[offset : offset + n])
        offset += n
    _set_rng_state(after, device)
    return StepOutput(float(loss.detach()), stats, full.detach())
