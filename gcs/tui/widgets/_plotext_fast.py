"""Exact numpy versions of the two hottest pure-Python helpers of plotext's build.

Per braille line plotext walks every canvas pixel of the line in Python twice:
`get_lines` interpolates the pixels between consecutive points, `hd_group` folds them
into 2x4-dot cells. They took ~70% of a plot's frame (6 plots at 160x48: ~40 ms of
~55). `install()` replaces the two functions in `plotext._utility` (plotext's build
looks them up there at each call) with versions that give the same values, in the same
order and of the same types, for the inputs the plots pass (integer pixel coordinates, one
marker kind per line); any other input goes to plotext's own function.
"""

from __future__ import annotations

import numpy as np
import plotext._utility as _ut

_orig_get_lines = _ut.get_lines
_orig_hd_group = _ut.hd_group
_bit_tables: dict[tuple[int, int], list[tuple[int, ...]]] = {}


def _int_array(values) -> np.ndarray | None:
    if not values:
        return None
    a = np.asarray(values)
    if a.dtype.kind != "i" or a.ndim != 1:
        return None  # NaN, None, strings (dates), floats: plotext's own path
    return a


def get_lines(x, y, *other):
    """plotext._utility.get_lines: the points of the lines between consecutive (x, y) points,
    each segment's other attributes (marker, colour, style) repeated along it."""
    n = len(x)
    xa, ya = _int_array(x), _int_array(y)
    if xa is None or ya is None or len(ya) != n or n < 2 or any(len(o) != n for o in other):
        return _orig_get_lines(x, y, *other)
    x0, x1, y0, y1 = xa[:-1], xa[1:], ya[:-1], ya[1:]
    a = np.maximum(np.abs(x1 - x0), np.abs(y1 - y0)) + 1  # points of each segment (both ends)
    c = a - 1  # the points each segment contributes (its end is the next one's start)
    seg = np.repeat(np.arange(n - 1), c)
    k = np.arange(len(seg)) - np.repeat(np.cumsum(c) - c, c)
    den = np.where(a > 1, a - 1, 1).astype(float)
    # plotext's linspace: lower + k * (upper - lower) / (length - 1), then int() (truncation)
    sx = np.where(a > 1, (x1 - x0) / den, 0.0)
    sy = np.where(a > 1, (y1 - y0) / den, 0.0)
    xl = np.trunc(x0[seg] + k * sx[seg]).astype(np.int64).tolist()
    yl = np.trunc(y0[seg] + k * sy[seg]).astype(np.int64).tolist()
    xl.append(x[-1])
    yl.append(y[-1])
    out = [xl, yl]
    for o in other:
        if all(v == o[0] for v in o):  # one marker / colour / style for the whole line (the plots')
            out.append([o[0]] * len(xl))
        else:
            seq = [o[i] for i in seg.tolist()]
            seq.append(o[-1])
            out.append(seq)
    return out


def _bits(xf: int, yf: int) -> list[tuple[int, ...]]:
    t = _bit_tables.get((xf, yf))
    if t is None:
        nb = xf * yf
        t = _bit_tables[(xf, yf)] = [tuple((mask >> i) & 1 for i in range(nb)) for mask in range(1 << nb)]
    return t


def hd_group(x, y, xf, yf):
    """plotext._utility.hd_group: the cells (x // xf, y // yf) the pixels fall in, in order of
    first appearance, and each cell's dot pattern (rows top first, as plotext flattens it)."""
    n = len(x)
    xa, ya = _int_array(x), _int_array(y)
    if xa is None or ya is None or len(ya) != n or len(xf) != n or len(yf) != n:
        return _orig_hd_group(x, y, xf, yf)
    fx, fy = xf[0], yf[0]
    if fx != max(xf) or fy != max(yf) or fx != min(xf) or fy != min(yf) or fx * fy > 8:
        return _orig_hd_group(x, y, xf, yf)
    cx, cy = xa // fx, ya // fy
    bit = (fy - 1 - ya % fy) * fx + xa % fx
    span = int(cy.max() - cy.min()) + 1
    key = (cx - cx.min()) * span + (cy - cy.min())
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    masks = np.zeros(len(first), dtype=np.int64)
    np.bitwise_or.at(masks, inverse.ravel(), np.left_shift(1, bit))
    order = np.argsort(first, kind="stable")
    pick = first[order]
    table = _bits(fx, fy)
    return cx[pick].tolist(), cy[pick].tolist(), [table[m] for m in masks[order].tolist()]


def install() -> None:
    """Use these in plotext's build (idempotent)."""
    _ut.get_lines = get_lines
    _ut.hd_group = hd_group
