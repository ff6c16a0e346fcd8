"""A rigid body on a spherical joint: attitude quaternion and body rates, RK4.

State: unit quaternion q = (w, x, y, z), Hamilton, body to world NED (ZYX Euler as
in protocol/mapping.py), and body rates omega = (p, q, r) FRD in rad/s.

    dq/dt = 1/2 q (x) (0, omega)
    J domega/dt = tau - omega x (J omega)      (J diagonal, the TRUE inertia, kg m^2)

The quaternion is renormalised after every step. The class holds the state; the arithmetic
(the stages and their combination) is sitl.numerics.rigid_fns, shared with (and compiled by) the
batch kernel, the torque of each stage given by the caller's Python function.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from protocol.mapping import quat_to_euler
from sitl.numerics.rigid_fns import last_stage, rk4_rig_step, stage
from sitl.numerics.vectors import Vec3

Quat = tuple[float, float, float, float]
TorqueFn = Callable[[Quat, Vec3], Vec3]
LEVEL: Quat = (1.0, 0.0, 0.0, 0.0)


class RigidBody:
    """Attitude and body rates of a body with diagonal inertia (kg m^2)."""

    __slots__ = ("_jx", "_jy", "_jz", "_ax", "_ay", "_az", "_ix", "_iy", "_iz", "q", "omega")

    def __init__(self, inertia_kg_m2: Vec3) -> None:
        jx, jy, jz = inertia_kg_m2
        self._jx, self._jy, self._jz = jx, jy, jz
        # domega/dt = tau / J + a * (cross products): a_x = (Jy - Jz) / Jx, ...
        self._ax = (jy - jz) / jx
        self._ay = (jz - jx) / jy
        self._az = (jx - jy) / jz
        self._ix, self._iy, self._iz = 1.0 / jx, 1.0 / jy, 1.0 / jz
        #: Attitude quaternion (w, x, y, z), body to world NED.
        self.q: Quat = LEVEL
        #: Body rates (p, q, r), rad/s.
        self.omega: Vec3 = (0.0, 0.0, 0.0)

    @property
    def inertia_kg_m2(self) -> Vec3:
        return (self._jx, self._jy, self._jz)

    def reset(self, q: Quat = LEVEL, omega: Vec3 = (0.0, 0.0, 0.0), normalise: bool = True) -> None:
        """Set the state; q is normalised (unless normalise is False: q is taken as it is, a unit
        quaternion the caller already has, e.g. from the compiled tick)."""
        if normalise:
            n = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
            self.q = (q[0] * n, q[1] * n, q[2] * n, q[3] * n)
        else:
            self.q = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
        self.omega = (float(omega[0]), float(omega[1]), float(omega[2]))

    def euler(self) -> Vec3:
        """ZYX Euler angles (roll, pitch, yaw), rad."""
        return quat_to_euler(*self.q)

    def angular_momentum_world(self) -> Vec3:
        """R (J omega): the angular momentum in world coordinates, kg m^2/s."""
        w, x, y, z = self.q
        hx, hy, hz = self._jx * self.omega[0], self._jy * self.omega[1], self._jz * self.omega[2]
        return (
            (1 - 2 * (y * y + z * z)) * hx + 2 * (x * y - w * z) * hy + 2 * (x * z + w * y) * hz,
            2 * (x * y + w * z) * hx + (1 - 2 * (x * x + z * z)) * hy + 2 * (y * z - w * x) * hz,
            2 * (x * z - w * y) * hx + 2 * (y * z + w * x) * hy + (1 - 2 * (x * x + y * y)) * hz,
        )

    def kinetic_energy_J(self) -> float:
        """Rotational kinetic energy 1/2 omega . J omega, J."""
        p, q, r = self.omega
        return 0.5 * (self._jx * p * p + self._jy * q * q + self._jz * r * r)

    def step(self, dt_s: float, torque_fn: TorqueFn) -> None:
        """One RK4 step of dt_s; torque_fn(q, omega) -> body torque (N m) is called per stage."""
        ax, ay, az = self._ax, self._ay, self._az
        ix, iy, iz = self._ix, self._iy, self._iz
        h = 0.5 * dt_s
        q = self.q
        omega = self.omega
        w0, x0, y0, z0 = q
        p0, q0, r0 = omega
        # Stage 1 at the start, 2 and 3 at the midpoints along k1 and k2, 4 at the end along k3.
        tx, ty, tz = torque_fn(q, omega)
        k1, s = stage(w0, x0, y0, z0, p0, q0, r0, w0, x0, y0, z0, p0, q0, r0, tx, ty, tz, ax, ay, az, ix, iy, iz, h)
        tx, ty, tz = torque_fn((s[0], s[1], s[2], s[3]), (s[4], s[5], s[6]))
        k2, s = stage(w0, x0, y0, z0, p0, q0, r0, *s, tx, ty, tz, ax, ay, az, ix, iy, iz, h)
        tx, ty, tz = torque_fn((s[0], s[1], s[2], s[3]), (s[4], s[5], s[6]))
        k3, s = stage(w0, x0, y0, z0, p0, q0, r0, *s, tx, ty, tz, ax, ay, az, ix, iy, iz, dt_s)
        tx, ty, tz = torque_fn((s[0], s[1], s[2], s[3]), (s[4], s[5], s[6]))
        self.q, self.omega = last_stage(w0, x0, y0, z0, p0, q0, r0, *k1, *k2, *k3, *s, tx, ty, tz,
                                        ax, ay, az, ix, iy, iz, dt_s)

    def step_rig(self, dt_s: float, coef: Sequence[float], viscous_Nms: Vec3, coulomb_Nm: Vec3,
                 smoothing_rad_s: float) -> None:
        """One RK4 step of dt_s under the rig's stage torque in one call (the batch kernel's step).

        coef = (moment of the forces along world down, N m; constant body torque, N m), held
        over the step; the friction -b omega - c tanh(omega / omega_s). The same floats as
        step() with the airframe's torque function of these coefficients.
        """
        q = self.q
        w = self.omega
        b = viscous_Nms
        c = coulomb_Nm
        self.q, self.omega = rk4_rig_step(q[0], q[1], q[2], q[3], w[0], w[1], w[2], coef[0], coef[1], coef[2],
                                          coef[3], coef[4], coef[5], b[0], b[1], b[2], c[0], c[1], c[2],
                                          1.0 / smoothing_rad_s, (self._ax, self._ay, self._az),
                                          (self._ix, self._iy, self._iz), dt_s)
