"""AirframeConfig: built from the parameter table, with hand-checked helpers."""

from __future__ import annotations

import dataclasses

import pytest

from protocol.params import PARAMS, ParamError, ParamStore
from sitl.plant.config import AirframeConfig


def test_defaults_come_from_the_parameter_table() -> None:
    c = AirframeConfig()
    assert c.jxx == PARAMS["SIM_JXX"].default == 3.83e-3
    assert c.jyy == 3.67e-3 and c.jzz == 7.32e-3
    assert c.j_scale == 1.10
    assert c.mass_kg == 0.81 and c.arm_length_m == 0.18
    assert c.k_f == 2.12e-6 and c.k_t == 3.50e-8
    assert (c.omega_min_rad_s, c.omega_max_rad_s, c.motor_tau_s) == (150.0, 1900.0, 0.030)
    assert c.com_offset_m == (0.002, -0.003, 0.004)
    assert c.viscous_Nms == (2e-3, 2e-3, 1e-3)
    assert c.coulomb_Nm == (4e-3, 4e-3, 2e-3)
    assert c.coulomb_smoothing_rad_s > 0.0
    assert (c.gyro_noise_rad_s, c.att_noise_rad) == (0.005, 0.0005)
    assert (c.gravity, c.load_gravity) == (9.81, 10.0)


def test_from_params_equals_defaults_and_reads_overrides() -> None:
    assert AirframeConfig.from_params({}) == AirframeConfig()
    assert AirframeConfig.from_params(ParamStore().as_dict()) == AirframeConfig()
    c = AirframeConfig.from_params(ParamStore({"SIM_MASS": 1.2, "SIM_COM_Y": 0.01, "SIM_VISC_XY": 0.5}))
    assert c.mass_kg == 1.2
    assert c.com_offset_m == (0.002, 0.01, 0.004)
    assert c.viscous_Nms == (0.5, 0.5, 1e-3)


def test_from_params_refuses_out_of_range() -> None:
    with pytest.raises(ParamError):
        AirframeConfig.from_params({"SIM_MASS": -1.0})
    with pytest.raises(ParamError):
        AirframeConfig.from_params({"SIM_OMEGA_MIN": 2000.0})


def test_helpers_by_hand() -> None:
    c = AirframeConfig()
    # 1.10 * (3.83e-3, 3.67e-3, 7.32e-3) = (4.213e-3, 4.037e-3, 8.052e-3)
    assert c.nominal_inertia == (3.83e-3, 3.67e-3, 7.32e-3)
    assert c.true_inertia == pytest.approx((4.213e-3, 4.037e-3, 8.052e-3), rel=1e-12)
    # 4 * 2.12e-6 * 1900^2 = 4 * 2.12e-6 * 3.61e6 = 30.6128 N
    assert c.max_total_thrust_n() == pytest.approx(30.6128, rel=1e-12)
    # 0.81 kg * 11 m/s^2 = 8.91 N; 0.81 * 9.81 = 7.9461 N
    assert c.hover_thrust_n() == pytest.approx(8.91, rel=1e-12)
    assert c.hover_thrust_n(11.0) == pytest.approx(8.91, rel=1e-12)
    assert c.hover_thrust_n(9.81) == pytest.approx(7.9461, rel=1e-12)


def test_frozen() -> None:
    c = AirframeConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.mass_kg = 2.0  # type: ignore[misc]
