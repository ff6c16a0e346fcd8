"""Tracking differentiator (paper eqs. 12-15, discrete fhan form).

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
from protocol.mapping import wrap_pi
from sitl.numerics.vectors import Vec3

_PI = math.pi
_sqrt = math.sqrt


def sign(x: float) -> float:
    """Sign of x as a float: 1.0, -1.0, or 0.0 at x == 0 (the paper's sign())."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


def fhan(x1: float, x2: float, r0: float, h0: float) -> float:
    """Han's time-optimal synthesis function, exactly the paper's discrete form.

    x1: tracking error eta_r1 - eta_r (rad); x2: eta_r2 (rad/s); r0: speed factor
    (rad/s^2); h0: filter factor (s). Returns the reference acceleration (rad/s^2),
    bounded by r0 in magnitude.
    """
    d1 = r0 * h0 * h0
    a0 = h0 * x2
    y = x1 + a0
    a1 = _sqrt(d1 * (d1 + 8.0 * abs(y)))
    a2 = a0 + sign(y) * (a1 - d1) * 0.5
    sy = (sign(y + d1) - sign(y - d1)) * 0.5
    a = (a0 + y - a2) * sy + a2
    sa = (sign(a + d1) - sign(a - d1)) * 0.5
    sg_a = sign(a)
    return -r0 * (a / d1 - sg_a) * sa - r0 * sg_a


def _wrap_if_needed(angle_rad: float) -> float:
    """wrap_pi, skipping the call when the angle is already in (-pi, pi]."""
    if -_PI < angle_rad <= _PI:
        return angle_rad
    return wrap_pi(angle_rad)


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

    def set_state(self, eta_r1: Vec3, eta_r2: Vec3, xi: Vec3 = (0.0, 0.0, 0.0)) -> None:
        """Set the state directly (rad, rad/s, rad/s^2): for tests and bumpless starts."""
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
        r0 = self.r0
        h0 = self.h0
        h = self.h_s
        x10, x11, x12 = self._x1
        x20, x21, x22 = self._x2
        # Yaw: the reference as seen from x1, the short way round the circle.
        ref2 = x12 + _wrap_if_needed(ref[2] - x12)
        xi0 = fhan(x10 - ref[0], x20, r0, h0)
        xi1 = fhan(x11 - ref[1], x21, r0, h0)
        xi2 = fhan(x12 - ref2, x22, r0, h0)
        self._x1 = (x10 + h * x20, x11 + h * x21, _wrap_if_needed(x12 + h * x22))
        self._x2 = (x20 + h * xi0, x21 + h * xi1, x22 + h * xi2)
        self._xi = (xi0, xi1, xi2)

    def output(self, ticks_since_step: int, dt_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """(eta_r1, eta_r2, xi) for a control tick ticks_since_step ticks of dt_s after a step.

        eta_r1 is x1 advanced linearly by x2 (the advance is capped at one TD period
        h, so a caller that stops stepping the TD does not extrapolate without end);
        eta_r2 and xi are held.
        """
        x2 = self._x2
        if ticks_since_step <= 0:
            return self._x1, x2, self._xi
        t = ticks_since_step * dt_s
        if t > self.h_s:
            t = self.h_s
        x1 = self._x1
        return (
            (x1[0] + x2[0] * t, x1[1] + x2[1] * t, _wrap_if_needed(x1[2] + x2[2] * t)),
            x2,
            self._xi,
        )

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
