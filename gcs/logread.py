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
import os
import struct
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
import orjson
from mcap.exceptions import McapError
from mcap.reader import SeekingReader, make_reader
from mcap.records import Channel, Metadata
from mcap.summary import Summary

from gcs.logerrors import LogError, LogNotFoundError, NotMcapError, TruncatedLogError
from protocol.logschema import MESSAGE_ENCODING, METADATA_NAME

MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_RECORD_LEN = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, crc
_FOOTER_OPCODE = 0x02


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
    bounds = {}
    lo_name, hi_name = _bound_names()
    if start_ns is not None:
        bounds[lo_name] = int(start_ns)
    if end_ns is not None:
        bounds[hi_name] = int(end_ns)
    with _Opened(source) as log:
        loads = orjson.loads
        try:
            for _, channel, message in log.reader.iter_messages(topics=topics, log_time_order=True, **bounds):
                data = message.data
                payload = loads(data) if channel.message_encoding == MESSAGE_ENCODING else bytes(data)
                yield channel.topic, message.log_time, message.publish_time, payload
        except (McapError, struct.error, EOFError, orjson.JSONDecodeError) as exc:
            raise LogError(f"{log.path}: damaged data ({exc}); try gcs recover") from exc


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
