"""The tracking differentiator's arithmetic (docs/architecture.md, "The control law"),
marked by jit (CPython in the classes, compiled in the batch kernel).

fhan (paper eqs. 12-15, discrete form), the three-axis TD step with the yaw axis on the circle,
and the linear advance between steps. Called by sitl.control.td and by the batch kernel.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.numerics.jit import jit

_PI = math.pi
_TWO_PI = 2.0 * math.pi


@jit
def sign(x: float) -> float:
    """Sign of x as a float: 1.0, -1.0, or 0.0 at x == 0 (the paper's sign())."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@jit
def wrap_pi(angle_rad: float) -> float:
    """protocol.mapping.wrap_pi: the angle wrapped to (-pi, pi] (the same fmod)."""
    b = float(np.fmod(angle_rad + _PI, _TWO_PI))
    if b <= 0.0:
        b += _TWO_PI
    return b - _PI


@jit
def wrap_if_needed(angle_rad: float) -> float:
    """wrap_pi, skipping the fmod when the angle is already in (-pi, pi]."""
    if -_PI < angle_rad <= _PI:
        return angle_rad
    return wrap_pi(angle_rad)


@jit
def fhan(x1: float, x2: float, r0: float, h0: float) -> float:
    """Han's time-optimal synthesis function, exactly the paper's discrete form.

    x1: tracking error eta_r1 - eta_r (rad); x2: eta_r2 (rad/s); r0: speed factor
    (rad/s^2); h0: filter factor (s). Returns the reference acceleration (rad/s^2),
    bounded by r0 in magnitude.
    """
    d1 = r0 * h0 * h0
    a0 = h0 * x2
    y = x1 + a0
    a1 = math.sqrt(d1 * (d1 + 8.0 * abs(y)))
    a2 = a0 + sign(y) * (a1 - d1) * 0.5
    sy = (sign(y + d1) - sign(y - d1)) * 0.5
    a = (a0 + y - a2) * sy + a2
    sa = (sign(a + d1) - sign(a - d1)) * 0.5
    sg_a = sign(a)
    return -r0 * (a / d1 - sg_a) * sa - r0 * sg_a


@jit
def td_step(x10: float, x11: float, x12: float, x20: float, x21: float, x22: float,
            ref0: float, ref1: float, ref2: float, r0: float, h0: float, h_s: float
            ) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]:
    """One TD step (eqs. 14-15) towards the reference (rad): the new (x1, x2, xi).

    xi = fhan(x1 - ref, x2, r0, h0); then x1 += h x2 (old x2), x2 += h xi. Yaw: the reference
    as seen from x1, the short way round the circle, and x1 kept in (-pi, pi].
    """
    ref2u = x12 + wrap_if_needed(ref2 - x12)
    xi0 = fhan(x10 - ref0, x20, r0, h0)
    xi1 = fhan(x11 - ref1, x21, r0, h0)
    xi2 = fhan(x12 - ref2u, x22, r0, h0)
    return ((x10 + h_s * x20, x11 + h_s * x21, wrap_if_needed(x12 + h_s * x22)),
            (x20 + h_s * xi0, x21 + h_s * xi1, x22 + h_s * xi2),
            (xi0, xi1, xi2))


@jit
def td_advance(x10: float, x11: float, x12: float, x20: float, x21: float, x22: float,
               ticks_since_step: float, dt_s: float, h_s: float) -> tuple[float, float, float]:
    """eta_r1 ticks_since_step (> 0) ticks of dt_s after a step: x1 advanced linearly by x2,
    the advance capped at one TD period h_s."""
    t = ticks_since_step * dt_s
    if t > h_s:
        t = h_s
    return (x10 + x20 * t, x11 + x21 * t, wrap_if_needed(x12 + x22 * t))
