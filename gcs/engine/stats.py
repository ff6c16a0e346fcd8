"""The status bar's snapshot from the session's typed health, and the engine's counters.

`status_snapshot` is pure: the same health gives the same snapshot. The failsafe shown
is the link's typed state (HEARTBEAT system_status and SYS_STATUS health bits through
protocol.vehicle_state, as `LinkHealth.failsafe_causes`), never the vehicle's words; the flight
mode is HEARTBEAT custom_mode's (`LinkHealth.flight_mode`).
A link is shown lost when no frame came for `stale_s` (0.5 s; telemetry comes every
66 ms), before the link's own 1 s timeout fires.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.engine.messages import StatusSnapshot
from gcs.engine.player import FlightState

#: silence after which the link is shown lost (s)
STALE_S = 0.5


@dataclass(slots=True)
class EngineCounters:
    """What the engine posted (benchmarks/bench_tui.py reads them)."""

    telemetry_posts: int = 0
    samples_posted: int = 0


def flight_active(state: FlightState | None) -> bool:
    """A player in this state (None: no player) has a scenario in flight."""
    return state is not None and state not in (FlightState.DONE, FlightState.FAILED)


def recorder_figure(stats: Any, name: str, default: Any) -> Any:
    """One figure of the recorder's statistics (a mapping today; attributes once typed)."""
    if stats is None:
        return default
    if isinstance(stats, Mapping):
        value = stats.get(name, default)
    else:
        value = getattr(stats, name, default)
    return default if value is None else value


def link_state(vehicle_found: bool, link_lost: bool, last_rx_age_s: float | None, stale_s: float = STALE_S) -> str:
    """"connecting", "lost" or "ok"."""
    if not vehicle_found:
        return "connecting"
    if link_lost or last_rx_age_s is None or last_rx_age_s > stale_s:
        return "lost"
    return "ok"


def status_snapshot(health: Any, *, connection: str, controller: str | None, preset: str | None,
                    reference_deg: tuple[float, float, float], scenario: str = "",
                    stale_s: float = STALE_S) -> StatusSnapshot:
    """The snapshot of a gcs.engine.session.SessionHealth (see the module doc)."""
    lk = health.link
    rec = health.recorder
    fl = health.flight
    flying = fl is not None and flight_active(fl.state)
    recording = Path(health.recording_path).name if rec is not None and health.recording_path else ""
    return StatusSnapshot(
        link=link_state(lk.vehicle is not None, lk.link_lost, lk.last_rx_age_s, stale_s), connection=connection,
        mode="lockstep" if health.lockstep else "realtime", armed=lk.armed, controller=controller, preset=preset,
        failsafe_causes=tuple(lk.failsafe_causes), flight_mode=lk.flight_mode,
        setpoint_rate_hz=lk.setpoint_rate_hz, telemetry_rate_hz=lk.telemetry_rate_hz,
        rtt_ms=lk.rtt_p50_ms if lk.rtt_p50_ms is not None else lk.rtt_last_ms, loss_pct=lk.rx_loss_pct,
        last_rx_age_s=lk.last_rx_age_s, recording=recording,
        recording_bytes=int(recorder_figure(rec, "bytes", 0)),
        recording_s=float(recorder_figure(rec, "duration_s", 0.0)),
        recording_error=str(recorder_figure(rec, "error", "")),
        scenario=scenario if flying else "",
        scenario_time_s=fl.scenario_time_s if flying else None,
        scenario_duration_s=fl.duration_s if flying else None,
        scenario_state=fl.state.value if flying else "",
        reference_deg=reference_deg,
        vehicle_time_s=lk.vehicle_time_ms / 1e3 if lk.vehicle_time_ms is not None else None,
        link_text=lk.state_text, bad_frames=lk.counters.bad_frames + lk.counters.truncated,
        nonfinite_frames=lk.counters.nonfinite_frames, other_systems=len(lk.other_systems),
        **_view_fields(getattr(lk, "view", None)))


def _view_fields(view: Any) -> dict[str, Any]:
    """The status bar's fields of a gcs.link.LinkView (none when the health has no view)."""
    if view is None:
        return {}
    return {"vehicle_sp_rate_hz": view.vehicle_sp_rate_hz, "vehicle_sp_age_ms": view.vehicle_sp_age_ms,
            "vehicle_sp_refused": int(view.vehicle_sp_refused or 0), "vehicle_tm_rate_hz": view.telemetry_rate_hz,
            "tm_loss_pct": view.telemetry_loss_pct, "latency_ms": view.latency_ms}


#: below this share of what was sent, the vehicle's setpoint rate is said to be what the link carries
CARRIED_SHARE = 0.95


@dataclass(frozen=True, slots=True)
class ControlPlaneFigures:
    """What the commands and parameter sets of a session took (gcs.commands, gcs.params_cache)."""

    exchanges: int = 0
    attempts: int = 0
    unanswered: int = 0
    srtt_ms: float | None = None


def flight_link_lines(view: Any, streamer: Any, control: ControlPlaneFigures, asked_hz: float = 200.0,
                      profile: str = "") -> list[str]:
    """The lines `gcs fly` / `gcs compare` print about the link after the flights (docs/link-gcs.md,
    "`gcs fly` and `gcs compare`"): what the GCS sent (and the slots it yielded to the control plane),
    what the vehicle says it accepted (its SPRX counter, which may not get through a narrow line), the
    telemetry and latency, the control plane's retries; a warning when the link carried less of the
    stream than was asked. Pure: view a gcs.link.LinkView, streamer a StreamerStats or None."""
    parts: list[str] = []
    sent_hz = streamer.sent_rate_hz() if streamer is not None and hasattr(streamer, "sent_rate_hz") else None
    yielded = int(getattr(streamer, "yielded", 0) or 0) if streamer is not None else 0
    if sent_hz is not None and getattr(streamer, "mode", "") == "realtime":
        sent = f"the GCS sent setpoints at {sent_hz:.0f}/s of the {asked_hz:.0f} asked"
        if yielded:
            sent += f" ({yielded} slots yielded to commands and parameters)"
        parts.append(sent)
    seen = view.describe() if view is not None else ""
    if view is not None and view.streaming_sp_rate_hz is None and sent_hz is not None:
        seen = seen.replace(f"the vehicle received setpoints at {view.vehicle_sp_rate_hz or 0:.0f}/s "
                            f"({view.vehicle_sp_refused or 0} refused)",
                            "the vehicle's setpoint counter (SPRX) did not reach the GCS while it streamed: "
                            "no figure of what it received")
    if seen:
        parts.append(seen)
    lines = [f"link: {'; '.join(parts)}"] if parts else []
    if control.exchanges:
        rtt = f"; round trip {control.srtt_ms:.0f} ms (smoothed)" if control.srtt_ms is not None else ""
        lines.append(f"control: {control.exchanges} commands and parameter sets took {control.attempts} attempts, "
                     f"{control.unanswered} unanswered{rtt}")
    got = view.streaming_sp_rate_hz if view is not None else None
    if got is not None and sent_hz is not None and got < CARRIED_SHARE * asked_hz:
        name = profile or "the link"
        lines.append(f"gcs: warning: {name} carries {got:.0f} setpoints/s of the {asked_hz:.0f} asked "
                     f"(the GCS sent {sent_hz:.0f}/s; the vehicle's own counter): the flight's figures are "
                     f"those of a thinner stream")
    return lines
