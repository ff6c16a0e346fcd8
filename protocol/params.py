"""The vehicle's parameter table: the one source of truth for every tunable value.

Each entry gives the name (at most 16 characters, the MAVLink PARAM_VALUE limit),
the type, the unit, the default, the valid range and a description. The flight
controller, the offline runner, the ground station and the TUI all read it from
here. Pure: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping


class ParamError(ValueError):
    """A parameter value or name that the table refuses; the message says why."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: name, type, unit, default and valid range."""

    name: str
    default: float
    minimum: float
    maximum: float
    unit: str
    description: str
    is_int: bool = False
    min_exclusive: bool = False
    group: str = ""

    def range_text(self) -> str:
        lo = "(" if self.min_exclusive else "["
        return f"{lo}{_fmt(self.minimum)}, {_fmt(self.maximum)}]"

    def validate(self, value: float) -> float:
        """Return the value as stored (int-rounded for integers) or raise ParamError."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"{self.name}: {value!r} is not a number; valid range {self.range_text()}") from None
        if not math.isfinite(v):
            raise ParamError(f"{self.name}: {value!r} is not finite; valid range {self.range_text()}")
        if self.is_int:
            if abs(v - round(v)) > 1e-6:
                raise ParamError(f"{self.name}: {_fmt(v)} is not a whole number; valid range {self.range_text()}")
            v = float(round(v))
        too_low = v <= self.minimum if self.min_exclusive else v < self.minimum
        if too_low or v > self.maximum:
            raise ParamError(
                f"{self.name}: {_fmt(v)} is out of range; valid range {self.range_text()} {self.unit}".rstrip()
            )
        return v


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def _p(name, default, lo, hi, unit, desc, group, *, is_int=False, min_exclusive=False) -> ParamSpec:
    if len(name) > 16:
        raise AssertionError(f"parameter name {name} is longer than 16 characters")
    return ParamSpec(name, float(default), float(lo), float(hi), unit, desc, is_int, min_exclusive, group)


CONTROLLER_NAMES = ("pid", "cdrc", "rdcdrc")  # index = CTRL_TYPE value
PRESET_NAMES = ("paper", "tuned")  # index = CTRL_PRESET value


def _build_table() -> tuple[ParamSpec, ...]:
    specs = [
        _p("CTRL_TYPE", 2, 0, 2, "", "Attitude controller: 0 PID, 1 CDRC, 2 RDCDRC", "control", is_int=True),
        _p("CTRL_PRESET", 0, 0, 1, "", "Baseline gain preset: 0 paper, 1 tuned (setting it loads the preset's PID and CDRC gains)", "control", is_int=True),
        # Tracking differentiator (eqs. 14-15)
        _p("TD_H", 0.005, 0.001, 0.1, "s", "TD step period h (the setpoint period)", "td"),
        _p("TD_H0", 0.1, 0.001, 1.0, "s", "TD filter factor h0 (h0 >= h)", "td"),
        _p("TD_R0", 10.0, 0.0, 1000.0, "1/s^2", "TD speed factor r0", "td", min_exclusive=True),
        # RDCDRC (eqs. 18-19, 24, 28-32)
        _p("RD_K1", 3.0, 0.0, 100.0, "1/s", "RDCDRC outer-loop gain k1", "rdcdrc", min_exclusive=True),
        _p("RD_K2", 2.5, 0.0, 500.0, "1/s", "RDCDRC inner-loop gain k2", "rdcdrc", min_exclusive=True),
        _p("RD_K3", 2.0, 0.0, 100.0, "rad/s^2", "RDCDRC constant switching gain k3", "rdcdrc", min_exclusive=True),
        _p("RD_DELTA", 0.3, 0.0, 10.0, "rad/s", "RDCDRC boundary layer delta of sat()", "rdcdrc", min_exclusive=True),
        _p("RD_KW", 10.0, 0.0, 1000.0, "rad/s", "RDCDRC DRC gain k_w (low-pass cut-off)", "rdcdrc", min_exclusive=True),
        _p("RD_ZETA", 50.0, 0.0, 1000.0, "rad/s", "RDCDRC observer bandwidth zeta (alpha1 = 2 zeta, alpha2 = zeta^2)", "rdcdrc", min_exclusive=True),
        _p("RD_D", -0.1, -1.0, 0.0, "", "RDCDRC observer exponent parameter d", "rdcdrc"),
        # CDRC baseline
        _p("CDRC_K1", 3.0, 0.0, 100.0, "1/s", "CDRC outer-loop gain k1", "cdrc", min_exclusive=True),
        _p("CDRC_K2", 2.5, 0.0, 500.0, "1/s", "CDRC linear inner-loop gain k2", "cdrc", min_exclusive=True),
        _p("CDRC_ZETA", 50.0, 0.0, 1000.0, "rad/s", "CDRC observer bandwidth zeta", "cdrc", min_exclusive=True),
        _p("CDRC_D", -0.1, -1.0, 0.0, "", "CDRC observer exponent parameter d", "cdrc"),
    ]
    # PID baseline, PX4 names and structure.
    for axis, ang_p, rate_p, rate_i, rate_d in (
        ("ROLL", 6.5, 20.0, 40.0, 0.5),
        ("PITCH", 6.5, 20.0, 40.0, 0.5),
        ("YAW", 4.0, 12.0, 10.0, 0.0),
    ):
        a = axis.lower()
        specs += [
            _p(f"MC_{axis}_P", ang_p, 0.0, 100.0, "1/s", f"PID {a} angle P (angle error to rate setpoint)", "pid"),
            _p(f"MC_{axis}RATE_P", rate_p, 0.0, 1000.0, "1/s", f"PID {a} rate P (rad/s^2 per rad/s)", "pid"),
            _p(f"MC_{axis}RATE_I", rate_i, 0.0, 5000.0, "1/s^2", f"PID {a} rate I", "pid"),
            _p(f"MC_{axis}RATE_D", rate_d, 0.0, 50.0, "", f"PID {a} rate D (on the measurement)", "pid"),
        ]
    specs += [
        _p("MC_RATE_INT_LIM", 100.0, 0.0, 1000.0, "rad/s^2",
           "PID rate integrator clamp (each axis); ~0.3 of the pitch authority, as PX4's MC_*R_INT_LIM 0.3", "pid"),
        _p("MC_DTERM_CUTOFF", 30.0, 0.0, 500.0, "Hz", "PID derivative low-pass cut-off", "pid", min_exclusive=True),
        # Failsafe
        _p("FS_SP_TIMEOUT", 0.5, 0.05, 10.0, "s", "No setpoint for this long: reference becomes level", "failsafe"),
        _p("FS_HB_TIMEOUT", 5.0, 0.5, 60.0, "s", "No GCS heartbeat for this long: disarm", "failsafe"),
        # Simulation
        _p("SIM_SEED", 1, 0, 2**24, "", "Seed of the sensor-noise and turbulence generator (reseeded at every arm)", "sim", is_int=True),
        _p("SIM_J_SCALE", 1.10, 0.5, 2.0, "", "True inertia / the controller's nominal inertia", "sim"),
        _p("SIM_JXX", 3.83e-3, 1e-5, 1.0, "kg m^2", "Nominal inertia Jxx", "sim"),
        _p("SIM_JYY", 3.67e-3, 1e-5, 1.0, "kg m^2", "Nominal inertia Jyy", "sim"),
        _p("SIM_JZZ", 7.32e-3, 1e-5, 1.0, "kg m^2", "Nominal inertia Jzz", "sim"),
        _p("SIM_MASS", 0.81, 0.05, 20.0, "kg", "Airframe mass", "sim"),
        _p("SIM_ARM_LEN", 0.18, 0.02, 2.0, "m", "Arm length l (pivot to rotor)", "sim"),
        _p("SIM_KF", 2.12e-6, 1e-9, 1e-3, "N s^2/rad^2", "Rotor thrust coefficient k_F", "sim"),
        _p("SIM_KT", 3.50e-8, 1e-11, 1e-4, "N m s^2/rad^2", "Rotor drag-torque coefficient k_T", "sim"),
        _p("SIM_THRUST_ACC", 11.0, 0.0, 40.0, "m/s^2", "Total thrust per unit mass used by the offline runner", "sim"),
        _p("SIM_OMEGA_MIN", 150.0, 0.0, 5000.0, "rad/s", "Rotor speed lower limit (idle)", "sim"),
        _p("SIM_OMEGA_MAX", 1900.0, 10.0, 10000.0, "rad/s", "Rotor speed upper limit", "sim"),
        _p("SIM_MOTOR_TAU", 0.030, 0.0, 1.0, "s", "Rotor speed first-order lag", "sim"),
        _p("SIM_COM_X", 0.002, -0.1, 0.1, "m", "Rig: centre of mass x from the pivot (body FRD)", "sim"),
        _p("SIM_COM_Y", -0.003, -0.1, 0.1, "m", "Rig: centre of mass y from the pivot (body FRD)", "sim"),
        _p("SIM_COM_Z", 0.004, -0.1, 0.1, "m", "Rig: centre of mass z from the pivot (body FRD)", "sim"),
        _p("SIM_VISC_XY", 2e-3, 0.0, 1.0, "N m s", "Rig: viscous joint friction, roll and pitch", "sim"),
        _p("SIM_VISC_Z", 1e-3, 0.0, 1.0, "N m s", "Rig: viscous joint friction, yaw", "sim"),
        _p("SIM_COUL_XY", 4e-3, 0.0, 1.0, "N m", "Rig: Coulomb joint friction, roll and pitch", "sim"),
        _p("SIM_COUL_Z", 2e-3, 0.0, 1.0, "N m", "Rig: Coulomb joint friction, yaw", "sim"),
        _p("SIM_GYRO_NOISE", 0.005, 0.0, 1.0, "rad/s", "Gyro white noise (1 sigma)", "sim"),
        _p("SIM_ATT_NOISE", 0.0005, 0.0, 0.1, "rad", "Attitude estimate white noise (1 sigma)", "sim"),
        _p("SIM_GRAVITY", 9.81, 0.0, 20.0, "m/s^2", "Gravity acting on the rig's centre-of-mass offset", "sim"),
        _p("SIM_LOAD_G", 10.0, 0.0, 20.0, "m/s^2", "Gravity acting on hung loads (the paper approximates 10)", "sim"),
    ]
    return tuple(specs)


PARAM_SPECS: tuple[ParamSpec, ...] = _build_table()
PARAMS: Mapping[str, ParamSpec] = {s.name: s for s in PARAM_SPECS}

#: Baseline presets (DESIGN section 1). Keys are parameter names.
PRESETS: Mapping[str, Mapping[str, float]] = {
    "paper": {
        "MC_ROLL_P": 6.5, "MC_PITCH_P": 6.5, "MC_YAW_P": 4.0,
        "MC_ROLLRATE_P": 20.0, "MC_PITCHRATE_P": 20.0, "MC_YAWRATE_P": 12.0,
        "MC_ROLLRATE_I": 40.0, "MC_PITCHRATE_I": 40.0, "MC_YAWRATE_I": 10.0,
        "MC_ROLLRATE_D": 0.5, "MC_PITCHRATE_D": 0.5, "MC_YAWRATE_D": 0.0,
        "CDRC_K1": 3.0, "CDRC_K2": 2.5, "CDRC_ZETA": 50.0, "CDRC_D": -0.1,
    },
    "tuned": {
        "MC_ROLL_P": 12.0, "MC_PITCH_P": 12.0, "MC_YAW_P": 6.0,
        "MC_ROLLRATE_P": 50.0, "MC_PITCHRATE_P": 50.0, "MC_YAWRATE_P": 25.0,
        "MC_ROLLRATE_I": 100.0, "MC_PITCHRATE_I": 100.0, "MC_YAWRATE_I": 25.0,
        "MC_ROLLRATE_D": 1.0, "MC_PITCHRATE_D": 1.0, "MC_YAWRATE_D": 0.0,
        "CDRC_K1": 3.0, "CDRC_K2": 40.0, "CDRC_ZETA": 12.0, "CDRC_D": -0.1,
    },
}


def spec(name: str) -> ParamSpec:
    """The spec of `name`, or ParamError naming the unknown parameter."""
    try:
        return PARAMS[name]
    except KeyError:
        raise ParamError(f"unknown parameter {name!r}") from None


def default(name: str) -> float:
    return spec(name).default


def controller_index(name: str) -> int:
    """CTRL_TYPE value of a controller name ('pid', 'cdrc', 'rdcdrc')."""
    key = name.strip().lower()
    if key not in CONTROLLER_NAMES:
        raise ParamError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLER_NAMES)}")
    return CONTROLLER_NAMES.index(key)


def preset_index(name: str) -> int:
    key = name.strip().lower()
    if key not in PRESET_NAMES:
        raise ParamError(f"unknown preset {name!r}; valid: {', '.join(PRESET_NAMES)}")
    return PRESET_NAMES.index(key)


class ParamStore:
    """Current values of every parameter, validated on every write.

    Cross-parameter rules (TD_H0 >= TD_H) are checked here as well. Setting
    CTRL_PRESET loads that preset's gains.
    """

    def __init__(self, overrides: Mapping[str, float] | None = None) -> None:
        self._values: dict[str, float] = {s.name: s.default for s in PARAM_SPECS}
        self._revision = 0
        if overrides:
            self.update(overrides)

    @property
    def revision(self) -> int:
        """Counts accepted changes, so a runner can tell when to rebuild gains."""
        return self._revision

    def __getitem__(self, name: str) -> float:
        spec(name)
        return self._values[name]

    def get(self, name: str) -> float:
        return self[name]

    def names(self) -> list[str]:
        return [s.name for s in PARAM_SPECS]

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)

    def set(self, name: str, value: float) -> float:
        """Validate and store one value; returns the stored value or raises ParamError."""
        v = spec(name).validate(value)
        trial = dict(self._values)
        trial[name] = v
        if name == "CTRL_PRESET":
            trial.update(PRESETS[PRESET_NAMES[int(v)]])
        _check_cross_rules(trial)
        self._values = trial
        self._revision += 1
        return v

    def update(self, values: Mapping[str, float]) -> None:
        """Set several values at once; all or nothing."""
        trial = dict(self._values)
        items: Iterable[tuple[str, float]] = values.items()
        for name, value in items:
            v = spec(name).validate(value)
            trial[name] = v
            if name == "CTRL_PRESET":
                trial.update(PRESETS[PRESET_NAMES[int(v)]])
        _check_cross_rules(trial)
        self._values = trial
        self._revision += 1


def _check_cross_rules(values: Mapping[str, float]) -> None:
    if values["TD_H0"] < values["TD_H"]:
        raise ParamError(f"TD_H0: {_fmt(values['TD_H0'])} must be >= TD_H ({_fmt(values['TD_H'])})")
    if values["SIM_OMEGA_MIN"] >= values["SIM_OMEGA_MAX"]:
        raise ParamError("SIM_OMEGA_MIN must be below SIM_OMEGA_MAX")
