"""A rigid body on a spherical joint: attitude quaternion and body rates, RK4.

State: unit quaternion q = (w, x, y, z), Hamilton, body to world NED (ZYX Euler as
in protocol/mapping.py), and body rates omega = (p, q, r) FRD in rad/s.

    dq/dt = 1/2 q (x) (0, omega)
    J domega/dt = tau - omega x (J omega)      (J diagonal, the TRUE inertia, kg m^2)

The quaternion is renormalised after every step. Plain Python floats throughout:
this runs four stages per 1 ms tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from protocol.mapping import quat_to_euler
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

    def reset(self, q: Quat = LEVEL, omega: Vec3 = (0.0, 0.0, 0.0)) -> None:
        """Set the state; q is normalised."""
        n = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        self.q = (q[0] * n, q[1] * n, q[2] * n, q[3] * n)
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
        w0, x0, y0, z0 = self.q
        p0, q0, r0 = self.omega

        # Stage 1 at the start.
        tx, ty, tz = torque_fn(self.q, self.omega)
        kw1 = -0.5 * (x0 * p0 + y0 * q0 + z0 * r0)
        kx1 = 0.5 * (w0 * p0 + y0 * r0 - z0 * q0)
        ky1 = 0.5 * (w0 * q0 + z0 * p0 - x0 * r0)
        kz1 = 0.5 * (w0 * r0 + x0 * q0 - y0 * p0)
        kp1 = tx * ix + ax * q0 * r0
        kq1 = ty * iy + ay * r0 * p0
        kr1 = tz * iz + az * p0 * q0

        # Stage 2 at the midpoint along k1.
        w, x, y, z = w0 + h * kw1, x0 + h * kx1, y0 + h * ky1, z0 + h * kz1
        p, q, r = p0 + h * kp1, q0 + h * kq1, r0 + h * kr1
        tx, ty, tz = torque_fn((w, x, y, z), (p, q, r))
        kw2 = -0.5 * (x * p + y * q + z * r)
        kx2 = 0.5 * (w * p + y * r - z * q)
        ky2 = 0.5 * (w * q + z * p - x * r)
        kz2 = 0.5 * (w * r + x * q - y * p)
        kp2 = tx * ix + ax * q * r
        kq2 = ty * iy + ay * r * p
        kr2 = tz * iz + az * p * q

        # Stage 3 at the midpoint along k2.
        w, x, y, z = w0 + h * kw2, x0 + h * kx2, y0 + h * ky2, z0 + h * kz2
        p, q, r = p0 + h * kp2, q0 + h * kq2, r0 + h * kr2
        tx, ty, tz = torque_fn((w, x, y, z), (p, q, r))
        kw3 = -0.5 * (x * p + y * q + z * r)
        kx3 = 0.5 * (w * p + y * r - z * q)
        ky3 = 0.5 * (w * q + z * p - x * r)
        kz3 = 0.5 * (w * r + x * q - y * p)
        kp3 = tx * ix + ax * q * r
        kq3 = ty * iy + ay * r * p
        kr3 = tz * iz + az * p * q

        # Stage 4 at the end along k3.
        w, x, y, z = w0 + dt_s * kw3, x0 + dt_s * kx3, y0 + dt_s * ky3, z0 + dt_s * kz3
        p, q, r = p0 + dt_s * kp3, q0 + dt_s * kq3, r0 + dt_s * kr3
        tx, ty, tz = torque_fn((w, x, y, z), (p, q, r))
        kw4 = -0.5 * (x * p + y * q + z * r)
        kx4 = 0.5 * (w * p + y * r - z * q)
        ky4 = 0.5 * (w * q + z * p - x * r)
        kz4 = 0.5 * (w * r + x * q - y * p)
        kp4 = tx * ix + ax * q * r
        kq4 = ty * iy + ay * r * p
        kr4 = tz * iz + az * p * q

        s = dt_s / 6.0
        w = w0 + s * (kw1 + 2.0 * (kw2 + kw3) + kw4)
        x = x0 + s * (kx1 + 2.0 * (kx2 + kx3) + kx4)
        y = y0 + s * (ky1 + 2.0 * (ky2 + ky3) + ky4)
        z = z0 + s * (kz1 + 2.0 * (kz2 + kz3) + kz4)
        n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        self.q = (w * n, x * n, y * n, z * n)
        self.omega = (
            p0 + s * (kp1 + 2.0 * (kp2 + kp3) + kp4),
            q0 + s * (kq1 + 2.0 * (kq2 + kq3) + kq4),
            r0 + s * (kr1 + 2.0 * (kr2 + kr3) + kr4),
        )
