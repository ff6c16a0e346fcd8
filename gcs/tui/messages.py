"""What reaches the UI: Textual messages posted by the engine (gcs.tui.engine) and the replay workers.

All of them may be posted from any thread (Textual's post_message is thread-safe). Each
message class lists its constructor arguments in `ARGS`, so `to_wire`/`from_wire` carry
it across the engine's process boundary as a picklable tuple.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from textual.message import Message

from gcs.tui.telemetry import Sample
from protocol.results import FlightMetrics


class WireMessage(Message):
    """A message that can cross to and from the engine's process: ARGS names its constructor arguments."""

    ARGS: ClassVar[tuple[str, ...]] = ()


@dataclass(frozen=True, slots=True)
class StatusSnapshot:
    """The status bar's figures. None = not known yet. Rates Hz, times ms, sizes bytes."""

    link: str = "no link"  #: "no link", "connecting", "ok", "lost", "replay"
    connection: str = ""
    mode: str = ""  #: "realtime", "lockstep", "replay"
    armed: bool | None = None
    controller: str | None = None  #: pid, cdrc, rdcdrc
    preset: str | None = None  #: paper, tuned
    #: the vehicle's active failsafe causes (protocol.vehicle_state.FAILSAFE_BITS names); empty: none
    failsafe_causes: tuple[str, ...] = ()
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
    #: the link's own words for its state (gcs.link LinkHealth.state_text), e.g. "waiting for a
    #: vehicle on udpout:127.0.0.1:14560 (no HEARTBEAT for 12 s)"
    link_text: str = ""
    bad_frames: int = 0  #: pieces on the link that were not frames (gcs.link.LinkCounters)
    nonfinite_frames: int = 0  #: the vehicle's frames with NaN/inf fields
    other_systems: int = 0  #: other systems heard on the link (ignored)
    #: the link as it is (gcs.link.LinkView; docs/link-gcs.md): setpoints the vehicle accepted in
    #: its last second and the age of the last one when it sent its bundle (its own DEBUG_VECT SPRX)
    vehicle_sp_rate_hz: float | None = None
    vehicle_sp_age_ms: float | None = None
    vehicle_sp_refused: int = 0
    #: bundles received per second of vehicle time and missing from the 66 ms cadence (last ~2 s)
    vehicle_tm_rate_hz: float | None = None
    tm_loss_pct: float | None = None
    #: one-way latency, TIMESYNC round trip / 2
    latency_ms: float | None = None


class TelemetryBatch(WireMessage):
    """Telemetry samples for the plots (live from the link or from a replayed recording)."""

    ARGS = ("samples", "origin", "reset")  #: constructor arguments, in order (to_wire)

    def __init__(self, samples: list[Sample], origin: str = "live", reset: bool = False) -> None:
        super().__init__()
        self.samples = samples
        self.origin = origin
        self.reset = reset  #: replay: clear the plots first (a seek)


class VehicleText(WireMessage):
    """A STATUSTEXT from the vehicle (or a recorded one during replay)."""

    ARGS = ("severity", "text", "wall_ns", "origin")  #: constructor arguments, in order (to_wire)

    def __init__(self, severity: int, text: str, wall_ns: int = 0, origin: str = "live") -> None:
        super().__init__()
        self.severity = severity
        self.text = text
        self.wall_ns = wall_ns
        self.origin = origin


class LinkNotice(WireMessage):
    """Something the ground station itself says: link events, command results, errors.

    level: "info", "warning", "error".
    """

    ARGS = ("text", "level", "kind", "wall_ns")  #: constructor arguments, in order (to_wire)

    def __init__(self, text: str, level: str = "info", kind: str = "", wall_ns: int = 0) -> None:
        super().__init__()
        self.text = text
        self.level = level
        self.kind = kind
        self.wall_ns = wall_ns


class StatusUpdate(WireMessage):
    """A fresh StatusSnapshot (the adapter posts one a few times a second)."""

    ARGS = ("status",)  #: constructor arguments, in order (to_wire)

    def __init__(self, status: StatusSnapshot) -> None:
        super().__init__()
        self.status = status


class ParamValue(WireMessage):
    """A PARAM_VALUE: the vehicle's value of one parameter."""

    ARGS = ("name", "value")  #: constructor arguments, in order (to_wire)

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


class ParamSetDone(WireMessage):
    """The vehicle's answer to a PARAM_SET (accepted, or refused with its reason)."""

    ARGS = ("outcome",)  #: constructor arguments, in order (to_wire)

    def __init__(self, outcome: ParamOutcome) -> None:
        super().__init__()
        self.outcome = outcome


class CommandDone(WireMessage):
    """The outcome of a command the user gave (arm, disturbance, scenario start...)."""

    ARGS = ("label", "accepted", "text")  #: constructor arguments, in order (to_wire)

    def __init__(self, label: str, accepted: bool, text: str) -> None:
        super().__init__()
        self.label = label
        self.accepted = accepted
        self.text = text


@dataclass(frozen=True, slots=True)
class ScenarioResult:
    """A finished scenario flight: its metrics (protocol.results.flight_metrics; None: no samples)
    and where it came from."""

    scenario: str
    title: str
    controller: str
    preset: str
    ok: bool
    metrics: FlightMetrics | None
    #: controller -> (roll, pitch, yaw) max |error| deg, as printed in the paper
    paper: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    paper_table: str = ""
    error: str = ""
    recording: str = ""
    #: what was added by hand while the scenario flew (a weight, a gust, a parameter change: the
    #: session's ManualCommand and ParamChanged events), in words; empty: the scenario alone
    manual: tuple[str, ...] = ()

    @property
    def by_hand(self) -> bool:
        """Whether something was added by hand during the flight (its figures are not the scenario's alone)."""
        return bool(self.manual)


class ScenarioFinished(WireMessage):
    ARGS = ("result",)  #: constructor arguments, in order (to_wire)

    def __init__(self, result: ScenarioResult) -> None:
        super().__init__()
        self.result = result


class PlotOrigin(WireMessage):
    """The vehicle armed: the live plots' x axis counts seconds from vehicle time t_s."""

    ARGS = ("t_s",)  #: constructor arguments, in order (to_wire)

    def __init__(self, t_s: float) -> None:
        super().__init__()
        self.t_s = t_s


def to_wire(msg: WireMessage) -> tuple[str, tuple]:
    """A message as (class name, constructor arguments): picklable, for the engine's child process."""
    return type(msg).__name__, tuple(getattr(msg, a) for a in type(msg).ARGS)


def from_wire(item: tuple[str, tuple]) -> WireMessage:
    name, args = item
    cls = WIRE_TYPES[name]
    return cls(*args)


WIRE_TYPES = {c.__name__: c for c in (TelemetryBatch, VehicleText, LinkNotice, StatusUpdate, ParamValue, ParamSetDone,
                                      CommandDone, ScenarioFinished, PlotOrigin)}
