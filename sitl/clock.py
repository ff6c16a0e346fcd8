"""Clocks of the SITL: the real-time deadline scheduler and the lockstep clock (DESIGN sections 3, 5).

Real time: ticks on an absolute deadline grid t0 + k * period. `DeadlineScheduler.wait`
sleeps until `spin_ns` before the next deadline and busy-waits the rest (the kernel
wakes a sleeper late by its timer slack plus scheduling; the spin absorbs that). A
tick that starts late is not skipped: the scheduler returns at once for every missed
deadline, so the missed ticks run back to back and the grid never drifts. Only a
stall longer than `max_catch_up_ns` (the process was stopped, the machine paused)
re-anchors the grid; the skipped ticks are counted in `skipped_ticks`.

Lockstep: the vehicle clock only moves when a setpoint asks; `lockstep_ticks` is the
pure rule that says how many 1 ms ticks a setpoint stamped `time_boot_ms` runs.

The OS knobs (`set_timer_slack_ns`, `try_realtime_scheduling`) fail quietly and say
whether they took effect.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import time
from dataclasses import dataclass
from typing import Callable

log = logging.getLogger("sitl.clock")

PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30

#: Default spin before a deadline: sleep until this long before it, then busy-wait.
DEFAULT_SPIN_NS = 200_000
#: A stall longer than this re-anchors the deadline grid instead of running the backlog.
DEFAULT_MAX_CATCH_UP_NS = 1_000_000_000


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name or "libc.so.6", use_errno=True)
    except OSError:
        return None


def set_timer_slack_ns(slack_ns: int) -> bool:
    """Set the calling thread's timer slack (Linux prctl); False where not permitted or not Linux."""
    libc = _libc()
    if libc is None or not hasattr(libc, "prctl"):
        return False
    rc = libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(int(slack_ns)), ctypes.c_ulong(0), ctypes.c_ulong(0),
                    ctypes.c_ulong(0))
    return rc == 0


def get_timer_slack_ns() -> int | None:
    """The calling thread's timer slack in ns, or None where it cannot be read."""
    libc = _libc()
    if libc is None or not hasattr(libc, "prctl"):
        return None
    rc = libc.prctl(PR_GET_TIMERSLACK, ctypes.c_ulong(0), ctypes.c_ulong(0), ctypes.c_ulong(0), ctypes.c_ulong(0))
    return None if rc < 0 else int(rc)


@dataclass(frozen=True, slots=True)
class RealtimeResult:
    """What `try_realtime_scheduling` achieved: SCHED_FIFO priority (0 = not set), the nice
    value it fell back to (None = unchanged) and the CPU set."""

    fifo_priority: int
    nice: int | None
    cpus: tuple[int, ...]
    message: str


#: Fallback when SCHED_FIFO is refused: a higher CFS weight.
FALLBACK_NICE = -10


def try_realtime_scheduling(priority: int = 50, cpu: int | None = None) -> RealtimeResult:
    """Ask for SCHED_FIFO at `priority` (else nice -10) and pin to `cpu` (default: the last CPU).

    Applies to the calling thread (Linux: the process's main thread). Falls back quietly;
    the result says what took effect.
    """
    msgs = []
    prio = 0
    nice = None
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
        self.skipped_ticks = 0
        self.resyncs = 0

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
            log.warning("loop stalled for %.1f ms: re-anchoring the tick grid, %d ticks skipped",
                        (now - deadline) / 1e6, missed)
            deadline += missed * self.period_ns
        else:
            sleep_until = deadline - self.spin_ns
            if now < sleep_until:
                self._sleep((sleep_until - now) * 1e-9)
                now = self._now()
            while now < deadline:
                now = self._now()
        self._next_ns = deadline + self.period_ns
        return deadline, now

    def time_to_deadline_ns(self) -> int:
        """How long until the next deadline (negative when already late)."""
        return self.next_deadline_ns - self._now()


def lockstep_ticks(vehicle_t_ns: int, stamp_ms: int, tick_ns: int, max_step_ns: int) -> int:
    """Ticks a lockstep setpoint stamped `stamp_ms` runs from vehicle time vehicle_t_ns.

    0 for a setpoint from the past or the present; otherwise enough ticks to reach the
    stamp, at most max_step_ns of vehicle time.
    """
    target_ns = int(stamp_ms) * 1_000_000
    ahead_ns = target_ns - vehicle_t_ns
    if ahead_ns <= 0:
        return 0
    return min(ahead_ns, max_step_ns) // tick_ns


class WallTimer:
    """A periodic wall-clock timer: due(now_ns) is True once per period (no catch-up bursts)."""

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
