"""The '+' frame's mixer and rotors (docs/architecture.md, "The plant"). Plain floats, SI units.

Body FRD: rotor 1 front (+x), 2 right (+y), 3 back (-x), 4 left (-y). Rotor i
pushes T_i = k_F w_i^2 along -z body, so

    tau_x = l (T4 - T2),   tau_y = l (T1 - T3),
    tau_z = k_T (w1^2 + w3^2 - w2^2 - w4^2)   (rotors 1 and 3 give +z reaction).

The classes hold the constants and the rotor states; the arithmetic (mixer, lag, rotor torque)
is sitl.numerics.mixer_fns and motor_fns (shared with the batch kernel, which compiles them).
"""

from __future__ import annotations

import math

from sitl.numerics.mixer_fns import mix
from sitl.numerics.motor_fns import lag4, rotor_torque
from sitl.numerics.vectors import Vec3
from sitl.plant.config import AirframeConfig, Rotor4
from sitl.plant.esc import RotorLag

__all__ = ["Mixer", "Motors", "Rotor4", "rotor_torque_Nm"]


def rotor_torque_Nm(omega_rad_s: Rotor4, arm_length_m: float, k_f: float, k_t: float) -> Vec3:
    """Body torque (N m) of the four rotors at speeds omega_rad_s (rad/s)."""
    w = omega_rad_s
    return rotor_torque(w[0], w[1], w[2], w[3], arm_length_m * k_f, k_t, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)


class Mixer:
    """Torque and total thrust to rotor speed commands: the inverse of the NOMINAL rotor model.

    It assumes every SIM_KF_Mi and SIM_EFF_Mi is 1 (the hard plant's mismatch is not inverted).
    """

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
        return mix(torque_Nm[0], torque_Nm[1], torque_Nm[2], total_thrust_N, self._inv_kf, self._inv_lkf,
                   self._inv_kt, self._s_min, self._s_max)


class Motors:
    """Four rotors with a first-order speed lag, speeds clipped to [w_min, w_max] (rad/s).

    The hard plant (docs/plant.md): rotor i follows sqrt(eff_i) x its clipped command
    (so it delivers eff_i x the commanded w^2 at steady state), and pushes
    T_i = s_i kf_i k_F w_i^2 with drag torque s_i k_T w_i^2, where kf_i is SIM_KF_Mi and
    s_i the thrust scale of an injected motor fault (1 OK, 0 OFF, 0.5 WRONG). With every
    factor 1 the arithmetic is the plain model's.
    """

    __slots__ = (
        "_w", "_tau", "_lo", "_hi", "_k_f", "_k_t", "_lkf", "_dt", "_alpha",
        "_plain", "_eff_root", "_kf_scale", "_fault", "_cf", "_ct", "lag",
    )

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
        e = config.efficiency
        self._eff_root: Rotor4 = (math.sqrt(e[0]), math.sqrt(e[1]), math.sqrt(e[2]), math.sqrt(e[3]))
        self._kf_scale: Rotor4 = tuple(float(k) for k in config.kf_scale)  # type: ignore[assignment]
        self._fault: Rotor4 = (1.0, 1.0, 1.0, 1.0)
        self._cf: Rotor4 = self._fault
        self._ct: Rotor4 = self._fault
        self._plain = True
        #: A rig's lag (slew limit, spin-down constant: sitl.plant.esc.RotorLag) or None: the plain lag.
        self.lag: RotorLag | None = RotorLag.from_config(config)
        self._update()

    def _update(self) -> None:
        f = self._fault
        k = self._kf_scale
        #: thrust factor kf_i s_i and drag factor s_i per rotor
        self._cf = (k[0] * f[0], k[1] * f[1], k[2] * f[2], k[3] * f[3])
        self._ct = f
        ones = (1.0, 1.0, 1.0, 1.0)
        self._plain = self._eff_root == ones and self._cf == ones and self._ct == ones

    def set_fault(self, index: int, thrust_scale: float) -> None:
        """Scale rotor index's (0..3 = motors 1..4) real thrust and drag torque; 1.0 clears."""
        if not (isinstance(index, int) and 0 <= index <= 3):
            raise ValueError(f"motor index {index!r} is not 0..3 (motors 1..4)")
        s = float(thrust_scale)
        if not 0.0 <= s <= 1.0:
            raise ValueError(f"motor thrust scale {thrust_scale!r} is not in [0, 1] (1 OK, 0 OFF, 0.5 WRONG)")
        f = list(self._fault)
        f[index] = s
        self._fault = (f[0], f[1], f[2], f[3])
        self._update()

    @property
    def fault_scales(self) -> Rotor4:
        """The injected thrust scale per rotor (1.0 = no fault)."""
        return self._fault

    def reset(self, omega_rad_s: float | None = None) -> None:
        """Set every rotor to omega_rad_s (default idle, w_min), clipped to the limits."""
        w = self._lo if omega_rad_s is None else min(self._hi, max(self._lo, omega_rad_s))
        self._w = (w, w, w, w)

    def set_speeds(self, omega_rad_s: Rotor4) -> None:
        """Set each rotor's mechanical speed (rad/s) as it is (the compiled tick's hand-over)."""
        self._w = (float(omega_rad_s[0]), float(omega_rad_s[1]), float(omega_rad_s[2]), float(omega_rad_s[3]))

    def step(self, omega_cmd_rad_s: Rotor4, dt_s: float) -> Rotor4:
        """Advance the lag by dt_s: w += (w_cmd - w)(1 - exp(-dt/tau)) exactly. Returns speeds."""
        if dt_s != self._dt:
            self._dt = dt_s
            self._alpha = 1.0 - math.exp(-dt_s / self._tau) if self._tau > 0.0 else 1.0
        a = self._alpha
        lo = self._lo
        hi = self._hi
        c1, c2, c3, c4 = omega_cmd_rad_s
        if self.lag is not None:
            c1 = lo if c1 < lo else hi if c1 > hi else c1
            c2 = lo if c2 < lo else hi if c2 > hi else c2
            c3 = lo if c3 < lo else hi if c3 > hi else c3
            c4 = lo if c4 < lo else hi if c4 > hi else c4
            if not self._plain:
                e = self._eff_root
                c1, c2, c3, c4 = c1 * e[0], c2 * e[1], c3 * e[2], c4 * e[3]
            w = self.lag.step(self._w, (c1, c2, c3, c4), dt_s)
        else:
            # sitl.numerics.motor_fns: clip, sqrt(eff) (x 1.0 on the plain rotors), the lag (up = down)
            w1, w2, w3, w4 = self._w
            e = self._eff_root
            w = lag4(w1, w2, w3, w4, c1, c2, c3, c4, lo, hi, e[0], e[1], e[2], e[3], a, a)
        self._w = w
        return w

    @property
    def omega_rad_s(self) -> Rotor4:
        """Current rotor speeds, rad/s: with a motor fault, the effective sqrt(s_i) w_i."""
        w = self._w
        if self._plain:
            return w
        f = self._fault
        sqrt = math.sqrt
        return (sqrt(f[0]) * w[0], sqrt(f[1]) * w[1], sqrt(f[2]) * w[2], sqrt(f[3]) * w[3])

    @property
    def omega_true_rad_s(self) -> Rotor4:
        """The rotors' mechanical speeds, rad/s (no fault scaling)."""
        return self._w

    def torque_Nm(self) -> Vec3:
        """Body torque of the rotors at their current speeds, N m."""
        w = self._w
        f = self._cf
        d = self._ct
        return rotor_torque(w[0], w[1], w[2], w[3], self._lkf, self._k_t, f[0], f[1], f[2], f[3],
                            d[0], d[1], d[2], d[3])

    def thrusts_N(self) -> Rotor4:
        """Each rotor's thrust, N (along -z body)."""
        w1, w2, w3, w4 = self._w
        k = self._k_f
        f = self._cf
        return (k * f[0] * w1 * w1, k * f[1] * w2 * w2, k * f[2] * w3 * w3, k * f[3] * w4 * w4)

    def thrust_N(self) -> float:
        """Total thrust of the rotors at their current speeds, N (along -z body)."""
        w1, w2, w3, w4 = self._w
        if self._plain:
            return self._k_f * (w1 * w1 + w2 * w2 + w3 * w3 + w4 * w4)
        f = self._cf
        return self._k_f * (f[0] * w1 * w1 + f[1] * w2 * w2 + f[2] * w3 * w3 + f[3] * w4 * w4)
