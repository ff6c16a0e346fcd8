"""Percentiles and the median of a 1-D sample as `np.percentile` and `np.median` give them,
without what they import. Pure, no I/O.

`np.percentile` calls `np.unique` and `np.median` a NaN check, and both import `numpy.ma`
the first time: 70 ms of a ground station's start for a few figures of its link health (docs/architecture.md, "Lint,
types and CI": what a process imports). These are numpy's own formulas for its `linear`
(default) and `higher` methods on a sorted copy, float for float: the same numbers for
finite data, and NaN wherever the sample holds one (as numpy gives it).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

__all__ = ["median", "percentiles"]


def percentiles(values: Sequence[float] | np.ndarray, qs: Iterable[float], method: str = "linear") -> list[float]:
    """`np.percentile(values, qs, method=method)` as floats, for method "linear" or "higher".
    ValueError for an empty sample, a q outside [0, 100] or another method."""
    if method not in ("linear", "higher"):
        raise ValueError(f"method must be 'linear' or 'higher', got {method!r}")
    a = np.sort(np.asarray(values, dtype=np.float64), axis=None)
    n = int(a.size)
    if n == 0:
        raise ValueError("percentiles of an empty sample")
    nan = bool(np.isnan(a[-1]))  # np.sort puts NaN last
    out: list[float] = []
    for q_pct in qs:
        if not 0.0 <= q_pct <= 100.0:
            raise ValueError(f"percentile {q_pct!r} outside [0, 100]")
        q = q_pct / 100.0
        if nan:
            out.append(math.nan)
        elif method == "higher":  # numpy: the value at ceil((n - 1) q)
            out.append(float(a[math.ceil((n - 1) * q)]))
        else:
            out.append(_linear(a, n, (n - 1) * q))
    return out


def _linear(a: np.ndarray, n: int, virtual: float) -> float:
    """numpy's `_get_indexes`, `_get_gamma` and `_lerp` for one virtual index of a sorted sample."""
    if virtual >= n - 1:  # numpy takes the last value twice, with gamma virtual - (-1)
        below = above = float(a[-1])
        gamma = virtual + 1.0
    else:
        lo = math.floor(virtual)
        below, above = float(a[lo]), float(a[lo + 1])
        gamma = virtual - lo
    diff = above - below
    if gamma >= 0.5:
        return above - diff * (1.0 - gamma)
    return below + diff * gamma


def median(values: Sequence[float] | np.ndarray) -> float:
    """`np.median(values)` as a float: the middle value, or the mean of the middle two (their sum
    halved, as np.mean takes it); NaN if the sample holds one. ValueError for an empty sample."""
    a = np.sort(np.asarray(values, dtype=np.float64), axis=None)
    n = int(a.size)
    if n == 0:
        raise ValueError("the median of an empty sample")
    if np.isnan(a[-1]):
        return math.nan
    mid = n // 2
    if n % 2:
        return float(a[mid])
    return (float(a[mid - 1]) + float(a[mid])) / 2.0
