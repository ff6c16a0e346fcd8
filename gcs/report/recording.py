"""Flights from a GCS recording (`gcs-*.mcap`): one per arming to disarming.

Arming and disarming, best first: the `/gcs/events` Armed / Disarmed events (the
vehicle's time_boot_ms); else the COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM the GCS sent;
else the edges of the HEARTBEAT armed flag (both placed on the vehicle clock through the
wall-clock -> vehicle-clock map that ATTITUDE's log_time and time_boot_ms give). Each
arming is paired with the first disarming after it and before the next arming.

What the flight was comes from the ScenarioStarted event of that arming (scenario,
controller, preset, seed, duration, the scenario's TOML), matched by its
arm_time_boot_ms or else by log time; missing fields from the last PARAM_VALUE before
arming (CTRL_TYPE, CTRL_PRESET, SIM_SEED), then the recording's metadata. A flight is
complete when its ScenarioEnded says ok and its scenario_time_s reached the duration.

The reference is the raw setpoint the vehicle held: every SET_ATTITUDE_TARGET the GCS
sent, its quaternion turned into Euler angles by the vehicle's own function
(protocol.mapping.checked_quat_to_euler; the ones it would refuse are left out), held
from its arrival on the vehicle clock: in lockstep at its time_boot_ms (the vehicle
advances to it first), in real time at its time_boot_ms plus the median offset between
the GCS's clock and the vehicle's; level after FS_SP_TIMEOUT without one, as the
vehicle's failsafe does. Each ATTITUDE sample (vehicle time) in the window is compared
with the setpoint in force at that time; u_D is DEBUG_VECT "UD" held at the sample times.
A real-time vehicle that stalled (its clock stopped while the wall clock moved: a telemetry
gap, gcs.flights.telemetry_gaps) has a new clock offset after the stall: the offset is
taken on each side of every stall separately, and a setpoint sent during one takes effect
when the vehicle resumed.

Faults (protocol.results.Fault; docs/architecture.md, "Faults of a flight"): from the events
between a flight's arming and its end (gcs.flights.event_faults: the vehicle lost, the
link lost and regained, a scenario event refused, the vehicle's `onboard log stopped`
STATUSTEXT), from SYS_STATUS (the LOGGING health bit clear) and from the telemetry's gaps. A
flight whose vehicle was lost is not complete.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.events import Armed, Disarmed, GcsEventBase, ScenarioEnded, ScenarioStarted, VehicleFound
from gcs.flights import (
    ONBOARD_LOG_STOPPED_TEXT,
    SOURCE_TELEMETRY,
    Flight,
    FlightSamples,
    HeldSetpoints,
    TelemetryGap,
    Trace,
    event_faults,
    gap_faults,
    held_setpoints_euler,
    hold_at,
    setpoint_euler_rad,
    telemetry_gaps,
    window_trace,
)
from gcs.logread import channel_counts, open_log, read_columns, read_events_detailed
from gcs.params_cache import decode_param_value
from gcs.report.controllers import controller_name_of
from protocol.link import DEBUG_VECT_NAMES
from protocol.logschema import mavlink_topic
from protocol.params import PRESET_NAMES
from protocol.params import default as param_default
from protocol.results import FAULT_LINK_LOST, FAULT_ONBOARD_LOG_STOPPED, FAULT_VEHICLE_LOST, Fault
from protocol.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
from protocol.vehicle_state import HEALTH_ONBOARD_LOG

T_ATTITUDE = mavlink_topic("rx", "ATTITUDE")
T_TARGET = mavlink_topic("rx", "ATTITUDE_TARGET")
T_DEBUG = mavlink_topic("rx", "DEBUG_VECT")
T_ACTUATORS = mavlink_topic("rx", "ACTUATOR_OUTPUT_STATUS")
T_HEARTBEAT = mavlink_topic("rx", "HEARTBEAT")
T_SYSTEM_TIME = mavlink_topic("rx", "SYSTEM_TIME")
T_PARAM = mavlink_topic("rx", "PARAM_VALUE")
T_SYS_STATUS = mavlink_topic("rx", "SYS_STATUS")
T_SETPOINT = mavlink_topic("tx", "SET_ATTITUDE_TARGET")
T_COMMAND = mavlink_topic("tx", "COMMAND_LONG")

#: the topics (and fields) a recording's flights are read from
RECORDING_TOPICS: dict[str, tuple[str, ...]] = {
    T_ATTITUDE: ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    T_TARGET: ("q", "body_roll_rate", "body_pitch_rate", "body_yaw_rate"),
    T_DEBUG: ("name", "x", "y", "z"),
    T_ACTUATORS: ("actuator",),
    T_SETPOINT: ("time_boot_ms", "q"),
    T_COMMAND: ("command", "param1"),
    T_HEARTBEAT: ("base_mode",),
    T_SYSTEM_TIME: ("time_boot_ms",),
    T_PARAM: ("param_id", "param_value", "param_type"),
    T_SYS_STATUS: ("onboard_control_sensors_present", "onboard_control_sensors_health"),
}

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_MODE_FLAG_SAFETY_ARMED = 128
_MS = 1_000_000
_S = 1_000_000_000
#: the figures' DEBUG_VECT keys
DEBUG_KEYS = {"FC": "f_c", "FV": "fv_hat", "GAIN": "gain", "UD": "u_D", "DIST": "dist"}
assert set(DEBUG_KEYS) == set(DEBUG_VECT_NAMES)
#: a ScenarioStarted may be logged this long before the arming it belongs to
_EVENT_SLACK_NS = 1_000_000_000
MANUAL = "manual"


class ClockMap:
    """Wall clock (log_time) -> vehicle clock, interpolated from received telemetry; slope 1 outside."""

    def __init__(self, wall_ns: np.ndarray, vehicle_ns: np.ndarray):
        order = np.argsort(wall_ns, kind="stable")
        self.base_w = int(wall_ns[order[0]]) if len(order) else 0
        self.base_v = int(vehicle_ns[order[0]]) if len(order) else 0
        self.w = (np.asarray(wall_ns)[order] - self.base_w).astype(float)
        self.v = (np.asarray(vehicle_ns)[order] - self.base_v).astype(float)

    def __bool__(self) -> bool:
        return len(self.w) > 0

    def __call__(self, wall_ns: np.ndarray | list[int]) -> np.ndarray:
        w = (np.asarray(wall_ns, dtype=np.int64) - self.base_w).astype(float)
        out = np.interp(w, self.w, self.v)
        lo, hi = w < self.w[0], w > self.w[-1]
        out[lo] = self.v[0] + (w[lo] - self.w[0])
        out[hi] = self.v[-1] + (w[hi] - self.w[-1])
        ticks: np.ndarray = np.rint(out).astype(np.int64) + self.base_v
        return ticks


@dataclass(frozen=True, slots=True)
class _Edge:
    """An arming or a disarming: vehicle time, wall time (None: unknown), how it was found."""

    vehicle_ns: int
    wall_ns: int | None
    how: str
    lockstep: bool = False


@dataclass(frozen=True, slots=True)
class RecordedEvent:
    """One typed /gcs/events record and its wall-clock log time (ns since the Unix epoch)."""

    log_time_ns: int
    event: GcsEventBase


@dataclass
class _Recording:
    path: Path
    metadata: dict[str, str]
    counts: dict[str, int]
    events: list[RecordedEvent]
    bad_events: int
    cols: dict[str, dict[str, np.ndarray]]


def read_recording_flights(path: Path) -> list[Flight]:
    """See gcs.report.recording.flights_from_recording."""
    with open_log(path) as log:
        counts = channel_counts(log)
        got = read_events_detailed(log)
        events = [RecordedEvent(int(lt), ev) for lt, ev in got.events]
        wanted = {t: f for t, f in RECORDING_TOPICS.items() if counts.get(t)}
        cols = read_columns(log, wanted)
        rec = _Recording(path, log.metadata, counts, events, got.undecodable, cols)
    return _flights(rec)


# --- small readers ----------------------------------------------------------------------------

def _vec3(cols: dict[str, np.ndarray], names: tuple[str, str, str]) -> np.ndarray:
    return np.column_stack([np.asarray(cols[n], dtype=float) for n in names])


def _json_params(md: dict[str, str]) -> dict[str, float]:
    import json

    text = md.get("params")
    if not text:
        return {}
    try:
        v = json.loads(text)
    except ValueError:
        return {}
    if not isinstance(v, dict):
        return {}
    return {str(k): float(x) for k, x in v.items() if isinstance(x, (int, float)) and not isinstance(x, bool)}


def _param_before(rec: _Recording, name: str, wall_ns: int | None) -> float | None:
    """The vehicle's last PARAM_VALUE of `name` logged before wall_ns (any time if None)."""
    p = rec.cols.get(T_PARAM)
    if p is None or not len(p["log_time_ns"]):
        return None
    ids = np.array([str(x).rstrip("\0") for x in p["param_id"]], dtype=object)
    sel = ids == name
    if wall_ns is not None:
        sel &= p["log_time_ns"] <= wall_ns
    idx = np.nonzero(sel)[0]
    if not len(idx):
        return None
    v = float(np.asarray(p["param_value"], dtype=float)[idx[-1]])
    ptype = p["param_type"][idx[-1]] if "param_type" in p else None
    if isinstance(ptype, (int, float)) and math.isfinite(ptype):
        v = decode_param_value(v, int(ptype))  # integers bytewise (docs/link.md, "Flight modes")
    return v if math.isfinite(v) else None


def _name_of(index: float | None, names: tuple[str, ...]) -> str | None:
    if index is None or not float(index).is_integer():
        return None
    i = int(index)
    return names[i] if 0 <= i < len(names) else None


def _scenario_def(rec: _Recording, started: ScenarioStarted | None, notes: list[str]) -> Scenario | None:
    """The scenario flown, rebuilt: its recorded TOML, else the metadata's, else a shipped one by name."""
    md = rec.metadata
    name = started.scenario if started is not None else (md.get("scenario") or "")
    arg = md.get("scenario_arg") or ""
    base = Path(arg).parent if arg.endswith(".toml") else None
    texts = []
    if started is not None and started.scenario_toml:
        texts.append((started.scenario_toml, f"{rec.path.name}: scenario_start"))
    if md.get("scenario_toml") and (not name or md.get("scenario") == name):
        texts.append((md["scenario_toml"], f"{rec.path.name} metadata"))
    for text, source in texts:
        try:
            return parse_scenario(text, source=source, base_dir=base)
        except ScenarioError:
            continue  # e.g. a csv segment naming a file beside the original
    for cand in ([arg] if arg and (not name or md.get("scenario") == name) else []) + ([name] if name else []):
        try:
            return load_scenario(cand)
        except (ScenarioError, OSError):
            continue
    if name:
        notes.append(f"scenario {name!r} cannot be rebuilt here: no paper figures, no cut at its duration")
    return None


# --- arming and disarming ---------------------------------------------------------------------

def _edges(rec: _Recording, clock: ClockMap) -> tuple[list[_Edge], list[list[_Edge]]]:
    """(armings from the best source that has any, disarmings by source best first)."""
    arm_sources: list[list[_Edge]] = []
    disarm_sources: list[list[_Edge]] = []
    arms, disarms = [], []
    for re_ in rec.events:
        ev = re_.event
        if isinstance(ev, Armed):
            arms.append(_Edge(ev.time_boot_ms * _MS, re_.log_time_ns, "arm event (vehicle time)", ev.lockstep))
        elif isinstance(ev, Disarmed):
            if ev.time_boot_ms is not None:
                disarms.append(_Edge(ev.time_boot_ms * _MS, re_.log_time_ns, "disarm event"))
            elif clock:
                disarms.append(_Edge(int(clock([re_.log_time_ns])[0]), re_.log_time_ns,
                                     "disarm event (log time mapped to the vehicle clock)"))
    arm_sources.append(arms)
    disarm_sources.append(disarms)
    cmd = rec.cols.get(T_COMMAND)
    if cmd is not None and clock and len(cmd["log_time_ns"]):
        sel = np.asarray(cmd["command"]) == MAV_CMD_COMPONENT_ARM_DISARM
        p1 = np.asarray(cmd["param1"], dtype=float)[sel]
        lt = cmd["log_time_ns"][sel]
        v = clock(lt)
        how = "COMMAND_LONG arm (log time mapped to the vehicle clock)"
        arm_sources.append([_Edge(int(x), int(w), how) for x, w in zip(v[p1 >= 0.5], lt[p1 >= 0.5])])
        disarm_sources.append([_Edge(int(x), int(w), "COMMAND_LONG disarm") for x, w in zip(v[p1 < 0.5], lt[p1 < 0.5])])
    hb = rec.cols.get(T_HEARTBEAT)
    if hb is not None and clock and len(hb["log_time_ns"]):
        armed = (np.asarray(hb["base_mode"], dtype=np.int64) & MAV_MODE_FLAG_SAFETY_ARMED) != 0
        edges = np.nonzero(np.diff(armed.astype(int)))[0] + 1
        lt = hb["log_time_ns"]
        v = clock(lt[edges]) if len(edges) else np.zeros(0, np.int64)
        how = "HEARTBEAT armed flag (+-1 s)"
        hb_arms = [_Edge(int(x), int(lt[e]), how) for x, e in zip(v, edges) if armed[e]]
        if armed[0]:
            hb_arms.insert(0, _Edge(int(clock(lt[:1])[0]), int(lt[0]), "armed from the start of the recording"))
        arm_sources.append(hb_arms)
        disarm_sources.append([_Edge(int(x), int(lt[e]), "HEARTBEAT disarmed") for x, e in zip(v, edges)
                               if not armed[e]])
    found = next((sorted(a, key=lambda e: e.vehicle_ns) for a in arm_sources if a), [])
    return found, disarm_sources


def _lockstep_reason(rec: _Recording, arm: _Edge, stamps_ms: np.ndarray) -> str | None:
    """Why the recording is a lockstep flight (None: it is flown in real time)."""
    if arm.lockstep:
        return "the arm event says so"
    if str(rec.metadata.get("lockstep", "")).strip().lower() in ("1", "true", "yes"):
        return "the metadata says so"
    st = rec.cols.get(T_SYSTEM_TIME)
    if st is None or not len(stamps_ms) or not len(st["log_time_ns"]):
        return None
    acked = np.isin(stamps_ms, np.asarray(st["time_boot_ms"], dtype=np.int64))
    return "SYSTEM_TIME acknowledges the setpoints' times" if acked.mean() >= 0.5 else None


# --- the reference ------------------------------------------------------------------------------

def held_setpoints(rec: _Recording, clock: ClockMap, first_arm: _Edge | None,
                   stalls: Sequence[TelemetryGap] = ()) -> HeldSetpoints | None:
    """The recording's setpoints as the vehicle held them (gcs.flights.held_setpoints_euler):
    in lockstep at their own time_boot_ms, in real time shifted by the median GCS -> vehicle
    clock offset that the telemetry gives, taken between the vehicle's stalls (`stalls`, sorted
    by wall time) separately; a setpoint sent during a stall takes effect when the vehicle resumed."""
    sp = rec.cols.get(T_SETPOINT)
    if sp is None or not len(sp["log_time_ns"]):
        return None
    euler = setpoint_euler_rad(np.asarray(sp["q"], dtype=float).reshape(-1, 4))
    ok = np.isfinite(euler).all(axis=1)
    stamps = np.asarray(sp["time_boot_ms"], dtype=np.int64)
    why = _lockstep_reason(rec, first_arm, stamps[ok]) if first_arm is not None else None
    tbm = stamps[ok] * _MS
    if why or not clock or not len(tbm):
        return held_setpoints_euler(stamps, euler, offset_ns=0, lockstep_reason=why)
    lt = np.asarray(sp["log_time_ns"], dtype=np.int64)[ok]
    raw = clock(lt) - tbm
    if not stalls:
        return held_setpoints_euler(stamps, euler, offset_ns=int(np.median(raw)), lockstep_reason=why)
    after = np.array([g.wall_after_ns for g in stalls], dtype=np.int64)
    before = np.array([g.wall_before_ns for g in stalls], dtype=np.int64)
    seg = np.searchsorted(before, lt, side="left")  # a setpoint sent during stall k belongs after it
    inside = np.zeros(len(lt), dtype=bool)
    for b, a in zip(before, after):
        inside |= (lt > b) & (lt <= a)
    v = np.zeros(len(lt), dtype=np.int64)
    for k in range(len(stalls) + 1):
        sel = seg == k
        if not sel.any():
            continue
        clean = sel & ~inside
        off = int(np.median(raw[clean] if clean.any() else raw[sel]))
        v[sel] = tbm[sel] + off
        if k > 0:
            v[sel] = np.maximum(v[sel], stalls[k - 1].vehicle_after_ns)
    placed = np.full(len(stamps), -1, dtype=np.int64)
    placed[np.nonzero(ok)[0]] = v
    # held_setpoints_euler places each one at stamp x 1 ms + offset: stamps in ns, offset 0
    return _held_at(placed, euler, ok)


def _held_at(vehicle_ns: np.ndarray, euler: np.ndarray, ok: np.ndarray) -> HeldSetpoints:
    """HeldSetpoints from setpoints already placed on the vehicle clock (ns; rows not ok refused)."""
    v = vehicle_ns[ok]
    order = np.argsort(v, kind="stable")
    return HeldSetpoints(v[order], euler[ok][order], int((~ok).sum()), None)


def _stalls(att: dict[str, np.ndarray] | None, lockstep: bool) -> list[TelemetryGap]:
    """The recording's stalls (the vehicle's clock stopped or jumped: real time only), by wall time."""
    if att is None or lockstep or len(att["log_time_ns"]) < 2:
        return []
    lt = np.asarray(att["log_time_ns"], dtype=np.int64)
    order = np.argsort(lt, kind="stable")
    gaps = telemetry_gaps(np.asarray(att["publish_time_ns"], dtype=np.int64)[order], lt[order], lockstep=False)
    return [g for g in gaps if g.stalled]


# --- the flights ----------------------------------------------------------------------------------

def _match_started(rec: _Recording, arm: _Edge, next_arm: _Edge | None) -> tuple[ScenarioStarted | None, int | None]:
    starts = [(r.log_time_ns, r.event) for r in rec.events if isinstance(r.event, ScenarioStarted)]
    for lt, ev in starts:
        if ev.arm_time_boot_ms and ev.arm_time_boot_ms * _MS == arm.vehicle_ns:
            return ev, lt
    if arm.wall_ns is None:
        return None, None
    hi = next_arm.wall_ns if next_arm is not None and next_arm.wall_ns is not None else None
    for lt, ev in starts:
        if lt >= arm.wall_ns - _EVENT_SLACK_NS and (hi is None or lt < hi):
            return ev, lt
    return None, None


def _match_ended(rec: _Recording, arm: _Edge, started_lt: int | None,
                 next_arm: _Edge | None) -> tuple[ScenarioEnded | None, int | None]:
    ends = [(r.log_time_ns, r.event) for r in rec.events if isinstance(r.event, ScenarioEnded)]
    for lt, ev in ends:
        if ev.arm_time_boot_ms and ev.arm_time_boot_ms * _MS == arm.vehicle_ns:
            return ev, lt
    lo = started_lt if started_lt is not None else arm.wall_ns
    if lo is None:
        return None, None
    hi = next_arm.wall_ns if next_arm is not None and next_arm.wall_ns is not None else None
    return next(((ev, lt) for lt, ev in ends if lt >= lo and (hi is None or lt < hi)), (None, None))


def _identity(rec: _Recording, arm: _Edge) -> tuple[int | None, int | None]:
    found = [r for r in rec.events if isinstance(r.event, VehicleFound)
             and (arm.wall_ns is None or r.log_time_ns <= arm.wall_ns)]
    if not found:
        found = [r for r in rec.events if isinstance(r.event, VehicleFound)]
    if not found:
        return None, None
    ev = found[-1].event
    assert isinstance(ev, VehicleFound)
    return ev.sysid, ev.compid


def _flights(rec: _Recording) -> list[Flight]:
    md = rec.metadata
    att = rec.cols.get(T_ATTITUDE)
    if att is not None and len(att["log_time_ns"]):
        att_v = att["publish_time_ns"]
        clock = ClockMap(att["log_time_ns"], att_v)
    else:
        att = None
        att_v = np.zeros(0, np.int64)
        clock = ClockMap(np.zeros(0, np.int64), np.zeros(0, np.int64))
    arms, disarm_sources = _edges(rec, clock)
    if not arms:
        return []
    setpoints = held_setpoints(rec, clock, arms[0])
    stalls = _stalls(att, setpoints is None or setpoints.lockstep_reason is not None)
    if stalls:
        setpoints = held_setpoints(rec, clock, arms[0], stalls)
    params_md = _json_params(md)
    shared_notes: list[str] = []
    if rec.bad_events:
        shared_notes.append(f"{rec.bad_events} /gcs/events record(s) that are not a known event left out")
    if att is None:
        have = ", ".join(f"{t} ({n})" for t, n in sorted(rec.counts.items()) if n) or "no messages at all"
        shared_notes.append(f"no telemetry: the recording has no {T_ATTITUDE} messages ({have})")
    if setpoints is not None and setpoints.refused:
        shared_notes.append(f"{setpoints.refused} setpoint(s) the vehicle refuses (not a unit quaternion) left out")
    if setpoints is not None and setpoints.lockstep_reason:
        shared_notes.append(f"lockstep ({setpoints.lockstep_reason}): setpoints placed at their time_boot_ms "
                            "(the vehicle's clock)")
    any_started = any(isinstance(r.event, ScenarioStarted) for r in rec.events)
    flights = []
    last_v = int(att_v.max()) + _MS if len(att_v) else None
    for i, arm in enumerate(arms):
        notes = list(shared_notes)
        nxt = arms[i + 1] if i + 1 < len(arms) else None
        limit = nxt.vehicle_ns if nxt is not None else None
        disarm = None
        for dis in disarm_sources:
            later = [d for d in dis if d.vehicle_ns > arm.vehicle_ns and (limit is None or d.vehicle_ns <= limit)]
            if later:
                disarm = min(later, key=lambda d: d.vehicle_ns)
                break
        if disarm is not None:
            end_ns = disarm.vehicle_ns
        else:
            end_ns = limit if limit is not None else max(last_v or arm.vehicle_ns, arm.vehicle_ns)
            notes.append("no disarming recorded: the flight's window ends "
                         + ("at the next arming" if limit is not None else "with the recording"))
        started, started_lt = _match_started(rec, arm, nxt)
        ended, ended_lt = _match_ended(rec, arm, started_lt, nxt)
        if started is None and not any_started and len(arms) == 1 and md.get("scenario"):
            notes.append("no scenario_start event: the scenario named in the recording's metadata")
            scen = _scenario_def(rec, None, notes)
            name = md["scenario"]
        elif started is None:
            scen, name = None, MANUAL
        else:
            scen = _scenario_def(rec, started, notes)
            name = started.scenario or (scen.name if scen else MANUAL)
        duration_s = (started.duration_s if started is not None and started.duration_s > 0 else
                      (scen.duration_s if scen is not None else None))
        if duration_s is not None:
            end_ns = min(end_ns, arm.vehicle_ns + int(round(duration_s * _S)))
        if started is not None:
            complete = bool(ended is not None and ended.ok and duration_s is not None
                            and ended.scenario_time_s >= duration_s - 1e-3)
            if not complete:
                why = ("no scenario_end recorded" if ended is None else
                       f"stopped at {ended.scenario_time_s:g} s of {duration_s if duration_s is not None else '?'} s"
                       + (f": {ended.error}" if ended.error else ""))
                notes.append(f"cut short ({why})")
        elif name != MANUAL and duration_s is not None:
            complete = disarm is not None and (end_ns - arm.vehicle_ns) >= int(round(duration_s * _S)) - _MS
        else:
            complete = disarm is not None
        controller = (started.controller if started is not None and started.controller else None) \
            or controller_name_of(_param_before(rec, "CTRL_TYPE", arm.wall_ns)) \
            or (md.get("controller") or "").strip().lower() or controller_name_of(params_md.get("CTRL_TYPE")) \
            or "unknown"
        preset = (started.preset if started is not None and started.preset else None) \
            or _name_of(_param_before(rec, "CTRL_PRESET", arm.wall_ns), PRESET_NAMES) \
            or md.get("preset") or md.get("baselines") or _name_of(params_md.get("CTRL_PRESET"), PRESET_NAMES) or ""
        seed_v = (started.seed if started is not None and started.seed is not None else None)
        if seed_v is None:
            p = _param_before(rec, "SIM_SEED", arm.wall_ns)
            p = p if p is not None else params_md.get("SIM_SEED")
            seed_v = int(p) if p is not None else None
        timeout_s = _param_before(rec, "FS_SP_TIMEOUT", arm.wall_ns) or params_md.get("FS_SP_TIMEOUT") \
            or param_default("FS_SP_TIMEOUT")
        sysid, compid = _identity(rec, arm)
        lockstep = (setpoints.lockstep_reason is not None) if setpoints is not None else arm.lockstep
        end_wall = ended_lt if ended_lt is not None else (nxt.wall_ns if nxt is not None else None)
        faults = _faults(rec, att, clock, arm, end_ns, end_wall, lockstep, notes)
        if complete and any(f.kind == FAULT_VEHICLE_LOST for f in faults):
            complete = False
            notes.append("cut short (the vehicle stopped answering)")
        telemetry = None
        if att is not None:
            telemetry = _telemetry(rec, att, setpoints, arm.vehicle_ns, end_ns, int(timeout_s * _S), notes)
        flights.append(Flight(
            path=rec.path, index=i, scenario=name, controller=controller, preset=preset, seed=seed_v,
            arm_ns=arm.vehicle_ns, end_ns=end_ns, complete=complete, armed_from=arm.how, scenario_def=scen,
            lockstep=lockstep, sysid=sysid, compid=compid, arm_wall_ns=arm.wall_ns, telemetry=telemetry,
            notes=tuple(notes), faults=tuple(faults)))
    return flights


def _faults(rec: _Recording, att: dict[str, np.ndarray] | None, clock: ClockMap, arm: _Edge, end_ns: int,
            end_wall: int | None, lockstep: bool, notes: list[str]) -> list[Fault]:
    """What happened to the flight between its arming and its end (see the module docstring), in
    time order; the notes its telemetry gaps put beside the figures go to `notes`."""
    lo = arm.wall_ns

    def inside(lt: int) -> bool:
        return (lo is None or lt >= lo) and (end_wall is None or lt <= end_wall)

    def time_s(wall_ns: int) -> float | None:
        return float(clock([wall_ns])[0] - arm.vehicle_ns) / 1e9 if clock else None

    events = [(r.log_time_ns, r.event) for r in rec.events if inside(r.log_time_ns)]
    faults = event_faults(events, time_s)
    sys_status = rec.cols.get(T_SYS_STATUS)
    if sys_status is not None and not any(f.kind == FAULT_ONBOARD_LOG_STOPPED for f in faults):
        lt = np.asarray(sys_status["log_time_ns"], dtype=np.int64)
        present = np.asarray(sys_status["onboard_control_sensors_present"], dtype=np.int64)
        health = np.asarray(sys_status["onboard_control_sensors_health"], dtype=np.int64)
        bad = (present & HEALTH_ONBOARD_LOG != 0) & (health & HEALTH_ONBOARD_LOG == 0)
        bad &= np.array([inside(int(x)) for x in lt], dtype=bool) if len(lt) else bad
        if bad.any():
            first = int(lt[np.nonzero(bad)[0][0]])
            faults.append(Fault(FAULT_ONBOARD_LOG_STOPPED, f"{ONBOARD_LOG_STOPPED_TEXT}: SYS_STATUS says the "
                                "onboard log is not healthy (LOGGING)", time_s(first), first))
    if att is not None:
        v = np.asarray(att["publish_time_ns"], dtype=np.int64)
        w = np.asarray(att["log_time_ns"], dtype=np.int64)
        sel = (v >= arm.vehicle_ns) & (v < end_ns)
        order = np.argsort(v[sel], kind="stable")
        gap_f, gap_notes = gap_faults(telemetry_gaps(v[sel][order], w[sel][order], lockstep=lockstep),
                                      arm.vehicle_ns)
        faults += gap_f
        notes += gap_notes
    vehicle_lost = [f for f in faults if f.kind == FAULT_VEHICLE_LOST]
    if vehicle_lost:
        # what follows the vehicle's loss is the loss itself, not a gap or a lost link of its own
        t_lost = vehicle_lost[0].wall_ns or 0
        faults = [f for f in faults if f.kind == FAULT_VEHICLE_LOST or (f.wall_ns or 0) < t_lost - int(_S)
                  or f.kind != FAULT_LINK_LOST]
    return sorted(faults, key=lambda f: (f.wall_ns if f.wall_ns is not None else 0))


def _telemetry(rec: _Recording, att: dict[str, np.ndarray], setpoints: HeldSetpoints | None, arm_ns: int,
               end_ns: int, timeout_ns: int, notes: list[str]) -> FlightSamples:
    v_att = att["publish_time_ns"]
    eta_tr = window_trace(v_att, _vec3(att, ("roll", "pitch", "yaw")), arm_ns, end_ns)
    traces: dict[str, Trace] = {
        "eta": eta_tr,
        "sigma": window_trace(v_att, _vec3(att, ("rollspeed", "pitchspeed", "yawspeed")), arm_ns, end_ns)}
    tg = rec.cols.get(T_TARGET)
    if tg is not None and len(tg["log_time_ns"]):
        traces["eta_r1"] = window_trace(tg["publish_time_ns"], setpoint_euler_rad(np.asarray(tg["q"], float)),
                                   arm_ns, end_ns)
        traces["sigma_r"] = window_trace(tg["publish_time_ns"], _vec3(tg, ("body_roll_rate", "body_pitch_rate",
                                                                     "body_yaw_rate")), arm_ns, end_ns)
    dv = rec.cols.get(T_DEBUG)
    if dv is not None and len(dv["log_time_ns"]):
        names = np.array([str(n).rstrip("\0") for n in dv["name"]], dtype=object)
        xyz = _vec3(dv, ("x", "y", "z"))
        for name, key in DEBUG_KEYS.items():
            sel = names == name
            if sel.any():
                traces[key] = window_trace(dv["publish_time_ns"][sel], xyz[sel], arm_ns, end_ns)
    act = rec.cols.get(T_ACTUATORS)
    if act is not None and len(act["log_time_ns"]):
        a = np.asarray(act["actuator"], dtype=float)
        if a.ndim == 2 and a.shape[1] >= 4:
            traces["omega"] = window_trace(act["publish_time_ns"], a[:, :4], arm_ns, end_ns)
    t = eta_tr.t_s
    v = arm_ns + np.rint(t * 1e9).astype(np.int64)
    keep = np.ones(len(t), dtype=bool)
    if setpoints is not None and len(setpoints.vehicle_ns):
        ref, has, stale = setpoints.at(v, timeout_ns)
        if (stale & has).any():
            notes.append(f"{int((stale & has).sum())} telemetry sample(s) more than {timeout_ns / 1e9:g} s after "
                         "the last setpoint: reference taken as level (the vehicle's setpoint failsafe)")
        if (~has).any():
            notes.append(f"{int((~has).sum())} telemetry sample(s) before the first setpoint left out")
        keep = has
        sp_sel = (setpoints.vehicle_ns >= arm_ns) & (setpoints.vehicle_ns < end_ns)
        r0, _, _ = setpoints.at(np.array([arm_ns]), timeout_ns)
        traces["ref"] = Trace(np.concatenate([[0.0], (setpoints.vehicle_ns[sp_sel] - arm_ns) / 1e9]),
                              np.vstack([r0, setpoints.euler_rad[sp_sel]]))
    else:
        ref = np.zeros_like(eta_tr.values)
        notes.append("no SET_ATTITUDE_TARGET sent: reference taken as level (zero)")
    u_d = None
    ud = traces.get("u_D")
    if ud is not None and len(ud.t_s):
        u_d = hold_at(ud.t_s, ud.values, t[keep])
    nonfinite = int((~np.isfinite(eta_tr.values[keep]).all(axis=1)).sum()) if keep.any() else 0
    if nonfinite:
        notes.append(f"66 ms telemetry: {nonfinite} sample(s) with non-finite angles left out of the metrics")
    if not keep.any():
        notes.append("66 ms telemetry: no samples in the armed window")
    return FlightSamples(SOURCE_TELEMETRY, rec.path, t[keep], eta_tr.values[keep], ref[keep],
                         u_D_rad_s2=u_d, per_tick=False, traces=traces)


def flights_from_recording(path: str | Path) -> list[Flight]:
    """Every flight (arming to disarming) of a GCS recording, in order; [] when it never armed.

    Raises logio.errors.LogError subclasses for a missing, non-MCAP or truncated file.
    """
    return read_recording_flights(Path(path))
