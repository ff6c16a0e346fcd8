"""Plots of the telemetry, drawn in braille from a PlotStore on a timer.

A `SignalPlot` shows one group of signals (attitude, rates, control inputs, the
disturbance panel of the paper's Figs. 9 and 12) for one or all three axes over a
scrolling window of vehicle time, its x axis labelled in seconds since the arming
(`PlotStore.origin_s`), drawn by gcs.tui.widgets.braille (numpy, through Textual's public
line API: one Strip per row). A sample with a NaN or infinite value (the vehicle's
non-finite frames, counted in the status bar) is a gap: the line breaks there
(gcs.engine.telemetry.decimate keeps the gap, braille.draw_lines draws nothing across it) and
the y range holds only the finite samples. `TelemetryPlots` lays the plots out for the
terminal's size and redraws them at `fps` Hz when the data or the view changed, never per
message.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from rich.segment import Segment
from rich.style import Style as RichStyle
from textual.containers import Container, Grid
from textual.strip import Strip
from textual.timer import Timer
from textual.widget import Widget

from gcs.engine.telemetry import PlotStore, decimate
from gcs.tui.widgets.braille import draw_lines, nice_ticks, row_text, tick_labels, value_range

AXES = ("roll", "pitch", "yaw")
AXIS_COLOR = ("#ff5f5f", "#5fd75f", "#5fafff")
REF_COLOR = ("#af8787", "#87af87", "#8787af")
WINDOWS_S = (5.0, 10.0, 20.0, 30.0, 60.0, 120.0)
DEFAULT_WINDOW_S = 20.0
GROUPS = ("attitude", "rates", "inputs", "disturbance")

_DEG = 180.0 / math.pi


@dataclass(frozen=True, slots=True)
class Series:
    source: str
    column: int
    label: str
    color: str
    scale: float = 1.0
    right: bool = False  #: on the right-hand y axis


def group_series(group: str, axis: int) -> list[Series]:
    """The signals of `group` for one axis (0 roll, 1 pitch, 2 yaw)."""
    name = AXES[axis]
    c, rc = AXIS_COLOR[axis], REF_COLOR[axis]
    if group == "attitude":
        return [Series("ATTITUDE_TARGET", axis, f"{name} ref", rc, _DEG), Series("ATTITUDE", axis, name, c, _DEG)]
    if group == "rates":
        sym = "pqr"[axis]
        return [Series("ATTITUDE_TARGET", 3 + axis, f"\u03c3r {sym}", rc, _DEG),
                Series("ATTITUDE", 3 + axis, sym, c, _DEG)]
    if group == "inputs":
        return [Series("UD", axis, f"u_D {name}", c)]
    if group == "disturbance":
        return [
            Series("FC", axis, "f_c", _DIST_COLORS["f_c"]),
            Series("FV", axis, "fv\u0302", _DIST_COLORS["fv"]),
            Series("GAIN", axis, "gain", _DIST_COLORS["gain"]),
            Series("DIST", axis, "DIST N\u00b7m", _DIST_COLORS["dist"], right=True),
        ]
    raise ValueError(f"unknown group {group!r}")


GROUP_TITLES = {
    "attitude": "Attitude deg",
    "rates": "Rates deg/s",
    "inputs": "u_D rad/s\u00b2",
    "disturbance": "Disturbance rad/s\u00b2",
}
_DIST_COLORS = {"f_c": "#ffaf00", "fv": "#00d7d7", "gain": "#d787ff", "dist": "#eeeeee"}


def legend(group: str, axes: tuple[int, ...]) -> str:
    """The plot's legend (Textual markup), shown in its border title."""
    if group == "disturbance":
        c = _DIST_COLORS
        return (f"[{c['f_c']}]f_c[/] [{c['fv']}]fv\u0302[/] [{c['gain']}]gain[/] "
                f"[{c['dist']}]DIST N\u00b7m\u25b8[/]")
    names = ("p", "q", "r") if group == "rates" else AXES
    parts = [f"[{AXIS_COLOR[a]}]{names[a]}[/]" for a in axes]
    if group == "attitude":
        parts.append("[dim](ref dim)[/]")
    elif group == "rates":
        parts.append("[dim](\u03c3_r dim)[/]")
    return " ".join(parts)


_BLANK = 0x2800
_SPACE = 0x20


def _ticks_at(ticks: list[float], lo: float, hi: float, n: int, flip: bool) -> dict[int, float]:
    """Tick value by cell index (0..n-1): rows from the top when flip, else columns from the left."""
    out: dict[int, float] = {}
    span = (hi - lo) or 1.0
    for v in ticks:
        f = (hi - v) / span if flip else (v - lo) / span
        i = int(round(f * (n - 1)))
        if 0 <= i < n:
            out.setdefault(i, v)
    return out


class SignalPlot(Widget):
    """One plot: a group's signals for the given axes, window [t_end - window_s, t_end]."""

    DEFAULT_CSS = """
    SignalPlot { border: round $primary 40%; border-title-color: $text; padding: 0; }
    """

    def __init__(self, group: str, axes: tuple[int, ...], *, id: str | None = None, classes: str | None = None) -> None:
        super().__init__(id=id, classes=classes)
        self.group = group
        self.axes = axes
        self.series = [s for a in axes for s in group_series(group, a)]
        self.store: PlotStore | None = None
        self.window_s = DEFAULT_WINDOW_S
        self.t_end: float | None = None
        self.renders = 0
        self.render_times: deque[float] = deque(maxlen=200)  # perf_counter of each render
        self.render_cost_s: deque[float] = deque(maxlen=200)  # seconds spent building each frame
        self.border_title = self._title()
        self._strips: list[Strip] | None = None
        self._strips_key: object = None  # the size the strips were built for
        self._base_style = RichStyle()  # the widget's rich_style when the strips were built

    def _title(self) -> str:
        head = GROUP_TITLES[self.group]
        if len(self.axes) == 1:
            head = f"{head.split()[0]} {AXES[self.axes[0]]} {' '.join(head.split()[1:])}"
        return f"{head}  {legend(self.group, self.axes)}"

    def redraw(self) -> None:
        """Draw again from the store (the next time the screen is painted)."""
        self._strips = None
        self.refresh()

    def notify_style_update(self) -> None:
        """The CSS changed (a theme, a class): draw again with the new style."""
        super().notify_style_update()
        self._strips = None

    def render_line(self, y: int) -> Strip:
        # the strips are built once per frame (redraw) or size; the style with them: `rich_style`
        # walks every ancestor's styles (~0.4 ms), once per line it cost more than the drawing
        if self._strips is None or self._strips_key != self.size:
            self._strips = self._build()
            self._strips_key = self.size
        if 0 <= y < len(self._strips):
            return self._strips[y]
        return Strip.blank(self.size.width, self._base_style)

    def _data(self) -> tuple[float, float, list[tuple[Series, np.ndarray, np.ndarray]]]:
        """(t0, t_end, [(series, t, values)]) of the window, decimated to about one point per dot column."""
        store, win = self.store, self.window_s
        t_end = self.t_end if self.t_end is not None and store is not None else win
        t0 = t_end - win
        buckets = max(8, self.size.width)  # min and max per bucket: two dots per column
        out = []
        cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for s in self.series:
            if store is None:
                break
            if s.source not in cache:
                cache[s.source] = store.window(s.source, t0, t_end)
            t, v = cache[s.source]
            if len(t) == 0:
                continue
            tt, yy = decimate(t, v[:, s.column] * s.scale, buckets)
            if len(tt):
                out.append((s, tt, yy))
        return t0, t_end, out

    def _build(self) -> list[Strip]:
        c0 = time.perf_counter()
        width, height = self.size
        base = self._base_style = self.rich_style
        axis_style = base + RichStyle(dim=True)
        t0, t_end, data = self._data()
        left = [(s, t, y) for s, t, y in data if not s.right]
        right = [(s, t, y) for s, t, y in data if s.right]
        has_right = any(s.right for s in self.series)
        lo, hi = value_range([y for _, _, y in left])
        rlo, rhi = value_range([y for _, _, y in right])
        rows = max(1, height - 2)
        yticks = nice_ticks(lo, hi, max(2, min(5, rows // 3)))
        ylabels = tick_labels(yticks)
        rticks = nice_ticks(rlo, rhi, max(2, min(5, rows // 3))) if has_right else []
        rlabels = tick_labels(rticks)
        lw = max((len(t) for t in ylabels), default=1)
        rw = max((len(t) for t in rlabels), default=1) if has_right else 0
        cols = max(1, width - lw - 1 - ((rw + 1) if has_right else 0))
        drawn = [(t, y) for _, t, y in left] + [(t, y) for _, t, y in right]
        ranges = [(lo, hi)] * len(left) + [(rlo, rhi)] * len(right)
        styles = [base + RichStyle(color=s.color) for s, _, _ in left + right]
        cells = draw_lines(cols, rows, drawn, (t0, t_end), ranges)
        codes = np.where(cells.codes == _BLANK, _SPACE, cells.codes)
        yrow = _ticks_at(yticks, lo, hi, rows, True)
        ylab = dict(zip(yticks, ylabels))
        rrow = _ticks_at(rticks, rlo, rhi, rows, True)
        rlab = dict(zip(rticks, rlabels))
        strips: list[Strip] = []
        # the whole grid at once (a few numpy calls a plot, not a few a row): the text of every
        # row, and where the colour changes along each row
        text_all = row_text(codes)
        colour = cells.colour.tolist()
        run_r, run_c = np.nonzero(np.diff(cells.colour, axis=1))
        cuts_of: list[list[int]] = [[] for _ in range(rows)]
        for r, c in zip(run_r.tolist(), run_c.tolist()):
            cuts_of[r].append(c + 1)
        for r in range(rows):
            segs = [Segment(f"{ylab[yrow[r]]:>{lw}}" if r in yrow else " " * lw, axis_style),
                    Segment("\u2524" if r in yrow else "\u2502", axis_style)]
            col = colour[r]
            text = text_all[r * cols:(r + 1) * cols]
            start = 0
            for end in [*cuts_of[r], cols]:
                ci = col[start]
                segs.append(Segment(text[start:end], styles[ci] if ci >= 0 else base))
                start = end
            if has_right:
                segs.append(Segment("\u251c" if r in rrow else "\u2502", axis_style))
                segs.append(Segment(f"{rlab[rrow[r]]:<{rw}}" if r in rrow else " " * rw, axis_style))
            strips.append(Strip(segs).adjust_cell_length(width, base))
        if height >= 3:
            # the x axis in seconds since the arming (store.origin_s), as the live screen and replay show it
            origin = self.store.origin_s if self.store is not None else 0.0
            x0, x1 = t0 - origin, t_end - origin
            xticks = nice_ticks(x0, x1, max(2, min(6, cols // 12)))
            xcol = _ticks_at(xticks, x0, x1, cols, False)
            axis = ["\u2500"] * cols
            for c in xcol:
                axis[c] = "\u252c"
            line = " " * lw + "\u2514" + "".join(axis) + ("\u2518" + " " * rw if has_right else "")
            strips.append(Strip([Segment(line, axis_style)]).adjust_cell_length(width, base))
            labels = [" "] * (lw + 1 + cols)
            for c, v in sorted(xcol.items()):
                lab = tick_labels([v, v + (xticks[1] - xticks[0] if len(xticks) > 1 else 1.0)])[0]
                at = min(max(0, lw + 1 + c - len(lab) // 2), len(labels) - len(lab))
                clash = any(ch != " " for ch in labels[max(0, at - 1):at + len(lab) + 1])
                if at < 0 or at + len(lab) > len(labels) or clash:
                    continue
                labels[at:at + len(lab)] = list(lab)
            strips.append(Strip([Segment("".join(labels), axis_style)]).adjust_cell_length(width, base))
        strips = strips[:height]
        c1 = time.perf_counter()
        self.renders += 1
        self.render_times.append(c1)
        self.render_cost_s.append(c1 - c0)
        return strips


def layout_for(width: int, height: int) -> str:
    """'grid' (large: attitude, rates, inputs over the disturbance panel of each axis, 3x2),
    'quad' (2x2, the disturbance panel of one axis) or 'single' (one group at a time)."""
    if width >= 140 and height >= 40:
        return "grid"
    if width >= 100 and height >= 30:
        return "quad"
    return "single"


class TelemetryPlots(Container):
    """The plot area: builds the plots for the layout, redraws them at `fps` Hz when dirty.

    store: the PlotStore to draw. t_end: () -> the window's right edge (vehicle s) or
    None to follow the newest sample.
    """

    DEFAULT_CSS = """
    TelemetryPlots { height: 1fr; }
    TelemetryPlots Grid { grid-size: 2 2; grid-gutter: 0; height: 1fr; }
    TelemetryPlots Grid.grid3 { grid-size: 3 2; }
    """

    def __init__(self, store: PlotStore, *, fps: float = 12.0, t_end: Callable[[], float | None] | None = None,
                 id: str | None = None, classes: str | None = None) -> None:
        super().__init__(id=id, classes=classes)
        self.store = store
        self.fps = fps
        self._t_end = t_end or (lambda: None)
        self.window_s = DEFAULT_WINDOW_S
        self.group_index = 0
        self.focus_axis: int | None = None  # None: all three axes
        self._drawn_key: tuple | None = None
        self._timer: Timer | None = None
        self.frames = 0
        self.frame_times: deque[float] = deque(maxlen=300)
        self.frozen = False  # tests/snapshots: draw once, never again
        self.layout_mode = "single"

    # --- building ----------------------------------------------------------------------

    async def on_mount(self) -> None:
        await self._rebuild()
        if self.fps > 0:
            self._timer = self.set_interval(1.0 / self.fps, self.tick, name="plot-redraw")

    async def on_resize(self) -> None:
        if layout_for(self.app.size.width, self.app.size.height) != self.layout_mode:
            await self._rebuild()

    def _axes(self) -> tuple[int, ...]:
        return (self.focus_axis,) if self.focus_axis is not None else (0, 1, 2)

    def _make(self, group: str) -> list:
        if group == "disturbance":
            if self.layout_mode == "grid":
                return [SignalPlot(group, (a,)) for a in range(3)]
            return [SignalPlot(group, (self.focus_axis if self.focus_axis is not None else 0,))]
        return [SignalPlot(group, self._axes())]

    async def _rebuild(self) -> None:
        mode = self.layout_mode = layout_for(self.app.size.width, self.app.size.height)
        await self.remove_children()
        if mode == "single":
            widgets = self._make(GROUPS[self.group_index])
        else:
            widgets = [Grid(*[w for g in GROUPS for w in self._make(g)], classes="grid3" if mode == "grid" else "")]
        await self.mount_all(widgets)
        self._drawn_key = None
        self.tick(force=True)

    # --- view controls -------------------------------------------------------------------

    def plots(self) -> list[SignalPlot]:
        return list(self.query(SignalPlot))

    async def cycle_group(self, step: int = 1) -> str:
        self.group_index = (self.group_index + step) % len(GROUPS)
        if self.layout_mode == "single":
            await self._rebuild()
        return GROUPS[self.group_index]

    async def cycle_axis(self) -> str:
        order = [None, 0, 1, 2]
        self.focus_axis = order[(order.index(self.focus_axis) + 1) % len(order)]
        await self._rebuild()
        return "all axes" if self.focus_axis is None else AXES[self.focus_axis]

    def change_window(self, step: int) -> float:
        i = min(range(len(WINDOWS_S)), key=lambda k: abs(WINDOWS_S[k] - self.window_s))
        self.window_s = WINDOWS_S[max(0, min(len(WINDOWS_S) - 1, i + step))]
        self._drawn_key = None
        self.tick()
        return self.window_s

    def set_store(self, store: PlotStore) -> None:
        self.store = store
        self._drawn_key = None

    # --- drawing ---------------------------------------------------------------------------

    def tick(self, force: bool = False) -> None:
        """Redraw every plot if the data or the view changed since the last frame."""
        if self.frozen and self._drawn_key is not None and not force:
            return
        t_end = self._t_end()
        if t_end is None:
            t_end = self.store.t_last
        key = (self.store.revision, self.store.epoch, t_end, self.window_s, id(self.store))
        if key == self._drawn_key and not force:
            return
        self._drawn_key = key
        for p in self.plots():
            p.store = self.store
            p.t_end = t_end if t_end is not None else self.window_s
            p.window_s = self.window_s
            p.redraw()
        self.frames += 1
        self.frame_times.append(time.perf_counter())

    def fps_measured(self, span_s: float = 3.0) -> float:
        """Frames the slowest plot actually rendered per second over the last span_s."""
        plots = self.plots()
        if not plots:
            return 0.0
        now = time.perf_counter()
        rates = []
        for p in plots:
            n = sum(1 for t in p.render_times if now - t <= span_s)
            rates.append(n / span_s)
        return min(rates)

    def render_cost_ms(self) -> float:
        """Mean build time of one full frame (all plots), ms, over the recent renders."""
        total = 0.0
        for p in self.plots():
            c = list(p.render_cost_s)[-20:]
            if c:
                total += sum(c) / len(c)
        return total * 1e3
