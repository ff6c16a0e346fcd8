"""The ground station's events (`/gcs/events`): one dataclass per kind. Pure, no I/O.

Every event has a `kind` (a class constant, the JSON field `kind`), a human `text`
and typed fields. The recorder writes `to_json(event)`; readers get typed events back
with `from_json(obj)`, which refuses an unknown kind or a missing field rather than
guessing. `events_json_schema()` is generated from the dataclasses, so the schema in a
recording is always the one the code writes (docs/architecture.md, "Logs").

Times: `time_boot_ms` is the vehicle's clock (ms since it booted); `gcs_time_boot_ms`
the ground station's streamer clock; the record's `log_time` is wall time.
"""

from __future__ import annotations

import dataclasses
import math
import types
from dataclasses import dataclass
from typing import Any, ClassVar, Union, get_args, get_origin, get_type_hints

#: how a non-finite float is written in JSON (the same strings as the recorder's MAVLink fields)
NON_FINITE_NAMES: dict[str, str] = {"nan": "NaN", "inf": "Infinity", "-inf": "-Infinity"}


class EventDecodeError(ValueError):
    """A `/gcs/events` record that is not one of the kinds below, or lacks a field."""


@dataclass(frozen=True, slots=True)
class GcsEventBase:
    """Fields every event has."""

    kind: ClassVar[str] = ""
    text: str


# ---- link ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class VehicleFound(GcsEventBase):
    kind: ClassVar[str] = "vehicle_found"
    sysid: int = 0
    compid: int = 0
    autopilot: int = 0
    vehicle_type: int = 0


@dataclass(frozen=True, slots=True)
class LinkLost(GcsEventBase):
    kind: ClassVar[str] = "link_lost"
    silence_s: float = 0.0


@dataclass(frozen=True, slots=True)
class LinkRegained(GcsEventBase):
    kind: ClassVar[str] = "link_regained"
    lost_count: int = 0


@dataclass(frozen=True, slots=True)
class VehicleLost(GcsEventBase):
    """The vehicle stopped answering during a flight: no frame from it for the vehicle timeout, or
    its process (the embedded SITL) exited. The flight is ended there, not complete."""

    kind: ClassVar[str] = "vehicle_lost"
    silence_s: float = 0.0
    #: why: "no frame for 15 s", "the SITL process was killed by signal 9 (SIGKILL)", ...
    reason: str = ""


@dataclass(frozen=True, slots=True)
class LinkFault(GcsEventBase):
    """A send or receive failure of the ground station's own socket, or a lockstep resend."""

    kind: ClassVar[str] = "link_fault"


@dataclass(frozen=True, slots=True)
class StatusText(GcsEventBase):
    """A STATUSTEXT from the vehicle, reassembled; `text` is the vehicle's words, made safe."""

    kind: ClassVar[str] = "statustext"
    severity: int = 6


@dataclass(frozen=True, slots=True)
class FailsafeChanged(GcsEventBase):
    """The vehicle's failsafe state, from HEARTBEAT system_status and SYS_STATUS health bits."""

    kind: ClassVar[str] = "failsafe"
    active: bool = False
    #: the cause names, e.g. ("setpoint_timeout",); empty when cleared
    causes: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class LinkStats(GcsEventBase):
    """The link as it is, once a second while the vehicle is heard (gcs.link.LinkView; docs/link-gcs.md):
    the setpoints as the vehicle received them (its DEBUG_VECT SPRX), the telemetry bundles received
    and lost on the 66 ms cadence of the vehicle clock, the latency (TIMESYNC round trip / 2)."""

    kind: ClassVar[str] = "link_stats"
    #: setpoints the vehicle accepted in its last second (Hz, vehicle clock)
    vehicle_sp_rate_hz: float | None = None
    #: age of the vehicle's last accepted setpoint when it sent the bundle (ms, vehicle clock)
    vehicle_sp_age_ms: float | None = None
    #: setpoints the vehicle refused so far
    vehicle_sp_refused: int | None = None
    #: bundles received per second of vehicle time, over the last 2 s of it
    telemetry_rate_hz: float | None = None
    #: bundles missing from the 66 ms cadence over the last 2 s of vehicle time (%)
    telemetry_loss_pct: float | None = None
    telemetry_bundles: int = 0  #: bundles received since the link started
    telemetry_lost: int = 0  #: bundles missing from the cadence since the link started
    #: one-way latency, TIMESYNC round trip / 2 (median of the last 5, one a second), ms
    latency_ms: float | None = None
    #: the vehicle's frames missing from its sequence numbers since the link started (%)
    frame_loss_pct: float = 0.0
    #: the vehicle time of the latest SPRX (ms)
    time_boot_ms: int | None = None


# ---- parameters and commands --------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ParamChanged(GcsEventBase):
    """A PARAM_SET the vehicle accepted (by a user or a script, not by a scenario's preset)."""

    kind: ClassVar[str] = "param_set"
    name: str = ""
    value: float = 0.0


@dataclass(frozen=True, slots=True)
class ParamRefused(GcsEventBase):
    kind: ClassVar[str] = "param_refused"
    name: str = ""
    requested: float = 0.0
    #: the value the vehicle kept (None: it did not answer)
    value: float | None = None
    reason: str = ""
    timed_out: bool = False


@dataclass(frozen=True, slots=True)
class ManualCommand(GcsEventBase):
    """A simulation command a user sent by hand (load, gust, clear, reset), not from a scenario."""

    kind: ClassVar[str] = "manual_command"
    command: int = 0
    params: tuple[float, ...] = ()
    accepted: bool = False
    time_boot_ms: int | None = None


@dataclass(frozen=True, slots=True)
class CommandFailed(GcsEventBase):
    kind: ClassVar[str] = "command_failed"
    command: int = 0
    result: int | None = None
    #: the scenario event kind when the command came from a scenario
    event: str | None = None
    at_s: float | None = None


# ---- flights ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Armed(GcsEventBase):
    kind: ClassVar[str] = "arm"
    time_boot_ms: int = 0
    gcs_time_boot_ms: int = 0
    lockstep: bool = False
    prearm_setpoints: int = 0
    #: True in real time, where the vehicle's arming time is estimated from TIMESYNC
    vehicle_time_estimated: bool = False


@dataclass(frozen=True, slots=True)
class Disarmed(GcsEventBase):
    kind: ClassVar[str] = "disarm"
    time_boot_ms: int | None = None
    gcs_time_boot_ms: int = 0


@dataclass(frozen=True, slots=True)
class ScenarioStarted(GcsEventBase):
    kind: ClassVar[str] = "scenario_start"
    scenario: str = ""
    title: str = ""
    source: str = ""
    duration_s: float = 0.0
    n_ticks: int = 0
    arm_time_boot_ms: int = 0
    lockstep: bool = False
    thrust_norm: float = 0.0
    controller: str = ""
    preset: str = ""
    seed: int | None = None
    #: the scenario file's text, so a report can rebuild the reference exactly
    scenario_toml: str = ""


@dataclass(frozen=True, slots=True)
class ScenarioEventSent(GcsEventBase):
    kind: ClassVar[str] = "scenario_event"
    event: str = ""
    at_s: float = 0.0
    time_boot_ms: int = 0
    command: int = 0
    params: tuple[float, ...] = ()
    result: int | None = None
    accepted: bool = True


@dataclass(frozen=True, slots=True)
class ScenarioEnded(GcsEventBase):
    kind: ClassVar[str] = "scenario_end"
    scenario: str = ""
    ok: bool = True
    time_boot_ms: int = 0
    arm_time_boot_ms: int = 0
    scenario_time_s: float = 0.0
    error: str | None = None


# ---- the recorder -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RecorderError(GcsEventBase):
    kind: ClassVar[str] = "recorder_error"
    path: str = ""


GcsEvent = (
    VehicleFound | LinkLost | LinkRegained | VehicleLost | LinkFault | StatusText | FailsafeChanged | LinkStats
    | ParamChanged | ParamRefused | ManualCommand | CommandFailed
    | Armed | Disarmed | ScenarioStarted | ScenarioEventSent | ScenarioEnded | RecorderError
)

EVENT_TYPES: tuple[type[GcsEventBase], ...] = get_args(GcsEvent)


def event_types_by_kind() -> dict[str, type[GcsEventBase]]:
    """kind -> class, for every event kind."""
    return {cls.kind: cls for cls in EVENT_TYPES}


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return NON_FINITE_NAMES["nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")]
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    return value


def to_json(event: GcsEventBase) -> dict[str, Any]:
    """The JSON object written to /gcs/events: {"kind": ..., "text": ..., fields...}.

    A non-finite float is written as the string "NaN", "Infinity" or "-Infinity", as the
    recorder writes MAVLink fields (docs/architecture.md, "The logs"); None as null.
    """
    out: dict[str, Any] = {"kind": event.kind}
    for f in dataclasses.fields(event):
        out[f.name] = _jsonable(getattr(event, f.name))
    return out


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(a, value, where)
            except EventDecodeError:
                continue
        raise EventDecodeError(f"{where}: {value!r} does not fit {tp}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise EventDecodeError(f"{where}: expected a list, got {value!r}")
        (elem,) = get_args(tp)[:1]
        return tuple(_coerce(elem, v, where) for v in value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise EventDecodeError(f"{where}: expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise EventDecodeError(f"{where}: expected an integer, got {value!r}")
    if tp is float:
        if value is None or value == "NaN":
            return math.nan
        if value == "Infinity":
            return math.inf
        if value == "-Infinity":
            return -math.inf
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise EventDecodeError(f"{where}: expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise EventDecodeError(f"{where}: expected a string, got {value!r}")
    raise EventDecodeError(f"{where}: unsupported type {tp}")  # pragma: no cover - a new field type


def from_json(obj: Any) -> GcsEventBase:
    """A typed event from a /gcs/events JSON object; EventDecodeError if it is not one."""
    if not isinstance(obj, dict):
        raise EventDecodeError(f"an event is a JSON object, got {type(obj).__name__}")
    kind = obj.get("kind")
    cls = event_types_by_kind().get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise EventDecodeError(f"unknown event kind {kind!r}")
    hints = get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in obj:
            kwargs[f.name] = _coerce(hints[f.name], obj[f.name], f"{kind}.{f.name}")
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise EventDecodeError(f"{kind}: field {f.name!r} missing")
    return cls(**kwargs)


def _base_schema(tp: Any) -> dict[str, Any]:
    """A field's schema in the plain form Foxglove's JSON Schema reader takes: one `type`,
    no `anyOf`/`oneOf`/type lists. An optional field's null and a float's non-finite
    strings are allowed by the convention above, stated in the keywords `nullable` and
    `nonFinite` (annotations, which validators ignore)."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        out = _base_schema(args[0])
        out["nullable"] = True
        return out
    if origin is tuple:
        return {"type": "array", "items": _base_schema(get_args(tp)[0])}
    if tp is float:
        return {"type": "number", "nonFinite": list(NON_FINITE_NAMES.values())}
    return {"type": {bool: "boolean", int: "integer", str: "string"}[tp]}


def event_json_schema(cls: type[GcsEventBase]) -> dict[str, Any]:
    """The JSON Schema of one event kind alone, generated from its dataclass."""
    hints = get_type_hints(cls)
    props: dict[str, Any] = {"kind": {"type": "string", "const": cls.kind}}
    required = ["kind"]
    for f in dataclasses.fields(cls):
        props[f.name] = _base_schema(hints[f.name])
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
    return {"type": "object", "title": cls.__name__, "description": (cls.__doc__ or "").strip(),
            "properties": props, "required": required}


def events_json_schema() -> dict[str, Any]:
    """The JSON Schema of a /gcs/events message, generated from the dataclasses.

    One flat object (Foxglove and PlotJuggler take no `oneOf` at the top): `kind` names
    the event; `properties` holds every field of every kind (a field name has one type
    across kinds, checked here); `description` lists which fields each kind has.
    """
    props: dict[str, Any] = {"kind": {"type": "string", "enum": [c.kind for c in EVENT_TYPES]},
                             "text": {"type": "string"}}
    lines = []
    for cls in EVENT_TYPES:
        one = event_json_schema(cls)
        names = [n for n in one["properties"] if n not in ("kind", "text")]
        lines.append(f"{cls.kind}: {', '.join(names) if names else '(text only)'}")
        for name in names:
            field_schema = one["properties"][name]
            known = props.get(name)
            if known is not None and known.get("type") != field_schema.get("type"):
                raise TypeError(f"event field {name!r} has two types: {known} and {field_schema}")
            if known is None or field_schema.get("nullable"):
                props[name] = field_schema
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "gcs.events",
            "type": "object", "description": "One ground-station event; fields by kind:\n" + "\n".join(lines),
            "properties": props, "required": ["kind", "text"]}
