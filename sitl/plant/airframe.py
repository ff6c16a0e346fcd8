"""The simulated airframe: rigid body, rotors, rig and disturbances, stepped by the caller.

One `step` per control tick: the rotor lag first, then one RK4 step of the body
under the rotor torque (held over the step, from the lagged speeds), the rig's
gravity torque and joint friction, and the disturbance models (their coefficients
taken at the step's start time t_s, the attitude dependence evaluated per stage).

While swinging loads hang (SIM_PEND_LEN > 0, docs/plant.md) the body and the pendulums
are one state integrated by one RK4 step (`_step_swinging`), the string tensions solved
per stage from the coupled equations; otherwise the body alone is stepped as before.

A rig's imperfections (docs/plant.md): the rotor commands pass an ESC delay and quantisation
(`sitl.plant.esc`) before the lag, and the rotors' angles turn the gyro's vibration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.mapping import quat_to_euler
from sitl.numerics.rigid_fns import stage_torque
from sitl.numerics.vectors import ZERO3, Vec3
from sitl.plant.config import AirframeConfig
from sitl.plant.disturbances import DisturbanceSet, SwingingLoad, body_to_world, world_to_body
from sitl.plant.esc import CommandDelay, quantise_command
from sitl.plant.motors import Motors, Rotor4
from sitl.plant.rig import Quat, Rig, lever_torque_Nm
from sitl.plant.rigid_body import LEVEL, RigidBody, TorqueFn
from sitl.plant.sensors import GyroFault, Sensors


@dataclass(frozen=True, slots=True)
class PlantFaults:
    """The injected failures: per-motor thrust scale (1 OK, 0 OFF, 0.5 WRONG) and the gyro's fault."""

    motor_thrust_scale: Rotor4 = (1.0, 1.0, 1.0, 1.0)
    gyro: GyroFault = GyroFault.OK

    @property
    def any(self) -> bool:
        """True if anything is injected."""
        return self.gyro is not GyroFault.OK or self.motor_thrust_scale != (1.0, 1.0, 1.0, 1.0)


class Airframe:
    """The quadrotor on its 3-DOF gimbal rig (docs/architecture.md, "The plant").

    rng is the simulation's generator: the sensors draw their noise from it and each
    gust's turbulence generator is spawned from it.
    """

    __slots__ = (
        "config", "disturbances", "sensors", "_body", "_motors", "_rig", "_coef",
        "_torque_fn", "_frozen", "_dist_aff", "_dist_q", "_euler", "_swing_torque",
        "_inv_j", "_gyro_coef", "_esc_delay", "_esc_steps",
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
        # The swinging loads' string torque at the last step's start, N m (reported in DIST).
        self._swing_torque: Vec3 = ZERO3
        jx, jy, jz = config.true_inertia
        self._inv_j: Vec3 = (1.0 / jx, 1.0 / jy, 1.0 / jz)
        self._gyro_coef: Vec3 = ((jy - jz) / jx, (jz - jx) / jy, (jx - jy) / jz)
        self._esc_delay = (CommandDelay(config.esc_delay_ticks, config.omega_min_rad_s)
                           if config.esc_delay_ticks > 0 else None)
        self._esc_steps = int(config.esc_steps)
        self.reset_level()

    def _make_torque_fn(self) -> TorqueFn:
        coef = self._coef
        bx, by, bz = self._rig.viscous_Nms
        cx, cy, cz = self._rig.coulomb_Nm
        k = 1.0 / self._rig.smoothing_rad_s

        def torque(q: Quat, omega: Vec3) -> Vec3:  # the rig's stage torque, written once in rigid_fns
            mx, my, mz, tx, ty, tz = coef
            return stage_torque(mx, my, mz, tx, ty, tz, bx, by, bz, cx, cy, cz, k, *q, *omega)

        return torque

    # --- failure injection (docs/plant.md, "Fault hooks") -------------------------------------

    def set_motor_fault(self, index: int, thrust_scale: float) -> None:
        """Motor index (0..3 = motors 1..4) delivers thrust_scale x its thrust and drag torque.

        1.0 OK, 0.0 OFF, 0.5 WRONG; ValueError outside 0..3 or [0, 1]. The reported rotor
        speed (omega_rotor) becomes the effective sqrt(thrust_scale) x the real speed.
        """
        self._motors.set_fault(index, thrust_scale)

    def set_gyro_fault(self, fault: GyroFault) -> None:
        """Inject a gyro fault (GyroFault.OK clears it); see sitl.plant.sensors.GyroFault."""
        self.sensors.set_gyro_fault(fault)

    def faults(self) -> PlantFaults:
        """What is injected now."""
        return PlantFaults(self._motors.fault_scales, self.sensors.gyro_fault)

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
        self._swing_torque = ZERO3
        self.disturbances.reset_swing()
        if self._esc_delay is not None:
            self._esc_delay.reset()

    @property
    def esc_delay(self) -> CommandDelay | None:
        """The ESC's command delay line (a rig's imperfection), or None."""
        return self._esc_delay

    def set_state(self, q: Quat, omega: Vec3, normalise: bool = True) -> None:
        """Put the body at attitude q (w, x, y, z; normalised unless normalise is False) with body
        rates omega (rad/s)."""
        self._body.reset(q, omega, normalise)
        self._euler = None

    def set_rotor_speeds(self, omega_rad_s: Rotor4) -> None:
        """Set the rotors' mechanical speeds (rad/s; the compiled tick's hand-over)."""
        self._motors.set_speeds(omega_rad_s)

    def true_rotor_speeds(self) -> Rotor4:
        """The rotors' mechanical speeds (rad/s), no fault scaling."""
        return self._motors.omega_true_rad_s

    def record_disturbance(self, affine: tuple[Vec3, Vec3], q: Quat) -> None:
        """Keep a step's disturbance coefficients and the attitude at its start, as step() does,
        for dist_torque_Nm (the compiled tick steps the body itself)."""
        self._dist_aff = affine
        self._dist_q = q
        self._swing_torque = ZERO3  # it steps only while no load swings, as step() records then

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
            if self.disturbances.swinging_loads:
                self._swing_torque = self._static_swing_torque(t_s)
            return
        motors = self._motors
        if self._esc_delay is not None:
            omega_cmd_rad_s = self._esc_delay.push(omega_cmd_rad_s)
        if self._esc_steps > 0:
            cfg = self.config
            omega_cmd_rad_s = quantise_command(omega_cmd_rad_s, cfg.omega_min_rad_s, cfg.omega_max_rad_s,
                                               self._esc_steps)
        motors.step(omega_cmd_rad_s, dt_s)
        vib = self.sensors.vibration
        if vib is not None:
            vib.advance(motors.omega_rad_s, dt_s)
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
        if self.disturbances.swinging_loads:
            swinging = self.disturbances.swinging(t_s)
            if swinging:
                self._step_swinging(dt_s, swinging)
                return
            self._swing_torque = ZERO3
        rig = self._rig  # the same floats as body.step(dt_s, self._torque_fn), in one call (tests/test_numerics.py)
        body.step_rig(dt_s, self._coef, rig.viscous_Nms, rig.coulomb_Nm, rig.smoothing_rad_s)

    def _static_swing_torque(self, t_s: float) -> Vec3:
        tx = ty = tz = 0.0
        for s in self.disturbances.swinging(t_s):
            x, y, z = s.string_torque_Nm(LEVEL)
            tx += x
            ty += y
            tz += z
        return (tx, ty, tz)

    def _derivatives(self, q: Quat, omega: Vec3, loads: list[SwingingLoad], us: list[Vec3],
                     vs: list[Vec3]) -> tuple[Quat, Vec3, list[Vec3], list[Vec3], Vec3]:
        """d/dt of (q, omega, u_i, v_i) and the string torque (N m), the tensions solved exactly.

        With a0 the body's angular acceleration without the strings, n_i = r_i x R^T u_i and
        c_i = omega x (omega x r_i), the tensions solve (I + M) T = b with
        M_ij = m_i n_i . J^-1 n_j and b_i = m_i (g u_i,down + L |v_i|^2 - L d u_i . v_i
        - c_i . R^T u_i - a0 . n_i) (docs/plant.md).
        """
        p, qq, r = omega
        tx, ty, tz = self._torque_fn(q, omega)
        ix, iy, iz = self._inv_j
        gx, gy, gz = self._gyro_coef
        a0 = (tx * ix + gx * qq * r, ty * iy + gy * r * p, tz * iz + gz * p * qq)
        k = len(loads)
        ns: list[Vec3] = []
        cs: list[Vec3] = []
        ubs: list[Vec3] = []
        b: list[float] = []
        for i in range(k):
            ld = loads[i]
            u = us[i]
            v = vs[i]
            ub = world_to_body(q, u)
            rx, ry, rz = ld.r_body_m
            n = (ry * ub[2] - rz * ub[1], rz * ub[0] - rx * ub[2], rx * ub[1] - ry * ub[0])
            # omega x r, then omega x (omega x r)
            wx, wy, wz = qq * rz - r * ry, r * rx - p * rz, p * ry - qq * rx
            c = (qq * wz - r * wy, r * wx - p * wz, p * wy - qq * wx)
            length = ld.length_m
            vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
            uv = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
            b.append(ld.mass_kg * (ld.g_m_s2 * u[2] + length * vv - length * ld.damp_per_s * uv
                                   - (c[0] * ub[0] + c[1] * ub[1] + c[2] * ub[2])
                                   - (a0[0] * n[0] + a0[1] * n[1] + a0[2] * n[2])))
            ns.append(n)
            cs.append(c)
            ubs.append(ub)
        if k == 1:
            n = ns[0]
            tension = [b[0] / (1.0 + loads[0].mass_kg * (n[0] * n[0] * ix + n[1] * n[1] * iy + n[2] * n[2] * iz))]
        elif k == 2:
            # Cramer's rule; det >= 1 (I plus a positive diagonal times a Gram matrix)
            n1, n2 = ns
            m1, m2 = loads[0].mass_kg, loads[1].mass_kg
            g11 = n1[0] * n1[0] * ix + n1[1] * n1[1] * iy + n1[2] * n1[2] * iz
            g12 = n1[0] * n2[0] * ix + n1[1] * n2[1] * iy + n1[2] * n2[2] * iz
            g22 = n2[0] * n2[0] * ix + n2[1] * n2[1] * iy + n2[2] * n2[2] * iz
            a11, a12, a21, a22 = 1.0 + m1 * g11, m1 * g12, m2 * g12, 1.0 + m2 * g22
            det = a11 * a22 - a12 * a21
            tension = [(b[0] * a22 - a12 * b[1]) / det, (a11 * b[1] - a21 * b[0]) / det]
        else:
            a = [[(1.0 if i == j else 0.0) + loads[i].mass_kg * (ns[i][0] * ns[j][0] * ix + ns[i][1] * ns[j][1] * iy
                                                                 + ns[i][2] * ns[j][2] * iz)
                  for j in range(k)] for i in range(k)]
            tension = _solve(a, b)
        sx = sy = sz = 0.0
        for i in range(k):
            t = tension[i]
            sx += ns[i][0] * t
            sy += ns[i][1] * t
            sz += ns[i][2] * t
        alpha = (a0[0] + sx * ix, a0[1] + sy * iy, a0[2] + sz * iz)
        w, x, y, z = q
        dq = (
            -0.5 * (x * p + y * qq + z * r),
            0.5 * (w * p + y * r - z * qq),
            0.5 * (w * qq + z * p - x * r),
            0.5 * (w * r + x * qq - y * p),
        )
        dus: list[Vec3] = []
        dvs: list[Vec3] = []
        for i in range(k):
            ld = loads[i]
            rx, ry, rz = ld.r_body_m
            c = cs[i]
            acc_b = (alpha[1] * rz - alpha[2] * ry + c[0], alpha[2] * rx - alpha[0] * rz + c[1],
                     alpha[0] * ry - alpha[1] * rx + c[2])
            acc_w = body_to_world(q, acc_b)
            inv_l = 1.0 / ld.length_m
            tm = tension[i] / ld.mass_kg
            u = us[i]
            v = vs[i]
            d = ld.damp_per_s
            dvs.append((
                -acc_w[0] * inv_l - tm * inv_l * u[0] - d * v[0],
                -acc_w[1] * inv_l - tm * inv_l * u[1] - d * v[1],
                (ld.g_m_s2 - acc_w[2]) * inv_l - tm * inv_l * u[2] - d * v[2],
            ))
            dus.append(v)
        return dq, alpha, dus, dvs, (sx, sy, sz)

    def _step_swinging(self, dt_s: float, loads: list[SwingingLoad]) -> None:
        """One RK4 step of the body and the swinging loads together (coefficients as set by step)."""
        body = self._body
        q0 = body.q
        w0 = body.omega
        u0 = [ld.u for ld in loads]
        v0 = [ld.v for ld in loads]
        h = 0.5 * dt_s
        k = len(loads)

        def add4(a: Quat, d: Quat, f: float) -> Quat:
            return (a[0] + f * d[0], a[1] + f * d[1], a[2] + f * d[2], a[3] + f * d[3])

        def add3(a: Vec3, d: Vec3, f: float) -> Vec3:
            return (a[0] + f * d[0], a[1] + f * d[1], a[2] + f * d[2])

        dq1, dw1, du1, dv1, torque = self._derivatives(q0, w0, loads, u0, v0)
        self._swing_torque = torque
        dq2, dw2, du2, dv2, _ = self._derivatives(
            add4(q0, dq1, h), add3(w0, dw1, h), loads,
            [add3(u0[i], du1[i], h) for i in range(k)], [add3(v0[i], dv1[i], h) for i in range(k)])
        dq3, dw3, du3, dv3, _ = self._derivatives(
            add4(q0, dq2, h), add3(w0, dw2, h), loads,
            [add3(u0[i], du2[i], h) for i in range(k)], [add3(v0[i], dv2[i], h) for i in range(k)])
        dq4, dw4, du4, dv4, _ = self._derivatives(
            add4(q0, dq3, dt_s), add3(w0, dw3, dt_s), loads,
            [add3(u0[i], du3[i], dt_s) for i in range(k)], [add3(v0[i], dv3[i], dt_s) for i in range(k)])
        s = dt_s / 6.0

        def comb3(a: Vec3, k1: Vec3, k2: Vec3, k3: Vec3, k4: Vec3) -> Vec3:
            return (a[0] + s * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
                    a[1] + s * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
                    a[2] + s * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]))

        qn = (
            q0[0] + s * (dq1[0] + 2.0 * (dq2[0] + dq3[0]) + dq4[0]),
            q0[1] + s * (dq1[1] + 2.0 * (dq2[1] + dq3[1]) + dq4[1]),
            q0[2] + s * (dq1[2] + 2.0 * (dq2[2] + dq3[2]) + dq4[2]),
            q0[3] + s * (dq1[3] + 2.0 * (dq2[3] + dq3[3]) + dq4[3]),
        )
        body.reset(qn, comb3(w0, dw1, dw2, dw3, dw4))
        for i in range(k):
            loads[i].set_swing(comb3(u0[i], du1[i], du2[i], du3[i], du4[i]),
                               comb3(v0[i], dv1[i], dv2[i], dv3[i], dv4[i]))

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
        """Rotor speeds (1 front, 2 right, 3 back, 4 left), rad/s.

        A failed motor shows its effective speed sqrt(thrust_scale) x its real speed.
        """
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
        the first RK4 stage applied, swinging loads' string tension included. Logged as DIST.
        """
        (mx, my, mz), (tx, ty, tz) = self._dist_aff
        if self.disturbances.swinging_loads:
            sx, sy, sz = self._swing_torque
            tx, ty, tz = tx + sx, ty + sy, tz + sz
        if mx == 0.0 and my == 0.0 and mz == 0.0:
            return (tx, ty, tz)
        gx, gy, gz = lever_torque_Nm((mx, my, mz), self._dist_q)
        return (gx + tx, gy + ty, gz + tz)

    def measure(self) -> tuple[Vec3, Vec3]:
        """One tick's noisy (eta rad, sigma rad/s) of the current true state."""
        return self.sensors.measure(self.euler(), self._body.omega)


def _solve(a: list[list[float]], b: list[float]) -> list[float]:
    """x with a x = b by Gaussian elimination with partial pivoting (a small dense system)."""
    n = len(b)
    m = [row[:] + [b[i]] for i, row in enumerate(a)]
    for c in range(n):
        piv = max(range(c, n), key=lambda i: abs(m[i][c]))
        m[c], m[piv] = m[piv], m[c]
        d = m[c][c]
        for i in range(c + 1, n):
            f = m[i][c] / d
            if f != 0.0:
                row, top = m[i], m[c]
                for j in range(c, n + 1):
                    row[j] -= f * top[j]
    x = [0.0] * n
    for i in range(n - 1, -1, -1):
        acc = m[i][n]
        for j in range(i + 1, n):
            acc -= m[i][j] * x[j]
        x[i] = acc / m[i][i]
    return x
