"""The status bar: link, armed, controller, failsafe, rates, round trip, loss, recording.

With the vehicle's own setpoint counters (DEBUG_VECT SPRX, gcs.link.LinkView) line 1 shows the
link as it is (docs/link-gcs.md): `sp` the setpoints sent per second, `rx` those the vehicle
accepted in its last second and the age of its last one, `tm` the bundles received per second
of vehicle time and `loss` those missing from the 66 ms cadence (last ~2 s); line 2 the latency
(`lat`, TIMESYNC round trip / 2) and the setpoints refused. Without them (a replay, another
autopilot) line 1 shows the round trip and the sequence-number loss as before.

While the link waits for a vehicle, line 1 says `LINK WAITING` and the link's own words
(`StatusSnapshot.link_text` = `LinkHealth.state_text`, e.g. "waiting for a vehicle on
udpout:127.0.0.1:14560 (no HEARTBEAT for 12 s)"), which fit 100 columns: the rest of the line
goes first. Line 2 shows what the link counted that was not the vehicle's good frames
(gcs.link.LinkCounters: `bad` frames, frames with NaN/inf fields, other systems heard) and,
when the link is lost, its words. Every text shown is made safe
(protocol.text_safety.safe_text) and appended as plain text, never as markup.
"""

from __future__ import annotations

from rich.text import Text
from textual.widget import Widget

from gcs.tui.messages import StatusSnapshot
from protocol.text_safety import safe_text


def _size(n: int) -> str:
    if n >= 1 << 30:
        return f"{n / (1 << 30):.1f} GB"
    if n >= 1 << 20:
        return f"{n / (1 << 20):.1f} MB"
    if n >= 1 << 10:
        return f"{n / (1 << 10):.0f} kB"
    return f"{n} B"


def _dur(s: float) -> str:
    s = max(0, int(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60:02d}:{s % 60:02d}"


def _num(v: float | None, fmt: str, none: str = "--") -> str:
    return none if v is None else format(v, fmt)


#: failsafe cause (protocol.vehicle_state names) -> the bar's words
FAILSAFE_LABELS = {"setpoint_timeout": "setpoint lost", "gcs_heartbeat_timeout": "heartbeat lost"}


def failsafe_label(causes: tuple[str, ...]) -> str:
    """The bar's words for the active failsafe causes ("" when none)."""
    return ", ".join(FAILSAFE_LABELS.get(c, c.replace("_", " ")) for c in causes)


LINK_STYLES = {"ok": "bold black on green", "lost": "bold white on red", "connecting": "black on yellow",
               "waiting": "bold black on dark_orange", "no link": "white on grey23", "replay": "bold black on cyan"}
#: the flight modes as line 1 shows them (docs/tui.md)
MODE_SHORT = {"OFFBOARD": "OFFB", "STABILIZED": "STAB"}
#: the width the bar's first line is made to fit while the link waits (the words first)
WAITING_COLUMNS = 100


def _line1_rest(st: StatusSnapshot) -> Text:
    """Line 1 after the link's badge: armed, controller/preset, failsafe (else the flight mode), rates,
    round trip, loss."""
    t = Text(" ")
    if st.armed is None:
        t.append("armed?", "dim")
    elif st.armed:
        t.append(" ARMED ", "bold white on dark_red")
    else:
        t.append("disarmed", "green")
    ctrl = (st.controller or "?").upper()
    t.append(f" {ctrl}", "bold")
    if st.preset:
        t.append(f"/{st.preset}", "")
    t.append(" ")
    if st.failsafe_causes:
        t.append(f" FAILSAFE {failsafe_label(st.failsafe_causes)} ", "bold white on red")
    elif st.flight_mode:  # no failsafe: the vehicle's flight mode (HEARTBEAT custom_mode) in its place,
        # short so line 1 fits 80 columns (OFFB = OFFBOARD, STAB = STABILIZED)
        t.append(MODE_SHORT.get(st.flight_mode, st.flight_mode), "bold" if st.flight_mode == "OFFBOARD" else "yellow")
    else:
        t.append("fs ok", "dim")
    t.append(f" sp {_num(st.setpoint_rate_hz, '.0f')}/s", "")
    if st.vehicle_sp_rate_hz is not None:
        # the link as it is (docs/link-gcs.md): what the vehicle received, telemetry on its clock
        low = st.setpoint_rate_hz is not None and st.vehicle_sp_rate_hz < 0.95 * min(st.setpoint_rate_hz, 200.0)
        t.append(f" rx {st.vehicle_sp_rate_hz:.0f}/s", "bold red" if low else "")
        t.append(f" {_num(st.vehicle_sp_age_ms, '.0f')}ms", "")
        tm_rate = st.vehicle_tm_rate_hz if st.vehicle_tm_rate_hz is not None else st.telemetry_rate_hz
        loss = st.tm_loss_pct if st.tm_loss_pct is not None else st.loss_pct
        t.append(f" tm {_num(tm_rate, '.1f')}/s", "")
        t.append(f" loss {_num(loss, '.1f')}%", "bold red" if (loss or 0) >= 1.0 else "")
        return t
    t.append(f" tm {_num(st.telemetry_rate_hz, '.1f')}/s", "")
    t.append(f" rtt {_num(st.rtt_ms, '.1f')}ms", "")
    t.append(f" loss {_num(st.loss_pct, '.1f')}%", "bold red" if (st.loss_pct or 0) >= 1.0 else "")
    return t


def status_lines(st: StatusSnapshot, extra: str = "") -> Text:
    """The two lines of the bar as Rich text (also used by the tests and the tmux check).

    Line 1 (fits 80 columns): link, armed, controller/preset, failsafe, setpoint and
    telemetry rates, round trip, loss. While the link waits for a vehicle and says so
    (`link == "connecting"` with `link_text`): `LINK WAITING` and the link's words, cut to fit
    WAITING_COLUMNS, then the rest of line 1 only as far as it fits there. Line 2: recording,
    scenario, reference, mode, the link's counts, view (cropped on a narrow terminal).
    """
    t = Text()
    waiting = st.link == "connecting" and bool(st.link_text)
    if waiting:
        badge = " LINK WAITING "
        t.append(badge, LINK_STYLES["waiting"])
        room = WAITING_COLUMNS - len(badge) - 1
        t.append(" ")
        t.append(safe_text(st.link_text, max_chars=max(8, room - 3)), "bold yellow")
        rest = _line1_rest(st)
        if len(t) + len(rest) <= WAITING_COLUMNS:
            t.append_text(rest)
    else:
        t.append(f" LINK {st.link.upper()} ", LINK_STYLES.get(st.link, "reverse"))
        t.append_text(_line1_rest(st))
    t.append("\n")
    if st.recording_error:
        t.append(f" REC ERROR {safe_text(st.recording_error, max_chars=120)} ", "bold white on red")
    elif st.recording:
        t.append(" \u25cf REC ", "bold white on red")
        t.append(f" {st.recording} {_size(st.recording_bytes)} {_dur(st.recording_s)}", "")
    else:
        t.append(" not recording", "dim")
    if st.scenario:
        pos = _num(st.scenario_time_s, ".1f", "0.0")
        dur = _num(st.scenario_duration_s, ".0f", "?")
        t.append(f"  \u25b6 {st.scenario} {pos}/{dur}s", "bold cyan")
    else:
        r, p, y = st.reference_deg
        t.append(f"  ref {r:+.0f} {p:+.0f} {y:+.0f}\u00b0", "")
    if st.mode:
        t.append(f"  {st.mode}", "dim")
    if st.vehicle_sp_rate_hz is not None:  # line 1 shows the vehicle's figures instead of the round trip
        t.append(f"  lat {_num(st.latency_ms, '.1f')}ms", "")
        if st.vehicle_sp_refused:
            t.append(f"  refused {st.vehicle_sp_refused}", "bold yellow")
    if st.bad_frames:
        t.append(f"  bad {st.bad_frames}", "bold yellow")
    if st.nonfinite_frames:
        t.append(f"  nan {st.nonfinite_frames}", "bold yellow")
    if st.other_systems:
        t.append(f"  +{st.other_systems} sys", "yellow")
    if st.link_text and not waiting and st.link in ("lost", "no link"):
        t.append(f"  {safe_text(st.link_text, max_chars=120)}", "yellow")
    if extra:
        t.append(f"  {safe_text(extra, max_chars=120)}", "dim")
    return t


class StatusBar(Widget):
    """Two lines at the top of the fly screen (the app keeps the snapshot; view info is extra)."""

    DEFAULT_CSS = """
    StatusBar { height: 2; background: $boost; text-wrap: nowrap; text-overflow: ellipsis; }
    """

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.snapshot = StatusSnapshot()
        self.extra = ""

    def update_status(self, snapshot: StatusSnapshot | None = None, extra: str | None = None) -> None:
        if snapshot is not None:
            self.snapshot = snapshot
        if extra is not None:
            self.extra = extra
        self.refresh()

    def render(self) -> Text:
        return status_lines(self.snapshot, self.extra)
