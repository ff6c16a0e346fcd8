"""Bad input never stops the vehicle: garbage, truncated and bad-CRC frames, and valid frames with
impossible contents, interleaved with valid setpoints that are still obeyed; every bad frame counted."""

from __future__ import annotations

import json
import math
import random
import time

import pytest
from mavclient import MavClient, SitlProcess
from pymavlink.dialects.v20 import common as mav

from protocol.mapping import euler_to_quat, quat_to_euler

NAN, INF = float("nan"), float("inf")


def bad_content_frames(c: MavClient, rng: random.Random) -> list[bytes]:
    """Valid frames, each with one impossible content: every one is a rejected frame."""
    def sp(q, thrust=0.29):
        return c.encode(c.setpoint_msg(0, q=q, thrust=thrust))
    unit = list(euler_to_quat(0.05, 0.0, 0.0))
    frames = [
        sp([NAN, 0, 0, 0]), sp([INF, 0, 0, 0]), sp([0, -INF, 0, 0]), sp([0, 0, 0, 0]), sp([2.0, 0, 0, 0]),
        sp([0.5, 0.5, 0.0, 0.0]), sp(unit, thrust=1.5), sp(unit, thrust=-0.2), sp(unit, thrust=NAN),
        sp(unit, thrust=INF),
        c.encode(mav.MAVLink_command_long_message(1, 1, 12345, 0, 0, 0, 0, 0, 0, 0, 0)),
        c.encode(mav.MAVLink_command_long_message(1, 1, 31010, 0, NAN, 0, 0, 0, 0, 0, 0)),
        c.encode(mav.MAVLink_command_long_message(1, 1, 31011, 0, INF, 0, 0, 0, 0, 0, 0)),
        c.encode(mav.MAVLink_command_long_message(1, 1, 400, 0, NAN, 0, 0, 0, 0, 0, 0)),
        c.encode(mav.MAVLink_command_long_message(1, 1, 400, 0, 7, 0, 0, 0, 0, 0, 0)),
        c.encode(mav.MAVLink_command_long_message(1, 1, 31010, 0, 1e30, 0, 0.1, 10, 0, 0, 0)),
        c.encode(mav.MAVLink_command_long_message(1, 1, 31010, 0, -1, 0, 0.1, 10, 0, 0, 0)),
        c.encode(mav.MAVLink_command_long_message(1, 1, 31011, 0, 1e6, 0.4, 2, 0, 0, 0, 0)),
        c.encode(mav.MAVLink_param_set_message(1, 1, b"NOT_A_PARAM", 1.0, 9)),
        c.encode(mav.MAVLink_param_set_message(1, 1, b"RD_K1", NAN, 9)),
        c.encode(mav.MAVLink_param_set_message(1, 1, b"RD_K1", INF, 9)),
        c.encode(mav.MAVLink_param_set_message(1, 1, b"RD_K1", -5.0, 9)),
        c.encode(mav.MAVLink_param_set_message(1, 1, b"CTRL_TYPE", 7.0, 6)),
        c.encode(mav.MAVLink_param_request_read_message(1, 1, b"NOPE", -1)),
    ]
    return frames


def broken_frames(c: MavClient, rng: random.Random, n: int) -> list[bytes]:
    """Truncated and bad-CRC copies of valid frames: one rejected frame each."""
    out = []
    for _ in range(n):
        frame = bytearray(c.encode(c.setpoint_msg(0, euler_rad=(0.01, 0.0, 0.0))))
        if rng.random() < 0.5:
            out.append(bytes(frame[: rng.randrange(1, len(frame) - 1)]))
        else:
            i = rng.randrange(10, len(frame) - 2)  # a payload byte: the CRC no longer matches
            frame[i] ^= 1 << rng.randrange(8)
            out.append(bytes(frame))
    return out


def garbage(rng: random.Random, n: int) -> list[bytes]:
    return [bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 300))) for _ in range(n)]


@pytest.fixture
def sitl(tmp_path):
    stats = tmp_path / "stats.json"
    # FS_SP_TIMEOUT 5 s, not 0.5 s: on a loaded machine the scheduler once held this 200 Hz stream (a
    # thread of the test's worker, beside thousands of bad datagrams) back for over 0.5 s of wall time,
    # and the setpoint failsafe fired; that every valid setpoint reached the handler is counted instead
    # (the failsafe itself: tests/test_sitl_link.py, tests/test_sitl_vehicle_state.py)
    s = SitlProcess("--listen", "127.0.0.1:0", "--no-log", "--realtime", "--stats-json", str(stats),
                    "--param", "FS_SP_TIMEOUT=5", stderr_path=tmp_path / "err.txt")
    s.stats_path = stats
    yield s
    s.stop()


def test_bad_input_is_counted_and_valid_setpoints_are_still_obeyed(sitl):
    rng = random.Random(1234)
    roll_rad = math.radians(4.0)
    with MavClient(sitl.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        t_ms = 0
        for _ in range(20):
            c.setpoint(t_ms, (roll_rad, 0.0, 0.0))
            t_ms += 5
            time.sleep(0.005)  # sleep-ok: the 200 Hz setpoint stream's pace
        assert c.offboard() == mav.MAV_RESULT_ACCEPTED  # the setpoints are flown in OFFBOARD
        assert c.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        base = c.sys_status().errors_comm

        # 1. exact counts: impossible contents, truncated and bad-CRC frames
        exact = bad_content_frames(c, rng) * 5 + broken_frames(c, rng, 300)
        rng.shuffle(exact)
        # 2. random datagrams: at least one rejected frame each (a garbage run, a bad frame, a cut tail)
        noise = garbage(rng, 2000)
        bad = [(b, True) for b in exact] + [(b, False) for b in noise]
        rng.shuffle(bad)
        start = time.monotonic()
        k = 0
        sent_exact = sent_noise = 0
        att_since = c.mark()
        # a 200 Hz setpoint stream with ~6 bad datagrams between consecutive setpoints, for ~2 s
        valid_sent = 20
        for i in range(0, len(bad), 6):
            c.setpoint(t_ms, (roll_rad, 0.0, 0.0))
            valid_sent += 1
            t_ms += 5
            for data, is_exact in bad[i:i + 6]:
                c.send_raw(data)
                sent_exact += is_exact
                sent_noise += not is_exact
            if k % 100 == 0:
                c.heartbeat()
            k += 1
            delay = start + k * 0.005 - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # sleep-ok: the 200 Hz setpoint stream's pace
        c.barrier()
        stream_end = c.mark()
        errors = c.sys_status().errors_comm - base
        assert errors >= sent_exact + sent_noise
        assert errors <= sent_exact + 4 * sent_noise

        # exact phase alone: every bad frame counted once
        base2 = c.sys_status().errors_comm
        for data in exact:
            c.send_raw(data)
        c.barrier()
        assert c.sys_status().errors_comm - base2 == len(exact)

        # the vehicle flew on through the stream and obeyed the valid setpoints (4 degrees of roll):
        # telemetry kept coming, vehicle time moved on, the setpoint failsafe never fired
        # (how well the loop keeps real time is measured by benchmarks/bench_loop.py, not here)
        att = c.collect(att_since, mtype="ATTITUDE")
        assert len(att) >= 10 and att[-1].time_boot_ms > att[0].time_boot_ms
        target = c.collect(att_since, mtype="ATTITUDE_TARGET")[-1]
        assert math.degrees(quat_to_euler(*target.q)[0]) == pytest.approx(4.0, abs=0.1)
        assert math.degrees(att[-1].roll) == pytest.approx(4.0, abs=1.0)
        texts = [m.text for m in c.collect(att_since, stream_end, mtype="STATUSTEXT")]
        assert not [t for t in texts if "failsafe" in t], texts
        hb = c.wait_for("HEARTBEAT", since=c.mark(), timeout=10.0)
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert sitl.stop() == 0
    summary = json.loads(sitl.stats_path.read_text())
    assert summary["loop"]["ticks"] > 0
    assert summary["endpoint"]["bad_frames"] + summary["endpoint"]["truncated"] >= 300 + len(noise)
    assert summary["link"]["setpoints"] >= valid_sent  # every valid setpoint reached the handler, accepted
