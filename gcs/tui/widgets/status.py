"""The status bar: link, armed, controller, failsafe, rates, round trip, loss, recording.

Line 2 also shows what the link counted that was not the vehicle's good frames (gcs.link.
LinkCounters: `bad` frames, frames with NaN/inf fields, other systems heard) and, while the
link waits for a vehicle or has lost it, the link's own words for it (`LinkHealth.state_text`,
e.g. "waiting for a vehicle on udpout:127.0.0.1:14560 (no HEARTBEAT for 12 s)"). Every
text shown is made safe (protocol.text_safety.safe_text) and appended as plain text, never
as markup.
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


#: failsafe cause (protocol.vehicle_state.FAILSAFE_BITS names) -> the bar's words
FAILSAFE_LABELS = {"setpoint_timeout": "setpoint lost", "gcs_heartbeat_timeout": "heartbeat lost"}


def failsafe_label(causes: tuple[str, ...]) -> str:
    """The bar's words for the active failsafe causes ("" when none)."""
    return ", ".join(FAILSAFE_LABELS.get(c, c.replace("_", " ")) for c in causes)


def link_figures(st: StatusSnapshot) -> tuple[int, int, int, str]:
    """(bad frames, frames with NaN/inf fields, other systems heard, the link's words) of a snapshot.

    Read by name with defaults of "nothing counted" so the bar works with a snapshot built
    before gcs.tui.messages.StatusSnapshot carried these figures (`bad_frames`,
    `nonfinite_frames`, `other_systems`, `link_text`)."""
    return (int(getattr(st, "bad_frames", 0) or 0), int(getattr(st, "nonfinite_frames", 0) or 0),
            int(getattr(st, "other_systems", 0) or 0), str(getattr(st, "link_text", "") or ""))


LINK_STYLES = {"ok": "bold black on green", "lost": "bold white on red", "connecting": "black on yellow",
               "no link": "white on grey23", "replay": "bold black on cyan"}


def status_lines(st: StatusSnapshot, extra: str = "") -> Text:
    """The two lines of the bar as Rich text (also used by the tests and the tmux check).

    Line 1 (fits 80 columns): link, armed, controller/preset, failsafe, setpoint and
    telemetry rates, round trip, loss. Line 2: recording, scenario, reference, mode,
    view (cropped on a narrow terminal).
    """
    t = Text()
    t.append(f" LINK {st.link.upper()} ", LINK_STYLES.get(st.link, "reverse"))
    t.append(" ")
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
    else:
        t.append("fs ok", "dim")
    t.append(f" sp {_num(st.setpoint_rate_hz, '.0f')}/s", "")
    t.append(f" tm {_num(st.telemetry_rate_hz, '.1f')}/s", "")
    t.append(f" rtt {_num(st.rtt_ms, '.1f')}ms", "")
    t.append(f" loss {_num(st.loss_pct, '.1f')}%", "bold red" if (st.loss_pct or 0) >= 1.0 else "")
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
    bad, nonfinite, others, link_text = link_figures(st)
    if bad:
        t.append(f"  bad {bad}", "bold yellow")
    if nonfinite:
        t.append(f"  nan {nonfinite}", "bold yellow")
    if others:
        t.append(f"  +{others} sys", "yellow")
    if link_text and st.link in ("connecting", "lost", "no link"):
        t.append(f"  {safe_text(link_text, max_chars=120)}", "yellow")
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
