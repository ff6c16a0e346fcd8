"""The scenario model: time-stamped setpoint segments and disturbance, failure and link
events as data, with the vehicle's limits of their values. Pure; protocol.scenario parses
a scenario file into it, protocol.scenario_text writes one back (docs/scenarios.md).

Segments and events are tagged types, one dataclass per kind (`StepSegment`, ...,
`LoadEvent`, ...), each with a class-level `kind`. What an event means is defined once,
by `Event.actions()`: what the ground station sends and the SITL acts on, in order, each a
`CommandAction` (COMMAND_LONG id, params 1-7) or a `ParamAction` (PARAM_SET); the offline
runner sends the same frames through the same link handler (docs/architecture.md, "The
link"). A disturbance event is one command (`Event.command()`: load -> 31010, ...); a
failure event is PARAM_SET SYS_FAILURE_EN = 1 then MAV_CMD_INJECT_FAILURE (420); a link
event is one PARAM_SET per LINK_* value (docs/scenarios.md, "Failures and the link").

Scenario time runs on the vehicle's 1 ms control grid from arming (`TICK_NS`,
`tick_time_s`, `event_tick`).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

from pymavlink.dialects.v20 import common as mav

from protocol.link import CMD_SIM_GUST, CMD_SIM_LOAD, CMD_SIM_RESET
from protocol.params import param_specs

AXES = ("roll", "pitch", "yaw")
SEGMENT_KINDS = ("step", "ramp", "sine", "csv")
EVENT_KINDS = ("load", "gust", "clear", "reset", "failure", "link")

#: A failure event's unit names -> MAVLink FAILURE_UNIT, and the FAILURE_TYPE names each unit takes.
FAILURE_UNITS: dict[str, int] = {"motor": mav.FAILURE_UNIT_SYSTEM_MOTOR, "gyro": mav.FAILURE_UNIT_SENSOR_GYRO}
FAILURE_TYPES: dict[str, int] = {
    "ok": mav.FAILURE_TYPE_OK, "off": mav.FAILURE_TYPE_OFF, "wrong": mav.FAILURE_TYPE_WRONG,
    "stuck": mav.FAILURE_TYPE_STUCK, "garbage": mav.FAILURE_TYPE_GARBAGE, "delayed": mav.FAILURE_TYPE_DELAYED,
}
FAILURE_UNIT_TYPES: dict[str, tuple[str, ...]] = {"motor": ("ok", "off", "wrong"),
                                                  "gyro": ("ok", "stuck", "garbage", "delayed")}
#: the highest instance of each unit (0 = all): the vehicle's motors and gyros
#: (sitl/vehicle/failures.py reads them from here)
FAILURE_INSTANCES: dict[str, int] = {"motor": 4, "gyro": 1}
#: the parameter a failure event sets first (the vehicle denies injection while it is 0)
FAILURE_ENABLE_PARAM = "SYS_FAILURE_EN"

#: Default decay of a gust, s (also what the SITL uses for a 31011 whose param 3 is 0).
DEFAULT_GUST_DECAY_S = 2.0

#: The vehicle's limits of the simulation commands, the one place both the SITL's link handler
#: (which refuses a 31010 / 31011 beyond them) and the scenario file check read (a 1e30 kg load
#: is finite, but no rig's; docs/scenarios.md gives each range): load mass kg, lever arm |x|, |y|
#: m, body torque |component| N m, load duration s, gust peak N, gust decay s.
MAX_LOAD_KG = 10.0
MAX_LOAD_ARM_M = 2.0
MAX_LOAD_TORQUE_NM = 10.0
MAX_DURATION_S = 86_400.0
MAX_GUST_N = 50.0
MAX_GUST_DECAY_S = 600.0

Params7 = tuple[float, float, float, float, float, float, float]
_NO_PARAMS: Params7 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class ScenarioError(ValueError):
    """A scenario that cannot be played; the message names the file, line and field."""


# --- setpoint segments ------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class StepSegment:
    """A constant value_rad on one axis (0 roll, 1 pitch, 2 yaw) for start_s < t <= end_s."""

    kind: ClassVar[str] = "step"
    axis: int
    start_s: float
    end_s: float
    value_rad: float

    def value(self, t_s: float) -> float:
        return self.value_rad if self.start_s < t_s <= self.end_s else 0.0


@dataclass(frozen=True, slots=True)
class RampSegment:
    """A straight line from from_rad at start_s to to_rad at end_s."""

    kind: ClassVar[str] = "ramp"
    axis: int
    start_s: float
    end_s: float
    from_rad: float
    to_rad: float

    def value(self, t_s: float) -> float:
        if not (self.start_s < t_s <= self.end_s):
            return 0.0
        return self.from_rad + (self.to_rad - self.from_rad) * (t_s - self.start_s) / (self.end_s - self.start_s)


@dataclass(frozen=True, slots=True)
class SineSegment:
    """amplitude_rad * sin(2 pi freq_hz (t - start_s) + phase_rad)."""

    kind: ClassVar[str] = "sine"
    axis: int
    start_s: float
    end_s: float
    amplitude_rad: float
    freq_hz: float
    phase_rad: float = 0.0

    def value(self, t_s: float) -> float:
        if not (self.start_s < t_s <= self.end_s):
            return 0.0
        return self.amplitude_rad * math.sin(2 * math.pi * self.freq_hz * (t_s - self.start_s) + self.phase_rad)


@dataclass(frozen=True, slots=True)
class CsvSegment:
    """Piecewise linear through samples (t_s relative to start_s, value_rad), held at the ends."""

    kind: ClassVar[str] = "csv"
    axis: int
    start_s: float
    end_s: float
    t_s: tuple[float, ...]
    value_rad: tuple[float, ...]

    def value(self, t_s: float) -> float:
        if not (self.start_s < t_s <= self.end_s):
            return 0.0
        rel = t_s - self.start_s
        ts, vs = self.t_s, self.value_rad
        i = bisect.bisect_right(ts, rel)
        if i == 0:
            return vs[0]
        if i >= len(ts):
            return vs[-1]
        f = (rel - ts[i - 1]) / (ts[i] - ts[i - 1])
        return vs[i - 1] + f * (vs[i] - vs[i - 1])


Segment = StepSegment | RampSegment | SineSegment | CsvSegment


# --- events -----------------------------------------------------------------------------------


class _EventMeta(type):
    """Lets the legacy call `Event(at_s, kind, **fields)` build the tagged event of that kind.

    Kept while callers move to the tagged classes (`LoadEvent(at_s, mass_kg=...)`); the
    tagged classes themselves are built as usual.
    """

    def __call__(cls, *args: Any, **kwargs: Any) -> Any:
        if cls is Event:
            if len(args) < 2 and "kind" not in kwargs:
                raise TypeError("Event(at_s, kind, **fields): give the kind, or build LoadEvent, GustEvent, ...")
            kind = kwargs.pop("kind") if "kind" in kwargs else args[1]
            at_s = kwargs.pop("at_s") if "at_s" in kwargs else args[0]
            try:
                sub = EVENT_TYPES[kind]
            except KeyError:
                raise ValueError(f"unknown event kind {kind!r}; valid: {', '.join(EVENT_KINDS)}") from None
            return sub(at_s, *args[2:], **kwargs)  # type: ignore[call-arg]
        return super().__call__(*args, **kwargs)


@dataclass(frozen=True, slots=True)
class CommandAction:
    """A COMMAND_LONG an event sends: command id and params 1-7."""

    command: int
    params: Params7


@dataclass(frozen=True, slots=True)
class ParamAction:
    """A PARAM_SET an event sends: a parameter of the table and its value."""

    name: str
    value: float


EventAction = CommandAction | ParamAction


class Event(metaclass=_EventMeta):
    """An event at scenario time at_s (s since arming); one subclass per kind.

    `actions()` is what the event means: the frames (commands, parameter sets) that make the
    vehicle do it, in order. The ground station sends them at the event's tick, and so does
    the offline runner, through the same link handler. `command()` is the one command of a
    disturbance or failure event.
    """

    __slots__ = ()
    kind: ClassVar[str]
    at_s: float

    def command(self) -> tuple[int, Params7]:
        raise NotImplementedError

    def actions(self) -> tuple[EventAction, ...]:
        cid, params = self.command()
        return (CommandAction(cid, params),)



@dataclass(frozen=True, slots=True)
class LoadEvent(Event):
    """Hang mass_kg at body (x_m, y_m), acting along gravity, and/or apply a body torque (N m),
    for duration_s (0 = until cleared). Loads add up."""

    kind: ClassVar[str] = "load"
    at_s: float
    mass_kg: float = 0.0
    x_m: float = 0.0
    y_m: float = 0.0
    duration_s: float = 0.0
    torque_Nm: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def command(self) -> tuple[int, Params7]:
        t = self.torque_Nm
        return CMD_SIM_LOAD, (self.mass_kg, self.x_m, self.y_m, self.duration_s, t[0], t[1], t[2])


@dataclass(frozen=True, slots=True)
class GustEvent(Event):
    """Fire the air jets: peak1_N, peak2_N upward under rotors 1 and 2, decaying over decay_s."""

    kind: ClassVar[str] = "gust"
    at_s: float
    peak1_N: float
    peak2_N: float
    decay_s: float = DEFAULT_GUST_DECAY_S

    def command(self) -> tuple[int, Params7]:
        return CMD_SIM_GUST, (self.peak1_N, self.peak2_N, self.decay_s, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class ClearEvent(Event):
    """Remove every load and gust (a 31010 with every parameter zero)."""

    kind: ClassVar[str] = "clear"
    at_s: float

    def command(self) -> tuple[int, Params7]:
        return CMD_SIM_LOAD, _NO_PARAMS


@dataclass(frozen=True, slots=True)
class ResetEvent(Event):
    """Reset the vehicle: level, at rest, controller states zeroed, loads cleared; stays armed."""

    kind: ClassVar[str] = "reset"
    at_s: float

    def command(self) -> tuple[int, Params7]:
        return CMD_SIM_RESET, _NO_PARAMS


@dataclass(frozen=True, slots=True)
class FailureEvent(Event):
    """Inject (or clear, type "ok") a failure: unit "motor" (instances 1-4) with type ok, off
    (no thrust) or wrong (half thrust), or unit "gyro" (instance 1) with ok, stuck, garbage (ten
    times the noise) or delayed (20 ms late); instance 0 = all. Sent as PARAM_SET SYS_FAILURE_EN
    = 1, then MAV_CMD_INJECT_FAILURE (docs/failures.md)."""

    kind: ClassVar[str] = "failure"
    at_s: float
    unit: str = "motor"
    type: str = "ok"
    instance: int = 0

    def __post_init__(self) -> None:
        if self.unit not in FAILURE_UNITS:
            raise ValueError(f"failure unit {self.unit!r} is not one of {', '.join(FAILURE_UNITS)}")
        if self.type not in FAILURE_UNIT_TYPES[self.unit]:
            raise ValueError(f"failure type {self.type!r} of a {self.unit} is not one of "
                             f"{', '.join(FAILURE_UNIT_TYPES[self.unit])}")
        top = FAILURE_INSTANCES[self.unit]
        if isinstance(self.instance, bool) or not isinstance(self.instance, int) or not 0 <= self.instance <= top:
            raise ValueError(f"failure instance {self.instance!r} of a {self.unit} must be 0 (all) to {top}")

    def command(self) -> tuple[int, Params7]:
        return mav.MAV_CMD_INJECT_FAILURE, (float(FAILURE_UNITS[self.unit]), float(FAILURE_TYPES[self.type]),
                                            float(self.instance), 0.0, 0.0, 0.0, 0.0)

    def actions(self) -> tuple[EventAction, ...]:
        cid, params = self.command()
        return (ParamAction(FAILURE_ENABLE_PARAM, 1.0), CommandAction(cid, params))


@dataclass(frozen=True, slots=True)
class LinkEvent(Event):
    """Change the emulated radio link: LINK_* parameter values (a named profile's, then the ones
    given), sent as one PARAM_SET each, in the parameter table's order."""

    kind: ClassVar[str] = "link"
    at_s: float
    #: (name, value) of every LINK_* parameter set, in the table's order
    values: tuple[tuple[str, float], ...] = ()
    #: the profile the values started from ("" = none)
    profile: str = ""

    def command(self) -> tuple[int, Params7]:
        raise TypeError("a link event is PARAM_SETs, not a command: use actions()")

    def actions(self) -> tuple[EventAction, ...]:
        return tuple(ParamAction(name, value) for name, value in self.values)


#: kind -> event class
EVENT_TYPES: dict[str, type[Event]] = {c.kind: c for c in (LoadEvent, GustEvent, ClearEvent, ResetEvent,
                                                             FailureEvent, LinkEvent)}


def link_param_names() -> tuple[str, ...]:
    """The LINK_* parameters of the table, in its order."""
    return tuple(s.name for s in param_specs() if s.name.startswith("LINK_"))


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    title: str
    duration_s: float
    segments: tuple[Segment, ...]
    events: tuple[Event, ...]
    paper_table: str = ""
    #: controller name -> (roll, pitch, yaw) max |error| in degrees, as printed in the paper
    paper_max_error_deg: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    source: str = "<text>"

    def reference_rad(self, t_s: float) -> tuple[float, float, float]:
        """The (roll, pitch, yaw) reference at scenario time t_s, radians."""
        out = [0.0, 0.0, 0.0]
        for seg in self.segments:
            out[seg.axis] += seg.value(t_s)
        return out[0], out[1], out[2]

    @property
    def n_ticks(self) -> int:
        """Control ticks (1 ms) from arming to the scenario's end."""
        return int(round(self.duration_s * 1e9 / TICK_NS))

    @property
    def step_reference(self) -> bool:
        """The reference is made of steps only (settling time and overshoot apply)."""
        return bool(self.segments) and all(isinstance(s, StepSegment) for s in self.segments)



#: Scenario time runs on the vehicle's 1 ms control grid, counted from arming.
TICK_NS = 1_000_000


def tick_time_s(tick: int) -> float:
    """Scenario time (s) of control tick `tick` since arming; exact for whole milliseconds.

    The offline runner and the ground station both sample the reference with this, so
    a step at 10.0 s switches on the same tick on both sides.
    """
    return tick * TICK_NS / 1e9


def event_tick(event: Event) -> int:
    """The control tick (1 ms, since arming) at which an event applies: its command is
    acted on after tick event_tick - 1 and before tick event_tick."""
    return int(round(event.at_s * 1e9 / TICK_NS))
