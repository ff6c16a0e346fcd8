"""The rig's gravity torque on the centre-of-mass offset and its joint friction."""

from __future__ import annotations

import math

import pytest

from protocol.mapping import euler_to_quat
from sitl.plant.config import AirframeConfig
from sitl.plant.rig import Rig, friction_torque_Nm, gravity_dir_body, gravity_torque_Nm

CFG = AirframeConfig()
LEVEL = (1.0, 0.0, 0.0, 0.0)
MG = 0.81 * 9.81  # 7.9461 N


def test_gravity_direction_in_body() -> None:
    assert gravity_dir_body(LEVEL) == (0.0, 0.0, 1.0)
    # Rolled right by 30 deg, world down appears at (0, sin 30, cos 30) in the body.
    g = gravity_dir_body(euler_to_quat(math.radians(30), 0.0, 0.0))
    assert g == pytest.approx((0.0, 0.5, math.sqrt(3) / 2), abs=1e-15)
    # Nose up 30 deg: (-sin 30, 0, cos 30).
    g = gravity_dir_body(euler_to_quat(0.0, math.radians(30), 0.0))
    assert g == pytest.approx((-0.5, 0.0, math.sqrt(3) / 2), abs=1e-15)


def test_com_gravity_torque_at_level() -> None:
    # r = (0.002, -0.003, 0.004) m, F_body = (0, 0, 7.9461) N:
    # r x F = (ry Fz - rz Fy, rz Fx - rx Fz, rx Fy - ry Fx) = (-0.003 * 7.9461, -0.002 * 7.9461, 0)
    #       = (-0.0238383, -0.0158922, 0) N m
    tau = gravity_torque_Nm(LEVEL, CFG.com_offset_m, CFG.mass_kg, CFG.gravity)
    assert tau == pytest.approx((-0.0238383, -0.0158922, 0.0), abs=1e-12)


def test_com_gravity_torque_at_90_deg_roll() -> None:
    # Rolled 90 deg right: F_body = (0, 7.9461, 0) N.
    # r x F = (ry * 0 - rz * 7.9461, rz * 0 - rx * 0, rx * 7.9461 - ry * 0)
    #       = (-0.004 * 7.9461, 0, 0.002 * 7.9461) = (-0.0317844, 0, 0.0158922) N m
    q = euler_to_quat(math.pi / 2, 0.0, 0.0)
    tau = gravity_torque_Nm(q, CFG.com_offset_m, CFG.mass_kg, CFG.gravity)
    assert tau == pytest.approx((-0.0317844, 0.0, 0.0158922), abs=1e-12)


def test_gravity_torque_independent_of_yaw() -> None:
    a = gravity_torque_Nm(euler_to_quat(0.2, -0.1, 0.0), CFG.com_offset_m, CFG.mass_kg, CFG.gravity)
    b = gravity_torque_Nm(euler_to_quat(0.2, -0.1, 2.5), CFG.com_offset_m, CFG.mass_kg, CFG.gravity)
    assert a == pytest.approx(b, abs=1e-15)


def test_friction_sign_and_magnitude() -> None:
    s = CFG.coulomb_smoothing_rad_s
    omega = (0.1, -0.2, 0.05)
    tau = friction_torque_Nm(omega, CFG.viscous_Nms, CFG.coulomb_Nm, s)
    # Opposes the motion on every axis.
    assert all(t * w < 0 for t, w in zip(tau, omega))
    # x: -2e-3 * 0.1 - 4e-3 tanh(0.1 / s) = -2e-4 - 4e-3 * ~1 = -4.2e-3 N m
    # y: +2e-3 * 0.2 + 4e-3 = +4.4e-3 N m
    # z: -1e-3 * 0.05 - 2e-3 tanh(0.05 / s) = -5e-5 - 2e-3 * ~1 = -2.05e-3 N m (s = 0.01: -2.04982e-3)
    assert tau[0] == pytest.approx(-2e-4 - 4e-3 * math.tanh(0.1 / s), rel=1e-12)
    assert tau[0] == pytest.approx(-4.2e-3, rel=1e-3)
    assert tau[1] == pytest.approx(4.4e-3, rel=1e-3)
    assert tau[2] == pytest.approx(-2.05e-3, rel=1e-3)
    # At rest: zero. Well inside the smoothing speed: mostly the tanh's slope c / s.
    assert friction_torque_Nm((0.0, 0.0, 0.0), CFG.viscous_Nms, CFG.coulomb_Nm, s) == (0.0, 0.0, 0.0)
    w = 0.05 * s
    small = friction_torque_Nm((w, 0.0, 0.0), CFG.viscous_Nms, CFG.coulomb_Nm, s)[0]
    # tanh(0.05) = 0.0499584: -2e-3 w - 4e-3 * 0.0499584
    assert small == pytest.approx(-2e-3 * w - 4e-3 * 0.0499584, rel=1e-6)


def test_rig_sums_gravity_and_friction() -> None:
    rig = Rig(CFG)
    q = euler_to_quat(0.1, 0.2, 0.3)
    omega = (0.3, -0.1, 0.02)
    g = gravity_torque_Nm(q, CFG.com_offset_m, CFG.mass_kg, CFG.gravity)
    f = friction_torque_Nm(omega, CFG.viscous_Nms, CFG.coulomb_Nm, CFG.coulomb_smoothing_rad_s)
    assert rig.torque_Nm(q, omega) == pytest.approx(tuple(a + b for a, b in zip(g, f)), abs=1e-15)
    assert rig.gravity_moment_Nm == pytest.approx((MG * 0.002, MG * -0.003, MG * 0.004), rel=1e-12)
