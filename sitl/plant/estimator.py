"""A complementary-filter attitude estimate (docs/plant.md, "A rig's imperfections").

The gyro, integrated through the Euler-angle kinematics, is corrected towards a reference
attitude (the accelerometer's roll and pitch and a heading, here the true attitude plus the
attitude noise) at the gain K (1/s): a gyro bias b then leaves a steady error of
b (1 - K dt) / K, and the gyro's vibration and noise reach the attitude as on a rig.
Pure arithmetic on plain floats, SI units, no clock.
"""

from __future__ import annotations

from sitl.numerics import rig_fns
from sitl.numerics.vectors import Vec3

__all__ = ["ComplementaryFilter", "euler_rates"]


def euler_rates(eta: Vec3, sigma: Vec3) -> Vec3:
    """ZYX Euler-angle rates (rad/s) of body rates sigma (rad/s) at attitude eta (rad).

    phi' = p + (q sin(phi) + r cos(phi)) tan(theta), theta' = q cos(phi) - r sin(phi),
    psi' = (q sin(phi) + r cos(phi)) / cos(theta).
    """
    return rig_fns.euler_rates(eta[0], eta[1], sigma[0], sigma[1], sigma[2])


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
        out = rig_fns.complementary(e[0], e[1], e[2], eta_ref[0], eta_ref[1], eta_ref[2], sigma[0], sigma[1],
                                    sigma[2], self.dt_s, self._kdt)
        self._eta = out
        return out

    @property
    def estimate(self) -> Vec3 | None:
        """The last estimate (rad), None before the first update."""
        return self._eta

    def set_estimate(self, eta: Vec3 | None) -> None:
        """Continue from this estimate (None: start again from the next reference; the
        compiled tick's hand-over)."""
        self._eta = None if eta is None else (float(eta[0]), float(eta[1]), float(eta[2]))
