"""protocol.mavfast against pymavlink's own codec, for every message of the common dialect.

Random field values (NaN and infinities included, char arrays with bytes beyond ASCII,
trailing zeros that MAVLink 2 cuts off): the fast decode must give the very message
pymavlink's decode gives, `frame_fields` what the recorder's `mavlink_fields` gives for
it, `pack_into` the bytes and message state of pymavlink's pack, and `has_nonfinite` what a
look at every field of the decoded message says.
"""

from __future__ import annotations

import math
import random
import struct

import pytest
from pymavlink.dialects.v20 import common as mav

from gcs.recorder import mavlink_fields
from protocol.mavfast import FastMAVLink, frame_fields, has_nonfinite, pack_into

CLASSES = sorted(mav.mavlink_map.values(), key=lambda c: c.id)
_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255),
}


def _value(rng: random.Random, ftype: str, zero: bool):
    if ftype in ("float", "double"):
        if zero:
            return 0.0
        r = rng.random()
        if r < 0.05:
            return math.nan
        if r < 0.1:
            return rng.choice((math.inf, -math.inf))
        v = rng.uniform(-1e3, 1e3)
        return struct.unpack("<f", struct.pack("<f", v))[0] if ftype == "float" else v
    lo, hi = _RANGES[ftype]
    return 0 if zero else rng.randint(lo, hi)


def _args(cls, rng: random.Random) -> list:
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    out = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths.get(name, 0)
        zero = rng.random() < 0.3  # trailing zeros: MAVLink 2 cuts them off the payload
        if ftype == "char":
            k = 0 if zero else rng.randint(0, max(1, n))
            out.append(bytes(rng.choice(b"abcXYZ_09 \xe9\xff") for _ in range(min(k, max(1, n)))))
        elif n:
            out.append([_value(rng, ftype, zero) for _ in range(n)])
        else:
            out.append(_value(rng, ftype, zero))
    return out


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN (element-wise in lists)."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def _same_dict(a: dict, b: dict) -> bool:
    if list(a) != list(b):
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, mav.MAVLink_header):
            if vars(x) != vars(y):
                return False
        elif not _same(x, y):
            return False
    return True


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.msgname)
def test_pack_and_decode_match_pymavlink(cls):
    rng = random.Random(cls.id)
    fast = FastMAVLink(None, 0, 0)
    ref = mav.MAVLink(None, 0, 0)
    for i in range(6):
        args = _args(cls, rng)
        sender_a = mav.MAVLink(None, rng.randint(1, 255), rng.randint(0, 255))
        sender_b = mav.MAVLink(None, sender_a.srcSystem, sender_a.srcComponent)
        sender_a.seq = sender_b.seq = rng.randint(0, 255)
        m_ref, m_fast = cls(*args), cls(*args)
        frame = bytes(m_ref.pack(sender_a))
        assert pack_into(m_fast, sender_b) == frame
        assert _same_dict(vars(m_fast), vars(m_ref))
        got, want = fast.decode(bytearray(frame)), ref.decode(bytearray(frame))
        assert type(got) is type(want)
        assert _same_dict(vars(got), vars(want))
        found = frame_fields(frame)
        assert found is not None and found[0] is cls
        assert _same_dict(found[1], mavlink_fields(want))
        if i == 0:  # a signed frame (as a vehicle with a key sends it): its signature is not ours to check
            signer = mav.MAVLink(None, 1, 1)
            signer.signing.secret_key = bytes(32)
            signer.signing.sign_outgoing = True
            signed = bytes(cls(*args).pack(signer))
            got, want = fast.decode(bytearray(signed)), ref.decode(bytearray(signed))
            assert _same_dict(vars(got), vars(want))
            assert _same_dict(frame_fields(signed)[1], mavlink_fields(want))


def _nonfinite_field(msg) -> bool:
    """A look at every field: a NaN or infinite float, alone or in an array."""
    for name in msg.get_fieldnames():
        v = getattr(msg, name)
        for x in v if isinstance(v, list) else [v]:
            if isinstance(x, float) and not math.isfinite(x):
                return True
    return False


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.msgname)
def test_has_nonfinite_is_what_every_field_says(cls):
    rng = random.Random(1000 + cls.id)
    fast = FastMAVLink(None, 0, 0)
    sender = mav.MAVLink(None, 1, 1)
    floats = [n for n, t in zip(cls.fieldnames, cls.fieldtypes) if t in ("float", "double")]
    for _ in range(8):
        msg = fast.decode(bytearray(cls(*_args(cls, rng)).pack(sender)))
        assert has_nonfinite(msg) == _nonfinite_field(msg)
    if floats:  # one non-finite value in each float field of a finite message, its last element if an array
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        base = [a if t not in ("float", "double") else [0.5] * lengths[n] if lengths.get(n) else 0.5
                for a, n, t in zip(_args(cls, rng), cls.fieldnames, cls.fieldtypes)]
        assert not has_nonfinite(fast.decode(bytearray(cls(*base).pack(sender))))
        for name in floats:
            k = cls.fieldnames.index(name)
            args = list(base)
            args[k] = base[k][:-1] + [math.inf] if isinstance(base[k], list) else math.nan
            assert has_nonfinite(fast.decode(bytearray(cls(*args).pack(sender)))), name


def test_bad_frames_fail_as_in_pymavlink():
    sender = mav.MAVLink(None, 1, 1)
    frame = bytearray(mav.MAVLink_system_time_message(123, 456).pack(sender))
    fast = FastMAVLink(None, 0, 0)
    bad_crc = bytearray(frame)
    bad_crc[-1] ^= 0xFF
    with pytest.raises(mav.MAVError, match="CRC"):
        fast.decode(bad_crc)
    with pytest.raises(mav.MAVError, match="length"):
        fast.decode(bytearray(frame[:-1]))
    unknown = bytearray(frame)
    unknown[7:10] = b"\xff\xff\x00"
    assert isinstance(fast.decode(unknown), mav.MAVLink_unknown)
    assert frame_fields(bytes(unknown)) is None
    assert frame_fields(bytes(frame[:-1])) is None


class _Sink:
    """A MAVLink `file`: what was written, frame by frame."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf) -> None:
        self.frames.append(bytes(buf))


def test_send_is_pymavlinks_send():
    """FastMAVLink.send and mavfast.send on a plain pymavlink MAVLink: the bytes written, the
    sequence numbers, the totals and the send callback are those of pymavlink's own send."""
    from protocol import mavfast

    ref_sink, fast_sink, plain_sink = _Sink(), _Sink(), _Sink()
    ref, fast, plain = (mav.MAVLink(ref_sink, 7, 9), FastMAVLink(fast_sink, 7, 9), mav.MAVLink(plain_sink, 7, 9))
    seen: list[tuple[str, str]] = []
    for m, tag in ((ref, "ref"), (fast, "fast"), (plain, "plain")):
        m.seq = 250  # wraps past 255
        m.send_callback, m.send_callback_args, m.send_callback_kwargs = (
            lambda msg, tag: seen.append((tag, msg.get_type())), (), {"tag": tag})
    msgs = [mav.MAVLink_system_time_message(1000 * i, i) for i in range(8)]
    msgs.append(mav.MAVLink_statustext_message(4, b"hello", 0, 0))
    copies = [mav.MAVLink_system_time_message(1000 * i, i) for i in range(8)]
    copies.append(mav.MAVLink_statustext_message(4, b"hello", 0, 0))
    twins = [mav.MAVLink_system_time_message(1000 * i, i) for i in range(8)]
    twins.append(mav.MAVLink_statustext_message(4, b"hello", 0, 0))
    for msg, copy, twin in zip(msgs, copies, twins):
        ref.send(msg)
        fast.send(copy)
        mavfast.send(plain, twin)
    assert fast_sink.frames == ref_sink.frames and plain_sink.frames == ref_sink.frames
    assert len(ref_sink.frames) == len(msgs)
    for m in (fast, plain):
        assert (m.seq, m.total_packets_sent, m.total_bytes_sent) == (ref.seq, ref.total_packets_sent,
                                                                      ref.total_bytes_sent)
    assert ref.seq == (250 + len(msgs)) % 256
    assert [t for tag, t in seen if tag == "fast"] == [t for tag, t in seen if tag == "ref"] == \
        [m.get_type() for m in msgs]


def test_the_pymavlink_internals_mavfast_relies_on():
    """What protocol.mavfast reads and writes of pymavlink beyond its documented API: when an
    update moves any of it, this fails (pyproject.toml pins pymavlink to the versions tested)."""
    import inspect

    from pymavlink import __version__ as _unused  # noqa: F401  (the package is importable as such)

    for cls in CLASSES:
        for table in ("unpacker", "lengths", "orders", "ordered_fieldnames", "array_lengths", "fieldnames",
                      "fieldtypes", "crc_extra", "id", "msgname"):
            assert hasattr(cls, table), f"{cls.__name__}.{table}"
        assert len(cls.lengths) == len(cls.orders) == len(cls.ordered_fieldnames) == len(cls.array_lengths)
        assert sorted(cls.orders) == list(range(len(cls.fieldnames)))
    # a packed and a decoded message carry these, as mavfast sets them
    sender = mav.MAVLink(None, 1, 1)
    msg = mav.MAVLink_statustext_message(4, b"hi", 0, 0)
    msg.pack(sender)
    for attr in ("_header", "_payload", "_msgbuf", "_crc", "_signed", "_text_raw"):
        assert hasattr(msg, attr), attr
    decoded = mav.MAVLink(None, 0, 0).decode(bytearray(msg.get_msgbuf()))
    # pymavlink's decode keeps the frame from byte 6 as `_payload` (FastMAVLink.decode does the same)
    assert bytes(decoded._payload) == bytes(msg.get_msgbuf())[6:-2] and decoded._crc == msg._crc
    header = decoded._header
    assert (header.msgId, header.incompat_flags, header.compat_flags, header.mlen, header.seq,
            header.srcSystem, header.srcComponent) == (mav.MAVLINK_MSG_ID_STATUSTEXT, 0, 0, len(msg._payload),
                                                        0, 1, 1)
    # the sender's fields and the send mavfast mirrors: pymavlink's send still does exactly this
    for attr in ("seq", "srcSystem", "srcComponent", "signing", "file", "total_packets_sent", "total_bytes_sent",
                 "send_callback", "send_callback_args", "send_callback_kwargs"):
        assert hasattr(sender, attr), attr
    assert {"sign_outgoing", "secret_key", "sig_count", "timestamp"} <= set(vars(sender.signing))
    body = [line.strip() for line in inspect.getsource(mav.MAVLink.send).splitlines()]
    assert "buf = mavmsg.pack(self, force_mavlink1=force_mavlink1)" in body
    assert "self.seq = (self.seq + 1) % 256" in body
    assert "self.total_bytes_sent += len(buf)" in body
    assert hasattr(mav, "MAVLINK_IGNORE_CRC") and mav.MAVLink_header.__init__ is not object.__init__


def test_pack_next_is_pymavlinks_pack_and_sequence():
    """pack_next: the frame pymavlink's pack gives, the sequence number moved on as pymavlink's
    send moves it (wrapping past 255), for an unsigned and for a signing sender (whose frames
    pymavlink itself packs and signs)."""
    from protocol.mavfast import pack_next

    for key in (None, bytes(range(32))):
        ref, fast = mav.MAVLink(None, 3, 4), mav.MAVLink(None, 3, 4)
        for m in (ref, fast):
            m.seq = 253
            if key is not None:
                m.signing.secret_key, m.signing.sign_outgoing, m.signing.timestamp = key, True, 1000
        for i in range(6):
            want = bytes(mav.MAVLink_system_time_message(1000 * i, i).pack(ref))
            ref.seq = (ref.seq + 1) % 256
            assert pack_next(mav.MAVLink_system_time_message(1000 * i, i), fast) == want
            assert fast.seq == ref.seq == (254 + i) % 256
        assert fast.signing.timestamp == ref.signing.timestamp
