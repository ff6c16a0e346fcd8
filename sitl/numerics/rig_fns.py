"""A rig's imperfections (docs/plant.md, "A rig's imperfections"), marked by jit (CPython in the
classes, compiled in the tick): the ESC's command quantisation and rotor lag with a slew limit,
the gyro's vibration, quantisation and low-pass filter, and the complementary-filter attitude
estimate. Called by sitl.plant.esc, sitl.plant.imu and sitl.plant.estimator, and by
sitl.numerics.tick_fns.vehicle_tick, so the classes and the compiled tick share these floats.
"""

from __future__ import annotations

import math

from sitl.numerics.jit import jit

_PI = math.pi
_TWO_PI = 2.0 * math.pi

Vec3 = tuple[float, float, float]


@jit
def quantise(x: float, step: float) -> float:
    """x rounded to the nearest multiple of step (half to even, as Python's round)."""
    return round(x / step) * step


@jit
def esc_level(c: float, lo: float, hi: float, q: float) -> float:
    """One rotor command clipped to [lo, hi] and rounded to a level lo + n q (rad/s)."""
    c = lo if c < lo else hi if c > hi else c
    return lo + round((c - lo) / q) * q


@jit
def rig_lag(w: float, c: float, alpha_up: float, alpha_down: float, max_step: float) -> float:
    """One rotor's speed after one step towards c: d = c - w, w + clip(d alpha, -max_step,
    max_step), alpha_up when d > 0 (spin-up), alpha_down otherwise (max_step inf: no slew limit)."""
    d = c - w
    s = d * (alpha_up if d > 0.0 else alpha_down)
    s = -max_step if s < -max_step else max_step if s > max_step else s
    return w + s


@jit
def rotor_angle(phi: float, omega_rad_s: float, dt_s: float) -> float:
    """A rotor's angle after dt_s at omega_rad_s, kept in [0, 2 pi) (rad). Python's float modulo:
    math.fmod for the angle a rotor turning forward gives (not below 0), and compiled too."""
    return (phi + omega_rad_s * dt_s) % _TWO_PI


@jit
def vibration_axis(p1: float, p2: float, p3: float, p4: float, s1: float, s2: float, s3: float, s4: float,
                   amplitude: float) -> float:
    """The four rotors' vibration on one body axis: amplitude x sum_i sin(phi_i + psi_i) (rad/s)."""
    out = 0.0
    out += math.sin(p1 + s1)
    out += math.sin(p2 + s2)
    out += math.sin(p3 + s3)
    out += math.sin(p4 + s4)
    return amplitude * out


@jit
def lowpass2(x: float, x1: float, x2: float, y1: float, y2: float,
             b0: float, b1: float, b2: float, a1: float, a2: float) -> float:
    """One output of the 2nd-order filter: b0 x + b1 x[k-1] + b2 x[k-2] - a1 y[k-1] - a2 y[k-2]."""
    return b0 * x + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2


@jit
def wrap_once(a: float) -> float:
    """a wrapped once to (-pi, pi]."""
    if a > _PI:
        return a - _TWO_PI
    if a <= -_PI:
        return a + _TWO_PI
    return a


@jit
def euler_rates(e0: float, e1: float, p: float, q: float, r: float) -> Vec3:
    """ZYX Euler-angle rates (rad/s) of body rates (p, q, r) at roll e0 and pitch e1 (rad)."""
    sp = math.sin(e0)
    cp = math.cos(e0)
    ct = math.cos(e1)
    m = q * sp + r * cp
    return (p + m * math.tan(e1), q * cp - r * sp, m / ct)


@jit
def complementary(e0: float, e1: float, e2: float, r0: float, r1: float, r2: float,
                  p: float, q: float, r: float, dt: float, kdt: float) -> Vec3:
    """The next estimate from the last one (e), the reference attitude (r) and the gyro (p, q, r):
    pred = e + dt E(e) sigma, then pred + K dt (ref - pred), yaw and its innovation wrapped."""
    d0, d1, d2 = euler_rates(e0, e1, p, q, r)
    p0 = e0 + dt * d0
    p1 = e1 + dt * d1
    p2 = wrap_once(e2 + dt * d2)
    return (p0 + kdt * (r0 - p0), p1 + kdt * (r1 - p1), wrap_once(p2 + kdt * wrap_once(r2 - p2)))
