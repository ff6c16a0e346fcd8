"""Setpoint sources of a scripted flight (gcs.script): a reference given as a function of
time or as held samples, streamed for a duration of vehicle time (docs/architecture.md,
"Scripted flights").

- ``HeldSamples``: (t_s, roll, pitch, yaw) samples from an iterable (a generator), each
  held until the next, as a function of t_s.
- ``as_reference``: a function as it is, an iterable of samples as HeldSamples.
- ``ReferenceSource``: the streamer's source (gcs.engine.streamer.SetpointSource) while a
  script streams a reference: lockstep stamps on the 5 ms grid ending exactly at the
  duration, then the stream ends; real time holds the last reference after it.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable, Sequence

from gcs.engine.streamer import Setpoint, Vec3
from protocol.link import SETPOINT_PERIOD_NS

__all__ = ["STEP_MS", "HeldSamples", "ReferenceFn", "ReferenceSource", "as_reference"]

#: a reference function: t_s (s since the call) -> (roll, pitch, yaw) rad
ReferenceFn = Callable[[float], Sequence[float]]

#: the setpoint stream's step, ms
STEP_MS = SETPOINT_PERIOD_NS // 1_000_000


class HeldSamples:
    """(t_s, roll, pitch, yaw) samples from an iterable, each held until the next; consumed as time goes."""

    def __init__(self, samples: Iterable[Sequence[float]]) -> None:
        self._it = iter(samples)
        self._cur: Vec3 | None = None
        self._next = self._pull()

    def _pull(self) -> tuple[float, Vec3] | None:
        item = next(self._it, None)
        if item is None:
            return None
        if len(item) != 4:
            raise ValueError(f"a setpoint sample is (t_s, roll_rad, pitch_rad, yaw_rad), got {item!r}")
        return float(item[0]), (float(item[1]), float(item[2]), float(item[3]))

    def __call__(self, t_s: float) -> Vec3:
        while self._next is not None and self._next[0] <= t_s + 1e-9:
            self._cur = self._next[1]
            self._next = self._pull()
        if self._cur is None:
            return self._next[1] if self._next is not None else (0.0, 0.0, 0.0)
        return self._cur


def as_reference(setpoints: ReferenceFn | Iterable[Sequence[float]]) -> Callable[[float], Sequence[float]]:
    """A reference function as it is; an iterable of (t_s, roll, pitch, yaw) samples as HeldSamples."""
    if callable(setpoints):
        return setpoints
    return HeldSamples(setpoints)


class ReferenceSource:
    """The streamer's source while the script streams (gcs.engine.streamer.SetpointSource).

    reference(t_s) with t_s = (stamp - start_ms) / 1000. Lockstep: the stamps are the 5 ms grid
    and start_ms + duration_ms exactly; the stream ends after that one (the clock then stands).
    Real time: after duration_ms it sets `done` and holds the last reference (never ends).
    A reference that raises or is not finite ends the stream (lockstep) or is held over
    (real time); the error is kept in `error` for the script's thread to raise.
    """

    def __init__(self, reference: Callable[[float], Sequence[float]], thrust_norm: float, *, lockstep: bool,
                 start_ms: int | None, duration_ms: int | None, hold: Vec3,
                 tap: Callable[[int, Vec3], None]) -> None:
        self._reference = reference
        self._thrust = float(thrust_norm)
        self._lockstep = lockstep
        self._start_ms = start_ms
        self._duration_ms = duration_ms
        self._hold = hold
        self._tap = tap
        self.done = threading.Event()
        self.error: BaseException | None = None

    @property
    def held(self) -> Vec3:
        return self._hold

    def next_step_ms(self, t_ms: int) -> int:
        nxt = (t_ms // STEP_MS + 1) * STEP_MS
        if self._start_ms is not None and self._duration_ms is not None:
            end = self._start_ms + self._duration_ms
            if t_ms < end < nxt:
                return end
        return nxt

    def setpoint_at(self, time_boot_ms: int) -> Setpoint | None:
        if self._start_ms is None:
            self._start_ms = time_boot_ms
        rel_ms = time_boot_ms - self._start_ms
        if self.done.is_set() or (self._duration_ms is not None and rel_ms > self._duration_ms):
            self.done.set()
            if self._lockstep:
                return None
        else:
            try:
                r = self._reference(rel_ms / 1000.0)
                ref = (float(r[0]), float(r[1]), float(r[2]))
                if not all(math.isfinite(x) for x in ref):
                    raise ValueError(f"the reference at t_s={rel_ms / 1000.0:g} is not finite: {ref}")
                self._hold = ref
            except Exception as exc:  # the user's function: raised again on the script's thread
                self.error = exc
                self.done.set()
                if self._lockstep:
                    return None
        self._tap(time_boot_ms, self._hold)
        return Setpoint(self._hold, self._thrust)

    def after_step(self, time_boot_ms: int) -> None:
        return None
