"""pymavlink's generated MAVLink 2 codec, with less Python per frame. Pure, no I/O.

The hot paths of a lockstep flight handle about 30,000 frames a minute on each side
(docs/architecture.md, "Lockstep through the GCS"); pymavlink's `MAVLink.decode` spends
most of its ~24 us per frame in general Python around two C calls (the header and
payload `struct` unpacks, the CRC). This module does the same work from a plan made once
per message type from the generated class's own tables:

- `FastMAVLink`: a `MAVLink` whose `decode` gives the very message pymavlink's gives
  (same class, fields, header, buffers, CRC) for an unsigned-decoder MAVLink 2 frame of a
  known message, in about a third of the time; everything else (MAVLink 1, a frame that
  does not check, an unknown id, a decoder with a signing key) goes to pymavlink's own
  `decode`, errors included.
- `frame_fields(frame)`: (message class, decoded fields as `mavlink_fields` of the
  decoded message would give them: char arrays as text, other arrays as lists) straight
  from a frame's bytes, with no message object: the GCS recorder's JSON path.
- `pack_into(msg, mav)`: what `msg.pack(mav)` does for an unsigned MAVLink 2 sender (the
  same bytes, sequence number and message state), with the payload from the class's
  tables instead of its generated `pack`.
- `has_nonfinite(msg)`: whether a decoded message has a NaN or infinite float field (the
  ground station's check of every frame it receives).

Each message type's accessors (decode arguments, pack payload, frame_fields' dict, the
non-finite check) are written out once from the generated class's tables as one expression
each (`_accessors`), as pymavlink writes out each class's `pack`, instead of looping over
those tables per frame.
- `pack_next(msg, mav)`: `pack_into` with the sender's sequence number moved on, as
  pymavlink's `MAVLink.send` moves it: the frame of a sender that moves its bytes itself
  (the SITL's endpoint, a lockstep plan). `send(mav, msg)` (and `FastMAVLink.send`) is
  pymavlink's `MAVLink.send` packing with `pack_into`, for any pymavlink MAVLink (a
  connection's own: the GCS's link).

One send path: every frame this project sends is packed by pymavlink's own `pack`/`send` or
by `pack_next` here, and this is the only module that touches pymavlink beyond its public
API (tests/test_architecture.py fails on a private attribute written anywhere else). What
it relies on, exactly:

- read, on the generated message classes: `unpacker`, `lengths`, `orders`,
  `ordered_fieldnames`, `array_lengths`, `fieldnames`, `fieldtypes`, `crc_extra`, `id`,
  and on a message the `_<name>_raw` bytes of its char fields;
- written, on a message, as pymavlink's pack and decode write them: `_header`, `_payload`,
  `_msgbuf`, `_crc` (pack and decode) and `_signed` (decode);
- on a sender (public attributes, as pymavlink's `MAVLink.send` uses them): `seq`,
  `srcSystem`, `srcComponent`, `file`, `total_packets_sent`, `total_bytes_sent`,
  `send_callback*`, and `signing.sign_outgoing`, `signing.secret_key`, `signing.sig_count`;
- `MAVLINK_IGNORE_CRC` and `MAVLink_header` of the dialect module.

pyproject.toml pins pymavlink to the minor versions tested, and tests/test_mavfast.py fails
when any of those moves.

tests/test_mavfast.py checks all of it against pymavlink for every message of the dialect.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mav

from protocol.framing import HEADER_V2, STX_V2
from protocol.signing import IFLAG_SIGNED, SIGNATURE_BYTES

__all__ = ["FastMAVLink", "MessagePlan", "frame_fields", "has_nonfinite", "message_plan", "pack_into", "pack_next",
           "send"]

_CRC = struct.Struct("<H")
_HEADER_V2_STRUCT = struct.Struct("<BBBBBBBHB")

try:  # the CRC pymavlink itself uses when fastcrc is installed (it is a pymavlink dependency here)
    from fastcrc import crc16 as _fastcrc16

    _mcrf4xx: Callable[[bytes, int], int] | None = _fastcrc16.mcrf4xx
except ImportError:  # pragma: no cover - without fastcrc every frame takes pymavlink's path
    _mcrf4xx = None

#: field kinds of a plan: one item of the unpacked tuple (a number, or a bytes run 'Ns'), a list
_SCALAR, _LIST = 0, 1


@dataclass(frozen=True, slots=True)
class MessagePlan:
    """How one message type's payload is laid out (from the generated class's tables).

    fields: per field in `fieldnames` order, (kind, index in the unpacked tuple, length);
    chars: which of them are char arrays (text once decoded); pack_fields: per unpacked
    position in wire order, (field name, element index or -1, raw attribute name or '').
    """

    cls: type[mav.MAVLink_message]
    msgid: int
    crc_extra: bytes
    unpacker: struct.Struct
    size: int
    fieldnames: tuple[str, ...]
    fields: tuple[tuple[int, int, int], ...]
    chars: tuple[bool, ...]
    simple: bool
    order: tuple[int, ...]
    pack_fields: tuple[tuple[str, int, str], ...]
    #: the unpacked tuple to `values`' list, and a message to its payload: written out per type
    #: from the tables above (`_accessors`), as pymavlink writes out each class's own `pack`
    arguments: Callable[[tuple[Any, ...]], list[Any]]
    payload: Callable[[Any], bytes]
    #: a decoded message of this type to whether its float fields (arrays too) are all finite
    finite: Callable[[Any], bool]
    #: the unpacked tuple to frame_fields' dict (char arrays as text, other arrays as lists)
    fields_of: Callable[[tuple[Any, ...]], dict[str, Any]]

    def values(self, payload: bytes) -> list[Any]:
        """The constructor arguments pymavlink's decode passes for this payload (already
        padded to `size`): fields in `fieldnames` order, bytes runs with trailing NULs cut."""
        return self.arguments(self.unpacker.unpack(payload))


def _make_plan(cls: type[mav.MAVLink_message]) -> MessagePlan | None:
    fmt = cls.unpacker.format
    fmt_s = fmt if isinstance(fmt, str) else fmt.decode()
    # the unpacked tuple's items per wire-order field: a count-prefixed 's' is one item
    lengths = list(cls.lengths)
    orders = list(cls.orders)
    ordered = list(cls.ordered_fieldnames)
    # where each wire-order field starts in the unpacked tuple (pymavlink: tip = sum(lengths[:order]))
    tips = [sum(lengths[:k]) for k in range(len(lengths))]
    # which wire-order fields unpack as one bytes item ('s')
    codes = _format_codes(fmt_s)
    is_bytes_at: dict[int, bool] = {}
    pos = 0
    for count, code in codes:
        if code == "s":
            is_bytes_at[pos] = True
            pos += 1
        else:
            for _ in range(count):
                is_bytes_at[pos] = False
                pos += 1
    simple = sum(lengths) == len(lengths)
    fields: list[tuple[int, int, int]] = []
    for order in orders:
        n = lengths[order]
        tip = tips[order]
        if n == 1 or is_bytes_at.get(tip, False):
            fields.append((_SCALAR, tip, 1))
        else:
            fields.append((_LIST, tip, n))
    chars = tuple(t == "char" for t in cls.fieldtypes)
    # packing: the generated pack() passes, in wire order, each scalar, each array element
    # (arrays that are not bytes), or the raw bytes of a char array (_<name>_raw)
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    pack_fields: list[tuple[str, int, str]] = []
    for k, name in enumerate(ordered):
        n = cls.array_lengths[k]
        tip = tips[k]
        if n == 0 or is_bytes_at.get(tip, False):
            pack_fields.append((name, -1, f"_{name}_raw" if types.get(name) == "char" else ""))
        else:
            pack_fields.extend((name, j, "") for j in range(n))
    made = _accessors(cls, fields, is_bytes_at, pack_fields, chars)
    if made is None:
        return None
    arguments, payload, finite, fields_of = made
    return MessagePlan(cls=cls, msgid=int(cls.id), crc_extra=bytes([cls.crc_extra]), unpacker=cls.unpacker,
                       size=cls.unpacker.size, fieldnames=tuple(cls.fieldnames), fields=tuple(fields), chars=chars,
                       simple=simple, order=tuple(orders), pack_fields=tuple(pack_fields), arguments=arguments,
                       payload=payload, finite=finite, fields_of=fields_of)


_Accessors = tuple[Callable[[tuple[Any, ...]], list[Any]], Callable[[Any], bytes], Callable[[Any], bool],
                   Callable[[tuple[Any, ...]], dict[str, Any]]]


def _accessors(cls: type[mav.MAVLink_message], fields: list[tuple[int, int, int]], is_bytes_at: dict[int, bool],
               pack_fields: list[tuple[str, int, str]], chars: tuple[bool, ...]) -> _Accessors | None:
    """One message type's accessors, written out from its tables as expressions:

    - arguments(t): the unpacked tuple t as decode's constructor arguments, in `fieldnames` order
      (a field of one item as it is, a bytes run with its trailing NULs cut, an array as a list);
    - payload(msg): the generated pack()'s payload, `unpacker.pack` of the message's wire-order
      items (each scalar, each array element, a char array's raw bytes);
    - finite(msg): every float and double field of a decoded message finite (each element of
      an array), as one `isfinite` chain;
    - fields_of(t): `arguments(t)` as frame_fields' dict, by field name in `fieldnames` order (a
      char array as its text up to the first NUL, other bytes runs as lists of their bytes).

    The names written are the generated class's own field names, identifiers by construction
    (None for a type with any other: it takes pymavlink's own paths, see message_plan)."""
    args: list[str] = []
    named: list[str] = []
    for (kind, tip, n), fname, is_char in zip(fields, cls.fieldnames, chars, strict=True):
        if kind == _LIST:
            arg = f"list(t[{tip}:{tip + n}])"
            shown = arg
        elif is_bytes_at.get(tip, False):
            arg = f"t[{tip}].rstrip(b'\\x00')"
            shown = (f"{arg}.split(b'\\x00', 1)[0].decode('ascii', errors='replace')" if is_char
                     else f"list({arg})")
        else:
            arg = shown = f"t[{tip}]"
        args.append(arg)
        named.append(f"{fname!r}: {shown}")
    items: list[str] = []
    checks: list[str] = []
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    for name, j, raw in pack_fields:
        attr = raw or name
        if not attr.isidentifier():
            return None
        item = f"m.{attr}" if raw or j < 0 else f"m.{name}[{j}]"
        items.append(item)
        if not raw and types.get(name) in ("float", "double"):
            checks.append(f"isfinite({item})")
    scope: dict[str, Any] = {"pack": cls.unpacker.pack, "isfinite": math.isfinite}
    exec(f"def arguments(t):\n    return [{', '.join(args)}]\n"  # noqa: S102 - from the dialect's tables
         f"def payload(m):\n    return pack({', '.join(items)})\n"
         f"def finite(m):\n    return {' and '.join(checks) or 'True'}\n"
         f"def fields_of(t):\n    return {{{', '.join(named)}}}\n", scope)
    return scope["arguments"], scope["payload"], scope["finite"], scope["fields_of"]


def _format_codes(fmt: str) -> list[tuple[int, str]]:
    """A struct format as (count, code) pairs ('<Qfff10s' -> [(1,'Q'), (1,'f'), ..., (10,'s')])."""
    out: list[tuple[int, str]] = []
    num = ""
    for ch in fmt:
        if ch in "<>=!@":
            continue
        if ch.isdigit():
            num += ch
            continue
        out.append((int(num) if num else 1, ch))
        num = ""
    return out


_PLANS: dict[int, MessagePlan | None] = {}


def message_plan(msgid: int) -> MessagePlan | None:
    """The plan of a message id of the common dialect (None: not in the dialect, or a type whose
    accessors cannot be written out, which then takes pymavlink's own decode and pack)."""
    try:
        return _PLANS[msgid]
    except KeyError:
        cls = mav.mavlink_map.get(msgid)
        plan = _make_plan(cls) if cls is not None else None
        _PLANS[msgid] = plan
        return plan


def _plan_of_frame(frame: bytes | bytearray) -> tuple[MessagePlan, int, int] | None:
    """(plan, payload length, signature length) of a well-formed MAVLink 2 frame of a known
    message (its length as the header says; the CRC is not checked), else None."""
    n = len(frame)
    if n < HEADER_V2 + 2 or frame[0] != STX_V2:
        return None
    flags = frame[2]
    if flags & ~IFLAG_SIGNED & 0xFF:
        return None
    mlen = frame[1]
    sig = SIGNATURE_BYTES if flags & IFLAG_SIGNED else 0
    if mlen != n - (HEADER_V2 + 2 + sig):
        return None
    plan = message_plan(frame[7] | (frame[8] << 8) | (frame[9] << 16))
    if plan is None:
        return None
    return plan, mlen, sig


def _crc_ok(frame: bytes | bytearray, mlen: int, plan: MessagePlan) -> bool:
    end = HEADER_V2 + mlen
    if _mcrf4xx is None or mav.MAVLINK_IGNORE_CRC:
        return _mcrf4xx is not None
    return _mcrf4xx(bytes(frame[1:end]) + plan.crc_extra, 0xFFFF) == (frame[end] | (frame[end + 1] << 8))


def _padded(frame: bytes | bytearray, mlen: int, size: int) -> bytes:
    payload = bytes(frame[HEADER_V2:HEADER_V2 + mlen])
    if mlen < size:
        return payload + bytes(size - mlen)
    return payload[:size]


def has_nonfinite(msg: Any) -> bool:
    """Whether a decoded message has a NaN or infinite float field (scalar or in an array): its
    type's `finite` chain, or, for anything else, each field looked at."""
    plan = message_plan(msg.get_msgId())
    if plan is not None and type(msg) is plan.cls:
        return not plan.finite(msg)
    for name in msg.get_fieldnames():
        v = getattr(msg, name, None)
        if isinstance(v, float):
            if not math.isfinite(v):
                return True
        elif isinstance(v, (list, tuple)):
            if any(isinstance(x, float) and not math.isfinite(x) for x in v):
                return True
    return False


def frame_fields(frame: bytes | bytearray, *, check_crc: bool = False
                 ) -> tuple[type[mav.MAVLink_message], dict[str, Any]] | None:
    """(class, fields) of a MAVLink 2 frame of a known message, as `mavlink_fields` gives them
    for the message pymavlink decodes from it: fields in `fieldnames` order, char arrays as
    text up to the first NUL (ASCII, undecodable bytes replaced), other arrays as lists.
    None for anything else (MAVLink 1, unknown id, a length that does not match, and with
    check_crc a CRC that does not check: what pymavlink's decode refuses)."""
    found = _plan_of_frame(frame)
    if found is None:
        return None
    plan, mlen, _ = found
    if check_crc and not _crc_ok(frame, mlen, plan):
        return None
    return plan.cls, plan.fields_of(plan.unpacker.unpack(_padded(frame, mlen, plan.size)))


class FastMAVLink(mav.MAVLink):  # type: ignore[misc]  # pymavlink has no type information
    """pymavlink's MAVLink with a faster `decode` and `send` (see the module docstring);
    everything else is pymavlink's."""

    def send(self, mavmsg: mav.MAVLink_message, force_mavlink1: bool = False) -> None:
        """pymavlink's `MAVLink.send`: the frame written to `file`, the sequence number and the
        totals moved on, `send_callback` called; packed by `pack_into` (the same bytes).
        `send(sender, msg)` does the same for any pymavlink MAVLink (a connection's own)."""
        send(self, mavmsg, force_mavlink1)

    def decode(self, msgbuf: bytearray) -> mav.MAVLink_message:
        if self.signing.secret_key is not None or mav.MAVLINK_IGNORE_CRC or _mcrf4xx is None:
            return super().decode(msgbuf)
        found = _plan_of_frame(msgbuf)
        if found is None:
            return super().decode(msgbuf)
        plan, mlen, sig = found
        if not _crc_ok(msgbuf, mlen, plan):
            return super().decode(msgbuf)  # raises pymavlink's own "invalid MAVLink CRC"
        end = HEADER_V2 + mlen
        crc = msgbuf[end] | (msgbuf[end + 1] << 8)
        try:
            m = plan.cls(*plan.values(_padded(msgbuf, mlen, plan.size)))
        except Exception:  # noqa: BLE001 - pymavlink's path says what it is, with its own MAVError
            return super().decode(msgbuf)
        if sig:
            self.signing.sig_count += 1
        m._signed = False
        m._msgbuf = msgbuf
        m._payload = msgbuf[6:end]
        m._crc = crc
        m._header = mav.MAVLink_header(plan.msgid, msgbuf[2], msgbuf[3], mlen, msgbuf[4], msgbuf[5], msgbuf[6])
        return m


def send(sender: Any, msg: mav.MAVLink_message, force_mavlink1: bool = False) -> None:
    """`sender.send(msg)` as pymavlink's `MAVLink.send` does it, for any pymavlink MAVLink (a
    pymavlink connection's `mav` too), packed by `pack_into`: the same bytes and state (the
    sequence number moves on once the frame is written, as in pymavlink)."""
    if force_mavlink1:
        mav.MAVLink.send(sender, msg, force_mavlink1=True)
        return
    buf = pack_into(msg, sender)
    sender.file.write(buf)
    sender.seq = (sender.seq + 1) % 256
    sender.total_packets_sent += 1
    sender.total_bytes_sent += len(buf)
    if (sender.send_callback is not None and sender.send_callback_args is not None
            and sender.send_callback_kwargs is not None):
        sender.send_callback(msg, *sender.send_callback_args, **sender.send_callback_kwargs)


def pack_next(msg: mav.MAVLink_message, sender: Any) -> bytes:
    """One frame with the sender's sequence number, which then moves on (as pymavlink's
    `MAVLink.send` moves it): `pack_into`, or pymavlink's pack for a signing sender."""
    buf = pack_into(msg, sender)
    sender.seq = (sender.seq + 1) % 256
    return buf


def pack_into(msg: mav.MAVLink_message, sender: mav.MAVLink) -> bytes:
    """`msg.pack(sender)` for an unsigned MAVLink 2 sender: the same frame bytes, and the same
    `_header`, `_payload`, `_msgbuf`, `_crc` on the message (the sequence number is the
    sender's; as with pymavlink the caller moves it on). A signing sender, or a message of
    a type outside the dialect, takes pymavlink's own pack."""
    plan = message_plan(msg.get_msgId())
    if sender.signing.sign_outgoing or plan is None or plan.cls is not type(msg) or _mcrf4xx is None:
        return bytes(msg.pack(sender))
    payload = plan.payload(msg)
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    payload = payload[:plen]
    mid = plan.msgid
    head = _HEADER_V2_STRUCT.pack(STX_V2, plen, 0, 0, sender.seq, sender.srcSystem, sender.srcComponent, mid & 0xFFFF,
                           mid >> 16)
    body = head + payload
    crc = _mcrf4xx(body[1:] + plan.crc_extra, 0xFFFF)
    frame = body + _CRC.pack(crc)
    msg._payload = payload
    msg._header = mav.MAVLink_header(mid, 0, 0, plen, sender.seq, sender.srcSystem, sender.srcComponent)
    msg._msgbuf = bytearray(frame)
    msg._crc = crc
    return frame
