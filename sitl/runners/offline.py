"""The offline runner: a scenario flown against the simulated airframe as fast as the CPU allows.

It is a lockstep flight without a socket. An in-process ground station sends the
vehicle the frames a lockstep GCS sends (`protocol.telemetry`): a GCS HEARTBEAT every
second of vehicle time, a SET_ATTITUDE_TARGET stamped every 5 ms carrying the scenario's
reference and the nominal thrust, MAV_CMD_DO_SET_MODE OFFBOARD and MAV_CMD_COMPONENT_ARM_DISARM
(the standard flow: stream, switch to OFFBOARD, arm; docs/link.md, "Flight modes"), and each event's
`Event.actions()` (COMMAND_LONG, PARAM_SET) after the setpoint of its tick. The frames are packed
once before the flight (`flight_plan`: nothing a lockstep GCS sends depends on the
vehicle's answers), then delivered one at a time through a `MemoryEndpoint` into the same
`VehicleService` and `LinkHandler` as the UDP server's, which parse them, advance the
vehicle to each setpoint's stamp and acknowledge it with SYSTEM_TIME. So `sitl sim` and a
lockstep flight over UDP agree by construction, failsafes and refusals included
(docs/architecture.md, "The link").

The flight arms at vehicle time 0; tick k of the scenario is vehicle tick k. With the emulated
radio link on (LINK_*, docs/link.md) the ground station asks again for what the link lost
(commands, parameter sets), and switches to OFFBOARD and arms as soon as the first setpoint has
crossed the link (about LINK_LAT_MS later); the scenario's clock stays the vehicle clock.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mav

from protocol import telemetry as tm
from protocol.link import (
    GCS_COMPID,
    GCS_SYSID,
    HEARTBEAT_PERIOD_NS,
    SETPOINT_PERIOD_NS,
    VEHICLE_COMPID,
    VEHICLE_SYSID,
)
from protocol.mapping import nominal_thrust_norm
from protocol.mavfast import pack_next
from protocol.params import PRESET_NAMES, ParamStore, controller_index, spec
from protocol.results import (
    MAX_ABS_ERROR_DEG,
    RMS_ERROR_DEG,
    FlightMetrics,
    FlightSeries,
    RunResult,
    flight_metrics,
    run_name,
    step_responses,
)
from protocol.scenario import CommandAction, ParamAction, Scenario, event_tick, tick_time_s
from protocol.vehicle_state import MODE_OFFBOARD
from sitl.link.endpoint import MEMORY_PEER, MemoryEndpoint
from sitl.link.handler import LinkHandler
from sitl.link.service import VehicleService
from sitl.numerics import layout as col
from sitl.vehicle.records import TickRecord, TickRun
from sitl.vehicle.tick import TICK_NS, Vehicle

if TYPE_CHECKING:
    from protocol.metrics import ErrorStats

SETPOINT_EVERY_TICKS = SETPOINT_PERIOD_NS // TICK_NS
HEARTBEAT_EVERY_TICKS = HEARTBEAT_PERIOD_NS // TICK_NS
_SYSTEM_TIME = mav.MAVLINK_MSG_ID_SYSTEM_TIME
_STATUSTEXT = mav.MAVLINK_MSG_ID_STATUSTEXT
_COMMAND_ACK = mav.MAVLINK_MSG_ID_COMMAND_ACK
_PARAM_VALUE = mav.MAVLINK_MSG_ID_PARAM_VALUE


class OfflineFlightError(RuntimeError):
    """The vehicle did not fly the scenario (arming refused, a setpoint not acknowledged); says why."""


@dataclass(frozen=True, slots=True)
class OfflineRun:
    """One offline flight: its samples (every tick from arming), metrics and facts.

    t_s: time since arming (s); eta_rad: the attitude estimate the controller saw;
    eta_ref_rad: the raw setpoint the vehicle held; eta_true_rad: the true attitude;
    u_D_rad_s2: the control output; saturated: a rotor at a limit, per tick.
    metrics: `protocol.results.flight_metrics` over every tick; steps: every step of the
    reference as `protocol.results.step_responses` gives it (axis, step time s, settling
    time s, overshoot %). notes: what the vehicle refused or reported on the way
    (STATUSTEXT of warnings).
    """

    scenario: str
    controller: str
    preset: str
    seed: int
    metrics: FlightMetrics
    steps: list[tuple[int, float, float, float]]
    wall_s: float
    duration_s: float
    t_s: np.ndarray
    eta_rad: np.ndarray
    eta_ref_rad: np.ndarray
    eta_true_rad: np.ndarray
    u_D_rad_s2: np.ndarray
    saturated: np.ndarray
    rejected_measurements: int
    complete: bool
    notes: tuple[str, ...] = ()

    @property
    def max_error_deg(self) -> tuple[float, float, float]:
        """max |eta - eta_ref| per axis (roll, pitch, yaw), deg: the metric MAX_ABS_ERROR_DEG."""
        return _axes(self.metrics, MAX_ABS_ERROR_DEG)

    @property
    def rms_error_deg(self) -> tuple[float, float, float]:
        """RMS of eta - eta_ref per axis, deg: the metric RMS_ERROR_DEG."""
        return _axes(self.metrics, RMS_ERROR_DEG)

    @property
    def stats(self) -> ErrorStats:
        """Transitional, for callers not yet moved to `metrics` / `max_error_deg` (some tests):
        the same figures as a protocol.metrics.ErrorStats."""
        from protocol.metrics import ErrorStats

        return ErrorStats(self.max_error_deg, self.rms_error_deg, self.metrics.samples)

    def run_result(self) -> RunResult:
        """This flight as a run of the `--json` document (source "offline")."""
        return RunResult(name=run_name(self.scenario, self.controller), scenario=self.scenario,
                         controller=self.controller, preset=self.preset, seed=self.seed, source="offline",
                         armed_s=self.t_s.shape[0] * TICK_NS / 1e9, complete=self.complete, metrics=self.metrics,
                         notes=self.notes)


#: Kinds of the frames of a flight plan.
SETPOINT, COMMAND, HEARTBEAT, PARAM = 0, 1, 2, 3


@dataclass(frozen=True, slots=True)
class PlannedFrame:
    """One frame the offline ground station sends: its kind, its packed bytes, and what answers it
    (a setpoint: the stamp SYSTEM_TIME must acknowledge, ms; a command: its id in COMMAND_ACK;
    a parameter set: the parameter's index in PARAM_VALUE)."""

    kind: int
    data: bytes
    answer: int


def flight_plan(scenario: Scenario, thrust_norm: float) -> tuple[list[PlannedFrame], PlannedFrame]:
    """Every frame a lockstep ground station sends to fly `scenario`, packed in order (sequence
    numbers included), and the DISARM that ends the flight. Pure: nothing here depends on the
    vehicle's answers, so the frames are packed once, before the flight.

    A GCS HEARTBEAT, the setpoint stamped 0, DO_SET_MODE OFFBOARD, ARM (these two commands are the
    plan's first: `START_COMMANDS`), then after every tick k on the 5 ms grid the
    setpoint stamped k ms (the reference sampled at k, held between), a HEARTBEAT each vehicle
    second, and each event's actions (commands, parameter sets) after the setpoint of its tick (an
    event off the grid gets a setpoint of its own, the reference still held)."""
    codec = mav.MAVLink(None, GCS_SYSID, GCS_COMPID)
    out: list[PlannedFrame] = []

    def add(kind: int, msg: mav.MAVLink_message, answer: int) -> None:
        out.append(PlannedFrame(kind, pack_next(msg, codec), answer))

    def heartbeat() -> None:
        add(HEARTBEAT, mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                                     mav.MAV_STATE_ACTIVE, 3), 0)

    def command(cmd: int, params: tuple[float, ...]) -> None:
        add(COMMAND, tm.command_long(cmd, params), cmd)

    def param_set(name: str, value: float) -> None:
        s = spec(name)
        add(PARAM, mav.MAVLink_param_set_message(VEHICLE_SYSID, VEHICLE_COMPID, name.encode(),
                                                 tm.param_to_wire(value, s.is_int), tm.param_type(s)),
            tm.param_index(name))

    events = sorted(scenario.events, key=event_tick)
    ei = 0

    def events_until(tick: int) -> None:
        nonlocal ei
        while ei < len(events) and event_tick(events[ei]) <= tick:
            for action in events[ei].actions():
                if isinstance(action, CommandAction):
                    command(action.command, action.params)
                elif isinstance(action, ParamAction):
                    param_set(action.name, action.value)
            ei += 1

    heartbeat()
    held = scenario.reference_rad(0.0)
    add(SETPOINT, tm.setpoint_message(0, held, thrust_norm), 0)
    command(*SET_MODE_OFFBOARD)
    command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
    events_until(0)
    for tick in _send_ticks(scenario.n_ticks, [event_tick(e) for e in events]):
        if tick % SETPOINT_EVERY_TICKS == 0:
            held = scenario.reference_rad(tick_time_s(tick))
        add(SETPOINT, tm.setpoint_message(tick, held, thrust_norm), tick)
        if tick % HEARTBEAT_EVERY_TICKS == 0:
            heartbeat()
        events_until(tick)
    command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,))
    return out[:-1], out[-1]


#: MAV_CMD_DO_SET_MODE OFFBOARD in PX4's layout (protocol.vehicle_state)
SET_MODE_OFFBOARD: tuple[int, tuple[float, ...]] = (
    mav.MAV_CMD_DO_SET_MODE, (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(MODE_OFFBOARD)))
#: the plan's first commands, which start the flight: DO_SET_MODE OFFBOARD, ARM
START_COMMANDS = 2

#: With the emulated link on: tries after the first for a command or parameter set without an
#: answer, and how long (vehicle time) the ground station keeps asking to arm.
OFFLINE_RETRIES = 20
MAX_ARM_WAIT_NS = 500_000_000


class _GroundStation:
    """The in-process ground station of an offline flight: delivers planned frames, reads the answers."""

    def __init__(self, endpoint: MemoryEndpoint, service: VehicleService) -> None:
        self._deliver = endpoint.deliver
        self._sent = endpoint.sent
        self._pass = service.lockstep_pass
        self._service = service
        self.notes: list[str] = []

    @property
    def link_on(self) -> bool:
        return self._service.link_on

    def _note(self, m: mav.MAVLink_message) -> None:
        if m.severity <= mav.MAV_SEVERITY_WARNING:
            self.notes.append(tm.join_statustext([m]))

    def send(self, frame: PlannedFrame) -> int | None:
        """Deliver one frame and let the vehicle act on it. A setpoint: OfflineFlightError unless
        SYSTEM_TIME acknowledges its stamp; a command: its MAV_RESULT (OfflineFlightError if not
        acknowledged). Warnings the vehicle sent go to `notes`."""
        kind = frame.kind
        # with the emulated link on (docs/link.md) a command, a parameter set or its answer may be
        # lost: asked again, as a ground station does (each try is decided from the link's seed)
        tries = 1 + (OFFLINE_RETRIES if kind in (COMMAND, PARAM) and self._service.link_on else 0)
        for _ in range(tries):
            found = self._send_once(frame)
            if found is not None:
                break
        if kind == SETPOINT:
            if found != frame.answer:
                raise OfflineFlightError(f"the setpoint stamped {frame.answer} ms was acknowledged at {found} ms")
        elif kind == COMMAND and found is None:
            raise OfflineFlightError(f"command {frame.answer} was not acknowledged")
        elif kind == PARAM and found is None:
            raise OfflineFlightError(f"the parameter set of index {frame.answer} was not answered")
        return found

    def _send_once(self, frame: PlannedFrame) -> int | None:
        self._deliver(frame.data, MEMORY_PEER)
        self._pass()
        sent = self._sent
        kind = frame.kind
        answer = frame.answer
        found = None
        for m, _ in sent:
            mid = m.get_msgId()  # type: ignore[union-attr]
            if mid == _SYSTEM_TIME:
                if kind == SETPOINT:
                    found = m.time_boot_ms  # type: ignore[union-attr]
            elif mid == _STATUSTEXT:
                self._note(m)  # type: ignore[arg-type]
            elif mid == _COMMAND_ACK and kind == COMMAND and m.command == answer:  # type: ignore[union-attr]
                found = int(m.result)  # type: ignore[union-attr]
            elif mid == _PARAM_VALUE and kind == PARAM and m.param_index == answer:  # type: ignore[union-attr]
                found = answer
        sent.clear()
        return found


def _send_ticks(n_ticks: int, event_ticks: list[int]) -> list[int]:
    """The ticks after which the ground station sends: every setpoint period, and each event's tick."""
    return sorted({*range(SETPOINT_EVERY_TICKS, n_ticks + 1, SETPOINT_EVERY_TICKS),
                   *(k for k in event_ticks if 0 < k <= n_ticks)})


def run_offline(scenario: Scenario, controller: str, params: ParamStore | None = None,
                on_tick: Callable[[TickRecord], None] | None = None, compiled: bool = False,
                on_run: Callable[[TickRun], None] | None = None) -> OfflineRun:
    """Fly `scenario` with `controller` ('pid', 'cdrc', 'rdcdrc'); on_tick receives every tick's record
    and, if given, on_run the ticks flown as one compiled run (Vehicle.tick_run; without it, an on_tick
    has every tick flown one at a time).

    OfflineFlightError when the vehicle refuses to arm or does not follow the setpoints.
    A refused event command does not stop the flight; its STATUSTEXT is in `notes`. compiled:
    fly the compiled tick where it models the vehicle (sitl.vehicle.compiled, warmed up by the
    caller), with the same floats.
    """
    params = params if params is not None else ParamStore()
    params.set("CTRL_TYPE", controller_index(controller))
    vehicle = Vehicle(params, compiled=compiled)
    handler = LinkHandler(vehicle, lockstep=True, unix_us=lambda: 0, monotonic_s=lambda: vehicle.t_ns * 1e-9)
    endpoint = MemoryEndpoint(encode_outgoing=False)
    gcs = _GroundStation(endpoint, VehicleService(endpoint, handler))
    samples = _TickLog()
    handler.on_record = samples.sink(on_tick)
    if on_tick is None or on_run is not None:
        handler.on_run = samples.run_sink(on_run)
    wall0 = time.perf_counter()
    frames, disarm = flight_plan(scenario, nominal_thrust_norm(params.as_dict()))
    send = gcs.send
    start_left = START_COMMANDS
    # the start commands not accepted yet, in order (link on: sent again after each setpoint)
    start: list[PlannedFrame] = []
    notes_before_start = 0

    def try_start() -> int | None:
        while start:
            result = send(start[0])
            if result != mav.MAV_RESULT_ACCEPTED:
                return result
            start.pop(0)
        return mav.MAV_RESULT_ACCEPTED

    for frame in frames:
        if start_left and frame.kind == COMMAND:
            start_left -= 1
            start.append(frame)
            if len(start) > 1:
                continue  # waits behind DO_SET_MODE: arming now would arm in STABILIZED
            n_notes = len(gcs.notes)
            result = try_start()
            if result != mav.MAV_RESULT_ACCEPTED:
                if not gcs.link_on:
                    raise OfflineFlightError("arming refused: " + ("; ".join(gcs.notes) or f"MAV_RESULT {result}"))
                # the emulated link delays the first setpoint: OFFBOARD and arming once it has arrived
                notes_before_start = n_notes
            continue
        send(frame)
        if start and frame.kind == SETPOINT:
            if try_start() == mav.MAV_RESULT_ACCEPTED:
                del gcs.notes[notes_before_start:]  # the refusals while the first setpoint was on its way
            elif vehicle.t_ns >= MAX_ARM_WAIT_NS:
                raise OfflineFlightError("arming refused: " + ("; ".join(gcs.notes) or "no answer"))
    complete = vehicle.armed
    send(disarm)
    wall = time.perf_counter() - wall0
    preset = PRESET_NAMES[int(params["CTRL_PRESET"])]
    return _result(scenario, controller, preset, int(params["SIM_SEED"]), samples, wall, complete,
                   vehicle.rejected_measurements, tuple(gcs.notes))


class _TickLog:
    """What the metrics need of every tick, kept as one flat list of floats (floats are not
    tracked by the garbage collector, so a long flight does not slow every later collection):
    per tick eta (3), eta_ref (3), the true eta (3), u_D (3), saturated (1)."""

    WIDTH = 13
    __slots__ = ("values",)

    def __init__(self) -> None:
        self.values: list[float] = []

    def run_sink(self, on_run: Callable[[TickRun], None] | None) -> Callable[[TickRun], None]:
        """The link handler's on_run: keeps each tick's samples, as sink() does, then passes the run on."""
        ext = self.values.extend
        # the samples' positions in a run's flattened table, in sink()'s order, per run length (the
        # held setpoint's three, not in the table, are put in after: eta's are taken there first)
        eta, true, u_d, sat = col.O_ETA, col.O_TE, col.O_UD, col.O_SAT + 2
        picked = np.array([eta, eta + 1, eta + 2, eta, eta + 1, eta + 2, true, true + 1, true + 2,
                           u_d, u_d + 1, u_d + 2, sat])
        width = self.WIDTH
        where: dict[int, np.ndarray] = {}

        def keep(run: TickRun) -> None:
            table = run.table
            n = table.shape[0]
            at = where.get(n)
            if at is None:
                at = where[n] = (np.arange(n)[:, None] * table.shape[1] + picked).ravel()
            samples = table.take(at).tolist()
            r0, r1, r2 = run.eta_ref
            samples[3::width] = [r0] * n
            samples[4::width] = [r1] * n
            samples[5::width] = [r2] * n
            ext(samples)
            if on_run is not None:
                on_run(run)

        return keep

    def sink(self, on_tick: Callable[[TickRecord], None] | None) -> Callable[[TickRecord], None]:
        """The link handler's on_record: keeps the tick's samples, then passes the record to on_tick."""
        ext = self.values.extend
        if on_tick is None:
            def keep(rec: TickRecord) -> None:
                ext([*rec.eta, *rec.eta_ref, *rec.truth_eta, *rec.control.u_D, rec.saturated])

            return keep
        then = on_tick

        def keep_and_pass(rec: TickRecord) -> None:
            ext([*rec.eta, *rec.eta_ref, *rec.truth_eta, *rec.control.u_D, rec.saturated])
            then(rec)

        return keep_and_pass


def _axes(metrics: FlightMetrics, name: str) -> tuple[float, float, float]:
    v = metrics.get(name)
    if v is None:
        return (math.nan, math.nan, math.nan)
    a, b, c = (math.nan if x is None else float(x) for x in v.as_tuple())
    return (a, b, c)


def tick_table_metrics(flat: np.ndarray, scenario: Scenario) -> tuple[
        np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, FlightMetrics]:
    """A per-tick table (_TickLog's columns: eta, the held setpoint, true eta, u_D, saturated; the
    batch stepper's records have the same) as (t_s, eta, ref, true, u_D, saturated, its metrics)."""
    t = np.arange(flat.shape[0]) * TICK_NS / 1e9
    eta = np.ascontiguousarray(flat[:, 0:3])
    ref = np.ascontiguousarray(flat[:, 3:6])
    true = np.ascontiguousarray(flat[:, 6:9])
    u_d = np.ascontiguousarray(flat[:, 9:12])
    sat = flat[:, 12] != 0.0
    metrics = flight_metrics(FlightSeries(t, eta, ref, eta_true_rad=true, u_D_rad_s2=u_d, saturated=sat,
                                          per_tick=True, step_reference=scenario.step_reference))
    return t, eta, ref, true, u_d, sat, metrics


def _result(scenario: Scenario, controller: str, preset: str, seed: int, log: _TickLog, wall_s: float,
            complete: bool, rejected: int, notes: tuple[str, ...]) -> OfflineRun:
    flat = np.array(log.values, dtype=float).reshape(-1, _TickLog.WIDTH)
    t, eta, ref, true, u_d, sat, metrics = tick_table_metrics(flat, scenario)
    return OfflineRun(scenario.name, controller, preset, seed, metrics, step_responses(t, eta, ref), wall_s,
                      scenario.duration_s, t, eta, ref, true, u_d, sat, rejected, complete, notes)
