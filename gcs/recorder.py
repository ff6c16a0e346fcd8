"""The GCS recording ``logs/gcs-<UTC time>.mcap`` (docs/architecture.md, "The logs").

Channels:
- ``/mavlink/rx/<NAME>``, ``/mavlink/tx/<NAME>``: one per message type and direction,
  the decoded fields as JSON (message encoding "json"), with a jsonschema schema built
  from pymavlink's message definition (``mavlink_json_schema``). A float field that is
  NaN or infinite is written as the string "NaN", "Infinity" or "-Infinity": its schema
  says so with the annotation ``"nonFinite"`` beside ``"type": "number"`` (logio.schema
  explains why the type stays "number": Foxglove), and logio's reader gives the float back.
- ``/mavlink/raw/rx``, ``/mavlink/raw/tx``: each frame's bytes exactly as on the wire
  (message encoding "mavlink", schema id 0), so a tlog can be rebuilt losslessly.
- ``/gcs/events``: the typed events of gcs.events (``gcs.events.to_json``), schema
  ``gcs.events.events_json_schema()``.
- metadata record(s) "rdcdrc": scenario, controller, parameters, version (the caller's).

Times (ns): log_time = wall clock when the frame was sent or received (the caller's
clock, since the Unix epoch); publish_time = the vehicle's time where the message
carries one (time_boot_ms * 1e6 or time_usec * 1e3), else log_time.

Written through logio.writer: chunks of one second of log time, each flushed to the OS
when sealed (and a stale one sealed by the writer thread when traffic stops), so a
SIGKILLed GCS loses at most about a second (``gcs recover`` keeps the rest).

``MavlinkLogWriter`` is the synchronous core (also used by the tlog import and the demo
recording); ``Recorder`` runs it on logio's BackgroundWriter for the live GCS.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, TypeAlias

import orjson
from pymavlink.dialects.v20 import common as mavlink

from gcs.events import GcsEventBase, events_json_schema, to_json
from logio.schema import encode_non_finite, number_or_non_finite_schema
from logio.writer import JSON_OPTIONS, BackgroundWriter, McapWriter, json_default
from protocol.logschema import (
    EVENTS_TOPIC,
    MAVLINK_SCHEMA_PREFIX,
    METADATA_NAME,
    RAW_ENCODING,
    RAW_RX_TOPIC,
    RAW_TX_TOPIC,
    mavlink_topic,
    metadata_strings,
)
from protocol.mavfast import FastMAVLink, frame_fields

logger = logging.getLogger(__name__)

LIBRARY = "rdcdrc-gcs-recorder/2 (logio)"
CHUNK_BYTES = 4 * 1024 * 1024  #: uncompressed bytes before a chunk is sealed regardless of time
MAX_QUEUE = 100_000  #: queued items (minutes of traffic) before record() counts drops
SLICE = 4  #: items the writer thread encodes per slice (~100 us holding the GIL), then it pauses
#: lockstep has no deadline in the GCS to keep: the pauses would only let the queue grow (on a loaded
#: machine each 100 us sleep lasts a scheduling delay), so a lockstep session's recorder pauses rarely
LOCKSTEP_SLICE = 1024
_UINT64_MAX = 2**64 - 1

Message: TypeAlias = mavlink.MAVLink_message  #: a pymavlink message, packed or parsed
MessageClass: TypeAlias = type[mavlink.MAVLink_message]
JsonObject: TypeAlias = dict[str, Any]
#: A queued item: ("f", direction, message, its frame bytes, log_time_ns), ("e", event, log_time_ns) or
#: ("m", metadata).
_Item: TypeAlias = tuple[Any, ...]

_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
    "uint8_t_mavlink_version": (0, 2**8 - 1),
}


# --- decoded channels: schema and fields from pymavlink's definitions -------------

def is_decodable(msg: Message) -> bool:
    """True for a message of a known type (not BAD_DATA / UNKNOWN_<id>)."""
    cls = type(msg)
    # Generated message classes define their own field tables; BAD_DATA and UNKNOWN_<id>
    # only inherit MAVLink_message's empty ones.
    return "fieldtypes" in vars(cls) and "array_lengths" in vars(cls) and bool(cls.fieldnames)


def _field_schema(ftype: str, length: int, unit: str, enum: str, display: str) -> JsonObject:
    notes: list[str] = []
    if unit:
        notes.append(f"unit {unit}")
    if enum:
        notes.append(f"{'bitmask' if display == 'bitmask' else 'enum'} {enum} (integer)")
    if ftype == "char":
        schema: JsonObject = {"type": "string"}
        if length:
            schema["maxLength"] = length
            notes.append(f"char[{length}]")
    else:
        if ftype in ("float", "double"):
            item: JsonObject = number_or_non_finite_schema()
            notes.append('NaN/inf written as "NaN", "Infinity", "-Infinity"')
        else:
            lo, hi = _INT_RANGES.get(ftype, (None, None))
            item = {"type": "integer"}
            if lo is not None:
                item.update(minimum=lo, maximum=hi)
        notes.append(f"{ftype}[{length}]" if length else ftype)
        schema = {"type": "array", "items": item, "minItems": length, "maxItems": length} if length else item
    schema["description"] = "; ".join(notes)
    return schema


@functools.cache
def _schema_for_class(cls: MessageClass) -> JsonObject:
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    units = getattr(cls, "fieldunits_by_name", {}) or {}
    enums = getattr(cls, "fieldenums_by_name", {}) or {}
    displays = getattr(cls, "fielddisplays_by_name", {}) or {}
    props = {
        name: _field_schema(types[name], lengths.get(name, 0), units.get(name, ""), enums.get(name, ""),
                            displays.get(name, ""))
        for name in cls.fieldnames
    }
    return {
        "title": MAVLINK_SCHEMA_PREFIX + cls.msgname,
        "description": f"MAVLink message {cls.msgname} (id {cls.id}), decoded fields",
        "type": "object",
        "properties": props,
        "required": list(cls.fieldnames),
    }


def mavlink_json_schema(msg_or_class: Message | MessageClass) -> JsonObject:
    """The jsonschema of a MAVLink message type's decoded fields (fieldnames order).

    Integers with their C range; float/double as number, marked as possibly one of the
    strings "NaN", "Infinity", "-Infinity" (logio.schema); char[n] as string;
    other arrays (uint8_t[n] included) as arrays of n numbers or integers; enum and
    bitmask fields as integers (their enum named in the description, with the unit).
    """
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    return _schema_for_class(cls)


@functools.cache
def _char_fields(cls: MessageClass) -> frozenset[str]:
    return frozenset(n for n, t in zip(cls.fieldnames, cls.fieldtypes) if t == "char")


def mavlink_fields(msg: Message) -> JsonObject:
    """The decoded fields of a message as JSON-ready values (fieldnames order)."""
    out: JsonObject = {}
    for name in msg.fieldnames:
        value = getattr(msg, name)
        if isinstance(value, (bytes, bytearray)):  # an encoded, not decoded, message
            if name in _char_fields(msg.__class__):
                value = bytes(value).split(b"\0", 1)[0].decode("ascii", errors="replace")
            else:
                value = list(value)
        out[name] = value
    return out


def vehicle_time_ns(msg: Message, default_ns: int) -> int:
    """The time the message carries (time_boot_ms * 1e6 or time_usec * 1e3, ns), else default_ns."""
    t = getattr(msg, "time_boot_ms", None)
    if isinstance(t, int) and not isinstance(t, bool):
        return t * 1_000_000
    t = getattr(msg, "time_usec", None)
    if isinstance(t, int) and not isinstance(t, bool) and 0 <= t * 1000 <= _UINT64_MAX:
        return t * 1000
    return default_ns


@functools.cache
def _float_fields(cls: MessageClass) -> tuple[str, ...]:
    return tuple(n for n, t in zip(cls.fieldnames, cls.fieldtypes) if t in ("float", "double"))


def _with_non_finite_strings(fields: JsonObject, cls: Any) -> JsonObject:
    """A message's fields with every NaN/inf float (scalar or in an array) as its string."""
    out = dict(fields)
    for name in _float_fields(cls):
        value = out.get(name)
        if isinstance(value, float):
            out[name] = encode_non_finite(value)
        elif isinstance(value, (list, tuple)):
            out[name] = [encode_non_finite(v) if isinstance(v, float) else v for v in value]
    return out


def fields_json_bytes(cls: MessageClass, fields: JsonObject) -> bytes:
    """The JSON bytes of a message's decoded fields (`mavlink_fields`; non-finite floats as strings)."""
    data = orjson.dumps(fields, default=json_default, option=JSON_OPTIONS)
    if b"null" in data:  # orjson wrote a NaN/inf as null (or a text says "null"): write them as strings
        data = orjson.dumps(_with_non_finite_strings(fields, cls), default=json_default, option=JSON_OPTIONS)
    return data


def mavlink_json_bytes(msg: Message) -> bytes:
    """The JSON bytes of a decoded message's fields (non-finite floats as strings)."""
    return fields_json_bytes(type(msg), mavlink_fields(msg))


def _fields_time_ns(fields: JsonObject, default_ns: int) -> int:
    """vehicle_time_ns of a message from its decoded fields."""
    t = fields.get("time_boot_ms")
    if isinstance(t, int) and not isinstance(t, bool):
        return t * 1_000_000
    t = fields.get("time_usec")
    if isinstance(t, int) and not isinstance(t, bool) and 0 <= t * 1000 <= _UINT64_MAX:
        return t * 1000
    return default_ns


def event_json_bytes(event: GcsEventBase) -> bytes:
    """The JSON bytes of a typed event on /gcs/events (``gcs.events.to_json``)."""
    return orjson.dumps(to_json(event), default=json_default, option=JSON_OPTIONS)


@dataclass(frozen=True, slots=True)
class DecodedRecord:
    """One decoded channel's message as the recording writes it (and Foxglove serves it live):
    topic, its jsonschema (the schema's name is its "title"), publish time (ns) and JSON bytes."""

    topic: str
    schema: JsonObject
    publish_time_ns: int
    data: bytes


def decoded_record(direction: str, msg: Message, log_time_ns: int) -> DecodedRecord | None:
    """The decoded record of one frame's message (None for BAD_DATA / UNKNOWN_<id>): the one
    "frame -> (topic, schema, JSON bytes)" path of the recording and of the Foxglove channels."""
    if not is_decodable(msg):
        return None
    return DecodedRecord(mavlink_topic(direction, msg.msgname), mavlink_json_schema(msg),
                         vehicle_time_ns(msg, log_time_ns), mavlink_json_bytes(msg))


class WireDecoder:
    """Decodes a message again from its own frame bytes; one per thread (pymavlink's decoder
    keeps state). ``decode(msg)`` -> (frame bytes or None, the message as its bytes say)."""

    def __init__(self) -> None:
        self._decoder = FastMAVLink(None)
        self._decoder.robust_parsing = True

    def decode(self, msg: Message) -> tuple[bytes | None, Message]:
        """A sent message's fields float32-rounded as the receiver sees them, and exactly what a
        tlog import decodes; msg itself if there are no bytes or they do not decode (the raw
        frame is still returned)."""
        return self.decode_frame(msg.get_msgbuf(), msg)

    def decode_frame(self, frame: bytes | bytearray | None, msg: Message) -> tuple[bytes | None, Message]:
        """`decode` of the frame bytes `frame`, which `msg` packed or was decoded from."""
        if not frame:
            return None, msg
        try:
            return bytes(frame), self._decoder.decode(bytearray(frame))
        except mavlink.MAVError:
            return bytes(frame), msg


# --- the synchronous core ------------------------------------------------------------

class MavlinkLogWriter:
    """Writes a GCS recording to an open binary stream; not thread-safe.

    Every method may raise OSError from the stream (then only ``salvage`` may be called).
    Decoded channels are registered on first use. ``end_chunk_if_stale(now_ns)`` seals a
    chunk whose second of log time has passed even when no new message arrives.
    """

    def __init__(self, stream: BinaryIO, metadata: JsonObject | None = None, compression: str = "zstd") -> None:
        self._w = McapWriter(stream, library=LIBRARY, compression=compression, chunk_bytes=CHUNK_BYTES)
        w = self._w
        if metadata is not None:  # first: a file cut anywhere after its first kilobyte still names its flight
            self.write_metadata(metadata)
        self._raw = {"rx": w.raw_channel(RAW_RX_TOPIC, RAW_ENCODING), "tx": w.raw_channel(RAW_TX_TOPIC, RAW_ENCODING)}
        self._events = w.json_channel(EVENTS_TOPIC, events_json_schema())
        self._decoded: dict[tuple[str, type], int] = {}
        self.messages = 0  #: MCAP messages written (decoded + raw + events), sealed or not
        self.frames = 0  #: raw frames written
        self.first_log_time_ns: int | None = None
        self.last_log_time_ns: int | None = None

    @property
    def good_offset(self) -> int:
        """File offset up to which everything is whole records."""
        return self._w.good_pos

    @property
    def chunk_count(self) -> int:
        return self._w.chunk_count

    def _add(self, channel_id: int, log_time: int, publish_time: int, data: bytes) -> None:
        self._w.add(channel_id, log_time, publish_time, data)
        self._count(1, log_time)

    def _count(self, messages: int, log_time: int) -> None:
        """What `messages` more records written at log_time change in the counts."""
        self.messages += messages
        if self.first_log_time_ns is None:
            self.first_log_time_ns = log_time
        self.last_log_time_ns = log_time

    def write_frame(self, direction: str, frame: bytes | None, msg: Message | None, log_time_ns: int) -> None:
        """One MAVLink frame. frame: its wire bytes (None: no raw record); msg: the
        message decoded from those bytes (None or BAD_DATA/UNKNOWN: no decoded record)."""
        publish = vehicle_time_ns(msg, log_time_ns) if msg is not None else log_time_ns
        rec = decoded_record(direction, msg, log_time_ns) if msg is not None else None
        if rec is not None:
            key = (direction, type(msg))
            cid = self._decoded.get(key)
            if cid is None:
                cid = self._decoded[key] = self._w.json_channel(rec.topic, rec.schema)
            self._add(cid, log_time_ns, rec.publish_time_ns, rec.data)
        if frame:
            self._add(self._raw[direction], log_time_ns, publish, bytes(frame))
            self.frames += 1

    def write_wire(self, direction: str, frame: bytes | bytearray, log_time_ns: int) -> bool:
        """One MAVLink 2 frame from its bytes alone: the records `write_frame` writes for it
        with the message decoded from them, without a message object (protocol.mavfast).
        False, with nothing written, for a frame that path does not take (MAVLink 1, an
        unknown message, a length or CRC that does not check): give it to write_frame."""
        found = frame_fields(frame, check_crc=True)
        if found is None:
            return False
        cls, fields = found
        publish = _fields_time_ns(fields, log_time_ns)
        key = (direction, cls)
        cid = self._decoded.get(key)
        if cid is None:
            cid = self._decoded[key] = self._w.json_channel(mavlink_topic(direction, cls.msgname),
                                                          mavlink_json_schema(cls))
        # the decoded record, then the raw one, as two _add calls would write them
        self._w.add_pair(cid, fields_json_bytes(cls, fields), self._raw[direction], bytes(frame), log_time_ns, publish)
        self._count(2, log_time_ns)
        self.frames += 1
        return True

    def write_gcs_event(self, event: GcsEventBase, log_time_ns: int) -> None:
        """One typed /gcs/events message (gcs.events.to_json)."""
        self._add(self._events, log_time_ns, log_time_ns, event_json_bytes(event))

    def write_metadata(self, metadata: JsonObject) -> None:
        """A metadata record "rdcdrc" (values as strings; later records override earlier keys)."""
        self._w.add_metadata(METADATA_NAME, metadata_strings(metadata))

    def end_chunk(self) -> None:
        """Seal the chunk in progress and hand it to the OS."""
        self._w.end_chunk()

    def end_chunk_if_stale(self, now_ns: int) -> None:
        """Seal the chunk in progress if now_ns has left its second of log time."""
        self._w.end_chunk_if_stale(now_ns)

    end_chunk_if_older = end_chunk_if_stale  #: the former name

    def finish(self) -> None:
        """Seal the last chunk; write the summary (indexes, statistics) and the footer."""
        self._w.finish()

    def salvage(self) -> bool:
        """After a write error: keep the whole chunks, close with a summary if the disk lets us."""
        return self._w.salvage()


# --- the live recorder -----------------------------------------------------------------

def _open_unbuffered(path: Path) -> BinaryIO:
    return open(path, "wb", buffering=0)


class Recorder:
    """Records a GCS session without ever blocking or raising into the caller.

    path: the .mcap file to create (its folder must exist). metadata: scenario,
    controller, parameters, version... (values become strings). clock: wall clock in ns
    since the Unix epoch, used when the caller gives no log time and for sealing idle
    chunks. on_error: called once with the error text when writing fails (from the
    writer thread, or from the constructor). opener: how the file is opened (tests).

    record() and record_event() are thread-safe: they stamp the time and queue the item;
    logio's BackgroundWriter thread encodes and writes. Past ``max_queue`` queued items
    they count a drop instead. On a write error (full disk, unwritable folder) recording
    stops, ``error`` holds the text, the file keeps its whole chunks (closed with a summary
    when the disk allows, else recoverable with gcs recover), and the caller goes on.
    slice_len: items encoded between two pauses of the writer thread (SLICE; a lockstep
    session, with no deadline to keep, LOCKSTEP_SLICE).
    """

    def __init__(
        self,
        path: str | Path,
        metadata: JsonObject,
        clock: Callable[[], int] = time.time_ns,
        *,
        on_error: Callable[[str], None] | None = None,
        opener: Callable[[Path], BinaryIO] | None = None,
        max_queue: int = MAX_QUEUE,
        slice_len: int = SLICE,
    ) -> None:
        self.path = Path(path)
        self.error: str | None = None
        self.error_count = 0
        self._dropped_early = 0
        self._clock = clock
        self._on_error = on_error
        self._failed = False
        self._closed = False
        self._core: MavlinkLogWriter | None = None
        self._stream: BinaryIO | None = None
        self._bg: BackgroundWriter[_Item] | None = None
        self._decoder = WireDecoder()  # writer thread only: decodes frames from their bytes
        try:
            self._stream = (opener or _open_unbuffered)(self.path)
            self._core = MavlinkLogWriter(self._stream, metadata)
        except OSError as exc:
            self._fail(exc)
            return
        self._bg = BackgroundWriter("gcs-recorder", self._handle, on_finish=self._core.finish, on_error=self._fail,
                                    on_idle=self._idle, max_queue=max_queue, slice_len=slice_len)

    # -- the callers' side ----------------------------------------------------------
    def record(self, direction: str, msg: Message, log_time_ns: int | None = None) -> None:
        """Record one sent ('tx') or received ('rx') pymavlink message, packed or parsed
        (its get_msgbuf() holds the frame). log_time_ns: wall clock ns, default clock()."""
        if direction != "rx" and direction != "tx":
            raise ValueError(f"direction must be 'rx' or 'tx', got {direction!r}")
        # the frame's buffer as it is now (pymavlink packs a message again into a new one)
        self._put(("f", direction, msg, msg.get_msgbuf(), self._clock() if log_time_ns is None else log_time_ns))

    def record_event(self, event: GcsEventBase, log_time_ns: int | None = None) -> None:
        """Record a typed event (gcs.events) on /gcs/events as ``gcs.events.to_json(event)``.
        log_time_ns: wall clock ns, default clock()."""
        if not isinstance(event, GcsEventBase):
            raise TypeError(f"record_event takes a gcs.events event, got {type(event).__name__}")
        self._put(("e", event, self._clock() if log_time_ns is None else log_time_ns))

    def update_metadata(self, metadata: JsonObject) -> None:
        """Add another "rdcdrc" metadata record (e.g. results at the end); call before close()."""
        self._put(("m", dict(metadata)))

    def _put(self, item: _Item) -> None:
        bg = self._bg
        if bg is None:
            self._dropped_early += 1
        else:
            bg.put(item)

    @property
    def dropped(self) -> int:
        """Items not recorded (queue full, recording stopped by an error, or closed)."""
        return self._dropped_early + (self._bg.dropped if self._bg is not None else 0)

    def stats(self) -> JsonObject:
        """messages (MCAP messages written), frames, bytes (file size so far), duration_s
        (log time from first to last message), dropped, queued, error, error_count."""
        core = self._core
        first = core.first_log_time_ns if core else None
        last = core.last_log_time_ns if core else None
        return {
            "messages": core.messages if core else 0,
            "frames": core.frames if core else 0,
            "bytes": core.good_offset if core else 0,
            "duration_s": (last - first) / 1e9 if first is not None and last is not None else 0.0,
            "last_log_time_ns": last,
            "dropped": self.dropped,
            "queued": self._bg.queued if self._bg is not None else 0,
            "error": self.error,
            "error_count": self.error_count,
        }

    @property
    def writer_thread(self) -> threading.Thread | None:
        """The writer thread (benchmarks read its CPU time), or None."""
        return self._bg.thread if self._bg is not None else None

    def close(self) -> None:
        """Write what is queued, the summary and the footer; stop the thread. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._bg is not None:
            self._bg.close()
        self._close_stream()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the writer thread -------------------------------------------------------------
    def _handle(self, item: _Item) -> None:
        core = self._core
        if core is None:  # pragma: no cover - the thread runs only with a core
            return
        kind = item[0]
        if kind == "f":
            _, direction, msg, buf, t = item
            if buf and core.write_wire(direction, buf, t):
                return
            frame, msg = self._decoder.decode_frame(buf, msg)
            core.write_frame(direction, frame, msg, t)
        elif kind == "e":
            core.write_gcs_event(item[1], item[2])
        else:
            core.write_metadata(item[1])

    def _idle(self) -> None:
        # only with nothing queued: frames still waiting may belong to the chunk's second (their
        # log time was read before the clock moved on), and sealing under them would split it.
        # The clock is read before the queue is looked at: read after, a frame queued (and the
        # clock moved on) in between would be left out of the chunk its second was sealed in
        bg = self._bg
        now_ns = self._clock()
        if self._core is not None and bg is not None and bg.queued == 0:
            self._core.end_chunk_if_stale(now_ns)

    # -- failure ---------------------------------------------------------------------
    def _fail(self, exc: OSError) -> None:
        self.error_count += 1
        if self._failed:
            return
        self._failed = True
        self.error = f"recording {self.path}: {exc.strerror or exc}"
        logger.error("%s; recording stopped", self.error)
        if self._core is not None:
            self._core.salvage()
        if self._on_error is not None:
            self._on_error(self.error)

    def _close_stream(self) -> None:
        stream, self._stream = self._stream, None
        if stream is None:
            return
        try:
            stream.close()
        except OSError as exc:
            logger.warning("recording %s: closing: %s", self.path, exc)
            self.error_count += 1
