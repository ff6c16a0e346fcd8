"""The SITL as a child process over real UDP on 127.0.0.1: heartbeat, parameters, arming,
telemetry periods, failsafes, the clean exit and the port-in-use error."""

from __future__ import annotations

import json
import math
import signal
import socket
import struct
import subprocess
import sys
import time

import orjson
import pytest
from mavclient import REPO, MavClient, SitlProcess
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as mav

from protocol import telemetry as tm
from protocol.link import DEBUG_VECT_NAMES
from protocol.mapping import quat_to_euler
from protocol.params import PARAM_SPECS
from protocol.vehicle_state import MODE_OFFBOARD, main_mode_of

N_PARAMS = len(PARAM_SPECS)


def stream(c: MavClient, seconds: float, euler=(0.0, 0.0, 0.0), t0_ms: int = 0, heartbeat: bool = True) -> int:
    """Stream 200 Hz setpoints for `seconds` on absolute deadlines; returns the next stamp (ms)."""
    t_ms = t0_ms
    start = time.monotonic()
    k = 0
    last_hb = -1.0
    while True:
        now = time.monotonic() - start
        if now >= seconds:
            return t_ms
        if heartbeat and now - last_hb >= 0.5:
            c.heartbeat()
            last_hb = now
        c.setpoint(t_ms, euler)
        t_ms += 5
        k += 1
        delay = start + k * 0.005 - time.monotonic()
        if delay > 0:
            time.sleep(delay)  # sleep-ok: the 200 Hz setpoint stream's pace (a real-time stream is tested)


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    d = tmp_path_factory.mktemp("rt")
    with SitlProcess("--listen", "127.0.0.1:0", "--no-log", stderr_path=d / "stderr.txt") as s:
        yield s


@pytest.fixture
def client(sitl):
    with MavClient(sitl.addr) as c:
        c.heartbeat()
        yield c


def test_heartbeat_seen_from_the_vehicle(client):
    hb = client.wait_for("HEARTBEAT", timeout=15.0)
    h = hb.get_header()
    assert (h.srcSystem, h.srcComponent) == (1, 1)
    assert hb.type == mav.MAV_TYPE_QUADROTOR and hb.autopilot == mav.MAV_AUTOPILOT_GENERIC


def test_parameters_listed_read_set_and_refused(client):
    since = client.mark()
    client.param_list()
    client.wait_for("PARAM_VALUE", lambda m: m.param_index == N_PARAMS - 1, timeout=5.0, since=since)
    values = client.collect(since, mtype="PARAM_VALUE")
    assert len(values) == N_PARAMS
    assert [m.param_index for m in values] == list(range(N_PARAMS))
    assert [m.param_id for m in values] == [s.name for s in PARAM_SPECS]
    assert all(m.param_count == N_PARAMS for m in values)
    by_name = {m.param_id: m for m in values}
    ctrl = by_name["CTRL_TYPE"]  # an integer, bytewise (PX4's encoding): its int32 bytes in the float
    assert ctrl.param_type == mav.MAV_PARAM_TYPE_INT32 and tm.param_from_wire(ctrl.param_value, ctrl.param_type) == 2.0
    assert struct.pack("<f", ctrl.param_value) == struct.pack("<i", 2)
    assert by_name["RD_K1"].param_type == mav.MAV_PARAM_TYPE_REAL32

    since = client.mark()
    client.param_read("RD_K1")
    assert client.wait_for("PARAM_VALUE", lambda m: m.param_id == "RD_K1", since=since).param_value == 3.0
    client.param_read(index=5)
    assert client.wait_for("PARAM_VALUE", lambda m: m.param_index == 5, since=since).param_id == PARAM_SPECS[5].name

    since = client.mark()
    client.param_set("RD_K2", 3.0)
    assert client.wait_for("PARAM_VALUE", lambda m: m.param_id == "RD_K2", since=since).param_value == 3.0

    for bad in (1e6, float("nan"), -1.0):
        since = client.mark()
        client.param_set("RD_K2", bad)
        echo = client.wait_for("PARAM_VALUE", lambda m: m.param_id == "RD_K2", since=since)
        assert echo.param_value == 3.0  # unchanged, echoed anyway
        assert "RD_K2" in client.wait_statustext("PARAM_SET refused", since=since)

    since = client.mark()
    client.param_set("NO_SUCH_PARAM", 1.0)
    assert "NO_SUCH_PARAM" in client.wait_for("STATUSTEXT", lambda m: "unknown" in m.text, since=since).text
    client.param_read("NOPE")
    assert "NOPE" in client.wait_for("STATUSTEXT", lambda m: "NOPE" in m.text, since=since).text
    client.param_set("RD_K2", 2.5)
    client.barrier()


def test_offboard_refused_without_setpoints_then_accepted(client):
    since = client.mark()
    assert client.offboard() == mav.MAV_RESULT_DENIED
    assert "no setpoint" in client.wait_statustext("OFFBOARD refused", since=since)
    t = stream(client, 0.15)
    assert client.offboard() == mav.MAV_RESULT_ACCEPTED
    assert client.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    since = client.mark()
    stream(client, 1.2, t0_ms=t)  # a 1 Hz HEARTBEAT comes while the setpoints do
    hbs = [m for m in client.collect(since, mtype="HEARTBEAT") if m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED]
    assert hbs and all(main_mode_of(m.custom_mode) == MODE_OFFBOARD for m in hbs)
    # the controller cannot change in flight: refused with the reason, the value echoed (bytewise)
    since = client.mark()
    client.param_set("CTRL_TYPE", 0, mav.MAV_PARAM_TYPE_INT32)
    pv = client.wait_for("PARAM_VALUE", lambda m: m.param_id == "CTRL_TYPE", since=since)
    assert tm.param_from_wire(pv.param_value, pv.param_type) == 2.0
    assert "armed" in client.wait_statustext("CTRL_TYPE", since=since)
    assert client.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED


def test_realtime_telemetry_bundle_at_its_period(client):
    since = client.mark()
    t = stream(client, 0.1)
    assert client.offboard() == mav.MAV_RESULT_ACCEPTED
    assert client.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    stream(client, 2.2, euler=(math.radians(5), 0.0, 0.0), t0_ms=t)
    # what came while the setpoints streamed: after it a busy machine can let the setpoint timeout's
    # level failsafe, or the disarm, set the target back to level before the last frame
    streaming = client.collect(since)
    assert client.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED
    msgs = client.collect(since)
    att = [m for m in msgs if m.get_type() == "ATTITUDE"]
    assert len(att) >= 25
    steps = {b.time_boot_ms - a.time_boot_ms for a, b in zip(att, att[1:])}
    assert steps == {66}  # vehicle time: exact
    # the vehicle clock ran on its own between setpoints (real time: how closely is benchmarks/bench_loop.py's)
    assert (att[-1].time_boot_ms - att[0].time_boot_ms) / 1000 >= 1.0
    stamps = {m.time_boot_ms for m in att}
    targets = [m for m in msgs if m.get_type() == "ATTITUDE_TARGET" and m.time_boot_ms in stamps]
    assert len(targets) == len(att)
    dv = [m for m in msgs if m.get_type() == "DEBUG_VECT"]
    assert {m.name for m in dv} == set(DEBUG_VECT_NAMES) | {"SPRX"}  # SPRX: the vehicle's setpoint counters
    assert len(dv) == pytest.approx(6 * len(att), abs=6)
    aos = [m for m in msgs if m.get_type() == "ACTUATOR_OUTPUT_STATUS"]
    assert len(aos) == pytest.approx(len(att), abs=1)
    assert all(150.0 <= w <= 1900.0 for w in aos[-1].actuator[:4])
    # the vehicle followed the 5 degree roll reference
    last_target = [m for m in streaming if m.get_type() == "ATTITUDE_TARGET"][-1]
    last_att = [m for m in streaming if m.get_type() == "ATTITUDE"][-1]
    assert math.degrees(quat_to_euler(*last_target.q)[0]) == pytest.approx(5.0, abs=0.3)
    assert math.degrees(last_att.roll) == pytest.approx(5.0, abs=1.5)
    hbs = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    sys_status = [m for m in msgs if m.get_type() == "SYS_STATUS"]
    assert len(hbs) >= 2 and len(sys_status) >= 2  # once a second over the 2.3 s of the stream
    assert any(hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED for hb in hbs)
    assert 0 < sys_status[-1].load < 1000


def test_setpoint_loss_levels_the_reference_on_time(client):
    t = stream(client, 0.1, euler=(math.radians(5), 0.0, 0.0))
    assert client.offboard() == mav.MAV_RESULT_ACCEPTED
    assert client.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    streaming = client.mark()
    stream(client, 0.8, euler=(math.radians(5), 0.0, 0.0), t0_ms=t)
    since = client.mark()
    client.heartbeat()
    # not while the setpoints came; once they stopped, after the 0.5 s timeout (the exact tick is
    # tests/test_sitl_vehicle_state.py's; 3 s only guards against a hang)
    assert not [m for m in client.collect(streaming, since, "STATUSTEXT") if "no setpoint" in m.text]
    msg = client.wait_for("STATUSTEXT", lambda m: "no setpoint" in m.text, timeout=10.0, since=since)
    assert "no setpoint for 0.5 s" in msg.text
    # ATTITUDE_TARGET carries eta_r1: it reaches level after the TD's own transit
    client.heartbeat()
    after = client.mark()
    fired_ms = client.wait_for("ATTITUDE_TARGET", timeout=10.0, since=after).time_boot_ms
    late = client.wait_for("ATTITUDE_TARGET", lambda m: m.time_boot_ms >= fired_ms + 1000, timeout=10.0,
                           since=after)
    assert abs(math.degrees(quat_to_euler(*late.q)[0])) < 0.5
    assert client.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED


def test_heartbeat_loss_disarms(client):
    since = client.mark()
    client.param_set("FS_HB_TIMEOUT", 0.5)
    client.wait_for("PARAM_VALUE", lambda m: m.param_id == "FS_HB_TIMEOUT", since=since)
    t = stream(client, 0.1)
    assert client.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    client.heartbeat()
    since = client.mark()
    stream(client, 1.2, t0_ms=t, heartbeat=False)  # setpoints keep coming, heartbeats do not
    msg = client.wait_for("STATUSTEXT", lambda m: "heartbeat" in m.text, timeout=10.0, since=since)
    assert "no GCS heartbeat for 0.5 s, disarmed" in msg.text
    client.heartbeat()
    hb = client.wait_for("HEARTBEAT", lambda m: m._rx_time > msg._rx_time, timeout=10.0, since=since)
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    client.param_set("FS_HB_TIMEOUT", 5.0)
    client.barrier()


def test_lockstep_bundle_counts_are_exact_and_heartbeat_timeout_is_wall_time(tmp_path):
    with SitlProcess("--listen", "127.0.0.1:0", "--lockstep", "--no-log", stderr_path=tmp_path / "err.txt") as s, \
            MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)  # on wall time, before any setpoint
        c.setpoint(0)
        c.wait_ack_ms(0)
        assert c.offboard() == mav.MAV_RESULT_ACCEPTED
        assert c.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        # a heartbeat timeout of 30 s: on vehicle time it would fire in the 66 s flown below; on wall
        # time it does not, even on a busy machine (the flight takes a few seconds of wall time)
        since = c.mark()
        c.param_set("FS_HB_TIMEOUT", 30.0)
        assert c.wait_for("PARAM_VALUE", lambda m: m.param_id == "FS_HB_TIMEOUT", since=since).param_value == 30.0
        since = c.mark()
        for k in range(1, 1321):  # vehicle time 0 .. 6.6 s
            c.setpoint(5 * k)
            if k % 20 == 0:
                c.wait_ack_ms(5 * (k - 10))
        c.wait_ack_ms(6600)
        msgs = c.collect(since)
        def count(t):
            return sum(1 for m in msgs if m.get_type() == t)
        assert count("ATTITUDE") == 100 and count("ATTITUDE_TARGET") == 100
        assert count("ACTUATOR_OUTPUT_STATUS") == 100 and count("DEBUG_VECT") == 600  # 5 + SPRX a bundle
        assert count("SYSTEM_TIME") == 1320
        att = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"]
        assert att == [66 * i for i in range(100)]
        # 60 s more of vehicle time, well within the 30 s wall-time heartbeat timeout: still armed
        for k in range(1321, 13201):
            c.setpoint(5 * k)
            if k % 20 == 0:
                c.wait_ack_ms(5 * (k - 10))
        c.wait_ack_ms(66000)
        c.heartbeat()
        since = c.mark()
        hb = c.wait_for("HEARTBEAT", timeout=10.0, since=since)
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        # a refused setpoint still advances the clock and is acknowledged
        since = c.mark()
        c.setpoint(66005, q=[0.0, 0.0, 0.0, 0.0])
        assert c.wait_for("SYSTEM_TIME", since=since).time_boot_ms == 66005
        since = c.mark()
        c.setpoint(100)  # from the past: acknowledged at the current time, the clock stays
        assert c.wait_for("SYSTEM_TIME", since=since).time_boot_ms == 66005


def test_port_in_use_exits_2_with_a_clear_message():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        proc = subprocess.run([sys.executable, "-m", "sitl", "--listen", f"127.0.0.1:{port}", "--no-log"],
                              cwd=REPO, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert f"127.0.0.1:{port}" in proc.stderr and "in use" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_sigterm_closes_the_log_and_reports_loop_statistics(tmp_path):
    stats = tmp_path / "stats.json"
    s = SitlProcess("--listen", "127.0.0.1:0", "--log-dir", str(tmp_path / "logs"), "--stats-json", str(stats),
                    stderr_path=tmp_path / "err.txt")
    with MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        stream(c, 1.3)
    s.proc.send_signal(signal.SIGTERM)
    try:
        rc = s.proc.wait(60.0)  # SIGTERM alone (stop() would add a SIGINT); generous on a loaded machine
    except subprocess.TimeoutExpired:
        s.kill()
        raise AssertionError(f"the SITL did not exit 60 s after SIGTERM:\n{s.stderr()}") from None
    assert rc == 0, s.stderr()
    s.stop()
    err = s.stderr()
    assert "loop:" in err and "period error" in err and "Traceback" not in err
    summary = json.loads(stats.read_text())
    assert summary["loop"]["ticks"] >= 1000
    assert summary["link"]["setpoints"] >= 200
    logs = list((tmp_path / "logs").glob("sitl-*.mcap"))
    assert len(logs) == 1
    with open(logs[0], "rb") as f:
        reader = make_reader(f)
        counts = reader.get_summary().statistics.channel_message_counts
        channels = {ch.topic: cid for cid, ch in reader.get_summary().channels.items()}
        loops = [orjson.loads(m.data) for _, _, m in reader.iter_messages(topics=["/fc/loop"])]
    assert counts[channels["/fc/control"]] == summary["loop"]["ticks"]
    assert counts[channels["/fc/truth"]] == summary["loop"]["ticks"]
    assert loops and {"ticks", "late_ticks", "period_err_p99_us", "tick_cost_p99_us", "load"} <= set(loops[0])
