"""Mixer (exact inverse of the '+' rotor model) and the first-order rotor lag."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.plant.config import AirframeConfig
from sitl.plant.motors import Mixer, Motors, rotor_torque_Nm

CFG = AirframeConfig()


def forward(omega: tuple[float, float, float, float]) -> tuple[tuple[float, float, float], float]:
    """The rotor equations written out independently of the module."""
    t1, t2, t3, t4 = (CFG.k_f * w * w for w in omega)
    arm_m = CFG.arm_length_m
    tau = (arm_m * (t4 - t2), arm_m * (t1 - t3),
           CFG.k_t * (omega[0] ** 2 + omega[2] ** 2 - omega[1] ** 2 - omega[3] ** 2))
    return tau, t1 + t2 + t3 + t4


def test_hover_speed() -> None:
    # T = 0.81 kg * 11 m/s^2 = 8.91 N; per rotor 2.2275 N; w^2 = 2.2275 / 2.12e-6 = 1,050,707.5
    # w = sqrt(1,050,707.5) = 1025.04 rad/s
    omega, sat = Mixer(CFG).mix((0.0, 0.0, 0.0), 0.81 * 11.0)
    assert omega == pytest.approx((1025.04,) * 4, abs=0.01)
    assert sat == (False, False, False)


def test_mixer_by_hand() -> None:
    # tau = (0.1, -0.05, 0.01) N m, T = 8.91 N:
    # S/4 = 8.91 / 2.12e-6 / 4 = 1,050,707.55; X/2 = 0.1 / (0.18 * 2.12e-6) / 2 = 131,027.25
    # Y/2 = -0.05 / 3.816e-7 / 2 = -65,513.63; Z/4 = 0.01 / 3.5e-8 / 4 = 71,428.57
    # w1^2 = S/4 + Z/4 + Y/2 = 1,056,622.49; w2^2 = S/4 - Z/4 - X/2 = 848,251.73
    # w3^2 = S/4 + Z/4 - Y/2 = 1,187,649.75; w4^2 = S/4 - Z/4 + X/2 = 1,110,306.23
    omega, sat = Mixer(CFG).mix((0.1, -0.05, 0.01), 8.91)
    s = [w * w for w in omega]
    assert s == pytest.approx([1056622.49, 848251.73, 1187649.75, 1110306.23], abs=0.05)
    assert sat == (False, False, False)
    tau, thrust = forward(omega)
    assert tau == pytest.approx((0.1, -0.05, 0.01), rel=1e-12)
    assert thrust == pytest.approx(8.91, rel=1e-12)
    assert rotor_torque_Nm(omega, CFG.arm_length_m, CFG.k_f, CFG.k_t) == pytest.approx(tau, rel=1e-12)


@settings(max_examples=300, deadline=None)
@given(
    tx=st.floats(-0.2, 0.2),
    ty=st.floats(-0.2, 0.2),
    tz=st.floats(-0.02, 0.02),
    thrust=st.floats(6.0, 12.0),
)
def test_mixer_is_the_inverse_within_limits(tx: float, ty: float, tz: float, thrust: float) -> None:
    # Worst case: S/4 >= 6/2.12e-6/4 = 707,547; |X/2|,|Y/2| <= 0.2/3.816e-7/2 = 262,055;
    # |Z/4| <= 0.02/3.5e-8/4 = 142,857; so w^2 in [302,635, 1,819,949], inside
    # [150^2, 1900^2] = [22,500, 3,610,000]: never clipped.
    omega, sat = Mixer(CFG).mix((tx, ty, tz), thrust)
    assert sat == (False, False, False)
    tau, total = forward(omega)
    assert tau == pytest.approx((tx, ty, tz), abs=1e-12)
    assert total == pytest.approx(thrust, rel=1e-12)


@settings(max_examples=300, deadline=None)
@given(
    tx=st.floats(-5.0, 5.0),
    ty=st.floats(-5.0, 5.0),
    tz=st.floats(-0.5, 0.5),
    thrust=st.floats(0.0, 40.0),
)
def test_mixer_output_always_within_limits(tx: float, ty: float, tz: float, thrust: float) -> None:
    omega, sat = Mixer(CFG).mix((tx, ty, tz), thrust)
    for w in omega:
        assert 150.0 - 1e-9 <= w <= 1900.0 + 1e-9
    assert sat[2] == (sat[0] or sat[1])


def test_clipping_flags() -> None:
    mixer = Mixer(CFG)
    # Roll 2 N m: X/2 = 2 / 3.816e-7 / 2 = 2,620,545: w4^2 = 1,050,708 + 2,620,545 = 3,671,253
    # > 3,610,000 and w2^2 = -1,569,838 < 22,500: rotors 2 and 4 clipped.
    assert mixer.mix((2.0, 0.0, 0.0), 8.91)[1] == (True, False, True)
    # Pitch 2 N m clips rotors 1 and 3.
    assert mixer.mix((0.0, 2.0, 0.0), 8.91)[1] == (False, True, True)
    # Yaw 0.2 N m: Z/4 = 0.2 / 3.5e-8 / 4 = 1,428,571: w2^2 = w4^2 = -377,864 clipped (roll
    # rotors), w1^2 = w3^2 = 2,479,279 not: roll and yaw flagged.
    assert mixer.mix((0.0, 0.0, 0.2), 8.91)[1] == (True, False, True)
    # Yaw 0.01 N m is within limits.
    assert mixer.mix((0.0, 0.0, 0.01), 8.91)[1] == (False, False, False)
    # Zero thrust: every w^2 = 0 < 22,500, all at idle.
    omega, sat = mixer.mix((0.0, 0.0, 0.0), 0.0)
    assert omega == (150.0,) * 4 and sat == (True, True, True)
    # Full thrust beyond 30.6128 N: all at 1900.
    omega, sat = mixer.mix((0.0, 0.0, 0.0), 40.0)
    assert omega == pytest.approx((1900.0,) * 4) and sat == (True, True, True)


def test_motor_lag_63_percent_after_tau() -> None:
    m = Motors(CFG)
    assert m.omega_rad_s == (150.0,) * 4
    # 30 steps of 1 ms: remaining error (1 - a)^30 = exp(-30 * 0.001 / 0.030) = exp(-1) = 0.3679
    # w = 150 + 1000 * (1 - 0.3679) = 782.12 rad/s
    for _ in range(30):
        m.step((1150.0, 1150.0, 1150.0, 1150.0), 0.001)
    assert m.omega_rad_s == pytest.approx((150.0 + 1000.0 * (1.0 - math.exp(-1.0)),) * 4, rel=1e-12)
    assert m.omega_rad_s[0] == pytest.approx(782.12, abs=0.01)
    # One 30 ms step gives the same (exact discretisation).
    m2 = Motors(CFG)
    m2.step((1150.0,) * 4, 0.030)
    assert m2.omega_rad_s == pytest.approx(m.omega_rad_s, rel=1e-12)


def test_motor_commands_clipped_and_outputs() -> None:
    m = Motors(CFG)
    for _ in range(2000):  # 2 s = 67 time constants
        m.step((5000.0, 0.0, 1025.0, 1025.0), 0.001)
    w = m.omega_rad_s
    assert w == pytest.approx((1900.0, 150.0, 1025.0, 1025.0), rel=1e-9)
    # thrust = 2.12e-6 (1900^2 + 150^2 + 2 * 1025^2) = 2.12e-6 * 5,733,750 = 12.15555 N
    assert m.thrust_N() == pytest.approx(12.15555, rel=1e-6)
    # tau_x = 0.18 * 2.12e-6 (1025^2 - 150^2) = 3.816e-7 * 1,028,125 = 0.3923325
    # tau_y = 3.816e-7 (1900^2 - 1025^2) = 3.816e-7 * 2,559,375 = 0.976657
    # tau_z = 3.5e-8 (1900^2 + 1025^2 - 150^2 - 1025^2) = 3.5e-8 * 3,587,500 = 0.1255625
    assert m.torque_Nm() == pytest.approx((0.3923325, 0.976657, 0.1255625), rel=1e-6)


def test_zero_lag_follows_immediately() -> None:
    import dataclasses

    m = Motors(dataclasses.replace(CFG, motor_tau_s=0.0))
    m.step((1000.0, 1100.0, 1200.0, 1300.0), 0.001)
    assert m.omega_rad_s == (1000.0, 1100.0, 1200.0, 1300.0)
