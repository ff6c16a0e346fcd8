"""The hard plant (SIM_* rows of docs/plant.md): latency, gyro bias, swinging loads,
per-motor thrust-coefficient mismatch and efficiency; all against hand-computed values."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from protocol.params import ParamError, ParamStore
from protocol.presets import load_preset_file
from sitl.plant.airframe import Airframe
from sitl.plant.config import AirframeConfig
from sitl.plant.disturbances import HangingLoad, SwingingLoad, body_to_world
from sitl.plant.motors import Mixer, Motors
from sitl.plant.sensors import Sensors
from sitl.vehicle.tick import Vehicle

ROOT = Path(__file__).resolve().parent.parent
CFG = AirframeConfig()
QUIET = dataclasses.replace(CFG, att_noise_rad=0.0, gyro_noise_rad_s=0.0)
#: No rig torques: the rotors at idle give no torque either, so only the loads act.
BARE = dataclasses.replace(CFG, com_offset_m=(0.0, 0.0, 0.0), viscous_Nms=(0.0, 0.0, 0.0),
                           coulomb_Nm=(0.0, 0.0, 0.0))
IDLE = (150.0, 150.0, 150.0, 150.0)
DT = 0.001
G_LOAD = 10.0  # SIM_LOAD_G


# --- configuration -------------------------------------------------------------------------

def test_config_from_params_reads_every_hard_row() -> None:
    c = AirframeConfig.from_params({
        "SIM_ATT_LAT": 3, "SIM_GYRO_LAT": 2, "SIM_GYRO_BIAS_X": 0.01, "SIM_GYRO_BIAS_Y": -0.02,
        "SIM_GYRO_BIAS_Z": 0.03, "SIM_PEND_LEN": 0.3, "SIM_PEND_DAMP": 1.5, "SIM_KF_M1": 1.2,
        "SIM_KF_M4": 0.9, "SIM_EFF_M2": 0.8, "SIM_EFF_M3": 0.7,
    })
    assert (c.att_lat_ticks, c.gyro_lat_ticks) == (3, 2)
    assert isinstance(c.att_lat_ticks, int)
    assert c.gyro_bias_rad_s == (0.01, -0.02, 0.03)
    assert (c.pend_len_m, c.pend_damp_per_s) == (0.3, 1.5)
    assert c.kf_scale == (1.2, 1.0, 1.0, 0.9)
    assert c.efficiency == (1.0, 0.8, 0.7, 1.0)


def test_defaults_are_the_easy_plant() -> None:
    assert (CFG.att_lat_ticks, CFG.gyro_lat_ticks, CFG.gyro_bias_rad_s, CFG.pend_len_m) == (0, 0, (0.0, 0.0, 0.0), 0.0)
    assert CFG.kf_scale == (1.0,) * 4 and CFG.efficiency == (1.0,) * 4


@pytest.mark.parametrize(("name", "value"), [("SIM_ATT_LAT", -1), ("SIM_PEND_LEN", 3.0), ("SIM_KF_M2", 0.1),
                                             ("SIM_EFF_M1", 1.2), ("SIM_GYRO_BIAS_X", math.nan)])
def test_bad_hard_values_refused(name: str, value: float) -> None:
    with pytest.raises(ParamError):
        AirframeConfig.from_params({name: value})


def test_hard_plant_preset_file_loads_and_builds() -> None:
    preset = load_preset_file(ROOT / "presets" / "hard-plant.toml")
    assert preset.header.strip()
    assert all(name.startswith("SIM_") for name in preset.values)
    c = AirframeConfig.from_params(preset.values)
    assert (c.att_lat_ticks, c.gyro_lat_ticks, c.pend_len_m) == (2, 1, 0.3)
    assert c.kf_scale == (1.05, 0.95, 0.95, 1.05) and c.efficiency == (0.95,) * 4


# --- latency and bias ----------------------------------------------------------------------

def test_attitude_and_gyro_latency_in_whole_ticks_and_bias() -> None:
    cfg = dataclasses.replace(QUIET, att_lat_ticks=3, gyro_lat_ticks=2, gyro_bias_rad_s=(0.01, -0.02, 0.5))
    s = Sensors(cfg, np.random.default_rng(1))
    out = [s.measure((0.001 * k, -0.001 * k, 0.0), (float(k), 0.0, 0.0)) for k in range(10)]
    # the lines start full of the first value
    assert [e[0] for e, _ in out[:4]] == [0.0, 0.0, 0.0, 0.0]
    assert [e[0] for e, _ in out[3:]] == [0.001 * (k - 3) for k in range(3, 10)]
    assert [e[1] for e, _ in out[3:]] == [-0.001 * (k - 3) for k in range(3, 10)]
    assert [g for _, g in out[2:]] == [(k - 2 + 0.01, -0.02, 0.5) for k in range(2, 10)]


def test_latency_keeps_the_noise_of_the_current_tick() -> None:
    """A delay line on the true value: the noise draws (and their order) are unchanged."""
    plain = Sensors(CFG, np.random.default_rng(4))
    late = Sensors(dataclasses.replace(CFG, att_lat_ticks=5, gyro_lat_ticks=5), np.random.default_rng(4))
    for _ in range(1500):
        assert plain.measure((0.1, 0.2, 0.3), (1.0, 2.0, 3.0)) == late.measure((0.1, 0.2, 0.3), (1.0, 2.0, 3.0))


def test_vehicle_measures_the_attitude_three_ticks_late() -> None:
    v = Vehicle(ParamStore({"CTRL_TYPE": 2, "SIM_ATT_LAT": 3, "SIM_GYRO_LAT": 1, "SIM_ATT_NOISE": 0.0,
                            "SIM_GYRO_NOISE": 0.0, "SIM_GYRO_BIAS_Z": 0.02}))
    v.set_reference((0.1, -0.1, 0.0))
    v.arm()
    recs = [v.tick() for _ in range(300)]
    for k in range(3, 300):
        assert recs[k].eta == recs[k - 3].truth_eta
        s_true = recs[k - 1].truth_sigma
        assert recs[k].sigma == (s_true[0], s_true[1], s_true[2] + 0.02)


def test_hard_params_take_effect_at_the_next_arm() -> None:
    v = Vehicle(ParamStore())
    v.set_param("SIM_ATT_LAT", 4)
    v.set_param("SIM_PEND_LEN", 0.25)
    v.set_param("SIM_KF_M3", 1.1)
    v.arm()
    assert (v.config.att_lat_ticks, v.config.pend_len_m, v.config.kf_scale[2]) == (4, 0.25, 1.1)
    v.add_load(0.1, 0.0, 0.1, 0.0)
    assert len(v.airframe.disturbances.swinging_loads) == 1


# --- motors --------------------------------------------------------------------------------

def test_thrust_coefficient_mismatch_scales_one_rotors_thrust() -> None:
    m = Motors(dataclasses.replace(CFG, motor_tau_s=0.0, kf_scale=(1.2, 1.0, 1.0, 1.0)))
    m.step((1000.0, 1000.0, 1000.0, 1000.0), DT)
    t = m.thrusts_N()
    assert t[0] == pytest.approx(1.2 * CFG.k_f * 1e6, rel=1e-12)
    assert t[1:] == pytest.approx((CFG.k_f * 1e6,) * 3, rel=1e-12)
    assert m.omega_rad_s == (1000.0,) * 4  # same speed, more thrust
    # pitch = l (T1 - T3) = l kF 0.2 w^2; the drag torque (k_T) is not scaled
    assert m.torque_Nm() == pytest.approx((0.0, CFG.arm_length_m * CFG.k_f * 0.2e6, 0.0), abs=1e-15)
    assert m.thrust_N() == pytest.approx(4.2 * CFG.k_f * 1e6, rel=1e-12)


def test_efficiency_delivers_its_share_of_the_commanded_omega_squared() -> None:
    m = Motors(dataclasses.replace(CFG, efficiency=(0.8, 1.0, 1.0, 0.5)))
    cmd = (1200.0, 1200.0, 1200.0, 1200.0)
    for _ in range(1000):  # 33 time constants of the 30 ms lag
        m.step(cmd, DT)
    w = m.omega_rad_s
    assert w[0] ** 2 == pytest.approx(0.8 * 1200.0**2, rel=1e-9)
    assert w[3] ** 2 == pytest.approx(0.5 * 1200.0**2, rel=1e-9)
    assert w[1] == pytest.approx(1200.0, rel=1e-12)


def test_the_mixer_stays_the_nominal_inverse() -> None:
    hard = dataclasses.replace(CFG, kf_scale=(1.05, 0.95, 0.95, 1.05), efficiency=(0.9,) * 4)
    for torque, thrust in [((0.01, -0.02, 0.003), 8.9), ((0.0, 0.0, 0.0), 5.0)]:
        assert Mixer(hard).mix(torque, thrust) == Mixer(CFG).mix(torque, thrust)


# --- swinging loads ------------------------------------------------------------------------

def swing_trace(config: AirframeConfig, theta0_rad: float, seconds: float) -> tuple[Airframe, np.ndarray]:
    """A 0.1 kg load at the front arm displaced by theta0 about world y; u_x per tick."""
    af = Airframe(config, np.random.default_rng(1))
    af.disturbances.add_load(0.1, 0.1, 0.0, 0.0)
    sw = af.disturbances.swinging_loads[0]
    sw.set_swing((math.sin(theta0_rad), 0.0, math.cos(theta0_rad)))
    xs = np.empty(int(round(seconds / DT)))
    for k in range(len(xs)):
        af.step(IDLE, k * DT, DT)
        xs[k] = sw.u[0]
    return af, xs


def downward_crossings_s(xs: np.ndarray) -> np.ndarray:
    t = np.arange(1, len(xs) + 1) * DT
    i = np.where((xs[:-1] > 0.0) & (xs[1:] <= 0.0))[0]
    return t[i] + xs[i] / (xs[i] - xs[i + 1]) * DT


FIXED = dataclasses.replace(BARE, jxx=1e9, jyy=1e9, jzz=1e9, j_scale=1.0, pend_len_m=0.3, pend_damp_per_s=0.0)


def test_pendulum_small_angle_period_with_the_airframe_held_fixed() -> None:
    af, xs = swing_trace(FIXED, 0.02, 6.0)
    period = np.diff(downward_crossings_s(xs))
    expected = 2.0 * math.pi * math.sqrt(0.3 / G_LOAD)  # 1.0883 s
    assert len(period) >= 4
    assert period == pytest.approx(expected, rel=1e-4)  # finite amplitude: +theta0^2/16 = 2.5e-5
    assert af.euler() == pytest.approx((0.0, 0.0, 0.0), abs=1e-7)  # J = 1e9 kg m^2: held


def test_pendulum_period_scales_with_the_string_length() -> None:
    _, xs = swing_trace(dataclasses.replace(FIXED, pend_len_m=1.2), 0.02, 9.0)
    assert np.diff(downward_crossings_s(xs)) == pytest.approx(2.0 * math.pi * math.sqrt(1.2 / G_LOAD), rel=1e-4)


def test_pendulum_damping_decay_rate() -> None:
    """theta'' = -(g/L) theta - d theta': the swing's envelope decays as exp(-d t / 2)."""
    d = 0.5
    _, xs = swing_trace(dataclasses.replace(FIXED, pend_damp_per_s=d), 0.02, 8.0)
    i = np.where((xs[1:-1] > xs[:-2]) & (xs[1:-1] >= xs[2:]))[0] + 1  # positive peaks
    peaks = xs[i]
    t = (i + 1) * DT
    rate = -np.polyfit(t, np.log(peaks), 1)[0]
    assert len(peaks) >= 6
    assert rate == pytest.approx(d / 2.0, rel=0.01)
    # the damped period 2 pi / sqrt(g/L - d^2/4)
    assert np.mean(np.diff(t)) == pytest.approx(2.0 * math.pi / math.sqrt(G_LOAD / 0.3 - d * d / 4.0), rel=2e-3)


def test_a_swinging_load_adds_its_inertia_along_the_string() -> None:
    """0.1 kg at y = 0.1 m plus a 0.05 N m roll torque, from rest at level: the first
    angular acceleration is (tau + m g y) / (Jx + m y^2) hanging, (tau + m g y) / Jx rigid;
    hanging, the string's tension is m (g - y alpha) (the attachment point drops away)."""
    jx = CFG.true_inertia[0]
    alphas = {}
    dists = {}
    for length in (0.0, 0.3):
        af = Airframe(dataclasses.replace(BARE, pend_len_m=length), np.random.default_rng(1))
        af.disturbances.add_load(0.1, 0.0, 0.1, 0.0, 0.0, (0.05, 0.0, 0.0))
        af.step(IDLE, 0.0, 1e-5)
        alphas[length] = af.omega_body()[0] / 1e-5
        dists[length] = af.dist_torque_Nm()
    alpha = 0.15 / (jx + 0.1 * 0.1**2)  # 28.77 rad/s^2 (rigid: 35.60)
    assert alphas[0.0] == pytest.approx(0.15 / jx, rel=1e-6)
    assert alphas[0.3] == pytest.approx(alpha, rel=1e-6)
    assert dists[0.0] == pytest.approx((0.1 + 0.05, 0.0, 0.0), rel=1e-12)
    assert dists[0.3] == pytest.approx((0.05 + 0.1 * 0.1 * (G_LOAD - 0.1 * alpha), 0.0, 0.0), rel=1e-9)


def energy_and_hz(af: Airframe, loads: list[SwingingLoad]) -> tuple[float, float]:
    """Total energy (J) and world-vertical angular momentum about the pivot (kg m^2/s)."""
    j = af.config.true_inertia
    w = af.omega_body()
    q = af.quaternion
    e = 0.5 * (j[0] * w[0] ** 2 + j[1] * w[1] ** 2 + j[2] * w[2] ** 2)
    h = body_to_world(q, (j[0] * w[0], j[1] * w[1], j[2] * w[2]))
    hz = h[2]
    for ld in loads:
        r = ld.r_body_m
        wr = body_to_world(q, (w[1] * r[2] - w[2] * r[1], w[2] * r[0] - w[0] * r[2], w[0] * r[1] - w[1] * r[0]))
        rw = body_to_world(q, r)
        p = [rw[i] + ld.length_m * ld.u[i] for i in range(3)]
        pd = [wr[i] + ld.length_m * ld.v[i] for i in range(3)]
        e += 0.5 * ld.mass_kg * sum(x * x for x in pd) - ld.mass_kg * ld.g_m_s2 * p[2]
        hz += ld.mass_kg * (p[0] * pd[1] - p[1] * pd[0])
    return e, hz


def test_coupled_airframe_and_two_pendulums_conserve_energy_and_vertical_momentum() -> None:
    """Frictionless rig, idle rotors, undamped strings: the string forces do no net work,
    and gravity has no torque about the vertical, so both invariants hold (RK4: to 1e-9)."""
    af = Airframe(dataclasses.replace(BARE, pend_len_m=0.3, pend_damp_per_s=0.0), np.random.default_rng(1))
    af.disturbances.add_load(0.1, 0.05, 0.08, 0.0)
    af.disturbances.add_load(0.2, -0.1, 0.0, 0.0)
    a, b = af.disturbances.swinging_loads
    a.set_swing((0.3, 0.2, 0.9), (1.0, -2.0, 0.0))
    b.set_swing((-0.1, 0.1, 1.0), (0.0, 0.5, 0.0))
    af.set_state((1.0, 0.0, 0.0, 0.0), (0.3, -0.2, 1.0))
    e0, h0 = energy_and_hz(af, [a, b])
    for k in range(2000):
        af.step(IDLE, k * DT, DT)
    e1, h1 = energy_and_hz(af, [a, b])
    assert max(abs(x) for x in af.euler()) > 0.3  # it really moved
    assert e1 == pytest.approx(e0, abs=1e-9)
    assert h1 == pytest.approx(h0, abs=1e-10)
    assert math.sqrt(sum(x * x for x in a.u)) == pytest.approx(1.0, abs=1e-12)


def test_pendulum_length_zero_keeps_rigid_loads() -> None:
    af = Airframe(CFG, np.random.default_rng(1))
    af.disturbances.add_load(0.1, 0.0, 0.1, 0.0)
    assert af.disturbances.swinging_loads == []
    assert isinstance(af.disturbances.models[0], HangingLoad)


def test_torque_only_load_and_expiry_with_swinging_loads() -> None:
    af = Airframe(dataclasses.replace(BARE, pend_len_m=0.3), np.random.default_rng(1))
    af.disturbances.add_load(0.0, 0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.01))  # no mass: a body torque
    af.disturbances.add_load(0.1, 0.0, 0.1, 0.0, 0.005)  # 5 ms
    assert len(af.disturbances.swinging_loads) == 1
    for k in range(10):
        af.step(IDLE, k * DT, DT)
    assert af.disturbances.swinging_loads == []
    assert af.dist_torque_Nm() == (0.0, 0.0, 0.01)


def test_frozen_airframe_reports_the_hanging_loads_static_torque() -> None:
    af = Airframe(dataclasses.replace(BARE, pend_len_m=0.3), np.random.default_rng(1))
    af.frozen = True
    af.disturbances.add_load(0.2, 0.1, 0.0, 0.0)
    af.step(IDLE, 0.0, DT)
    assert af.dist_torque_Nm() == pytest.approx((0.0, -0.2, 0.0), rel=1e-12)  # m g x about -y: nose down
    assert af.euler() == (0.0, 0.0, 0.0)


def test_a_swinging_flight_repeats_exactly() -> None:
    def run() -> list[tuple[float, ...]]:
        v = Vehicle(ParamStore({"CTRL_TYPE": 2, "SIM_PEND_LEN": 0.3, "SIM_ATT_LAT": 2, "SIM_KF_M1": 1.05}))
        v.arm()
        v.add_load(0.1, 0.0, 0.1, 0.0)
        v.add_load(0.2, 0.1, 0.0, 0.0)
        return [v.tick().truth_eta for _ in range(1500)]

    a = run()
    assert a == run()
    assert max(abs(e[1]) for e in a) > math.radians(1.0)  # the loads really pushed


@pytest.mark.parametrize("count", [1, 3])
def test_one_and_three_pendulums_conserve_energy_too(count: int) -> None:
    """One load (closed-form tension) and three (the general elimination) keep the invariants."""
    af = Airframe(dataclasses.replace(BARE, pend_len_m=0.5, pend_damp_per_s=0.0), np.random.default_rng(1))
    spots = [(0.1, 0.0, (0.2, 0.0, 1.0)), (0.0, -0.15, (0.0, -0.3, 1.0)), (-0.07, 0.07, (0.1, 0.1, 1.0))]
    for x, y, _ in spots[:count]:
        af.disturbances.add_load(0.15, x, y, 0.0)
    loads = af.disturbances.swinging_loads
    for ld, (_, _, u) in zip(loads, spots, strict=False):
        ld.set_swing(u, (0.0, 0.0, 0.0))
    e0, h0 = energy_and_hz(af, loads)
    for k in range(1000):
        af.step(IDLE, k * DT, DT)
    e1, h1 = energy_and_hz(af, loads)
    assert max(abs(x) for x in af.omega_body()) > 0.1
    assert e1 == pytest.approx(e0, abs=1e-9)
    assert h1 == pytest.approx(h0, abs=1e-10)
