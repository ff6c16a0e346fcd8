"""The interface every attitude controller implements (DESIGN section 1).

Vectors are tuples of three floats (roll, pitch, yaw axes): the 1 kHz path stays in
plain Python floats, which is several times faster than NumPy for 3-vectors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)
NO_SATURATION: tuple[bool, bool, bool] = (False, False, False)


@dataclass(slots=True)
class ControlOutput:
    """One tick's controller output and internal signals, as logged on /fc/control.

    Units: eta_r1 rad, eta_r2 rad/s, xi rad/s^2, sigma_r rad/s, u_I, u_D, f_c, fv_hat
    and gain rad/s^2 (angular accelerations), sigma_hat rad/s. Values a law does not
    have are zeros. fv_hat, f_c and gain are those USED by this tick's law (the
    observer/DRC states from the previous tick), so every record is self-consistent.
    """

    eta_r1: Vec3
    eta_r2: Vec3
    xi: Vec3
    sigma_r: Vec3
    u_I: Vec3
    u_D: Vec3
    f_c: Vec3
    fv_hat: Vec3
    sigma_hat: Vec3
    gain: Vec3


class AttitudeController(Protocol):
    """A control law stepped once per control period by its runner."""

    def reset(self) -> None:
        """Zero every internal state (TD, observer, integrators, filters)."""

    def update(
        self,
        eta_ref: Vec3,
        eta: Vec3,
        sigma: Vec3,
        td_due: bool,
        saturated: tuple[bool, bool, bool] = NO_SATURATION,
    ) -> ControlOutput:
        """One control tick.

        eta_ref: the latest received reference (rad, sample-and-hold); eta: measured
        Euler angles (rad); sigma: measured body rates (rad/s); td_due: True on the
        ticks where the tracking differentiator steps (every h = 5 ms); saturated:
        per axis, whether the mixer clipped on the previous tick (for anti-windup).
        Returns u_D (rad/s^2); the caller turns it into torque with the nominal inertia.
        """
        ...
