"""The link's MAVLink messages, built from values (docs/architecture.md, "The link"). Pure.

No sockets, no clocks: every function turns values into pymavlink message objects
(`pymavlink.dialects.v20.common`), which the endpoint packs and sends. The ground
station decodes the same messages, so the field mapping lives here once:

- the 66 ms bundle (`telemetry_bundle`): ATTITUDE (measured eta, sigma),
  ATTITUDE_TARGET (eta_r1 as a quaternion, sigma_r as body rates, thrust normalised
  to [0, 1]), DEBUG_VECT FC / FV / GAIN / UD (rad/s^2) and DIST (N m),
  ACTUATOR_OUTPUT_STATUS (rotor speeds, rad/s, in actuator[0..3]), and from the link handler
  DEBUG_VECT SPRX (the setpoints as the vehicle received them: `SetpointRxWindow`);
- HEARTBEAT (the flight mode in PX4's custom_mode layout, failsafes in system_status),
  SYS_STATUS (failsafe causes in its health bits), STATUSTEXT (chunked above 50 characters),
  PARAM_VALUE (integers bytewise, PX4's encoding: `param_to_wire` / `param_from_wire`),
  COMMAND_ACK, SYSTEM_TIME (the lockstep acknowledgement), TIMESYNC, AUTOPILOT_VERSION,
  MESSAGE_INTERVAL;
- what the ground station sends that the vehicle acts on: `setpoint_message`
  (SET_ATTITUDE_TARGET), `command_long`; the GCS and the offline runner both build
  them here, so the vehicle gets the same frames from either.

Times: time_boot_ms / time_usec are vehicle time (ns since boot in, truncated).
"""

from __future__ import annotations

import functools
import math
import struct
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mav

from protocol.link import DEBUG_VECT_NAMES, SETPOINT_TYPE_MASK, VEHICLE_COMPID, VEHICLE_SYSID
from protocol.mapping import euler_to_quat
from protocol.params import ParamSpec, param_specs
from protocol.vehicle_state import MODE_STABILIZED, SENSORS_PRESENT, custom_mode_of, sensors_health

Vec3 = tuple[float, float, float]

#: MAVLink's STATUSTEXT text field length (characters per chunk).
STATUSTEXT_CHUNK_CHARS = 50
#: Rotor outputs reported in ACTUATOR_OUTPUT_STATUS.
ROTOR_COUNT = 4
_ACTUATOR_SLOTS = 32
_UINT32_MASK = 0xFFFF_FFFF
_UINT16_MAX = 0xFFFF

#: DEBUG_VECT name of the vehicle's own count of the setpoints it received, sent with every
#: bundle by the link handler (x: accepted in the last second of vehicle time, Hz; y: age of the
#: last accepted one, ms, -1 before the first; z: refused so far). docs/link-gcs.md.
SETPOINT_RX_NAME = "SPRX"
#: the window of the SPRX rate, ns of vehicle time
SETPOINT_RX_WINDOW_NS = 1_000_000_000

#: Message types of one telemetry bundle as the link handler sends it (with SPRX) and how many of each.
BUNDLE_COUNTS: dict[str, int] = {
    "ATTITUDE": 1,
    "ATTITUDE_TARGET": 1,
    "DEBUG_VECT": len(DEBUG_VECT_NAMES) + 1,
    "ACTUATOR_OUTPUT_STATUS": 1,
}

#: AUTOPILOT_VERSION capabilities: MAVLink 2, parameters bytewise (integers as their int32 bytes in
#: the float field, as PX4; `param_to_wire`), SET_ATTITUDE_TARGET, MAV_CMD_DO_SET_MODE.
CAPABILITIES = (
    mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)


class ControlSnapshot(Protocol):
    """What the bundle needs from a controller output (sitl.control.base.ControlOutput fits)."""

    @property
    def eta_r1(self) -> Vec3: ...
    @property
    def sigma_r(self) -> Vec3: ...
    @property
    def u_D(self) -> Vec3: ...
    @property
    def f_c(self) -> Vec3: ...
    @property
    def fv_hat(self) -> Vec3: ...
    @property
    def gain(self) -> Vec3: ...


class TickSnapshot(Protocol):
    """What the bundle needs from one tick (sitl.vehicle.records.TickRecord fits)."""

    @property
    def t_ns(self) -> int: ...
    @property
    def eta(self) -> Vec3: ...
    @property
    def sigma(self) -> Vec3: ...
    @property
    def control(self) -> ControlSnapshot: ...
    @property
    def omega_rad_s(self) -> Sequence[float]: ...
    @property
    def dist_torque_Nm(self) -> Vec3: ...


def time_boot_ms(t_ns: int) -> int:
    """Vehicle time in ns to MAVLink's uint32 time_boot_ms (wraps after 49.7 days)."""
    return (t_ns // 1_000_000) & _UINT32_MASK


@dataclass(frozen=True, slots=True)
class SetpointRx:
    """The setpoints as the vehicle received them, at one instant of vehicle time.

    rate_hz: setpoints accepted in the last second (SETPOINT_RX_WINDOW_NS) of vehicle time, per
    second; age_ms: vehicle time since the last accepted one (None before the first);
    refused: setpoints refused so far (bad quaternion or thrust).
    """

    rate_hz: float
    age_ms: float | None
    refused: int


class SetpointRxWindow:
    """The vehicle's own count of the setpoints it receives, on its own clock. Pure: the caller
    gives the vehicle time of each arrival and of each snapshot, so lockstep repeats exactly."""

    __slots__ = ("_arrivals", "_last_ns", "_window_ns", "refused")

    def __init__(self, window_ns: int = SETPOINT_RX_WINDOW_NS) -> None:
        self._window_ns = int(window_ns)
        self._arrivals: deque[int] = deque()
        self._last_ns: int | None = None
        self.refused = 0

    def on_setpoint(self, t_ns: int, accepted: bool) -> None:
        """A setpoint reached the handler at vehicle time t_ns (accepted or refused)."""
        if not accepted:
            self.refused += 1
            return
        arrivals = self._arrivals
        arrivals.append(t_ns)
        self._last_ns = t_ns
        floor = t_ns - self._window_ns
        while arrivals[0] <= floor:
            arrivals.popleft()

    def snapshot(self, t_ns: int) -> SetpointRx:
        """The figures at vehicle time t_ns (arrivals in (t_ns - window, t_ns])."""
        arrivals = self._arrivals
        floor = t_ns - self._window_ns
        while arrivals and arrivals[0] <= floor:
            arrivals.popleft()
        last = self._last_ns
        age = None if last is None else max(0, t_ns - last) / 1e6
        return SetpointRx(len(arrivals) * 1e9 / self._window_ns, age, self.refused)


def setpoint_rx_message(rx: SetpointRx, t_ns: int) -> mav.MAVLink_debug_vect_message:
    """DEBUG_VECT `SPRX` (see SETPOINT_RX_NAME): x rate Hz, y age ms (-1: none yet), z refused count.

    Never NaN: a ground station counts non-finite frames as a lying vehicle's."""
    age = -1.0 if rx.age_ms is None else float(rx.age_ms)
    return mav.MAVLink_debug_vect_message(SETPOINT_RX_NAME.encode(), t_ns // 1000, float(rx.rate_hz), age,
                                          float(rx.refused))


def telemetry_bundle(tick: TickSnapshot, thrust_norm: float,
                     setpoint_rx: SetpointRx | None = None) -> list[mav.MAVLink_message]:
    """The 66 ms bundle for one tick; thrust_norm is total thrust / maximum total thrust in [0, 1].

    With setpoint_rx (the link handler always gives it) DEBUG_VECT SPRX follows ATTITUDE.
    """
    t_ms = time_boot_ms(tick.t_ns)
    t_us = tick.t_ns // 1000
    c = tick.control
    eta, sigma = tick.eta, tick.sigma
    q = euler_to_quat(c.eta_r1[0], c.eta_r1[1], c.eta_r1[2])
    sr = c.sigma_r
    thrust = min(1.0, max(0.0, float(thrust_norm)))
    out: list[mav.MAVLink_message] = [
        mav.MAVLink_attitude_message(t_ms, eta[0], eta[1], eta[2], sigma[0], sigma[1], sigma[2]),
        mav.MAVLink_attitude_target_message(t_ms, 0, list(q), sr[0], sr[1], sr[2], thrust),
    ]
    for name, v in zip(DEBUG_VECT_NAMES, (c.f_c, c.fv_hat, c.gain, c.u_D, tick.dist_torque_Nm)):
        out.append(mav.MAVLink_debug_vect_message(name.encode(), t_us, v[0], v[1], v[2]))
    rotors = [float(w) for w in tick.omega_rad_s[:ROTOR_COUNT]]
    out.append(mav.MAVLink_actuator_output_status_message(t_us, len(rotors),
                                                          rotors + [0.0] * (_ACTUATOR_SLOTS - len(rotors))))
    if setpoint_rx is not None:
        # second, right behind ATTITUDE: a budget's queue drops the tail of a bundle first
        out.insert(1, setpoint_rx_message(setpoint_rx, tick.t_ns))
    return out


def heartbeat(armed: bool, main_mode: int = MODE_STABILIZED, critical: bool = False
              ) -> mav.MAVLink_heartbeat_message:
    """The vehicle's HEARTBEAT: a generic-autopilot quadrotor; base_mode the armed flag and
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode the PX4 main mode (protocol.vehicle_state);
    system_status MAV_STATE_CRITICAL while a failsafe is active (critical), else ACTIVE armed and
    STANDBY disarmed. The causes are in SYS_STATUS (`sys_status`), never in custom_mode."""
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
    if armed:
        base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
    if critical:
        state = mav.MAV_STATE_CRITICAL
    else:
        state = mav.MAV_STATE_ACTIVE if armed else mav.MAV_STATE_STANDBY
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_GENERIC, base,
                                         custom_mode_of(main_mode), state, 3)


def is_armed(msg: mav.MAVLink_heartbeat_message) -> bool:
    """The armed flag of a HEARTBEAT."""
    return bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)


def sys_status(load_permille: float, errors_comm: int,
               rejected_measurements: int = 0, *, drop_rate_comm: int = 0,
               unhealthy: tuple[str, ...] = ()) -> mav.MAVLink_sys_status_message:
    """SYS_STATUS: load = loop CPU use in per mille (d%), errors_comm = rejected frames.

    Sensors present and enabled: protocol.vehicle_state.SENSORS_PRESENT; health: every one healthy
    but those of the active causes (`unhealthy`, names of protocol.vehicle_state.HEALTH_BITS), and no
    geofence breached (tools read an absent fence's health bit as "breached" otherwise).
    errors_count1 carries the measurement guard's rejected samples. drop_rate_comm: frames the
    emulated radio link dropped in the last second, both directions, in 0.01 % (docs/link.md).
    No battery.
    """
    load = int(min(1000, max(0, round(load_permille))))
    drop = int(min(10_000, max(0, drop_rate_comm)))
    health = sensors_health(unhealthy) | mav.MAV_SYS_STATUS_GEOFENCE
    return mav.MAVLink_sys_status_message(SENSORS_PRESENT, SENSORS_PRESENT, health, load,
                                          _UINT16_MAX, -1, -1, drop,
                                          min(_UINT16_MAX, int(errors_comm)),
                                          min(_UINT16_MAX, int(rejected_measurements)), 0, 0, 0)


def statustext(severity: int, text: str, chunk_id: int = 0) -> list[mav.MAVLink_statustext_message]:
    """STATUSTEXT message(s) for `text`.

    Up to 50 characters: one message with id 0. Longer: chunks of 50 characters with
    id = chunk_id (1..65535, the caller's counter) and chunk_seq 0, 1, ...; the last
    chunk is shorter than 50 characters (an empty one is appended when needed), as
    MAVLink 2's STATUSTEXT extension specifies.
    """
    data = text.encode("ascii", errors="replace")
    n = STATUSTEXT_CHUNK_CHARS
    if len(data) <= n:
        return [mav.MAVLink_statustext_message(severity, data, 0, 0)]
    cid = (chunk_id - 1) % 0xFFFF + 1
    chunks = [data[i:i + n] for i in range(0, len(data), n)]
    if len(chunks[-1]) == n:
        chunks.append(b"")
    return [mav.MAVLink_statustext_message(severity, c, cid, seq) for seq, c in enumerate(chunks)]


def join_statustext(parts: Sequence[mav.MAVLink_statustext_message]) -> str:
    """The text of one STATUSTEXT, or of the chunks of one id in chunk_seq order."""
    ordered = sorted(parts, key=lambda m: m.chunk_seq)
    return "".join(_text(m.text) for m in ordered)


def _text(field: str | bytes) -> str:
    if isinstance(field, bytes):
        return field.rstrip(b"\0").decode("utf-8", errors="replace")
    return field.rstrip("\0")


def param_type(spec_: ParamSpec) -> int:
    """MAV_PARAM_TYPE of a parameter: INT32 for integers, REAL32 otherwise."""
    return mav.MAV_PARAM_TYPE_INT32 if spec_.is_int else mav.MAV_PARAM_TYPE_REAL32


#: MAV_PARAM_TYPE of the integer types -> struct format of their bytes (little-endian, in the float's 4)
_INT_FORMATS: dict[int, str] = {
    mav.MAV_PARAM_TYPE_UINT8: "<B", mav.MAV_PARAM_TYPE_INT8: "<b", mav.MAV_PARAM_TYPE_UINT16: "<H",
    mav.MAV_PARAM_TYPE_INT16: "<h", mav.MAV_PARAM_TYPE_UINT32: "<I", mav.MAV_PARAM_TYPE_INT32: "<i",
}
INT_PARAM_TYPES = frozenset(_INT_FORMATS)


def param_to_wire(value: float, is_int: bool) -> float:
    """The float field of a PARAM_VALUE / PARAM_SET: a float as itself, an integer bytewise (its
    int32 bytes read as a float32, PX4's encoding, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)."""
    if not is_int:
        return float(value)
    return float(struct.unpack("<f", struct.pack("<i", int(round(value))))[0])


def param_from_wire(raw: float, param_type: int) -> float:
    """The number a received param_value stands for. REAL32: itself. An integer type: bytewise, or,
    when the float is a whole number, that number (a C-cast sender: MAVProxy, pymavlink). No value
    of the table's integer ranges (|n| < 2**30) is a whole number bytewise except 0, so both read
    unambiguously. ValueError for a type this vehicle does not use (REAL64, INT64, UINT64)."""
    if param_type == mav.MAV_PARAM_TYPE_REAL32:
        return float(raw)
    fmt = _INT_FORMATS.get(int(param_type))
    if fmt is None:
        raise ValueError(f"param_type {param_type} is not supported (REAL32 or an integer type up to 32 bits)")
    v = float(raw)
    if math.isfinite(v) and v == round(v):
        return v
    data = struct.pack("<f", v)
    size = struct.calcsize(fmt)
    return float(struct.unpack(fmt, data[:size])[0])


def param_value(name: str, value: float) -> mav.MAVLink_param_value_message:
    """PARAM_VALUE of a table parameter (index = position in the table; integers bytewise)."""
    index = param_index(name)
    specs = param_specs()
    s = specs[index]
    return mav.MAVLink_param_value_message(name.encode(), param_to_wire(value, s.is_int), param_type(s), len(specs),
                                           index)


def param_index(name: str) -> int:
    """Position of `name` in the parameter table; KeyError if unknown."""
    return _param_indexes()[name]


@functools.cache
def _param_indexes() -> Mapping[str, int]:
    """Name -> PARAM_VALUE index, built from the table (and so the controller registry) on first use."""
    return {s.name: i for i, s in enumerate(param_specs())}


def param_id(field: str | bytes) -> str:
    """A param_id field (str or bytes, NUL-padded) as a Python string."""
    return _text(field)


def command_ack(command: int, result: int, target_system: int = 0, target_component: int = 0,
                result_param2: int = 0) -> mav.MAVLink_command_ack_message:
    return mav.MAVLink_command_ack_message(command, result, 0, result_param2, target_system, target_component)


def system_time(t_ns: int, unix_time_us: int = 0) -> mav.MAVLink_system_time_message:
    """SYSTEM_TIME: the lockstep acknowledgement carries the new vehicle time in time_boot_ms."""
    return mav.MAVLink_system_time_message(int(unix_time_us), time_boot_ms(t_ns))


def timesync_reply(t_ns: int, ts1: int) -> mav.MAVLink_timesync_message:
    """Answer to a TIMESYNC request (tc1 = 0): tc1 = our time in ns, ts1 echoed."""
    return mav.MAVLink_timesync_message(int(t_ns), int(ts1))


#: MAVLink FTP: opcodes and error codes used to refuse every request (no file system here).
FTP_OPEN_FILE_RO = 4
FTP_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_ERR_FILE_NOT_FOUND = 10
_FTP_HEADER = 12


def ftp_nak(request_payload: Sequence[int], target_system: int, target_component: int
            ) -> mav.MAVLink_file_transfer_protocol_message:
    """NAK to a MAVLink FTP request, so a tool that tries FTP first (MAVProxy's parameter
    download) falls back to the parameter protocol at once instead of timing out."""
    req = bytes(request_payload[:_FTP_HEADER]).ljust(_FTP_HEADER, b"\0")
    seq = int.from_bytes(req[0:2], "little")
    session, opcode = req[2], req[3]
    err = FTP_ERR_FILE_NOT_FOUND if opcode == FTP_OPEN_FILE_RO else FTP_ERR_UNKNOWN_COMMAND
    head = ((seq + 1) & 0xFFFF).to_bytes(2, "little") + bytes([session, FTP_NAK, 1, opcode, 0, 0]) + bytes(4)
    payload = list(head + bytes([err]))
    return mav.MAVLink_file_transfer_protocol_message(0, target_system, target_component,
                                                      payload + [0] * (251 - len(payload)))


def message_interval(message_id: int, interval_us: int) -> mav.MAVLink_message_interval_message:
    """MESSAGE_INTERVAL, the answer to MAV_CMD_GET_MESSAGE_INTERVAL (-1 off, 0 not sent by this vehicle)."""
    return mav.MAVLink_message_interval_message(int(message_id), int(interval_us))


def autopilot_version(sw_version: int = 0x0001_0000) -> mav.MAVLink_autopilot_version_message:
    """AUTOPILOT_VERSION for tools that ask (MAV_CMD_REQUEST_MESSAGE 148, REQUEST_AUTOPILOT_CAPABILITIES)."""
    return mav.MAVLink_autopilot_version_message(CAPABILITIES, sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                 0, 0, 0, [0] * 18)


# --- what the ground station sends -------------------------------------------------------------


def setpoint_message(time_boot_ms: int, eta_ref_rad: Sequence[float], thrust_norm: float,
                     target_system: int = VEHICLE_SYSID, target_component: int = VEHICLE_COMPID
                     ) -> mav.MAVLink_set_attitude_target_message:
    """SET_ATTITUDE_TARGET: q from the Euler reference (rad), body rates ignored, thrust normalised to [0, 1].

    time_boot_ms is the sender's clock (in lockstep: the vehicle time to advance to).
    """
    q = euler_to_quat(float(eta_ref_rad[0]), float(eta_ref_rad[1]), float(eta_ref_rad[2]))
    return mav.MAVLink_set_attitude_target_message(int(time_boot_ms) & _UINT32_MASK, target_system, target_component,
                                                   SETPOINT_TYPE_MASK, list(q), 0.0, 0.0, 0.0, float(thrust_norm))


def command_long(command: int, params: Sequence[float] = (), target_system: int = VEHICLE_SYSID,
                 target_component: int = VEHICLE_COMPID, confirmation: int = 0) -> mav.MAVLink_command_long_message:
    """COMMAND_LONG with params 1-7 (missing ones 0)."""
    p = [float(x) for x in params][:7]
    p += [0.0] * (7 - len(p))
    return mav.MAVLink_command_long_message(target_system, target_component, int(command), confirmation, *p)


# --- decoding what the ground station sends ----------------------------------------------------


def decimal_from_float32(value: float) -> float:
    """A float32 link field as the shortest decimal that gives the same float32.

    PARAM_SET carries its value as float32: 0.1 arrives as 0.10000000149. The parameter
    protocol reads it back as the decimal the sender typed (0.1), so a parameter set from
    a ground station reads back as typed. Non-finite values are returned unchanged.
    """
    if not math.isfinite(value):
        return value
    return float(str(np.float32(value)))


def thrust_from_link(thrust_norm: float, max_thrust_N: float) -> float:
    """SET_ATTITUDE_TARGET's normalised thrust to total thrust in N."""
    return thrust_norm * max_thrust_N
