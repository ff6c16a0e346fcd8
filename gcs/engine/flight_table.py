"""A finished flight's metrics from what the engine saw (docs/architecture.md, "Results and metrics").

The same answer as a recording of the flight gives (`gcs.flights.flight_result(flight,
"telemetry")` on `gcs.report.recording.flights_from_recording`), from the same pure functions:

- the reference the vehicle flew is `gcs.flights.held_setpoints` of the SET_ATTITUDE_TARGET
  frames the GCS sent (`SentSetpoints` sees each one through the link's send listener, float32
  as on the wire), each held from its arrival on the vehicle clock (in lockstep its
  time_boot_ms; in real time plus the median GCS -> vehicle clock offset the ATTITUDE frames'
  arrival times give), level after FS_SP_TIMEOUT;
- the samples are the ATTITUDE frames (and DEBUG_VECT "UD", held at their times) received
  from arming to disarming or the scenario's end, whichever is first
  (`gcs.flights.window_trace`);
- the metrics come from protocol.results.flight_metrics, the one place they are computed.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.flights import HeldSetpoints, held_setpoints, hold_at, is_step_scenario, setpoint_euler_rad, window_trace
from protocol.results import FlightMetrics, FlightSeries, flight_metrics
from protocol.scenario import Scenario

_MS_NS = 1_000_000


@dataclass(frozen=True, slots=True)
class SentSetpoint:
    """One SET_ATTITUDE_TARGET the GCS sent: wall clock ns it went out, its time_boot_ms and
    quaternion (w, x, y, z) as the vehicle decodes it (float32)."""

    wall_ns: int
    time_boot_ms: int
    q: tuple[float, float, float, float]


class SentSetpoints:
    """The setpoints the GCS sent, seen through the link's send listener
    (`LinkClient.add_send_listener(sent.on_sent)`).

    Only the last setpoint is kept until `collect(True)`; from then on every one, until
    `collect(False)`. Called on the sending threads (one deque, appended to).
    """

    def __init__(self, maxlen: int = 200_000) -> None:
        self._sent: deque[SentSetpoint] = deque(maxlen=1)
        self._maxlen = maxlen
        self._lock = threading.Lock()

    def on_sent(self, msg: Any, wall_ns: int) -> None:
        if msg.get_type() == "SET_ATTITUDE_TARGET":
            q32 = np.asarray(msg.q, dtype=np.float32).astype(float)
            self._sent.append(SentSetpoint(int(wall_ns), int(msg.time_boot_ms),
                                           (float(q32[0]), float(q32[1]), float(q32[2]), float(q32[3]))))

    def collect(self, on: bool) -> None:
        """Keep every setpoint from now on (on), or only the last one again."""
        with self._lock:
            keep = list(self._sent)[-1:] if not on else list(self._sent)
            self._sent = deque(keep, maxlen=self._maxlen if on else 1)

    def sent(self) -> list[SentSetpoint]:
        return list(self._sent)


@dataclass(frozen=True, slots=True)
class FlightWindow:
    """Where a flight lies on the vehicle clock: time_boot_ms at arming, the scenario's length
    (ns), and the disarming's time_boot_ms once known (None: not yet, or the vehicle did not say)."""

    arm_time_boot_ms: int
    duration_ns: int
    disarm_time_boot_ms: int | None = None

    @property
    def arm_ns(self) -> int:
        return int(self.arm_time_boot_ms) * _MS_NS

    @property
    def end_ns(self) -> int:
        end = self.arm_ns + int(self.duration_ns)
        if self.disarm_time_boot_ms is not None and self.disarm_time_boot_ms * _MS_NS > self.arm_ns:
            end = min(end, int(self.disarm_time_boot_ms) * _MS_NS)
        return end


@dataclass(frozen=True, slots=True)
class FlightData:
    """What the engine received during one flight: ATTITUDE rows (wall ns, vehicle ns, roll,
    pitch, yaw rad) and UD rows (vehicle ns, u_D x, y, z rad/s^2)."""

    window: FlightWindow
    attitude: np.ndarray  #: (n, 5)
    u_D: np.ndarray  #: (m, 4)


class FlightCollector:
    """The samples of the flight in progress (any thread: the engine's serving thread adds,
    the event thread takes). Collects from `begin()` (before arming: no frame between the
    arming and the flight's first event is missed); `set_window` says where the flight lies."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._on = False
        self._window: FlightWindow | None = None
        self._attitude: list[tuple[int, int, float, float, float]] = []
        self._u_D: list[tuple[int, float, float, float]] = []

    @property
    def active(self) -> bool:
        return self._on

    def begin(self) -> None:
        with self._lock:
            self._on = True
            self._window = None
            self._attitude = []
            self._u_D = []

    def set_window(self, window: FlightWindow) -> None:
        with self._lock:
            if self._on:
                self._window = window

    def disarmed(self, time_boot_ms: int | None) -> None:
        """The vehicle disarmed at time_boot_ms: the window ends there if that is before the scenario's end."""
        with self._lock:
            w = self._window
            if w is not None and time_boot_ms is not None:
                self._window = FlightWindow(w.arm_time_boot_ms, w.duration_ns, int(time_boot_ms))

    def add_attitude(self, wall_ns: int, time_boot_ms: int, roll_rad: float, pitch_rad: float,
                     yaw_rad: float) -> None:
        with self._lock:
            if self._on:
                self._attitude.append((int(wall_ns), int(time_boot_ms) * _MS_NS, roll_rad, pitch_rad, yaw_rad))

    def add_u_D(self, time_usec: int, values: tuple[float, float, float]) -> None:
        with self._lock:
            if self._on:
                self._u_D.append((int(time_usec) * 1000, *values))

    def take(self) -> FlightData | None:
        """The flight's window and samples (None: no flight, or it never armed); ends the collection."""
        with self._lock:
            w, att, ud = self._window, self._attitude, self._u_D
            self._on, self._window, self._attitude, self._u_D = False, None, [], []
        if w is None:
            return None
        return FlightData(w, np.array(att, dtype=object).reshape(-1, 5), np.array(ud, dtype=object).reshape(-1, 4))


def clock_offset_ns(sent_wall_ns: np.ndarray, stamps_ms: np.ndarray, att_wall_ns: np.ndarray,
                    att_vehicle_ns: np.ndarray) -> int:
    """The median of (vehicle time at a setpoint's sending) - its time_boot_ms, ns: the vehicle
    time interpolated from the ATTITUDE frames' (arrival wall time, time_boot_ms), slope 1
    outside them (0 when there are none)."""
    if not len(att_wall_ns) or not len(sent_wall_ns):
        return 0
    order = np.argsort(att_wall_ns, kind="stable")
    bw, bv = int(att_wall_ns[order[0]]), int(att_vehicle_ns[order[0]])
    w = (np.asarray(att_wall_ns, dtype=np.int64)[order] - bw).astype(float)
    v = (np.asarray(att_vehicle_ns, dtype=np.int64)[order] - bv).astype(float)
    x = (np.asarray(sent_wall_ns, dtype=np.int64) - bw).astype(float)
    out = np.interp(x, w, v)
    lo, hi = x < w[0], x > w[-1]
    out[lo] = v[0] + (x[lo] - w[0])
    out[hi] = v[-1] + (x[hi] - w[-1])
    vehicle = np.rint(out).astype(np.int64) + bv
    return int(np.median(vehicle - np.asarray(stamps_ms, dtype=np.int64) * _MS_NS))


def reference_flown(sent: list[SentSetpoint], data: FlightData, lockstep: bool) -> HeldSetpoints:
    """The setpoints sent, held from their arrival on the vehicle clock (gcs.flights.held_setpoints)."""
    stamps = np.array([s.time_boot_ms for s in sent], dtype=np.int64)
    q = np.array([s.q for s in sent], dtype=float).reshape(-1, 4)
    if lockstep:
        return held_setpoints(stamps, q, lockstep_reason="the engine flies in lockstep")
    ok = np.isfinite(setpoint_euler_rad(q)).all(axis=1)
    att = data.attitude
    offset = clock_offset_ns(np.array([s.wall_ns for s in sent], dtype=np.int64)[ok], stamps[ok],
                             att[:, 0].astype(np.int64), att[:, 1].astype(np.int64))
    return held_setpoints(stamps, q, offset_ns=offset)


def flight_series(scenario: Scenario | None, data: FlightData, setpoints: HeldSetpoints | None,
                  timeout_ns: int) -> FlightSeries:
    """The flight's samples against the reference the vehicle flew, as a recording of it gives them."""
    w = data.window
    arm_ns, end_ns = w.arm_ns, w.end_ns
    att = data.attitude
    eta_tr = window_trace(att[:, 1].astype(np.int64), att[:, 2:].astype(float), arm_ns, end_ns)
    t = eta_tr.t_s
    v = arm_ns + np.rint(t * 1e9).astype(np.int64)
    if setpoints is not None and len(setpoints.vehicle_ns):
        ref, keep, _ = setpoints.at(v, timeout_ns)
    else:
        ref, keep = np.zeros_like(eta_tr.values), np.ones(len(t), dtype=bool)
    u = None
    if len(data.u_D):
        ud = window_trace(data.u_D[:, 0].astype(np.int64), data.u_D[:, 1:].astype(float), arm_ns, end_ns)
        if len(ud.t_s):
            u = hold_at(ud.t_s, ud.values, t[keep])
    return FlightSeries(t_s=t[keep], eta_rad=eta_tr.values[keep], eta_ref_rad=ref[keep], u_D_rad_s2=u,
                        per_tick=False, step_reference=is_step_scenario(scenario))


def flight_metrics_of(scenario: Scenario | None, data: FlightData, sent: list[SentSetpoint], *, lockstep: bool,
                      timeout_ns: int) -> FlightMetrics | None:
    """The flight's metrics (protocol.results.flight_metrics), or None when no ATTITUDE sample lies in its window."""
    setpoints = reference_flown(sent, data, lockstep) if sent else None
    series = flight_series(scenario, data, setpoints, timeout_ns)
    if not len(series.t_s):
        return None
    return flight_metrics(series)
