"""A vehicle's constants row for the compiled tick, from its parameter values (docs/batch.md).

Every constant is derived from the parameter values with the scalar classes' own formulas
(AirframeConfig, the laws' Gains classes, Mixer, Motors, RigidBody, Rig), so the compiled tick
(`sitl.numerics.tick_fns.vehicle_tick`) multiplies the same floats as the classes.
`tick_unsupported` names what a vehicle uses that the compiled tick does not model.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from protocol.params import controller_name
from sitl.control.cdrc import CdrcGains
from sitl.control.pid import PidGains, lowpass_alpha
from sitl.control.rdcdrc import RdcdrcGains
from sitl.numerics import layout as col
from sitl.numerics.tick_fns import delay_lines
from sitl.plant.config import AirframeConfig
from sitl.plant.esc import RotorLag, lag_alpha
from sitl.plant.imu import butterworth2_coefficients, vibration_phases
from sitl.plant.sensors import GYRO_DELAYED_TICKS, GYRO_GARBAGE_GAIN, SAMPLE_S

_CTRL_CODES = {"pid": col.CTRL_PID, "cdrc": col.CTRL_CDRC, "rdcdrc": col.CTRL_RDCDRC}


@dataclass(frozen=True, slots=True)
class VehicleConstants:
    """One vehicle's constants: the row, its controller code, TD period in ticks, noise scale
    (the six sensor 1-sigma values, as sitl.plant.sensors multiplies them) and its config."""

    row: np.ndarray
    ctrl: int
    td_every: int
    noise_scale: np.ndarray
    config: AirframeConfig
    seed: int


def tick_unsupported(values: Mapping[str, float]) -> str | None:
    """Why the compiled tick cannot fly a vehicle with these parameter values, or None if it can.

    Not modelled: plug-in laws. Sensor latency, a rig's imperfections (docs/plant.md) and
    injected failures are; the ticks while a load swings (SIM_PEND_LEN > 0) are the vehicle's to
    hand to the Python tick (sitl.vehicle.tick.Vehicle).
    """
    name = controller_name(int(values["CTRL_TYPE"]))
    if name not in _CTRL_CODES:
        return f"controller {name!r} is not a built-in law"
    return None


def state_width(p: np.ndarray) -> int:
    """The length of the state row of a vehicle of constants p: N_STATE, then its delay lines
    (sitl.numerics.tick_fns.delay_lines; the scalar path adds a DELAYED gyro's line after them)."""
    return delay_lines(p)[2]


def initial_state(p: np.ndarray, width: int | None = None) -> np.ndarray:
    """The state row of a vehicle just armed: level, at rest, rotors at idle, every law state zero,
    the ESC delay line full of idle commands (width: a longer row, for a batch of mixed delays)."""
    s = np.zeros(state_width(p) if width is None else max(width, state_width(p)))
    s[col.Q0] = 1.0
    s[col.ROT0:col.ROT0 + 4] = p[col.MOT_LO]
    s[col.N_STATE:delay_lines(p)[0]] = p[col.MOT_LO]  # the ESC's line idle (the sensors' fill at their first push)
    s[col.MF0:col.MF3 + 1] = 1.0  # every motor OK
    return s


def vehicle_constants(values: Mapping[str, float], thrust_N: float | None = None) -> VehicleConstants:
    """The constants of one vehicle from its parameter values; thrust_N the total thrust it holds
    (default: the vehicle's initial SIM_MASS x SIM_THRUST_ACC)."""
    cfg = AirframeConfig.from_params(values)
    name = controller_name(int(values["CTRL_TYPE"]))
    ctrl = _CTRL_CODES[name]
    dt = col.TICK_S
    p = np.zeros(col.N_CONST)
    p[col.JN0:col.JN2 + 1] = cfg.nominal_inertia
    p[col.THRUST] = cfg.hover_thrust_n(values["SIM_THRUST_ACC"]) if thrust_N is None else thrust_N
    # Mixer
    p[col.MIX_INV_KF] = 1.0 / cfg.k_f
    p[col.MIX_INV_LKF] = 1.0 / (cfg.arm_length_m * cfg.k_f)
    p[col.MIX_INV_KT] = 1.0 / cfg.k_t
    p[col.MIX_SMIN] = cfg.omega_min_rad_s**2
    p[col.MIX_SMAX] = cfg.omega_max_rad_s**2
    # Motors (the general formulas; every factor 1 gives the plain model's floats)
    tau = cfg.motor_tau_s
    p[col.MOT_ALPHA] = 1.0 - math.exp(-dt / tau) if tau > 0.0 else 1.0
    p[col.MOT_LO] = cfg.omega_min_rad_s
    p[col.MOT_HI] = cfg.omega_max_rad_s
    p[col.MOT_LKF] = cfg.arm_length_m * cfg.k_f
    p[col.MOT_KT] = cfg.k_t
    p[col.EFF0:col.EFF3 + 1] = [math.sqrt(e) for e in cfg.efficiency]
    p[col.CF0:col.CF3 + 1] = [float(k) for k in cfg.kf_scale]
    # Rigid body (true inertia)
    jx, jy, jz = cfg.true_inertia
    p[col.RB_AX] = (jy - jz) / jx
    p[col.RB_AY] = (jz - jx) / jy
    p[col.RB_AZ] = (jx - jy) / jz
    p[col.RB_IX], p[col.RB_IY], p[col.RB_IZ] = 1.0 / jx, 1.0 / jy, 1.0 / jz
    # Rig
    mg = cfg.mass_kg * cfg.gravity
    r = cfg.com_offset_m
    p[col.GM0:col.GM2 + 1] = (mg * r[0], mg * r[1], mg * r[2])
    p[col.VISC0:col.VISC2 + 1] = cfg.viscous_Nms
    p[col.COUL0:col.COUL2 + 1] = cfg.coulomb_Nm
    p[col.RIG_K] = 1.0 / cfg.coulomb_smoothing_rad_s
    p[col.BIAS0:col.BIAS2 + 1] = [float(b) for b in cfg.gyro_bias_rad_s]
    _plant_imperfections(p, cfg, dt)
    # The law
    gains: PidGains | CdrcGains | RdcdrcGains
    if ctrl == col.CTRL_PID:
        gains = PidGains.from_params(values)
        p[col.AP0:col.AP2 + 1] = gains.angle_p
        p[col.RP0:col.RP2 + 1] = gains.rate_p
        p[col.RI0:col.RI2 + 1] = (gains.rate_i[0] * dt, gains.rate_i[1] * dt, gains.rate_i[2] * dt)
        p[col.RD0:col.RD2 + 1] = (gains.rate_d[0] / dt, gains.rate_d[1] / dt, gains.rate_d[2] / dt)
        p[col.INT_LIM] = gains.int_lim
        p[col.PID_ALPHA] = lowpass_alpha(gains.dterm_cutoff_hz, dt)
    elif ctrl == col.CTRL_CDRC:
        gains = CdrcGains.from_params(values)
        p[col.K1], p[col.K2] = gains.k1, gains.k2
        _observer(p, gains.zeta, gains.d, dt)
    else:
        gains = RdcdrcGains.from_params(values)
        p[col.K1], p[col.K2], p[col.K3] = gains.k1, gains.k2, gains.k3
        p[col.DELTA], p[col.INV_DELTA] = gains.delta, 1.0 / gains.delta
        _observer(p, gains.zeta, gains.d, dt)
        p[col.DRC_G] = gains.k_w * dt
        p[col.KA] = gains.ka
    p[col.TD_R0], p[col.TD_H0], p[col.TD_HS] = gains.td.r0, gains.td.h0, gains.td.h
    a = cfg.att_noise_rad
    g = cfg.gyro_noise_rad_s
    return VehicleConstants(p, ctrl, max(1, round(values["TD_H"] / dt)), np.array([a, a, a, g, g, g]), cfg,
                            int(values["SIM_SEED"]))


def _plant_imperfections(p: np.ndarray, cfg: AirframeConfig, dt: float) -> None:
    """A rig's constants and the hard plant's sensor latency (docs/plant.md), as sitl.plant.esc,
    sitl.plant.imu, sitl.plant.estimator and sitl.plant.sensors compute them; all zero (off) at
    the defaults."""
    p[col.ESC_DELAY] = cfg.esc_delay_ticks
    p[col.ATT_LAT] = cfg.att_lat_ticks
    p[col.GYRO_LAT] = cfg.gyro_lat_ticks
    p[col.GARBAGE_GAIN] = GYRO_GARBAGE_GAIN
    p[col.DELAYED_TICKS] = GYRO_DELAYED_TICKS
    p[col.ESC_STEPS] = cfg.esc_steps
    if cfg.esc_steps > 0:
        p[col.ESC_Q] = (cfg.omega_max_rad_s - cfg.omega_min_rad_s) / cfg.esc_steps
    lag = RotorLag.from_config(cfg)
    if lag is not None:
        p[col.RIG_LAG] = 1.0
        p[col.LAG_UP] = lag_alpha(lag.tau_up_s, dt)
        p[col.LAG_DN] = lag_alpha(lag.tau_dn_s, dt)
        p[col.SLEW_STEP] = lag.slew_rad_s2 * dt if lag.slew_rad_s2 > 0.0 else math.inf
    p[col.GYRO_QUANT] = cfg.gyro_quant_rad_s
    p[col.VIB_A] = cfg.vib_gyro_rad_s
    for i, phases in enumerate(vibration_phases()):
        p[col.PSI0 + 3 * i:col.PSI0 + 3 * i + 3] = phases
    if cfg.gyro_lpf_hz > 0.0:
        p[col.LPF_ON] = 1.0
        p[col.LPF_B0:col.LPF_A2 + 1] = butterworth2_coefficients(cfg.gyro_lpf_hz, 1.0 / SAMPLE_S)
    if cfg.cf_gain_per_s > 0.0:
        p[col.CF_ON] = 1.0
        p[col.CF_KDT] = cfg.cf_gain_per_s * SAMPLE_S
        p[col.CF_DT] = SAMPLE_S


def _observer(p: np.ndarray, zeta: float, d: float, dt: float) -> None:
    """The SMO's per-step factors, as SlidingModeObserver.set_gains and update compute them."""
    p[col.SMO_A1] = (2.0 * zeta) * dt
    p[col.SMO_A2] = (zeta * zeta) * dt
    p[col.SMO_G1] = 1.0 / (1.0 - d)
    p[col.SMO_G2] = (1.0 + d) / (1.0 - d)


def stack(constants: Sequence[VehicleConstants]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P[N, col.N_CONST], ctrl[N] int64, td_every[N] int64) of a batch."""
    return (np.ascontiguousarray(np.stack([c.row for c in constants])),
            np.array([c.ctrl for c in constants], dtype=np.int64),
            np.array([c.td_every for c in constants], dtype=np.int64))
