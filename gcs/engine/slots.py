"""When the engine's own Python work runs (docs/architecture.md, "Timing and threads").

In real time the setpoint streamer wakes every 5 ms to send one setpoint; any other
thread of its process doing pure-Python work can hold the GIL when it needs it. So the
engine's serving thread does its work (decoding telemetry, posting messages, the
garbage collector) in slots just after a setpoint went out: `SlotClock` places them on
the streamer's deadline grid. Without a real-time stream (lockstep, not streaming) any
time is a slot.

`CollectorSlots` runs the garbage collector from those slots in the engine's own
process: a collection holds the GIL for its whole run (gen 1 ~1 ms, gen 2 ~10 ms here).
"""

from __future__ import annotations

import gc
from collections.abc import Callable
from dataclasses import dataclass

#: a slot starts this long after a setpoint deadline (ns): the streamer spins from 0.2 ms before
#: it and sends in ~0.1 ms
SLOT_AFTER_NS = 400_000
#: work that wakes later than this after the deadline (ns) waits for the next slot (~4 ms to the
#: streamer's next wake-up remain at 2.5 ms)
SLOT_LATEST_NS = 2_500_000
#: slots skipped in a row at most before the work runs anyway (a busy CPU)
MAX_SKIPPED = 3


@dataclass(frozen=True, slots=True)
class Grid:
    """A running real-time stream's deadlines: boot_ns + k * period_ns (monotonic ns)."""

    boot_ns: int
    period_ns: int


class SlotClock:
    """Slots on the stream's grid. grid() -> the running stream's Grid, or None."""

    def __init__(self, grid: Callable[[], Grid | None], after_ns: int = SLOT_AFTER_NS,
                 latest_ns: int = SLOT_LATEST_NS) -> None:
        self._grid = grid
        self.after_ns = after_ns
        self.latest_ns = latest_ns

    def slot_after(self, t_ns: int) -> int:
        """The first slot at or after t_ns (t_ns itself when no real-time stream runs)."""
        g = self._grid()
        if g is None:
            return t_ns
        k = -(-(t_ns - g.boot_ns - self.after_ns) // g.period_ns)
        return g.boot_ns + k * g.period_ns + self.after_ns

    def in_slot(self, now_ns: int) -> bool:
        """now_ns is early enough after a deadline for the work to run before the next setpoint."""
        g = self._grid()
        if g is None:
            return True
        return (now_ns - g.boot_ns) % g.period_ns <= self.latest_ns


class CollectorSlots:
    """The garbage collector run from the slots instead of wherever an allocation trips it.

    take(): freeze what start-up built (modules, the session: never garbage) and disable
    automatic collection. step(): the collection CPython's thresholds would have run by
    now. release(): automatic collection again.
    """

    def __init__(self) -> None:
        self.active = False

    def take(self) -> None:
        gc.collect()
        gc.freeze()
        gc.disable()
        self.active = True

    def step(self) -> int | None:
        """Run the due collection; returns its generation, or None if none was due."""
        if not self.active:
            return None
        c0, c1, c2 = gc.get_count()
        t0, t1, t2 = gc.get_threshold()
        if c2 >= t2 and c1 >= t1:
            gen = 2
        elif c1 >= t1:
            gen = 1
        elif c0 >= t0:
            gen = 0
        else:
            return None
        gc.collect(gen)
        return gen

    def release(self) -> None:
        if self.active:
            self.active = False
            gc.enable()
