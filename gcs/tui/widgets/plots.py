"""Plots of the telemetry (textual-plotext), drawn from a PlotStore on a timer.

A `SignalPlot` shows one group of signals (attitude, rates, control inputs, the
disturbance panel of the paper's Figs. 9 and 12) for one or all three axes over a
scrolling window. `TelemetryPlots` lays the plots out for the terminal's size and
redraws them at `fps` Hz when the data or the view changed, never per message.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np
from plotext._utility import ansi_end, colors_to_ansi
from rich.segment import Segment
from rich.text import Text
from textual.containers import Container, Grid
from textual.strip import Strip
from textual.style import Style
from textual.visual import Visual
from textual_plotext import PlotextPlot

from gcs.tui.telemetry import PlotStore, decimate
from gcs.tui.widgets import _plotext_fast

_plotext_fast.install()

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
        return [Series("ATTITUDE_TARGET", 3 + axis, f"\u03c3r {sym}", rc, _DEG), Series("ATTITUDE", 3 + axis, sym, c, _DEG)]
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


def _hex_rgb(color: str) -> tuple[int, int, int]:
    c = color.lstrip("#")
    return int(c[0:2], 16), int(c[2:4], 16), int(c[4:6], 16)


class _PlotCells(Visual):
    """A built plotext figure as a Visual: its character matrix turned into strips directly.

    textual-plotext renders a figure as an ANSI string (plotext's `set_canvas`) that Rich
    parses back (`Text.from_ansi`) and Textual converts again (Content): about 40% of a
    plot's frame. Here each run of cells with the same colours becomes one Segment, styled
    as that path would style it (`_cell_style`), so the screen is the same.
    """

    def __init__(self, plot: "SignalPlot", matrix) -> None:
        self._plot = plot
        self._matrix = matrix

    def get_optimal_width(self, rules, container_width: int) -> int:
        return self._matrix.cols

    def get_height(self, rules, width: int) -> int:
        return self._matrix.rows

    def render_strips(self, width: int, height: int | None, style: Style, options) -> list[Strip]:
        c0 = time.perf_counter()
        m = self._matrix
        cell_style = self._plot._cell_style
        blank = style.rich_style
        strips = []
        for y, r in enumerate(range(m.rows - 1, -1, -1)):
            markers, fg, bg, st = m.marker[r], m.fullground[r], m.background[r], m.style[r]
            segments = []
            start = 0
            key = (fg[0], st[0], bg[0]) if m.cols else None
            for c in range(1, m.cols):
                k = (fg[c], st[c], bg[c])
                if k != key:
                    segments.append(Segment("".join(markers[start:c]), cell_style(key, style, start, y)))
                    start, key = c, k
            if m.cols:
                segments.append(Segment("".join(markers[start:]), cell_style(key, style, start, y)))
            strips.append(Strip(segments, m.cols).adjust_cell_length(width, blank))
        if height is not None:
            strips = strips[:height]
            strips.extend(Strip.blank(width, blank) for _ in range(height - len(strips)))
        self._plot._add_render_cost(time.perf_counter() - c0)
        return strips


class SignalPlot(PlotextPlot):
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
        self._cell_styles: dict = {}
        self._offset_styles: dict = {}
        self._cell_styles_base: Style | None = None

    def _title(self) -> str:
        head = GROUP_TITLES[self.group]
        if len(self.axes) == 1:
            head = f"{head.split()[0]} {AXES[self.axes[0]]} {' '.join(head.split()[1:])}"
        return f"{head}  {legend(self.group, self.axes)}"

    def on_mount(self) -> None:
        super().on_mount()
        self.border_title = self._title()

    def _prepare(self) -> None:
        plt = self.plt
        plt.clear_figure()
        w = max(10, self.size.width)
        buckets = max(8, (w - 8) // 2)  # min and max per bucket: about one point per column
        store, t_end, win = self.store, self.t_end, self.window_s
        if t_end is None or store is None:
            t_end = win
        t0 = t_end - win
        has_right = False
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
            if len(tt) == 0:
                continue
            if len(tt) == 1:
                tt, yy = np.repeat(tt, 2), np.repeat(yy, 2)
            plt.plot(tt.tolist(), yy.tolist(), marker="braille", color=_hex_rgb(s.color),
                     yside="right" if s.right else "left")
            has_right = has_right or s.right
        plt.xlim(t0, t_end)
        if has_right:
            plt.xlim(t0, t_end, xside="lower")
        plt.xfrequency(max(2, min(6, w // 14)))
        plt.yfrequency(max(2, min(5, self.size.height // 4)))

    def _add_render_cost(self, seconds: float) -> None:
        """The strips of the last render (built after render() returned) count in its cost."""
        if self.render_cost_s:
            self.render_cost_s[-1] += seconds

    def _cell_style(self, key: tuple, base: Style, x: int, y: int):
        """The Rich style of the plotext cells coloured `key` (fullground, style, background)
        from (x, y) on `base`, as textual-plotext's path (ANSI -> Text.from_ansi -> Content)
        gives it: with the offset (text selection) in its meta. Cached: most runs (axes,
        labels, background) start at the same cell frame after frame."""
        if base is not self._cell_styles_base or len(self._offset_styles) > 20000:
            self._cell_styles.clear()
            self._offset_styles.clear()
            self._cell_styles_base = base
        rich_style = self._offset_styles.get((key, x, y))
        if rich_style is None:
            cell = self._cell_styles.get(key)
            if cell is None:
                text = Text.from_ansi(colors_to_ansi(*key) + "x" + ansi_end)
                span = text.get_style_at_offset(self.app.console, 0)
                cell = self._cell_styles[key] = base + Style.from_rich_style(span, self.app.ansi_theme)
            rich_style = self._offset_styles[(key, x, y)] = cell.rich_style_with_offset(x, y)
        return rich_style

    def render(self):
        c0 = time.perf_counter()
        self._prepare()
        plot = self._plot
        w, h = self.size
        # as PlotextPlot.render, then plotext's Figure.build without its ANSI canvas
        plot.plotsize(w, h)
        plot._set_size(w, h)
        plot.theme(self._get_plotext_theme_name(self.app.theme))
        plot._set_sizes()
        plot._build_matrix()
        out = _PlotCells(self, plot.monitor.matrix)
        c1 = time.perf_counter()
        self.renders += 1
        self.render_times.append(c1)
        self.render_cost_s.append(c1 - c0)
        return out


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
        self._timer = None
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
            p.refresh()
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
