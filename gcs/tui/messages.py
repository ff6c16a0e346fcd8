"""What reaches the UI: Textual messages posted by the engine adapter and the replay workers.

All of them may be posted from any thread (Textual's post_message is thread-safe).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from textual.message import Message

from gcs.tui.telemetry import Sample


@dataclass(frozen=True, slots=True)
class StatusSnapshot:
    """The status bar's figures. None = not known yet. Rates Hz, times ms, sizes bytes."""

    link: str = "no link"  #: "no link", "connecting", "ok", "lost", "replay"
    connection: str = ""
    mode: str = ""  #: "realtime", "lockstep", "replay"
    armed: bool | None = None
    controller: str | None = None  #: pid, cdrc, rdcdrc
    preset: str | None = None  #: paper, tuned
    failsafe: str = ""  #: "" when none is active
    setpoint_rate_hz: float | None = None
    telemetry_rate_hz: float | None = None
    rtt_ms: float | None = None
    loss_pct: float | None = None
    last_rx_age_s: float | None = None
    recording: str = ""  #: file name, "" when not recording
    recording_bytes: int = 0
    recording_s: float = 0.0
    recording_error: str = ""
    scenario: str = ""  #: name of the scenario in flight
    scenario_time_s: float | None = None
    scenario_duration_s: float | None = None
    scenario_state: str = ""
    reference_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vehicle_time_s: float | None = None


class TelemetryBatch(Message):
    """Telemetry samples for the plots (live from the link or from a replayed recording)."""

    ARGS = ("samples", "origin", "reset")  #: constructor arguments, in order (the engine's child process sends them)

    def __init__(self, samples: list[Sample], origin: str = "live", reset: bool = False) -> None:
        super().__init__()
        self.samples = samples
        self.origin = origin
        self.reset = reset  #: replay: clear the plots first (a seek)


class VehicleText(Message):
    """A STATUSTEXT from the vehicle (or a recorded one during replay)."""

    ARGS = ("severity", "text", "wall_ns", "origin")  #: constructor arguments, in order (the engine's child process sends them)

    def __init__(self, severity: int, text: str, wall_ns: int = 0, origin: str = "live") -> None:
        super().__init__()
        self.severity = severity
        self.text = text
        self.wall_ns = wall_ns
        self.origin = origin


class LinkNotice(Message):
    """Something the ground station itself says: link events, command results, errors.

    level: "info", "warning", "error".
    """

    ARGS = ("text", "level", "kind", "wall_ns")  #: constructor arguments, in order (the engine's child process sends them)

    def __init__(self, text: str, level: str = "info", kind: str = "", wall_ns: int = 0) -> None:
        super().__init__()
        self.text = text
        self.level = level
        self.kind = kind
        self.wall_ns = wall_ns


class StatusUpdate(Message):
    """A fresh StatusSnapshot (the adapter posts one a few times a second)."""

    ARGS = ("status",)  #: constructor arguments, in order (the engine's child process sends them)

    def __init__(self, status: StatusSnapshot) -> None:
        super().__init__()
        self.status = status


class ParamValue(Message):
    """A PARAM_VALUE: the vehicle's value of one parameter."""

    ARGS = ("name", "value")  #: constructor arguments, in order (the engine's child process sends them)

    def __init__(self, name: str, value: float) -> None:
        super().__init__()
        self.name = name
        self.value = value


@dataclass(frozen=True, slots=True)
class ParamOutcome:
    name: str
    requested: float
    value: float | None
    accepted: bool
    reason: str = ""


class ParamSetDone(Message):
    """The vehicle's answer to a PARAM_SET (accepted, or refused with its reason)."""

    ARGS = ("outcome",)  #: constructor arguments, in order (the engine's child process sends them)

    def __init__(self, outcome: ParamOutcome) -> None:
        super().__init__()
        self.outcome = outcome


class CommandDone(Message):
    """The outcome of a command the user gave (arm, disturbance, scenario start...)."""

    ARGS = ("label", "accepted", "text")  #: constructor arguments, in order (the engine's child process sends them)

    def __init__(self, label: str, accepted: bool, text: str) -> None:
        super().__init__()
        self.label = label
        self.accepted = accepted
        self.text = text


@dataclass(frozen=True, slots=True)
class ScenarioResult:
    """A finished scenario flight: error figures (protocol.metrics.ErrorStats) and where it came from."""

    scenario: str
    title: str
    controller: str
    preset: str
    ok: bool
    stats: Any  # protocol.metrics.ErrorStats | None
    paper: dict = field(default_factory=dict)  #: controller -> (roll, pitch, yaw) deg
    paper_table: str = ""
    error: str = ""
    recording: str = ""


class ScenarioFinished(Message):
    ARGS = ("result",)  #: constructor arguments, in order (the engine's child process sends them)

    def __init__(self, result: ScenarioResult) -> None:
        super().__init__()
        self.result = result


def to_wire(msg: Message) -> tuple[str, tuple]:
    """A message as (class name, constructor arguments): picklable, for the engine's child process."""
    return type(msg).__name__, tuple(getattr(msg, a) for a in type(msg).ARGS)


def from_wire(item: tuple[str, tuple]) -> Message:
    name, args = item
    cls = WIRE_TYPES[name]
    return cls(*args)


WIRE_TYPES = {c.__name__: c for c in (TelemetryBatch, VehicleText, LinkNotice, StatusUpdate, ParamValue, ParamSetDone,
                                      CommandDone, ScenarioFinished)}
