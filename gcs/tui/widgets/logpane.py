"""The log pane: the vehicle's STATUSTEXT messages and the ground station's own notices.

Every text is made safe (protocol.text_safety.safe_text: control characters shown escaped,
never interpreted) and written as a Rich `Text`, never as markup, so a vehicle's
`[bold]` or escape sequence shows as the characters it is."""

from __future__ import annotations

import time

from rich.text import Text
from textual.widgets import RichLog

from protocol.text_safety import safe_text

#: MAV_SEVERITY -> (label, style)
SEVERITY = {
    0: ("EMERG", "bold white on red"), 1: ("ALERT", "bold white on red"), 2: ("CRIT", "bold red"),
    3: ("ERROR", "bold red"), 4: ("WARN", "yellow"), 5: ("NOTICE", "cyan"), 6: ("INFO", ""), 7: ("DEBUG", "dim"),
}
LEVEL = {"error": ("GCS!", "bold red"), "warning": ("GCS", "yellow"), "info": ("GCS", "dim cyan")}


def format_entry(kind: str, severity_or_level, text: str, wall_ns: int = 0, clock: bool = True) -> Text:
    """One log line: time, source tag, text (made safe here, whoever the caller is)."""
    text = safe_text(text)
    line = Text(no_wrap=False)
    if clock:
        t = time.localtime(wall_ns / 1e9 if wall_ns else time.time())
        line.append(time.strftime("%H:%M:%S ", t), "dim")
    if kind == "vehicle":
        label, style = SEVERITY.get(int(severity_or_level), ("?", ""))
        line.append(f"{label:<6} ", style or "bold")
        line.append(text, style)
    else:
        label, style = LEVEL.get(str(severity_or_level), ("GCS", ""))
        line.append(f"{label:<6} ", style)
        line.append(text, "red" if severity_or_level == "error" else "")
    return line


class LogPane(RichLog):
    """A RichLog that keeps the last entries and never grabs the focus."""

    DEFAULT_CSS = """
    LogPane { height: 5; border: round $primary 30%; border-title-color: $text-muted; padding: 0 1;
              scrollbar-size-vertical: 1; }
    """

    can_focus = False

    def __init__(self, *, id: str | None = None, clock: bool = True) -> None:
        super().__init__(id=id, max_lines=500, wrap=True, markup=False, highlight=False, auto_scroll=True)
        self.clock = clock
        self.border_title = "Vehicle messages"
        self.entries: list[str] = []

    def add(self, kind: str, severity_or_level, text: str, wall_ns: int = 0) -> None:
        self.entries.append(safe_text(text))
        if len(self.entries) > 500:
            del self.entries[:100]
        self.write(format_entry(kind, severity_or_level, text, wall_ns, self.clock))
