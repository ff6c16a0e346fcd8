"""The vehicle's state in MAVLink fields, read from real frames: failsafes in HEARTBEAT
system_status / custom_mode, and parameter refusals in their fixed form.

The vehicle side is the one the UDP server runs (VehicleService + LinkHandler), over the
in-memory endpoint with outgoing frames packed, so every check parses the bytes.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mav

from protocol import telemetry as tm
from protocol.link import GCS_COMPID, GCS_SYSID
from protocol.mapping import nominal_thrust_norm
from protocol.vehicle_state import FAILSAFE_HEARTBEAT_LOST, FAILSAFE_SETPOINT_LOST, failsafe_causes, parse_param_refusal
from sitl.link.endpoint import MEMORY_PEER, MemoryEndpoint
from sitl.link.handler import LinkHandler
from sitl.link.service import VehicleService
from sitl.vehicle.tick import Vehicle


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

    def heartbeat_frame(self):
        """The HEARTBEAT the server sends once a second, as the GCS decodes it."""
        for m in self.service.status_messages(0.0):
            self.ep.send(m)
        (hb,) = [m for m in self.read() if m.get_type() == "HEARTBEAT"]
        return hb

    def fly_to(self, t_ms: int, start_ms: int, step_ms: int = 5) -> None:
        for t in range(start_ms, t_ms + 1, step_ms):
            self.send(tm.setpoint_message(t, (0.0, 0.0, 0.0), self.thrust))

    def arm(self) -> None:
        self.gcs_heartbeat()
        self.fly_to(0, 0)
        acks = self.send(tm.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)))
        assert [m.result for m in acks if m.get_type() == "COMMAND_ACK"] == [mav.MAV_RESULT_ACCEPTED]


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


def test_heartbeat_says_standby_active_and_no_failsafe_when_all_is_well():
    b = Bench()
    hb = b.heartbeat_frame()
    assert (hb.system_status, hb.custom_mode) == (mav.MAV_STATE_STANDBY, 0)
    b.arm()
    b.fly_to(200, 5)
    hb = b.heartbeat_frame()
    assert (hb.system_status, hb.custom_mode) == (mav.MAV_STATE_ACTIVE, 0)
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and failsafe_causes(hb.system_status, hb.custom_mode) == ()


def test_setpoint_loss_is_critical_with_its_bit_until_the_stream_resumes():
    b = Bench()
    b.arm()
    b.fly_to(100, 5)
    # a refused setpoint 0.6 s later still runs the vehicle to its stamp (the reference held), so the
    # failsafe fires on the way and nothing resumes the stream
    bad = mav.MAVLink_set_attitude_target_message(700, 1, 1, 7, [2.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, b.thrust)
    msgs = b.send(bad)
    assert any("failsafe: no setpoint" in t for t in texts(msgs))
    assert [m.time_boot_ms for m in msgs if m.get_type() == "SYSTEM_TIME"] == [700]
    hb = b.heartbeat_frame()
    assert hb.system_status == mav.MAV_STATE_CRITICAL and hb.custom_mode == FAILSAFE_SETPOINT_LOST
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert failsafe_causes(hb.system_status, hb.custom_mode) == ("setpoint_timeout",)
    msgs = b.send(tm.setpoint_message(705, (0.0, 0.0, 0.0), b.thrust))
    assert any("resumed" in t for t in texts(msgs))
    hb = b.heartbeat_frame()
    assert (hb.system_status, hb.custom_mode) == (mav.MAV_STATE_ACTIVE, 0)


def test_heartbeat_loss_disarms_and_its_bit_stays_until_the_next_arming():
    b = Bench()
    b.arm()
    b.fly_to(100, 5)
    b.wall_ns += 6_000_000_000  # 6 s of wall time without a GCS heartbeat (lockstep: wall clock)
    msgs = b.send(tm.setpoint_message(105, (0.0, 0.0, 0.0), b.thrust))
    assert any("no GCS heartbeat" in t for t in texts(msgs))
    hb = b.heartbeat_frame()
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mav.MAV_STATE_CRITICAL and hb.custom_mode == FAILSAFE_HEARTBEAT_LOST
    # the GCS comes back: still says why the vehicle disarmed
    b.gcs_heartbeat()
    hb = b.heartbeat_frame()
    assert failsafe_causes(hb.system_status, hb.custom_mode) == ("gcs_heartbeat_timeout",)
    b.fly_to(200, 110)
    acks = b.send(tm.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)))
    assert [m.result for m in acks if m.get_type() == "COMMAND_ACK"] == [mav.MAV_RESULT_ACCEPTED]
    hb = b.heartbeat_frame()
    assert (hb.system_status, hb.custom_mode) == (mav.MAV_STATE_ACTIVE, 0)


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
