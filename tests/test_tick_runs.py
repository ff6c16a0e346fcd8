"""Runs of compiled ticks through the link handler (LinkHandler.advance, Vehicle.tick_run; docs/batch.md
"The compiled tick"): a lockstep vehicle behind real frames flies the same ticks, says the same
things and sends the same bytes whether its ticks between setpoints fly as runs or one at a time,
through the setpoint failsafe's timeout, a gust, a failure injected and cleared, and a reset."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mav
from tick_records import fields

from protocol import telemetry as tm
from protocol.link import CMD_SIM_GUST, CMD_SIM_LOAD, CMD_SIM_RESET, GCS_COMPID, GCS_SYSID
from protocol.mapping import nominal_thrust_norm
from protocol.params import ParamStore
from protocol.vehicle_state import MODE_OFFBOARD
from sitl.link.endpoint import MEMORY_PEER, MemoryEndpoint
from sitl.link.handler import LinkHandler
from sitl.link.service import VehicleService
from sitl.vehicle import compiled as compiled_tick
from sitl.vehicle.tick import Vehicle

CUSTOM = float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


@pytest.fixture(scope="module", autouse=True)
def warm() -> None:
    compiled_tick.warm_up()


class Bench:
    """A lockstep vehicle on the compiled tick behind real frames. runs: the handler flies the ticks
    between setpoints as runs (records through on_run), else one tick() at a time (on_record only)."""

    def __init__(self, runs: bool) -> None:
        self.vehicle = Vehicle(ParamStore({"SYS_FAILURE_EN": 1}), compiled=True)
        self.records: list[tuple] = []
        self.run_lengths: list[int] = []
        self.handler = LinkHandler(self.vehicle, lockstep=True, hb_clock_ns=lambda: 0, monotonic_s=lambda: 0.0,
                                   unix_us=lambda: 0, on_record=lambda rec: self.records.append(fields(rec)))
        if runs:
            self.handler.on_run = self._on_run
        self.ep = MemoryEndpoint(encode_outgoing=True)
        self.service = VehicleService(self.ep, self.handler)
        self.gcs = mav.MAVLink(None, GCS_SYSID, GCS_COMPID)
        self.wire: list[bytes] = []  # every frame the vehicle sent, in order

    def _on_run(self, run) -> None:
        self.run_lengths.append(len(run))
        self.records.extend(fields(r) for r in compiled_tick.run_records(run))

    def send(self, msg) -> None:
        self.ep.deliver(msg.pack(self.gcs), MEMORY_PEER)
        self.gcs.seq = (self.gcs.seq + 1) % 256
        self.service.lockstep_pass()
        while self.ep.sent:
            self.wire.append(bytes(self.ep.sent.popleft()[0]))

    def setpoint(self, t_ms: int, roll_deg: float = 0.0) -> None:
        self.send(tm.setpoint_message(t_ms, (math.radians(roll_deg), 0.0, 0.0), nominal_thrust_norm()))

    def command(self, command: int, *params: float) -> None:
        self.send(tm.command_long(command, params))


def fly(runs: bool) -> Bench:
    b = Bench(runs)
    b.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    b.setpoint(0)
    b.command(mav.MAV_CMD_DO_SET_MODE, CUSTOM, MODE_OFFBOARD)
    b.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    for t in range(5, 400, 5):
        b.setpoint(t, roll_deg=10.0 if t >= 100 else 0.0)
        if t == 150:
            b.command(CMD_SIM_GUST, 0.6, 0.4, 2.0)
        if t == 200:
            b.command(CMD_SIM_LOAD, 0.1, 0.0, 0.1, 0.3)
        if t == 250:
            b.command(mav.MAV_CMD_INJECT_FAILURE, mav.FAILURE_UNIT_SENSOR_GYRO, mav.FAILURE_TYPE_STUCK, 1)
        if t == 300:
            b.command(mav.MAV_CMD_INJECT_FAILURE, mav.FAILURE_UNIT_SENSOR_GYRO, mav.FAILURE_TYPE_OK, 1)
    # a gap of 1 s between two setpoints: the setpoint timeout (FS_SP_TIMEOUT 0.5 s) runs out inside it
    b.setpoint(1395, roll_deg=10.0)  # the failsafe went STABILIZED at 895 ms; this setpoint resumes OFFBOARD
    for t in range(1400, 1700, 5):  # the stream resumes: OFFBOARD again
        b.setpoint(t, roll_deg=-5.0)
        if t == 1600:
            b.command(CMD_SIM_RESET)
    assert b.handler.main_mode == MODE_OFFBOARD
    return b


def test_runs_of_ticks_fly_send_and_say_what_one_tick_at_a_time_does() -> None:
    one, runs = fly(runs=False), fly(runs=True)
    assert len(one.records) == len(runs.records) == 1695  # one record a tick, 0 to 1,694 ms
    bad = [k for k, (a, b) in enumerate(zip(one.records, runs.records, strict=True)) if a != b]
    assert bad == [], (bad[:3], one.records[bad[0]] if bad else None, runs.records[bad[0]] if bad else None)
    assert one.wire == runs.wire  # telemetry, SYSTEM_TIMEs, STATUSTEXTs (the failsafe's among them), ACKs
    # the gap flies one run up to the setpoint timeout's floor (FS_SP_TIMEOUT's minimum, 50 ms), then tick by tick
    assert one.run_lengths == [] and sum(runs.run_lengths) > 1200 and 50 in runs.run_lengths
    failsafe = [k for k, r in enumerate(one.records) if r[4] == (0.0, 0.0, 0.0) and k > 400]
    assert failsafe and failsafe[0] == 895  # the reference went level 0.5 s after the setpoint at 395 ms
    assert any(r[11] for r in one.records)  # the failures' events are in the records
    said = b"".join(one.wire)
    assert b"failsafe: no setpoint for 0.5 s" in said and b"setpoint stream resumed" in said
    assert any(r[9] != (0.0, 0.0, 0.0) for r in runs.records)  # and the disturbances' torque
