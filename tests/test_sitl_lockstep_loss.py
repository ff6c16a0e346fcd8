"""Loss decided per timed frame in lockstep (docs/link.md, "Time"): two flights with the same
LINK_SEED under bursty loss, latency and jitter give the ground station the same telemetry (the
same frames, at the same vehicle times), however the frames that carry no vehicle time are
interleaved: the vehicle's wall-clock HEARTBEAT / SYS_STATUS, and the GCS's own heartbeats,
TIMESYNC, parameter reads and MAV_CMD_REQUEST_MESSAGE, sent at different rates in each flight.

A real SITL process in lockstep over UDP; a scripted ground station (tests/mavclient.py). The
telemetry compared is what arrived before the last setpoint's SYSTEM_TIME acknowledgement, which
the vehicle sends after every frame due by its stamp.
"""

from __future__ import annotations

from mavclient import MavClient, SitlProcess
from pymavlink.dialects.v20 import common as mav

LOSSY = ("--param", "LINK_LOSS_PCT=20", "--param", "LINK_BURST=4", "--param", "LINK_LAT_MS=5",
         "--param", "LINK_JIT_MS=2", "--param", "LINK_SEED=11")
#: setpoints of the flight, 5 ms apart (3 s of vehicle time: 45 telemetry bundles)
N_SETPOINTS = 600
WINDOW = 20


def _command(c: MavClient, command: int, *params: float) -> int:
    """A COMMAND_LONG asked again until answered (the emulated link loses commands and their ACKs)."""
    for _ in range(40):
        try:
            return c.command_ack(command, *params, timeout=0.5)
        except AssertionError:
            continue
    raise AssertionError(f"command {command}: no COMMAND_ACK in 40 tries")


def _fly(tmp_path, name: str, chatter_every: int) -> dict[str, list[int]]:
    """One lockstep flight; every `chatter_every` setpoints the GCS also sends frames without vehicle
    time (heartbeat, TIMESYNC, a parameter read, a REQUEST_MESSAGE). The telemetry received: message
    type -> its time_boot_ms in arrival order."""
    with SitlProcess("--listen", "127.0.0.1:0", "--lockstep", "--no-log", *LOSSY,
                     stderr_path=tmp_path / f"{name}.err") as s, MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        c.setpoint(0)
        c.wait_ack_ms(0)
        # the first setpoint reaches the handler LINK_LAT_MS + jitter later: OFFBOARD once it has
        for t in range(5, 60, 5):
            c.setpoint(t)
        c.wait_ack_ms(55)
        assert _command(c, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6) == \
            mav.MAV_RESULT_ACCEPTED
        assert _command(c, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        start = c.mark()
        last = 55
        for k in range(1, N_SETPOINTS + 1):
            last = 55 + 5 * k
            c.setpoint(last, (0.05 * (k // 100 % 2), 0.0, 0.0))
            if k % chatter_every == 0:
                c.heartbeat()
                c.send(mav.MAVLink_timesync_message(0, k))
                c.param_read("RD_K1")
                c.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS)
            if k % WINDOW == 0:
                c.wait_ack_ms(last)
        c.wait_ack_ms(last)
        msgs = c.collect(start)
    end = next(i for i, m in enumerate(msgs) if m.get_type() == "SYSTEM_TIME" and m.time_boot_ms == last)
    out: dict[str, list[int]] = {"ATTITUDE": [], "ATTITUDE_TARGET": []}
    for m in msgs[:end]:
        if m.get_type() in out:
            out[m.get_type()].append(int(m.time_boot_ms))
    return out


def test_the_same_seed_loses_the_same_telemetry_whatever_wall_clock_frames_come_between(tmp_path):
    a = _fly(tmp_path, "a", chatter_every=97)
    b = _fly(tmp_path, "b", chatter_every=7)
    sent = N_SETPOINTS * 5 // 66  # bundles the vehicle sent while the flight ran (about)
    assert 0.5 * sent < len(a["ATTITUDE"]) < 0.97 * sent  # the link lost some, in bursts
    assert a == b  # the same frames, at the same vehicle times, in the same order
