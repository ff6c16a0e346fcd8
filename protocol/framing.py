"""MAVLink frames found in bytes, one datagram at a time. Pure, no I/O.

`parse_bytes(data, decoder)` finds every frame in `data` and decodes it with pymavlink's
public `MAVLink.decode` (which checks the length, the CRC and the payload; it keeps no
state between calls), so what one datagram holds never changes how the next is read:
a datagram that ends inside a frame is counted as `truncated` and forgotten, and the
frames of the next datagram are read from its own first byte (docs/architecture.md,
"The link").

The framing resynchronises inside a datagram too: a start byte whose frame does not
decode (bad CRC, bad length, unknown incompatibility flags) or does not fit is counted as
one bad piece and the search goes on from the byte after it, so a good frame behind a
corrupt one in the same datagram is kept. Bytes before a start byte are one bad piece.

For a byte stream (TCP, a serial port) `stream=True` keeps the start of a frame still
arriving as `tail`, to be given back in front of the next read.

Each frame comes with its header read from its own bytes (system, component, signed
flag), also for a message id the dialect does not know (pymavlink's MAVLink_unknown has
no header of its own).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mav

from protocol.signing import IFLAG_SIGNED, SIGNATURE_BYTES

__all__ = ["Frame", "ParsedBytes", "parse_bytes", "MAX_FRAME_BYTES"]

STX_V2 = 0xFD
STX_V1 = 0xFE
HEADER_V2 = 10
HEADER_V1 = 6
CRC_BYTES = 2
#: the longest MAVLink 2 frame: header, 255 payload bytes, CRC, signature
MAX_FRAME_BYTES = HEADER_V2 + 255 + CRC_BYTES + SIGNATURE_BYTES


@dataclass(slots=True)
class Frame:
    """One decoded frame: the message, its sender from the header, and whether it is signed
    (MAVLink 2 incompatibility flag 0x01; the signature itself is checked by the caller).

    Not frozen (a frozen slots dataclass costs ~1 us more to build, one per frame): treat it
    as read-only."""

    msg: Any
    sysid: int
    compid: int
    signed: bool
    known: bool  #: the dialect knows its message id (else msg is a MAVLink_unknown)


@dataclass(slots=True)
class ParsedBytes:
    """What one datagram (or one read of a stream) held."""

    frames: list[Frame] = field(default_factory=list)
    bad: int = 0  #: pieces that are not a frame: garbage, bad CRC, bad length, bad flags
    truncated: int = 0  #: 1 when a datagram ends inside a frame
    tail: bytes = b""  #: stream mode: the start of a frame still arriving

    @property
    def faulty(self) -> bool:
        """The bytes held anything that is not a whole frame."""
        return bool(self.bad or self.truncated)


def _next_stx(data: bytes | bytearray, start: int) -> int:
    a = data.find(STX_V2, start)
    b = data.find(STX_V1, start)
    if a < 0:
        return b
    if b < 0:
        return a
    return min(a, b)


def _frame_length(data: bytes, stx: int) -> int | None:
    """Total bytes of the frame starting at stx, or None while its header is incomplete."""
    if data[stx] == STX_V2:
        if stx + 3 > len(data):
            return None
        signed = data[stx + 2] & IFLAG_SIGNED
        return HEADER_V2 + data[stx + 1] + CRC_BYTES + (SIGNATURE_BYTES if signed else 0)
    if stx + 2 > len(data):
        return None
    return HEADER_V1 + data[stx + 1] + CRC_BYTES


_UNKNOWN = mav.MAVLink_unknown
_MAV_ERROR = mav.MAVError


def _decode(decoder: mav.MAVLink, frame: bytes | bytearray) -> Frame | None:
    v2 = frame[0] == STX_V2
    if v2 and frame[2] & ~IFLAG_SIGNED & 0xFF:
        return None  # an incompatibility flag this MAVLink does not know: the frame cannot be read
    try:
        msg = decoder.decode(bytearray(frame))  # a copy: a MAVLink_unknown keeps the buffer
    except _MAV_ERROR:
        return None
    if v2:
        return Frame(msg, frame[5], frame[6], bool(frame[2] & IFLAG_SIGNED), not isinstance(msg, _UNKNOWN))
    return Frame(msg, frame[3], frame[4], False, not isinstance(msg, _UNKNOWN))


def parse_bytes(data: bytes | bytearray, decoder: mav.MAVLink, *, stream: bool = False) -> ParsedBytes:
    """Every frame in `data` (see the module docstring). decoder: a pymavlink MAVLink used
    only for its stateless `decode` (give it no signing key: signatures are the caller's).

    Counting: each fault region (the bytes between two good frames, or before the first or
    after the last, that are not a frame) counts once, so one corrupted frame is one fault
    however many start bytes its payload holds: as `truncated` when the datagram ends
    inside what looks like a frame, else as `bad`.

    The usual datagram is exactly one well-formed frame: its start byte and length are
    checked first and it is decoded once, with no search; any other datagram takes the
    general path, with the same counts."""
    n = len(data)
    pos = 0
    in_fault = False  # inside a fault region not yet counted
    if n > 2:
        first = data[0]
        if first == STX_V2:
            whole = HEADER_V2 + data[1] + CRC_BYTES + (SIGNATURE_BYTES if data[2] & IFLAG_SIGNED else 0)
        elif first == STX_V1:
            whole = HEADER_V1 + data[1] + CRC_BYTES
        else:
            whole = -1
        if whole == n:
            one = _decode(decoder, data)
            if one is not None:
                return ParsedBytes([one])
            # what the general path would find at byte 0: a frame that does not decode
            in_fault = True
            pos = _next_stx(data, 1)
            if pos < 0:
                return ParsedBytes(bad=1)
    data = bytes(data)
    out = ParsedBytes()

    def end_fault(truncated: bool) -> None:
        nonlocal in_fault
        if in_fault:
            if truncated:
                out.truncated += 1
            else:
                out.bad += 1
            in_fault = False

    while pos < n:
        stx = _next_stx(data, pos)
        if stx < 0:
            in_fault = True  # bytes with no start byte at all
            break
        if stx > pos:
            in_fault = True  # garbage before a start byte
        total = _frame_length(data, stx)
        if total is None or stx + total > n:
            if stream:
                end_fault(False)
                out.tail = data[stx:]
                return out
            in_fault = True
            nxt = _next_stx(data, stx + 1)
            if nxt < 0:
                end_fault(True)  # the datagram ends inside this frame
                break
            pos = nxt  # a start byte whose frame does not fit: look further
            continue
        frame = _decode(decoder, data[stx:stx + total])
        if frame is None:
            in_fault = True
            nxt = _next_stx(data, stx + 1)
            if nxt < 0:
                break
            pos = nxt
            continue
        end_fault(False)
        out.frames.append(frame)
        pos = stx + total
    end_fault(False)
    return out
