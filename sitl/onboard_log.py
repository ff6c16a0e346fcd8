"""The onboard log ``logs/sitl-<UTC time>.mcap`` (DESIGN section 4).

Channels: ``/fc/control`` and ``/fc/truth`` once per 1 ms tick, ``/fc/loop`` once a
second, JSON messages with the jsonschema schemas of protocol/logschema.py; log_time =
publish_time = vehicle time t_ns (ns since boot). A metadata record "rdcdrc" holds the
caller's dict (values as strings).

Two modes:
- ``background=True`` (live SITL): ``append`` only puts the record on a deque (well under
  a microsecond); a writer thread encodes with orjson and writes chunks. It yields the GIL
  between small slices so the 1 kHz loop's thread is not held back (DESIGN section 5).
- ``background=False`` (offline runner): ``append`` encodes and writes in the caller.

The file is written by a small chunk writer of our own rather than mcap.writer.Writer:
at 2000 messages per second of vehicle time the library's per-message Python cost and
its fixed zstd level 3 took about 1.1 s per 60 s run; this writer packs message records
with one struct call and compresses chunks at zstd level 1 (smaller and faster on this
data), about 0.5 s. Every record except Message is serialised by mcap.records itself.

Chunks cover whole seconds of vehicle time ([k s, k+1 s)) or 8 MiB, whichever is
first, so the same records give the same bytes whichever mode wrote them, and a killed
SITL loses at most the chunk in progress (about 1 s). Write errors (OSError: full disk,
unwritable folder) are caught, counted, reported through ``error``/``on_error``, and
never raised into the caller; the file is then cut back to its last whole chunk and
closed with a summary when the disk allows it (else it stays recoverable with
``gcs recover``).
"""

from __future__ import annotations

import datetime as dt
import logging
import operator
import struct
import threading
import time
import zlib
from collections import deque
from pathlib import Path
from typing import BinaryIO, Callable

import orjson
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from protocol.logschema import (
    CONTROL_SCHEMA,
    LOOP_SCHEMA,
    MAX_CHUNK_SPAN_NS,
    MESSAGE_ENCODING,
    METADATA_NAME,
    SCHEMA_ENCODING,
    TOPIC_CONTROL,
    TOPIC_LOOP,
    TOPIC_TRUTH,
    TRUTH_SCHEMA,
    metadata_strings,
)
from sitl.records import TickRecord

try:
    import zstandard
except ImportError:  # mcap depends on zstandard; without it chunks stay uncompressed
    zstandard = None

logger = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
LIBRARY = "rdcdrc-onboard-log/1"
MAX_CHUNK_BYTES = 8 * 1024 * 1024  #: uncompressed chunk size limit (1 s is ~1.3 MB)
ZSTD_LEVEL = 1
POLL_S = 0.05  #: background writer's wake-up period (s)
SLICE = 16  #: background writer: items encoded per slice (~70 us holding the GIL)
SLICE_PAUSE_S = 100e-6  #: ... and the pause after each slice, in which the 1 kHz thread takes the GIL
MAX_QUEUE = 120_000  #: queued items (2 min of ticks) before append counts drops

CH_CONTROL, CH_TRUTH, CH_LOOP = 1, 2, 3
_CHANNELS = (
    (CH_CONTROL, TOPIC_CONTROL, CONTROL_SCHEMA),
    (CH_TRUTH, TOPIC_TRUTH, TRUTH_SCHEMA),
    (CH_LOOP, TOPIC_LOOP, LOOP_SCHEMA),
)
# Message record: opcode, record length, channel id, sequence, log_time, publish_time.
_MSG_HEAD = struct.Struct("<BQHIQQ")
_MSG_OVERHEAD = _MSG_HEAD.size  # 31 bytes before the data
_FOOTER_PREFIX = struct.Struct("<BQQQ")
_CHUNK_HEAD = struct.Struct("<BQQQQII")  # opcode, length, start, end, uncompressed size, crc, len(compression)
_JSON_OPTS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def default_log_path(folder: str | Path, prefix: str, now_utc: dt.datetime) -> Path:
    """``<folder>/<prefix>-<YYYYmmddTHHMMSSZ>.mcap``; ``-1``, ``-2``... added if it exists.

    now_utc: an aware datetime (converted to UTC) or a naive one taken as UTC.
    """
    if now_utc.tzinfo is not None:
        now_utc = now_utc.astimezone(dt.timezone.utc)
    stamp = now_utc.strftime("%Y%m%dT%H%M%SZ")
    folder = Path(folder)
    path = folder / f"{prefix}-{stamp}.mcap"
    n = 1
    while path.exists():
        path = folder / f"{prefix}-{stamp}-{n}.mcap"
        n += 1
    return path


def _json_default(obj):
    """orjson fallback: numbers that orjson does not know (e.g. Decimal) as float, else str."""
    try:
        return float(obj)
    except (TypeError, ValueError):
        return str(obj)


def message_index_bytes(channel_id: int, flat: list[int]) -> bytes:
    """A MessageIndex record (same bytes as mcap.records.MessageIndex.write) from a flat
    list [log_time, offset, log_time, offset, ...]; one struct call instead of two per entry."""
    n = len(flat)
    return struct.pack(f"<BQHI{n}Q", Opcode.MESSAGE_INDEX, 6 + 8 * n, channel_id, 8 * n, *flat)


def chunk_header_bytes(start_ns: int, end_ns: int, uncompressed_size: int, crc: int, compression: str,
                       data_len: int) -> bytes:
    """The bytes of a Chunk record before its data (as mcap.records.Chunk.write lays them out)."""
    comp = compression.encode()
    body_len = 8 + 8 + 8 + 4 + 4 + len(comp) + 8 + data_len
    return (_CHUNK_HEAD.pack(Opcode.CHUNK, body_len, start_ns, end_ns, uncompressed_size, crc, len(comp))
            + comp + struct.pack("<Q", data_len))


def _record_bytes(*records) -> bytes:
    builder = RecordBuilder()
    for rec in records:
        rec.write(builder)
    return builder.end()


class _ChunkFile:
    """A minimal chunked, indexed MCAP writer for a fixed set of JSON channels.

    Offsets and counts are tracked here; every method may raise OSError from the
    stream, after which only ``salvage`` may be called.
    """

    def __init__(self, stream: BinaryIO, metadata: dict[str, str]):
        self._f = stream
        self.pos = 0  #: bytes handed to the stream
        self.good_pos = 0  #: end of the last complete group of records
        self._schemas = [
            Schema(id=cid, name=schema.get("title", topic), encoding=SCHEMA_ENCODING,
                   data=orjson.dumps(schema))
            for cid, topic, schema in _CHANNELS
        ]
        self._channels = [
            Channel(id=cid, topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=cid, metadata={})
            for cid, topic, _ in _CHANNELS
        ]
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self.counts = {cid: 0 for cid, _, _ in _CHANNELS}  #: messages in the chunks written
        self.start_time = 0
        self.end_time = 0
        self._cctx = zstandard.ZstdCompressor(level=ZSTD_LEVEL) if zstandard is not None else None
        self._reset_chunk()
        self._write(MCAP_MAGIC + _record_bytes(Header(profile="", library=LIBRARY),
                                               *self._schemas, *self._channels))
        self.good_pos = self.pos
        meta = Metadata(name=METADATA_NAME, metadata=metadata)
        data = _record_bytes(meta)
        offset = self.pos
        self._write(data)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(data), name=METADATA_NAME))
        self.good_pos = self.pos

    # -- chunk in progress --------------------------------------------------
    def _reset_chunk(self) -> None:
        self.buf = bytearray()  #: the chunk's uncompressed records (appending is cheaper than a join)
        self.index: dict[int, list[int]] = {}  #: channel id -> [log_time, offset, ...]
        self.chunk_start = -1
        self.chunk_end = -1

    @property
    def chunk_count(self) -> int:
        """Chunks written so far."""
        return len(self._chunk_indexes)

    @property
    def offset(self) -> int:
        """Uncompressed bytes in the chunk in progress."""
        return len(self.buf)

    def add(self, channel_id: int, t_ns: int, data: bytes) -> None:
        """Append one message (log_time = publish_time = t_ns) to the chunk in progress."""
        if self.chunk_start < 0 or t_ns < self.chunk_start:
            self.chunk_start = t_ns
        if t_ns > self.chunk_end:
            self.chunk_end = t_ns
        buf = self.buf
        idx = self.index.get(channel_id)
        if idx is None:
            idx = self.index[channel_id] = []
        idx.append(t_ns)
        idx.append(len(buf))
        buf += _MSG_HEAD.pack(Opcode.MESSAGE, 22 + len(data), channel_id, 0, t_ns, t_ns)
        buf += data

    def end_chunk(self) -> None:
        """Compress the chunk in progress and write it with its message indexes (no-op if empty).

        The large buffers are never copied while holding the GIL: zstd and crc32 release
        it, and the chunk's header, data and indexes go to the stream as separate writes.
        """
        raw = self.buf
        if not raw:
            return
        sealed = (raw, self.index, self.chunk_start, self.chunk_end)
        self._reset_chunk()
        self._write_chunk(sealed, self._compress(raw))

    def _compress(self, raw: bytearray) -> tuple[str, bytes, int]:
        crc = zlib.crc32(raw)
        if self._cctx is not None:
            return "zstd", self._cctx.compress(raw), crc
        return "", bytes(raw), crc

    def _write_chunk(self, sealed: tuple, compressed: tuple[str, bytes, int]) -> None:
        raw, index, start, end = sealed
        compression, data, crc = compressed
        head = chunk_header_bytes(start, end, len(raw), crc, compression, len(data))
        chunk_offset = self.pos
        chunk_len = len(head) + len(data)
        index_offsets: dict[int, int] = {}
        index_parts = []
        at = chunk_offset + chunk_len
        for cid in sorted(index):
            index_offsets[cid] = at
            part = message_index_bytes(cid, index[cid])
            index_parts.append(part)
            at += len(part)
        index_bytes = b"".join(index_parts)
        self._write(head, flush=False)
        self._write(data, flush=False)
        self._write(index_bytes)
        for cid, flat in index.items():
            self.counts[cid] += len(flat) // 2
        if not self._chunk_indexes:
            self.start_time = start
        self.start_time = min(self.start_time, start)
        self.end_time = max(self.end_time, end)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end,
            chunk_start_offset=chunk_offset, chunk_length=chunk_len,
            message_index_offsets=index_offsets, message_index_length=len(index_bytes),
            compression=compression, compressed_size=len(data), uncompressed_size=len(raw)))
        self.good_pos = self.pos

    # -- end of file ----------------------------------------------------------
    def finish(self) -> None:
        """Write the chunk in progress, DataEnd, the summary and the footer."""
        self.end_chunk()
        self.write_summary()

    def write_summary(self) -> None:
        data_end = _record_bytes(DataEnd(data_section_crc=0))
        summary_start = self.pos + len(data_end)
        stats = Statistics(
            message_count=sum(self.counts.values()), schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self.start_time, message_end_time=self.end_time,
            channel_message_counts={cid: n for cid, n in self.counts.items() if n})
        groups = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [stats]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        builder = RecordBuilder()
        offsets = []
        for opcode, records in groups:
            start = builder.count
            for rec in records:
                rec.write(builder)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=builder.count - start))
        summary_offset_start = summary_start + builder.count
        for off in offsets:
            off.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(_FOOTER_PREFIX.pack(Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        footer = _record_bytes(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                      summary_crc=crc))
        self._write(data_end + summary + footer + MCAP_MAGIC)
        self.good_pos = self.pos

    def salvage(self) -> bool:
        """After a failed write: cut the file back to its last whole chunk and try to
        close it with a summary; if even that fails, leave the clean prefix (recoverable).
        Returns True when the file ended up complete and indexed."""
        self._reset_chunk()
        try:
            self._f.truncate(self.good_pos)
            self._f.seek(self.good_pos)
            self.pos = self.good_pos
            self.write_summary()
            return True
        except OSError as exc:
            logger.warning("onboard log: could not close the file after a write error: %s", exc)
            try:
                self._f.truncate(self.good_pos)
            except OSError:
                pass  # nothing more can be done; the prefix before good_pos is intact
            return False

    def _write(self, data: bytes, flush: bool = True) -> None:
        view = memoryview(data)
        while view:
            n = self._f.write(view)
            if n is None:  # non-blocking stream with no room: treat as a failed write
                raise BlockingIOError("stream would block")
            self.pos += n
            view = view[n:]
        if flush and hasattr(self._f, "flush"):
            self._f.flush()


class OnboardLog:
    """The 1 kHz onboard log (see the module docstring).

    path: the .mcap file to create (its folder must exist). metadata: written as the
    "rdcdrc" metadata record, values converted to strings. background: True for the live
    loop (writer thread), False for the offline runner (synchronous). on_error: called
    with the error text on the first write failure (from the writer thread in background
    mode). opener: how the file is opened (tests); default ``open(path, "wb", buffering=0)``.

    Attributes: path, error (str or None), error_count, dropped (ticks not logged
    because the queue was full or logging had stopped).
    """

    def __init__(
        self,
        path: str | Path,
        metadata: dict,
        *,
        background: bool = True,
        on_error: Callable[[str], None] | None = None,
        opener: Callable[[Path], BinaryIO] | None = None,
    ):
        self.path = Path(path)
        self.error: str | None = None
        self.error_count = 0
        self.dropped = 0
        self.ticks = 0
        self.background = background
        self._on_error = on_error
        self._failed = False
        self._closed = False
        self._queue: deque = deque()
        self._last_t = 0
        self._file: _ChunkFile | None = None
        self._stream: BinaryIO | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._dumps = orjson.dumps
        try:
            self._stream = (opener or (lambda p: open(p, "wb", buffering=0)))(self.path)
            self._file = _ChunkFile(self._stream, metadata_strings(metadata))
        except OSError as exc:
            self._fail(exc)
            return
        if background:
            self._thread = threading.Thread(target=self._run, name="onboard-log", daemon=True)
            self._thread.start()

    # -- the caller's side ----------------------------------------------------
    def append(self, record: TickRecord) -> None:
        """Log one tick (both /fc/control and /fc/truth). Never raises on write errors."""
        if self._failed or self._closed:
            self.dropped += 1
            return
        if not self.background:
            self._encode(record)
            return
        q = self._queue
        if len(q) < MAX_QUEUE:
            q.append(record)
        else:
            self.dropped += 1

    def append_loop(self, stats: dict) -> None:
        """Log the loop's timing statistics (/fc/loop, LOOP_SCHEMA fields; t_ns = vehicle
        time in ns, else the last tick's time). Call once a second."""
        if self._failed or self._closed:
            return
        item = dict(stats)
        if not self.background:
            self._encode(item)
        elif len(self._queue) < MAX_QUEUE:
            self._queue.append(item)

    def close(self) -> None:
        """Write everything still queued, the summary and the footer; close the file."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
        if not self._failed and self._file is not None:
            try:
                self._drain(0)
                self._file.finish()
            except OSError as exc:
                self._fail(exc)
        self._close_stream()

    def stats(self) -> dict:
        """ticks logged, messages and chunks written, bytes in the file, dropped ticks,
        queued items, error count and text."""
        f = self._file
        return {
            "ticks": self.ticks,
            "messages": sum(f.counts.values()) if f else 0,
            "chunks": f.chunk_count if f else 0,
            "bytes": f.pos if f else 0,
            "dropped": self.dropped,
            "queued": len(self._queue),
            "error_count": self.error_count,
            "error": self.error,
        }

    def __enter__(self) -> "OnboardLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the writer's side ----------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            self._stop.wait(POLL_S)
            if self._failed:
                return
            try:
                self._drain(SLICE)
            except OSError as exc:
                self._fail(exc)
                return

    def _drain(self, slice_len: int) -> None:
        q = self._queue
        pop = q.popleft
        encode = self._encode_unguarded
        for i in range(len(q)):
            encode(pop())
            if slice_len and i % slice_len == slice_len - 1:
                # A real pause, not sleep(0): a waiting thread needs time to take the GIL,
                # or it waits for the 5 ms switch interval (DESIGN section 5).
                time.sleep(SLICE_PAUSE_S)

    def _encode(self, item) -> None:
        try:
            self._encode_unguarded(item)
        except OSError as exc:
            self._fail(exc)

    def _encode_unguarded(self, item) -> None:
        f = self._file
        if type(item) is dict:
            try:
                t = operator.index(item.get("t_ns"))  # int or numpy integer
            except TypeError:
                t = -1
            if t < 0:
                t = self._last_t
            item["t_ns"] = t
            self._roll_chunk(f, t)
            f.add(CH_LOOP, t, self._dumps(item, default=_json_default, option=_JSON_OPTS))
            return
        t = item.t_ns
        self._roll_chunk(f, t)
        dumps = self._dumps
        f.add(CH_CONTROL, t, dumps(item.control_fields(), default=_json_default, option=_JSON_OPTS))
        f.add(CH_TRUTH, t, dumps(item.truth_fields(), default=_json_default, option=_JSON_OPTS))
        self._last_t = t
        self.ticks += 1

    @staticmethod
    def _roll_chunk(f: _ChunkFile, t: int) -> None:
        """End the chunk in progress when t leaves its whole second of vehicle time or it
        is full; depends on the records only, so both modes give the same bytes."""
        if f.buf and (t // MAX_CHUNK_SPAN_NS != f.chunk_start // MAX_CHUNK_SPAN_NS
                        or t < f.chunk_start or f.offset >= MAX_CHUNK_BYTES):
            f.end_chunk()

    def _fail(self, exc: OSError) -> None:
        self.error_count += 1
        if self._failed:
            return
        self._failed = True
        self.error = f"onboard log {self.path}: {exc.strerror or exc}"
        logger.error("%s; logging stopped", self.error)
        self._queue.clear()
        if self._file is not None:
            self._file.salvage()
        if self._on_error is not None:
            self._on_error(self.error)

    def _close_stream(self) -> None:
        if self._stream is not None:
            try:
                self._stream.close()
            except OSError as exc:
                self._fail(exc)
            self._stream = None
