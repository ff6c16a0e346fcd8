"""Real-time scheduling shared by the SITL's 1 kHz loop and the GCS's 5 ms setpoint streamer.

- `wait_until_ns` / `DeadlineScheduler`: absolute deadlines, sleep-then-spin. asyncio's
  timers round up to whole milliseconds, and `time.sleep` wakes late by the kernel's
  timer slack plus scheduling, so a waiter sleeps until `spin_ns` before the deadline
  and busy-waits the rest. The grid t0 + k * period never drifts: a late tick is not
  skipped, the missed deadlines return at once so their ticks run back to back; only a
  stall longer than `max_catch_up_ns` re-anchors the grid (the skipped ticks are
  counted). A caller that wants to skip rather than catch up (the streamer: a stale
  setpoint is useless) sets `max_catch_up_ns` below one period.
- OS knobs: `set_timer_slack_ns` (prctl PR_SET_TIMERSLACK, per thread),
  `try_fifo_priority` and `try_realtime_scheduling` (SCHED_FIFO, else nice -10, and
  pinning to one CPU). They fail quietly where not permitted or not Linux and say what
  took effect; none is applied at import.

Clocks and sleep functions are injectable so tests drive the waits on a fake clock.
See docs/architecture.md, "Timing and threads".
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import ctypes

__all__ = [
    "DEFAULT_MAX_CATCH_UP_NS", "DEFAULT_SPIN_NS", "FALLBACK_NICE", "SPIN_ENV", "DeadlineScheduler", "RealtimeResult",
    "WallTimer", "get_timer_slack_ns", "set_timer_slack_ns", "spin_ns_from_env", "try_fifo_priority",
    "try_realtime_scheduling", "wait_until_ns",
]

PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30

#: Default spin before a deadline: sleep until this long before it, then busy-wait.
DEFAULT_SPIN_NS = 200_000
#: The environment variable an entry point reads for its spin when no option gives one, in us
#: (a test harness running many vehicles on two cores sets 0: the waits sleep, no CPU is burnt)
SPIN_ENV = "RDCDRC_SPIN_US"
#: A stall longer than this re-anchors the deadline grid instead of running the backlog.
DEFAULT_MAX_CATCH_UP_NS = 1_000_000_000
#: Fallback when SCHED_FIFO is refused: a higher CFS weight.
FALLBACK_NICE = -10


def spin_ns_from_env(environ: Mapping[str, str]) -> int | None:
    """The spin an entry point uses when no option gives one: `$RDCDRC_SPIN_US` (us, >= 0) in ns,
    or None when unset. ValueError, saying what to set, for a value that is not a number >= 0."""
    text = environ.get(SPIN_ENV)
    if text is None or text.strip() == "":
        return None
    try:
        spin_us = float(text)
    except ValueError:
        spin_us = math.nan
    if not 0 <= spin_us < math.inf:
        raise ValueError(f"{SPIN_ENV}={text!r} is not a number of microseconds >= 0 (unset it, or set e.g. 0 or 200)")
    return int(spin_us * 1000)


def _libc() -> ctypes.CDLL | None:
    import ctypes.util  # lazily: only the prctl knobs need it, not every importer of this module

    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name or "libc.so.6", use_errno=True)
    except OSError:
        return None


def set_timer_slack_ns(slack_ns: int) -> bool:
    """Set the calling thread's timer slack (Linux prctl); False where not permitted or not Linux."""
    import ctypes

    libc = _libc()
    if libc is None or not hasattr(libc, "prctl"):
        return False
    rc = libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(int(slack_ns)), ctypes.c_ulong(0), ctypes.c_ulong(0),
                    ctypes.c_ulong(0))
    return bool(rc == 0)


def get_timer_slack_ns() -> int | None:
    """The calling thread's timer slack in ns, or None where it cannot be read."""
    import ctypes

    libc = _libc()
    if libc is None or not hasattr(libc, "prctl"):
        return None
    rc = libc.prctl(PR_GET_TIMERSLACK, ctypes.c_ulong(0), ctypes.c_ulong(0), ctypes.c_ulong(0), ctypes.c_ulong(0))
    return None if rc < 0 else int(rc)


def try_fifo_priority(priority: int) -> bool:
    """SCHED_FIFO at `priority` for the calling thread; False (nothing changed) where refused."""
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, ValueError):
        return False
    return True


@dataclass(frozen=True, slots=True)
class RealtimeResult:
    """What `try_realtime_scheduling` achieved: SCHED_FIFO priority (0 = not set), the nice
    value it fell back to (None = unchanged), the CPU set (empty = not pinned) and why not."""

    fifo_priority: int
    nice: int | None
    cpus: tuple[int, ...]
    message: str


def try_realtime_scheduling(priority: int = 50, cpu: int | None = None, *, pin: bool = True) -> RealtimeResult:
    """Ask for SCHED_FIFO at `priority` (else nice -10) and, with `pin`, pin to `cpu` (default: the last CPU).

    Applies to the calling thread (Linux: the process's main thread when called from it).
    Falls back quietly; the result says what took effect.
    """
    msgs: list[str] = []
    prio = 0
    nice: int | None = None
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_FIFO"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            prio = priority
        except (OSError, ValueError) as exc:
            msgs.append(f"SCHED_FIFO refused ({exc})")
    else:
        msgs.append("SCHED_FIFO not available")
    if prio == 0 and hasattr(os, "setpriority"):
        try:
            os.setpriority(os.PRIO_PROCESS, 0, FALLBACK_NICE)
            nice = FALLBACK_NICE
        except OSError as exc:
            msgs.append(f"nice {FALLBACK_NICE} refused ({exc})")
    cpus: tuple[int, ...] = ()
    if pin:
        if hasattr(os, "sched_setaffinity"):
            try:
                allowed = sorted(os.sched_getaffinity(0))
                target = allowed[-1] if cpu is None else cpu
                os.sched_setaffinity(0, {target})
                cpus = (target,)
            except (OSError, ValueError) as exc:
                msgs.append(f"CPU affinity refused ({exc})")
        else:
            msgs.append("CPU affinity not available")
    return RealtimeResult(prio, nice, cpus, "; ".join(msgs) or "ok")


def wait_until_ns(deadline_ns: int, spin_ns: int = DEFAULT_SPIN_NS,
                  now_ns: Callable[[], int] = time.perf_counter_ns,
                  sleep: Callable[[float], None] = time.sleep) -> int:
    """Sleep until `spin_ns` before `deadline_ns` (on now_ns's scale), spin the rest; returns now_ns() on return.

    Returns at once when the deadline has passed.
    """
    now = now_ns()
    while now < deadline_ns:
        remaining = deadline_ns - now
        if remaining > spin_ns:
            sleep((remaining - spin_ns) * 1e-9)
            now = now_ns()
            continue
        while now < deadline_ns:
            now = now_ns()
    return now


class DeadlineScheduler:
    """Absolute-deadline ticks: wait() returns at each deadline of the grid t0 + k * period_ns.

    now_ns is the clock (time.perf_counter_ns, CLOCK_MONOTONIC on Linux); sleep is
    time.sleep. Both are injectable for tests.
    """

    def __init__(self, period_ns: int, spin_ns: int = DEFAULT_SPIN_NS,
                 max_catch_up_ns: int = DEFAULT_MAX_CATCH_UP_NS,
                 now_ns: Callable[[], int] = time.perf_counter_ns,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if period_ns <= 0:
            raise ValueError("period_ns must be positive")
        self.period_ns = int(period_ns)
        self.spin_ns = max(0, int(spin_ns))
        self.max_catch_up_ns = int(max_catch_up_ns)
        self._now = now_ns
        self._sleep = sleep
        self._next_ns: int | None = None
        #: Ticks skipped by re-anchoring after stalls, and how many re-anchorings.
        self.skipped_ticks = 0
        self.resyncs = 0
        #: Length of the last stall that re-anchored the grid (ns), for the caller to report.
        self.last_stall_ns = 0

    def start(self, t0_ns: int | None = None) -> int:
        """Anchor the grid; the first deadline is t0_ns (default: now). Returns it."""
        self._next_ns = self._now() if t0_ns is None else int(t0_ns)
        return self._next_ns

    @property
    def next_deadline_ns(self) -> int:
        if self._next_ns is None:
            raise RuntimeError("DeadlineScheduler.start() was not called")
        return self._next_ns

    def wait(self) -> tuple[int, int]:
        """Wait for the next deadline; returns (deadline_ns, start_ns) and moves the grid one period on.

        Returns at once when the deadline has passed (a late tick: the caller counts it).
        """
        deadline = self.next_deadline_ns
        now = self._now()
        if now - deadline > self.max_catch_up_ns:
            missed = (now - deadline) // self.period_ns
            self.skipped_ticks += missed
            self.resyncs += 1
            self.last_stall_ns = now - deadline
            deadline += missed * self.period_ns
        elif now < deadline:
            now = wait_until_ns(deadline, self.spin_ns, self._now, self._sleep)
        self._next_ns = deadline + self.period_ns
        return deadline, now

    def time_to_deadline_ns(self) -> int:
        """How long until the next deadline (negative when already late)."""
        return self.next_deadline_ns - self._now()


class WallTimer:
    """A periodic timer: due(now_ns) is True once per period (no catch-up bursts)."""

    def __init__(self, period_ns: int, first_ns: int) -> None:
        self.period_ns = int(period_ns)
        self._next_ns = int(first_ns)

    def due(self, now_ns: int) -> bool:
        if now_ns < self._next_ns:
            return False
        self._next_ns += self.period_ns
        if self._next_ns <= now_ns:
            self._next_ns = now_ns + self.period_ns
        return True

    @property
    def next_ns(self) -> int:
        return self._next_ns
