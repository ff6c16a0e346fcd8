"""The one MCAP writing path: ``McapWriter`` (synchronous, not thread-safe) and
``BackgroundWriter`` (the one writer thread), used by the GCS recorder, the onboard log,
the tlog import and recovery (docs/architecture.md, "The logs").

``McapWriter`` writes JSON channels (message encoding "json", a jsonschema schema) and
schemaless raw channels (schema id 0, e.g. MAVLink frames), metadata and attachments.
Every record except Message and MessageIndex is serialised by mcap.records itself
(public API); a Message is packed with one struct call and a chunk is compressed at
zstd level 1, because at 2000 messages per second the library's Writer cost about twice
as much per 60 s onboard log (its per-message Python and fixed zstd level 3).

Chunks: a chunk holds the messages of one whole second of log time
([k s, (k+1) s), ``chunk_span_ns``) or ``chunk_bytes`` uncompressed, whichever comes
first; a message stamped a little earlier (the previous second: threads racing to stamp
wall time) joins the chunk in progress, one from further back starts a new one. So the same
messages give the same bytes however they were written, and a reader seeks to a time by
the chunk index. Each chunk goes to the stream as soon as it is sealed (written to the
OS, no fsync), with its message indexes: a killed writer loses at most the chunk in
progress (about 1 s); ``end_chunk_if_stale(now_ns)`` seals a chunk when the clock has
left its second even if no message comes. Schema, channel, metadata and attachment
records go to the stream when they are added, outside chunks.

Errors: every method may raise OSError from the stream (full disk, ENOSPC). ``salvage()``
then cuts the file back to its last whole record and tries to close it with a summary;
if even that fails the clean prefix stays, readable by ``gcs recover``.
"""

from __future__ import annotations

import datetime as dt
import functools
import logging
import os
import struct
import threading
import time
import zlib
from collections import deque
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any, BinaryIO, Generic, TypeVar

import orjson
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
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

from protocol.logschema import MAX_CHUNK_SPAN_NS, MESSAGE_ENCODING, SCHEMA_ENCODING

logger = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
ZSTD_LEVEL = 1
MAX_CHUNK_BYTES = 8 * 1024 * 1024  #: uncompressed bytes before a chunk is sealed whatever its time
JSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS

# Message record: opcode, record length, channel id, sequence, log_time, publish_time.
_MSG_HEAD = struct.Struct("<BQHIQQ")
MESSAGE_RECORD_OVERHEAD = _MSG_HEAD.size  #: 31 bytes of a Message record besides its data
_FOOTER_PREFIX = struct.Struct("<BQQQ")
_CHUNK_HEAD = struct.Struct("<BQQQQII")  # opcode, length, start, end, uncompressed size, crc, len(compression)


def default_log_path(folder: str | Path, prefix: str, now_utc: dt.datetime,
                     taken: Collection[Path] = ()) -> Path:
    """``<folder>/<prefix>-<YYYYmmddTHHMMSSZ>.mcap``; ``-1``, ``-2``... added if it exists or
    is in `taken` (paths already given to logs not yet opened, such as flights about to fly
    side by side).

    now_utc: an aware datetime (converted to UTC) or a naive one taken as UTC.
    """
    if now_utc.tzinfo is not None:
        now_utc = now_utc.astimezone(dt.UTC)
    stamp = now_utc.strftime("%Y%m%dT%H%M%SZ")
    folder = Path(folder)
    path = folder / f"{prefix}-{stamp}.mcap"
    n = 1
    while path.exists() or path in taken:
        path = folder / f"{prefix}-{stamp}-{n}.mcap"
        n += 1
    return path


def claim_log_path(folder: str | Path, prefix: str, now_utc: dt.datetime) -> Path:
    """default_log_path, the file created empty at once (O_EXCL): processes starting in the same
    second (embedded SITLs flying side by side) each get their own name. A folder where nothing can
    be created: the path unclaimed, for the log's own open to report."""
    taken: set[Path] = set()
    while True:
        path = default_log_path(folder, prefix, now_utc, taken)
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            taken.add(path)
            continue
        except OSError:
            pass  # the log's own open says what is wrong
        return path


def json_default(obj: Any) -> Any:
    """orjson fallback: bytes as ASCII text, other numbers (e.g. Decimal) as float, else str."""
    if isinstance(obj, (bytes, bytearray)):
        return bytes(obj).decode("ascii", errors="replace")
    try:
        return float(obj)
    except (TypeError, ValueError):
        return str(obj)


def json_bytes(obj: Any) -> bytes:
    """A message's JSON bytes (orjson; numpy values allowed; NaN/inf become null)."""
    return orjson.dumps(obj, default=json_default, option=JSON_OPTIONS)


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


def record_bytes(*records: Any) -> bytes:
    """mcap.records objects serialised by the library (each record's own write())."""
    builder = RecordBuilder()
    for rec in records:
        rec.write(builder)
    return builder.end()


class SerialisedRecords:
    """Summary records kept as their bytes, serialised when appended: a long log keeps one
    ChunkIndex per chunk (about 1 kB as objects with ~30 channels, ~0.4 kB as bytes), so its
    writer's memory grows that much less (docs/architecture.md, "Endurance")."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._n = 0

    def append(self, record: Any) -> None:
        self._buf += record_bytes(record)
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def write(self, builder: RecordBuilder) -> None:
        """All of them into a summary being built (the same bytes as each record's write())."""
        builder.write(self._buf)


class McapWriter:
    """A chunked, indexed MCAP file on an open binary stream (see the module docstring).

    stream: needs write(); truncate() and seek() for salvage(); flush() is called if it
    has one. library: the Header's library string. compression: "zstd" or "" (none).

    seal_in_thread: for a caller that encodes in its own (busy) thread, e.g. the offline
    runner: compressing and writing a sealed chunk, and every write after it, go to a
    BackgroundWriter in file order, so zstd (which releases the GIL) runs on the other
    core. The bytes are the same; a write error is raised by the next call that writes
    (add when it seals a chunk, end_chunk, register_*, add_metadata, finish), and
    finish() and salvage() wait for the thread.
    """

    def __init__(self, stream: BinaryIO, *, library: str, profile: str = "", compression: str = "zstd",
                 chunk_span_ns: int = MAX_CHUNK_SPAN_NS, chunk_bytes: int = MAX_CHUNK_BYTES,
                 seal_in_thread: bool = False):
        if compression not in ("zstd", ""):
            raise ValueError(f"compression must be 'zstd' or '', got {compression!r}")
        self._f = stream
        self._flush = getattr(stream, "flush", None)
        self._span = int(chunk_span_ns)
        self._chunk_bytes = int(chunk_bytes)
        self._cctx = zstandard.ZstdCompressor(level=ZSTD_LEVEL) if compression == "zstd" else None
        self.pos = 0  #: bytes handed to the stream
        self.good_pos = 0  #: end of the last whole record (what salvage() keeps)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._schema_ids: dict[tuple[str, str, bytes], int] = {}
        self._topic_ids: dict[str, int] = {}
        self._chunk_indexes = SerialisedRecords()
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._counts: dict[int, int] = {}  #: channel id -> messages in sealed chunks
        self.start_time = 0  #: log time of the first message in a sealed chunk (ns)
        self.end_time = 0  #: ... of the last
        self.finished = False
        self._reset_chunk()
        self._write(MCAP_MAGIC + record_bytes(Header(profile=profile, library=library)))
        self._sealer: BackgroundWriter[Callable[[], None]] | None = None
        self._sealer_error: OSError | None = None
        if seal_in_thread:
            self._sealer = BackgroundWriter("mcap-sealer", _call, on_finish=_nothing, on_error=self._sealer_failed,
                                            max_queue=1 << 30, slice_len=1 << 30, poll_s=None, wake_on_put=True)

    def _run(self, job: Callable[[], None]) -> None:
        """Do a write now, or queue it for the sealer thread (raising its error, if any)."""
        sealer = self._sealer
        if sealer is None:
            job()
            return
        if self._sealer_error is not None:
            raise self._sealer_error
        sealer.put(job)

    def _sealer_failed(self, exc: OSError) -> None:
        self._sealer_error = exc

    def _stop_sealer(self) -> None:
        """Wait for the sealer thread to write what it has (no-op without one)."""
        if self._sealer is not None:
            self._sealer.close()
            self._sealer = None
            if self._sealer_error is not None:
                raise self._sealer_error

    # -- registration -------------------------------------------------------------
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A Schema record (written now); the same name, encoding and data give the same id."""
        key = (name, encoding, bytes(data))
        sid = self._schema_ids.get(key)
        if sid is None:
            sid = self._schema_ids[key] = len(self._schemas) + 1
            rec = Schema(id=sid, name=name, encoding=encoding, data=bytes(data))
            self._schemas.append(rec)
            self._run(functools.partial(self._write, record_bytes(rec)))
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        """A Channel record (written now); returns its id (ids count from 1)."""
        cid = len(self._channels) + 1
        rec = Channel(id=cid, topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                      metadata=dict(metadata or {}))
        self._channels.append(rec)
        self._topic_ids.setdefault(topic, cid)
        self._run(functools.partial(self._write, record_bytes(rec)))
        return cid

    def json_channel(self, topic: str, schema: dict) -> int:
        """The id of topic's JSON channel, registered (with its jsonschema) on first use;
        the schema's name is its "title"."""
        cid = self._topic_ids.get(topic)
        if cid is None:
            sid = self.register_schema(str(schema.get("title", topic)), SCHEMA_ENCODING, orjson.dumps(schema))
            cid = self.register_channel(topic, MESSAGE_ENCODING, sid)
        return cid

    def raw_channel(self, topic: str, message_encoding: str) -> int:
        """The id of topic's schemaless channel (schema id 0), registered on first use."""
        cid = self._topic_ids.get(topic)
        if cid is None:
            cid = self.register_channel(topic, message_encoding, 0)
        return cid

    # -- records outside chunks ----------------------------------------------------
    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        """A Metadata record (str -> str), written now, indexed in the summary."""
        data = record_bytes(Metadata(name=name, metadata=dict(metadata)))

        def write() -> None:
            offset = self.pos
            self._write(data)
            self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(data), name=name))

        self._run(write)

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        """An Attachment record, written now, indexed in the summary."""
        rec = record_bytes(Attachment(create_time=create_time, log_time=log_time, name=name,
                                      media_type=media_type, data=bytes(data)))

        def write() -> None:
            offset = self.pos
            self._write(rec)
            self._attachment_indexes.append(AttachmentIndex(
                offset=offset, length=len(rec), create_time=create_time, log_time=log_time, data_size=len(data),
                name=name, media_type=media_type))

        self._run(write)

    # -- messages -------------------------------------------------------------------
    def _reset_chunk(self) -> None:
        self._buf = bytearray()  #: the chunk's uncompressed records (appending is cheaper than a join)
        self._index: dict[int, list[int]] = {}  #: channel id -> [log_time, offset, ...]
        self._key = -1  #: the chunk's second: log_time // chunk_span_ns
        self._start = 0
        self._end = 0

    def add(self, channel_id: int, log_time: int, publish_time: int, data: bytes, sequence: int = 0) -> None:
        """One message into the chunk in progress (sealing the previous one when log_time
        enters a later second or the chunk is full)."""
        buf = self._buf
        if buf:
            key = log_time // self._span
            if key > self._key or key < self._key - 1 or len(buf) >= self._chunk_bytes:
                self.end_chunk()
                buf = self._buf
                self._key = key
                self._start = self._end = log_time
            elif log_time < self._start:
                self._start = log_time
            elif log_time > self._end:
                self._end = log_time
        else:
            self._key = log_time // self._span
            self._start = self._end = log_time
        idx = self._index.get(channel_id)
        if idx is None:
            idx = self._index[channel_id] = []
        idx.append(log_time)
        idx.append(len(buf))
        buf += _MSG_HEAD.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
        buf += data

    def add_pair(self, cid_a: int, data_a: bytes, cid_b: int, data_b: bytes, log_time: int,
                 publish_time: int | None = None) -> None:
        """Two messages of one log_time and publish_time (None: log_time; sequence 0) on two other
        channels: the same bytes as add(cid_a, ...) then add(cid_b, ...), one call (the onboard
        log's tick, a recorded frame's decoded and raw records)."""
        pub = log_time if publish_time is None else publish_time
        buf = self._buf
        if not buf or cid_a == cid_b or log_time // self._span != self._key or log_time < self._start \
                or len(buf) + MESSAGE_RECORD_OVERHEAD + len(data_a) >= self._chunk_bytes:
            self.add(cid_a, log_time, pub, data_a)
            self.add(cid_b, log_time, pub, data_b)
            return
        if log_time > self._end:
            self._end = log_time
        index = self._index
        at = len(buf)
        idx = index.get(cid_a)
        if idx is None:
            idx = index[cid_a] = []
        idx += (log_time, at)
        buf += _MSG_HEAD.pack(Opcode.MESSAGE, 22 + len(data_a), cid_a, 0, log_time, pub)
        buf += data_a
        idx = index.get(cid_b)
        if idx is None:
            idx = index[cid_b] = []
        idx += (log_time, len(buf))
        buf += _MSG_HEAD.pack(Opcode.MESSAGE, 22 + len(data_b), cid_b, 0, log_time, pub)
        buf += data_b

    @property
    def chunk_bytes_open(self) -> int:
        """Uncompressed bytes in the chunk in progress (0: none open)."""
        return len(self._buf)

    @property
    def chunk_count(self) -> int:
        """Chunks sealed so far."""
        return len(self._chunk_indexes)

    @property
    def message_count(self) -> int:
        """Messages in the sealed chunks."""
        return sum(self._counts.values())

    def end_chunk_if_stale(self, now_ns: int) -> None:
        """Seal the chunk in progress if now_ns (same clock as log time) has left its second."""
        if self._buf and now_ns // self._span > self._key:
            self.end_chunk()

    def end_chunk(self) -> None:
        """Compress the chunk in progress and write it with its message indexes (no-op if
        none). zstd and crc32 release the GIL; the large buffers are written, not copied."""
        raw = self._buf
        if not raw:
            return
        index, start, end = self._index, self._start, self._end
        self._reset_chunk()
        self._run(functools.partial(self._seal, raw, index, start, end))

    def _seal(self, raw: bytearray, index: dict[int, list[int]], start: int, end: int) -> None:
        crc = zlib.crc32(raw)
        if self._cctx is not None:
            compression, data = "zstd", self._cctx.compress(raw)
        else:
            compression, data = "", bytes(raw)
        head = chunk_header_bytes(start, end, len(raw), crc, compression, len(data))
        chunk_offset = self.pos
        chunk_len = len(head) + len(data)
        index_offsets: dict[int, int] = {}
        parts = []
        at = chunk_offset + chunk_len
        for cid in sorted(index):
            index_offsets[cid] = at
            part = message_index_bytes(cid, index[cid])
            parts.append(part)
            at += len(part)
        index_bytes = b"".join(parts)
        self._write(head, whole=False)
        self._write(data, whole=False)
        self._write(index_bytes)
        counts = self._counts
        for cid, flat in index.items():
            counts[cid] = counts.get(cid, 0) + len(flat) // 2
        if not self._chunk_indexes:
            self.start_time, self.end_time = start, end
        else:
            self.start_time = min(self.start_time, start)
            self.end_time = max(self.end_time, end)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end,
            chunk_start_offset=chunk_offset, chunk_length=chunk_len,
            message_index_offsets=index_offsets, message_index_length=len(index_bytes),
            compression=compression, compressed_size=len(data), uncompressed_size=len(raw)))

    # -- end of file ------------------------------------------------------------------
    def finish(self) -> None:
        """Seal the chunk in progress; write DataEnd, the summary and the footer."""
        self.end_chunk()
        self._stop_sealer()
        self._write_summary()

    def _write_summary(self) -> None:
        data_end = record_bytes(DataEnd(data_section_crc=0))
        summary_start = self.pos + len(data_end)
        stats = Statistics(
            message_count=self.message_count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self.start_time, message_end_time=self.end_time,
            channel_message_counts={cid: n for cid, n in self._counts.items() if n})
        groups: list[tuple[int, list]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [stats]),
            (Opcode.CHUNK_INDEX, [self._chunk_indexes] if self._chunk_indexes else []),
            (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        builder = RecordBuilder()
        offsets = []
        for opcode, records in groups:
            if not records:
                continue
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
        footer = record_bytes(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                     summary_crc=crc))
        self._write(data_end + summary + footer + MCAP_MAGIC)
        self.finished = True

    def salvage(self) -> bool:
        """After a failed write: drop the chunk in progress, cut the file back to its last
        whole record and try to close it with a summary; if that fails too, leave the clean
        prefix (recoverable). True when the file ended up complete and indexed."""
        self._reset_chunk()
        try:
            self._stop_sealer()
        except OSError:
            pass  # the error being salvaged
        try:
            self._f.truncate(self.good_pos)
            self._f.seek(self.good_pos)
            self.pos = self.good_pos
            self._write_summary()
            return True
        except (OSError, AttributeError) as exc:
            logger.warning("could not close the log after a write error: %s", exc)
            try:
                self._f.truncate(self.good_pos)
            except (OSError, AttributeError):
                pass  # nothing more can be done; the prefix before good_pos is whole records
            return False

    def _write(self, data: bytes, whole: bool = True) -> None:
        """Hand bytes to the stream; whole: they end a group of whole records."""
        view = memoryview(data)
        f = self._f
        while view:
            n = f.write(view)
            if n is None:  # a non-blocking stream with no room: a failed write
                raise BlockingIOError("stream would block")
            self.pos += n
            view = view[n:]
        if whole:
            if self._flush is not None:
                self._flush()
            self.good_pos = self.pos


# --- the one background writer thread --------------------------------------------------------

def _call(job: Callable[[], None]) -> None:
    job()


def _nothing() -> None:
    pass


Item = TypeVar("Item")

POLL_S = 0.05  #: the thread's wake-up period (s)
SLICE_PAUSE_S = 100e-6  #: pause after each slice of items, in which a timing thread takes the GIL


class BackgroundWriter(Generic[Item]):
    """Callers put items on a deque (thread-safe, never blocks, never raises); one thread
    hands them to ``handle`` (which encodes and writes them).

    It handles ``slice_len`` items, then sleeps ``SLICE_PAUSE_S`` (a real pause: a waiting
    thread needs time to take the GIL, or it waits the 5 ms switch interval), so a 1 kHz
    loop or the setpoint streamer in the same process is not held back
    (docs/architecture.md, "Timing and threads"). Every ``POLL_S`` it calls ``on_idle``
    (e.g. seal a stale chunk). ``close()`` hands over what is queued, then calls
    ``on_finish`` (write the summary) in the thread. The first OSError from handle,
    on_idle or on_finish stops the thread: the queue is dropped, ``on_error(exc)`` is
    called (in the thread), and later items count as ``dropped``.

    wake_on_put (for rare, large items such as sealed chunks): the thread sleeps until an
    item comes (poll_s None: no periodic wake-up at all) instead of polling; a polling
    thread makes the busy thread hand over the GIL at every wake-up, which on a loaded
    machine costs that thread a scheduling delay each time.
    """

    def __init__(self, name: str, handle: Callable[[Item], None], *, on_finish: Callable[[], None],
                 on_error: Callable[[OSError], None], on_idle: Callable[[], None] | None = None,
                 max_queue: int = 100_000, slice_len: int = 16, poll_s: float | None = POLL_S,
                 wake_on_put: bool = False):
        self._handle = handle
        self._on_finish = on_finish
        self._on_error = on_error
        self._on_idle = on_idle
        self._max_queue = max_queue
        self._slice = max(1, int(slice_len))
        self._poll_s = poll_s
        self._queue: deque[Item] = deque()
        self._drop_lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event() if wake_on_put else self._stop
        self.dropped = 0  #: items not handed over (queue full, stopped, or after an error)
        self.failed = False
        self.closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def queued(self) -> int:
        return len(self._queue)

    @property
    def thread(self) -> threading.Thread:
        """The writer thread (benchmarks read its CPU time)."""
        return self._thread

    def put(self, item: Item) -> bool:
        """Queue one item; False (and counted in ``dropped``) when it cannot be."""
        if self.failed or self.closed or len(self._queue) >= self._max_queue:
            with self._drop_lock:
                self.dropped += 1
            return False
        self._queue.append(item)
        if self._wake is not self._stop:
            self._wake.set()
        return True

    def close(self) -> None:
        """Hand over what is queued, finish, stop the thread. Idempotent."""
        if self.closed:
            return
        self.closed = True
        self._stop.set()
        self._wake.set()
        self._thread.join()

    def _run(self) -> None:
        try:
            while True:
                self._wake.wait(self._poll_s)
                if self._wake is not self._stop:
                    self._wake.clear()
                stopping = self._stop.is_set()
                self._drain(pause=not stopping)
                if self._on_idle is not None:
                    self._on_idle()
                if stopping:
                    break
            self._drain(pause=False)
            self._on_finish()
        except OSError as exc:
            self.failed = True
            with self._drop_lock:
                self.dropped += len(self._queue)
            self._queue.clear()
            self._on_error(exc)

    def _drain(self, pause: bool) -> None:
        q = self._queue
        pop = q.popleft
        handle = self._handle
        n = self._slice
        for i in range(len(q)):  # what is queued now; later items wait for the next round
            handle(pop())
            if pause and i % n == n - 1:
                time.sleep(SLICE_PAUSE_S)
