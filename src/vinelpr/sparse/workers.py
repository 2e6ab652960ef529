"""Product workers: the per-offset matrix products of a convolution split over threads.

On a CPU whose other cores are busy (a robot's drivers, SLAM and planning), a team of
OpenMP threads waits at its barriers and loses many times its idle speed; a single torch
thread stays steady but leaves the second core idle. With ``set_product_workers(2)`` and
one torch thread, the coarse levels' per-offset products (small matrices against wide
weights: the bulk of a MinkUNeXt-VINE forward) are shared between the calling thread and
one helper thread, each writing its own rows of the result, so results are bit-identical
to the serial order. On larger maps the per-offset forward splits its output rows in
two halves instead, gathers, products and scatters included; every output row adds its
offsets in the serial order, and the products of half the rows equal those of all rows
wherever the matrix product's rows do not depend on the row count (tested). Items are
handed out one at a time to whichever thread is free, so the caller never waits for a
helper that the scheduler holds back: it runs the remaining items itself. A waiting
thread sleeps instead of spinning.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import torch

__all__ = ["product_workers", "run_split", "set_product_workers", "sharing", "splits"]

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


def sharing() -> bool:
    """Whether :func:`run_split` shares work with the helper now: product workers on and
    torch on one intra-op thread (it then needs only two items and enough work)."""
    return _State.workers >= 2 and _State.pool is not None and torch.get_num_threads() == 1


def splits(items: int, work: int) -> bool:
    """Whether :func:`run_split` shares ``items`` carrying ``work`` multiply-adds."""
    return sharing() and items >= 2 and work >= MIN_SPLIT_WORK


class _Claims:
    """Items handed out one at a time to whichever thread asks first; the caller waits
    only for the items the helper has taken, not for a helper still waiting to run."""

    def __init__(self, count: int) -> None:
        self.count = count
        self.next = 0
        self.helper_busy = 0
        self.error: BaseException | None = None
        self.changed = threading.Condition()

    def take(self, by_helper: bool) -> int | None:
        """The next item's position, or None when all are taken (or one failed)."""
        with self.changed:
            if self.next >= self.count or self.error is not None:
                return None
            self.next += 1
            if by_helper:
                self.helper_busy += 1
            return self.next - 1

    def stop(self, error: BaseException) -> None:
        """Hand out nothing more (an item failed)."""
        with self.changed:
            if self.error is None:
                self.error = error

    def helper_done(self) -> None:
        with self.changed:
            self.helper_busy -= 1
            self.changed.notify_all()

    def wait_for_helper(self) -> None:
        with self.changed:
            while self.helper_busy:
                self.changed.wait()


def run_split(run: Callable[[Sequence[int]], None], items: Sequence[int], work: int) -> None:
    """``run(items)``, shared item by item between the calling thread and the helper when
    product workers are on, torch runs one intra-op thread, and ``work`` (multiply-adds)
    is large enough: whichever thread is free runs the next item, so a helper that the
    scheduler holds back (a busy CPU) costs no waiting; the caller then runs its share.
    Each item must write its own rows: results do not depend on which thread ran it."""
    if not splits(len(items), work):
        run(items)
        return
    claims = _Claims(len(items))
    inference = torch.is_inference_mode_enabled()
    _State.pool.submit(_as_helper, run, items, claims, inference)
    try:
        while (i := claims.take(by_helper=False)) is not None:
            run(items[i : i + 1])
    except BaseException as error:
        claims.stop(error)
        raise
    finally:
        claims.wait_for_helper()
    if claims.error is not None:
        raise claims.error


def _as_helper(
    run: Callable[[Sequence[int]], None], items: Sequence[int], claims: _Claims, inference: bool
) -> None:
    """The helper's share of ``items``, in the caller's grad modes (they are per thread):
    no autograd, and inference mode when the caller is in it."""
    with torch.inference_mode(inference), torch.no_grad():
        while (i := claims.take(by_helper=True)) is not None:
            try:
                run(items[i : i + 1])
            except BaseException as error:
                claims.stop(error)
            finally:
                claims.helper_done()
