"""Line plots in braille cells, as character rows and colour indices. Pure numpy, no Textual.

A terminal cell holds a 2 x 4 braille dot pattern (U+2800 + 8 bits), so a plot of
`cols` x `rows` cells draws on 2*cols x 4*rows dots. `draw_lines` maps each series'
(x, y) points onto that dot grid, joins consecutive points with straight dot lines
(vectorised: no Python loop per point) and folds the dots into cells. A cell that two
series cross shows the one drawn last, in its colour. `nice_ticks` gives axis ticks on
1-2-5 steps and `tick_labels` their text.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BRAILLE_BASE = 0x2800
#: dot bit of (column 0..1, row 0..3 from the top) in a braille cell
_DOT_BITS = np.array([[0x01, 0x02, 0x04, 0x40], [0x08, 0x10, 0x20, 0x80]], dtype=np.uint8)


@dataclass(frozen=True, slots=True)
class Cells:
    """A drawn plot area: codes (rows x cols) braille code points (U+2800 is blank), colour
    (rows x cols) index of the series shown in each cell (-1: none). Row 0 is the top."""

    codes: np.ndarray
    colour: np.ndarray


def _line_dots(px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every dot on the straight lines between consecutive integer points (both ends included)."""
    if len(px) == 1:
        return px, py
    x0, x1, y0, y1 = px[:-1], px[1:], py[:-1], py[1:]
    steps = np.maximum(np.abs(x1 - x0), np.abs(y1 - y0))  # dots each segment adds after its start
    n = steps + 1
    seg = np.repeat(np.arange(len(x0)), n)
    k = np.arange(len(seg)) - np.repeat(np.cumsum(n) - n, n)
    den = np.where(steps > 0, steps, 1).astype(float)
    xs = np.rint(x0[seg] + k * ((x1 - x0) / den)[seg]).astype(np.int64)
    ys = np.rint(y0[seg] + k * ((y1 - y0) / den)[seg]).astype(np.int64)
    return xs, ys


def draw_lines(cols: int, rows: int, series: list[tuple[np.ndarray, np.ndarray]],
               x_range: tuple[float, float], y_ranges: list[tuple[float, float]]) -> Cells:
    """Draw each (x, y) series as a line on a cols x rows cell grid; y_ranges[i] is series i's
    (bottom, top). Points outside the ranges are clipped to the edge; a NaN or infinite point
    breaks the line (no dot line to or from it: each run of finite points is its own line)."""
    codes = np.zeros((rows, cols), dtype=np.uint8)
    colour = np.full((rows, cols), -1, dtype=np.int64)
    if cols <= 0 or rows <= 0:
        return Cells(codes.astype(np.uint32) + BRAILLE_BASE, colour)
    w, h = 2 * cols, 4 * rows
    x0, x1 = x_range
    xspan = (x1 - x0) or 1.0
    for i, (x, y) in enumerate(series):
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        lo, hi = y_ranges[i]
        yspan = (hi - lo) or 1.0
        ok = np.isfinite(x) & np.isfinite(y)
        if not ok.any():
            continue
        px = np.clip(np.rint((x - x0) / xspan * (w - 1)), 0, w - 1)
        py = np.clip(np.rint((hi - y) / yspan * (h - 1)), 0, h - 1)  # dot rows from the top
        mask = np.zeros((rows, cols), dtype=np.uint8)
        # each run of finite points is its own line
        breaks = np.flatnonzero(~ok)
        starts = np.concatenate(([0], breaks + 1))
        ends = np.concatenate((breaks, [len(x)]))
        for a, b in zip(starts.tolist(), ends.tolist()):
            if b <= a:
                continue
            dx, dy = _line_dots(px[a:b].astype(np.int64), py[a:b].astype(np.int64))
            np.bitwise_or.at(mask, (dy // 4, dx // 2), _DOT_BITS[dx % 2, dy % 4])
        drawn = mask != 0
        codes[drawn] = mask[drawn]
        colour[drawn] = i
    return Cells(codes.astype(np.uint32) + BRAILLE_BASE, colour)


def row_text(codes: np.ndarray) -> str:
    """One row of code points as a string."""
    return np.ascontiguousarray(codes, dtype="<u4").tobytes().decode("utf-32-le")


def nice_ticks(lo: float, hi: float, count: int) -> list[float]:
    """About `count` ticks on a 1-2-5 step inside [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo or count < 1:
        return []
    raw = (hi - lo) / max(1, count)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next((m * mag for m in (1.0, 2.0, 5.0, 10.0) if m * mag >= raw), 10.0 * mag)
    first = math.ceil(lo / step - 1e-9) * step
    out = []
    v = first
    while v <= hi + 1e-9 * step:
        out.append(0.0 if abs(v) < step * 1e-9 else v)
        v += step
    return out


def tick_labels(ticks: list[float]) -> list[str]:
    """The ticks' text with as many decimals as their step needs (at most 3; large values in %g)."""
    if not ticks:
        return []
    step = abs(ticks[1] - ticks[0]) if len(ticks) > 1 else abs(ticks[0]) or 1.0
    if max(abs(t) for t in ticks) >= 1e5 or step < 1e-3:
        return [f"{t:.3g}" for t in ticks]
    decimals = max(0, min(3, -math.floor(math.log10(step) + 1e-9)))
    return [f"{t:.{decimals}f}" for t in ticks]


def value_range(arrays: list[np.ndarray], pad: float = 0.05) -> tuple[float, float]:
    """(bottom, top) holding every finite value, padded by `pad` of the span (a flat signal: +-1)."""
    finite = [a[np.isfinite(a)] for a in arrays]
    finite = [a for a in finite if len(a)]
    if not finite:
        return -1.0, 1.0
    lo = float(min(a.min() for a in finite))
    hi = float(max(a.max() for a in finite))
    if hi - lo < 1e-12:
        d = max(1.0, abs(lo) * 0.1)
        return lo - d, hi + d
    span = hi - lo
    return lo - pad * span, hi + pad * span
