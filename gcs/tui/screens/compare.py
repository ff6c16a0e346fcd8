"""The comparison view: the flights of this session side by side (one column per flight,
newest on the right: max |error|, RMS error and RMS u_D per axis), the last flight's table
with its error if it failed and its faults (ScenarioResult.faults), and the paper's Table 1/2
layout (one column per controller) once the same scenario was flown with several
controllers. A flight where a weight, a gust or a parameter change was added by hand
(ScenarioResult.manual) is marked "by hand" and left out of the paper's layout. Every
figure comes from protocol.results.flight_metrics; controllers are named and ordered by the
registry (protocol.controllers)."""

from __future__ import annotations

import math
from typing import cast

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import Screen
from textual.widgets import Footer, Static

from gcs.tui.messages import ScenarioResult
from gcs.tui.model import GroundStation
from protocol.controllers import controllers
from protocol.metrics import METRIC_LABELS
from protocol.results import AXIS_NAMES, EFFORT_RMS, MAX_ABS_ERROR_DEG, METRIC_NAMES, RMS_ERROR_DEG, FlightMetrics

#: the flights shown side by side (the newest)
SIDE_BY_SIDE_MAX = 6
BY_HAND_MARK = "\u2020"  # dagger: something was added by hand during the flight


def controller_order() -> list[str]:
    """The registered controllers' names, by CTRL_TYPE (protocol.controllers)."""
    return [c.name for c in controllers()]


def _cell(v: float | None, fmt: str) -> str:
    return "n/a" if v is None or not math.isfinite(v) else format(v, fmt)


def _axis(metrics: FlightMetrics, name: str, ax: int) -> float | None:
    values = metrics.get(name)
    return None if values is None else values.as_tuple()[ax]


def result_table(r: ScenarioResult) -> str:
    """Max |error|, RMS error (deg) and, where known, RMS u_D per axis of one flight."""
    head = f"{r.scenario} / {r.controller.upper()} (preset {r.preset}){'' if r.ok else '  -- did not complete'}"
    if r.error:
        head += f": {r.error}"
    lines = [head]
    if r.manual:
        lines.append(f"  {BY_HAND_MARK} added by hand during the flight: {'; '.join(r.manual)}")
    for f in r.faults:  # what happened to the flight that its figures do not show
        lines.append(f"  ! {f.describe()}")
    m = r.metrics
    if m is None:
        lines.append("  no ATTITUDE samples: no error figures")
        return "\n".join(lines)
    effort = m.get(EFFORT_RMS) is not None
    lines.append(f"  {'Axis':<8}{'max |e| (deg)':>15}{'RMS (deg)':>12}" + (f"{'RMS u_D':>10}" if effort else ""))
    for ax, name in enumerate(AXIS_NAMES):
        row = (f"  {name:<8}{_cell(_axis(m, MAX_ABS_ERROR_DEG, ax), '.3f'):>15}"
               f"{_cell(_axis(m, RMS_ERROR_DEG, ax), '.3f'):>12}")
        if effort:
            row += f"{_cell(_axis(m, EFFORT_RMS, ax), '.2f'):>10}"
        lines.append(row)
    lines.append(f"  ({m.samples} ATTITUDE samples against the reference the vehicle held"
                 + (f"; {m.skipped_nonfinite} non-finite left out)" if m.skipped_nonfinite else ")"))
    return "\n".join(lines)


def side_by_side(columns: dict[str, FlightMetrics], paper: dict[str, tuple[float, float, float]] | None,
                 title: str) -> str:
    """The paper's Table 1/2 layout: max |error| deg per axis and controller (the paper's in parentheses)."""
    names = list(columns)
    lines = [title, f"{'Angles (deg)':<14}" + "".join(f"{n.upper():>18}" for n in names)]
    for ax, axis in enumerate(AXIS_NAMES):
        cells = []
        for n in names:
            v = _cell(_axis(columns[n], MAX_ABS_ERROR_DEG, ax), "8.2f")
            p = paper.get(n) if paper else None
            cells.append(f"{v:>8} ({p[ax]:6.2f})" if p else f"{v:>8}{'':9}")
        lines.append(f"{axis.capitalize():<14}" + "".join(f"{c:>18}" for c in cells))
    if paper:
        lines.append("(in parentheses: the paper's figure)")
    return "\n".join(lines)


def comparison_tables(results: list[ScenarioResult]) -> list[str]:
    """One Table 1/2 layout per scenario flown with two or more controllers (latest flight of each)."""
    by_scenario: dict[tuple[str, str], dict[str, ScenarioResult]] = {}
    for r in results:
        if r.metrics is None or not r.ok or r.manual:
            continue
        by_scenario.setdefault((r.scenario, r.preset), {})[r.controller] = r
    out = []
    for (scen, preset), cols in by_scenario.items():
        if len(cols) < 2:
            continue
        known = controller_order()
        order = [c for c in known if c in cols] + [c for c in cols if c not in known]
        any_r = cols[order[0]]
        paper = {c: any_r.paper[c] for c in order if c in any_r.paper} or None
        title = f"{any_r.paper_table or scen}: max |tracking error| ({any_r.title or scen}, baselines {preset})"
        out.append(side_by_side({c: m for c in order if (m := cols[c].metrics) is not None}, paper, title))
    return out


def flights_side_by_side(results: list[ScenarioResult], limit: int = SIDE_BY_SIDE_MAX) -> str:
    """The newest `limit` flights as columns (oldest on the left): what flew, whether it
    completed, whether something was added by hand, then per axis every metric the flights
    have (protocol.results.METRIC_NAMES order: telemetry gives the errors, effort, saturation,
    and for steps settling and overshoot)."""
    shown = results[-limit:]
    first = len(results) - len(shown) + 1
    width = 16
    head = [f"#{first + i} {r.controller.upper()}" + (BY_HAND_MARK if r.manual else "") for i, r in enumerate(shown)]
    rows = [f"{'':<16}" + "".join(f"{h:>{width}}" for h in head),
            f"{'scenario':<16}" + "".join(f"{r.scenario[:width - 1]:>{width}}" for r in shown),
            f"{'preset':<16}" + "".join(f"{r.preset:>{width}}" for r in shown),
            f"{'complete':<16}" + "".join(f"{'yes' if r.ok else 'NO':>{width}}" for r in shown),
            f"{'by hand':<16}" + "".join(f"{(str(len(r.manual)) + ' change(s)') if r.manual else '-':>{width}}"
                                         for r in shown)]
    present = [n for n in METRIC_NAMES if any(r.metrics is not None and r.metrics.get(n) is not None for r in shown)]
    for name in present:
        label, fmt = METRIC_LABELS[name].short, METRIC_LABELS[name].fmt
        for ax, axis in enumerate(AXIS_NAMES):
            cells = [_cell(_axis(r.metrics, name, ax), fmt) if r.metrics is not None else "n/a" for r in shown]
            rows.append(f"{label + ' ' + axis:<16}" + "".join(f"{c:>{width}}" for c in cells))
    if any(r.manual for r in shown):
        rows.append(f"{BY_HAND_MARK} a weight, a gust or a parameter change was added by hand during the flight: "
                    "its figures are not the scenario's alone")
    if len(results) > len(shown):
        rows.append(f"({len(results) - len(shown)} earlier flight(s) below)")
    return "\n".join(rows)


class CompareScreen(Screen):
    """Error tables of the flights flown in this session."""

    BINDINGS = [Binding("escape", "leave", "Back"), Binding("delete", "clear", "Clear")]

    @property
    def station(self) -> GroundStation:
        """The app's model (gcs.tui.model)."""
        return cast(GroundStation, self.app)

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
        results: list[ScenarioResult] = self.station.results
        t = Text()
        if not results:
            t.append("No scenario flown yet.\n\n", "bold")
            t.append("Fly one with 1, 2 or 3 (the paper's scenarios) or o (a scenario file) on the fly screen (F2),\n"
                     "disarmed: a scenario arms the vehicle itself. Its error table shows here when it ends. Fly the\n"
                     "same scenario with each controller (t changes it while disarmed) and the paper's Table 1/2\n"
                     "layout appears.")
        else:
            last = results[-1]
            marks = ("" if last.ok else "  (did not complete)") + (f"  ({len(last.faults)} fault(s))"
                                                                   if last.faults else "")
            t.append("Last flight" + marks + "\n",
                     "bold underline" if last.ok and not last.faults else "bold underline red")
            t.append(result_table(last) + "\n\n")
            if len(results) > 1:
                t.append("Flights side by side\n", "bold underline")
                t.append(flights_side_by_side(results) + "\n\n")
            tables = comparison_tables(results)
            if tables:
                t.append("The paper's layout\n", "bold underline")
                for tab in tables:
                    t.append(tab + "\n\n")
            earlier = results[:-SIDE_BY_SIDE_MAX] if len(results) > SIDE_BY_SIDE_MAX else []
            if earlier:
                t.append("Earlier flights\n", "bold underline")
                for r in reversed(earlier):
                    t.append(result_table(r) + "\n")
        found.first(Static).update(t)

    def action_leave(self) -> None:
        self.station.switch_to("fly")

    def action_clear(self) -> None:
        self.station.results.clear()
        self.refresh_tables()
