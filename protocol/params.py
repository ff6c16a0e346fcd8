"""The vehicle's parameter table: the one source of truth for every tunable value.

Each entry gives the name (at most 16 characters, the MAVLink PARAM_VALUE limit),
the type, the unit, the default, the valid range, a description and, for a gain
that the baseline presets set, its value in each preset. The flight controller,
the offline runner, the ground station and the TUI all read it from here.

The table is the core parameters (controller choice, tracking differentiator,
failsafe, simulation) plus every registered controller's own parameters
(protocol.controllers; docs/controllers.md): a law declares its parameters in its
ControllerSpec and they appear here, with no other edit. The table is built on
first use and cached. Pure: no I/O beyond reading the controller registry.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from protocol.controllers import ControllerSpec

MAX_NAME_LEN = 16
PRESET_NAMES = ("paper", "tuned")  # index = CTRL_PRESET value


class ParamError(ValueError):
    """A parameter value or name that the table refuses; the message says why."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: name, default, valid range, unit and description.

    presets: (preset name, value) pairs, for a gain that CTRL_PRESET sets (e.g.
    (("paper", 6.5), ("tuned", 12.0))); choices: for an integer with gaps in its
    range, the only values it takes (empty = every value in the range).
    """

    name: str
    default: float
    minimum: float
    maximum: float
    unit: str
    description: str
    is_int: bool = False
    min_exclusive: bool = False
    group: str = ""
    presets: tuple[tuple[str, float], ...] = ()
    choices: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not self.name or len(self.name) > MAX_NAME_LEN or not self.name.isascii() or " " in self.name:
            raise ParamError(f"parameter name {self.name!r} must be 1 to {MAX_NAME_LEN} ASCII characters, no spaces")
        for p, _ in self.presets:
            if p not in PRESET_NAMES:
                raise ParamError(f"{self.name}: unknown preset {p!r}; valid: {', '.join(PRESET_NAMES)}")
        for v in (self.default, *(v for _, v in self.presets)):
            self.validate(v)

    def range_text(self) -> str:
        lo = "(" if self.min_exclusive else "["
        return f"{lo}{_fmt(self.minimum)}, {_fmt(self.maximum)}]"

    def preset(self, preset_name: str) -> float | None:
        """This parameter's value in a preset, or None when the preset does not set it."""
        for p, v in self.presets:
            if p == preset_name:
                return v
        return None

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
        if self.choices and v not in self.choices:
            raise ParamError(f"{self.name}: {_fmt(v)} is not one of {', '.join(_fmt(c) for c in self.choices)}")
        return v


def _fmt(x: float) -> str:
    return f"{x:.6g}"


def param(name: str, default: float, lo: float, hi: float, unit: str, desc: str, group: str = "", *,
          is_int: bool = False, min_exclusive: bool = False,
          paper: float | None = None, tuned: float | None = None) -> ParamSpec:
    """A ParamSpec, positional as the table reads; paper/tuned: the value in each preset, if it sets one."""
    presets = tuple((p, float(v)) for p, v in (("paper", paper), ("tuned", tuned)) if v is not None)
    return ParamSpec(name, float(default), float(lo), float(hi), unit, desc, is_int, min_exclusive, group, presets)


_p = param


def _core_head() -> tuple[ParamSpec, ...]:
    """The tracking differentiator (eqs. 14-15): every built-in law uses it, and the
    vehicle steps it every TD_H, so it is a core parameter rather than one law's."""
    return (
        _p("TD_H", 0.005, 0.001, 0.1, "s", "TD step period h (the setpoint period)", "td"),
        _p("TD_H0", 0.1, 0.001, 1.0, "s", "TD filter factor h0 (h0 >= h)", "td"),
        _p("TD_R0", 10.0, 0.0, 1000.0, "1/s^2", "TD speed factor r0", "td", min_exclusive=True),
    )


def _core_tail() -> tuple[ParamSpec, ...]:
    return (
        # Failsafe
        _p("FS_SP_TIMEOUT", 0.5, 0.05, 10.0, "s", "No setpoint for this long: reference becomes level", "failsafe"),
        _p("FS_HB_TIMEOUT", 5.0, 0.5, 60.0, "s", "No GCS heartbeat for this long: disarm", "failsafe"),
        # Simulation
        _p("SIM_SEED", 1, 0, 2**24, "", "Seed of the sensor-noise and turbulence generator (reseeded at every arm)",
           "sim", is_int=True),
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
        _p("SIM_MOTOR_TAU", 0.030, 0.0, 1.0, "s",
           "Rotor speed first-order lag (spin-up); 30 ms is an assumption, the paper gives none", "sim"),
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
        # The hard plant (docs/plant.md): defaults reproduce the easy plant exactly
        _p("SIM_ATT_LAT", 0, 0, 200, "ticks", "Attitude estimate latency (whole 1 ms ticks)", "sim", is_int=True),
        _p("SIM_GYRO_LAT", 0, 0, 200, "ticks", "Gyro latency (whole 1 ms ticks)", "sim", is_int=True),
        _p("SIM_GYRO_BIAS_X", 0.0, -1.0, 1.0, "rad/s", "Constant gyro bias, roll axis", "sim"),
        _p("SIM_GYRO_BIAS_Y", 0.0, -1.0, 1.0, "rad/s", "Constant gyro bias, pitch axis", "sim"),
        _p("SIM_GYRO_BIAS_Z", 0.0, -1.0, 1.0, "rad/s", "Constant gyro bias, yaw axis", "sim"),
        _p("SIM_PEND_LEN", 0.0, 0.0, 2.0, "m",
           "Hung loads swing as pendulums of this length (0 = a rigid force along gravity)", "sim"),
        _p("SIM_PEND_DAMP", 0.5, 0.0, 100.0, "1/s", "Pendulum swing damping (angular deceleration per rad/s)", "sim"),
        _p("SIM_KF_M1", 1.0, 0.5, 1.5, "", "Motor 1 thrust coefficient / nominal k_F (the mixer assumes 1)", "sim"),
        _p("SIM_KF_M2", 1.0, 0.5, 1.5, "", "Motor 2 thrust coefficient / nominal k_F (the mixer assumes 1)", "sim"),
        _p("SIM_KF_M3", 1.0, 0.5, 1.5, "", "Motor 3 thrust coefficient / nominal k_F (the mixer assumes 1)", "sim"),
        _p("SIM_KF_M4", 1.0, 0.5, 1.5, "", "Motor 4 thrust coefficient / nominal k_F (the mixer assumes 1)", "sim"),
        _p("SIM_EFF_M1", 1.0, 0.0, 1.0, "", "Motor 1 efficiency: share of the commanded omega^2 delivered", "sim"),
        _p("SIM_EFF_M2", 1.0, 0.0, 1.0, "", "Motor 2 efficiency: share of the commanded omega^2 delivered", "sim"),
        _p("SIM_EFF_M3", 1.0, 0.0, 1.0, "", "Motor 3 efficiency: share of the commanded omega^2 delivered", "sim"),
        _p("SIM_EFF_M4", 1.0, 0.0, 1.0, "", "Motor 4 efficiency: share of the commanded omega^2 delivered", "sim"),
        # A rig's imperfections (docs/plant.md): defaults reproduce the plant without them exactly
        _p("SIM_ESC_DELAY", 0, 0, 200, "ticks", "ESC and compute delay of the rotor commands (whole 1 ms ticks)", "sim",
           is_int=True),
        _p("SIM_ESC_STEPS", 0, 0, 65535, "", "ESC command levels over [OMEGA_MIN, OMEGA_MAX] (0 = continuous)", "sim",
           is_int=True),
        _p("SIM_MOTOR_SLEW", 0.0, 0.0, 1e7, "rad/s^2", "Rotor speed slew-rate limit (0 = none)", "sim"),
        _p("SIM_MOTOR_TAU_DN", 0.0, 0.0, 1.0, "s", "Rotor spin-down time constant (0 = SIM_MOTOR_TAU)", "sim"),
        _p("SIM_GYRO_QUANT", 0.0, 0.0, 0.1, "rad/s", "Gyro quantisation step, one LSB (0 = none)", "sim"),
        _p("SIM_GYRO_LPF", 0.0, 0.0, 450.0, "Hz", "Gyro 2nd-order Butterworth low-pass cutoff (0 = none)", "sim"),
        _p("SIM_VIB_GYRO", 0.0, 0.0, 1.0, "rad/s", "Gyro vibration per rotor at its rotation frequency", "sim"),
        _p("SIM_CF_GAIN", 0.0, 0.0, 100.0, "1/s",
           "Complementary-filter attitude estimate's gain (0 = truth plus noise)", "sim"),
        # Failure injection (MAV_CMD_INJECT_FAILURE)
        _p("SYS_FAILURE_EN", 0, 0, 1, "", "1 = accept MAV_CMD_INJECT_FAILURE (0 = denied)", "failure", is_int=True),
        # Link emulation in the SITL's endpoint (docs/link.md)
        _p("LINK_LAT_MS", 0.0, 0.0, 2000.0, "ms", "One-way latency added in each direction", "link"),
        _p("LINK_JIT_MS", 0.0, 0.0, 1000.0, "ms", "Std deviation of a further random delay (never negative)", "link"),
        _p("LINK_REORDER", 0, 0, 1, "", "1 = jitter may reorder frames (0 = order kept)", "link", is_int=True),
        _p("LINK_LOSS_PCT", 0.0, 0.0, 100.0, "%", "Frame loss in each direction", "link"),
        _p("LINK_BURST", 1.0, 1.0, 1000.0, "frames",
           "Mean loss-burst length (1 = independent losses; Gilbert-Elliott otherwise)", "link"),
        _p("LINK_BAUD", 0, 0, 100_000_000, "bit/s", "Byte budget at 10 bits a byte (0 = unlimited)", "link",
           is_int=True),
        _p("LINK_QUEUE", 16, 0, 100_000, "frames", "Frames that wait for the budget; beyond, dropped", "link",
           is_int=True),
        _p("LINK_HALF_DUPLEX", 0, 0, 1, "", "1 = both directions share one budget", "link", is_int=True),
        _p("LINK_SEED", 1, 0, 2**24, "", "Seed of the link's loss and delay generator", "link", is_int=True),
    )


def _controller_params(specs: tuple[ControllerSpec, ...]) -> tuple[ParamSpec, ParamSpec]:
    """CTRL_TYPE (range and description follow the registry) and CTRL_PRESET."""
    types = tuple(float(c.ctrl_type) for c in specs)
    contiguous = types == tuple(float(t) for t in range(int(types[0]), int(types[-1]) + 1))
    listing = ", ".join(f"{c.ctrl_type} {c.title}" for c in specs)
    ctrl = ParamSpec("CTRL_TYPE", 2.0 if 2.0 in types else types[0], types[0], types[-1], "",
                     f"Attitude controller: {listing}", True, False, "control",
                     choices=() if contiguous else types)
    with_presets = [c.title for c in specs if any(p.presets for p in c.params)]
    loads = " and ".join(with_presets) if len(with_presets) <= 2 else ", ".join(with_presets)
    preset = _p("CTRL_PRESET", 0, 0, len(PRESET_NAMES) - 1, "",
                f"Baseline gain preset: 0 paper, 1 tuned (setting it loads the preset's {loads} gains)",
                "control", is_int=True)
    return ctrl, preset


def build_table(specs: tuple[ControllerSpec, ...]) -> tuple[ParamSpec, ...]:
    """The whole table for these controllers (ordered by ctrl_type), refusing a clash of names.

    Order: CTRL_TYPE, CTRL_PRESET, the TD, the built-in laws' parameters (RDCDRC,
    CDRC, PID: the order the table always had), failsafe and simulation, then the
    plug-ins' parameters in CTRL_TYPE order. So installing a plug-in never moves the
    index (PARAM_VALUE param_index) of a built-in parameter.
    """
    from protocol.builtin_controllers import BUILTIN_TABLE_ORDER

    if not specs:
        raise ParamError("no controller is registered")
    builtin_names = [c.name for c in BUILTIN_TABLE_ORDER]
    builtins = [c for name in builtin_names for c in specs if c.name == name]
    plugins = [c for c in specs if c.name not in builtin_names]
    table = [*_controller_params(specs), *_core_head()]
    for c in builtins:
        table += c.params
    table += _core_tail()
    for c in plugins:
        table += c.params
    owner: dict[str, str] = {}
    core = {s.name for s in (*_controller_params(specs), *_core_head(), *_core_tail())}
    for c in specs:
        for s in c.params:
            if s.name in core:
                raise ParamError(f"controller {c.name!r} declares {s.name}, a core parameter")
            if s.name in owner:
                raise ParamError(f"controller {c.name!r} declares {s.name}, already declared by {owner[s.name]!r}")
            owner[s.name] = c.name
    return tuple(table)


@functools.cache
def param_specs() -> tuple[ParamSpec, ...]:
    """The table in PARAM_VALUE index order, for every registered controller (built on first use)."""
    from protocol.controllers import controllers

    return build_table(controllers())


@functools.cache
def _by_name() -> Mapping[str, ParamSpec]:
    return {s.name: s for s in param_specs()}


@functools.cache
def _presets() -> Mapping[str, Mapping[str, float]]:
    return {p: {s.name: v for s in param_specs() for n, v in s.presets if n == p} for p in PRESET_NAMES}


@functools.cache
def _controller_names() -> tuple[str, ...]:
    from protocol.controllers import controllers

    return tuple(c.name for c in controllers())


@functools.cache
def _gain_names() -> frozenset[str]:
    from protocol.controllers import controllers

    return frozenset(["CTRL_PRESET", *(s.name for s in _core_head()),
                      *(s.name for c in controllers() for s in c.params)])


def __getattr__(name: str) -> object:
    """PARAM_SPECS, PARAMS, PRESETS and CONTROLLER_NAMES, built from the registry on first use."""
    if name == "PARAM_SPECS":
        return param_specs()
    if name == "PARAMS":
        return _by_name()
    if name == "PRESETS":
        return _presets()
    if name == "CONTROLLER_NAMES":
        # Ordered by CTRL_TYPE; index = CTRL_TYPE while the registered ctrl_types are 0, 1, 2, ...
        # (use controller_name() / controller_index() to be right in every case).
        return _controller_names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


if TYPE_CHECKING:
    PARAM_SPECS: tuple[ParamSpec, ...]
    PARAMS: Mapping[str, ParamSpec]
    PRESETS: Mapping[str, Mapping[str, float]]
    CONTROLLER_NAMES: tuple[str, ...]


def spec(name: str) -> ParamSpec:
    """The spec of `name`, or ParamError naming the unknown parameter."""
    try:
        return _by_name()[name]
    except KeyError:
        raise ParamError(f"unknown parameter {name!r}") from None


def default(name: str) -> float:
    return spec(name).default


def is_gain_param(name: str) -> bool:
    """True for a parameter that changes the controller's gains live (no reset): the TD,
    CTRL_PRESET and every registered controller's own parameters."""
    return name in _gain_names()


def controller_index(name: str) -> int:
    """CTRL_TYPE value of a registered controller name ('pid', 'cdrc', 'rdcdrc', or a plug-in's)."""
    from protocol.controllers import controller

    return controller(name).ctrl_type


def controller_name(ctrl_type: float) -> str:
    """Name of the registered controller with this CTRL_TYPE value (2 and 2.0 both work)."""
    from protocol.controllers import controller

    return controller(ctrl_type).name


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
        self._values: dict[str, float] = {s.name: s.default for s in param_specs()}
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
        return [s.name for s in param_specs()]

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)

    def set(self, name: str, value: float) -> float:
        """Validate and store one value; returns the stored value or raises ParamError."""
        v = spec(name).validate(value)
        trial = dict(self._values)
        trial[name] = v
        if name == "CTRL_PRESET":
            trial.update(_presets()[PRESET_NAMES[int(v)]])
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
                trial.update(_presets()[PRESET_NAMES[int(v)]])
        _check_cross_rules(trial)
        self._values = trial
        self._revision += 1


def _check_cross_rules(values: Mapping[str, float]) -> None:
    if values["TD_H0"] < values["TD_H"]:
        raise ParamError(f"TD_H0: {_fmt(values['TD_H0'])} must be >= TD_H ({_fmt(values['TD_H'])})")
    if values["SIM_OMEGA_MIN"] >= values["SIM_OMEGA_MAX"]:
        raise ParamError("SIM_OMEGA_MIN must be below SIM_OMEGA_MAX")
