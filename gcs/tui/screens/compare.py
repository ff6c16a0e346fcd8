"""The comparison view: the last scenario's error table, and the paper's Table 1/2 layout
(protocol.metrics.format_table) once the same scenario was flown with several controllers."""

from __future__ import annotations

import math

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import Screen
from textual.widgets import Footer, Static

from gcs.tui.messages import ScenarioResult
from protocol.metrics import AXIS_NAMES, format_table


def result_table(r: ScenarioResult) -> str:
    """Max |error| and RMS per axis of one flight (degrees)."""
    head = f"{r.scenario} / {r.controller.upper()} (preset {r.preset}){'' if r.ok else '  -- did not complete'}"
    if r.error:
        head += f": {r.error}"
    lines = [head]
    if r.stats is None:
        lines.append("  no ATTITUDE samples: no error figures")
        return "\n".join(lines)
    lines.append(f"  {'Axis':<8}{'max |e| (deg)':>15}{'RMS (deg)':>12}")
    for ax, name in enumerate(AXIS_NAMES):
        mx, rms = r.stats.max_deg[ax], r.stats.rms_deg[ax]
        lines.append(f"  {name:<8}{'n/a' if math.isnan(mx) else f'{mx:.3f}':>15}"
                     f"{'n/a' if math.isnan(rms) else f'{rms:.3f}':>12}")
    lines.append(f"  ({r.stats.samples} ATTITUDE samples against the reference the vehicle held)")
    return "\n".join(lines)


def comparison_tables(results: list[ScenarioResult]) -> list[str]:
    """One Table 1/2 layout per scenario flown with two or more controllers (latest flight of each)."""
    by_scenario: dict[tuple[str, str], dict[str, ScenarioResult]] = {}
    for r in results:
        if r.stats is None or not r.ok:
            continue
        by_scenario.setdefault((r.scenario, r.preset), {})[r.controller] = r
    out = []
    for (scen, preset), cols in by_scenario.items():
        if len(cols) < 2:
            continue
        order = [c for c in ("pid", "cdrc", "rdcdrc") if c in cols] + [c for c in cols if c not in
                                                                       ("pid", "cdrc", "rdcdrc")]
        any_r = cols[order[0]]
        paper = {c: any_r.paper[c] for c in order if c in any_r.paper} or None
        title = f"{any_r.paper_table or scen}: max |tracking error| ({any_r.title or scen}, baselines {preset})"
        out.append(format_table({c: cols[c].stats for c in order}, paper, title))
    return out


class CompareScreen(Screen):
    """Error tables of the flights flown in this session."""

    BINDINGS = [Binding("escape", "leave", "Back"), Binding("delete", "clear", "Clear")]

    def __init__(self) -> None:
        super().__init__(name="compare", id="compare")

    def compose(self) -> ComposeResult:
        with VerticalScroll():
            yield Static(id="tables")
        yield Footer()

    def on_mount(self) -> None:
        self.refresh_tables()

    def on_screen_resume(self) -> None:
        self.refresh_tables()

    def refresh_tables(self) -> None:
        found = self.query("#tables") if self.is_mounted else None
        if not found:
            return
        results: list[ScenarioResult] = self.app.results
        t = Text()
        if not results:
            t.append("No scenario flown yet.\n\n", "bold")
            t.append("Fly one with 1, 2 or 3 (the paper's scenarios) or o (a scenario file) on the fly screen (F2);\n"
                     "its error table shows here when it ends. Fly the same scenario with PID, CDRC and RDCDRC\n"
                     "(t changes the controller while disarmed) and the paper's Table 1/2 layout appears.")
        else:
            t.append("Last flight\n", "bold underline")
            t.append(result_table(results[-1]) + "\n\n")
            tables = comparison_tables(results)
            if tables:
                t.append("Side by side\n", "bold underline")
                for tab in tables:
                    t.append(tab + "\n\n")
            if len(results) > 1:
                t.append("Earlier flights\n", "bold underline")
                for r in reversed(results[:-1]):
                    t.append(result_table(r) + "\n")
        found.first(Static).update(t)

    def action_leave(self) -> None:
        self.app.switch_to("fly")

    def action_clear(self) -> None:
        self.app.results.clear()
        self.refresh_tables()
