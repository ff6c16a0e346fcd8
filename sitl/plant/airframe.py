"""The simulated airframe: rigid body, rotors, rig and disturbances, stepped by the caller.

One `step` per control tick: the rotor lag first, then one RK4 step of the body
under the rotor torque (held over the step, from the lagged speeds), the rig's
gravity torque and joint friction, and the disturbance models (their coefficients
taken at the step's start time t_s, the attitude dependence evaluated per stage).
"""

from __future__ import annotations

import math

import numpy as np

from protocol.mapping import quat_to_euler
from sitl.plant.config import AirframeConfig
from sitl.plant.disturbances import DisturbanceSet
from sitl.plant.motors import Motors, Rotor4
from sitl.plant.rig import Quat, Rig, lever_torque_Nm
from sitl.plant.rigid_body import LEVEL, RigidBody, TorqueFn
from sitl.plant.sensors import Sensors
from sitl.vectors import ZERO3, Vec3


class Airframe:
    """The quadrotor on its 3-DOF gimbal rig (docs/architecture.md, "The plant").

    rng is the simulation's generator: the sensors draw their noise from it and each
    gust's turbulence generator is spawned from it.
    """

    __slots__ = (
        "config", "disturbances", "sensors", "_body", "_motors", "_rig", "_coef",
        "_torque_fn", "_frozen", "_dist_aff", "_dist_q", "_euler",
    )

    def __init__(self, config: AirframeConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._body = RigidBody(config.true_inertia)
        self._motors = Motors(config)
        self._rig = Rig(config)
        #: The loads and gusts acting on the body.
        self.disturbances = DisturbanceSet(config, rng)
        #: The noisy attitude and gyro measurements.
        self.sensors = Sensors(config, rng)
        # Per-step coefficients of the stage torque: total moment (rig gravity plus
        # disturbances, N m) and the constant body torque (rotors plus disturbances, N m).
        self._coef = [0.0] * 6
        self._torque_fn = self._make_torque_fn()
        self._frozen = False
        self._dist_aff = (ZERO3, ZERO3)
        self._dist_q: Quat = LEVEL
        self._euler: Vec3 | None = None
        self.reset_level()

    def _make_torque_fn(self) -> TorqueFn:
        coef = self._coef
        bx, by, bz = self._rig.viscous_Nms
        cx, cy, cz = self._rig.coulomb_Nm
        k = 1.0 / self._rig.smoothing_rad_s
        tanh = math.tanh

        def torque(q: Quat, omega: Vec3) -> Vec3:
            w, x, y, z = q
            p, qq, r = omega
            mx, my, mz, tx, ty, tz = coef
            gx = 2.0 * (x * z - w * y)
            gy = 2.0 * (y * z + w * x)
            gz = 1.0 - 2.0 * (x * x + y * y)
            return (
                tx + my * gz - mz * gy - bx * p - cx * tanh(p * k),
                ty + mz * gx - mx * gz - by * qq - cy * tanh(qq * k),
                tz + mx * gy - my * gx - bz * r - cz * tanh(r * k),
            )

        return torque

    def reseed(self, rng: np.random.Generator) -> None:
        """Draw sensor noise and later gusts' turbulence from rng (e.g. at every arm)."""
        self.sensors.reseed(rng)
        self.disturbances.reseed(rng)

    def reset_level(self) -> None:
        """Level, at rest, rotors at idle. Disturbances are kept (clear them separately)."""
        self._body.reset(LEVEL, ZERO3)
        self._motors.reset()
        self._dist_aff = (ZERO3, ZERO3)
        self._dist_q = LEVEL
        self._euler = None

    @property
    def frozen(self) -> bool:
        """True while disarmed: the body held level at rest, rotors at idle, nothing integrated."""
        return self._frozen

    @frozen.setter
    def frozen(self, value: bool) -> None:
        self._frozen = bool(value)
        if self._frozen:
            self.reset_level()

    def step(self, omega_cmd_rad_s: Rotor4, t_s: float, dt_s: float) -> None:
        """Advance from t_s to t_s + dt_s (s) with rotor speed commands (rad/s)."""
        self._euler = None
        if self._frozen:
            # On the bracket's stop: the disturbances' torque is still reported at level.
            self._dist_aff = self.disturbances.affine_Nm(t_s)
            self._dist_q = LEVEL
            return
        motors = self._motors
        motors.step(omega_cmd_rad_s, dt_s)
        rx, ry, rz = motors.torque_Nm()
        aff = self.disturbances.affine_Nm(t_s)
        (dmx, dmy, dmz), (dcx, dcy, dcz) = aff
        gmx, gmy, gmz = self._rig.gravity_moment_Nm
        c = self._coef
        c[0] = gmx + dmx
        c[1] = gmy + dmy
        c[2] = gmz + dmz
        c[3] = rx + dcx
        c[4] = ry + dcy
        c[5] = rz + dcz
        body = self._body
        self._dist_aff = aff
        self._dist_q = body.q
        body.step(dt_s, self._torque_fn)

    @property
    def quaternion(self) -> Quat:
        """Attitude (w, x, y, z), body to world NED."""
        return self._body.q

    def euler(self) -> Vec3:
        """True ZYX Euler angles (roll, pitch, yaw), rad."""
        e = self._euler
        if e is None:
            e = self._euler = quat_to_euler(*self._body.q)
        return e

    def omega_body(self) -> Vec3:
        """True body rates (p, q, r), rad/s."""
        return self._body.omega

    def omega_rotor(self) -> Rotor4:
        """Rotor speeds (1 front, 2 right, 3 back, 4 left), rad/s."""
        return self._motors.omega_rad_s

    def thrust_N(self) -> float:
        """Total rotor thrust, N."""
        return self._motors.thrust_N()

    def rotor_torque_Nm(self) -> Vec3:
        """Body torque of the rotors at their current speeds, N m."""
        return self._motors.torque_Nm()

    def dist_torque_Nm(self) -> Vec3:
        """The disturbance models' true torque (loads, gusts; no rig) at the last step, N m.

        Evaluated at the last step's start (time t_s and the attitude then): the torque
        the first RK4 stage applied. Logged as DIST.
        """
        (mx, my, mz), (tx, ty, tz) = self._dist_aff
        if mx == 0.0 and my == 0.0 and mz == 0.0:
            return (tx, ty, tz)
        gx, gy, gz = lever_torque_Nm((mx, my, mz), self._dist_q)
        return (gx + tx, gy + ty, gz + tz)

    def measure(self) -> tuple[Vec3, Vec3]:
        """One tick's noisy (eta rad, sigma rad/s) of the current true state."""
        return self.sensors.measure(self.euler(), self._body.omega)
