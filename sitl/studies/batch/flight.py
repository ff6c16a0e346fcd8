"""Scenario flights on the batch stepper: what `sitl.runners.offline.run_offline` would give, for N vehicles.

The offline runner's ground station sends a fixed flight plan (`sitl.runners.offline.flight_plan`):
nothing in it depends on the vehicle's answers. `scenario_tape` decodes that plan's frames
with the MAVLink codec, as the vehicle's link handler reads them, into the reference the
vehicle holds at every tick (the setpoint's float32 quaternion back to Euler angles), the
thrust (float32) and the loads hung (31010, float32 parameters) with their ticks. A frame
the batch does not model (a parameter set, a gust, a reset, a failure, clearing the loads,
a refused value) makes the tape unsupported, and the campaign flies the scenario on the
scalar path (docs/batch.md, "What falls back").
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav

from protocol.link import GCS_COMPID, GCS_SYSID
from protocol.mapping import QuaternionError, checked_quat_to_euler, max_total_thrust_n, nominal_thrust_norm
from protocol.mavfast import FastMAVLink
from protocol.results import FlightMetrics
from protocol.scenario import MAX_DURATION_S, MAX_LOAD_ARM_M, MAX_LOAD_KG, MAX_LOAD_TORQUE_NM, Scenario
from protocol.vehicle_state import MODE_OFFBOARD
from sitl.plant.config import AirframeConfig
from sitl.runners.offline import COMMAND, HEARTBEAT, SETPOINT, flight_plan, tick_table_metrics
from sitl.studies.batch.kernel import REC_WIDTH
from sitl.studies.batch.stepper import BatchStepper, LoadSpec
from sitl.vehicle.clock import lockstep_ticks
from sitl.vehicle.rows import vehicle_constants
from sitl.vehicle.tick import TICK_NS

#: the simulation command of an external load (31010, docs/link-gcs.md)
CMD_LOAD = 31010
_LOCKSTEP_MAX_STEP_NS = 1_000_000_000


@dataclass(frozen=True, slots=True)
class Tape:
    """What the vehicle is given over a scenario flight armed at tick 0: ref_rad[k] the reference
    held at tick k (rad), thrust_norm the setpoints' normalised thrust as received (float32), and
    the loads with the ticks they are hung at."""

    ref_rad: np.ndarray
    thrust_norm: float
    loads: tuple[LoadSpec, ...]

    @property
    def n_ticks(self) -> int:
        return int(self.ref_rad.shape[0])


def scenario_tape(scenario: Scenario, thrust_norm: float) -> Tape | str:
    """The tape of `scenario` flown with setpoints of thrust thrust_norm, or why the batch cannot fly it."""
    frames, disarm = flight_plan(scenario, thrust_norm)
    codec = FastMAVLink(None, GCS_SYSID, GCS_COMPID)  # the vehicle's decode (pymavlink's, less Python)
    t_ns = 0
    armed = False
    offboard = False
    cur: tuple[float, float, float] | None = None
    thrust: float | None = None
    segments: list[tuple[int, int, tuple[float, float, float]]] = []  # (from tick, to tick, reference)
    loads: list[LoadSpec] = []
    for frame in [*frames, disarm]:
        m = codec.decode(bytearray(frame.data))
        if m is None:
            return "a planned frame did not decode"
        if frame.kind == HEARTBEAT:
            continue
        if frame.kind == SETPOINT:
            n = lockstep_ticks(t_ns, m.time_boot_ms, TICK_NS, _LOCKSTEP_MAX_STEP_NS)
            if n:
                if not armed or cur is None:
                    return "ticks before arming"
                segments.append((t_ns // TICK_NS, t_ns // TICK_NS + n, cur))
                t_ns += n * TICK_NS
            try:
                cur = checked_quat_to_euler(m.q)
            except QuaternionError:
                return "a refused setpoint"
            if not (math.isfinite(m.thrust) and 0.0 <= m.thrust <= 1.0):
                return "a refused setpoint thrust"
            if thrust is not None and m.thrust != thrust:
                return "a changing thrust"
            thrust = float(m.thrust)
            continue
        if frame.kind != COMMAND:
            return "a parameter set during the flight"
        p = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
        if m.command == mav.MAV_CMD_DO_SET_MODE:
            # the plan's OFFBOARD switch before arming (docs/link.md, "Flight modes"): the batch
            # stepper flies OFFBOARD from the first tick, as the scalar vehicle then does
            if (not armed and t_ns == 0 and int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    and int(p[1]) == MODE_OFFBOARD):
                offboard = True
                continue
            return "a mode change during the flight"
        if m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0 and not armed and t_ns == 0:
                armed = True
                continue
            if p[0] == 0.0 and frame is disarm:
                continue
            return "arming or disarming during the flight"
        if m.command != CMD_LOAD:
            return f"command {m.command} during the flight"
        reason = _load_refused(p)
        if reason is not None:
            return reason
        mass, x, y, dur, tx, ty, tz = p
        loads.append(LoadSpec(mass, x, y, t_ns // TICK_NS, dur, (tx, ty, tz)))
    if thrust is None or not armed:
        return "no setpoint or no arming"
    if not offboard:
        return "armed outside OFFBOARD"
    n_ticks = t_ns // TICK_NS
    ref = np.zeros((n_ticks, 3))
    for a, b, r in segments:
        ref[a:b] = r
    return Tape(ref, thrust, tuple(loads))


def tape_for(scenario: Scenario, thrust_norm: float) -> Tape | str:
    """scenario_tape, decoded once per process for each scenario and thrust (kept for the next
    chunk of a campaign's runs; the tape is read only)."""
    try:
        return _cached_tape(scenario.duration_s, scenario.segments, scenario.events, thrust_norm)
    except TypeError:  # a scenario with an unhashable part: decoded each time
        return scenario_tape(scenario, thrust_norm)


@functools.lru_cache(maxsize=8)
def _cached_tape(duration_s: float, segments: tuple[object, ...], events: tuple[object, ...],
                 thrust_norm: float) -> Tape | str:
    scenario = Scenario("tape", "", duration_s, segments, events)  # type: ignore[arg-type]
    return scenario_tape(scenario, thrust_norm)


def _load_refused(p: Sequence[float]) -> str | None:
    """Why the link handler would not hang this load as given (sitl.link.handler._cmd_load), or None."""
    if not all(math.isfinite(x) for x in p):
        return "a load with a non-finite parameter"
    if all(x == 0.0 for x in p):
        return "clearing the loads"
    mass, x, y, dur, tx, ty, tz = p
    if not (0.0 <= mass <= MAX_LOAD_KG and 0.0 <= dur <= MAX_DURATION_S):
        return "a refused load"
    if max(abs(x), abs(y)) > MAX_LOAD_ARM_M or max(abs(tx), abs(ty), abs(tz)) > MAX_LOAD_TORQUE_NM:
        return "a refused load"
    return None


def vehicle_thrust_N(values: Mapping[str, float], tape_thrust_norm: float) -> float:
    """The total thrust a vehicle with these parameters holds from a setpoint of thrust_norm."""
    cfg = AirframeConfig.from_params(values)
    return tape_thrust_norm * max_total_thrust_n(cfg.k_f, cfg.omega_max_rad_s)


def tape_thrust_norm(values: Mapping[str, float]) -> float:
    """The setpoints' thrust as a vehicle with these values receives it (float32 on the link)."""
    return float(np.float32(nominal_thrust_norm(values)))


@dataclass(frozen=True, slots=True)
class BatchFlight:
    """One vehicle's flight from a batch: its metrics, the arrays the divergence test reads, and the
    time since arming and the setpoint held (run_offline's `t_s` and `eta_ref_rad`, the same floats)."""

    metrics: FlightMetrics
    eta_rad: np.ndarray
    eta_true_rad: np.ndarray
    u_D_rad_s2: np.ndarray
    #: every tick's record and the final state finite: the scalar path (Python floats) would have
    #: done the same (where a value overflows, Python's pow raises and the compiled tick carries
    #: infinities on; NaN orders differently in min and max)
    finite: bool
    t_s: np.ndarray
    eta_ref_rad: np.ndarray


def fly_tape(tape: Tape, scenario: Scenario, values: Sequence[Mapping[str, float]],
             threads: int = 1) -> list[BatchFlight]:
    """Fly the tape with one vehicle per parameter table (each checked with
    sitl.studies.batch.params.unsupported first), all at once; the metrics as run_offline's."""
    constants = [vehicle_constants(v, vehicle_thrust_N(v, tape.thrust_norm)) for v in values]
    n = tape.n_ticks
    stepper = BatchStepper(constants, [list(tape.loads)] * len(constants), record=range(len(constants)),
                           record_ticks=n, threads=threads)
    stepper.run(tape.ref_rad)
    out = []
    for i in range(len(constants)):
        flat = stepper.records[i]
        t, eta, ref, true, u_d, _sat, metrics = tick_table_metrics(flat, scenario)
        finite = bool(np.all(np.isfinite(flat)) and np.all(np.isfinite(stepper.S[i])))
        out.append(BatchFlight(metrics, eta, true, u_d, finite, t, ref))
    assert stepper.records.shape[2] == REC_WIDTH
    return out
