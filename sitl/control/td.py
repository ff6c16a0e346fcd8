"""Tracking differentiator (paper eqs. 12-15, discrete fhan form): the state and interface;
the arithmetic is sitl.numerics.td_fns (shared with the batch kernel, which compiles it).

The TD turns the sample-and-hold attitude reference (rad) into a smooth reference
eta_r1 (rad), its rate eta_r2 (rad/s) and its acceleration xi (rad/s^2). It is
stepped every h seconds (TD_H, the setpoint period, 5 ms); between steps the
controller reads eta_r1 advanced linearly by eta_r2 and holds eta_r2 and xi
(docs/architecture.md, "The control law").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from protocol import params
from sitl.numerics.td_fns import fhan, sign, td_advance, td_step
from sitl.numerics.vectors import Vec3

__all__ = ["TdGains", "TrackingDifferentiator", "check_gains", "fhan", "read_param", "sign"]


class TrackingDifferentiator:
    """Three-axis TD (roll, pitch, yaw) with the yaw axis handled on the circle.

    State: x1 = eta_r1 (rad), x2 = eta_r2 (rad/s), and the held xi (rad/s^2).
    For yaw the reference is unwrapped relative to x1 before fhan, so a reference
    that crosses +-180 deg moves the short way round; the yaw x1 is kept in
    (-pi, pi].
    """

    __slots__ = ("r0", "h0", "h_s", "_x1", "_x2", "_xi", "_ticks")

    def __init__(self, r0: float, h0: float, h_s: float) -> None:
        """r0: speed factor (rad/s^2); h0: filter factor (s); h_s: step period h (s)."""
        self.r0 = r0
        self.h0 = h0
        self.h_s = h_s
        self._x1: Vec3 = (0.0, 0.0, 0.0)
        self._x2: Vec3 = (0.0, 0.0, 0.0)
        self._xi: Vec3 = (0.0, 0.0, 0.0)
        self._ticks = 0

    def set_gains(self, r0: float, h0: float, h_s: float) -> None:
        """Change r0, h0 and h without touching the state."""
        self.r0 = r0
        self.h0 = h0
        self.h_s = h_s

    def reset(self) -> None:
        """Zero x1, x2, xi and the tick count of tick()."""
        self._x1 = (0.0, 0.0, 0.0)
        self._x2 = (0.0, 0.0, 0.0)
        self._xi = (0.0, 0.0, 0.0)
        self._ticks = 0

    @property
    def ticks_since_step(self) -> int:
        """Control ticks since the last step (tick()'s count)."""
        return self._ticks

    def set_state(self, eta_r1: Vec3, eta_r2: Vec3, xi: Vec3 = (0.0, 0.0, 0.0),
                  ticks_since_step: int | None = None) -> None:
        """Set the state directly (rad, rad/s, rad/s^2; and tick()'s count if given): for tests,
        bumpless starts and the compiled tick's hand-over (sitl.vehicle.compiled)."""
        if ticks_since_step is not None:
            self._ticks = int(ticks_since_step)
        self._x1 = (float(eta_r1[0]), float(eta_r1[1]), float(eta_r1[2]))
        self._x2 = (float(eta_r2[0]), float(eta_r2[1]), float(eta_r2[2]))
        self._xi = (float(xi[0]), float(xi[1]), float(xi[2]))

    @property
    def eta_r1(self) -> Vec3:
        """Smoothed reference at the last step (rad)."""
        return self._x1

    @property
    def eta_r2(self) -> Vec3:
        """Reference rate (rad/s)."""
        return self._x2

    @property
    def xi(self) -> Vec3:
        """Held reference acceleration (rad/s^2), computed by the last step."""
        return self._xi

    def step(self, ref: Vec3) -> None:
        """One TD step (eqs. 14-15) towards the reference ref (rad).

        xi = fhan(x1 - ref, x2, r0, h0); then x1 += h x2 (old x2), x2 += h xi.
        """
        x1 = self._x1
        x2 = self._x2
        self._x1, self._x2, self._xi = td_step(x1[0], x1[1], x1[2], x2[0], x2[1], x2[2], ref[0], ref[1], ref[2],
                                               self.r0, self.h0, self.h_s)

    def output(self, ticks_since_step: int, dt_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """(eta_r1, eta_r2, xi) for a control tick ticks_since_step ticks of dt_s after a step.

        eta_r1 is x1 advanced linearly by x2 (the advance is capped at one TD period
        h, so a caller that stops stepping the TD does not extrapolate without end);
        eta_r2 and xi are held.
        """
        x2 = self._x2
        if ticks_since_step <= 0:
            return self._x1, x2, self._xi
        x1 = self._x1
        return td_advance(x1[0], x1[1], x1[2], x2[0], x2[1], x2[2], ticks_since_step, dt_s, self.h_s), x2, self._xi

    def tick(self, ref: Vec3, td_due: bool, dt_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """One control tick of dt_s: step towards ref (rad) if td_due, then output().

        Counts the ticks since the last step itself, so a controller needs no
        bookkeeping of its own.
        """
        if td_due:
            self.step(ref)
            self._ticks = 0
            return self._x1, self._x2, self._xi
        self._ticks += 1
        return self.output(self._ticks, dt_s)


def read_param(values: Mapping[str, float], name: str) -> float:
    """A gain from a parameter mapping, validated against protocol.params.

    A name missing from values gives the table's default; a value the table
    refuses (out of range, not finite) raises protocol.params.ParamError.
    """
    try:
        raw = values[name]
    except KeyError:
        return params.default(name)
    return params.spec(name).validate(raw)


def check_gains(gains: object, positive: tuple[str, ...], signed: tuple[str, ...] = ("d",)) -> None:
    """Raise ValueError unless every field of a gains dataclass (floats or 3-tuples) is
    finite and >= 0, the `positive` ones > 0; `signed` fields may be negative. A field
    holding a TdGains is skipped: TdGains checks itself.

    Guards direct construction; values from the parameter table already passed its
    ranges.
    """
    cls = type(gains).__name__
    for name in getattr(gains, "__slots__", ()):
        value = getattr(gains, name)
        if isinstance(value, TdGains):
            continue
        for v in value if isinstance(value, tuple) else (value,):
            if not math.isfinite(v):
                raise ValueError(f"{cls}.{name} = {value!r} is not finite")
            if name in positive and v <= 0.0:
                raise ValueError(f"{cls}.{name} = {value!r} must be > 0")
            if name not in signed and v < 0.0:
                raise ValueError(f"{cls}.{name} = {value!r} must be >= 0")


@dataclass(frozen=True, slots=True)
class TdGains:
    """The tracking differentiator's gains, shared by every law built on it:
    r0 speed factor (rad/s^2), h0 filter factor (s), h step period (s)."""

    r0: float
    h0: float
    h: float

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> TdGains:
        """From TD_R0, TD_H0, TD_H; missing names take the table's default."""
        return cls(r0=read_param(values, "TD_R0"), h0=read_param(values, "TD_H0"), h=read_param(values, "TD_H"))

    def __post_init__(self) -> None:
        check_gains(self, positive=("r0", "h0", "h"), signed=())

    def make(self) -> TrackingDifferentiator:
        """A new, zeroed TD with these gains."""
        return TrackingDifferentiator(self.r0, self.h0, self.h)

    def apply(self, td: TrackingDifferentiator) -> None:
        """Give td these gains, keeping its state."""
        td.set_gains(self.r0, self.h0, self.h)
