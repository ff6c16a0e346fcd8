"""The engine's CPU priority above the UI's (docs/architecture.md, "Timing and threads").

The engine child's setpoint streamer runs under SCHED_FIFO where permitted, but it needs the
GIL of its process, and the thread holding it (the link's receive thread parsing a frame,
the serving thread decoding telemetry, the recorder) is an ordinary thread: on a busy
two-core machine it is preempted by the UI's rendering, or by anything else, while it holds
the GIL, and the setpoint waits until it runs again. So:

- the engine child, first thing, gives all its threads nice `ENGINE_NICE` (-10, what the
  SITL's loop falls back to: runtime.realtime.FALLBACK_NICE; threads started later inherit
  it) and says whether that was permitted (lowering a nice value needs CAP_SYS_NICE or
  RLIMIT_NICE); where it was refused, the UI's process puts every thread of its own
  `UI_NICE` (+10) nicer instead (always permitted);
- once it streams in real time (its SITL, if it starts one, already started: that keeps
  ordinary scheduling), its real-time policy (runtime.realtime_policy, which the engine
  child's entry point hands its session) has `fifo_threads` put every thread of the engine child under
  SCHED_FIFO at `ENGINE_THREAD_FIFO` (5, below the streamer's 10 and the SITL loop's 50):
  then no ordinary process, the UI or any other, preempts a thread that holds the
  streamer's GIL. Those threads block on sockets, queues and timers and hold the CPU for
  short pieces of work (a frame's parse, a telemetry batch, a recorder slice); the kernel's
  real-time throttling (95 % of each second) bounds them. Refused without the privilege,
  it changes nothing. Never in the UI's own process, never in lockstep (no real-time stream).

Linux: nice values and policies are per thread (NPTL), so each thread of /proc/self/task is
set; a thread started later inherits its starter's. Elsewhere nothing is done. Measured
with benchmarks/bench_tui.py (the README has the table).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

#: the engine child's nice value (all its threads), where permitted
ENGINE_NICE = -10
#: the UI's nice increment where the engine's could not be lowered (CFS weight 110 against 1024)
UI_NICE = 10
#: SCHED_FIFO priority of the engine child's other threads while it streams in real time, below
#: the streamer's own (gcs.engine.session's streamer_fifo_priority, 10) and the SITL loop's (50)
ENGINE_THREAD_FIFO = 5

_TASKS = "/proc/self/task"
_MIN_NICE, _MAX_NICE = -20, 19


@dataclass(frozen=True, slots=True)
class Renice:
    """What `shift_priority`/`set_priority` did: each thread's nice value before (thread id ->
    nice), the value or increment asked for, and why it was not done ("" when it was)."""

    before: dict[int, int] = field(default_factory=dict)
    asked: int = 0
    error: str = ""

    @property
    def applied(self) -> bool:
        return bool(self.before) and not self.error


def thread_ids() -> list[int]:
    """The kernel thread ids of this process (Linux: /proc/self/task), else the calling thread's."""
    try:
        return sorted(int(name) for name in os.listdir(_TASKS))
    except OSError:
        return [threading.get_native_id()]


def _supported() -> bool:
    return hasattr(os, "getpriority") and hasattr(os, "setpriority") and os.path.isdir(_TASKS)


def _renice(asked: int, new_value: Callable[[int], int]) -> Renice:
    if not _supported():
        return Renice(asked=asked, error="per-thread nice values are Linux only")
    before: dict[int, int] = {}
    for tid in thread_ids():
        try:
            old = os.getpriority(os.PRIO_PROCESS, tid)
            os.setpriority(os.PRIO_PROCESS, tid, max(_MIN_NICE, min(_MAX_NICE, new_value(old))))
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        except OSError as exc:
            undone = Renice(before, asked)
            restore(undone)
            return Renice({}, asked, f"nice refused: {exc.strerror}")
        before[tid] = old
    return Renice(before, asked)


def set_priority(nice: int = ENGINE_NICE) -> Renice:
    """Every thread of this process to nice value `nice` (lowering it needs CAP_SYS_NICE: refused
    otherwise, then nothing is changed and the error says why)."""
    return _renice(nice, lambda _old: nice)


def shift_priority(increment: int = UI_NICE) -> Renice:
    """Every thread of this process `increment` nicer than it is (at most 19; > 0 is always permitted)."""
    if increment == 0:
        return Renice(error="no increment")
    return _renice(increment, lambda old: old + increment)


def restore(done: Renice) -> bool:
    """Give every thread of this process back the value it had before (a thread started since:
    this process's main thread's value before). False where that is not permitted (lowering)."""
    if not done.before:
        return True
    default = done.before.get(os.getpid(), min(done.before.values()))
    ok = True
    for tid in thread_ids():
        try:
            os.setpriority(os.PRIO_PROCESS, tid, done.before.get(tid, default))
        except ProcessLookupError:
            continue
        except OSError:
            ok = False
    return ok


def _sched_supported() -> bool:
    return hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_FIFO") and _supported()


def fifo_threads(priority: int, tids: Iterable[int]) -> dict[int, tuple[int, int]]:
    """SCHED_FIFO at `priority` for the threads `tids` (kernel thread ids: the caller's own, or,
    for an entry point that owns its process, `thread_ids()`), those not already real-time
    (the streamer keeps its own, higher one). Threads they start inherit it. Returns each
    changed thread's (policy, priority) before, for `restore_threads`. Refused without
    CAP_SYS_NICE / RLIMIT_RTPRIO: then nothing changes and {} is returned."""
    if not _sched_supported():
        return {}
    done: dict[int, tuple[int, int]] = {}
    for tid in tids:
        try:
            old = os.sched_getscheduler(tid)
            if old != os.SCHED_OTHER:
                continue
            old_prio = os.sched_getparam(tid).sched_priority
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        except OSError:
            restore_threads(done, priority, frozenset(done))
            return {}
        done[tid] = (old, old_prio)
    return done


def restore_threads(before: dict[int, tuple[int, int]], priority: int, known: frozenset[int]) -> list[int]:
    """Undo `fifo_threads(priority, ...)` that returned `before`: each of those threads back to its
    policy before, and every thread not in `known` (started since, so by a raised thread, whose
    setting it inherited) found at SCHED_FIFO `priority` back to ordinary scheduling, so a process
    that goes on after its stream and the processes it starts later are not left real-time.
    The thread ids changed."""
    if not _sched_supported():
        return []
    done: list[int] = []
    for tid in thread_ids():
        try:
            if tid in before:
                policy, prio = before[tid]
            elif tid not in known and (os.sched_getscheduler(tid) == os.SCHED_FIFO
                                       and os.sched_getparam(tid).sched_priority == priority):
                policy, prio = os.SCHED_OTHER, 0
            else:
                continue
            os.sched_setscheduler(tid, policy, os.sched_param(prio))
        except OSError:  # the thread ended meanwhile (ProcessLookupError) or it is not ours to change
            continue
        done.append(tid)
    return done
