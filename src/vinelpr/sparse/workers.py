"""Product workers: the per-offset matrix products of a convolution split over threads.

On a CPU whose other cores are busy (a robot's drivers, SLAM and planning), a team of
OpenMP threads waits at its barriers and loses many times its idle speed; a single torch
thread stays steady but leaves the second core idle. With ``set_product_workers(2)`` and
one torch thread, the coarse levels' per-offset products (small matrices against wide
weights: the bulk of a MinkUNeXt-VINE forward) are split between the calling thread and
one helper thread, each writing its own rows of the result, so results are bit-identical
to the serial order. On larger maps the per-offset forward splits its output rows in
two halves instead, gathers, products and scatters included; every output row adds its
offsets in the serial order, and the products of half the rows equal those of all rows
wherever the matrix product's rows do not depend on the row count (tested). A waiting
thread sleeps instead of spinning.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import torch

__all__ = ["product_workers", "run_split", "set_product_workers"]

#: Fewest multiply-adds a split must carry (below, handing work to a thread costs more).
MIN_SPLIT_WORK = 4_000_000


class _State:
    workers = 1
    pool: ThreadPoolExecutor | None = None


def set_product_workers(workers: int) -> int:
    """Use ``workers`` threads (1 or 2) for the per-offset products; returns the previous."""
    if workers not in (1, 2):
        raise ValueError(f"product workers must be 1 or 2, got {workers}")
    previous = _State.workers
    _State.workers = workers
    if workers > 1 and _State.pool is None:
        _State.pool = ThreadPoolExecutor(
            max_workers=workers - 1, thread_name_prefix="vinelpr", initializer=_one_thread
        )
    return previous


def _reset_in_child() -> None:
    """A forked child has no helper thread: it starts with one product worker."""
    _State.workers = 1
    _State.pool = None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_reset_in_child)


def _one_thread() -> None:
    """The helper computes single-threaded too (OpenMP thread counts are per thread)."""
    torch.set_num_threads(1)


def product_workers() -> int:
    """Threads the per-offset products use (1: the calling thread only)."""
    return _State.workers


def run_split(run: Callable[[Sequence[int]], None], items: Sequence[int], work: int) -> None:
    """``run(items)``, split in two halves over two threads when product workers are on,
    torch runs one intra-op thread, and ``work`` (multiply-adds) is large enough."""
    if (
        _State.workers < 2
        or _State.pool is None
        or len(items) < 2
        or work < MIN_SPLIT_WORK
        or torch.get_num_threads() != 1
    ):
        run(items)
        return
    half = len(items) // 2
    inference = torch.is_inference_mode_enabled()
    helper = _State.pool.submit(_as_caller, run, items[half:], inference)
    run(items[:half])
    helper.result()


def _as_caller(run: Callable[[Sequence[int]], None], items: Sequence[int], inference: bool) -> None:
    """``run(items)`` on the helper thread in the caller's grad modes (they are per thread):
    no autograd, and inference mode when the caller is in it."""
    with torch.inference_mode(inference), torch.no_grad():
        run(items)
