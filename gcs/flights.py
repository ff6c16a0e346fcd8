"""Flights: one per arming to disarming, from a GCS recording or an onboard log, and their results.

    flights = flights_from_recording(Path("logs/gcs-....mcap"))      # list[Flight]
    result = flight_result(flights[0])                                 # protocol.results.RunResult
    print(results_document([result]))                                  # the --json document

This is the one place that says which reference the vehicle flew and which samples a
flight has; `gcs fly`, `gcs compare`, `gcs report` and the TUI call it, and every metric
comes from `protocol.results.flight_metrics` on `Flight.series()` (docs/architecture.md,
"Results and metrics"), so `gcs fly --json` and `gcs report --json` on the same recording
print the same numbers.

A `Flight` holds what the flight was (scenario, controller, preset, seed, arming and
disarming on the vehicle clock, whether it ran to the scenario's end) and the samples of
each source it has: "telemetry" (the 66 ms ATTITUDE of a GCS recording against the
setpoints the GCS sent, held from their arrival on the vehicle clock) and "onboard" (the
1 kHz `/fc/control` and `/fc/truth` of the SITL's onboard log). How each source is read:
gcs.report.recording and gcs.report.onboard; how a recording's flight finds its onboard
log: gcs.report.pairing.

The reference the vehicle flew, pure, for a recording and for the TUI's live table alike:
`held_setpoints(stamps_ms, quaternions, offset_ns=...)` -> `HeldSetpoints` (each setpoint
sent, turned to Euler angles by the vehicle's own function, in force from its arrival on
the vehicle clock), `HeldSetpoints.at(vehicle_ns, timeout_ns)` (the one in force, level
after the timeout), `hold_at` (a signal held at sample times) and `window_trace` (a
flight's samples from arming, each vehicle time once).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.events import CommandFailed, GcsEventBase, LinkLost, LinkRegained, StatusText, VehicleLost
from protocol.link import TELEMETRY_PERIOD_NS
from protocol.mapping import QuaternionError, checked_quat_to_euler
from protocol.results import (
    FAULT_EVENT_REFUSED,
    FAULT_LINK_LOST,
    FAULT_ONBOARD_LOG_STOPPED,
    FAULT_STALL,
    FAULT_TELEMETRY_GAP,
    FAULT_VEHICLE_LOST,
    Fault,
    FlightSeries,
    RunResult,
    flight_metrics,
    run_name,
)
from protocol.scenario import Scenario

__all__ = ["Flight", "FlightSamples", "HeldSetpoints", "TelemetryGap", "Trace", "flight_result",
           "held_setpoints", "hold_at", "is_step_scenario", "setpoint_euler_rad", "telemetry_gaps",
           "gap_faults", "event_faults", "flight_faults", "ONBOARD_LOG_STOPPED_TEXT", "window_trace",
           "SOURCE_TELEMETRY", "SOURCE_ONBOARD"]

SOURCE_TELEMETRY = "telemetry"
SOURCE_ONBOARD = "onboard"
#: the source a flight's headline figures come from when it has both, best first
SOURCE_PREFERENCE = (SOURCE_ONBOARD, SOURCE_TELEMETRY)


@dataclass(frozen=True, slots=True)
class Trace:
    """One signal for the figures: t_s seconds since arming (n), values (n, k)."""

    t_s: np.ndarray
    values: np.ndarray

    def until(self, end_s: float) -> Trace:
        keep = self.t_s < end_s - 1e-9
        return Trace(self.t_s[keep], self.values[keep])


@dataclass(frozen=True)
class FlightSamples:
    """What one source has of one flight, from arming (t_s = 0).

    t_s (n), eta_rad (n, 3) the attitude the source has, eta_ref_rad (n, 3) the raw
    setpoint the vehicle held at each sample, eta_true_rad (n, 3) the true attitude
    (onboard only), u_D_rad_s2 (n, 3), saturated (n) a rotor at a limit (onboard only);
    per_tick: the samples are the vehicle's 1 ms ticks. traces: every signal for the
    figures by key ("eta", "ref", "eta_r1", "sigma", "sigma_r", "u_D", "f_c", "fv_hat",
    "gain", "dist", "omega"); "ref" is the held setpoint as a step signal.
    """

    source: str
    path: Path
    t_s: np.ndarray
    eta_rad: np.ndarray
    eta_ref_rad: np.ndarray
    eta_true_rad: np.ndarray | None = None
    u_D_rad_s2: np.ndarray | None = None
    saturated: np.ndarray | None = None
    per_tick: bool = False
    traces: Mapping[str, Trace] = field(default_factory=dict)

    @property
    def samples(self) -> int:
        return int(len(self.t_s))

    def until(self, end_s: float) -> FlightSamples:
        """The samples before end_s (s since arming)."""
        keep = self.t_s < end_s - 1e-9

        def cut(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[keep]

        return dataclasses.replace(
            self, t_s=self.t_s[keep], eta_rad=self.eta_rad[keep], eta_ref_rad=self.eta_ref_rad[keep],
            eta_true_rad=cut(self.eta_true_rad), u_D_rad_s2=cut(self.u_D_rad_s2), saturated=cut(self.saturated),
            traces={k: tr.until(end_s) for k, tr in self.traces.items()})


@dataclass(frozen=True)
class Flight:
    """One flight: arming to disarming (see the module docstring).

    path: the recording (or the onboard log of a flight known only from one); index: the
    flight's number in that file (0 first). scenario: the name flown ("manual" without a
    scenario); scenario_def: the Scenario when it could be rebuilt (its TOML as recorded,
    or a shipped one). arm_ns / end_ns: vehicle time (ns since the vehicle's boot) of
    arming and of the window's end (disarming, or the scenario's end when earlier).
    complete: the scenario ran to its end (scenario_end ok and scenario_time_s reaching
    its duration; a manual flight: a disarm was recorded). armed_from: how the arming was
    found. lockstep: None when unknown. sysid/compid: the vehicle's identity when known.
    """

    path: Path
    index: int
    scenario: str
    controller: str
    preset: str
    seed: int | None
    arm_ns: int
    end_ns: int
    complete: bool
    armed_from: str = ""
    scenario_def: Scenario | None = None
    lockstep: bool | None = None
    sysid: int | None = None
    compid: int | None = None
    #: wall clock (ns since the Unix epoch) of arming where the recording tells it
    arm_wall_ns: int | None = None
    telemetry: FlightSamples | None = None
    onboard: FlightSamples | None = None
    notes: tuple[str, ...] = ()
    #: what happened to the flight (protocol.results.Fault), in time order
    faults: tuple[Fault, ...] = ()

    @property
    def armed_s(self) -> float:
        """Length of the flight's window (arming to the scenario's end or disarming), s."""
        return max(0.0, (self.end_ns - self.arm_ns) / 1e9)

    @property
    def sources(self) -> tuple[str, ...]:
        return tuple(s for s in SOURCE_PREFERENCE if self.samples(s) is not None)

    @property
    def best_source(self) -> str | None:
        """The source the flight's headline figures come from (onboard, else telemetry)."""
        return next(iter(self.sources), None)

    def samples(self, source: str | None = None) -> FlightSamples | None:
        """The samples of `source` ("telemetry" / "onboard"; None: the best there is)."""
        if source is None:
            source = self.best_source
        if source == SOURCE_TELEMETRY:
            return self.telemetry
        if source == SOURCE_ONBOARD:
            return self.onboard
        return None

    def series(self, source: str | None = None) -> FlightSeries:
        """The samples of `source` as protocol.results.FlightSeries (empty when it has none)."""
        s = self.samples(source)
        step = is_step_scenario(self.scenario_def)
        if s is None:
            empty = np.zeros((0, 3))
            return FlightSeries(np.zeros(0), empty, empty, step_reference=step)
        return FlightSeries(s.t_s, s.eta_rad, s.eta_ref_rad, eta_true_rad=s.eta_true_rad, u_D_rad_s2=s.u_D_rad_s2,
                            saturated=s.saturated, per_tick=s.per_tick, step_reference=step)

    def with_notes(self, *notes: str) -> Flight:
        return dataclasses.replace(self, notes=self.notes + tuple(notes))


# --- the reference the vehicle flew: pure, from the setpoints sent ------------------------------

@dataclass(frozen=True, slots=True)
class HeldSetpoints:
    """The setpoints the vehicle accepted, sorted by the vehicle time they took effect (ns):
    vehicle_ns (n), euler_rad (n, 3); refused: how many it would refuse (not a unit
    quaternion); lockstep_reason: why they were placed at their own time_boot_ms (None: real
    time, placed at time_boot_ms plus the GCS -> vehicle clock offset)."""

    vehicle_ns: np.ndarray
    euler_rad: np.ndarray
    refused: int = 0
    lockstep_reason: str | None = None

    def at(self, v_ns: np.ndarray, timeout_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The setpoint in force at each vehicle time (ns): (n, 3) rad, has-setpoint mask,
        timed-out mask (more than timeout_ns after the last one: level, the vehicle's failsafe)."""
        v_ns = np.asarray(v_ns, dtype=np.int64)
        idx = np.searchsorted(self.vehicle_ns, v_ns, side="right") - 1
        has = idx >= 0
        ref = np.zeros((len(v_ns), 3))
        ref[has] = self.euler_rad[idx[has]]
        stale = np.zeros(len(v_ns), dtype=bool)
        stale[has] = (v_ns[has] - self.vehicle_ns[idx[has]]) > timeout_ns
        ref[stale] = 0.0
        return ref, has, stale


def setpoint_euler_rad(quaternions: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions (w, x, y, z) to (n, 3) ZYX Euler angles, row by row as the vehicle
    does (protocol.mapping.checked_quat_to_euler); NaN rows where it would refuse one."""
    q = np.asarray(quaternions, dtype=float).reshape(-1, 4)
    out = np.full((len(q), 3), np.nan)
    if not len(q):
        return out
    # a flight streams few distinct setpoints (held references): each distinct row is turned once
    # (rows compared by their bits, so a NaN row is one row and -0.0 is not 0.0)
    bits = np.ascontiguousarray(q).view(np.uint64)
    distinct, first, inverse = np.unique(bits, axis=0, return_index=True, return_inverse=True)
    turned = np.full((len(distinct), 3), np.nan)
    for k, i in enumerate(first):
        try:
            turned[k] = checked_quat_to_euler([float(c) for c in q[i]])
        except QuaternionError:
            continue
    out[:] = turned[np.asarray(inverse).reshape(-1)]
    return out


def held_setpoints(stamps_ms: np.ndarray, quaternions: np.ndarray, *, offset_ns: int = 0,
                   lockstep_reason: str | None = None) -> HeldSetpoints:
    """The reference the vehicle flew from the SET_ATTITUDE_TARGET frames sent: their
    time_boot_ms (n) and quaternion (n, 4, as on the wire: float32), each in force from its
    arrival on the vehicle clock, time_boot_ms + offset_ns (0 in lockstep, where the vehicle
    advances to a setpoint's time first and then takes it; in real time the median GCS ->
    vehicle clock offset). Quaternions the vehicle would refuse are left out (`refused`)."""
    return held_setpoints_euler(stamps_ms, setpoint_euler_rad(quaternions), offset_ns=offset_ns,
                                lockstep_reason=lockstep_reason)


def held_setpoints_euler(stamps_ms: np.ndarray, euler_rad: np.ndarray, *, offset_ns: int = 0,
                         lockstep_reason: str | None = None) -> HeldSetpoints:
    """`held_setpoints` from the setpoints already turned to Euler angles by
    `setpoint_euler_rad` (NaN rows: refused by the vehicle, left out)."""
    euler = np.asarray(euler_rad, dtype=float).reshape(-1, 3)
    ok = np.isfinite(euler).all(axis=1)
    v = np.asarray(stamps_ms, dtype=np.int64).reshape(-1)[ok] * 1_000_000 + int(offset_ns)
    order = np.argsort(v, kind="stable")
    return HeldSetpoints(v[order], euler[ok][order], int((~ok).sum()), lockstep_reason)


def hold_at(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """values (sorted by t_src, not empty) held at times t: the last at or before, else the first."""
    idx = np.clip(np.searchsorted(t_src, t, side="right") - 1, 0, len(t_src) - 1)
    held: np.ndarray = np.asarray(values)[idx]
    return held


def window_trace(v_ns: np.ndarray, values: np.ndarray, arm_ns: int, end_ns: int) -> Trace:
    """The samples in [arm, end) of vehicle time (ns), on seconds since arming, sorted, each
    time once (a time seen twice, e.g. a frame received twice, keeps its finite sample)."""
    v_ns = np.asarray(v_ns, dtype=np.int64)
    sel = (v_ns >= arm_ns) & (v_ns < end_ns)
    v = v_ns[sel]
    vals = np.asarray(values, dtype=float)[sel]
    finite = np.isfinite(vals) if vals.ndim == 1 else np.all(np.isfinite(vals), axis=1)
    order = np.lexsort((~finite, v))
    v, vals = v[order], vals[order]
    v, first = np.unique(v, return_index=True)
    return Trace((v - arm_ns) / 1e9, vals[first])


def is_step_scenario(scenario: Scenario | None) -> bool:
    """The reference is made of steps only (settling time and overshoot apply): Scenario.step_reference."""
    return scenario is not None and scenario.step_reference


def flight_result(flight: Flight, source: str | None = None, name: str | None = None) -> RunResult:
    """The flight's RunResult for `source` (None: the best it has), metrics by flight_metrics.

    name: the run's name (default `<scenario>-<controller>`; the report adds -2, -3 to repeats).
    """
    src = source or flight.best_source or SOURCE_TELEMETRY
    return RunResult(name=name or run_name(flight.scenario, flight.controller), scenario=flight.scenario,
                     controller=flight.controller, preset=flight.preset, seed=flight.seed, source=src,
                     armed_s=flight.armed_s, complete=flight.complete, metrics=flight_metrics(flight.series(src)),
                     notes=flight.notes, faults=flight.faults)


# --- gaps in a flight's telemetry: a stalled vehicle, a silent link ----------------------------

#: a gap is more than this many telemetry bundle periods without an ATTITUDE sample
GAP_PERIODS = 3
BUNDLE_PERIOD_NS = TELEMETRY_PERIOD_NS


@dataclass(frozen=True, slots=True)
class TelemetryGap:
    """A gap in a flight's telemetry: the vehicle time (ns since boot) and wall time (ns since the
    epoch) of the sample before it and of the one after; clock_shift_ns how much further behind
    the wall clock the vehicle's clock is after it than before (the least delayed sample of
    the stretch on each side: 0 for frames lost or a ground station that paused, the
    stall's length for a vehicle whose clock stopped, negative for one that jumped ahead)."""

    vehicle_before_ns: int
    vehicle_after_ns: int
    wall_before_ns: int
    wall_after_ns: int
    clock_shift_ns: int = 0

    @property
    def wall_s(self) -> float:
        return (self.wall_after_ns - self.wall_before_ns) / 1e9

    @property
    def vehicle_s(self) -> float:
        return (self.vehicle_after_ns - self.vehicle_before_ns) / 1e9

    @property
    def stalled(self) -> bool:
        """The vehicle's clock did not move with the wall clock (stopped, or jumped ahead)."""
        return abs(self.clock_shift_ns) > GAP_PERIODS * BUNDLE_PERIOD_NS


def telemetry_gaps(vehicle_ns: np.ndarray, wall_ns: np.ndarray, *, lockstep: bool,
                   period_ns: int = BUNDLE_PERIOD_NS, periods: int = GAP_PERIODS) -> list[TelemetryGap]:
    """The gaps of a flight's telemetry (samples sorted by vehicle time, wall ns when each
    arrived): more than `periods` bundle periods between two samples on the vehicle clock (frames
    lost, or the vehicle's clock jumped), or (real time only: a lockstep vehicle's clock waits for
    the ground station by design) on the wall clock with the vehicle's clock behind by as much
    after it (a stalled vehicle; a ground station that paused has the frames it missed queued,
    its clock offset unchanged: no gap). The period is the longer of `period_ns` and the
    samples' median spacing."""
    v = np.asarray(vehicle_ns, dtype=np.int64)
    w = np.asarray(wall_ns, dtype=np.int64)
    if len(v) < 2:
        return []
    dv, dw = np.diff(v), np.diff(w)
    # a vehicle asked for a slower ATTITUDE (MAV_CMD_SET_MESSAGE_INTERVAL) has a longer period
    moving = dv[dv > 0]
    limit = periods * max(period_ns, int(np.median(moving)) if len(moving) else 0)
    lag = w - v  # how far the vehicle's clock is behind the wall clock, plus each frame's delay
    cand = np.nonzero((dv > limit) | ((dw > limit) if not lockstep else False))[0]
    bounds = [0, *(int(i) + 1 for i in cand), len(v)]
    out = []
    for k, i in enumerate(cand):
        shift = 0
        if not lockstep:  # the least delayed frame of the stretch on each side gives the clock offset
            shift = int(lag[bounds[k + 1]:bounds[k + 2]].min() - lag[bounds[k]:bounds[k + 1]].min())
        if dv[i] <= limit and abs(shift) <= limit:
            continue  # the ground station paused: the vehicle's frames waited for it
        out.append(TelemetryGap(int(v[i]), int(v[i + 1]), int(w[i]), int(w[i + 1]), shift))
    return out


def gap_faults(gaps: list[TelemetryGap], arm_ns: int) -> tuple[list[Fault], list[str]]:
    """The faults of a flight's telemetry gaps and the note each puts beside the figures."""
    faults, notes = [], []
    for g in gaps:
        at_s = (g.vehicle_before_ns - arm_ns) / 1e9
        if g.stalled:
            how = "stopped" if g.clock_shift_ns > 0 else "jumped"
            text = (f"the vehicle's clock {how}: {g.vehicle_s:.2f} s of vehicle time over {g.wall_s:.2f} s of "
                    "wall time without telemetry")
            faults.append(Fault(FAULT_STALL, text, at_s, g.wall_before_ns, g.wall_s))
        else:
            text = f"no telemetry for {g.vehicle_s:.2f} s of vehicle time"
            faults.append(Fault(FAULT_TELEMETRY_GAP, text, at_s, g.wall_before_ns, g.vehicle_s))
        notes.append(f"telemetry gap {max(g.wall_s, g.vehicle_s):.1f} s at {at_s:.1f} s ({text}): the "
                     "telemetry figures exclude it" + ("; the setpoints are placed on the vehicle clock on each "
                                                       "side of it separately" if g.stalled else ""))
    return faults, notes




# --- faults from the ground station's events ---------------------------------------------------

#: how the vehicle's STATUSTEXT begins when its onboard log stops (docs/architecture.md, "Faults of a flight")
ONBOARD_LOG_STOPPED_TEXT = "onboard log stopped"
#: STATUSTEXT severities at or below this are errors (MAV_SEVERITY_ERROR = 3)
_SEVERITY_ERROR = 3


#: how far (ns) from a refused command's report the vehicle's STATUSTEXT saying why is looked for
_REASON_WINDOW_NS = 2_000_000_000


def _vehicle_reason(events: list[tuple[int, GcsEventBase]], wall_ns: int, kind: str) -> str | None:
    """The vehicle's own words for refusing a scenario event of `kind` (its STATUSTEXT
    `<kind> refused: ...`, near the report of the refusal), if it said any."""
    for w, ev in events:
        if (isinstance(ev, StatusText) and abs(w - wall_ns) <= _REASON_WINDOW_NS
                and ev.text.lower().startswith(f"{kind} refused")):
            return ev.text
    return None


def event_faults(events: list[tuple[int, GcsEventBase]], time_s: Callable[[int], float | None]) -> list[Fault]:
    """The faults the ground station's events of one flight tell (events: (wall ns, event), in
    order, those between its arming and its end): the vehicle lost, the link lost and regained, a
    scenario event refused, the onboard log stopped. time_s(wall_ns): vehicle time since arming."""
    out: list[Fault] = []
    lost: tuple[int, LinkLost] | None = None
    vehicle_lost = False
    for wall, ev in events:
        if isinstance(ev, VehicleLost):
            vehicle_lost = True
            out.append(Fault(FAULT_VEHICLE_LOST, ev.reason or ev.text, time_s(wall), wall, None))
        elif isinstance(ev, LinkLost):
            lost = (wall, ev)
        elif isinstance(ev, LinkRegained) and lost is not None:
            w0, l_ev = lost
            silent_s = l_ev.silence_s + (wall - w0) / 1e9
            start = w0 - int(l_ev.silence_s * 1e9)
            out.append(Fault(FAULT_LINK_LOST, f"no frame from the vehicle for {silent_s:.2f} s, then regained",
                             time_s(start), start, silent_s))
            lost = None
        elif isinstance(ev, CommandFailed) and ev.event is not None:
            at = ev.at_s if ev.at_s is not None else time_s(wall)
            why = _vehicle_reason(events, wall, ev.event)
            out.append(Fault(FAULT_EVENT_REFUSED, ev.text + (f" ({why})" if why else ""), at, wall, None))
        elif (isinstance(ev, StatusText) and ev.severity <= _SEVERITY_ERROR
              and ev.text.lower().startswith(ONBOARD_LOG_STOPPED_TEXT)):
            out.append(Fault(FAULT_ONBOARD_LOG_STOPPED, ev.text, time_s(wall), wall, None))
    if lost is not None and not vehicle_lost:
        w0, l_ev = lost
        start = w0 - int(l_ev.silence_s * 1e9)
        out.append(Fault(FAULT_LINK_LOST, f"{l_ev.text}; not regained before the flight ended", time_s(start),
                         start, None))
    return out


def flight_faults(events: list[tuple[int, GcsEventBase]], arm_wall_ns: int | None, arm_ns: int,
                  att_vehicle_ns: np.ndarray | None, att_wall_ns: np.ndarray | None, *,
                  lockstep: bool) -> list[Fault]:
    """A flight's faults while it is live (the TUI's last flight; a recording's are read by
    gcs.report.recording): `event_faults` of its events (times from the wall clock since
    arming) and `gap_faults` of its ATTITUDE samples (vehicle ns since boot, wall ns), in time order."""

    def time_s(wall_ns: int) -> float | None:
        return None if arm_wall_ns is None else (wall_ns - arm_wall_ns) / 1e9

    faults = event_faults(events, time_s)
    if att_vehicle_ns is not None and att_wall_ns is not None and len(att_vehicle_ns):
        v = np.asarray(att_vehicle_ns).astype(np.int64)
        w = np.asarray(att_wall_ns).astype(np.int64)
        sel = v >= arm_ns
        order = np.argsort(v[sel], kind="stable")
        faults += gap_faults(telemetry_gaps(v[sel][order], w[sel][order], lockstep=lockstep), arm_ns)[0]
    return sorted(faults, key=lambda f: f.wall_ns if f.wall_ns is not None else 0)
