"""MAVSDK against the SITL, unchanged, through its public API: the `mavsdk` package (v4, the
native binding: libcmavsdk in-process, no mavsdk_server) connects over real UDP and finds the
autopilot from its HEARTBEAT (MAV_AUTOPILOT_GENERIC: MAVSDK reads PX4's custom modes and encodes
parameters bytewise for any autopilot but ArduPilot; docs/link.md, "Flight modes").

- The failure plugin (docs/failures.md): `Failure.inject` gets the vehicle's COMMAND_ACK:
  SUCCESS, DENIED while SYS_FAILURE_EN is 0, UNSUPPORTED for a unit the vehicle does not have.
  The injection shows in ACTUATOR_OUTPUT_STATUS (read by a second peer) and the onboard log.
- MAVSDK-Python's examples/offboard_attitude.py flow: arm (STABILIZED), offboard attitude
  setpoints, offboard.start() (DO_SET_MODE OFFBOARD), roll +-15 deg at 60 % thrust, stop (Hold:
  STABILIZED here), disarm; `telemetry.flight_mode()` reads the modes.
- The param plugin: set_param_int / get_param_int on integer parameters, floats, and failure
  injection enabled through it."""

from __future__ import annotations

import math
import time

import orjson
import pytest
from mavclient import MavClient, SitlProcess
from mcap.reader import make_reader
from waits import wait_for

from sitl.onboard.log import TOPIC_EVENTS

mavsdk = pytest.importorskip("mavsdk", reason="the mavsdk package is not installed")
try:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.failure.failure import Failure, FailureError, FailureResult, FailureType, FailureUnit
    from mavsdk.plugins.offboard.offboard import Attitude, Offboard
    from mavsdk.plugins.param.param import Param
    from mavsdk.plugins.telemetry.telemetry import FlightMode, Telemetry
except (ImportError, OSError) as exc:  # libcmavsdk.so does not load on this machine
    pytest.skip(f"MAVSDK's native library cannot run here: {exc}", allow_module_level=True)


def connect(addr: tuple[str, int]):
    """A MAVSDK ground station on udpout to the SITL, and the autopilot it found."""
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    assert int(m.add_any_connection(f"udpout://{addr[0]}:{addr[1]}")) == 0  # ConnectionResult.SUCCESS
    system = m.first_autopilot(10.0)
    assert system is not None, "MAVSDK found no autopilot"
    return m, system


def test_mavsdk_failure_plugin_injects_a_motor_failure(tmp_path):
    logs = tmp_path / "logs"
    with SitlProcess("--listen", "127.0.0.1:0", "--log-dir", str(logs), "--param", "SYS_FAILURE_EN=1",
                     stderr_path=tmp_path / "sitl.err") as s, MavClient(s.addr) as c:
        c.heartbeat()  # a second peer, served too: it reads the telemetry
        c.wait_for("HEARTBEAT", timeout=15.0)
        m, system = connect(s.addr)
        try:
            failure = Failure(system)
            since = c.mark()
            assert failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.WRONG, 1) == FailureResult.SUCCESS
            assert c.wait_statustext("failure injected", since=since) == \
                "failure injected: motor 1 WRONG (half thrust)"
            with pytest.raises(FailureError) as ei:
                failure.inject(FailureUnit.SENSOR_BARO, FailureType.OFF, 0)
            assert ei.value.result == FailureResult.UNSUPPORTED
            # ACTUATOR_OUTPUT_STATUS: motor 1 reports its effective speed, sqrt(0.5) x the others' (idle)
            c.heartbeat()
            aos = c.wait_for("ACTUATOR_OUTPUT_STATUS", lambda msg: msg.actuator[0] < msg.actuator[1],
                             timeout=5.0, since=since)
            assert aos.actuator[0] / aos.actuator[1] == pytest.approx(math.sqrt(0.5), rel=1e-3)
            assert failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OK, 0) == FailureResult.SUCCESS
            c.wait_statustext("failure cleared: motors 1-4", since=since)
        finally:
            m.destroy()
    assert s.proc.returncode == 0, s.stderr()
    (log,) = logs.glob("sitl-*.mcap")
    with open(log, "rb") as f:
        events = [orjson.loads(msg.data) for _, ch, msg in make_reader(f).iter_messages(topics=[TOPIC_EVENTS])]
    assert [(e["text"], e["motor_thrust_scale"]) for e in events] == [
        ("failure injected: motor 1 WRONG (half thrust)", [0.5, 1.0, 1.0, 1.0]),
        ("failure cleared: motors 1-4", [1.0, 1.0, 1.0, 1.0])]


def test_mavsdk_is_denied_while_sys_failure_en_is_0(tmp_path):
    with SitlProcess("--listen", "127.0.0.1:0", "--no-log", stderr_path=tmp_path / "sitl.err") as s:
        m, system = connect(s.addr)
        try:
            with pytest.raises(FailureError) as ei:
                Failure(system).inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
            assert ei.value.result == FailureResult.DENIED  # the vehicle's answer (not TIMEOUT)
        finally:
            m.destroy()
    assert s.proc.returncode == 0, s.stderr()


def wait_until(what: str, condition, timeout_s: float = 20.0):
    """Poll condition() until it is truthy (MAVSDK's getters read its latest state); its value."""
    return wait_for(what, condition, timeout_s, poll_s=0.05)


def test_mavsdk_offboard_attitude_example_flies(tmp_path):
    """examples/offboard_attitude.py of MAVSDK-Python, step by step, with the roll checked at the end
    of each 2 s hold (within 3 deg of the setpoint) and the flight modes MAVSDK reads."""
    with SitlProcess("--listen", "127.0.0.1:0", "--no-log", stderr_path=tmp_path / "sitl.err") as s:
        m, system = connect(s.addr)
        try:
            action, offboard, telemetry = Action(system), Offboard(system), Telemetry(system)
            wait_until("flight mode STABILIZED", lambda: telemetry.flight_mode() == FlightMode.STABILIZED)
            action.arm()  # no setpoint stream yet: the vehicle arms holding level (STABILIZED)
            wait_until("armed", telemetry.armed)
            offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.6))
            offboard.start()
            wait_until("flight mode OFFBOARD", lambda: telemetry.flight_mode() == FlightMode.OFFBOARD)
            rolls = []
            for roll_deg in (15.0, -15.0):
                offboard.set_attitude(Attitude(roll_deg, 0.0, 0.0, 0.6))
                time.sleep(2.0)  # sleep-ok: the example's hold (what the MAVSDK example does)
                rolls.append(telemetry.attitude_euler().roll_deg)
            offboard.set_attitude(Attitude(0.0, 0.0, 0.0, 0.6))
            offboard.stop()  # MAVSDK asks for Hold: STABILIZED on this attitude rig
            wait_until("flight mode STABILIZED", lambda: telemetry.flight_mode() == FlightMode.STABILIZED)
            action.disarm()
            wait_until("disarmed", lambda: not telemetry.armed())
        finally:
            m.destroy()
    assert rolls[0] == pytest.approx(15.0, abs=3.0) and rolls[1] == pytest.approx(-15.0, abs=3.0), rolls
    assert s.proc.returncode == 0, s.stderr()


def test_mavsdk_param_plugin_sets_integers_and_enables_failure_injection(tmp_path):
    with SitlProcess("--listen", "127.0.0.1:0", "--no-log", stderr_path=tmp_path / "sitl.err") as s:
        m, system = connect(s.addr)
        try:
            param = Param(system)
            assert param.get_param_int("CTRL_TYPE") == 2
            assert param.get_param_int("SYS_FAILURE_EN") == 0
            param.set_param_int("SIM_SEED", 7)
            assert param.get_param_int("SIM_SEED") == 7
            param.set_param_float("RD_K2", 3.5)
            assert param.get_param_float("RD_K2") == pytest.approx(3.5)
            param.set_param_int("SYS_FAILURE_EN", 1)
            assert param.get_param_int("SYS_FAILURE_EN") == 1
            failure = Failure(system)
            assert failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.WRONG, 1) == FailureResult.SUCCESS
            assert failure.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OK, 0) == FailureResult.SUCCESS
        finally:
            m.destroy()
    assert s.proc.returncode == 0, s.stderr()
