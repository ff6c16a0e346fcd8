"""The plant's fault hooks (failure injection): motor thrust scale, gyro STUCK, GARBAGE, DELAYED."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from protocol.params import ParamStore
from sitl.plant.airframe import Airframe, PlantFaults
from sitl.plant.config import AirframeConfig
from sitl.plant.sensors import GYRO_DELAYED_TICKS, GyroFault, Sensors
from sitl.vehicle.tick import Vehicle

CFG = AirframeConfig()
QUIET = dataclasses.replace(CFG, att_noise_rad=0.0, gyro_noise_rad_s=0.0)
W = (1000.0, 1000.0, 1000.0, 1000.0)


def spun_up(config: AirframeConfig = CFG) -> Airframe:
    """An airframe whose rotors run at exactly 1000 rad/s (no lag)."""
    af = Airframe(dataclasses.replace(config, motor_tau_s=0.0), np.random.default_rng(1))
    af.frozen = True  # rotors at idle, then one unfrozen step with tau = 0 sets them to W
    af.frozen = False
    af.step(W, 0.0, 0.001)
    return af


def test_default_faults_are_none() -> None:
    af = Airframe(CFG, np.random.default_rng(1))
    assert af.faults() == PlantFaults((1.0, 1.0, 1.0, 1.0), GyroFault.OK)
    assert not af.faults().any


def test_motor_half_thrust_scales_thrust_and_drag_and_reports_effective_speed() -> None:
    af = spun_up()
    lkf = CFG.arm_length_m * CFG.k_f
    s = 1000.0**2
    assert af.rotor_torque_Nm() == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)
    af.set_motor_fault(0, 0.5)
    af.step(W, 0.001, 0.001)
    # motor 1 (front) at half thrust: pitch torque l kF (0.5 s - s), yaw kT (0.5 s + s - s - s)
    tx, ty, tz = af.rotor_torque_Nm()
    assert tx == pytest.approx(0.0, abs=1e-15)
    assert ty == pytest.approx(-0.5 * lkf * s, rel=1e-12)
    assert tz == pytest.approx(-0.5 * CFG.k_t * s, rel=1e-12)
    assert af.thrust_N() == pytest.approx(3.5 * CFG.k_f * s, rel=1e-12)
    w = af.omega_rotor()
    assert w[0] == pytest.approx(math.sqrt(0.5) * 1000.0, rel=1e-12)
    assert w[1:] == (1000.0, 1000.0, 1000.0)
    assert af.faults() == PlantFaults((0.5, 1.0, 1.0, 1.0), GyroFault.OK)
    assert af.faults().any


def test_motor_off_delivers_nothing_and_clearing_restores_the_plain_model() -> None:
    af = spun_up()
    af.set_motor_fault(3, 0.0)  # motor 4 (left) off: roll torque -l kF s (rotor 2 alone)
    af.step(W, 0.001, 0.001)
    assert af.omega_rotor()[3] == 0.0
    assert af.rotor_torque_Nm()[0] == pytest.approx(-CFG.arm_length_m * CFG.k_f * 1e6, rel=1e-12)
    af.set_motor_fault(3, 1.0)
    assert af.faults() == PlantFaults()
    af.step(W, 0.002, 0.001)
    assert af.omega_rotor() == W
    assert af.rotor_torque_Nm() == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(("index", "scale"), [(-1, 1.0), (4, 0.5), (0, -0.1), (0, 1.5), (0, math.nan)])
def test_bad_motor_fault_refused(index: int, scale: float) -> None:
    af = Airframe(CFG, np.random.default_rng(1))
    with pytest.raises(ValueError, match="motor"):
        af.set_motor_fault(index, scale)
    assert af.faults() == PlantFaults()


def test_motor_fault_brings_the_vehicle_down_on_that_side() -> None:
    """Through the Vehicle: rotor 1's reported speed shows its real output, and the nose drops."""
    v = Vehicle(ParamStore({"CTRL_TYPE": 0}))
    v.arm()
    for _ in range(2000):
        v.tick()
    ok = v.last_record
    assert ok is not None and abs(ok.truth_eta[1]) < math.radians(0.5)
    v.airframe.set_motor_fault(0, 0.0)
    for _ in range(100):
        rec = v.tick()
    assert rec.omega_rad_s[0] == 0.0
    assert rec.omega_rad_s[2] > 500.0  # the back rotor still runs
    assert rec.truth_eta[1] < -math.radians(10.0)  # rotor 1 (front) lost: nose down (-22 deg at 0.1 s)


def ramp_outputs(sensors: Sensors, n: int, start: int = 0, fault_at: int | None = None,
                 fault: GyroFault = GyroFault.OK) -> list[tuple[float, float, float]]:
    out = []
    for k in range(start, start + n):
        if fault_at is not None and k == fault_at:
            sensors.set_gyro_fault(fault)
        out.append(sensors.measure((0.0, 0.0, 0.0), (float(k), -float(k), 0.5))[1])
    return out


def test_gyro_stuck_holds_the_last_value() -> None:
    s = Sensors(CFG, np.random.default_rng(3))
    out = ramp_outputs(s, 50, fault_at=20, fault=GyroFault.STUCK)
    assert out[19][0] == pytest.approx(19.0, abs=0.05)
    assert all(o == out[19] for o in out[20:])
    s.set_gyro_fault(GyroFault.OK)
    assert s.measure((0.0, 0.0, 0.0), (7.0, 7.0, 7.0))[1][0] == pytest.approx(7.0, abs=0.05)


def test_gyro_garbage_is_ten_times_the_noise_of_the_same_generator() -> None:
    ok = Sensors(CFG, np.random.default_rng(9))
    bad = Sensors(CFG, np.random.default_rng(9))
    bad.set_gyro_fault(GyroFault.GARBAGE)
    for _ in range(2000):  # crosses a noise block
        e1, s1 = ok.measure((0.1, 0.2, 0.3), (0.0, 0.0, 0.0))
        e2, s2 = bad.measure((0.1, 0.2, 0.3), (0.0, 0.0, 0.0))
        assert e1 == e2  # attitude untouched, same draws
        assert s2 == pytest.approx((10.0 * s1[0], 10.0 * s1[1], 10.0 * s1[2]), rel=1e-12)
    errs = np.array([bad.measure((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))[1] for _ in range(20000)])
    assert errs.std(axis=0) == pytest.approx([10.0 * CFG.gyro_noise_rad_s] * 3, rel=0.05)


def test_gyro_delayed_is_twenty_ticks_late() -> None:
    s = Sensors(QUIET, np.random.default_rng(1))
    out = ramp_outputs(s, 100, fault_at=30, fault=GyroFault.DELAYED)
    assert [o[0] for o in out[:30]] == [float(k) for k in range(30)]
    # from the switch: the value at the switch is held until the delayed stream catches up
    assert [o[0] for o in out[30:30 + GYRO_DELAYED_TICKS + 1]] == [30.0] * (GYRO_DELAYED_TICKS + 1)
    assert [o[0] for o in out[30 + GYRO_DELAYED_TICKS:]] == [float(k - GYRO_DELAYED_TICKS)
                                                           for k in range(30 + GYRO_DELAYED_TICKS, 100)]
    assert out[-1] == (79.0, -79.0, 0.5)


def test_gyro_delayed_adds_to_the_configured_latency() -> None:
    s = Sensors(dataclasses.replace(QUIET, gyro_lat_ticks=3), np.random.default_rng(1))
    s.set_gyro_fault(GyroFault.DELAYED)
    out = ramp_outputs(s, 60)
    assert out[-1][0] == 59.0 - 3 - GYRO_DELAYED_TICKS


def test_airframe_gyro_fault_reaches_the_vehicle_measurements() -> None:
    v = Vehicle(ParamStore({"CTRL_TYPE": 2}))
    v.arm()
    for _ in range(100):
        v.tick()
    v.airframe.set_gyro_fault(GyroFault.STUCK)
    assert v.airframe.faults().gyro is GyroFault.STUCK
    recs = [v.tick() for _ in range(50)]
    assert len({r.sigma for r in recs}) == 1
    v.airframe.set_gyro_fault(GyroFault.OK)
    assert len({v.tick().sigma for _ in range(5)}) == 5


def test_bad_gyro_fault_refused() -> None:
    af = Airframe(CFG, np.random.default_rng(1))
    with pytest.raises(TypeError, match="GyroFault"):
        af.set_gyro_fault("stuck")  # type: ignore[arg-type]
