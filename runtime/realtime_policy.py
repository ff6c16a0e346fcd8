"""What an entry point asks of its process's scheduling, applied and undone in one place.

The library never changes the process it runs in on its own: `GcsSession`, `gcs.script`
and the pytest plugin leave the GIL's switch interval, the threads' scheduling and the
environment as they found them. An entry point that owns its process (the `sitl` server,
headless `gcs fly`, the TUI's engine child) hands a `RealtimePolicy` to what it runs; that
applies it once it streams in real time and undoes exactly what it did when it stops
(docs/architecture.md, "Timing and threads"):

- `apply()`: the GIL's switch interval to `switch_interval_s` (so no other thread of the
  process holds the GIL long enough to delay a deadline); `undo()` puts the previous one back.
- `streamer_fifo_priority`: SCHED_FIFO asked for the streaming thread itself (the streamer
  sets it on its own thread, which it started; it ends with that thread).
- `claim_loop_thread()` (the SITL's 1 kHz loop, on its own thread): timer slack to
  `timer_slack_ns`, SCHED_FIFO at `loop_fifo_priority` (else nice -10) and pinning to
  `loop_cpu` (runtime.realtime.try_realtime_scheduling); `undo()` gives that thread back its
  policy, priority, nice value, CPU set and (called from it) its timer slack.
- `raise_threads(thread_ids)`: SCHED_FIFO at `thread_fifo_priority` for the threads named
  (None: every thread of the process, which only an entry point owning the process may ask
  for); `undo()` gives each the policy it had, and puts threads that inherited the priority
  since (started by a raised thread) back to ordinary scheduling.

Refused without the privilege (CAP_SYS_NICE / RLIMIT_RTPRIO), a step changes nothing and
says so; nothing is applied at import. Also a context manager (`with policy: ...`).
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable, Iterable

from runtime.priority import ENGINE_THREAD_FIFO, fifo_threads, restore_threads, thread_ids
from runtime.realtime import RealtimeResult, get_timer_slack_ns, set_timer_slack_ns, try_realtime_scheduling

__all__ = ["ENGINE_STREAMER_FIFO", "ENGINE_SWITCH_INTERVAL_S", "RealtimePolicy", "thread_scheduling"]

#: the GIL switch interval while a ground station streams in real time, as the SITL's loop uses
ENGINE_SWITCH_INTERVAL_S = 0.0001
#: SCHED_FIFO priority of the ground station's real-time streamer thread (below the SITL loop's 50)
ENGINE_STREAMER_FIFO = 10


class RealtimePolicy:
    """See the module docstring. switch_interval_s: sys.setswitchinterval while applied (None:
    leave it); streamer_fifo_priority: SCHED_FIFO of the streaming thread (None: ordinary);
    thread_fifo_priority: SCHED_FIFO of the threads `raise_threads` is given (None: never).
    loop_fifo_priority / loop_cpu / loop_pin / timer_slack_ns: what `claim_loop_thread` asks for
    (None: SCHED_FIFO not asked, pinned to the last CPU, timer slack left).

    A policy records what it changed and undoes that only; apply/undo are idempotent and
    thread-safe. It is reusable: after `undo()` it may be applied again.
    """

    def __init__(self, *, switch_interval_s: float | None = None, streamer_fifo_priority: int | None = None,
                 thread_fifo_priority: int | None = None, loop_fifo_priority: int | None = None,
                 loop_cpu: int | None = None, loop_pin: bool = True, timer_slack_ns: int | None = None) -> None:
        if switch_interval_s is not None and not switch_interval_s > 0:
            raise ValueError(f"switch_interval_s must be positive, got {switch_interval_s!r}")
        self.switch_interval_s = switch_interval_s
        self.streamer_fifo_priority = streamer_fifo_priority
        self.thread_fifo_priority = thread_fifo_priority
        self.loop_fifo_priority = loop_fifo_priority
        self.loop_cpu = loop_cpu
        self.loop_pin = loop_pin
        self.timer_slack_ns = timer_slack_ns
        self._lock = threading.Lock()
        #: the loop thread claimed: (thread id, policy, priority, nice, CPU set, timer slack ns or None)
        self._loop: tuple[int, int, int, int, frozenset[int], int | None] | None = None
        self._old_switch_s: float | None = None
        #: thread id -> (policy, priority) before raise_threads changed it
        self._raised: dict[int, tuple[int, int]] = {}
        self._threads_before: frozenset[int] = frozenset()

    @classmethod
    def ground_station(cls, thread_fifo_priority: int | None = ENGINE_THREAD_FIFO) -> RealtimePolicy:
        """What `gcs fly` and the TUI's engine child ask for while streaming in real time: a 100 us
        switch interval, the streamer at SCHED_FIFO 10, the process's other threads at
        `thread_fifo_priority` (5; None: left alone, as a TUI with its engine in-process does:
        never the UI's threads). runtime.priority explains the figures."""
        return cls(switch_interval_s=ENGINE_SWITCH_INTERVAL_S, streamer_fifo_priority=ENGINE_STREAMER_FIFO,
                   thread_fifo_priority=thread_fifo_priority)

    def __reduce__(self) -> tuple[object, ...]:
        """Pickled as what it asks for (it crosses to the TUI's engine child), never as what it did."""
        return (_policy, (self.switch_interval_s, self.streamer_fifo_priority, self.thread_fifo_priority,
                          self.loop_fifo_priority, self.loop_cpu, self.loop_pin, self.timer_slack_ns))

    def __repr__(self) -> str:
        return (f"RealtimePolicy(switch_interval_s={self.switch_interval_s!r}, "
                f"streamer_fifo_priority={self.streamer_fifo_priority!r}, "
                f"thread_fifo_priority={self.thread_fifo_priority!r}, loop_fifo_priority={self.loop_fifo_priority!r}, "
                f"loop_cpu={self.loop_cpu!r}, loop_pin={self.loop_pin!r}, timer_slack_ns={self.timer_slack_ns!r})")

    @property
    def raised_threads(self) -> list[int]:
        """Thread ids raise_threads put under SCHED_FIFO (and not yet undone)."""
        with self._lock:
            return sorted(self._raised)

    @property
    def applied(self) -> bool:
        """True while something of this policy is in force (the switch interval or raised threads)."""
        with self._lock:
            return self._old_switch_s is not None or bool(self._raised) or self._loop is not None

    def apply(self) -> RealtimePolicy:
        """The process-wide part: the switch interval (once; a second apply changes nothing)."""
        with self._lock:
            if self.switch_interval_s is not None and self._old_switch_s is None:
                self._old_switch_s = sys.getswitchinterval()
                sys.setswitchinterval(self.switch_interval_s)
        return self

    def claim_loop_thread(self) -> tuple[bool | None, RealtimeResult | None]:
        """The calling thread as the real-time loop's: (timer slack set: None if not asked,
        the scheduling result: None if SCHED_FIFO not asked). Recorded for `undo()`."""
        tid = threading.get_native_id()
        before = _thread_state(tid)
        slack_before = get_timer_slack_ns() if self.timer_slack_ns is not None else None
        slack = set_timer_slack_ns(self.timer_slack_ns) if self.timer_slack_ns is not None else None
        result = None
        if self.loop_fifo_priority is not None:
            result = try_realtime_scheduling(self.loop_fifo_priority, self.loop_cpu, pin=self.loop_pin)
        with self._lock:
            if self._loop is None and before is not None:
                self._loop = (*before, slack_before)
        return slack, result

    def raise_threads(self, tids: Iterable[int] | None = None) -> list[int]:
        """SCHED_FIFO at thread_fifo_priority for the threads `tids` (kernel thread ids; None: every
        thread of this process: for an entry point that owns it). Threads already real-time keep
        their own. Returns the ids changed ([] when refused or no priority is set)."""
        prio = self.thread_fifo_priority
        if prio is None:
            return []
        with self._lock:
            named = thread_ids() if tids is None else sorted(set(tids))
            if not self._raised:
                self._threads_before = frozenset(thread_ids())
            done = fifo_threads(prio, [t for t in named if t not in self._raised])
            self._raised.update(done)
            return sorted(done)

    def undo(self) -> None:
        """Undo what this policy did: the switch interval back, each raised thread back to its
        own policy, threads started since by raised ones (inheriting the priority) back to ordinary."""
        with self._lock:
            if self._old_switch_s is not None:
                sys.setswitchinterval(self._old_switch_s)
                self._old_switch_s = None
            if self._raised and self.thread_fifo_priority is not None:
                restore_threads(self._raised, self.thread_fifo_priority, self._threads_before)
            self._raised = {}
            self._threads_before = frozenset()
            loop, self._loop = self._loop, None
        if loop is not None:
            _restore_thread(*loop)

    def __enter__(self) -> RealtimePolicy:
        return self.apply()

    def __exit__(self, *exc: object) -> None:
        self.undo()


def _policy(switch_interval_s: float | None, streamer_fifo_priority: int | None, thread_fifo_priority: int | None,
            loop_fifo_priority: int | None, loop_cpu: int | None, loop_pin: bool,
            timer_slack_ns: int | None) -> RealtimePolicy:
    return RealtimePolicy(switch_interval_s=switch_interval_s, streamer_fifo_priority=streamer_fifo_priority,
                          thread_fifo_priority=thread_fifo_priority, loop_fifo_priority=loop_fifo_priority,
                          loop_cpu=loop_cpu, loop_pin=loop_pin, timer_slack_ns=timer_slack_ns)


def _thread_state(tid: int) -> tuple[int, int, int, int, frozenset[int]] | None:
    """(tid, policy, priority, nice, CPU set) of a thread; None where not readable (not Linux)."""
    if not all(hasattr(os, f) for f in ("sched_getscheduler", "sched_getparam", "getpriority", "sched_getaffinity")):
        return None
    try:
        return (tid, os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority,
                os.getpriority(os.PRIO_PROCESS, tid), frozenset(os.sched_getaffinity(tid)))
    except OSError:
        return None


def _restore_thread(tid: int, policy: int, priority: int, nice: int, cpus: frozenset[int],
                    slack_ns: int | None) -> None:
    """Give a thread back what _thread_state read (each step where still permitted and alive)."""
    steps: tuple[Callable[[], None], ...] = (
        lambda: os.sched_setscheduler(tid, policy, os.sched_param(priority)),
        lambda: os.setpriority(os.PRIO_PROCESS, tid, nice),
        lambda: os.sched_setaffinity(tid, cpus))
    for step in steps:
        try:
            step()
        except OSError:  # ended, or a lowered nice value that cannot be raised back without the privilege
            continue
    if slack_ns is not None and threading.get_native_id() == tid:
        set_timer_slack_ns(slack_ns)


def thread_scheduling() -> tuple[int, int, int]:
    """(policy, priority, nice) of the calling thread: what tests compare before and after."""
    policy = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else 0
    prio = os.sched_getparam(0).sched_priority if hasattr(os, "sched_getparam") else 0
    nice = os.getpriority(os.PRIO_PROCESS, 0) if hasattr(os, "getpriority") else 0
    return policy, prio, nice
