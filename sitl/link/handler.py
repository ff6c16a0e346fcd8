"""What the vehicle does with each MAVLink message, and the tick that feeds the link.

See docs/architecture.md, "The link". The UDP server and the offline runner both drive
this handler (through `sitl.link.service.VehicleService`), so a scenario flown offline and one
flown over UDP in lockstep get the same treatment, failsafes included.

`LinkHandler` owns the vehicle's side of the link: setpoints into the TD's
sample-and-hold (lockstep: the vehicle clock advances to the setpoint's stamp first),
the parameter protocol (routed to `sitl.link.params.ParamProtocol`), COMMAND_LONG with
COMMAND_ACK, TIMESYNC, the failsafes, and the telemetry bundle every 66 ms of vehicle time.
It has no socket and no clock of its own: messages come in as `endpoint.Received`, everything
it sends goes to `outbox` (`sitl.link.outbox`: `urgent` in order, `bulk` for the parameter
list, which the runner spreads over ticks), and the runner passes the heartbeat-failsafe
clock (`hb_clock_ns`).

`errors_comm` (SYS_STATUS) = endpoint.counters.rejected + counters.rejected: frames that
did not parse or authenticate, refused setpoints, refused or unknown parameters, and
unsupported commands or commands with non-finite parameters. A state refusal (OFFBOARD
without a setpoint stream) is answered DENIED but is not a bad frame.

Flight modes (docs/link.md, "Flight modes"): STABILIZED (level attitude hold at the airframe's
hover thrust) and OFFBOARD (the SET_ATTITUDE_TARGET stream). The vehicle boots in STABILIZED and
arms in the mode it is in, with or without a setpoint stream; MAV_CMD_DO_SET_MODE (PX4's custom
mode layout) or MAV_CMD_DO_SET_STANDARD_MODE switch. OFFBOARD needs a setpoint within
FS_SP_TIMEOUT; losing the stream in OFFBOARD falls back to STABILIZED (the setpoint failsafe), and
the stream coming back returns to OFFBOARD (a fallback only: a commanded STABILIZED stays).
Setpoints are taken while disarmed (they are the reference arming starts from) and in OFFBOARD;
armed in STABILIZED they are only kept for the switch.

Vehicle state goes out in MAVLink fields, not prose (protocol.vehicle_state): HEARTBEAT
custom_mode the mode, system_status MAV_STATE_CRITICAL during a failsafe, SYS_STATUS health bits
its cause (`unhealthy_causes`), a STATUSTEXT on each change. How parameters are encoded and
refused: sitl.link.params.

Message intervals (MAV_CMD_SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL, per message id): the
bundle's messages default to the 66 ms bundle, HEARTBEAT and SYS_STATUS to 1 s; an interval is
rounded to whole ticks and runs on the vehicle clock's grid (t % interval == 0), so lockstep
repeats. MAV_CMD_REQUEST_MESSAGE answers every message the vehicle sends (`message_providers`).
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mav

from protocol import telemetry as tm
from protocol.link import (
    CMD_SIM_GUST,
    CMD_SIM_LOAD,
    CMD_SIM_RESET,
    LOCKSTEP_MAX_STEP_NS,
    TELEMETRY_PERIOD_NS,
)
from protocol.mapping import QuaternionError, checked_quat_to_euler
from protocol.params import ParamError, spec
from protocol.scenario import (
    DEFAULT_GUST_DECAY_S,
    MAX_DURATION_S,
    MAX_GUST_DECAY_S,
    MAX_GUST_N,
    MAX_LOAD_ARM_M,
    MAX_LOAD_KG,
    MAX_LOAD_TORQUE_NM,
)
from protocol.vehicle_state import (
    GCS_HEARTBEAT_CAUSE,
    HEALTH_BITS,
    MODE_NAMES,
    MODE_OFFBOARD,
    MODE_STABILIZED,
)
from sitl.link.endpoint import Address, Received
from sitl.link.outbox import HandlerCounters, Outbox, RateLimiter, all_finite, for_us
from sitl.link.params import ParamProtocol
from sitl.vehicle.clock import lockstep_ticks
from sitl.vehicle.compiled import row_record
from sitl.vehicle.failsafe import Failsafe, FailsafeEvent
from sitl.vehicle.failures import INVALID as FAILURE_INVALID
from sitl.vehicle.failures import decide as decide_failure
from sitl.vehicle.records import TickRecord, TickRun
from sitl.vehicle.tick import TICK_NS, ArmingError, Vehicle

log = logging.getLogger("sitl.link")

#: SET_ATTITUDE_TARGET type_mask bits (MAVLink ATTITUDE_TARGET_TYPEMASK).
TYPEMASK_THRUST_IGNORE = 64
TYPEMASK_ATTITUDE_IGNORE = 128
_QUAT_BITS = struct.Struct("<4d")  #: a setpoint quaternion's four floats, as a key of their exact bits
# The limits of the simulation commands (MAX_LOAD_KG, ..., MAX_GUST_DECAY_S) are protocol.scenario's:
# one place, which the scenario file check reads too (docs/scenarios.md).

#: Internal command result: refused for its parameter values (answered DENIED, counted as a
#: rejected frame, unlike a refusal for the vehicle's state such as arming without setpoints).
RESULT_INVALID = -1

#: PX4's AUTO main mode and its LOITER sub mode: MAVSDK's "Hold" (offboard.stop() asks for it). An
#: attitude rig holds level attitude: STABILIZED.
PX4_MAIN_MODE_AUTO = 4
PX4_SUB_MODE_AUTO_LOITER = 3
#: MAV_CMD_DO_SET_STANDARD_MODE modes this vehicle answers, all with STABILIZED (it holds attitude
#: only); the others are denied
STANDARD_MODES_STABILIZED = frozenset({mav.MAV_STANDARD_MODE_POSITION_HOLD, mav.MAV_STANDARD_MODE_ALTITUDE_HOLD,
                                       mav.MAV_STANDARD_MODE_SAFE_RECOVERY})
#: the setpoint stream's cause name (protocol.vehicle_state.HEALTH_BITS)
SETPOINT_CAUSE = HEALTH_BITS[mav.MAV_SYS_STATUS_SENSOR_RC_RECEIVER]

#: Message ids of the telemetry bundle (the interval they share by default: TELEMETRY_PERIOD_NS).
BUNDLE_IDS = (mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_ATTITUDE_TARGET, mav.MAVLINK_MSG_ID_DEBUG_VECT,
              mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS)
#: Message ids the runner sends once a second by default.
ONCE_A_SECOND_IDS = (mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_SYS_STATUS)
#: Shortest interval a stream may be set to (one tick), us.
MIN_INTERVAL_US = TICK_NS // 1000

SEV_INFO = mav.MAV_SEVERITY_INFO
SEV_WARNING = mav.MAV_SEVERITY_WARNING
SEV_CRITICAL = mav.MAV_SEVERITY_CRITICAL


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
        #: called with each run of ticks advance() flies in one call (sitl.vehicle.records.TickRun), the
        #: records on_record would have had; without it, a handler with on_record flies tick by tick
        self.on_run: Callable[[TickRun], None] | None = None
        self._unix_us = unix_us
        self._mono_s = monotonic_s
        self.require_auth_heartbeat = require_auth_heartbeat
        self.failsafe = Failsafe()
        self.outbox = Outbox()
        self.counters = HandlerCounters()
        self.limiter = RateLimiter()
        self.param_protocol = ParamProtocol(vehicle, self.counters, self.outbox, self.notify)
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
            mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self.param_protocol.on_list,
            mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self.param_protocol.on_read,
            mav.MAVLINK_MSG_ID_PARAM_SET: self.param_protocol.on_set,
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
            mav.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mav.MAV_CMD_DO_SET_STANDARD_MODE: self._cmd_set_standard_mode,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            mav.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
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
            mav.MAV_CMD_DO_SET_MODE: 3,
            mav.MAV_CMD_DO_SET_STANDARD_MODE: 1,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: 2,
            mav.MAV_CMD_GET_MESSAGE_INTERVAL: 1,
        }
        self._followup: list[mav.MAVLink_message] = []
        #: the flight mode (PX4 main mode, protocol.vehicle_state); STABILIZED at boot
        self.main_mode = MODE_STABILIZED
        #: the setpoint failsafe moved OFFBOARD to STABILIZED: the stream's return goes back
        self._fallback = False
        #: the latest valid setpoint's content: attitude (rad) and total thrust (N), None if never sent
        self._sp_euler: tuple[float, float, float] | None = None
        #: the last quaternion converted, by its bits, and its Euler angles (a held reference repeats)
        self._q_bits = b""
        self._q_euler: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._sp_thrust_N: float | None = None
        #: the interval set per message id, ns (-1: off); absent: the default
        self.intervals_ns: dict[int, int] = {}
        self._bundle_default = True
        # the last command run: ((sender, command, params), its frame's seq, its MAV_RESULT)
        self._last_command: tuple[tuple[int, int, int, tuple[float, ...]], int, int] | None = None
        self._last_key_seq: tuple[tuple[int, int, int, tuple[float, ...]], int] | None = None
        #: extra message builders for MAV_CMD_REQUEST_MESSAGE (the runner adds SYS_STATUS)
        self.message_providers: dict[int, Callable[[], mav.MAVLink_message]] = {
            mav.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: tm.autopilot_version,
            mav.MAVLINK_MSG_ID_SYSTEM_TIME: lambda: tm.system_time(self.vehicle.t_ns, self._unix_us()),
            mav.MAVLINK_MSG_ID_SYS_STATUS: lambda: tm.sys_status(0.0, self.counters.rejected,
                                                                 self.vehicle.rejected_measurements,
                                                                 unhealthy=self.unhealthy_causes()),
        }

    # --- state ------------------------------------------------------------------------------

    def failsafe_causes(self) -> tuple[str, ...]:
        """The active failsafe causes (names of protocol.vehicle_state): the setpoint stream lost
        while armed in OFFBOARD's fallback, the GCS heartbeat's disarm until the next arming."""
        fs = self.failsafe
        out: tuple[str, ...] = ()
        if self.vehicle.armed and fs.setpoint_lost:
            out += (SETPOINT_CAUSE,)
        if fs.disarmed_by_heartbeat_loss:
            out += (GCS_HEARTBEAT_CAUSE,)
        return out

    def unhealthy_causes(self) -> tuple[str, ...]:
        """The causes SYS_STATUS reports as unhealthy bits (those with a bit: the setpoint stream)."""
        return tuple(c for c in self.failsafe_causes() if c in HEALTH_BITS.values())

    def heartbeat(self) -> mav.MAVLink_heartbeat_message:
        """The vehicle's HEARTBEAT now: armed flag, the flight mode, CRITICAL during a failsafe."""
        return tm.heartbeat(self.vehicle.armed, self.main_mode, bool(self.failsafe_causes()))

    @property
    def mode_name(self) -> str:
        return MODE_NAMES[self.main_mode]

    def _hover_thrust_N(self) -> float:
        v = self.vehicle
        return v.config.hover_thrust_n(v.params["SIM_THRUST_ACC"])

    def _stabilize(self) -> None:
        """STABILIZED's reference: level (the yaw held) at the airframe's hover thrust."""
        v = self.vehicle
        v.set_reference((0.0, 0.0, v.eta_ref[2]))
        v.set_thrust(self._hover_thrust_N())

    def _apply_setpoint(self) -> None:
        """OFFBOARD's reference: the latest setpoint's content."""
        v = self.vehicle
        if self._sp_euler is not None:
            v.set_reference(self._sp_euler)
        if self._sp_thrust_N is not None:
            v.set_thrust(self._sp_thrust_N)

    def set_mode(self, main_mode: int) -> tuple[int, str | None]:
        """Switch to a PX4 main mode (OFFBOARD or STABILIZED): (MAV_RESULT, the reason or the news)."""
        v = self.vehicle
        if main_mode == MODE_OFFBOARD:
            timeout_s = v.params["FS_SP_TIMEOUT"]
            if not self.failsafe.setpoint_fresh(v.t_ns, timeout_s):
                age = self.failsafe.setpoint_age_s(v.t_ns)
                why = "no setpoint received" if age is None else f"last setpoint {age:.2f} s ago"
                return mav.MAV_RESULT_DENIED, f"OFFBOARD refused: {why} (need one within {timeout_s:g} s)"
            was = self.main_mode
            self.main_mode = MODE_OFFBOARD
            self._fallback = False
            self.failsafe.setpoint_lost = False
            self._apply_setpoint()
            return mav.MAV_RESULT_ACCEPTED, None if was == MODE_OFFBOARD else "mode OFFBOARD"
        if main_mode == MODE_STABILIZED:
            was = self.main_mode
            self.main_mode = MODE_STABILIZED
            self._fallback = False
            if v.armed and was != MODE_STABILIZED:
                self._stabilize()
            return mav.MAV_RESULT_ACCEPTED, None if was == MODE_STABILIZED else "mode STABILIZED"
        return mav.MAV_RESULT_DENIED, (f"mode {main_mode} refused: this vehicle has OFFBOARD "
                                       f"({MODE_OFFBOARD}) and STABILIZED ({MODE_STABILIZED})")

    # --- the tick -------------------------------------------------------------------------

    def tick(self) -> TickRecord:
        """One vehicle tick: setpoint failsafe, vehicle.tick(), telemetry when due, the record to on_record."""
        v = self.vehicle
        fs = self.failsafe
        last = fs.last_setpoint_ns
        # cheap test first (every tick): the timeout is read from the table only when it may have run out
        if (last is not None and not fs.setpoint_lost and v.armed
                and v.t_ns - last >= self._sp_timeout_floor_ns and self.main_mode == MODE_OFFBOARD):
            timeout_s = v.params["FS_SP_TIMEOUT"]
            if fs.check_setpoint(v.t_ns, timeout_s, True) is FailsafeEvent.SETPOINT_LOST:
                self.main_mode = MODE_STABILIZED
                self._fallback = True
                self._stabilize()
                self.notify("failsafe", SEV_CRITICAL,
                            f"failsafe: no setpoint for {timeout_s:g} s, STABILIZED (reference level)",
                            limit=False)
        rec = v.tick()
        if self._bundle_default:
            if rec.t_ns % TELEMETRY_PERIOD_NS == 0:
                self._send_bundle(rec)
        else:
            self._streams(rec)
        if self.on_record is not None:
            self.on_record(rec)
        return rec

    def _send_bundle(self, rec: TickRecord) -> None:
        """The telemetry bundle of a tick it is due at (the default intervals), queued to go first."""
        urgent = self.outbox.urgent
        for m in tm.telemetry_bundle(rec, self.vehicle.thrust_N / self._max_thrust_N,
                                     self.setpoint_rx.snapshot(rec.t_ns)):
            urgent.append((m, None))

    def _streams(self, rec: TickRecord) -> None:
        """The messages due at this tick when some interval is not the default (see the module docstring)."""
        t = rec.t_ns
        due: set[int] = set()
        for mid in BUNDLE_IDS:
            iv = self.intervals_ns.get(mid, TELEMETRY_PERIOD_NS)
            if iv > 0 and t % iv == 0:
                due.add(mid)
        urgent = self.outbox.urgent
        if due:
            v = self.vehicle
            for m in tm.telemetry_bundle(rec, v.thrust_N / self._max_thrust_N, self.setpoint_rx.snapshot(t)):
                if m.get_msgId() in due:
                    urgent.append((m, None))
        for mid, iv in self.intervals_ns.items():
            if mid in BUNDLE_IDS or iv <= 0 or t % iv:
                continue
            provider = self.message_providers.get(mid)
            if provider is not None:
                urgent.append((provider(), None))

    def stream_on(self, message_id: int) -> bool:
        """False when a message sent once a second by the runner (HEARTBEAT, SYS_STATUS) was set to
        another interval (-1 off, or a tick stream of its own)."""
        return message_id not in self.intervals_ns

    def interval_us(self, message_id: int) -> int:
        """MESSAGE_INTERVAL's interval_us for a message id: -1 off, 0 not sent by this vehicle."""
        iv = self.intervals_ns.get(message_id)
        if iv is not None:
            return -1 if iv < 0 else iv // 1000
        if message_id in BUNDLE_IDS:
            return TELEMETRY_PERIOD_NS // 1000
        if message_id in ONCE_A_SECOND_IDS:
            return 1_000_000
        return 0

    def advance(self, n_ticks: int) -> None:
        """Run n_ticks ticks (lockstep), the reference held: as runs of compiled ticks where the
        vehicle can fly them so (`_run`), else one tick() at a time; either gives the same
        ticks, telemetry and records."""
        tick = self.tick
        run = self._run
        left = n_ticks
        while left > 0:
            flown = run(left)
            if flown == 0:
                tick()
                flown = 1
            left -= flown
        self.counters.lockstep_ticks += n_ticks

    def _run(self, n_ticks: int) -> int:
        """Up to n_ticks ticks as one run (Vehicle.tick_run): what tick() does for each, the
        telemetry of the ticks due and each record to on_run. 0 (nothing flown) where tick() must
        fly them: a record wanted tick by tick (on_record without on_run), streams at other
        intervals, the setpoint timeout able to run out within them, or the vehicle's own reasons."""
        if not self._bundle_default or (self.on_record is not None and self.on_run is None):
            return 0
        v = self.vehicle
        fs = self.failsafe
        last = fs.last_setpoint_ns
        if last is not None and not fs.setpoint_lost and v.armed and self.main_mode == MODE_OFFBOARD:
            # tick() checks the timeout once t - last reaches the floor: the run ends before that tick
            n_ticks = min(n_ticks, -((v.t_ns - last - self._sp_timeout_floor_ns) // TICK_NS))
            if n_ticks <= 0:
                return 0
        ticks = v.tick_run(n_ticks)
        if ticks is None:
            return 0
        t0 = ticks.t0_ns
        count = len(ticks)
        due = -(-t0 // TELEMETRY_PERIOD_NS) * TELEMETRY_PERIOD_NS  # the first tick of the run telemetry is due at
        end = t0 + count * TICK_NS
        while due < end:
            self._send_bundle(row_record(due, ticks.ctrl, ticks.eta_ref, ticks.row((due - t0) // TICK_NS)))
            due += TELEMETRY_PERIOD_NS
        if self.on_run is not None:
            self.on_run(ticks)
        return count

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
        if not for_us(m.target_system, m.target_component):
            self.counters.not_for_us += 1
            return
        v = self.vehicle
        reason = None
        euler = None
        use_att = not (m.type_mask & TYPEMASK_ATTITUDE_IGNORE)
        use_thrust = not (m.type_mask & TYPEMASK_THRUST_IGNORE)
        if use_att:
            q = m.q
            bits = _QUAT_BITS.pack(*q) if len(q) == 4 else b""
            if bits and bits == self._q_bits:
                euler = self._q_euler  # the same four floats, bit for bit: the same angles
            else:
                try:
                    euler = checked_quat_to_euler(q)
                except QuaternionError as exc:
                    reason = f"setpoint refused: {exc}"
                else:
                    self._q_bits, self._q_euler = bits, euler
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
                self._sp_euler = euler
            if use_thrust:
                self._sp_thrust_N = tm.thrust_from_link(thrust, self._max_thrust_N)
            if self.failsafe.on_setpoint(v.t_ns) is FailsafeEvent.SETPOINT_RESUMED:
                if self._fallback:
                    self._fallback = False
                    self.main_mode = MODE_OFFBOARD
                    self.notify("failsafe", SEV_INFO, "setpoint stream resumed, OFFBOARD", limit=False)
                else:
                    self.notify("failsafe", SEV_INFO, "setpoint stream resumed", limit=False)
            if not v.armed or self.main_mode == MODE_OFFBOARD:
                if euler is not None:
                    v.set_reference(euler)
                if use_thrust:
                    v.set_thrust(self._sp_thrust_N)  # type: ignore[arg-type]
        if self.lockstep:
            self.outbox.send(tm.system_time(v.t_ns, self._unix_us()), rx.addr)

    # commands

    def _on_command_long(self, rx: Received) -> None:
        m = rx.msg
        if not for_us(m.target_system, m.target_component):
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
        elif not all_finite(params):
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
        if handler is not None and result == mav.MAV_RESULT_ACCEPTED:
            for m in self._followup:
                self.outbox.send(m, addr)
        self._followup = []

    def _on_command_int(self, rx: Received) -> None:
        m = rx.msg
        if not for_us(m.target_system, m.target_component):
            self.counters.not_for_us += 1
            return
        self.counters.commands += 1
        hdr = m.get_header()
        if m.command in self._commands:  # none of them is positional: params 1-4 are the same in COMMAND_INT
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
        if self.main_mode == MODE_OFFBOARD and not self.failsafe.setpoint_fresh(v.t_ns, v.params["FS_SP_TIMEOUT"]):
            self.main_mode = MODE_STABILIZED  # the stream went while disarmed: arm holding level
        try:
            v.arm()
        except (ArmingError, ParamError) as exc:
            return mav.MAV_RESULT_DENIED, f"arming refused: {exc}"
        self._max_thrust_N = v.max_thrust_N
        self.failsafe.on_arm(self._hb_clock())
        self._fallback = False
        if self.main_mode == MODE_STABILIZED:
            self._stabilize()
        return mav.MAV_RESULT_ACCEPTED, f"armed, {v.ctrl_name.upper()}, {self.mode_name}"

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

    def _cmd_set_mode(self, p: list[float]) -> tuple[int, str | None]:
        """MAV_CMD_DO_SET_MODE in PX4's layout: param 1 MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (other base
        mode flags, such as MAVSDK's armed flag, are ignored), param 2 the main mode, param 3 the sub
        mode. MAVSDK's Hold (AUTO/LOITER) is STABILIZED here."""
        base, main, sub = p[0], p[1], p[2]
        if not (base == int(base) and main == int(main) and sub == int(sub)):
            return RESULT_INVALID, "set mode refused: params 1-3 must be whole numbers"
        if not int(base) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_DENIED, ("set mode refused: param 1 must have MAV_MODE_FLAG_CUSTOM_MODE_ENABLED "
                                           f"(1) with param 2 a PX4 main mode: OFFBOARD {MODE_OFFBOARD}, "
                                           f"STABILIZED {MODE_STABILIZED}")
        main_mode = int(main)
        if main_mode == PX4_MAIN_MODE_AUTO and int(sub) == PX4_SUB_MODE_AUTO_LOITER:
            main_mode = MODE_STABILIZED
        return self.set_mode(main_mode)

    def _cmd_set_standard_mode(self, p: list[float]) -> tuple[int, str | None]:
        if p[0] in STANDARD_MODES_STABILIZED:
            return self.set_mode(MODE_STABILIZED)
        return mav.MAV_RESULT_DENIED, (f"standard mode {p[0]:g} refused: this vehicle holds attitude only "
                                       "(POSITION_HOLD, ALTITUDE_HOLD, SAFE_RECOVERY: STABILIZED)")

    def _cmd_set_interval(self, p: list[float]) -> tuple[int, str | None]:
        """MAV_CMD_SET_MESSAGE_INTERVAL: param 1 message id, param 2 interval us (-1 off, 0 default)."""
        mid, us = p[0], p[1]
        if mid != int(mid) or int(mid) not in self.message_providers and int(mid) not in BUNDLE_IDS:
            return mav.MAV_RESULT_DENIED, f"message interval refused: this vehicle does not send message {mid:g}"
        m = int(mid)
        if m == mav.MAVLINK_MSG_ID_HEARTBEAT and us != 0:
            return mav.MAV_RESULT_DENIED, "message interval refused: HEARTBEAT stays at 1 Hz"
        if us == 0:
            self.intervals_ns.pop(m, None)
        elif us == -1:
            self.intervals_ns[m] = -1
        elif us >= MIN_INTERVAL_US and us <= 60e6:
            self.intervals_ns[m] = max(1, round(us / MIN_INTERVAL_US)) * TICK_NS
        else:
            return RESULT_INVALID, (f"message interval refused: {us:g} us must be -1 (off), 0 (default) or "
                                    f"in [{MIN_INTERVAL_US}, 60000000]")
        self._bundle_default = not self.intervals_ns
        return mav.MAV_RESULT_ACCEPTED, None

    def _cmd_get_interval(self, p: list[float]) -> tuple[int, str | None]:
        if p[0] != int(p[0]):
            return RESULT_INVALID, "message interval: param 1 must be a message id"
        self._followup = [tm.message_interval(int(p[0]), self.interval_us(int(p[0])))]
        return mav.MAV_RESULT_ACCEPTED, None

    def _bundle_now(self) -> list[mav.MAVLink_message]:
        rec = self.vehicle.last_record
        if rec is None:
            return []
        v = self.vehicle
        return tm.telemetry_bundle(rec, v.thrust_N / self._max_thrust_N, self.setpoint_rx.snapshot(rec.t_ns))

    def _cmd_request_message(self, p: list[float]) -> tuple[int, str | None]:
        """MAV_CMD_REQUEST_MESSAGE: the message (every one of the bundle's DEBUG_VECTs for DEBUG_VECT);
        the bundle's messages from the last tick (DENIED before the first)."""
        if p[0] != int(p[0]):
            return mav.MAV_RESULT_DENIED, None
        mid = int(p[0])
        if mid in BUNDLE_IDS:
            msgs = [m for m in self._bundle_now() if m.get_msgId() == mid]
            if not msgs:
                return mav.MAV_RESULT_DENIED, None
            self._followup = msgs
            return mav.MAV_RESULT_ACCEPTED, None
        if mid == mav.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            return mav.MAV_RESULT_DENIED, None
        provider = self.message_providers.get(mid)
        if provider is None:
            return mav.MAV_RESULT_DENIED, None
        self._followup = [provider()]
        return mav.MAV_RESULT_ACCEPTED, None

    def _cmd_request_capabilities(self, p: list[float]) -> tuple[int, str | None]:
        if p[0] != 1.0:
            return mav.MAV_RESULT_DENIED, None
        self._followup = [tm.autopilot_version()]
        return mav.MAV_RESULT_ACCEPTED, None

    # parameters

    # time

    def _on_ftp(self, rx: Received) -> None:
        m = rx.msg
        if not for_us(m.target_system, m.target_component):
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
