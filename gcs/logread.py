"""Reading the MCAP logs (GCS recordings and onboard logs) for the report, the replay
screen and the tests.

Every function takes a path or an open ``LogFile``. Times are ns (log_time: the GCS's
wall clock since the Unix epoch, or vehicle time in an onboard log). Time windows use
the summary's chunk index, so reading 10 s of a one-hour recording decompresses only
the ~11 chunks that overlap it. Errors: gcs.logerrors (LogNotFoundError, NotMcapError,
TruncatedLogError for a file with no footer: run ``gcs recover`` on it).
"""

from __future__ import annotations

import functools
import inspect
import operator
import os
import struct
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
import orjson
from mcap.exceptions import McapError
from mcap.reader import SeekingReader, make_reader
from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Chunk, Message, Metadata
from mcap.stream_reader import breakup_chunk
from mcap.summary import Summary

from gcs.logerrors import LogError, LogNotFoundError, NotMcapError, TruncatedLogError
from protocol.logschema import MESSAGE_ENCODING, METADATA_NAME

MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_RECORD_LEN = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, crc
_FOOTER_OPCODE = 0x02
_LOG_TIME = operator.attrgetter("log_time")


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
                and tail[0] == _FOOTER_OPCODE
                and struct.unpack_from("<Q", tail, 1)[0] == _FOOTER_RECORD_LEN - 9)
    return size, complete


class LogFile:
    """An open MCAP log: ``summary`` (or None for an unindexed file), ``channels`` by topic,
    ``metadata`` (the "rdcdrc" records merged, later keys win), ``start_ns``/``end_ns``
    (log time of the first and last message, None if unknown). Use as a context manager."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.size, complete = check_mcap_file(self.path)
        if not complete:
            raise TruncatedLogError(
                f"{self.path}: ends without a footer (the writer was killed?); "
                f"`gcs recover {self.path}` rebuilds it")
        self._stream = open(self.path, "rb")
        try:
            self.reader: SeekingReader = make_reader(self._stream)
            self.summary: Summary | None = self.reader.get_summary()
            self.metadata_records: list[Metadata] = list(self.reader.iter_metadata())
        except (McapError, struct.error, ValueError, UnicodeDecodeError) as exc:
            self._stream.close()
            raise TruncatedLogError(f"{self.path}: damaged summary or footer ({exc}); try gcs recover") from exc
        self.channels: dict[str, Channel] = {}
        if self.summary is not None:
            self.channels = {c.topic: c for c in self.summary.channels.values()}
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

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> "LogFile":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_log(path: str | Path) -> LogFile:
    """Open an MCAP log for reading; clear errors for a missing, non-MCAP or truncated file."""
    return LogFile(path)


class _Opened:
    """Use a LogFile as given, or open (and later close) a path."""

    def __init__(self, source: str | Path | LogFile):
        self._own = not isinstance(source, LogFile)
        self.log = open_log(source) if self._own else source

    def __enter__(self) -> LogFile:
        return self.log

    def __exit__(self, *exc) -> None:
        if self._own:
            self.log.close()


@functools.cache
def _bound_names() -> tuple[str, str]:
    """mcap >= 1.3 names time bounds starting_at / ending_before (start_time/end_time deprecated)."""
    params = inspect.signature(SeekingReader.iter_messages).parameters
    return ("starting_at", "ending_before") if "starting_at" in params else ("start_time", "end_time")


def iter_messages(
    source: str | Path | LogFile,
    topics: Iterable[str] | str | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> Iterator[tuple[str, int, int, object]]:
    """Yield (topic, log_time_ns, publish_time_ns, payload) in log-time order.

    topics: one topic, several, or None for all. start_ns inclusive, end_ns exclusive
    (log time). payload: the decoded dict for JSON channels, else the message bytes
    (raw MAVLink frames).
    """
    if isinstance(topics, str):
        topics = [topics]
    elif topics is not None:
        topics = list(topics)
    with _Opened(source) as log:
        loads = orjson.loads
        try:
            for channel, message in _messages_in_time_order(log, topics, start_ns, end_ns):
                data = message.data
                payload = loads(data) if channel.message_encoding == MESSAGE_ENCODING else bytes(data)
                yield channel.topic, message.log_time, message.publish_time, payload
        except (McapError, struct.error, EOFError, orjson.JSONDecodeError) as exc:
            raise LogError(f"{log.path}: damaged data ({exc}); try gcs recover") from exc


def _messages_in_time_order(log: LogFile, topics: list[str] | None, start_ns: int | None,
                            end_ns: int | None) -> Iterator[tuple[Channel, Message]]:
    """(channel, message) in log-time order, ties in file order (as mcap's reader orders them).

    When the chunks follow each other in time (ours do: the onboard log always, a GCS
    recording nearly always), each chunk's messages are sorted on their own: about 2.5x
    faster than mcap's reader, which orders every message through a Python-level heap.
    Otherwise, or without an index, mcap's reader does it.
    """
    summary = log.summary
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset) if summary else []
    in_order = bool(chunks) and all(b.message_start_time >= a.message_end_time for a, b in zip(chunks, chunks[1:]))
    if not in_order:
        bounds = {}
        lo_name, hi_name = _bound_names()
        if start_ns is not None:
            bounds[lo_name] = int(start_ns)
        if end_ns is not None:
            bounds[hi_name] = int(end_ns)
        for _, channel, message in log.reader.iter_messages(topics=topics, log_time_order=True, **bounds):
            yield channel, message
        return
    channels = summary.channels
    wanted = {cid for cid, ch in channels.items() if topics is None or ch.topic in topics}
    stream = log._stream
    for ci in chunks:
        if start_ns is not None and ci.message_end_time < start_ns:
            continue
        if end_ns is not None and ci.message_start_time >= end_ns:
            break
        if ci.message_index_offsets and wanted.isdisjoint(ci.message_index_offsets):
            continue
        stream.seek(ci.chunk_start_offset + 9)  # past the record's opcode and length
        chunk = Chunk.read(ReadDataStream(stream))
        msgs = [r for r in breakup_chunk(chunk) if isinstance(r, Message) and r.channel_id in wanted
                and (start_ns is None or r.log_time >= start_ns) and (end_ns is None or r.log_time < end_ns)]
        msgs.sort(key=_LOG_TIME)  # stable: ties stay in file order
        for m in msgs:
            yield channels[m.channel_id], m


def channel_counts(source: str | Path | LogFile) -> dict[str, int]:
    """Messages per topic, from the summary's statistics (scans the file if it has none)."""
    with _Opened(source) as log:
        summary = log.summary
        if summary is not None and summary.statistics is not None:
            counts = summary.statistics.channel_message_counts
            return {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}
        out: dict[str, int] = {}
        for topic, *_ in iter_messages(log):
            out[topic] = out.get(topic, 0) + 1
        return out


def read_metadata(source: str | Path | LogFile) -> dict[str, str]:
    """The "rdcdrc" metadata records merged (later records override earlier keys)."""
    with _Opened(source) as log:
        return log.metadata


def _column(values: list) -> np.ndarray:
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
    source: str | Path | LogFile,
    topic: str,
    fields: Iterable[str],
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> dict[str, np.ndarray]:
    """Columns of one JSON topic: ``log_time_ns`` and ``publish_time_ns`` (int64 ns) and
    each requested field (see _column: vectors such as ``eta`` become (n, 3) arrays)."""
    fields = list(fields)
    log_t: list[int] = []
    pub_t: list[int] = []
    cols: dict[str, list] = {f: [] for f in fields}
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


_JSON_TYPES = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
}


def schema_errors(schema: dict, value, where: str = "$") -> list[str]:
    """Check a decoded message against the subset of JSON Schema our logs use (type,
    properties, required, items, minItems, maxItems, minimum, maximum, maxLength).
    Returns the problems found (empty list: conforms). Not a general validator."""
    errors: list[str] = []
    types = schema.get("type")
    if types is not None:
        names = [types] if isinstance(types, str) else list(types)
        unknown = [t for t in names if t not in _JSON_TYPES]
        if unknown:
            return [f"{where}: schema has unknown type {unknown}"]
        if not any(_JSON_TYPES[t](value) for t in names):
            return [f"{where}: {type(value).__name__} is not {types}"]
    if isinstance(value, dict):
        for key in schema.get("required", ()):
            if key not in value:
                errors.append(f"{where}: missing required {key!r}")
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                errors += schema_errors(sub, value[key], f"{where}.{key}")
    elif isinstance(value, list):
        if "minItems" in schema and len(value) < schema["minItems"]:
            errors.append(f"{where}: {len(value)} items < minItems {schema['minItems']}")
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            errors.append(f"{where}: {len(value)} items > maxItems {schema['maxItems']}")
        if "items" in schema:
            for i, item in enumerate(value):
                errors += schema_errors(schema["items"], item, f"{where}[{i}]")
    elif isinstance(value, str):
        if "maxLength" in schema and len(value) > schema["maxLength"]:
            errors.append(f"{where}: string longer than {schema['maxLength']}")
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        if "minimum" in schema and value < schema["minimum"]:
            errors.append(f"{where}: {value} < minimum {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            errors.append(f"{where}: {value} > maximum {schema['maximum']}")
    return errors
