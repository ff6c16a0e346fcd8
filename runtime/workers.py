"""A pool of worker processes for flights flown side by side (docs/architecture.md, "The offline
runner"): forked on Linux, so the workers inherit what the parent already loaded or compiled
(the controller registry, a compiled batch tick), and deaf to Ctrl-C, which reaches the whole
process group: only the parent acts on it, so a worker's flight is never cut mid-log.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import signal
import sys


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def flight_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A ProcessPoolExecutor of `workers` processes (forked on Linux) whose workers ignore SIGINT.
    Fork only from a process without threads of its own (a fork copies them mid-state)."""
    ctx = mp.get_context("fork") if sys.platform.startswith("linux") else None
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_ignore_sigint)
