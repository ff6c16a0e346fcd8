"""The GCS recording ``logs/gcs-<UTC time>.mcap`` (DESIGN section 4).

Channels:
- ``/mavlink/rx/<NAME>``, ``/mavlink/tx/<NAME>``: one per message type and direction,
  the decoded fields as JSON (message encoding "json"), with a jsonschema schema built
  from pymavlink's message definition (``mavlink_json_schema``).
- ``/mavlink/raw/rx``, ``/mavlink/raw/tx``: each frame's bytes exactly as on the wire
  (message encoding "mavlink", schema id 0), so a tlog can be rebuilt losslessly.
- ``/gcs/events``: link, failsafe and scenario events.
- metadata record(s) "rdcdrc": scenario, controller, parameters, version (the caller's).

Times (ns): log_time = wall clock when the frame was sent or received (the caller's
clock, since the Unix epoch); publish_time = the vehicle's time where the message
carries one (time_boot_ms * 1e6 or time_usec * 1e3), else log_time.

Chunks hold less than ``MAX_CHUNK_SPAN_NS`` (1 s) of log time (and at most
``CHUNK_BYTES``); after every chunk the file is flushed to the OS, so a SIGKILLed GCS
loses at most the chunk in progress (``gcs recover`` rebuilds the index).

``MavlinkLogWriter`` is the synchronous core (also used by the tlog import);
``Recorder`` wraps it with a queue and a writer thread for the live GCS.
"""

from __future__ import annotations

import functools
import logging
import os
import threading
import time
from collections import deque
from pathlib import Path
from typing import BinaryIO, Callable

import orjson
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer
from pymavlink.dialects.v20 import common as mavlink

from protocol.logschema import (
    EVENT_SCHEMA,
    EVENTS_TOPIC,
    MAVLINK_SCHEMA_PREFIX,
    MAX_CHUNK_SPAN_NS,
    MESSAGE_ENCODING,
    METADATA_NAME,
    RAW_ENCODING,
    RAW_RX_TOPIC,
    RAW_TX_TOPIC,
    SCHEMA_ENCODING,
    mavlink_topic,
    metadata_strings,
)

logger = logging.getLogger(__name__)

LIBRARY = f"rdcdrc-gcs-recorder/1; {LIBRARY_IDENTIFIER}"
CHUNK_BYTES = 4 * 1024 * 1024  #: uncompressed bytes before a chunk is ended regardless of time
MAX_QUEUE = 100_000  #: queued items (minutes of traffic) before record() counts drops
POLL_S = 0.05  #: writer thread's wake-up period (s)
SLICE = 4  #: items the writer thread encodes per slice (~100 us holding the GIL) ...
SLICE_PAUSE_S = 100e-6  #: ... then it pauses, so the streamer's thread gets the GIL (DESIGN section 5)
_MESSAGE_RECORD_OVERHEAD = 31  # bytes of an MCAP Message record besides its data
_UINT64_MAX = 2**64 - 1
_JSON_OPTS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS

_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
    "uint8_t_mavlink_version": (0, 2**8 - 1),
}


# --- decoded channels: schema and fields from pymavlink's definitions -------------

def is_decodable(msg) -> bool:
    """True for a message of a known type (not BAD_DATA / UNKNOWN_<id>)."""
    cls = type(msg)
    # Generated message classes define their own field tables; BAD_DATA and UNKNOWN_<id>
    # only inherit MAVLink_message's empty ones.
    return "fieldtypes" in vars(cls) and "array_lengths" in vars(cls) and bool(cls.fieldnames)


def _field_schema(ftype: str, length: int, unit: str, enum: str, display: str) -> dict:
    notes = []
    if unit:
        notes.append(f"unit {unit}")
    if enum:
        notes.append(f"{'bitmask' if display == 'bitmask' else 'enum'} {enum} (integer)")
    if ftype == "char":
        schema: dict = {"type": "string"}
        if length:
            schema["maxLength"] = length
            notes.append(f"char[{length}]")
    else:
        if ftype in ("float", "double"):
            item: dict = {"type": "number"}
            notes.append("NaN/inf written as null")
        else:
            lo, hi = _INT_RANGES.get(ftype, (None, None))
            item = {"type": "integer"}
            if lo is not None:
                item.update(minimum=lo, maximum=hi)
        notes.append(f"{ftype}[{length}]" if length else ftype)
        schema = {"type": "array", "items": item, "minItems": length, "maxItems": length} if length else item
    schema["description"] = "; ".join(notes)
    return schema


@functools.lru_cache(maxsize=None)
def _schema_for_class(cls) -> dict:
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


def mavlink_json_schema(msg_or_class) -> dict:
    """The jsonschema of a MAVLink message type's decoded fields (fieldnames order).

    Integers with their C range; float/double as number; char[n] as string;
    other arrays (uint8_t[n] included) as arrays of n numbers or integers; enum and
    bitmask fields as integers (their enum named in the description, with the unit).
    """
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    return _schema_for_class(cls)


@functools.lru_cache(maxsize=None)
def _char_fields(cls) -> frozenset:
    return frozenset(n for n, t in zip(cls.fieldnames, cls.fieldtypes) if t == "char")


def mavlink_fields(msg) -> dict:
    """The decoded fields of a message as JSON-ready values (fieldnames order)."""
    out = {}
    for name in msg.fieldnames:
        value = getattr(msg, name)
        if isinstance(value, (bytes, bytearray)):  # an encoded, not decoded, message
            if name in _char_fields(type(msg)):
                value = bytes(value).split(b"\0", 1)[0].decode("ascii", errors="replace")
            else:
                value = list(value)
        out[name] = value
    return out


def vehicle_time_ns(msg, default_ns: int) -> int:
    """The time the message carries (time_boot_ms * 1e6 or time_usec * 1e3, ns), else default_ns."""
    t = getattr(msg, "time_boot_ms", None)
    if isinstance(t, int) and not isinstance(t, bool):
        return t * 1_000_000
    t = getattr(msg, "time_usec", None)
    if isinstance(t, int) and not isinstance(t, bool) and 0 <= t * 1000 <= _UINT64_MAX:
        return t * 1000
    return default_ns


def _json_default(obj):
    if isinstance(obj, (bytes, bytearray)):
        return bytes(obj).decode("ascii", errors="replace")
    try:
        return float(obj)
    except (TypeError, ValueError):
        return str(obj)


def end_chunk(writer: Writer, stream: BinaryIO) -> None:
    """Close the MCAP chunk in progress and push everything to the OS (no fsync).

    mcap's Writer chunks by size only. mcap >= 1.2 has the public Writer.flush(), which
    does exactly this; for older versions this is the one place that calls the Writer's
    private (name-mangled) chunk finaliser.
    """
    flush = getattr(writer, "flush", None)
    if flush is not None:
        flush()
    else:
        writer._Writer__finalize_chunk()  # noqa: SLF001 - see docstring
        stream.flush()


# --- the synchronous core ------------------------------------------------------------

class MavlinkLogWriter:
    """Writes a GCS recording to an open binary stream; not thread-safe.

    Every method may raise OSError from the stream. Schemas and channels are registered
    on first use. ``end_chunk_if_older(now_ns)`` ends a chunk that has been open for
    MAX_CHUNK_SPAN_NS of log time even when no new message arrives.
    """

    def __init__(self, stream: BinaryIO, metadata: dict | None = None,
                 compression: CompressionType = CompressionType.ZSTD):
        self._stream = stream
        self._writer = Writer(stream, chunk_size=2 * CHUNK_BYTES, compression=compression)
        self._writer.start(profile="", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._raw = {
            "rx": self._writer.register_channel(RAW_RX_TOPIC, RAW_ENCODING, 0),
            "tx": self._writer.register_channel(RAW_TX_TOPIC, RAW_ENCODING, 0),
        }
        self._events = self._channel(EVENTS_TOPIC, EVENT_SCHEMA)
        self.messages = 0  #: MCAP messages written (decoded + raw + events)
        self.frames = 0  #: raw frames written
        self.first_log_time_ns: int | None = None
        self.last_log_time_ns: int | None = None
        self.good_offset = 0  #: file offset up to which everything is whole records
        self._chunk_bytes = 0
        self._chunk_min = 0
        self._chunk_max = 0
        if metadata is not None:
            self.write_metadata(metadata)
        self._sync()

    def _channel(self, topic: str, schema: dict) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            name = schema["title"]
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._schemas[name] = self._writer.register_schema(
                    name, SCHEMA_ENCODING, orjson.dumps(schema))
            cid = self._channels[topic] = self._writer.register_channel(topic, MESSAGE_ENCODING, sid)
        return cid

    def _add(self, channel_id: int, log_time: int, publish_time: int, data: bytes) -> None:
        if self._chunk_bytes:
            lo = min(self._chunk_min, log_time)
            hi = max(self._chunk_max, log_time)
            if hi - lo >= MAX_CHUNK_SPAN_NS or self._chunk_bytes >= CHUNK_BYTES:
                self.end_chunk()
                lo = hi = log_time
        else:
            lo = hi = log_time
        self._chunk_min, self._chunk_max = lo, hi
        self._writer.add_message(channel_id, log_time, data, publish_time)
        self._chunk_bytes += len(data) + _MESSAGE_RECORD_OVERHEAD
        self.messages += 1
        if self.first_log_time_ns is None:
            self.first_log_time_ns = log_time
        self.last_log_time_ns = log_time

    def write_frame(self, direction: str, frame: bytes | None, msg, log_time_ns: int) -> None:
        """One MAVLink frame. frame: its wire bytes (None: no raw record); msg: the
        message decoded from those bytes (None or BAD_DATA/UNKNOWN: no decoded record)."""
        publish = vehicle_time_ns(msg, log_time_ns) if msg is not None else log_time_ns
        if msg is not None and is_decodable(msg):
            cid = self._channel(mavlink_topic(direction, msg.msgname), mavlink_json_schema(msg))
            data = orjson.dumps(mavlink_fields(msg), default=_json_default, option=_JSON_OPTS)
            self._add(cid, log_time_ns, publish, data)
        if frame:
            self._add(self._raw[direction], log_time_ns, publish, bytes(frame))
            self.frames += 1

    def write_event(self, kind: str, text: str, data: dict | None, log_time_ns: int) -> None:
        """One /gcs/events message."""
        event: dict = {"kind": str(kind), "text": str(text)}
        if data is not None:
            event["data"] = data if isinstance(data, dict) else {"value": data}
        self._add(self._events, log_time_ns, log_time_ns,
                  orjson.dumps(event, default=_json_default, option=_JSON_OPTS))

    def write_metadata(self, metadata: dict) -> None:
        """A metadata record "rdcdrc" (values as strings; later records override earlier keys)."""
        self._writer.add_metadata(METADATA_NAME, metadata_strings(metadata))

    def end_chunk(self) -> None:
        """End the chunk in progress and flush the file to the OS."""
        end_chunk(self._writer, self._stream)
        self._chunk_bytes = 0
        self._sync()

    def end_chunk_if_older(self, now_ns: int) -> None:
        """End the chunk in progress if its first message is MAX_CHUNK_SPAN_NS older than now_ns."""
        if self._chunk_bytes and now_ns - self._chunk_min >= MAX_CHUNK_SPAN_NS:
            self.end_chunk()

    def finish(self) -> None:
        """Write the last chunk, the summary (indexes, statistics) and the footer."""
        self._writer.finish()
        self._stream.flush()
        self._chunk_bytes = 0
        self._sync()

    def _sync(self) -> None:
        self._stream.flush()
        self.good_offset = self._stream.tell()


# --- the live recorder -----------------------------------------------------------------

class Recorder:
    """Records a GCS session without ever blocking or raising into the caller.

    path: the .mcap file to create (its folder must exist). metadata: scenario,
    controller, parameters, version... (values become strings). clock: wall clock in ns
    since the Unix epoch, used when the caller gives no log time and for ending idle
    chunks. on_error: called once with the error text when writing fails (from the
    writer thread, or from the constructor). opener: how the file is opened (tests).

    record() and record_event() are thread-safe: they stamp the time and append to a
    deque; the writer thread encodes and writes. Past ``max_queue`` queued items they
    count a drop instead. On a write error (full disk, unwritable folder) recording stops,
    ``error`` holds the text, the file is cut back to its last whole chunk (recoverable
    with gcs recover), and the caller goes on.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: dict,
        clock: Callable[[], int] = time.time_ns,
        *,
        on_error: Callable[[str], None] | None = None,
        opener: Callable[[Path], BinaryIO] | None = None,
        max_queue: int = MAX_QUEUE,
    ):
        self.path = Path(path)
        self.error: str | None = None
        self.error_count = 0
        self.dropped = 0
        self._clock = clock
        self._on_error = on_error
        self._max_queue = max_queue
        self._queue: deque = deque()
        self._drop_lock = threading.Lock()
        self._stop = threading.Event()
        self._failed = False
        self._closed = False
        self._core: MavlinkLogWriter | None = None
        self._stream: BinaryIO | None = None
        self._thread: threading.Thread | None = None
        self._decoder = mavlink.MAVLink(None)  # writer thread only: decodes frames from their bytes
        self._decoder.robust_parsing = True
        try:
            self._stream = (opener or (lambda p: open(p, "wb")))(self.path)
            self._core = MavlinkLogWriter(self._stream, metadata)
        except OSError as exc:
            self._fail(exc)
            return
        self._thread = threading.Thread(target=self._run, name="gcs-recorder", daemon=True)
        self._thread.start()

    # -- the callers' side ----------------------------------------------------------
    def record(self, direction: str, msg, log_time_ns: int | None = None) -> None:
        """Record one sent ('tx') or received ('rx') pymavlink message, packed or parsed
        (its get_msgbuf() holds the frame). log_time_ns: wall clock ns, default clock()."""
        if direction != "rx" and direction != "tx":
            raise ValueError(f"direction must be 'rx' or 'tx', got {direction!r}")
        self._put(("f", direction, msg, self._clock() if log_time_ns is None else log_time_ns))

    def record_event(self, kind: str, text: str, data: dict | None = None,
                     log_time_ns: int | None = None) -> None:
        """Record a /gcs/events message (kind e.g. 'link', 'failsafe', 'scenario')."""
        self._put(("e", kind, text, data, self._clock() if log_time_ns is None else log_time_ns))

    def update_metadata(self, metadata: dict) -> None:
        """Add another "rdcdrc" metadata record (e.g. results at the end); call before close()."""
        self._put(("m", dict(metadata)))

    def _put(self, item: tuple) -> None:
        if self._failed or self._closed or len(self._queue) >= self._max_queue:
            with self._drop_lock:
                self.dropped += 1
            return
        self._queue.append(item)

    def stats(self) -> dict:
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
            "queued": len(self._queue),
            "error": self.error,
            "error_count": self.error_count,
        }

    def close(self) -> None:
        """Write what is queued, the summary and the footer; stop the thread. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self._close_stream()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the writer thread -------------------------------------------------------------
    def _run(self) -> None:
        core = self._core
        try:
            while True:
                stopping = self._stop.wait(POLL_S)
                self._drain(core)
                core.end_chunk_if_older(self._clock())
                if stopping:
                    break
            self._drain(core)
            core.finish()
        except OSError as exc:
            self._fail(exc)

    def _drain(self, core: MavlinkLogWriter) -> None:
        q = self._queue
        pop = q.popleft
        for i in range(len(q)):
            item = pop()
            kind = item[0]
            if kind == "f":
                _, direction, msg, t = item
                frame = msg.get_msgbuf()
                if frame:
                    msg = self._wire_decode(frame, msg)
                core.write_frame(direction, frame, msg, t)
            elif kind == "e":
                core.write_event(item[1], item[2], item[3], item[4])
            else:
                core.write_metadata(item[1])
            if i % SLICE == SLICE - 1:
                # A real pause, not sleep(0): a waiting thread needs time to take the GIL,
                # or it waits for the 5 ms switch interval.
                time.sleep(SLICE_PAUSE_S)

    def _wire_decode(self, frame, msg):
        """The message as its bytes say: a sent message's fields float32-rounded as the
        receiver sees them, and exactly what a tlog import decodes. msg itself if the bytes
        do not decode (then the raw frame is still kept)."""
        try:
            return self._decoder.decode(bytearray(frame))
        except mavlink.MAVError:
            return msg

    # -- failure ---------------------------------------------------------------------
    def _fail(self, exc: OSError) -> None:
        self.error_count += 1
        if self._failed:
            return
        self._failed = True
        self.error = f"recording {self.path}: {exc.strerror or exc}"
        logger.error("%s; recording stopped", self.error)
        self._queue.clear()
        self._close_stream()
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
        if self._failed and self._core is not None:
            # Cut the half-written chunk so the file is whole records (gcs recover indexes it).
            try:
                os.truncate(self.path, self._core.good_offset)
            except OSError as exc:
                logger.warning("recording %s: could not cut the partial chunk: %s", self.path, exc)
