"""The vehicle's state in MAVLink fields, read from real frames: the flight mode in HEARTBEAT
custom_mode (PX4's layout), failsafes in system_status and SYS_STATUS health bits, parameter
refusals in their fixed form, parameters bytewise with their param_type honoured, message
intervals and MAV_CMD_REQUEST_MESSAGE (docs/link.md, "Flight modes", "Message intervals").

The vehicle side is the one the UDP server runs (VehicleService + LinkHandler), over the
in-memory endpoint with outgoing frames packed, so every check parses the bytes.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from protocol import telemetry as tm
from protocol.link import GCS_COMPID, GCS_SYSID
from protocol.mapping import nominal_thrust_norm
from protocol.params import param_specs
from protocol.vehicle_state import (
    GCS_HEARTBEAT_CAUSE,
    MODE_OFFBOARD,
    MODE_STABILIZED,
    health_causes,
    main_mode_of,
    mode_name,
    parse_param_refusal,
)
from sitl.link.endpoint import MEMORY_PEER, MemoryEndpoint
from sitl.link.handler import LinkHandler
from sitl.link.service import VehicleService
from sitl.vehicle.tick import Vehicle

SET_MODE = mav.MAV_CMD_DO_SET_MODE
CUSTOM = float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


class Bench:
    """A lockstep vehicle behind real frames; `wall_ns` is the heartbeat failsafe's clock."""

    def __init__(self) -> None:
        self.wall_ns = 0
        self.vehicle = Vehicle()
        self.handler = LinkHandler(self.vehicle, lockstep=True, hb_clock_ns=lambda: self.wall_ns,
                                   monotonic_s=lambda: self.wall_ns * 1e-9)
        self.ep = MemoryEndpoint(encode_outgoing=True)
        self.service = VehicleService(self.ep, self.handler)
        self.gcs = mav.MAVLink(None, GCS_SYSID, GCS_COMPID)
        self.rx = mav.MAVLink(None, 0, 0)
        self.thrust = nominal_thrust_norm()
        self.gcs_heartbeat()  # makes the ground station a peer: it receives what the vehicle sends

    def gcs_heartbeat(self) -> list:
        return self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def send(self, msg) -> list:
        self.ep.deliver(msg.pack(self.gcs), MEMORY_PEER)
        self.gcs.seq = (self.gcs.seq + 1) % 256
        self.service.lockstep_pass()
        return self.read()

    def read(self) -> list:
        out = []
        while self.ep.sent:
            data, addr = self.ep.sent.popleft()
            assert addr == MEMORY_PEER
            out += self.rx.parse_buffer(data) or []
        return out

    def status_frames(self):
        """The HEARTBEAT and SYS_STATUS the server sends once a second, as the GCS decodes them."""
        for m in self.service.status_messages(0.0):
            self.ep.send(m)
        msgs = self.read()
        (hb,) = [m for m in msgs if m.get_type() == "HEARTBEAT"]
        (st,) = [m for m in msgs if m.get_type() == "SYS_STATUS"]
        return hb, st

    def heartbeat_frame(self):
        return self.status_frames()[0]

    def command(self, command: int, *params: float) -> tuple[int, list]:
        """Send a COMMAND_LONG: (its MAV_RESULT, every message the vehicle answered)."""
        msgs = self.send(tm.command_long(command, params))
        (ack,) = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
        return ack.result, msgs

    def fly_to(self, t_ms: int, start_ms: int, step_ms: int = 5) -> None:
        for t in range(start_ms, t_ms + 1, step_ms):
            self.send(tm.setpoint_message(t, (0.0, 0.0, 0.0), self.thrust))

    def arm(self, offboard: bool = True) -> None:
        """The standard flow: stream, OFFBOARD, arm (offboard=False: arm in STABILIZED)."""
        self.gcs_heartbeat()
        self.fly_to(0, 0)
        if offboard:
            assert self.command(SET_MODE, CUSTOM, MODE_OFFBOARD)[0] == mav.MAV_RESULT_ACCEPTED
        assert self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)[0] == mav.MAV_RESULT_ACCEPTED


def texts(msgs) -> list[str]:
    """The STATUSTEXTs among msgs, chunks of one id joined (MAVLink 2 STATUSTEXT extension)."""
    out: list[str] = []
    chunks: dict[int, list] = {}
    for m in msgs:
        if m.get_type() != "STATUSTEXT":
            continue
        if m.id == 0:
            out.append(tm.join_statustext([m]))
        else:
            chunks.setdefault(m.id, []).append(m)
    return out + [tm.join_statustext(parts) for parts in chunks.values()]


def test_heartbeat_says_standby_active_and_the_mode_when_all_is_well():
    b = Bench()
    hb, st = b.status_frames()
    assert hb.system_status == mav.MAV_STATE_STANDBY and main_mode_of(hb.custom_mode) == MODE_STABILIZED
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and hb.autopilot == mav.MAV_AUTOPILOT_GENERIC
    assert health_causes(st.onboard_control_sensors_present, st.onboard_control_sensors_health) == ()
    b.arm()
    b.fly_to(200, 5)
    hb, st = b.status_frames()
    assert hb.system_status == mav.MAV_STATE_ACTIVE and mode_name(hb.custom_mode) == "OFFBOARD"
    assert hb.custom_mode == MODE_OFFBOARD << 16 and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert health_causes(st.onboard_control_sensors_present, st.onboard_control_sensors_health) == ()


def test_arming_needs_no_stream_and_holds_level_at_hover_thrust_in_stabilized():
    b = Bench()
    result, msgs = b.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert result == mav.MAV_RESULT_ACCEPTED and "armed, RDCDRC, STABILIZED" in texts(msgs)
    assert b.vehicle.armed and b.vehicle.eta_ref == (0.0, 0.0, 0.0)
    assert b.vehicle.thrust_N == pytest.approx(b.vehicle.config.hover_thrust_n(b.vehicle.params["SIM_THRUST_ACC"]))
    # armed in STABILIZED, setpoints are kept for the switch, not flown
    b.fly_to(100, 0)
    b.send(tm.setpoint_message(105, (0.1, 0.0, 0.0), b.thrust))
    assert b.vehicle.eta_ref == (0.0, 0.0, 0.0)
    assert main_mode_of(b.heartbeat_frame().custom_mode) == MODE_STABILIZED
    # OFFBOARD takes the latest setpoint at once
    result, msgs = b.command(SET_MODE, CUSTOM, MODE_OFFBOARD)
    assert result == mav.MAV_RESULT_ACCEPTED and "mode OFFBOARD" in texts(msgs)
    assert b.vehicle.eta_ref[0] == pytest.approx(0.1)
    # and STABILIZED, commanded, levels it again
    assert b.command(SET_MODE, CUSTOM, MODE_STABILIZED)[0] == mav.MAV_RESULT_ACCEPTED
    assert b.vehicle.eta_ref == (0.0, 0.0, 0.0)


def test_offboard_refused_with_the_reason_without_a_recent_setpoint():
    b = Bench()
    result, msgs = b.command(SET_MODE, CUSTOM, MODE_OFFBOARD)
    assert result == mav.MAV_RESULT_DENIED
    assert texts(msgs) == ["OFFBOARD refused: no setpoint received (need one within 0.5 s)"]
    b.fly_to(0, 0)
    b.fly_to(700, 600, step_ms=100)  # lockstep: the clock runs to 700 ms, the last setpoint fresh
    assert b.command(SET_MODE, CUSTOM, MODE_OFFBOARD)[0] == mav.MAV_RESULT_ACCEPTED
    assert b.command(SET_MODE, CUSTOM, MODE_STABILIZED)[0] == mav.MAV_RESULT_ACCEPTED
    # a refused setpoint advances the clock but is no setpoint: 0.6 s later OFFBOARD is refused
    bad = mav.MAVLink_set_attitude_target_message(1300, 1, 1, 7, [2.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, b.thrust)
    b.send(bad)
    result, msgs = b.command(SET_MODE, CUSTOM, MODE_OFFBOARD)
    assert result == mav.MAV_RESULT_DENIED and "last setpoint 0.60 s ago" in texts(msgs)[0]
    # a main mode this vehicle does not have, and a base mode without the custom flag
    assert b.command(SET_MODE, CUSTOM, 2)[0] == mav.MAV_RESULT_DENIED
    assert b.command(SET_MODE, 0.0, MODE_OFFBOARD)[0] == mav.MAV_RESULT_DENIED
    # MAVSDK's Hold (PX4 AUTO / LOITER) and the standard modes that hold: STABILIZED
    assert b.command(SET_MODE, CUSTOM, 4, 3)[0] == mav.MAV_RESULT_ACCEPTED
    assert b.command(mav.MAV_CMD_DO_SET_STANDARD_MODE, mav.MAV_STANDARD_MODE_POSITION_HOLD)[0] == \
        mav.MAV_RESULT_ACCEPTED
    assert b.command(mav.MAV_CMD_DO_SET_STANDARD_MODE, mav.MAV_STANDARD_MODE_MISSION)[0] == mav.MAV_RESULT_DENIED
    assert main_mode_of(b.heartbeat_frame().custom_mode) == MODE_STABILIZED
    assert b.handler.counters.rejected == 1  # the bad setpoint; the mode refusals are state refusals


def test_setpoint_loss_falls_back_to_stabilized_critical_with_its_health_bit_until_the_stream_resumes():
    b = Bench()
    b.arm()
    b.fly_to(100, 5)
    b.send(tm.setpoint_message(105, (0.1, 0.0, 0.2), b.thrust))
    # a refused setpoint 0.6 s later still runs the vehicle to its stamp (the reference held), so the
    # failsafe fires on the way and nothing resumes the stream
    bad = mav.MAVLink_set_attitude_target_message(700, 1, 1, 7, [2.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, b.thrust)
    msgs = b.send(bad)
    assert "failsafe: no setpoint for 0.5 s, STABILIZED (reference level)" in texts(msgs)
    assert [m.time_boot_ms for m in msgs if m.get_type() == "SYSTEM_TIME"] == [700]
    assert b.vehicle.eta_ref[:2] == (0.0, 0.0) and b.vehicle.eta_ref[2] == pytest.approx(0.2)  # level, yaw held
    hb, st = b.status_frames()
    assert hb.system_status == mav.MAV_STATE_CRITICAL and main_mode_of(hb.custom_mode) == MODE_STABILIZED
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert health_causes(st.onboard_control_sensors_present, st.onboard_control_sensors_health) == \
        ("setpoint_timeout",)
    msgs = b.send(tm.setpoint_message(705, (0.0, 0.0, 0.0), b.thrust))
    assert "setpoint stream resumed, OFFBOARD" in texts(msgs)
    hb, st = b.status_frames()
    assert (hb.system_status, main_mode_of(hb.custom_mode)) == (mav.MAV_STATE_ACTIVE, MODE_OFFBOARD)
    assert health_causes(st.onboard_control_sensors_present, st.onboard_control_sensors_health) == ()


def test_heartbeat_loss_disarms_and_stays_critical_until_the_next_arming():
    b = Bench()
    b.arm()
    b.fly_to(100, 5)
    b.wall_ns += 6_000_000_000  # 6 s of wall time without a GCS heartbeat (lockstep: wall clock)
    msgs = b.send(tm.setpoint_message(105, (0.0, 0.0, 0.0), b.thrust))
    assert any("no GCS heartbeat" in t for t in texts(msgs))
    hb = b.heartbeat_frame()
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    # disarmed and CRITICAL: the GCS reads the heartbeat failsafe (no SYS_STATUS bit names a GCS link)
    assert hb.system_status == mav.MAV_STATE_CRITICAL and b.handler.failsafe_causes() == (GCS_HEARTBEAT_CAUSE,)
    b.gcs_heartbeat()
    assert b.heartbeat_frame().system_status == mav.MAV_STATE_CRITICAL
    b.fly_to(200, 110)
    assert b.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)[0] == mav.MAV_RESULT_ACCEPTED
    hb = b.heartbeat_frame()
    assert hb.system_status == mav.MAV_STATE_ACTIVE and main_mode_of(hb.custom_mode) == MODE_OFFBOARD


def _refusal(msgs, name: str) -> tuple[str, str]:
    parsed = [parse_param_refusal(t) for t in texts(msgs)]
    (hit,) = [p for p in parsed if p is not None]
    value = [m for m in msgs if m.get_type() == "PARAM_VALUE"]
    if value:
        assert value[0].param_id == name
    return hit


def test_every_refused_parameter_set_names_the_parameter_exactly():
    b = Bench()
    before = b.vehicle.params["TD_H0"]
    msgs = b.send(mav.MAVLink_param_set_message(1, 1, b"TD_H0", 0.001, mav.MAV_PARAM_TYPE_REAL32))
    name, reason = _refusal(msgs, "TD_H0")
    assert name == "TD_H0" and reason and not reason.startswith("TD_H0:")
    assert [m.param_value for m in msgs if m.get_type() == "PARAM_VALUE"] == [float(np.float32(before))]  # unchanged
    # refused because of another parameter: still named by the one that was set
    b.send(mav.MAVLink_param_set_message(1, 1, b"TD_H0", 0.05, mav.MAV_PARAM_TYPE_REAL32))
    assert b.vehicle.params["TD_H0"] == 0.05
    msgs = b.send(mav.MAVLink_param_set_message(1, 1, b"TD_H", 0.08, mav.MAV_PARAM_TYPE_REAL32))
    name, reason = _refusal(msgs, "TD_H")
    assert name == "TD_H" and "TD_H0" in reason
    msgs = b.send(mav.MAVLink_param_set_message(1, 1, b"RD_K1", float("nan"), mav.MAV_PARAM_TYPE_REAL32))
    assert _refusal(msgs, "RD_K1")[0] == "RD_K1"
    msgs = b.send(mav.MAVLink_param_set_message(1, 1, b"NO_SUCH", 1.0, mav.MAV_PARAM_TYPE_REAL32))
    assert _refusal(msgs, "NO_SUCH") == ("NO_SUCH", "unknown parameter")
    b.arm()
    msgs = b.send(mav.MAVLink_param_set_message(1, 1, b"CTRL_TYPE", 0, mav.MAV_PARAM_TYPE_INT32))
    name, reason = _refusal(msgs, "CTRL_TYPE")
    assert name == "CTRL_TYPE" and "armed" in reason


def _param_value(msgs, name: str):
    (pv,) = [m for m in msgs if m.get_type() == "PARAM_VALUE" and m.param_id == name]
    return pv


def test_integer_parameters_go_bytewise_and_param_set_honours_param_type():
    b = Bench()
    int32 = mav.MAV_PARAM_TYPE_INT32
    # PARAM_VALUE: an integer's int32 bytes in the float (PX4's encoding), as AUTOPILOT_VERSION says
    pv = _param_value(b.send(mav.MAVLink_param_request_read_message(1, 1, b"CTRL_TYPE", -1)), "CTRL_TYPE")
    assert pv.param_type == int32 and struct.pack("<f", pv.param_value) == struct.pack("<i", 2)
    _, msgs = b.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    (av,) = [m for m in msgs if m.get_type() == "AUTOPILOT_VERSION"]
    assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    # PARAM_SET INT32 bytewise (PX4, MAVSDK) and C-cast (MAVProxy, pymavlink): both read as the integer
    for name, value in (("SIM_SEED", 7), ("LINK_QUEUE", 40), ("LINK_SEED", 2**24), ("SYS_FAILURE_EN", 1)):
        raw = tm.param_to_wire(value, True)
        pv = _param_value(b.send(mav.MAVLink_param_set_message(1, 1, name.encode(), raw, int32)), name)
        assert b.vehicle.params[name] == value and tm.param_from_wire(pv.param_value, pv.param_type) == value
    b.send(mav.MAVLink_param_set_message(1, 1, b"SIM_SEED", 9.0, int32))
    assert b.vehicle.params["SIM_SEED"] == 9
    # REAL32 for an integer: a client that does not know the type (MAVProxy with a generic
    # autopilot sends every set so): a whole number is that number, C-cast; anything else refused
    b.send(mav.MAVLink_param_set_message(1, 1, b"SIM_SEED", 3.0, mav.MAV_PARAM_TYPE_REAL32))
    assert b.vehicle.params["SIM_SEED"] == 3
    msgs = b.send(mav.MAVLink_param_set_message(1, 1, b"SIM_SEED", 3.5, mav.MAV_PARAM_TYPE_REAL32))
    name, reason = _refusal(msgs, "SIM_SEED")
    assert name == "SIM_SEED" and "whole number" in reason and "integer" in reason
    assert b.vehicle.params["SIM_SEED"] == 3
    # a bytewise integer for a float parameter is refused with the reason, the value unchanged
    msgs = b.send(mav.MAVLink_param_set_message(1, 1, b"RD_K1", tm.param_to_wire(4, True), int32))
    assert _refusal(msgs, "RD_K1")[0] == "RD_K1" and b.vehicle.params["RD_K1"] != 4
    # what the issue saw: a bytewise value read as a float (RD_K1 = 5.6e-45) cannot happen now


def test_no_integer_of_the_table_is_a_whole_number_bytewise_except_0():
    """param_from_wire reads C-cast and bytewise integers alike: unambiguous over the table's ranges."""
    for s in param_specs():
        if not s.is_int:
            continue
        for n in {int(s.minimum), int(s.maximum), int(s.default), 1}:
            raw = tm.param_to_wire(n, True)
            assert tm.param_from_wire(raw, mav.MAV_PARAM_TYPE_INT32) == n, s.name
            assert tm.param_from_wire(float(n), mav.MAV_PARAM_TYPE_INT32) == n, s.name


def test_message_intervals_per_message_id_on_the_vehicle_clock():
    b = Bench()
    b.arm()
    att = mav.MAVLINK_MSG_ID_ATTITUDE

    def interval_us(mid: int) -> int:
        result, msgs = b.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, mid)
        assert result == mav.MAV_RESULT_ACCEPTED
        (mi,) = [m for m in msgs if m.get_type() == "MESSAGE_INTERVAL"]
        assert mi.message_id == mid
        return mi.interval_us

    assert interval_us(att) == 66_000 and interval_us(mav.MAVLINK_MSG_ID_SYS_STATUS) == 1_000_000
    assert interval_us(mav.MAVLINK_MSG_ID_GPS_RAW_INT) == 0  # not sent by this vehicle

    def fly(t0: int, t1: int) -> list:
        out = []
        for t in range(t0, t1 + 1, 5):
            out += b.send(tm.setpoint_message(t, (0.0, 0.0, 0.0), b.thrust))
        return out

    assert b.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, 10_000)[0] == mav.MAV_RESULT_ACCEPTED
    assert b.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, -1)[0] == \
        mav.MAV_RESULT_ACCEPTED
    assert b.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_SYSTEM_TIME, 100_000)[0] == \
        mav.MAV_RESULT_ACCEPTED
    msgs = fly(5, 990)
    att_ms = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"]
    assert att_ms == list(range(0, 990, 10))  # the 10 ms grid of vehicle time (ticks 0-989 ran)
    assert not [m for m in msgs if m.get_type() == "ACTUATOR_OUTPUT_STATUS"]
    assert [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE_TARGET"] == list(range(0, 990, 66))
    assert interval_us(att) == 10_000 and interval_us(mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS) == -1
    # SYSTEM_TIME every 100 ms besides the lockstep acknowledgements
    assert len([m for m in msgs if m.get_type() == "SYSTEM_TIME"]) == 198 + 10
    # 0: back to the default; bad values and HEARTBEAT refused
    assert b.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0)[0] == mav.MAV_RESULT_ACCEPTED
    assert interval_us(att) == 66_000
    assert b.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, 10)[0] == mav.MAV_RESULT_DENIED
    assert b.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HEARTBEAT, -1)[0] == mav.MAV_RESULT_DENIED
    assert b.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_GPS_RAW_INT, 1000)[0] == \
        mav.MAV_RESULT_DENIED
    # SYS_STATUS off: the once-a-second messages are the HEARTBEAT alone
    assert b.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_SYS_STATUS, -1)[0] == \
        mav.MAV_RESULT_ACCEPTED
    assert [m.get_type() for m in b.service.status_messages(0.0)] == ["HEARTBEAT"]


def test_request_message_answers_every_message_the_vehicle_sends():
    b = Bench()
    b.arm()
    b.fly_to(100, 5)
    wanted = {
        mav.MAVLINK_MSG_ID_HEARTBEAT: 1, mav.MAVLINK_MSG_ID_SYS_STATUS: 1, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 1,
        mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1, mav.MAVLINK_MSG_ID_ATTITUDE: 1, mav.MAVLINK_MSG_ID_ATTITUDE_TARGET: 1,
        mav.MAVLINK_MSG_ID_DEBUG_VECT: 6, mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 1,
    }
    for mid, n in wanted.items():
        result, msgs = b.command(mav.MAV_CMD_REQUEST_MESSAGE, mid)
        assert result == mav.MAV_RESULT_ACCEPTED, mid
        assert len([m for m in msgs if m.get_msgId() == mid]) == n, mid
    assert b.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_GPS_RAW_INT)[0] == mav.MAV_RESULT_DENIED


def test_command_int_carries_the_same_commands():
    b = Bench()
    b.fly_to(0, 0)
    msgs = b.send(mav.MAVLink_command_int_message(1, 1, 0, SET_MODE, 0, 0, CUSTOM, MODE_OFFBOARD, 0, 0, 0, 0, 0))
    assert [m.result for m in msgs if m.get_type() == "COMMAND_ACK"] == [mav.MAV_RESULT_ACCEPTED]
    assert main_mode_of(b.heartbeat_frame().custom_mode) == MODE_OFFBOARD
