"""protocol.framing: frames found one datagram at a time, faults counted once per region."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mav

from protocol.framing import parse_bytes


def _frame(msg) -> bytes:
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(msg.pack(enc))


def test_a_corrupt_frame_whose_payload_holds_start_bytes_is_one_fault():
    dec = mav.MAVLink(None)
    good = _frame(mav.MAVLink_named_value_float_message(0, b"X", 1.0))
    # a payload with start bytes in it (0xFD, 0xFE), then its CRC broken
    bad = bytearray(_frame(mav.MAVLink_debug_vect_message(b"FC", 0, 0.0, 0.0, 0.0)))
    bad[12:16] = b"\xfd\xfe\xfd\xfe"
    out = parse_bytes(bytes(bad) + good, dec)
    assert len(out.frames) == 1 and out.frames[0].msg.get_type() == "NAMED_VALUE_FLOAT"
    assert (out.bad, out.truncated) == (1, 0)


def test_faults_on_both_sides_of_a_good_frame_are_two_and_a_cut_tail_is_truncated():
    dec = mav.MAVLink(None)
    good = _frame(mav.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3))
    out = parse_bytes(b"junk" + good + b"\x00\x01" + good + good[:9], dec)
    assert len(out.frames) == 2
    assert (out.bad, out.truncated) == (2, 1)


def test_a_clean_datagram_has_no_fault_and_the_next_is_read_from_its_own_first_byte():
    dec = mav.MAVLink(None)
    good = _frame(mav.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3))
    first = parse_bytes(good[:5], dec)
    assert (len(first.frames), first.truncated) == (0, 1)
    second = parse_bytes(good, dec)
    assert (len(second.frames), second.bad, second.truncated) == (1, 0, 0)
