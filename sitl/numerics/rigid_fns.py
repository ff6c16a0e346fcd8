"""The rigid body's and the rig's arithmetic (docs/architecture.md, "The plant"),
marked by jit (CPython in the classes, compiled in the batch kernel).

Euler's equations for a diagonal inertia, the quaternion kinematics dq/dt = 1/2 q (x) (0, omega),
the four RK4 stages and their combination (the quaternion renormalised), and the gimbal rig's
stage torque (gravity on the centre-of-mass offset and the disturbances' moment times the
world's down axis, joint friction, a constant body torque). Called by
sitl.plant.rigid_body.RigidBody (whose torque may be any Python function) and sitl.plant.rig,
and, composed with the rig's torque in `rk4_rig_step`, by the batch kernel.

State of seven floats: q = (w, x, y, z), Hamilton, body to world NED; omega = (p, q, r) FRD,
rad/s. a = ((Jy - Jz)/Jx, (Jz - Jx)/Jy, (Jx - Jy)/Jz), i = (1/Jx, 1/Jy, 1/Jz).
"""

from __future__ import annotations

import math

from sitl.numerics.jit import jit

State = tuple[float, float, float, float, float, float, float]
Vec3 = tuple[float, float, float]


@jit
def gravity_dir_body(w: float, x: float, y: float, z: float) -> Vec3:
    """R^T (0, 0, 1): the world's down axis in body coordinates (unitless)."""
    return (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


@jit
def lever_torque(m0: float, m1: float, m2: float, w: float, x: float, y: float, z: float) -> Vec3:
    """Torque of forces along world down, moment x R^T (0, 0, 1), N m (moment: sum_i F_i r_i)."""
    gx, gy, gz = gravity_dir_body(w, x, y, z)
    return (m1 * gz - m2 * gy, m2 * gx - m0 * gz, m0 * gy - m1 * gx)


@jit
def stage_torque(m0: float, m1: float, m2: float, t0: float, t1: float, t2: float,
                 b0: float, b1: float, b2: float, c0: float, c1: float, c2: float, inv_smooth: float,
                 w: float, x: float, y: float, z: float, p: float, q: float, r: float) -> Vec3:
    """The body torque (N m) at one RK4 stage: the constant torque t, the moment m (N m) of the
    forces along world down crossed with R^T (0, 0, 1), and the joint friction
    -b omega - c tanh(omega / omega_s) (inv_smooth = 1 / omega_s)."""
    gx, gy, gz = gravity_dir_body(w, x, y, z)
    return (t0 + m1 * gz - m2 * gy - b0 * p - c0 * math.tanh(p * inv_smooth),
            t1 + m2 * gx - m0 * gz - b1 * q - c1 * math.tanh(q * inv_smooth),
            t2 + m0 * gy - m1 * gx - b2 * r - c2 * math.tanh(r * inv_smooth))


@jit
def derivative(w: float, x: float, y: float, z: float, p: float, q: float, r: float,
               tx: float, ty: float, tz: float, ax: float, ay: float, az: float,
               ix: float, iy: float, iz: float) -> State:
    """d/dt of (q, omega) under the body torque t (N m): the quaternion kinematics and Euler's
    equations domega/dt = t / J + a (cross products)."""
    return (-0.5 * (x * p + y * q + z * r),
            0.5 * (w * p + y * r - z * q),
            0.5 * (w * q + z * p - x * r),
            0.5 * (w * r + x * q - y * p),
            tx * ix + ax * q * r,
            ty * iy + ay * r * p,
            tz * iz + az * p * q)


@jit
def advance(base: State, k: State, h: float) -> State:
    """base + h k, the state of the next RK4 stage."""
    return (base[0] + h * k[0], base[1] + h * k[1], base[2] + h * k[2], base[3] + h * k[3],
            base[4] + h * k[4], base[5] + h * k[5], base[6] + h * k[6])


@jit
def stage(w0: float, x0: float, y0: float, z0: float, p0: float, q0: float, r0: float,
          w: float, x: float, y: float, z: float, p: float, q: float, r: float, tx: float, ty: float, tz: float,
          ax: float, ay: float, az: float, ix: float, iy: float, iz: float, h_next: float) -> tuple[State, State]:
    """One RK4 stage at (w..r) under torque t: its slope k, and the next stage's state base + h_next k
    (base = (w0..r0), the step's start)."""
    k = derivative(w, x, y, z, p, q, r, tx, ty, tz, ax, ay, az, ix, iy, iz)
    return k, advance((w0, x0, y0, z0, p0, q0, r0), k, h_next)


@jit
def combine(base: State, k1: State, k2: State, k3: State, k4: State, dt_s: float
            ) -> tuple[tuple[float, float, float, float], Vec3]:
    """The RK4 step's end, (q, omega): base + dt/6 (k1 + 2 (k2 + k3) + k4), q renormalised."""
    s = dt_s / 6.0
    w = base[0] + s * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
    x = base[1] + s * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
    y = base[2] + s * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
    z = base[3] + s * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return ((w * n, x * n, y * n, z * n),
            (base[4] + s * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
             base[5] + s * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
             base[6] + s * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6])))


@jit
def last_stage(w0: float, x0: float, y0: float, z0: float, p0: float, q0: float, r0: float,
               k1w: float, k1x: float, k1y: float, k1z: float, k1p: float, k1q: float, k1r: float,
               k2w: float, k2x: float, k2y: float, k2z: float, k2p: float, k2q: float, k2r: float,
               k3w: float, k3x: float, k3y: float, k3z: float, k3p: float, k3q: float, k3r: float,
               w: float, x: float, y: float, z: float, p: float, q: float, r: float, tx: float, ty: float, tz: float,
               ax: float, ay: float, az: float, ix: float, iy: float, iz: float, dt_s: float
               ) -> tuple[tuple[float, float, float, float], Vec3]:
    """The fourth stage's slope at (w..r) under torque t, then the step's end (combine): for a
    caller whose torque is a Python function, the slopes and states passed as plain floats."""
    k4 = derivative(w, x, y, z, p, q, r, tx, ty, tz, ax, ay, az, ix, iy, iz)
    return combine((w0, x0, y0, z0, p0, q0, r0), (k1w, k1x, k1y, k1z, k1p, k1q, k1r),
                   (k2w, k2x, k2y, k2z, k2p, k2q, k2r), (k3w, k3x, k3y, k3z, k3p, k3q, k3r), k4, dt_s)


@jit
def rk4_rig_step(w: float, x: float, y: float, z: float, p: float, q: float, r: float,
                 m0: float, m1: float, m2: float, t0: float, t1: float, t2: float,
                 b0: float, b1: float, b2: float, c0: float, c1: float, c2: float, inv_smooth: float,
                 a: Vec3, i: Vec3, dt_s: float) -> tuple[tuple[float, float, float, float], Vec3]:
    """One RK4 step of dt_s under the rig's stage torque (stage_torque with these coefficients,
    held over the step): the new (q, omega). The stages of RigidBody.step, in its order."""
    h = 0.5 * dt_s
    ax, ay, az = a
    ix, iy, iz = i
    tx, ty, tz = stage_torque(m0, m1, m2, t0, t1, t2, b0, b1, b2, c0, c1, c2, inv_smooth, w, x, y, z, p, q, r)
    k1, s = stage(w, x, y, z, p, q, r, w, x, y, z, p, q, r, tx, ty, tz, ax, ay, az, ix, iy, iz, h)
    tx, ty, tz = stage_torque(m0, m1, m2, t0, t1, t2, b0, b1, b2, c0, c1, c2, inv_smooth, *s)
    k2, s = stage(w, x, y, z, p, q, r, *s, tx, ty, tz, ax, ay, az, ix, iy, iz, h)
    tx, ty, tz = stage_torque(m0, m1, m2, t0, t1, t2, b0, b1, b2, c0, c1, c2, inv_smooth, *s)
    k3, s = stage(w, x, y, z, p, q, r, *s, tx, ty, tz, ax, ay, az, ix, iy, iz, dt_s)
    tx, ty, tz = stage_torque(m0, m1, m2, t0, t1, t2, b0, b1, b2, c0, c1, c2, inv_smooth, *s)
    k4 = derivative(*s, tx, ty, tz, ax, ay, az, ix, iy, iz)
    return combine((w, x, y, z, p, q, r), k1, k2, k3, k4, dt_s)
