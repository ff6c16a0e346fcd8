"""What the vehicle does with each MAVLink message, and the tick that feeds the link.

See docs/architecture.md, "The link". The UDP server and the offline runner both drive
this handler (through `sitl.link.service.VehicleService`), so a scenario flown offline and one
flown over UDP in lockstep get the same treatment, failsafes included.

`LinkHandler` owns the vehicle's side of the link: setpoints into the TD's
sample-and-hold (lockstep: the vehicle clock advances to the setpoint's stamp first),
the parameter protocol, COMMAND_LONG with COMMAND_ACK, TIMESYNC, the failsafes, and the
telemetry bundle every 66 ms of vehicle time. It has no socket and no clock of its own:
messages come in as `endpoint.Received`, everything it sends goes to `outbox`
(`urgent` in order, `bulk` for the parameter list, which the runner spreads over
ticks), and the runner passes the heartbeat-failsafe clock (`hb_clock_ns`).

`errors_comm` (SYS_STATUS) = endpoint.counters.rejected + counters.rejected: frames that
did not parse or authenticate, refused setpoints, refused or unknown parameters, and
unsupported commands or commands with non-finite parameters. A state refusal (arming
without a setpoint stream) is answered DENIED but is not a bad frame.

Vehicle state goes out in MAVLink fields, not prose (protocol.vehicle_state): HEARTBEAT
system_status / custom_mode carry the active failsafes (`failsafe_bits`; the 1 Hz
HEARTBEAT reports them, the STATUSTEXT goes out at once), and every refused PARAM_SET is answered with
PARAM_VALUE (the unchanged value) and the STATUSTEXT `PARAM_SET refused: <NAME>: <reason>`.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields

from pymavlink.dialects.v20 import common as mav

from protocol import telemetry as tm
from protocol.link import (
    CMD_SIM_GUST,
    CMD_SIM_LOAD,
    CMD_SIM_RESET,
    LOCKSTEP_MAX_STEP_NS,
    TELEMETRY_PERIOD_NS,
    VEHICLE_COMPID,
    VEHICLE_SYSID,
)
from protocol.mapping import QuaternionError, checked_quat_to_euler
from protocol.params import ParamError, param_specs, spec
from protocol.scenario import DEFAULT_GUST_DECAY_S
from protocol.vehicle_state import param_refusal_text
from sitl.link.endpoint import Address, Received
from sitl.vehicle.clock import lockstep_ticks
from sitl.vehicle.failsafe import Failsafe, FailsafeEvent
from sitl.vehicle.failures import INVALID as FAILURE_INVALID
from sitl.vehicle.failures import decide as decide_failure
from sitl.vehicle.records import TickRecord
from sitl.vehicle.tick import TICK_NS, ArmingError, Vehicle

log = logging.getLogger("sitl.link")

#: SET_ATTITUDE_TARGET type_mask bits (MAVLink ATTITUDE_TARGET_TYPEMASK).
TYPEMASK_THRUST_IGNORE = 64
TYPEMASK_ATTITUDE_IGNORE = 128
#: Limits of the simulation commands (a 1e30 kg load is finite, but no rig's): mass kg,
#: lever arm m, body torque N m, duration s, gust peak N, gust decay s.
MAX_LOAD_KG = 10.0
MAX_LOAD_ARM_M = 2.0
MAX_LOAD_TORQUE_NM = 10.0
MAX_DURATION_S = 86_400.0
MAX_GUST_N = 50.0
MAX_GUST_DECAY_S = 600.0

#: Internal command result: refused for its parameter values (answered DENIED, counted as a
#: rejected frame, unlike a refusal for the vehicle's state such as arming without setpoints).
RESULT_INVALID = -1

SEV_INFO = mav.MAV_SEVERITY_INFO
SEV_WARNING = mav.MAV_SEVERITY_WARNING
SEV_CRITICAL = mav.MAV_SEVERITY_CRITICAL


@dataclass(slots=True)
class HandlerCounters:
    """What the handler accepted and refused. `rejected` goes into SYS_STATUS errors_comm."""

    setpoints: int = 0
    setpoints_refused: int = 0
    setpoints_stale: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    commands_bad_params: int = 0  # non-finite or out-of-range parameters
    commands_denied: int = 0
    commands_repeated: int = 0  # a retransmission of the last command, answered again, not run again
    handler_faults: int = 0
    param_sets: int = 0
    params_refused: int = 0
    params_unknown: int = 0
    param_lists: int = 0
    heartbeats: int = 0
    timesyncs: int = 0
    not_for_us: int = 0
    ignored: int = 0
    statustexts: int = 0
    statustexts_suppressed: int = 0
    lockstep_ticks: int = 0

    @property
    def rejected(self) -> int:
        return (self.setpoints_refused + self.commands_unsupported + self.commands_bad_params
                + self.params_refused + self.params_unknown + self.handler_faults)

    def as_dict(self) -> dict[str, int]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["rejected"] = self.rejected
        return d


class Outbox:
    """Messages waiting for the endpoint: (message, extra address or None)."""

    def __init__(self) -> None:
        self.urgent: deque[tuple[mav.MAVLink_message, Address | None]] = deque()
        self.bulk: deque[tuple[mav.MAVLink_message, Address | None]] = deque()

    def send(self, msg: mav.MAVLink_message, also: Address | None = None) -> None:
        self.urgent.append((msg, also))

    def send_bulk(self, msg: mav.MAVLink_message, also: Address | None = None) -> None:
        self.bulk.append((msg, also))

    def __len__(self) -> int:
        return len(self.urgent) + len(self.bulk)


class RateLimiter:
    """Token buckets per key (STATUSTEXT spam control): `allow(key, now_s)`."""

    def __init__(self, burst: float = 5.0, per_s: float = 1.0, global_burst: float = 20.0,
                 global_per_s: float = 10.0) -> None:
        self.burst, self.per_s = burst, per_s
        self.global_burst, self.global_per_s = global_burst, global_per_s
        self._buckets: dict[str, tuple[float, float]] = {}
        self._global = (global_burst, 0.0)

    def _take(self, tokens: float, last_s: float, now_s: float, burst: float, rate: float) -> tuple[bool, float]:
        tokens = min(burst, tokens + (now_s - last_s) * rate)
        if tokens >= 1.0:
            return True, tokens - 1.0
        return False, tokens

    def allow(self, key: str, now_s: float) -> bool:
        tokens, last = self._buckets.get(key, (self.burst, now_s))
        ok, tokens = self._take(tokens, last, now_s, self.burst, self.per_s)
        self._buckets[key] = (tokens, now_s)
        if not ok:
            return False
        g_tokens, g_last = self._global
        ok, g_tokens = self._take(g_tokens, g_last if g_last else now_s, now_s, self.global_burst, self.global_per_s)
        self._global = (g_tokens, now_s)
        if len(self._buckets) > 1024:
            self._buckets.clear()
        return ok


def _finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


def _refusal_reason(name: str, exc: Exception) -> str:
    """The reason of a refused parameter, without the parameter's own name in front."""
    text = str(exc)
    prefix = f"{name}: "
    return text[len(prefix):] if text.startswith(prefix) else text


def _for_us(target_system: int, target_component: int | None = None) -> bool:
    if target_system not in (0, VEHICLE_SYSID):
        return False
    return target_component is None or target_component in (0, VEHICLE_COMPID)


class LinkHandler:
    """The vehicle's side of the link; see the module docstring.

    vehicle: the Vehicle. lockstep: setpoints advance the vehicle clock.
    hb_clock_ns: the heartbeat failsafe's clock (vehicle time in real time, wall time in
    lockstep). on_record: called with every tick's record (the onboard log).
    unix_us: wall-clock time for SYSTEM_TIME.time_unix_usec. monotonic_s: the clock of
    the STATUSTEXT rate limit. require_auth_heartbeat: with signing, only signed
    heartbeats feed the failsafe.
    """

    def __init__(self, vehicle: Vehicle, *, lockstep: bool = False,
                 hb_clock_ns: Callable[[], int] | None = None,
                 on_record: Callable[[TickRecord], None] | None = None,
                 unix_us: Callable[[], int] = lambda: time.time_ns() // 1000,
                 monotonic_s: Callable[[], float] = time.monotonic,
                 require_auth_heartbeat: bool = False) -> None:
        self.vehicle = vehicle
        self.lockstep = lockstep
        self._hb_clock = hb_clock_ns if hb_clock_ns is not None else (lambda: self.vehicle.t_ns)
        self.on_record = on_record
        self._unix_us = unix_us
        self._mono_s = monotonic_s
        self.require_auth_heartbeat = require_auth_heartbeat
        self.failsafe = Failsafe()
        self.outbox = Outbox()
        self.counters = HandlerCounters()
        self.limiter = RateLimiter()
        self.last_setpoint_stamp_ms: int | None = None
        #: the setpoints as the vehicle received them (DEBUG_VECT SPRX in every bundle; docs/link-gcs.md)
        self.setpoint_rx = tm.SetpointRxWindow()
        self._chunk_id = 0
        self._max_thrust_N = vehicle.max_thrust_N
        #: no setpoint timeout can be shorter than this (the table's lower limit of FS_SP_TIMEOUT), ns
        self._sp_timeout_floor_ns = max(0, int(spec("FS_SP_TIMEOUT").minimum * 1e9))
        self._hb_timeout_floor_ns = max(0, int(spec("FS_HB_TIMEOUT").minimum * 1e9))
        self._dispatch: dict[int, Callable[[Received], None]] = {
            mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: self._on_setpoint,
            mav.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            mav.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            mav.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_list,
            mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_read,
            mav.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            mav.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            mav.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: self._on_ftp,
        }
        self._commands: dict[int, Callable[[list[float]], tuple[int, str | None]]] = {
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            CMD_SIM_LOAD: self._cmd_load,
            CMD_SIM_GUST: self._cmd_gust,
            CMD_SIM_RESET: self._cmd_reset,
            mav.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            mav.MAV_CMD_INJECT_FAILURE: self._cmd_inject_failure,
        }
        #: how many leading params each command reads; NaN in the others is MAVLink's "unused" (MAVSDK
        #: sends it) and reads as 0, while a non-finite param a command reads refuses the command
        self._params_used: dict[int, int] = {
            mav.MAV_CMD_COMPONENT_ARM_DISARM: 1,
            CMD_SIM_LOAD: 7,
            CMD_SIM_GUST: 3,
            CMD_SIM_RESET: 0,
            mav.MAV_CMD_REQUEST_MESSAGE: 1,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: 1,
            mav.MAV_CMD_INJECT_FAILURE: 3,
        }
        self._followup: mav.MAVLink_message | None = None
        # the last command run: ((sender, command, params), its frame's seq, its MAV_RESULT)
        self._last_command: tuple[tuple[int, int, int, tuple[float, ...]], int, int] | None = None
        self._last_key_seq: tuple[tuple[int, int, int, tuple[float, ...]], int] | None = None
        #: extra message builders for MAV_CMD_REQUEST_MESSAGE (the runner adds SYS_STATUS)
        self.message_providers: dict[int, Callable[[], mav.MAVLink_message]] = {
            mav.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: tm.autopilot_version,
            mav.MAVLINK_MSG_ID_SYSTEM_TIME: lambda: tm.system_time(self.vehicle.t_ns, self._unix_us()),
        }

    # --- state ------------------------------------------------------------------------------

    def failsafe_bits(self) -> int:
        """The active failsafes as HEARTBEAT custom_mode bits."""
        return self.failsafe.bits(self.vehicle.armed)

    def heartbeat(self) -> mav.MAVLink_heartbeat_message:
        """The vehicle's HEARTBEAT now: armed flag, failsafe state and causes."""
        return tm.heartbeat(self.vehicle.armed, self.failsafe_bits())

    # --- the tick -------------------------------------------------------------------------

    def tick(self) -> TickRecord:
        """One vehicle tick: setpoint failsafe, vehicle.tick(), telemetry when due, the record to on_record."""
        v = self.vehicle
        fs = self.failsafe
        last = fs.last_setpoint_ns
        # cheap test first (every tick): the timeout is read from the table only when it may have run out
        if (last is not None and not fs.setpoint_lost and v.armed
                and v.t_ns - last >= self._sp_timeout_floor_ns):
            timeout_s = v.params["FS_SP_TIMEOUT"]
            if fs.check_setpoint(v.t_ns, timeout_s, True) is FailsafeEvent.SETPOINT_LOST:
                ref = v.eta_ref
                v.set_reference((0.0, 0.0, ref[2]))
                self.notify("failsafe", SEV_CRITICAL,
                            f"failsafe: no setpoint for {timeout_s:g} s, reference level", limit=False)
        rec = v.tick()
        if rec.t_ns % TELEMETRY_PERIOD_NS == 0:
            urgent = self.outbox.urgent
            for m in tm.telemetry_bundle(rec, v.thrust_N / self._max_thrust_N, self.setpoint_rx.snapshot(rec.t_ns)):
                urgent.append((m, None))
        if self.on_record is not None:
            self.on_record(rec)
        return rec

    def advance(self, n_ticks: int) -> None:
        """Run n_ticks ticks (lockstep), the reference held."""
        tick = self.tick
        for _ in range(n_ticks):
            tick()
        self.counters.lockstep_ticks += n_ticks

    def check_heartbeat(self) -> None:
        """GCS heartbeat failsafe: disarm after FS_HB_TIMEOUT without one (call every tick or loop pass)."""
        v = self.vehicle
        if not v.armed:
            return
        fs = self.failsafe
        ref = fs.heartbeat_reference_ns()
        if ref is None:
            return
        now = self._hb_clock()
        # cheap test first (every tick or pass): the timeout is read from the table only when it may have run out
        if now - ref < self._hb_timeout_floor_ns:
            return
        timeout_s = v.params["FS_HB_TIMEOUT"]
        if fs.check_heartbeat(now, timeout_s, True) is FailsafeEvent.HEARTBEAT_LOST:
            v.disarm()
            self.notify("failsafe", SEV_CRITICAL, f"failsafe: no GCS heartbeat for {timeout_s:g} s, disarmed",
                        limit=False)

    # --- messages ---------------------------------------------------------------------------

    def handle(self, rx: Received) -> None:
        """Act on one accepted message.

        This is the boundary where untrusted input meets the vehicle: a fault while handling
        one message (a bug this input found) is logged with its traceback and counted as a
        rejected frame, and the loop flies on.
        """
        fn = self._dispatch.get(rx.msg.get_msgId())
        if fn is None:
            self.counters.ignored += 1
            return
        try:
            fn(rx)
        except Exception:  # noqa: BLE001 - see the docstring: the vehicle must outlive any one frame
            self.counters.handler_faults += 1
            if self.limiter.allow("fault", self._mono_s()):
                log.exception("fault while handling %s from %s:%d", rx.msg.get_type(), *rx.addr)

    def notify(self, key: str, severity: int, text: str, also: Address | None = None, limit: bool = True) -> None:
        """A STATUSTEXT (rate-limited per key unless limit=False), also logged."""
        if limit and not self.limiter.allow(key, self._mono_s()):
            self.counters.statustexts_suppressed += 1
            return
        self.counters.statustexts += 1
        if severity <= SEV_WARNING:
            log.warning("%s", text)
        else:
            log.info("%s", text)
        self._chunk_id += 1
        for m in tm.statustext(severity, text, self._chunk_id):
            self.outbox.send(m, also)

    def _on_heartbeat(self, rx: Received) -> None:
        self.counters.heartbeats += 1
        if self.require_auth_heartbeat and not rx.authenticated:
            return
        if rx.msg.type == mav.MAV_TYPE_GCS or rx.msg.autopilot == mav.MAV_AUTOPILOT_INVALID:
            self.failsafe.on_heartbeat(self._hb_clock())

    # setpoints

    def _on_setpoint(self, rx: Received) -> None:
        m = rx.msg
        if not _for_us(m.target_system, m.target_component):
            self.counters.not_for_us += 1
            return
        v = self.vehicle
        reason = None
        euler = None
        use_att = not (m.type_mask & TYPEMASK_ATTITUDE_IGNORE)
        use_thrust = not (m.type_mask & TYPEMASK_THRUST_IGNORE)
        if use_att:
            try:
                euler = checked_quat_to_euler(m.q)
            except QuaternionError as exc:
                reason = f"setpoint refused: {exc}"
        thrust = m.thrust
        if reason is None and use_thrust and not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            reason = f"setpoint refused: thrust {thrust!r} outside [0, 1]"
        if self.lockstep:
            n = lockstep_ticks(v.t_ns, m.time_boot_ms, TICK_NS, LOCKSTEP_MAX_STEP_NS)
            if n:
                self.advance(n)
            elif m.time_boot_ms * 1_000_000 < v.t_ns:
                self.counters.setpoints_stale += 1
        self.last_setpoint_stamp_ms = m.time_boot_ms
        self.setpoint_rx.on_setpoint(v.t_ns, reason is None)
        if reason is not None:
            self.counters.setpoints_refused += 1
            self.notify("setpoint", SEV_WARNING, reason, rx.addr)
        else:
            self.counters.setpoints += 1
            if euler is not None:
                v.set_reference(euler)
            if use_thrust:
                v.set_thrust(tm.thrust_from_link(thrust, self._max_thrust_N))
            if self.failsafe.on_setpoint(v.t_ns) is FailsafeEvent.SETPOINT_RESUMED:
                self.notify("failsafe", SEV_INFO, "setpoint stream resumed", limit=False)
        if self.lockstep:
            self.outbox.send(tm.system_time(v.t_ns, self._unix_us()), rx.addr)

    # commands

    def _on_command_long(self, rx: Received) -> None:
        m = rx.msg
        if not _for_us(m.target_system, m.target_component):
            self.counters.not_for_us += 1
            return
        self.counters.commands += 1
        params = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
        hdr = m.get_header()
        if self._repeat_of_last(m.command, params, hdr, m.confirmation, rx.addr):
            return
        self._run_command(m.command, params, hdr, rx.addr)

    def _repeat_of_last(self, command: int, params: list[float], hdr: mav.MAVLink_header, confirmation: int,
                        addr: Address) -> bool:
        """A retransmission of the last command accepted (the same sender, command and parameters,
        sent again with `confirmation` > 0, or the very frame again: the same sequence number) is
        answered ACCEPTED again and not run again: a lost COMMAND_ACK must not hang a load twice
        (docs/link.md, "Commands over a lossy link")."""
        key = (hdr.srcSystem, hdr.srcComponent, int(command), tuple(params))
        last = self._last_command
        if (last is not None and last[0] == key and last[2] == mav.MAV_RESULT_ACCEPTED
                and (confirmation > 0 or last[1] == hdr.seq)):
            self.counters.commands_repeated += 1
            self.outbox.send(tm.command_ack(command, last[2], hdr.srcSystem, hdr.srcComponent), addr)
            return True
        self._last_key_seq = (key, hdr.seq)
        return False

    def _run_command(self, command: int, params: list[float], hdr: mav.MAVLink_header, addr: Address) -> None:
        """Act on a command (COMMAND_LONG, or COMMAND_INT 420) and answer COMMAND_ACK."""
        handler = self._commands.get(command)
        used = self._params_used.get(command, 7)
        for i in range(used, 7):
            if math.isnan(params[i]):
                params[i] = 0.0
        reason: str | None
        if handler is None:
            self.counters.commands_unsupported += 1
            result, reason = mav.MAV_RESULT_UNSUPPORTED, None  # the ACK says it; tools probe often
        elif not _finite(params):
            self.counters.commands_bad_params += 1
            result, reason = mav.MAV_RESULT_DENIED, f"command {command} refused: a parameter is not finite"
        else:
            result, reason = handler(params)
            if result == RESULT_INVALID:
                self.counters.commands_bad_params += 1
                result = mav.MAV_RESULT_DENIED
            elif result != mav.MAV_RESULT_ACCEPTED:
                self.counters.commands_denied += 1
        if self._last_key_seq is not None:
            self._last_command = (*self._last_key_seq, result)
            self._last_key_seq = None
        self.outbox.send(tm.command_ack(command, result, hdr.srcSystem, hdr.srcComponent), addr)
        if reason is not None:
            sev = SEV_INFO if result == mav.MAV_RESULT_ACCEPTED else SEV_WARNING
            self.notify(f"cmd:{command}", sev, reason, addr)
        if handler is not None and result == mav.MAV_RESULT_ACCEPTED and self._followup is not None:
            self.outbox.send(self._followup, addr)
        self._followup = None

    def _on_command_int(self, rx: Received) -> None:
        m = rx.msg
        if not _for_us(m.target_system, m.target_component):
            self.counters.not_for_us += 1
            return
        self.counters.commands += 1
        hdr = m.get_header()
        if m.command == mav.MAV_CMD_INJECT_FAILURE:  # its params 1-3 are the same in COMMAND_INT
            self._run_command(m.command, [m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z],
                              hdr, rx.addr)
            return
        self.counters.commands_unsupported += 1
        self.outbox.send(tm.command_ack(m.command, mav.MAV_RESULT_UNSUPPORTED, hdr.srcSystem, hdr.srcComponent),
                         rx.addr)

    def _cmd_arm_disarm(self, p: list[float]) -> tuple[int, str | None]:
        v = self.vehicle
        if p[0] == 0.0:
            was = v.armed
            v.disarm()
            return mav.MAV_RESULT_ACCEPTED, "disarmed" if was else None
        if p[0] != 1.0:
            return RESULT_INVALID, f"arm/disarm: param 1 must be 1 (arm) or 0 (disarm), got {p[0]:g}"
        if v.armed:
            return mav.MAV_RESULT_ACCEPTED, None
        timeout_s = v.params["FS_SP_TIMEOUT"]
        if not self.failsafe.setpoint_fresh(v.t_ns, timeout_s):
            age = self.failsafe.setpoint_age_s(v.t_ns)
            why = "no setpoint received" if age is None else f"last setpoint {age:.2f} s ago"
            return mav.MAV_RESULT_DENIED, f"arming refused: {why} (need one within {timeout_s:g} s)"
        try:
            v.arm()
        except (ArmingError, ParamError) as exc:
            return mav.MAV_RESULT_DENIED, f"arming refused: {exc}"
        self._max_thrust_N = v.max_thrust_N
        self.failsafe.on_arm(self._hb_clock())
        return mav.MAV_RESULT_ACCEPTED, f"armed, {v.ctrl_name.upper()}"

    def _cmd_load(self, p: list[float]) -> tuple[int, str | None]:
        v = self.vehicle
        if all(x == 0.0 for x in p):
            v.clear_disturbances()
            return mav.MAV_RESULT_ACCEPTED, "loads cleared"
        mass, x, y, dur, tx, ty, tz = p
        if not (0.0 <= mass <= MAX_LOAD_KG and 0.0 <= dur <= MAX_DURATION_S):
            return RESULT_INVALID, (f"load refused: mass {mass:g} kg must be in [0, {MAX_LOAD_KG:g}], "
                                    f"duration {dur:g} s in [0, {MAX_DURATION_S:g}]")
        if max(abs(x), abs(y)) > MAX_LOAD_ARM_M or max(abs(tx), abs(ty), abs(tz)) > MAX_LOAD_TORQUE_NM:
            return RESULT_INVALID, (f"load refused: |x|, |y| must be <= {MAX_LOAD_ARM_M:g} m and "
                                    f"|torque| <= {MAX_LOAD_TORQUE_NM:g} N m")
        try:
            v.add_load(mass, x, y, dur, (tx, ty, tz))
        except ValueError as exc:
            return RESULT_INVALID, f"load refused: {exc}"
        return mav.MAV_RESULT_ACCEPTED, None

    def _cmd_gust(self, p: list[float]) -> tuple[int, str | None]:
        peak1, peak2, decay = p[:3]
        if decay == 0.0:
            decay = DEFAULT_GUST_DECAY_S
        if not (0.0 <= peak1 <= MAX_GUST_N and 0.0 <= peak2 <= MAX_GUST_N and 0.0 < decay <= MAX_GUST_DECAY_S):
            return RESULT_INVALID, (f"gust refused: peaks must be in [0, {MAX_GUST_N:g}] N, "
                                    f"decay in (0, {MAX_GUST_DECAY_S:g}] s")
        try:
            self.vehicle.add_gust(peak1, peak2, decay)
        except ValueError as exc:
            return RESULT_INVALID, f"gust refused: {exc}"
        return mav.MAV_RESULT_ACCEPTED, None

    def _cmd_reset(self, p: list[float]) -> tuple[int, str | None]:
        self.vehicle.reset()
        return mav.MAV_RESULT_ACCEPTED, "vehicle reset"

    def _cmd_inject_failure(self, p: list[float]) -> tuple[int, str | None]:
        """MAV_CMD_INJECT_FAILURE as PX4 handles it (sitl/vehicle/failures.py, docs/failures.md)."""
        v = self.vehicle
        decision = decide_failure(p, enabled=int(v.params["SYS_FAILURE_EN"]) == 1)
        req = decision.request
        if req is not None:
            v.inject_failure(req)
            # every injection and clearing is said (never rate-limited); an injected failure is a warning
            cleared = decision.text is not None and decision.text.startswith("failure cleared")
            self.notify("failure", SEV_INFO if cleared else SEV_WARNING, decision.text or "", limit=False)
            return decision.result, None
        if decision.result == FAILURE_INVALID:
            return RESULT_INVALID, decision.text
        return decision.result, decision.text

    def _cmd_request_message(self, p: list[float]) -> tuple[int, str | None]:
        provider = self.message_providers.get(int(p[0]))
        if provider is None or p[0] != int(p[0]):
            return mav.MAV_RESULT_DENIED, None
        self._followup = provider()
        return mav.MAV_RESULT_ACCEPTED, None

    def _cmd_request_capabilities(self, p: list[float]) -> tuple[int, str | None]:
        if p[0] != 1.0:
            return mav.MAV_RESULT_DENIED, None
        self._followup = tm.autopilot_version()
        return mav.MAV_RESULT_ACCEPTED, None

    # parameters

    def _on_param_list(self, rx: Received) -> None:
        m = rx.msg
        if not _for_us(m.target_system, m.target_component):
            self.counters.not_for_us += 1
            return
        self.counters.param_lists += 1
        values = self.vehicle.params.as_dict()
        for s in param_specs():
            self.outbox.send_bulk(tm.param_value(s.name, values[s.name]), rx.addr)

    def _on_param_read(self, rx: Received) -> None:
        m = rx.msg
        if not _for_us(m.target_system, m.target_component):
            self.counters.not_for_us += 1
            return
        name = tm.param_id(m.param_id)
        if m.param_index >= 0:
            specs = param_specs()
            if m.param_index >= len(specs):
                self.counters.params_unknown += 1
                self.notify("param:?", SEV_WARNING, f"no parameter with index {m.param_index}", rx.addr)
                return
            name = specs[m.param_index].name
        try:
            spec(name)
        except ParamError as exc:
            self.counters.params_unknown += 1
            self.notify("param:?", SEV_WARNING, str(exc), rx.addr)
            return
        self.outbox.send(tm.param_value(name, self.vehicle.params[name]), rx.addr)

    def _on_param_set(self, rx: Received) -> None:
        m = rx.msg
        if not _for_us(m.target_system, m.target_component):
            self.counters.not_for_us += 1
            return
        self.counters.param_sets += 1
        name = tm.param_id(m.param_id)
        try:
            spec(name)
        except ParamError:
            self.counters.params_unknown += 1
            self.notify("param:?", SEV_WARNING, param_refusal_text(name, "unknown parameter"), rx.addr)
            return
        params = self.vehicle.params
        before = params.as_dict()
        value = m.param_value
        if math.isfinite(value) and not spec(name).is_int:
            value = tm.decimal_from_float32(value)
        try:
            self.vehicle.set_param(name, value)
        except ParamError as exc:
            self.counters.params_refused += 1
            self.outbox.send(tm.param_value(name, params[name]), rx.addr)
            self.notify(f"param:{name}", SEV_WARNING, param_refusal_text(name, _refusal_reason(name, exc)), rx.addr)
            return
        after = params.as_dict()
        self.outbox.send(tm.param_value(name, after[name]), rx.addr)
        for s in param_specs():
            if s.name != name and after[s.name] != before[s.name]:
                self.outbox.send(tm.param_value(s.name, after[s.name]), rx.addr)
        if name.startswith("SIM_") and self.vehicle.armed:
            self.notify(f"param:{name}", SEV_INFO, f"{name} takes effect at the next arm", rx.addr)

    # time

    def _on_ftp(self, rx: Received) -> None:
        m = rx.msg
        if not _for_us(m.target_system, m.target_component):
            self.counters.not_for_us += 1
            return
        hdr = m.get_header()
        self.counters.ignored += 1
        self.outbox.send(tm.ftp_nak(m.payload, hdr.srcSystem, hdr.srcComponent), rx.addr)

    def _on_timesync(self, rx: Received) -> None:
        m = rx.msg
        if m.tc1 != 0:
            return  # an answer to a request of ours; we send none
        self.counters.timesyncs += 1
        self.outbox.send(tm.timesync_reply(self.vehicle.t_ns, m.ts1), rx.addr)
