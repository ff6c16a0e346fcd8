"""The gyro's own imperfections: vibration at the rotor frequency, quantisation and a
low-pass filter (docs/plant.md, "A rig's imperfections"). Pure arithmetic on plain floats,
SI units, one sample per 1 ms tick; no clock, no generator (the vibration is deterministic,
its phases fixed).
"""

from __future__ import annotations

import math

from sitl.numerics.rig_fns import lowpass2, quantise, rotor_angle, vibration_axis
from sitl.numerics.vectors import Vec3
from sitl.plant.config import Rotor4

__all__ = ["GyroLowPass", "RotorVibration", "quantise3", "vibration_phases"]

_TWO_PI = 2.0 * math.pi


def quantise3(x: Vec3, step: float) -> Vec3:
    """Each component rounded to the nearest multiple of step (an ADC's least significant bit)."""
    return (quantise(x[0], step), quantise(x[1], step), quantise(x[2], step))


def butterworth2_coefficients(cutoff_hz: float, sample_hz: float) -> tuple[float, float, float, float, float]:
    """(b0, b1, b2, a1, a2) of the 2nd-order Butterworth low-pass, bilinear with prewarping.

    With Omega = tan(pi fc / fs) and c = 1 + sqrt(2) Omega + Omega^2: b0 = b2 = Omega^2 / c,
    b1 = 2 b0, a1 = 2 (Omega^2 - 1) / c, a2 = (1 - sqrt(2) Omega + Omega^2) / c; its gain is
    exactly 1/sqrt(2) (-3 dB) at fc and 1 at DC (PX4's LowPassFilter2p is the same filter).
    """
    if not 0.0 < cutoff_hz < 0.5 * sample_hz:
        raise ValueError(f"a cutoff of {cutoff_hz} Hz is not between 0 and half the {sample_hz} Hz sample rate")
    om = math.tan(math.pi * cutoff_hz / sample_hz)
    om2 = om * om
    r2 = math.sqrt(2.0)
    c = 1.0 + r2 * om + om2
    b0 = om2 / c
    return b0, 2.0 * b0, b0, 2.0 * (om2 - 1.0) / c, (1.0 - r2 * om + om2) / c


class GyroLowPass:
    """A 2nd-order Butterworth low-pass per body axis, started at its first input's steady state.

    y[k] = b0 x[k] + b1 x[k-1] + b2 x[k-2] - a1 y[k-1] - a2 y[k-2] (see butterworth2_coefficients).
    """

    __slots__ = ("cutoff_hz", "_b0", "_b1", "_b2", "_a1", "_a2", "_x1", "_x2", "_y1", "_y2", "_started")

    def __init__(self, cutoff_hz: float, sample_hz: float) -> None:
        self.cutoff_hz = cutoff_hz
        self._b0, self._b1, self._b2, self._a1, self._a2 = butterworth2_coefficients(cutoff_hz, sample_hz)
        self._x1 = self._x2 = self._y1 = self._y2 = (0.0, 0.0, 0.0)
        self._started = False

    def reset(self) -> None:
        """Forget the past: the next input restarts the filter at its steady state."""
        self._started = False

    def apply(self, x: Vec3) -> Vec3:
        """This sample's filtered value."""
        if not self._started:
            self._x1 = self._x2 = self._y1 = self._y2 = x
            self._started = True
        b0, b1, b2, a1, a2 = self._b0, self._b1, self._b2, self._a1, self._a2
        x1, x2, y1, y2 = self._x1, self._x2, self._y1, self._y2
        y = (
            lowpass2(x[0], x1[0], x2[0], y1[0], y2[0], b0, b1, b2, a1, a2),
            lowpass2(x[1], x1[1], x2[1], y1[1], y2[1], b0, b1, b2, a1, a2),
            lowpass2(x[2], x1[2], x2[2], y1[2], y2[2], b0, b1, b2, a1, a2),
        )
        self._x2, self._x1 = x1, x
        self._y2, self._y1 = y1, y
        return y

    def state(self) -> tuple[bool, Vec3, Vec3, Vec3, Vec3]:
        """(started, x[k-1], x[k-2], y[k-1], y[k-2]): what the compiled tick takes over."""
        return self._started, self._x1, self._x2, self._y1, self._y2

    def set_state(self, started: bool, x1: Vec3, x2: Vec3, y1: Vec3, y2: Vec3) -> None:
        """Continue from a state given by state() (the compiled tick's hand-over)."""
        self._started = bool(started)
        self._x1, self._x2, self._y1, self._y2 = x1, x2, y1, y2


#: the golden ratio's fractional part: the fixed phases' spacing (irregular, so no two coincide)
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def vibration_phases() -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """The fixed phase offset of rotor i (0..3) on body axis a (0..2), rad:
    psi_ia = 2 pi frac(g (3 i + a + 1)), g = (sqrt(5) - 1) / 2. Four rotors at one speed then
    add to a sine of amplitude |sum_i exp(j psi_ia)| A = 2.18 A on every axis (not to zero)."""
    return tuple(  # type: ignore[return-value]
        tuple(_TWO_PI * math.fmod(_GOLDEN * (3 * i + a + 1), 1.0) for a in range(3)) for i in range(4)
    )


class RotorVibration:
    """Each rotor's once-per-revolution vibration on the gyro (an imbalanced propeller).

    Rotor i's angle phi_i advances by w_i dt each tick (w_i its speed, rad/s: the vibration
    is at w_i / (2 pi) Hz, about 163 Hz in hover); the gyro reads, per body axis a,
    v_a = A sum_i sin(phi_i + psi_ia) rad/s, with A the amplitude (SIM_VIB_GYRO) and
    psi_ia the fixed phases of vibration_phases().
    """

    __slots__ = ("amplitude_rad_s", "_phi", "_psi")

    def __init__(self, amplitude_rad_s: float) -> None:
        self.amplitude_rad_s = amplitude_rad_s
        self._phi = [0.0, 0.0, 0.0, 0.0]
        self._psi = vibration_phases()

    @property
    def angles_rad(self) -> Rotor4:
        """The rotors' angles now (rad, in [0, 2 pi))."""
        p = self._phi
        return (p[0], p[1], p[2], p[3])

    def set_angles(self, angles_rad: Rotor4) -> None:
        """Set the rotors' angles (rad; the compiled tick's hand-over)."""
        self._phi = [float(a) for a in angles_rad]

    def advance(self, omega_rotor_rad_s: Rotor4, dt_s: float) -> None:
        """Turn each rotor by its speed times dt_s (angles kept in [0, 2 pi))."""
        phi = self._phi
        for i in range(4):
            phi[i] = rotor_angle(phi[i], omega_rotor_rad_s[i], dt_s)

    def gyro_rad_s(self) -> Vec3:
        """The vibration the gyro reads now, rad/s per body axis."""
        a = self.amplitude_rad_s
        p1, p2, p3, p4 = self._phi
        s1, s2, s3, s4 = self._psi
        return (vibration_axis(p1, p2, p3, p4, s1[0], s2[0], s3[0], s4[0], a),
                vibration_axis(p1, p2, p3, p4, s1[1], s2[1], s3[1], s4[1], a),
                vibration_axis(p1, p2, p3, p4, s1[2], s2[2], s3[2], s4[2], a))
