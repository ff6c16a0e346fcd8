"""MAVLink 2 signing: the right key flies; unsigned, wrongly signed and replayed control frames are refused
and counted."""

from __future__ import annotations

import hashlib

import pytest
from mavclient import MavClient, SitlProcess
from pymavlink.dialects.v20 import common as mav

from sitl.link.endpoint import SignatureChecker

PASSPHRASE = "correct horse battery staple"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()


@pytest.fixture(scope="module")
def signed_sitl(tmp_path_factory):
    d = tmp_path_factory.mktemp("signing")
    keyfile = d / "key.txt"
    keyfile.write_text(PASSPHRASE + "\n")
    with SitlProcess("--listen", "127.0.0.1:0", "--no-log", "--signing-key", str(keyfile),
                     stderr_path=d / "err.txt") as s:
        yield s


def stream_signed(c: MavClient, n: int, t0_ms: int = 0) -> int:
    for k in range(n):
        c.setpoint(t0_ms + 5 * k)
    return t0_ms + 5 * n


def test_the_right_key_is_accepted_and_every_frame_is_signed(signed_sitl):
    with MavClient(signed_sitl.addr, key=KEY) as c:
        c.heartbeat()
        hb = c.wait_for("HEARTBEAT", timeout=15.0)
        assert hb.get_header().incompat_flags & mav.MAVLINK_IFLAG_SIGNED
        frame = hb.get_msgbuf()
        assert SignatureChecker(KEY).check(frame, 1, 1, 0)[0] == SignatureChecker.OK
        stream_signed(c, 20)
        assert c.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        since = c.mark()
        c.param_set("RD_K3", 2.5)
        assert c.wait_for("PARAM_VALUE", lambda m: m.param_id == "RD_K3", since=since).param_value == 2.5
        assert c.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED
        c.param_set("RD_K3", 2.0)
        c.barrier()


def test_unsigned_wrong_key_and_replayed_control_frames_are_refused_and_counted(signed_sitl):
    with MavClient(signed_sitl.addr, key=KEY) as good, \
            MavClient(signed_sitl.addr) as unsigned, \
            MavClient(signed_sitl.addr, key=hashlib.sha256(b"wrong").digest()) as wrong:
        good.heartbeat()
        good.wait_for("HEARTBEAT", timeout=15.0)
        base = good.sys_status().errors_comm

        # unsigned: a setpoint, a command and a parameter set, each refused without an answer
        since = good.mark()
        unsigned.heartbeat()  # not a control frame: accepted (it makes a peer that can watch)
        unsigned.setpoint(0)
        unsigned.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        unsigned.param_set("RD_K3", 9.0)
        unsigned.barrier()  # TIMESYNC, unsigned, is answered
        assert good.sys_status().errors_comm == base + 3
        assert "unsigned" in good.wait_statustext("signing", since=since)
        assert not [m for m in unsigned.collect(0, mtype="COMMAND_ACK") if m.command == 400]

        # wrongly signed: refused, even the heartbeat
        wrong.heartbeat()
        wrong.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        wrong.param_set("RD_K3", 9.0)
        good.barrier()
        assert good.sys_status().errors_comm == base + 6
        assert not wrong.collect(0, mtype="COMMAND_ACK")

        # a replay of a good frame (same timestamp) is refused
        stream_signed(good, 10)
        frame = good.send(mav.MAVLink_command_long_message(1, 1, 31012, 0, 0, 0, 0, 0, 0, 0, 0))
        good.wait_for("COMMAND_ACK", lambda m: m.command == 31012)
        since = good.mark()
        good.send_raw(frame)
        good.barrier()
        assert not [m for m in good.collect(since, mtype="COMMAND_ACK") if m.command == 31012]
        assert good.sys_status().errors_comm == base + 7
        assert good.wait_statustext("replay", since=since)

        # the parameter the refused frames tried to set is unchanged
        since = good.mark()
        good.param_read("RD_K3")
        assert good.wait_for("PARAM_VALUE", lambda m: m.param_id == "RD_K3", since=since).param_value == 2.0


def test_a_flood_of_unsigned_frames_does_not_hide_a_replay(signed_sitl):
    """The STATUSTEXT rate limit is per kind of refusal: ten unsigned setpoints, each its own
    receive (a barrier after each), use up the unsigned kind's burst of five; the replay that
    follows is still reported."""
    with MavClient(signed_sitl.addr, key=KEY) as good, MavClient(signed_sitl.addr) as unsigned:
        good.heartbeat()
        good.wait_for("HEARTBEAT", timeout=15.0)
        since = good.mark()
        for k in range(10):
            unsigned.setpoint(5 * k)
            unsigned.barrier()
        good.wait_statustext("unsigned", since=since)
        good.barrier()  # what the SITL sent before this answer has arrived
        unsigned_texts = [m.text for m in good.collect(since, mtype="STATUSTEXT") if "unsigned" in m.text]
        assert 1 <= len(unsigned_texts) < 10  # limited: some of the ten went unreported

        stream_signed(good, 5, t0_ms=1_000)
        frame = good.send(mav.MAVLink_command_long_message(1, 1, 31013, 0, 0, 0, 0, 0, 0, 0, 0))
        good.wait_for("COMMAND_ACK", lambda m: m.command == 31013)
        since = good.mark()
        good.send_raw(frame)
        good.barrier()
        assert "replay" in good.wait_statustext("replay", since=since)


def test_raw_32_byte_key_file(tmp_path):
    raw = bytes(range(100, 132))
    keyfile = tmp_path / "key.bin"
    keyfile.write_bytes(raw)
    with SitlProcess("--listen", "127.0.0.1:0", "--no-log", "--signing-key", str(keyfile),
                     stderr_path=tmp_path / "err.txt") as s, MavClient(s.addr, key=raw) as c:
        c.heartbeat()
        stream_signed(c, 5)
        assert c.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
