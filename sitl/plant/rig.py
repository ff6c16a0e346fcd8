"""The gimbal rig's torques: gravity on the centre-of-mass offset and joint friction.

Pure functions of the attitude quaternion (w, x, y, z), body to world NED, and the
body rates (p, q, r) FRD. SI units.
"""

from __future__ import annotations

import math

from sitl.numerics import rigid_fns
from sitl.numerics.vectors import Vec3
from sitl.plant.config import AirframeConfig

Quat = tuple[float, float, float, float]


def gravity_dir_body(q: Quat) -> Vec3:
    """R^T (0, 0, 1): the world's down axis in body coordinates (unitless)."""
    return rigid_fns.gravity_dir_body(q[0], q[1], q[2], q[3])


def lever_torque_Nm(moment_Nm: Vec3, q: Quat) -> Vec3:
    """Torque of forces along world down: moment x R^T (0, 0, 1), N m.

    moment_Nm is sum_i F_i r_i (force along world down in N times body lever arm in m);
    a point mass m at r under gravity g has moment m g r. The arithmetic is
    sitl.numerics.rigid_fns.lever_torque, which a compiled run of ticks reports it with too.
    """
    return rigid_fns.lever_torque(moment_Nm[0], moment_Nm[1], moment_Nm[2], q[0], q[1], q[2], q[3])


def gravity_torque_Nm(q: Quat, com_offset_m: Vec3, mass_kg: float, gravity: float) -> Vec3:
    """Gravity torque of the centre-of-mass offset, r_cm x (R^T (0, 0, m g)), N m."""
    mg = mass_kg * gravity
    return lever_torque_Nm((mg * com_offset_m[0], mg * com_offset_m[1], mg * com_offset_m[2]), q)


def friction_torque_Nm(omega: Vec3, viscous_Nms: Vec3, coulomb_Nm: Vec3, smoothing_rad_s: float) -> Vec3:
    """Joint friction -b omega - c tanh(omega / omega_s) per body axis, N m."""
    tanh = math.tanh
    k = 1.0 / smoothing_rad_s
    return (
        -viscous_Nms[0] * omega[0] - coulomb_Nm[0] * tanh(omega[0] * k),
        -viscous_Nms[1] * omega[1] - coulomb_Nm[1] * tanh(omega[1] * k),
        -viscous_Nms[2] * omega[2] - coulomb_Nm[2] * tanh(omega[2] * k),
    )


class Rig:
    """The rig's torque on the body for one airframe configuration."""

    __slots__ = ("gravity_moment_Nm", "viscous_Nms", "coulomb_Nm", "smoothing_rad_s")

    def __init__(self, config: AirframeConfig) -> None:
        mg = config.mass_kg * config.gravity
        r = config.com_offset_m
        #: m g r_cm, N m: the rig's gravity torque is this x R^T (0, 0, 1).
        self.gravity_moment_Nm: Vec3 = (mg * r[0], mg * r[1], mg * r[2])
        self.viscous_Nms: Vec3 = config.viscous_Nms
        self.coulomb_Nm: Vec3 = config.coulomb_Nm
        self.smoothing_rad_s: float = config.coulomb_smoothing_rad_s

    def torque_Nm(self, q: Quat, omega: Vec3) -> Vec3:
        """Gravity plus friction torque, N m, body frame."""
        g = lever_torque_Nm(self.gravity_moment_Nm, q)
        f = friction_torque_Nm(omega, self.viscous_Nms, self.coulomb_Nm, self.smoothing_rad_s)
        return (g[0] + f[0], g[1] + f[1], g[2] + f[2])
