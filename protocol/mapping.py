"""Euler angles <-> quaternions and thrust normalisation. Pure functions, SI units.

Euler angles are ZYX (roll phi, pitch theta, yaw psi) in radians; quaternions are
Hamilton (w, x, y, z), body to world (NED), as MAVLink's ATTITUDE_TARGET uses.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from protocol.params import default


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def wrap_pi_array(angle_rad: np.ndarray) -> np.ndarray:
    """Elementwise wrap to (-pi, pi]."""
    a = np.mod(angle_rad + np.pi, 2.0 * np.pi)
    a = np.where(a <= 0.0, a + 2.0 * np.pi, a)
    return np.asarray(a - np.pi, dtype=float)


def euler_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles to a unit quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Unit quaternion (w, x, y, z) to ZYX Euler angles (roll, pitch, yaw) in radians."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, s)))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


class QuaternionError(ValueError):
    """A quaternion that cannot be an attitude (non-finite, zero or far from unit length)."""


#: A setpoint quaternion whose norm is further than this from 1 is refused, not normalised.
QUAT_NORM_TOLERANCE = 1e-3


def checked_quat_to_euler(q: tuple[float, float, float, float] | list[float]) -> tuple[float, float, float]:
    """Euler angles of a received quaternion; QuaternionError if it is not a unit quaternion."""
    if len(q) != 4:
        raise QuaternionError(f"quaternion needs 4 components, got {len(q)}")
    w, x, y, z = q
    isfinite = math.isfinite
    if not (isfinite(w) and isfinite(x) and isfinite(y) and isfinite(z)):
        raise QuaternionError(f"quaternion has a non-finite component: {tuple(q)}")
    # the order of sum(c * c for c in q), left to right (0 + w * w is w * w: a square is never -0.0)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(n - 1.0) > QUAT_NORM_TOLERANCE:
        raise QuaternionError(f"quaternion norm {n:.6g} is not 1 (tolerance {QUAT_NORM_TOLERANCE})")
    return quat_to_euler(w / n, x / n, y / n, z / n)


def setpoint_roundtrip(eta_ref_rad: np.ndarray) -> np.ndarray:
    """The reference as the vehicle holds it after the link: Euler -> float32 quaternion -> Euler.

    For reading a recording: the raw setpoint the vehicle held, rebuilt from the scenario.
    (The offline runner does not need it: it sends its setpoints through the link.)
    """
    q = np.asarray(euler_to_quat(float(eta_ref_rad[0]), float(eta_ref_rad[1]), float(eta_ref_rad[2])), dtype=np.float32)
    return np.array(checked_quat_to_euler([float(c) for c in q]))


def max_total_thrust_n(k_f: float, omega_max_rad_s: float, rotors: int = 4) -> float:
    """Largest total thrust of the rotors at full speed, N."""
    return rotors * k_f * omega_max_rad_s**2


def thrust_to_normalised(total_thrust_n: float, max_thrust_n: float) -> float:
    """Total thrust in N to MAVLink's normalised thrust in [0, 1]."""
    return min(1.0, max(0.0, total_thrust_n / max_thrust_n))


def normalised_to_thrust(thrust_norm: float, max_thrust_n: float) -> float:
    """MAVLink's normalised thrust in [0, 1] to total thrust in N."""
    return thrust_norm * max_thrust_n


def nominal_thrust_norm(values: Mapping[str, float] | None = None) -> float:
    """Total thrust / maximum total thrust: SIM_MASS * SIM_THRUST_ACC / (4 SIM_KF SIM_OMEGA_MAX^2).

    `values` are parameter values (the vehicle's); missing or non-finite names take the
    table's defaults. 0.291 for the paper's 11 m/s^2. The thrust a scenario flight streams.
    """
    v = values or {}

    def get(name: str) -> float:
        x = v.get(name)
        return default(name) if x is None or not math.isfinite(x) else float(x)

    total_n = get("SIM_MASS") * get("SIM_THRUST_ACC")
    return thrust_to_normalised(total_n, max_total_thrust_n(get("SIM_KF"), get("SIM_OMEGA_MAX")))
