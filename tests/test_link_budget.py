"""`gcs link-budget`: the frame lengths, the bit rates and the verdicts, against hand-computed figures.

MAVLink 2 frame = 10 header bytes + payload (trailing zeros truncated) + 2 CRC bytes (+13 signed).
Payloads (fields sorted by size, as MAVLink 2 sends them):
- SET_ATTITUDE_TARGET: time_boot_ms 4, q 16, 3 body rates 12, thrust 4, target sys/comp 2, type_mask 1
  = 39; the extension thrust_body (12 bytes of zeros) is truncated -> 51 bytes.
- ATTITUDE 28 -> 40. ATTITUDE_TARGET: 4 + 16 + 12 + 4 + type_mask 1 = 37, type_mask 0 truncated -> 48.
- DEBUG_VECT: time_usec 8 + x, y, z 12 + name (its trailing NULs truncated): FC 34, GAIN 36, SPRX 36.
- ACTUATOR_OUTPUT_STATUS: time_usec 8 + active 4 + 4 rotors 16 (28 zero slots truncated) -> 40.
"""

from __future__ import annotations

import argparse
import io
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as mav

from gcs.link_budget import budget_table, run
from protocol import telemetry as tm
from protocol.link_budget import Stream, frame_bytes, link_budget, profile_budget, simulate_through, streams

HEADER, CRC = 10, 2
BUNDLE_BYTES = 40 + 48 + 34 + 34 + 36 + 34 + 36 + 40 + 36  # ATT, ATT_TGT, FC, FV, GAIN, UD, DIST, AOS, SPRX = 338
UPLINK_BITS = 200 * 51 * 10 + 21 * 10 + 28 * 10  # setpoints, HEARTBEAT, TIMESYNC = 102,490
DOWNLINK_BITS = BUNDLE_BYTES * 10 / 0.066 + 21 * 10 + 43 * 10 + 28 * 10  # = 52,132.12


def test_a_setpoint_frame_is_51_bytes_and_200_hz_of_them_need_102_kbit_s():
    sp = tm.setpoint_message(1234, (0.1, -0.05, 0.2), 0.291)
    assert frame_bytes(sp, 255, 190) == HEADER + 39 + CRC == 51
    # the same frame unpacked: its payload really is truncated (thrust_body zeros dropped)
    raw = sp.pack(mav.MAVLink(None, 255, 190))
    assert raw[0] == 0xFD and raw[1] == 39
    row = next(s for s in streams() if s.name == "SET_ATTITUDE_TARGET")
    assert (row.frame_bytes, row.rate_hz, row.bits_per_s()) == (51, 200.0, 102_000.0)
    assert row.bits_per_s(signed=True) == 200 * 64 * 10  # +13 signature bytes


def test_every_stream_has_its_real_length():
    got = {(s.direction, s.name): s.frame_bytes for s in streams()}
    assert got == {
        ("uplink", "SET_ATTITUDE_TARGET"): 51, ("uplink", "HEARTBEAT"): 21, ("uplink", "TIMESYNC"): 28,
        ("downlink", "ATTITUDE"): 40, ("downlink", "ATTITUDE_TARGET"): 48,
        ("downlink", "DEBUG_VECT FC"): 34, ("downlink", "DEBUG_VECT FV"): 34, ("downlink", "DEBUG_VECT GAIN"): 36,
        ("downlink", "DEBUG_VECT UD"): 34, ("downlink", "DEBUG_VECT DIST"): 36,
        ("downlink", "ACTUATOR_OUTPUT_STATUS"): 40, ("downlink", "DEBUG_VECT SPRX"): 36,
        ("downlink", "HEARTBEAT"): 21, ("downlink", "SYS_STATUS"): 43, ("downlink", "TIMESYNC"): 28,
    }
    b = link_budget({})
    assert b.uplink.bits_per_s == UPLINK_BITS
    assert b.downlink.bits_per_s == pytest.approx(DOWNLINK_BITS, abs=1e-6)


def _carried_bits(b) -> float:
    """Bits a second that got through, both directions (a saturated line carries its LINK_BAUD)."""
    return sum(r.through_hz * r.stream.frame_bytes * 10 for d in (b.uplink, b.downlink) for r in d.rows)


def test_the_queue_model_by_hand():
    # a 51-byte frame holds a 51,000 bit/s line for exactly 10 ms; one is offered every 5 ms
    sp = (Stream("uplink", "SP", 51, 200.0, 0, True),)
    # no queue: a frame that finds the line busy is dropped, so every other one gets through
    assert simulate_through(sp, 51_000, 0, False) == (100.0,)
    # a queue: the line still carries 100 a second, the rest find the queue full
    assert simulate_through(sp, 51_000, 4, False) == pytest.approx((100.0,), abs=0.05)
    # twice the line: all of them
    assert simulate_through(sp, 102_000, 0, False) == (200.0,)
    # two such streams on one half-duplex line of 204,000 bit/s (400 frames of 51 bytes a second) and a
    # queue of one, for the phases where they collide: all
    two = sp + (Stream("downlink", "TM", 51, 200.0, 2_500_000, False),)
    assert simulate_through(two, 204_000, 1, True) == (200.0, 200.0)
    # full duplex, each its own 51,000 line: 100 each
    assert simulate_through(two, 51_000, 0, False) == (100.0, 100.0)


def test_full_duplex_57k6_gets_about_112_setpoints_a_second_through():
    b = link_budget({"LINK_BAUD": 57_600, "LINK_HALF_DUPLEX": 0, "LINK_QUEUE": 16})
    sp = b.setpoints
    # between what the uplink's 1 Hz frames leave and the whole line, over one setpoint's 510 bits
    assert (57_600 - 490) / 510 <= sp.through_hz <= 57_600 / 510  # 111.98 .. 112.94
    assert sum(r.through_hz * r.stream.frame_bytes * 10 for r in b.uplink.rows) == pytest.approx(57_600, rel=0.01)
    assert all(r.through_hz == r.stream.rate_hz for r in b.downlink.rows)  # 52.1 kbit/s fits its own 57.6
    words = b.verdicts()
    assert words[0] == (f"uplink needs 102.5 kbit/s of 57.6: {sp.lost_pct:.0f} % of setpoints will be dropped or "
                        f"queued (about {sp.through_hz:.0f} of 200 per second get through)")
    assert words[0].startswith("uplink needs 102.5 kbit/s of 57.6: 44 % of setpoints")
    assert words[1] == "downlink needs 52.1 kbit/s of 57.6: all telemetry frames get through"


def test_sik_57k_half_duplex_shares_one_budget_and_starves_the_telemetry():
    b = profile_budget("sik-57k")
    assert b.half_duplex and _carried_bits(b) == pytest.approx(57_600, rel=0.01)  # the line is full
    sp = b.setpoints
    assert 0 < sp.through_hz <= 57_600 / 510
    row = b.uplink.rows[0]
    assert row.share_pct == pytest.approx(100 * 102_000 / 57_600)  # 177.1 %
    words = b.verdicts()
    assert words[0] == "half duplex: both directions need 154.6 kbit/s of one 57.6 (268 %)"
    assert words[1].startswith("uplink needs 102.5 kbit/s of 57.6 shared: ")
    assert words[2].startswith("downlink needs 52.1 kbit/s of 57.6 shared: ")
    assert words[-1].startswith("and LINK_LOSS_PCT: 1 % of the frames")
    # a bundle's head survives before its tail: SPRX rides second for that reason
    bundle = [r.through_hz for r in b.downlink.rows if r.stream.rate_hz == 1000 / 66]
    assert bundle == sorted(bundle, reverse=True)


def test_sik_115k_and_unlimited_profiles():
    b = profile_budget("sik-115k")
    assert _carried_bits(b) == pytest.approx(115_200, rel=0.01)
    # at least what the line leaves the setpoints if all the telemetry got through
    assert (115_200 - DOWNLINK_BITS - 490) / 510 <= b.setpoints.through_hz <= 200
    head, sprx = b.downlink.rows[0], b.downlink.rows[1]
    assert (head.stream.name, sprx.stream.name) == ("ATTITUDE", "DEBUG_VECT SPRX")
    assert sprx.through_hz > b.downlink.rows[-4].through_hz  # SPRX gets through before ACTUATOR_OUTPUT_STATUS
    for name in ("perfect", "wifi", "lossy-bursty"):
        b = profile_budget(name)
        assert b.baud == 0 and all(r.through_hz == r.stream.rate_hz for d in (b.uplink, b.downlink) for r in d.rows)
        assert b.verdicts()[0].startswith("no byte budget (LINK_BAUD 0)")
    assert "20 % of the frames that fit are lost at random" in profile_budget("lossy-bursty").verdicts()[-1]


def test_the_table_and_the_command():
    lines = budget_table(profile_budget("sik-57k"))
    sp = next(line for line in lines if line.strip().startswith("SET_ATTITUDE_TARGET"))
    assert sp.split()[:6] == ["SET_ATTITUDE_TARGET", "51", "200", "102,000", "177.1", "%"]
    out, err = io.StringIO(), io.StringIO()
    assert run(argparse.Namespace(profile="SIK-57K"), out, err) == 0 and not err.getvalue()
    assert "uplink total" in out.getvalue() and "signed (--signing-key): uplink 128.8" in out.getvalue()
    assert "through/s" in out.getvalue()
    # the real command: an unknown profile is one line and exit 2
    done = subprocess.run([sys.executable, "-m", "gcs", "link-budget", "--profile", "sik-9k"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().splitlines() == [
        "gcs: error: --profile: unknown link profile 'sik-9k'; valid: perfect, wifi, sik-57k, sik-115k, lossy-bursty"]
    done = subprocess.run([sys.executable, "-m", "gcs", "link-budget", "--profile", "sik-57k"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0 and "of setpoints will be dropped or queued (about" in done.stdout
