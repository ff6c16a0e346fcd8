"""Hung loads, the rotor-jet gust and the disturbance set."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.mapping import euler_to_quat
from sitl.plant.config import AirframeConfig
from sitl.plant.disturbances import DisturbanceError, DisturbanceSet, Gust, HangingLoad
from sitl.plant.rig import lever_torque_Nm

LEVEL = (1.0, 0.0, 0.0, 0.0)
CFG = AirframeConfig()
ROLL30 = euler_to_quat(math.radians(30.0), 0.0, 0.0)


def test_loads_at_level() -> None:
    # 0.1 kg at y = +0.1 m: r x F = (0, 0.1, 0) x (0, 0, 0.1 * 10) = (0.1 * 1, 0, 0) = +0.1 N m roll
    roll = HangingLoad(0.1, 0.0, 0.1, start_s=10.0, duration_s=10.0)
    assert roll.torque_Nm(10.0, LEVEL) == pytest.approx((0.1, 0.0, 0.0), abs=1e-15)
    # 0.2 kg at x = +0.1 m: (0.1, 0, 0) x (0, 0, 2) = (0, -0.1 * 2, 0) = -0.2 N m pitch
    pitch = HangingLoad(0.2, 0.1, 0.0, start_s=15.0, duration_s=10.0)
    assert pitch.torque_Nm(15.0, LEVEL) == pytest.approx((0.0, -0.2, 0.0), abs=1e-15)


def test_loads_turn_with_the_attitude() -> None:
    # At 30 deg roll, F_body = 1 N (0, sin 30, cos 30) = (0, 0.5, 0.866):
    # (0, 0.1, 0) x (0, 0.5, 0.866) = (0.1 * 0.866, 0, 0): the roll torque shrinks by cos 30.
    roll = HangingLoad(0.1, 0.0, 0.1, 0.0)
    assert roll.torque_Nm(1.0, ROLL30) == pytest.approx((0.1 * math.cos(math.radians(30)), 0.0, 0.0), abs=1e-15)
    assert roll.torque_Nm(1.0, ROLL30)[0] == pytest.approx(0.0866025, abs=1e-7)
    # 0.2 kg at x: F_body = 2 N (0, 0.5, 0.866); (0.1, 0, 0) x (0, 1, 1.732) = (0, -0.1732, 0.1)
    pitch = HangingLoad(0.2, 0.1, 0.0, 0.0)
    assert pitch.torque_Nm(1.0, ROLL30) == pytest.approx((0.0, -0.1732051, 0.1), abs=1e-7)


def test_load_body_torque_and_gravity_option() -> None:
    load = HangingLoad(0.0, 0.0, 0.0, 0.0, 0.0, (0.01, -0.02, 0.03))
    assert load.torque_Nm(5.0, ROLL30) == (0.01, -0.02, 0.03)
    # 0.1 kg at y = 0.1 m with g = 9.81: 0.0981 N m
    assert HangingLoad(0.1, 0.0, 0.1, 0.0, g_m_s2=9.81).torque_Nm(0.0, LEVEL)[0] == pytest.approx(0.0981)
    assert HangingLoad(0.1, 0.0, 0.1, 0.0, 0.0, (0.0, 0.0, 0.0), 9.81).torque_Nm(0.0, LEVEL)[0] == pytest.approx(0.0981)
    # The table's default load gravity is 10 m/s^2.
    assert HangingLoad(0.1, 0.0, 0.1, 0.0).torque_Nm(0.0, LEVEL)[0] == pytest.approx(0.1)


def test_load_window_and_expiry() -> None:
    load = HangingLoad(0.1, 0.0, 0.1, start_s=10.0, duration_s=10.0)
    assert not load.active(9.999) and load.torque_Nm(9.999, LEVEL) == (0.0, 0.0, 0.0)
    assert load.active(10.0) and load.active(19.999)
    assert not load.active(20.0) and load.expired(20.0) and not load.expired(19.999)
    forever = HangingLoad(0.1, 0.0, 0.1, start_s=1.0)  # duration 0: until cleared
    assert forever.active(1e6) and not forever.expired(1e6)
    with pytest.raises(DisturbanceError):
        HangingLoad(0.1, 0.0, 0.1, 0.0, -1.0)


def test_set_sums_and_drops_expired() -> None:
    ds = DisturbanceSet(CFG)
    ds.add_load(0.1, 0.0, 0.1, 10.0, 10.0)  # scenario 2: roll load 10-20 s
    ds.add_load(0.2, 0.1, 0.0, 15.0, 10.0)  # pitch load 15-25 s
    assert ds.torque_Nm(5.0, LEVEL) == (0.0, 0.0, 0.0)
    assert ds.torque_Nm(12.0, LEVEL) == pytest.approx((0.1, 0.0, 0.0))
    assert ds.torque_Nm(17.0, LEVEL) == pytest.approx((0.1, -0.2, 0.0))
    assert len(ds) == 2
    assert ds.torque_Nm(20.0, LEVEL) == pytest.approx((0.0, -0.2, 0.0))
    assert len(ds) == 1
    assert ds.torque_Nm(25.0, LEVEL) == (0.0, 0.0, 0.0)
    assert len(ds) == 0
    ds.add_load(0.1, 0.0, 0.1, 0.0)
    ds.clear()
    assert len(ds) == 0 and ds.torque_Nm(30.0, LEVEL) == (0.0, 0.0, 0.0)


def quiet_gust(start_s: float = 10.0) -> Gust:
    return Gust(0.60, 0.40, 2.0, start_s, None, turbulence=0.0, arm_m=CFG.arm_length_m, k_f=CFG.k_f, k_t=CFG.k_t)


def test_gust_force_profile_without_turbulence() -> None:
    g = quiet_gust()
    assert g.forces_N(9.999) == (0.0, 0.0)
    # Mid-opening, 10.02 s: v = 13 m/s, (13/26)^2 = 0.25: F1 = 0.15 N, F2 = 0.10 N
    assert g.jet_speed_m_s(10.02) == pytest.approx(13.0)
    assert g.forces_N(10.02) == pytest.approx((0.15, 0.10))
    # Peak at 10.04 s: v = 26 m/s: F1 = 0.60 N, F2 = 0.40 N
    assert g.jet_speed_m_s(10.04) == pytest.approx(26.0)
    assert g.forces_N(10.04) == pytest.approx((0.60, 0.40))
    # One decay later, 12.04 s: v = 7 + 19 / e = 13.98971 m/s, (13.98971 / 26)^2 = 0.289515:
    # F1 = 0.173709 N, F2 = 0.115806 N
    assert g.jet_speed_m_s(12.04) == pytest.approx(13.98971, abs=1e-5)
    assert g.forces_N(12.04) == pytest.approx((0.173709, 0.115806), abs=1e-6)
    # Late, 70 s: v = 7 m/s: F1 = 0.6 (7/26)^2 = 0.0434911 N, F2 = 0.0289941 N
    assert g.jet_speed_m_s(70.0) == pytest.approx(7.0, abs=1e-9)
    assert g.forces_N(70.0) == pytest.approx((0.0434911, 0.0289941), abs=1e-7)


def test_gust_torque_at_peak() -> None:
    g = quiet_gust()
    # Upward 0.6 N at (0.18, 0, 0): r x (0, 0, -0.6) = (0, 0.18 * 0.6, 0) = +0.108 N m pitch (nose up)
    # Upward 0.4 N at (0, 0.18, 0): (0.18 * -0.4, 0, 0) = -0.072 N m roll (right side up)
    # Yaw: k_T / k_F (F1 - F2) = 3.5e-8 / 2.12e-6 * 0.2 = 0.0165094 * 0.2 = 3.30189e-3 N m
    assert g.torque_Nm(10.04, LEVEL) == pytest.approx((-0.072, 0.108, 3.30189e-3), abs=1e-8)
    # At 30 deg roll the upward force in the body is -F (0, 0.5, 0.866): rotor 1's lever
    # (0.18, 0, 0) x (0, -0.3, -0.5196) = (0, 0.093531, -0.054) N m
    # rotor 2's (0, 0.18, 0) x (0, -0.2, -0.3464) = (-0.062354, 0, 0) N m
    assert g.torque_Nm(10.04, ROLL30) == pytest.approx((-0.0623538, 0.0935307, -0.054 + 3.30189e-3), abs=1e-6)


def test_scenario_3_gust_via_set_uses_airframe_constants() -> None:
    ds = DisturbanceSet(CFG, np.random.default_rng(3))
    g = ds.add_gust(0.60, 0.40, 2.0, 10.0, turbulence=0.0)
    assert g.torque_Nm(10.04, LEVEL) == pytest.approx((-0.072, 0.108, 3.30189e-3), abs=1e-8)
    assert ds.torque_Nm(10.04, LEVEL) == pytest.approx((-0.072, 0.108, 3.30189e-3), abs=1e-8)
    assert ds.torque_Nm(1000.0, LEVEL)[1] == pytest.approx(0.18 * 0.0434911, abs=1e-8)  # never expires


def test_gust_turbulence_bounded_and_seeded() -> None:
    ref = quiet_gust()
    g = Gust(0.60, 0.40, 2.0, 10.0, np.random.default_rng(7))
    same = Gust(0.60, 0.40, 2.0, 10.0, np.random.default_rng(7))
    ratios = []
    noise = []
    for k in range(1, 20_000):
        t = 10.0 + k * 0.001
        f1, f2 = g.forces_N(t)
        r1, r2 = ref.forces_N(t)
        assert same.forces_N(t) == (f1, f2)
        ratios.append(f1 / r1)
        assert f2 / r2 == pytest.approx(f1 / r1)  # one jet, one noise
        noise.append(g.turbulence_noise(t))
    ratios_a = np.array(ratios)
    # (1 + 0.3 n), n in [-1, 1]: between 0.7 and 1.3
    assert ratios_a.min() >= 0.7 - 1e-12 and ratios_a.max() <= 1.3 + 1e-12
    assert ratios_a.std() > 0.1  # it does fluctuate (unit noise, clipped: std ~0.8 * 0.3)
    n = np.array(noise)
    # 5 Hz first-order filter on a 1 ms grid: lag-1 correlation exp(-2 pi 5 0.001) = 0.969
    corr = np.corrcoef(n[:-1], n[1:])[0, 1]
    assert 0.95 < corr < 0.99
    other = Gust(0.60, 0.40, 2.0, 10.0, np.random.default_rng(8))
    assert other.forces_N(10.5) != g.forces_N(10.5)


def test_gust_noise_depends_on_time_not_on_calls() -> None:
    a = Gust(0.6, 0.4, 2.0, 0.0, np.random.default_rng(11))
    b = Gust(0.6, 0.4, 2.0, 0.0, np.random.default_rng(11))
    for k in range(3000):  # queried 4 times a tick vs once every 7 ticks
        for _ in range(4):
            a.turbulence_noise(k * 0.001)
    assert a.turbulence_noise(2.999) == b.turbulence_noise(2.999)


def test_gust_validation() -> None:
    with pytest.raises(DisturbanceError):
        Gust(0.6, 0.4, 0.0, 0.0, None, turbulence=0.0)
    with pytest.raises(DisturbanceError):
        Gust(0.6, 0.4, 2.0, 0.0, None)
    with pytest.raises(DisturbanceError):
        DisturbanceSet(CFG).add_gust(0.6, 0.4, 2.0, 0.0)


@pytest.mark.parametrize(
    "model",
    [
        HangingLoad(0.1, 0.05, -0.1, 1.0, 2.0, (0.01, 0.0, -0.01)),
        Gust(0.6, 0.4, 2.0, 1.0, None, turbulence=0.0, duration_s=2.0),
        Gust(0.6, 0.4, 2.0, 1.0, np.random.default_rng(5), duration_s=2.0),
    ],
)
def test_disturbance_contract(model) -> None:
    """Every model: zero outside its window, expired after, torque = moment x g_body + torque."""
    q = euler_to_quat(0.3, -0.4, 2.0)
    assert not model.active(0.5) and model.torque_Nm(0.5, q) == (0.0, 0.0, 0.0)
    assert model.active(1.5) and not model.expired(1.5)
    moment, torque = model.affine_Nm(1.5)
    lever = lever_torque_Nm(moment, q)
    expected = tuple(a + b for a, b in zip(lever, torque))
    assert model.torque_Nm(1.5, q) == pytest.approx(expected, abs=1e-15)
    assert any(abs(v) > 0 for v in expected)
    assert model.expired(3.0) and not model.active(3.0)
    assert model.torque_Nm(3.0, q) == (0.0, 0.0, 0.0)
    assert model.end_s == 3.0
