"""The '+' frame's mixer arithmetic (docs/architecture.md, "The plant"),
marked by jit (CPython in the classes, compiled in the batch kernel).

The inverse of the nominal rotor model: body torque (N m) and total thrust (N) to rotor
speed commands (rad/s), w_i^2 clipped to [w_min^2, w_max^2]. Called by
sitl.plant.motors.Mixer and by the batch kernel.
"""

from __future__ import annotations

import math

from sitl.numerics.jit import jit


@jit
def clip_square(s: float, lo: float, hi: float) -> tuple[float, bool]:
    """s clipped to [lo, hi], and whether it was clipped."""
    if s < lo:
        return lo, True
    if s > hi:
        return hi, True
    return s, False


@jit
def mix(tx_Nm: float, ty_Nm: float, tz_Nm: float, total_thrust_N: float, inv_kf: float, inv_lkf: float,
        inv_kt: float, s_min: float, s_max: float
        ) -> tuple[tuple[float, float, float, float], tuple[bool, bool, bool]]:
    """(rotor speed commands rad/s, saturated per axis) for a body torque and total thrust.

    inv_kf = 1/k_F, inv_lkf = 1/(l k_F), inv_kt = 1/k_T; s_min, s_max = w_min^2, w_max^2.
    saturated: roll if rotor 2 or 4 was clipped, pitch if 1 or 3, yaw if any.
    """
    s = total_thrust_N * inv_kf * 0.25  # S/4
    x = tx_Nm * inv_lkf * 0.5  # X/2
    y = ty_Nm * inv_lkf * 0.5  # Y/2
    z = tz_Nm * inv_kt * 0.25  # Z/4
    s1, c1 = clip_square(s + z + y, s_min, s_max)
    s2, c2 = clip_square(s - z - x, s_min, s_max)
    s3, c3 = clip_square(s + z - y, s_min, s_max)
    s4, c4 = clip_square(s - z + x, s_min, s_max)
    roll = c2 or c4
    pitch = c1 or c3
    return (math.sqrt(s1), math.sqrt(s2), math.sqrt(s3), math.sqrt(s4)), (roll, pitch, roll or pitch)
