"""A pool of worker processes for flights flown side by side (docs/architecture.md, "The offline
runner"): forked on Linux when that is safe, so the workers inherit what the parent already
loaded or compiled (the controller registry, a compiled batch tick), and deaf to Ctrl-C, which
reaches the whole process group: only the parent acts on it, so a worker's flight is never cut
mid-log.

A fork copies only the thread that forks: a lock another thread held at that moment stays held
in the child for ever (logging's, an allocator's, a queue's). So the pool forks only from a
process whose calling thread is its only Python thread (`threading.active_count() == 1`, the
case of `sitl sim` and `sitl campaign`); otherwise (a library caller with threads of its own, a
test runner) it uses "forkserver": workers start from a clean server process and import what they
need (slower to start, nothing inherited, nothing copied mid-state). `start_method` says which.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import signal
import sys
import threading

__all__ = ["flight_pool", "start_method"]


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from runtime.worker_pool import die_with_parent  # here: worker_pool imports this module

    die_with_parent()  # never an orphan: SIGKILL when the parent goes


def start_method() -> str | None:
    """How flight_pool starts its workers here: "fork" (Linux, no other Python thread running),
    "forkserver" (Linux with other threads), None (the platform's default: spawn)."""
    if not sys.platform.startswith("linux"):
        return None
    return "fork" if threading.active_count() == 1 else "forkserver"


def flight_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A ProcessPoolExecutor of `workers` processes whose workers ignore SIGINT, started as
    `start_method()` says (forked only from a process without other threads)."""
    method = start_method()
    ctx = mp.get_context(method) if method is not None else None
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_ignore_sigint)
