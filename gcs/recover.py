"""``gcs recover LOG.mcap``: rebuild a valid, indexed ``LOG.recovered.mcap`` from a
recording whose writer was killed (no summary, no footer, a half-written last chunk).

The input is read record by record; every complete record is kept (schemas, channels,
messages, metadata, attachments), in order, with the input's chunk boundaries, and the
scan stops at the first incomplete or damaged record (the tail). A recording made by
gcs.recorder ends a chunk at least every second, so only about the last second is lost.
"""

from __future__ import annotations

import io
import logging
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, DataEnd, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from gcs.logerrors import LogError, TruncatedLogError
from gcs.logread import MCAP_MAGIC, check_mcap_file
from gcs.recorder import end_chunk

try:
    from zstandard import ZstdError
except ImportError:  # mcap depends on zstandard
    ZstdError = ValueError

logger = logging.getLogger(__name__)

_RECORD_HEAD = struct.Struct("<BQ")
# What a damaged record can raise while being parsed or decompressed.
_DAMAGE = (McapError, struct.error, ValueError, UnicodeDecodeError, ZstdError, RuntimeError, EOFError)


@dataclass(frozen=True)
class RecoverResult:
    """What recover() kept. Times are log times (ns); bytes are of the input file."""

    source: Path
    output: Path
    messages: int
    schemas: int
    channels: int
    metadata: int
    attachments: int
    chunks: int
    truncated: bool  #: the input did not end with a whole data section, footer and magic
    bytes_discarded: int  #: input bytes past the last whole record that was kept
    first_log_time_ns: int | None
    last_log_time_ns: int | None
    skipped_messages: int = 0  #: messages whose channel record was lost (should be 0)


def recovered_path(path: str | Path) -> Path:
    """``<name>.recovered.mcap`` beside ``<name>.mcap``."""
    path = Path(path)
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name
    return path.with_name(stem + ".recovered.mcap")


def _records(f: BinaryIO, size: int, state: dict) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of each whole top-level record after the magic; stops at the tail.
    state["end"] is the offset just past the last whole record yielded."""
    pos = len(MCAP_MAGIC)
    state["end"] = pos
    while True:
        head = f.read(_RECORD_HEAD.size)
        if len(head) < _RECORD_HEAD.size:
            return
        opcode, length = _RECORD_HEAD.unpack(head)
        if length > size - pos - _RECORD_HEAD.size:
            return  # cut off inside this record
        body = f.read(length)
        if len(body) < length:
            return
        pos += _RECORD_HEAD.size + length
        state["end"] = pos
        yield opcode, body


def _parse(opcode: int, body: bytes):
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.MESSAGE:
        return Message.read(stream, len(body))
    cls = {
        Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.CHUNK: Chunk,
        Opcode.METADATA: Metadata, Opcode.ATTACHMENT: Attachment, Opcode.DATA_END: DataEnd,
    }.get(opcode)
    return cls.read(stream) if cls is not None else None  # indexes, summary records: rebuilt


class _Copier:
    """Re-registers schemas and channels in the output (ids may differ) and copies records."""

    def __init__(self, writer: Writer, stream: BinaryIO):
        self.writer = writer
        self.stream = stream
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}
        self.counts = {"messages": 0, "metadata": 0, "attachments": 0, "chunks": 0, "skipped": 0}
        self.first: int | None = None
        self.last: int | None = None

    def record(self, rec) -> None:
        w = self.writer
        if isinstance(rec, Schema):
            if rec.id not in self.schema_ids:
                self.schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            if rec.id not in self.channel_ids:
                sid = self.schema_ids.get(rec.schema_id, 0) if rec.schema_id else 0
                if rec.schema_id and not sid:
                    logger.warning("channel %s refers to a lost schema %d: kept without schema",
                                   rec.topic, rec.schema_id)
                self.channel_ids[rec.id] = w.register_channel(rec.topic, rec.message_encoding, sid,
                                                              dict(rec.metadata))
        elif isinstance(rec, Message):
            cid = self.channel_ids.get(rec.channel_id)
            if cid is None:
                self.counts["skipped"] += 1
                return
            w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
            self.counts["messages"] += 1
            self.first = rec.log_time if self.first is None else min(self.first, rec.log_time)
            self.last = rec.log_time if self.last is None else max(self.last, rec.log_time)
        elif isinstance(rec, Metadata):
            w.add_metadata(rec.name, dict(rec.metadata))
            self.counts["metadata"] += 1
        elif isinstance(rec, Attachment):
            w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
            self.counts["attachments"] += 1

    def chunk(self, records: list) -> None:
        for rec in records:
            self.record(rec)
        end_chunk(self.writer, self.stream)  # keep the input's chunk boundaries
        self.counts["chunks"] += 1


def _copy(path: Path, header: Header, records: Iterator, state: dict, part: Path, kept_end: int):
    """Copy every whole record into ``part``; returns (copier, data_end_seen, kept_end)."""
    data_end_seen = False
    with open(part, "wb") as dst:
        writer = Writer(dst, compression=CompressionType.ZSTD)
        writer.start(profile=header.profile, library=header.library)
        copier = _Copier(writer, dst)
        for opcode, body in records:
            try:
                rec = _parse(opcode, body)
                inner = breakup_chunk(rec, validate_crc=True) if isinstance(rec, Chunk) else None
            except _DAMAGE as exc:
                logger.warning("%s: damaged record (opcode 0x%02x) at the tail: %s", path, opcode, exc)
                break
            if isinstance(rec, DataEnd):
                data_end_seen = True
                kept_end = state["end"]
                break
            if inner is not None:
                copier.chunk(inner)
            elif rec is not None:
                copier.record(rec)
            kept_end = state["end"]
        writer.finish()
    return copier, data_end_seen, kept_end


def recover(path: str | Path, output: str | Path | None = None) -> RecoverResult:
    """Write ``<name>.recovered.mcap`` (or ``output``) from a possibly truncated recording.

    Raises LogNotFoundError, NotMcapError, TruncatedLogError (not even a whole header),
    or OSError when the output cannot be written.
    """
    path = Path(path)
    out = Path(output) if output is not None else recovered_path(path)
    if out.resolve() == path.resolve():
        raise LogError(f"{path}: recovering onto itself")
    size, complete = check_mcap_file(path)
    part = out.with_name(out.name + ".part")
    state: dict = {}
    with open(path, "rb") as src:
        src.seek(len(MCAP_MAGIC))
        records = _records(src, size, state)
        first = next(records, None)
        header = None
        if first is not None and first[0] == Opcode.HEADER:
            try:
                header = _parse(*first)
            except _DAMAGE:
                header = None
        if header is None:
            raise TruncatedLogError(f"{path}: no whole MCAP header, nothing to recover")
        kept_end = state["end"]
        try:
            copier, data_end_seen, kept_end = _copy(path, header, records, state, part, kept_end)
        except BaseException:
            part.unlink(missing_ok=True)
            raise
    os.replace(part, out)
    counts = copier.counts
    return RecoverResult(
        source=path, output=out, messages=counts["messages"], schemas=len(copier.schema_ids),
        channels=len(copier.channel_ids), metadata=counts["metadata"], attachments=counts["attachments"],
        chunks=counts["chunks"], truncated=not (complete and data_end_seen),
        bytes_discarded=0 if complete and data_end_seen else size - kept_end,
        first_log_time_ns=copier.first, last_log_time_ns=copier.last,
        skipped_messages=counts["skipped"])
