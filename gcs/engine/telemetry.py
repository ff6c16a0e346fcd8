"""Telemetry as plot data: MAVLink fields -> samples -> numpy ring buffers. Pure, no I/O.

The SAME decoder serves live telemetry (pymavlink message objects from the link's
receive thread) and replay (the decoded JSON dicts of a recording's
``/mavlink/rx/<NAME>`` channels), so both reach the plots through one path:

    decode_message(name, fields) -> Sample -> TelemetryBatch message -> PlotStore.extend

Sources (columns, SI units as on the link):
- ATTITUDE: roll, pitch, yaw (rad), p, q, r (rad/s)          time_boot_ms
- ATTITUDE_TARGET: eta_r1 roll, pitch, yaw (rad, from q), sigma_r p, q, r (rad/s), thrust
- FC, FV, GAIN, UD (rad/s^2) and DIST (N m): DEBUG_VECT x, y, z  time_usec
- ROTORS: ACTUATOR_OUTPUT_STATUS actuator[0..3] (rad/s)        time_usec
Times are vehicle time in seconds.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol.link import DEBUG_VECT_NAMES
from protocol.mapping import quat_to_euler

#: source -> number of value columns
SOURCE_WIDTHS: dict[str, int] = {
    "ATTITUDE": 6,
    "ATTITUDE_TARGET": 7,
    **{name: 3 for name in DEBUG_VECT_NAMES},
    "ROTORS": 4,
}
#: MAVLink message types that carry plot data
TELEMETRY_MESSAGES = ("ATTITUDE", "ATTITUDE_TARGET", "DEBUG_VECT", "ACTUATOR_OUTPUT_STATUS")

#: A backwards jump in vehicle time larger than this starts a new epoch (vehicle restarted).
RESTART_JUMP_S = 1.0


@dataclass(frozen=True, slots=True)
class Sample:
    """One telemetry row: source name, vehicle time (s), values (see SOURCE_WIDTHS)."""

    source: str
    t_s: float
    values: tuple[float, ...]


def _getter(fields: Any):
    if isinstance(fields, Mapping):
        return fields.get
    return lambda key, default=None: getattr(fields, key, default)


def _text(value: Any) -> str:
    if isinstance(value, (bytes, bytearray)):
        return bytes(value).split(b"\0", 1)[0].decode("ascii", errors="replace")
    return str(value).split("\0", 1)[0] if value is not None else ""


def _f(x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return math.nan
    return v


def decode_message(name: str, fields: Any) -> Sample | None:
    """A telemetry Sample from one message (pymavlink object or dict of fields), else None."""
    get = _getter(fields)
    try:
        if name == "ATTITUDE":
            return Sample("ATTITUDE", get("time_boot_ms") / 1e3,
                          tuple(_f(get(k)) for k in ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")))
        if name == "ATTITUDE_TARGET":
            q = [_f(c) for c in get("q")]
            n = math.sqrt(sum(c * c for c in q)) if all(math.isfinite(c) for c in q) else 0.0
            if n > 1e-6:
                r, p, y = quat_to_euler(*(c / n for c in q))
            else:
                r = p = y = math.nan
            return Sample("ATTITUDE_TARGET", get("time_boot_ms") / 1e3,
                          (r, p, y, _f(get("body_roll_rate")), _f(get("body_pitch_rate")),
                           _f(get("body_yaw_rate")), _f(get("thrust"))))
        if name == "DEBUG_VECT":
            vname = _text(get("name"))
            if vname not in DEBUG_VECT_NAMES:
                return None
            return Sample(vname, get("time_usec") / 1e6, (_f(get("x")), _f(get("y")), _f(get("z"))))
        if name == "ACTUATOR_OUTPUT_STATUS":
            act = list(get("actuator"))[:4]
            return Sample("ROTORS", get("time_usec") / 1e6, tuple(_f(a) for a in act) + (math.nan,) * (4 - len(act)))
    except (TypeError, ValueError, AttributeError):
        return None
    return None


class Ring:
    """A fixed-capacity ring of (t, values) rows; chronological reads."""

    def __init__(self, capacity: int, width: int) -> None:
        self.capacity = int(capacity)
        self.width = int(width)
        self._t = np.empty(self.capacity)
        self._v = np.empty((self.capacity, self.width))
        self._head = 0  # next write slot
        self.count = 0  # rows held (<= capacity)
        self.total = 0  # rows ever appended

    def clear(self) -> None:
        self._head = 0
        self.count = 0

    @property
    def last_t(self) -> float | None:
        if self.count == 0:
            return None
        return float(self._t[(self._head - 1) % self.capacity])

    def append(self, t: float, values: Iterable[float]) -> None:
        i = self._head
        self._t[i] = t
        self._v[i, :] = tuple(values)
        self._head = (i + 1) % self.capacity
        self.count = min(self.count + 1, self.capacity)
        self.total += 1

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, values) in chronological order (copies)."""
        n, h, cap = self.count, self._head, self.capacity
        if n < cap:
            start = (h - n) % cap
            if start + n <= cap:
                return self._t[start:start + n].copy(), self._v[start:start + n].copy()
        idx = (np.arange(n) + (h - n)) % cap
        return self._t[idx], self._v[idx]

    def window(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Rows with t0 <= t <= t1 (chronological)."""
        t, v = self.arrays()
        lo = int(np.searchsorted(t, t0, side="left"))
        hi = int(np.searchsorted(t, t1, side="right"))
        return t[lo:hi], v[lo:hi]

    def latest(self) -> tuple[float, np.ndarray] | None:
        if self.count == 0:
            return None
        i = (self._head - 1) % self.capacity
        return float(self._t[i]), self._v[i].copy()


class PlotStore:
    """Ring buffers per telemetry source, fed on the UI thread from TelemetryBatch messages.

    capacity: rows kept per source (4096 bundles = 270 s of the 66 ms telemetry).
    ``revision`` counts appended rows, ``epoch`` counts restarts (time jumped back).
    ``origin_s``: the vehicle time (s) the plots' x axis counts from, the latest arming
    (0: the vehicle's boot, before any); samples keep their vehicle time.
    """

    def __init__(self, capacity: int = 4096) -> None:
        self.capacity = capacity
        self.rings: dict[str, Ring] = {name: Ring(capacity, w) for name, w in SOURCE_WIDTHS.items()}
        self.revision = 0
        self.epoch = 0
        self.t_last: float | None = None
        self.origin_s = 0.0

    def set_origin(self, t_s: float) -> None:
        """Count the x axis from vehicle time t_s (an arming); redraws when it changes."""
        if math.isfinite(t_s) and t_s != self.origin_s:
            self.origin_s = float(t_s)
            self.revision += 1

    def clear(self) -> None:
        for r in self.rings.values():
            r.clear()
        self.t_last = None
        self.epoch += 1
        self.revision += 1

    def add(self, s: Sample) -> None:
        ring = self.rings.get(s.source)
        if ring is None or not math.isfinite(s.t_s):
            return
        last = self.t_last
        if last is not None and s.t_s < last - RESTART_JUMP_S:
            self.clear()
        rl = ring.last_t
        if rl is not None and s.t_s < rl:
            return  # out of order: drop
        ring.append(s.t_s, s.values)
        if self.t_last is None or s.t_s > self.t_last:
            self.t_last = s.t_s
        self.revision += 1

    def extend(self, samples: Iterable[Sample]) -> None:
        for s in samples:
            self.add(s)

    def window(self, source: str, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        return self.rings[source].window(t0, t1)

    def series(self, source: str) -> tuple[np.ndarray, np.ndarray]:
        return self.rings[source].arrays()

    def latest(self, source: str) -> tuple[float, np.ndarray] | None:
        return self.rings[source].latest()


def decimate(t: np.ndarray, y: np.ndarray, buckets: int) -> tuple[np.ndarray, np.ndarray]:
    """At most 2*buckets finite points keeping each bucket's min and max in time order (the plot
    keeps its peaks), and a gap where the samples had one: a NaN or infinite sample (or time)
    is never a point, and a NaN point stands between two kept points that one or more such
    samples lay between, so the line breaks there (gcs.tui.widgets.braille.draw_lines).
    Vectorised: no Python loop per bucket."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(y) & np.isfinite(t)
    clean = bool(ok.all())
    n = len(t)
    if buckets <= 0 or n <= 2 * buckets:
        if clean:
            return t, y
        order = np.flatnonzero(ok)
    else:
        m = -(-n // buckets)  # rows per bucket
        nb = -(-n // m)
        idx = np.arange(nb * m).reshape(nb, m)
        if nb * m > n:
            idx = np.minimum(idx, n - 1)  # the last bucket repeats its last row
        rows = np.arange(nb)
        low = y if clean else np.where(ok, y, np.inf)
        high = y if clean else np.where(ok, y, -np.inf)
        i_min = idx[rows, np.argmin(low[idx], axis=1)]
        i_max = idx[rows, np.argmax(high[idx], axis=1)]
        order = np.empty(2 * nb, dtype=np.int64)
        order[0::2] = np.minimum(i_min, i_max)
        order[1::2] = np.maximum(i_min, i_max)
        if clean:
            return t[order], y[order]
        order = order[ok[order]]  # a bucket of gaps only keeps none
    if not len(order):
        return t[:0], y[:0]
    gaps_before = np.cumsum(~ok)[order]  # non-finite samples up to each kept one
    cut = np.flatnonzero(np.diff(gaps_before) > 0) + 1  # kept points with a gap just before them
    tt = np.insert(t[order], cut, np.nan)
    yy = np.insert(y[order], cut, np.nan)
    return tt, yy
