"""Options the benchmark scripts share."""

from __future__ import annotations

import argparse


def add_malloc_option(parser: argparse.ArgumentParser) -> None:
    """``--default-malloc``: leave glibc's malloc at its defaults instead of
    :func:`vinelpr.system.keep_freed_memory`, which the ``vinelpr`` command applies."""
    parser.add_argument(
        "--default-malloc",
        action="store_true",
        help="leave glibc's malloc at its defaults (otherwise it keeps freed memory, as the "
        "vinelpr command does: vinelpr.system.keep_freed_memory; glibc's adaptive defaults "
        "make page faults depend on what ran before)",
    )


def apply_malloc_option(default_malloc: bool) -> bool:
    """Keep freed memory as the ``vinelpr`` command does unless ``default_malloc``; returns
    whether it is kept (see :func:`malloc_setting`)."""
    from vinelpr.system import keep_freed_memory

    return not default_malloc and keep_freed_memory()


def malloc_setting(kept: bool) -> str:
    """The malloc setting in words, for a benchmark's header line."""
    return "malloc keeps freed memory (as the vinelpr command)" if kept else "malloc's defaults"
