"""The one MCAP reader: GCS recordings and onboard logs, for the report, the replay
screen, tlog export, recovery and the tests (docs/architecture.md, "The logs").

Every function takes a path or an open ``LogReader``. Times are ns (log_time: the GCS's
wall clock since the Unix epoch, or vehicle time in an onboard log).

- ``LogReader``: metadata (the "rdcdrc" records merged, later keys win), channels by
  topic, start/end log time, from the summary (mcap's SeekingReader reads it).
- ``iter_messages``: (topic, log_time_ns, publish_time_ns, payload) in log-time order
  for some topics and a time window. The window goes through the chunk index, so 10 s of
  a one-hour recording decompresses only the ~11 chunks that overlap it, and inside a
  chunk the topics through its message indexes (a recording's 32 events among 65,000
  frames: 32 messages, not a parse of every record). payload: the decoded dict of a JSON
  channel, else the message bytes (raw MAVLink frames).
- ``iter_records``: the same messages as mcap (channel, message) records, bytes untouched.
- ``read_series``: one topic's fields as numpy columns.
- ``read_columns``: several topics' fields as columns in one pass over the chunks (the
  fast column path: each chunk decompressed once, a chunk's messages of one topic decoded
  in one orjson call straight from the message index offsets); a topic it cannot take
  (null values, ragged vectors) falls back to read_series, with the same result.
- ``scan_records``: the top-level records of any MCAP file, whole ones only (recovery).

Non-finite floats: a field its schema types ``["number", "string"]`` with the pattern of
logio.schema holds NaN/inf as the strings "NaN", "Infinity", "-Infinity"; every reader
here turns them back into floats (and ``null`` into NaN in columns).

Errors (logio.errors): LogNotFoundError, NotMcapError, TruncatedLogError (no footer: the
message says to run ``gcs recover``), DamagedLogError (bad bytes inside).
"""

from __future__ import annotations

import bisect
import contextlib
import io
import itertools
import os
import struct
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from operator import attrgetter
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import orjson
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import McapReader, make_reader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Header,
    McapRecord,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk
from mcap.summary import Summary

from logio.errors import DamagedLogError, LogError, LogNotFoundError, NotMcapError, TruncatedLogError, recover_hint
from logio.schema import has_non_finite_marker, non_finite_fields, restore_non_finite
from protocol.logschema import MESSAGE_ENCODING, METADATA_NAME

MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_RECORD_LEN = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, crc
_RECORD_HEAD = struct.Struct("<BQ")
_LOG_TIME = attrgetter("log_time")
# What damaged bytes can raise while being parsed or decompressed.
DAMAGE_ERRORS = (McapError, struct.error, ValueError, UnicodeDecodeError, zstandard.ZstdError, RuntimeError,
                 EOFError, KeyError)



def check_mcap_file(path: str | Path) -> tuple[int, bool]:
    """(file size in bytes, whether it ends with a footer and the closing magic).

    Raises LogNotFoundError, NotMcapError, or TruncatedLogError when not even the magic
    bytes at its start are whole.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
            size = os.fstat(f.fileno()).st_size
            tail = b""
            if size >= len(MCAP_MAGIC) * 2 + _FOOTER_RECORD_LEN:
                f.seek(size - len(MCAP_MAGIC) - _FOOTER_RECORD_LEN)
                tail = f.read(len(MCAP_MAGIC) + _FOOTER_RECORD_LEN)
    except FileNotFoundError as exc:
        raise LogNotFoundError(f"{path}: no such log file") from exc
    except IsADirectoryError as exc:
        raise NotMcapError(f"{path}: is a directory, not an MCAP file") from exc
    if head != MCAP_MAGIC:
        if len(head) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(head):
            raise TruncatedLogError(f"{path}: only {len(head)} bytes, nothing recorded")
        raise NotMcapError(f"{path}: not an MCAP file (starts with {head[:8]!r})")
    complete = (len(tail) == len(MCAP_MAGIC) + _FOOTER_RECORD_LEN and tail.endswith(MCAP_MAGIC)
                and tail[0] == Opcode.FOOTER
                and struct.unpack_from("<Q", tail, 1)[0] == _FOOTER_RECORD_LEN - 9)
    return size, complete


class LogReader:
    """An open, indexed MCAP log (see the module docstring). Use as a context manager.

    Attributes: path, size, summary (mcap.summary.Summary or None), channels (topic ->
    Channel), metadata_records, start_ns / end_ns (log time of the first and last
    message, None if unknown), chunks_read (chunks decompressed through this reader so
    far: what a time window cost). Raises TruncatedLogError for a file without a footer.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.chunks_read = 0
        self.size, complete = check_mcap_file(self.path)
        if not complete:
            raise TruncatedLogError(
                f"{self.path}: ends without a footer (the writer was killed?); {recover_hint(self.path)}")
        self.stream: BinaryIO = open(self.path, "rb")
        try:
            self.reader: McapReader = make_reader(self.stream)
            self.summary: Summary | None = self.reader.get_summary()
            self.metadata_records: list[Metadata] = list(self.reader.iter_metadata())
        except DAMAGE_ERRORS as exc:
            self.stream.close()
            raise TruncatedLogError(f"{self.path}: damaged summary or footer ({exc}); "
                                    f"{recover_hint(self.path)}") from exc
        self.channels: dict[str, Channel] = {}
        self._non_finite: dict[int, frozenset[str]] = {}
        if self.summary is not None:
            self.channels = {c.topic: c for c in self.summary.channels.values()}
            for cid, ch in self.summary.channels.items():
                schema = self.summary.schemas.get(ch.schema_id) if ch.schema_id else None
                if schema is not None and ch.message_encoding == MESSAGE_ENCODING:
                    try:
                        fields = non_finite_fields(orjson.loads(schema.data))
                    except orjson.JSONDecodeError:
                        fields = frozenset()
                    if fields:
                        self._non_finite[cid] = fields
        stats = self.summary.statistics if self.summary is not None else None
        self.start_ns = stats.message_start_time if stats and stats.message_count else None
        self.end_ns = stats.message_end_time if stats and stats.message_count else None

    @property
    def metadata(self) -> dict[str, str]:
        merged: dict[str, str] = {}
        for rec in self.metadata_records:
            if rec.name == METADATA_NAME:
                merged.update(rec.metadata)
        return merged

    def non_finite_fields(self, channel_id: int) -> frozenset[str]:
        """Fields of the channel that may hold "NaN"/"Infinity"/"-Infinity" strings."""
        return self._non_finite.get(channel_id, frozenset())

    def read_chunk(self, ci: ChunkIndex) -> bytes:
        """The uncompressed records of the chunk an index entry points at."""
        self.stream.seek(ci.chunk_start_offset)
        rec = self.stream.read(ci.chunk_length)
        if len(rec) != ci.chunk_length or rec[0] != Opcode.CHUNK:
            raise DamagedLogError(f"{self.path}: the chunk index does not point at a chunk")
        chunk = Chunk.read(ReadDataStream(io.BytesIO(rec[9:])))
        self.chunks_read += 1
        if chunk.compression == "":
            return bytes(chunk.data)
        if chunk.compression == "zstd":
            return zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        if chunk.compression == "lz4":
            import lz4.frame  # mcap's own dependency for lz4 chunks

            data: bytes = lz4.frame.decompress(chunk.data)
            return data
        raise DamagedLogError(f"{self.path}: unknown chunk compression {chunk.compression!r}")

    def close(self) -> None:
        self.stream.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


LogFile = LogReader  #: the name the GCS code knew it by


def open_log(path: str | Path) -> LogReader:
    """Open an MCAP log for reading; clear errors for a missing, non-MCAP or truncated file."""
    return LogReader(path)


@contextlib.contextmanager
def _opened(source: str | Path | LogReader) -> Iterator[LogReader]:
    """Use a LogReader as given, or open (and later close) a path."""
    if isinstance(source, LogReader):
        yield source
        return
    log = open_log(source)
    try:
        yield log
    finally:
        log.close()


def _topic_list(topics: Iterable[str] | str | None) -> list[str] | None:
    if isinstance(topics, str):
        return [topics]
    return None if topics is None else list(topics)


def iter_messages(
    source: str | Path | LogReader,
    topics: Iterable[str] | str | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> Iterator[tuple[str, int, int, object]]:
    """Yield (topic, log_time_ns, publish_time_ns, payload) in log-time order, ties in file
    order (as mcap's reader orders them).

    topics: one topic, several, or None for all. start_ns inclusive, end_ns exclusive
    (log time). payload: the decoded dict for JSON channels (non-finite strings restored),
    else the message bytes.
    """
    wanted = _topic_list(topics)
    with _opened(source) as log:
        loads = orjson.loads
        try:
            for channel, message in _messages_in_time_order(log, wanted, start_ns, end_ns, _chunk_messages_indexed):
                data = message.data
                if channel.message_encoding == MESSAGE_ENCODING:
                    payload = loads(data)
                    fields = log.non_finite_fields(channel.id)
                    if fields and has_non_finite_marker(data):
                        restore_non_finite(payload, fields)
                else:
                    payload = bytes(data)
                yield channel.topic, message.log_time, message.publish_time, payload
        except (*DAMAGE_ERRORS, orjson.JSONDecodeError) as exc:
            raise DamagedLogError(f"{log.path}: damaged data ({exc}); {recover_hint(log.path)}") from exc


def iter_records(
    source: str | Path | LogReader,
    topics: Iterable[str] | str | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> Iterator[tuple[Channel, Message]]:
    """(channel, message) records as stored, the message bytes untouched (a replay that must
    pass on a recording's bytes as they are), in the order and window of iter_messages."""
    wanted = _topic_list(topics)
    with _opened(source) as log:
        try:
            yield from _messages_in_time_order(log, wanted, start_ns, end_ns, _chunk_messages_fast)
        except DAMAGE_ERRORS as exc:
            raise DamagedLogError(f"{log.path}: damaged data ({exc}); {recover_hint(log.path)}") from exc


def _messages_in_time_order(log: LogReader, topics: list[str] | None, start_ns: int | None,
                            end_ns: int | None,
                            chunk_messages: Callable[[LogReader, ChunkIndex, set[int], int | None, int | None],
                                                     list[Message]] | None = None,
                            ) -> Iterator[tuple[Channel, Message]]:
    """(channel, message) in log-time order, ties in file order: (log_time, chunk offset,
    place in the chunk), the order mcap's reader gives.

    When the chunks follow each other in time (ours nearly always do), each chunk's
    messages are sorted on their own: about 2.5x faster than mcap's reader, which orders
    every message through a Python-level heap. When chunks overlap (a message stamped
    late by a racing thread), chunks are taken by start time and a message is yielded once
    no chunk still to come can hold an earlier one. Without a chunk index, mcap's reader.
    """
    read_chunk = chunk_messages or _chunk_messages
    summary = log.summary
    if summary is None or not summary.chunk_indexes:
        for _, channel, message in log.reader.iter_messages(topics=topics, log_time_order=True, starting_at=start_ns,
                                                            ending_before=end_ns):
            yield channel, message
        return
    channels = summary.channels
    wanted = {cid for cid, ch in channels.items() if topics is None or ch.topic in topics}
    chunks = [ci for ci in summary.chunk_indexes
              if not (start_ns is not None and ci.message_end_time < start_ns)
              and not (end_ns is not None and ci.message_start_time >= end_ns)
              and not (ci.message_index_offsets and wanted.isdisjoint(ci.message_index_offsets))]
    by_offset = sorted(chunks, key=attrgetter("chunk_start_offset"))
    if all(b.message_start_time >= a.message_end_time for a, b in zip(by_offset, by_offset[1:])):
        for ci in by_offset:
            msgs = read_chunk(log, ci, wanted, start_ns, end_ns)
            msgs.sort(key=_LOG_TIME)  # stable: ties stay in file order
            for m in msgs:
                yield channels[m.channel_id], m
        return
    pending: list[tuple[int, int, int, Message]] = []
    for ci in sorted(chunks, key=attrgetter("message_start_time", "chunk_start_offset")):
        if pending:
            pending.sort()  # (log_time, chunk offset, place): never equal, Messages never compared
            cut = bisect.bisect_left(pending, (ci.message_start_time,))
            for _, _, _, m in pending[:cut]:
                yield channels[m.channel_id], m
            del pending[:cut]
        at = ci.chunk_start_offset
        pending += [(m.log_time, at, i, m) for i, m in enumerate(read_chunk(log, ci, wanted, start_ns, end_ns))]
    pending.sort()
    for _, _, _, m in pending:
        yield channels[m.channel_id], m


def _chunk_messages(log: LogReader, ci: ChunkIndex, wanted: set[int], start_ns: int | None,
                    end_ns: int | None) -> list[Message]:
    """The wanted messages of one chunk inside the window, in file order."""
    log.stream.seek(ci.chunk_start_offset + 9)  # past the record's opcode and length
    chunk = Chunk.read(ReadDataStream(log.stream))
    log.chunks_read += 1
    return [r for r in breakup_chunk(chunk) if isinstance(r, Message) and r.channel_id in wanted
            and (start_ns is None or r.log_time >= start_ns) and (end_ns is None or r.log_time < end_ns)]


_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log_time, publish_time


def _chunk_messages_fast(log: LogReader, ci: ChunkIndex, wanted: set[int], start_ns: int | None,
                         end_ns: int | None) -> list[Message]:
    """_chunk_messages by a struct scan of the chunk's records (Message objects only for the
    wanted ones inside the window; mcap's record parser for every record is ~10x slower)."""
    buf = log.read_chunk(ci)
    out: list[Message] = []
    at, n, message_op = 0, len(buf), Opcode.MESSAGE
    head, msg_head = _RECORD_HEAD, _MESSAGE_HEAD
    while at < n:
        op, length = head.unpack_from(buf, at)
        body = at + 9
        at = body + length
        if at > n:
            raise DamagedLogError(f"{log.path}: a record runs past the end of its chunk")
        if op == message_op:
            cid, seq, lt, pt = msg_head.unpack_from(buf, body)
            if cid in wanted and (start_ns is None or lt >= start_ns) and (end_ns is None or lt < end_ns):
                out.append(Message(channel_id=cid, sequence=seq, log_time=lt, publish_time=pt,
                                   data=buf[body + 22:at]))
    return out


_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel id, entries' byte length


def _chunk_messages_indexed(log: LogReader, ci: ChunkIndex, wanted: set[int], start_ns: int | None,
                            end_ns: int | None) -> list[Message]:
    """_chunk_messages through the chunk's message indexes: Message objects for the wanted
    channels' entries only (a recording's 32 events among 60,000 frames cost 32, not a scan
    of every record); the struct scan when an index is missing or does not point at messages."""
    offsets = ci.message_index_offsets
    cids = [cid for cid in wanted if cid in offsets] if offsets else []
    if not offsets or not cids:
        return _chunk_messages_fast(log, ci, wanted, start_ns, end_ns)
    buf = log.read_chunk(ci)
    f = log.stream
    places: list[int] = []
    for cid in cids:
        f.seek(offsets[cid])
        head = f.read(_INDEX_HEAD.size)
        if len(head) != _INDEX_HEAD.size:
            return _chunk_messages_fast(log, ci, wanted, start_ns, end_ns)
        op, _, index_cid, nbytes = _INDEX_HEAD.unpack(head)
        entries = f.read(nbytes)
        if op != Opcode.MESSAGE_INDEX or index_cid != cid or len(entries) != nbytes or nbytes % 16:
            return _chunk_messages_fast(log, ci, wanted, start_ns, end_ns)
        places.extend(struct.unpack_from(f"<{nbytes // 8}Q", entries)[1::2])
    places.sort()  # file order
    out: list[Message] = []
    n, message_op = len(buf), Opcode.MESSAGE
    head_s, msg_head = _RECORD_HEAD, _MESSAGE_HEAD
    for at in places:
        if at + 31 > n:
            return _chunk_messages_fast(log, ci, wanted, start_ns, end_ns)
        op, length = head_s.unpack_from(buf, at)
        body = at + 9
        end = body + length
        if op != message_op or end > n or length < 22:
            return _chunk_messages_fast(log, ci, wanted, start_ns, end_ns)
        cid, seq, lt, pt = msg_head.unpack_from(buf, body)
        if cid in wanted and (start_ns is None or lt >= start_ns) and (end_ns is None or lt < end_ns):
            out.append(Message(channel_id=cid, sequence=seq, log_time=lt, publish_time=pt, data=buf[body + 22:end]))
    return out


def channel_counts(source: str | Path | LogReader) -> dict[str, int]:
    """Messages per topic, from the summary's statistics (counts them if it has none)."""
    with _opened(source) as log:
        summary = log.summary
        if summary is not None and summary.statistics is not None:
            counts = summary.statistics.channel_message_counts
            return {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}
        out: dict[str, int] = {}
        for topic, *_ in iter_messages(log):
            out[topic] = out.get(topic, 0) + 1
        return out


def read_metadata(source: str | Path | LogReader) -> dict[str, str]:
    """The "rdcdrc" metadata records merged (later records override earlier keys)."""
    with _opened(source) as log:
        return log.metadata


# --- columns ---------------------------------------------------------------------------------

def _column(values: list[Any]) -> np.ndarray:
    """One field's values as an array: int64 if every value is an integer, float64 with NaN
    for missing/null values, 2-D (n, k) for k-vectors, object for strings."""
    present = [v for v in values if v is not None]
    if not present:
        return np.full(len(values), np.nan)
    first = present[0]
    if isinstance(first, list):
        width = len(first)
        blank = [np.nan] * width
        rows = [[np.nan if x is None else x for x in v] if isinstance(v, list) and len(v) == width else blank
                for v in values]
        return np.array(rows, dtype=np.float64).reshape(len(values), width)
    if isinstance(first, str):
        return np.array(values, dtype=object)
    if len(present) == len(values) and all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return np.array(values, dtype=np.int64)
    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)


def read_series(
    source: str | Path | LogReader,
    topic: str,
    fields: Iterable[str],
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> dict[str, np.ndarray]:
    """Columns of one JSON topic: ``log_time_ns`` and ``publish_time_ns`` (int64 ns) and
    each requested field (vectors such as ``eta`` become (n, 3) arrays; a missing or null
    value is NaN; strings are an object array)."""
    fields = list(fields)
    log_t: list[int] = []
    pub_t: list[int] = []
    cols: dict[str, list[Any]] = {f: [] for f in fields}
    for _, lt, pt, msg in iter_messages(source, [topic], start_ns, end_ns):
        if not isinstance(msg, dict):
            raise LogError(f"{topic} is not a JSON channel")
        log_t.append(lt)
        pub_t.append(pt)
        for f in fields:
            cols[f].append(msg.get(f))
    out = {"log_time_ns": np.array(log_t, dtype=np.int64), "publish_time_ns": np.array(pub_t, dtype=np.int64)}
    for f, vals in cols.items():
        out[f] = _column(vals)
    return out


@dataclass(frozen=True)
class ColumnsRead:
    """What read_columns_detailed read: the columns, and which topics the fast path gave
    (the others came from read_series)."""

    columns: dict[str, dict[str, np.ndarray]]
    fast_topics: frozenset[str]


def read_columns(source: str | Path | LogReader,
                 wanted: Mapping[str, Iterable[str]]) -> dict[str, dict[str, np.ndarray]]:
    """{topic: {field: array, "log_time_ns": ..., "publish_time_ns": ...}} for several JSON
    topics, exactly as read_series gives each (a topic with no messages: empty columns),
    through the fast column path where it can (see the module docstring)."""
    return read_columns_detailed(source, wanted).columns


def read_columns_detailed(source: str | Path | LogReader, wanted: Mapping[str, Iterable[str]]) -> ColumnsRead:
    """read_columns, also saying which topics the fast path read."""
    wanted_t = {topic: tuple(fields) for topic, fields in wanted.items()}
    # the garbage collector is left as it is (it is the process's, shared with every thread): on the
    # fast path it costs nothing measurable (an onboard log of 23 MB: 1.01 s against 0.95 s with it
    # paused), on read_series's fallback about a quarter (2.7 s against 2.1 s)
    with _opened(source) as log:
        try:
            fast = _fast_columns(log, wanted_t)
        except _Unsupported:
            fast = {}
        out: dict[str, dict[str, np.ndarray]] = {}
        fast_topics = set()
        for topic, fields in wanted_t.items():
            cols = fast.get(topic)
            if cols:
                out[topic] = cols
                fast_topics.add(topic)
            else:
                out[topic] = read_series(log, topic, fields)
        return ColumnsRead(out, frozenset(fast_topics))


def _u64_at(buf: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Little-endian uint64 values at arbitrary (unaligned) byte offsets of a uint8 array."""
    values: np.ndarray = buf[offsets[:, None] + np.arange(8)].copy().view("<u8").ravel().astype(np.int64)
    return values


def _columns(msgs: list[dict[str, Any]], fields: tuple[str, ...]) -> dict[str, np.ndarray] | None:
    """Fields of decoded JSON messages as arrays (vectors (n, k), strings as objects);
    None if a field is missing, null somewhere or irregular (read_series handles those)."""
    out = {}
    try:
        for f in fields:
            vals = [m[f] for m in msgs]
            first = vals[0] if vals else None
            if isinstance(first, list):  # a k-vector: float64 (n, k) as read_series gives it, flattened in one pass
                width = len(first)
                if any(type(v) is not list or len(v) != width for v in vals):
                    return None
                flat = np.fromiter(itertools.chain.from_iterable(vals), dtype=np.float64, count=len(vals) * width)
                out[f] = flat.reshape(len(vals), width)
                continue
            a = np.array(vals)
            if a.dtype.kind == "U":
                a = a.astype(object)
            elif a.dtype.kind == "b":  # read_series gives flags (the onboard log's `saturated`) as 0.0/1.0
                a = a.astype(np.float64)
            elif a.dtype.kind not in "iuf":
                return None
            out[f] = a
    except (KeyError, TypeError, ValueError):
        return None
    return out


class _Unsupported(Exception):
    """The fast path cannot read this file; read_series will."""


def _fast_columns(log: LogReader, wanted: dict[str, tuple[str, ...]]) -> dict[str, dict[str, np.ndarray] | None]:
    """read_series-style columns of several JSON topics in one pass over the chunks, through
    the summary's chunk and message indexes. A topic maps to None when it needs read_series
    (null values, ragged fields); raises _Unsupported when the file does not allow this
    path at all."""
    summary = log.summary
    if summary is None or not summary.chunk_indexes:
        raise _Unsupported("no chunk index")
    ids: dict[int, str] = {}
    for topic in wanted:
        ch = log.channels.get(topic)
        if ch is not None:
            if ch.message_encoding != MESSAGE_ENCODING:
                raise _Unsupported(f"{topic} is not JSON")
            ids[ch.id] = topic
    parts: dict[str, list[dict[str, np.ndarray]] | None] = {t: [] for t in wanted}
    f = log.stream
    try:
        for ci in summary.chunk_indexes:
            todo = [cid for cid in ci.message_index_offsets if cid in ids and parts[ids[cid]] is not None]
            if not todo:
                continue
            try:
                raw = log.read_chunk(ci)
            except DamagedLogError as exc:
                raise _Unsupported(str(exc)) from None
            arr = np.frombuffer(raw, dtype=np.uint8)
            for cid in todo:
                topic = ids[cid]
                f.seek(ci.message_index_offsets[cid])
                head = f.read(15)  # opcode, record length, channel id, entries' byte length
                if len(head) != 15 or head[0] != Opcode.MESSAGE_INDEX:
                    raise _Unsupported("message index does not point at a message index")
                idx = np.frombuffer(f.read(int.from_bytes(head[11:15], "little")), dtype="<u8").reshape(-1, 2)
                off = idx[:, 1].astype(np.int64)
                if len(off) == 0:
                    continue
                if (off + 31 > len(raw)).any() or (arr[off] != Opcode.MESSAGE).any():
                    raise _Unsupported("message index offsets do not point at messages")
                ends = off + 9 + _u64_at(arr, off + 1)
                joined = b"[" + b",".join([raw[a:b] for a, b in zip((off + 31).tolist(), ends.tolist())]) + b"]"
                msgs = orjson.loads(joined)
                nf = log.non_finite_fields(cid)
                if nf and has_non_finite_marker(joined):
                    keep = nf.intersection(wanted[topic])
                    for m in msgs:
                        restore_non_finite(m, keep)
                cols = _columns(msgs, wanted[topic])
                part = parts[topic]
                if cols is None or part is None:
                    parts[topic] = None
                    continue
                cols["log_time_ns"] = _u64_at(arr, off + 15)
                cols["publish_time_ns"] = _u64_at(arr, off + 23)
                part.append(cols)
    except (OSError, orjson.JSONDecodeError, *DAMAGE_ERRORS) as exc:
        raise DamagedLogError(f"{log.path}: damaged data ({exc}); {recover_hint(log.path)}") from exc
    out: dict[str, dict[str, np.ndarray] | None] = {}
    for topic, chunks in parts.items():
        if not chunks:  # None (needs read_series) or no messages (read_series gives the empty columns)
            out[topic] = None
            continue
        try:
            cols = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
        except ValueError:  # vectors of another length in another chunk
            out[topic] = None
            continue
        order = np.argsort(cols["log_time_ns"], kind="stable")
        if (np.diff(order) != 1).any():
            cols = {k: v[order] for k, v in cols.items()}
        out[topic] = cols
    return out


# --- record scanning (recovery) -----------------------------------------------------------------

@dataclass(frozen=True)
class RawRecord:
    """One whole top-level record: its offset in the file, opcode and body bytes."""

    offset: int
    opcode: int
    body: bytes

    @property
    def end(self) -> int:
        """Offset just past the record."""
        return self.offset + _RECORD_HEAD.size + len(self.body)


def scan_records(stream: BinaryIO, size: int) -> Iterator[RawRecord]:
    """Every whole top-level record after the magic, in file order; stops at the first one
    cut off by the end of the file (``size`` bytes). The stream must be at offset 8."""
    pos = len(MCAP_MAGIC)
    while True:
        head = stream.read(_RECORD_HEAD.size)
        if len(head) < _RECORD_HEAD.size:
            return
        opcode, length = _RECORD_HEAD.unpack(head)
        if length > size - pos - _RECORD_HEAD.size:
            return  # cut off inside this record
        body = stream.read(length)
        if len(body) < length:
            return
        yield RawRecord(pos, opcode, body)
        pos += _RECORD_HEAD.size + length


_PARSERS: dict[int, Callable[[ReadDataStream], McapRecord]] = {
    Opcode.HEADER: Header.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read, Opcode.CHUNK: Chunk.read,
    Opcode.METADATA: Metadata.read, Opcode.ATTACHMENT: Attachment.read, Opcode.DATA_END: DataEnd.read,
}


def parse_record(rec: RawRecord) -> McapRecord | None:
    """The mcap.records object of a data-section record (Header, Schema, Channel, Message,
    Chunk, Metadata, Attachment, DataEnd); None for index and summary records. Raises one
    of DAMAGE_ERRORS for bad bytes."""
    stream = ReadDataStream(io.BytesIO(rec.body))
    if rec.opcode == Opcode.MESSAGE:
        message: Message = Message.read(stream, len(rec.body))
        return message
    read = _PARSERS.get(rec.opcode)
    return read(stream) if read is not None else None


def chunk_records(chunk: Chunk) -> list[McapRecord]:
    """The records inside a chunk, its CRC checked (raises one of DAMAGE_ERRORS)."""
    return breakup_chunk(chunk, validate_crc=True)
