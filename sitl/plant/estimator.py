"""A complementary-filter attitude estimate (docs/plant.md, "A rig's imperfections").

The gyro, integrated through the Euler-angle kinematics, is corrected towards a reference
attitude (the accelerometer's roll and pitch and a heading, here the true attitude plus the
attitude noise) at the gain K (1/s): a gyro bias b then leaves a steady error of
b (1 - K dt) / K, and the gyro's vibration and noise reach the attitude as on a rig.
Pure arithmetic on plain floats, SI units, no clock.
"""

from __future__ import annotations

import math

from sitl.numerics.vectors import Vec3

__all__ = ["ComplementaryFilter", "euler_rates"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def _wrap(a: float) -> float:
    if a > _PI:
        return a - _TWO_PI
    if a <= -_PI:
        return a + _TWO_PI
    return a


def euler_rates(eta: Vec3, sigma: Vec3) -> Vec3:
    """ZYX Euler-angle rates (rad/s) of body rates sigma (rad/s) at attitude eta (rad).

    phi' = p + (q sin(phi) + r cos(phi)) tan(theta), theta' = q cos(phi) - r sin(phi),
    psi' = (q sin(phi) + r cos(phi)) / cos(theta).
    """
    sp = math.sin(eta[0])
    cp = math.cos(eta[0])
    ct = math.cos(eta[1])
    p, q, r = sigma
    m = q * sp + r * cp
    return (p + m * math.tan(eta[1]), q * cp - r * sp, m / ct)


class ComplementaryFilter:
    """eta_hat[k] = pred + K dt (eta_ref[k] - pred), pred = eta_hat[k-1] + dt E(eta_hat[k-1]) sigma[k].

    The first update returns the reference itself; yaw and the yaw innovation are wrapped
    to (-pi, pi].
    """

    __slots__ = ("gain_per_s", "dt_s", "_kdt", "_eta")

    def __init__(self, gain_per_s: float, dt_s: float) -> None:
        if not 0.0 < gain_per_s * dt_s < 1.0:
            raise ValueError(f"a complementary-filter gain of {gain_per_s} 1/s is not in (0, 1/dt)")
        self.gain_per_s = gain_per_s
        self.dt_s = dt_s
        self._kdt = gain_per_s * dt_s
        self._eta: Vec3 | None = None

    def reset(self) -> None:
        """The next update starts again from its reference."""
        self._eta = None

    def update(self, eta_ref: Vec3, sigma: Vec3) -> Vec3:
        """This tick's estimate (rad) from the reference attitude (rad) and the gyro (rad/s)."""
        e = self._eta
        if e is None:
            self._eta = eta_ref
            return eta_ref
        dt = self.dt_s
        k = self._kdt
        d = euler_rates(e, sigma)
        p0, p1, p2 = e[0] + dt * d[0], e[1] + dt * d[1], _wrap(e[2] + dt * d[2])
        out = (p0 + k * (eta_ref[0] - p0), p1 + k * (eta_ref[1] - p1), _wrap(p2 + k * _wrap(eta_ref[2] - p2)))
        self._eta = out
        return out
