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

One job per module beside it: logio.records decodes a chunk's messages and a file's
top-level records (recovery's ``scan_records``); logio.columns gives topics' fields as
numpy columns (``read_series``, the fast column path ``read_columns``).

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
import os
import struct
from collections.abc import Callable, Iterable, Iterator
from operator import attrgetter
from pathlib import Path
from typing import BinaryIO

import orjson
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import McapReader, make_reader
from mcap.records import Channel, Chunk, ChunkIndex, Message, Metadata
from mcap.summary import Summary

from logio.errors import DamagedLogError, LogNotFoundError, NotMcapError, TruncatedLogError, recover_hint
from logio.records import (
    DAMAGE_ERRORS,
    MCAP_MAGIC,
    chunk_messages_indexed,
    chunk_messages_parsed,
    chunk_messages_scanned,
)
from logio.schema import has_non_finite_marker, non_finite_fields, restore_non_finite
from protocol.logschema import MESSAGE_ENCODING, METADATA_NAME

_FOOTER_RECORD_LEN = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, crc
_LOG_TIME = attrgetter("log_time")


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
def opened_log(source: str | Path | LogReader) -> Iterator[LogReader]:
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
    with opened_log(source) as log:
        loads = orjson.loads
        try:
            for channel, message in _messages_in_time_order(log, wanted, start_ns, end_ns, chunk_messages_indexed):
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
    with opened_log(source) as log:
        try:
            yield from _messages_in_time_order(log, wanted, start_ns, end_ns, chunk_messages_scanned)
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
    read_chunk = chunk_messages or chunk_messages_parsed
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


def channel_counts(source: str | Path | LogReader) -> dict[str, int]:
    """Messages per topic, from the summary's statistics (counts them if it has none)."""
    with opened_log(source) as log:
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
    with opened_log(source) as log:
        return log.metadata

