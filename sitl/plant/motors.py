"""The '+' frame's mixer and rotors (docs/architecture.md, "The plant"). Plain floats, SI units.

Body FRD: rotor 1 front (+x), 2 right (+y), 3 back (-x), 4 left (-y). Rotor i
pushes T_i = k_F w_i^2 along -z body, so

    tau_x = l (T4 - T2),   tau_y = l (T1 - T3),
    tau_z = k_T (w1^2 + w3^2 - w2^2 - w4^2)   (rotors 1 and 3 give +z reaction).
"""

from __future__ import annotations

import math

from sitl.plant.config import AirframeConfig
from sitl.vectors import Vec3

Rotor4 = tuple[float, float, float, float]


def rotor_torque_Nm(omega_rad_s: Rotor4, arm_length_m: float, k_f: float, k_t: float) -> Vec3:
    """Body torque (N m) of the four rotors at speeds omega_rad_s (rad/s)."""
    s1 = omega_rad_s[0] * omega_rad_s[0]
    s2 = omega_rad_s[1] * omega_rad_s[1]
    s3 = omega_rad_s[2] * omega_rad_s[2]
    s4 = omega_rad_s[3] * omega_rad_s[3]
    lk = arm_length_m * k_f
    return (lk * (s4 - s2), lk * (s1 - s3), k_t * (s1 + s3 - s2 - s4))


class Mixer:
    """Torque and total thrust to rotor speed commands: the exact inverse of the rotor model."""

    __slots__ = ("_inv_kf", "_inv_lkf", "_inv_kt", "_s_min", "_s_max")

    def __init__(self, config: AirframeConfig) -> None:
        self._inv_kf = 1.0 / config.k_f
        self._inv_lkf = 1.0 / (config.arm_length_m * config.k_f)
        self._inv_kt = 1.0 / config.k_t
        self._s_min = config.omega_min_rad_s**2
        self._s_max = config.omega_max_rad_s**2

    def mix(self, torque_Nm: Vec3, total_thrust_N: float) -> tuple[Rotor4, tuple[bool, bool, bool]]:
        """Rotor speed commands (rad/s) for a body torque (N m) and total thrust (N).

        w_i^2 is clipped to [w_min^2, w_max^2]. saturated is per axis: roll if rotor 2
        or 4 was clipped, pitch if 1 or 3, yaw if any.
        """
        s = total_thrust_N * self._inv_kf * 0.25  # S/4
        x = torque_Nm[0] * self._inv_lkf * 0.5  # X/2
        y = torque_Nm[1] * self._inv_lkf * 0.5  # Y/2
        z = torque_Nm[2] * self._inv_kt * 0.25  # Z/4
        s1 = s + z + y
        s3 = s + z - y
        s2 = s - z - x
        s4 = s - z + x
        lo = self._s_min
        hi = self._s_max
        c1 = c2 = c3 = c4 = False
        if s1 < lo:
            s1, c1 = lo, True
        elif s1 > hi:
            s1, c1 = hi, True
        if s2 < lo:
            s2, c2 = lo, True
        elif s2 > hi:
            s2, c2 = hi, True
        if s3 < lo:
            s3, c3 = lo, True
        elif s3 > hi:
            s3, c3 = hi, True
        if s4 < lo:
            s4, c4 = lo, True
        elif s4 > hi:
            s4, c4 = hi, True
        sqrt = math.sqrt
        roll = c2 or c4
        pitch = c1 or c3
        return (sqrt(s1), sqrt(s2), sqrt(s3), sqrt(s4)), (roll, pitch, roll or pitch)


class Motors:
    """Four rotors with a first-order speed lag, speeds clipped to [w_min, w_max] (rad/s)."""

    __slots__ = ("_w", "_tau", "_lo", "_hi", "_k_f", "_k_t", "_lkf", "_dt", "_alpha")

    def __init__(self, config: AirframeConfig) -> None:
        self._tau = config.motor_tau_s
        self._lo = config.omega_min_rad_s
        self._hi = config.omega_max_rad_s
        self._k_f = config.k_f
        self._k_t = config.k_t
        self._lkf = config.arm_length_m * config.k_f
        self._dt = -1.0
        self._alpha = 1.0
        self._w: Rotor4 = (self._lo,) * 4

    def reset(self, omega_rad_s: float | None = None) -> None:
        """Set every rotor to omega_rad_s (default idle, w_min), clipped to the limits."""
        w = self._lo if omega_rad_s is None else min(self._hi, max(self._lo, omega_rad_s))
        self._w = (w, w, w, w)

    def step(self, omega_cmd_rad_s: Rotor4, dt_s: float) -> Rotor4:
        """Advance the lag by dt_s: w += (w_cmd - w)(1 - exp(-dt/tau)) exactly. Returns speeds."""
        if dt_s != self._dt:
            self._dt = dt_s
            self._alpha = 1.0 - math.exp(-dt_s / self._tau) if self._tau > 0.0 else 1.0
        a = self._alpha
        lo = self._lo
        hi = self._hi
        w1, w2, w3, w4 = self._w
        c1, c2, c3, c4 = omega_cmd_rad_s
        c1 = lo if c1 < lo else hi if c1 > hi else c1
        c2 = lo if c2 < lo else hi if c2 > hi else c2
        c3 = lo if c3 < lo else hi if c3 > hi else c3
        c4 = lo if c4 < lo else hi if c4 > hi else c4
        w = (w1 + (c1 - w1) * a, w2 + (c2 - w2) * a, w3 + (c3 - w3) * a, w4 + (c4 - w4) * a)
        self._w = w
        return w

    @property
    def omega_rad_s(self) -> Rotor4:
        """Current rotor speeds, rad/s."""
        return self._w

    def torque_Nm(self) -> Vec3:
        """Body torque of the rotors at their current speeds, N m."""
        w1, w2, w3, w4 = self._w
        s1 = w1 * w1
        s2 = w2 * w2
        s3 = w3 * w3
        s4 = w4 * w4
        lk = self._lkf
        return (lk * (s4 - s2), lk * (s1 - s3), self._k_t * (s1 + s3 - s2 - s4))

    def thrust_N(self) -> float:
        """Total thrust of the rotors at their current speeds, N (along -z body)."""
        w1, w2, w3, w4 = self._w
        return self._k_f * (w1 * w1 + w2 * w2 + w3 * w3 + w4 * w4)
