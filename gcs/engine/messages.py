"""What the engine tells its front ends: plain dataclasses, no UI toolkit (docs/architecture.md, "Parts and imports").

The engine (gcs.engine.local, gcs.engine.process) posts these through the `post` callable a
front end binds; any thread may post. They are picklable as they are, so the process engine
sends them down its pipe unchanged. The TUI wraps each one in a Textual message of the same
name (gcs.tui.messages.as_ui_message); Foxglove and tests read them directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from gcs.engine.telemetry import Sample
from protocol.results import Fault, FlightMetrics


@dataclass(frozen=True, slots=True)
class StatusSnapshot:
    """The status bar's figures. None = not known yet. Rates Hz, times ms, sizes bytes."""

    link: str = "no link"  #: "no link", "connecting", "ok", "lost", "replay"
    connection: str = ""
    mode: str = ""  #: "realtime", "lockstep", "replay"
    armed: bool | None = None
    controller: str | None = None  #: pid, cdrc, rdcdrc
    preset: str | None = None  #: paper, tuned
    #: the vehicle's active failsafe causes (protocol.vehicle_state names); empty: none
    failsafe_causes: tuple[str, ...] = ()
    #: the vehicle's flight mode from its HEARTBEAT ("OFFBOARD", "STABILIZED"); "": not known
    flight_mode: str = ""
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



@dataclass(frozen=True, slots=True)
class TelemetryBatch:
    """Telemetry samples for the plots (live from the link or from a replayed recording)."""

    samples: list[Sample]
    origin: str = "live"
    reset: bool = False  #: replay: clear the plots first (a seek)


@dataclass(frozen=True, slots=True)
class VehicleText:
    """A STATUSTEXT from the vehicle (or a recorded one during replay)."""

    severity: int
    text: str
    wall_ns: int = 0
    origin: str = "live"


@dataclass(frozen=True, slots=True)
class LinkNotice:
    """Something the ground station itself says: link events, command results, errors.

    level: "info", "warning", "error".
    """

    text: str
    level: str = "info"
    kind: str = ""
    wall_ns: int = 0


@dataclass(frozen=True, slots=True)
class StatusUpdate:
    """A fresh StatusSnapshot (the engine posts one a few times a second)."""

    status: StatusSnapshot


@dataclass(frozen=True, slots=True)
class ParamValue:
    """A PARAM_VALUE: the vehicle's value of one parameter."""

    name: str
    value: float


@dataclass(frozen=True, slots=True)
class ParamOutcome:
    name: str
    requested: float
    value: float | None
    accepted: bool
    reason: str = ""



@dataclass(frozen=True, slots=True)
class ParamSetDone:
    """The vehicle's answer to a PARAM_SET (accepted, or refused with its reason)."""

    outcome: ParamOutcome


@dataclass(frozen=True, slots=True)
class CommandDone:
    """The outcome of a command the user gave (arm, disturbance, scenario start...)."""

    label: str
    accepted: bool
    text: str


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
    #: what happened to the flight (protocol.results.Fault: the vehicle lost, a stall, the link
    #: lost and regained, a scenario event refused, the onboard log stopped); empty: nothing
    faults: tuple[Fault, ...] = ()

    @property
    def by_hand(self) -> bool:
        """Whether something was added by hand during the flight (its figures are not the scenario's alone)."""
        return bool(self.manual)



@dataclass(frozen=True, slots=True)
class ScenarioFinished:
    """A scenario flight ended."""

    result: ScenarioResult


@dataclass(frozen=True, slots=True)
class PlotOrigin:
    """The vehicle armed: the live plots' x axis counts seconds from vehicle time t_s."""

    t_s: float


#: every message an engine posts
EngineMessage = (TelemetryBatch | VehicleText | LinkNotice | StatusUpdate | ParamValue | ParamSetDone | CommandDone
                 | ScenarioFinished | PlotOrigin)

#: the message types, in a tuple (the TUI wraps each one in a Textual message of the same name)
MESSAGE_TYPES: tuple[type, ...] = (TelemetryBatch, VehicleText, LinkNotice, StatusUpdate, ParamValue, ParamSetDone,
                                   CommandDone, ScenarioFinished, PlotOrigin)
