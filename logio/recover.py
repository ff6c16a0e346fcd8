"""Recovery of a log whose writer was killed (``gcs recover LOG.mcap``): rebuild a valid,
indexed ``LOG.recovered.mcap`` (docs/architecture.md, "The logs").

Built on the reader's record scanning (logio.records.scan_records): every whole record
is kept (schemas, channels, messages, metadata, attachments), in order, with the
input's chunk boundaries, written through logio.writer.McapWriter; the scan stops at the
first cut-off or damaged record (the tail). Both writers seal a chunk at least every
second of log time, so about the last second is lost.

An intact file (footer, summary and every chunk whole) has nothing to recover: nothing
is written and the result says so (``RecoverResult.intact``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, Chunk, DataEnd, Header, McapRecord, Message, Metadata, Schema

from logio.errors import LogError, TruncatedLogError
from logio.reader import check_mcap_file, open_log
from logio.records import DAMAGE_ERRORS, MCAP_MAGIC, MessageTuple, RawRecord, chunk_items, parse_record, scan_records
from logio.writer import McapWriter

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecoverResult:
    """What recover() did. Times are log times (ns); bytes are of the input file.

    intact: the input was already a whole, indexed file, so nothing was written
    (``output`` is None then and the counts are the input's).
    """

    source: Path
    output: Path | None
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
    intact: bool = False

    def describe(self) -> str:
        """One line for the user."""
        if self.intact:
            return (f"{self.source}: nothing to recover, the file is whole and indexed "
                    f"({self.messages} messages in {self.chunks} chunks); nothing written")
        span = ""
        if self.first_log_time_ns is not None and self.last_log_time_ns is not None:
            span = f", {(self.last_log_time_ns - self.first_log_time_ns) / 1e9:.1f} s"
        tail = f"; {self.bytes_discarded} bytes of a cut tail dropped" if self.truncated else ""
        return f"{self.output}: {self.messages} messages in {self.chunks} chunks{span}{tail}"


def recovered_path(path: str | Path) -> Path:
    """``<name>.recovered.mcap`` beside ``<name>.mcap``."""
    path = Path(path)
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name
    return path.with_name(stem + ".recovered.mcap")


class _Copier:
    """Re-registers schemas and channels in the output (ids may differ) and copies records."""

    def __init__(self, writer: McapWriter):
        self.writer = writer
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}
        self.messages = self.metadata = self.attachments = self.chunks = self.skipped = 0
        self.first: int | None = None
        self.last: int | None = None

    def record(self, rec: object) -> None:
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
                self.skipped += 1
                return
            w.add(cid, rec.log_time, rec.publish_time, bytes(rec.data), rec.sequence)
            self.messages += 1
            self.first = rec.log_time if self.first is None else min(self.first, rec.log_time)
            self.last = rec.log_time if self.last is None else max(self.last, rec.log_time)
        elif isinstance(rec, Metadata):
            w.add_metadata(rec.name, dict(rec.metadata))
            self.metadata += 1
        elif isinstance(rec, Attachment):
            w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
            self.attachments += 1

    def chunk(self, records: list[McapRecord | MessageTuple]) -> None:
        """A chunk's records (chunk_items: the messages as tuples), then the chunk sealed."""
        add = self.writer.add
        ids = self.channel_ids
        first, last = self.first, self.last
        for rec in records:
            if type(rec) is tuple:
                cid_in, seq, lt, pt, data = rec
                cid = ids.get(cid_in)
                if cid is None:
                    self.skipped += 1
                    continue
                add(cid, lt, pt, data, seq)
                self.messages += 1
                if first is None or lt < first:
                    first = lt
                if last is None or lt > last:
                    last = lt
            else:
                self.record(rec)
        self.first, self.last = first, last
        self.writer.end_chunk()  # keep the input's chunk boundaries
        self.chunks += 1


def _is_intact(path: Path) -> RecoverResult | None:
    """The result for a whole, indexed file (every chunk readable), else None."""
    try:
        with open_log(path) as log:
            summary = log.summary
            if summary is None or summary.statistics is None:
                return None
            for ci in summary.chunk_indexes:
                log.read_chunk(ci)
            st = summary.statistics
            return RecoverResult(
                source=path, output=None, messages=st.message_count, schemas=st.schema_count,
                channels=st.channel_count, metadata=st.metadata_count, attachments=st.attachment_count,
                chunks=st.chunk_count, truncated=False, bytes_discarded=0,
                first_log_time_ns=st.message_start_time if st.message_count else None,
                last_log_time_ns=st.message_end_time if st.message_count else None, intact=True)
    except (LogError, *DAMAGE_ERRORS):
        return None


def recover(path: str | Path, output: str | Path | None = None) -> RecoverResult:
    """Write ``<name>.recovered.mcap`` (or ``output``) from a truncated log; for an intact
    one write nothing and return ``intact=True``.

    Raises LogNotFoundError, NotMcapError, TruncatedLogError (not even a whole header),
    LogError (output = input), or OSError when the output cannot be written.
    """
    path = Path(path)
    out = Path(output) if output is not None else recovered_path(path)
    if out.resolve() == path.resolve():
        raise LogError(f"{path}: recovering onto itself")
    size, complete = check_mcap_file(path)
    if complete:
        intact = _is_intact(path)
        if intact is not None:
            return intact
    part = out.with_name(out.name + ".part")
    with open(path, "rb") as src:
        src.seek(len(MCAP_MAGIC))
        records = scan_records(src, size)
        first = next(records, None)
        header = None
        if first is not None:
            try:
                header = parse_record(first)
            except DAMAGE_ERRORS:
                header = None
        if first is None or not isinstance(header, Header):
            raise TruncatedLogError(f"{path}: no whole MCAP header, nothing to recover")
        try:
            copier, data_end_seen, kept_end = _copy(path, header, first, records, part)
        except BaseException:
            part.unlink(missing_ok=True)
            raise
    os.replace(part, out)
    whole = complete and data_end_seen
    return RecoverResult(
        source=path, output=out, messages=copier.messages, schemas=len(copier.schema_ids),
        channels=len(copier.channel_ids), metadata=copier.metadata, attachments=copier.attachments,
        chunks=copier.chunks, truncated=not whole, bytes_discarded=0 if whole else size - kept_end,
        first_log_time_ns=copier.first, last_log_time_ns=copier.last, skipped_messages=copier.skipped)


def _copy(path: Path, header: Header, first: RawRecord, records: Iterator[RawRecord],
          part: Path) -> tuple[_Copier, bool, int]:
    """Copy every whole record into ``part``; returns (copier, data_end_seen, kept_end)."""
    data_end_seen = False
    kept_end = first.end
    with open(part, "wb", buffering=0) as dst:
        writer = McapWriter(dst, library=header.library, profile=header.profile)
        copier = _Copier(writer)
        for raw in records:
            try:
                rec = parse_record(raw)
                inner = chunk_items(rec) if isinstance(rec, Chunk) else None
            except DAMAGE_ERRORS as exc:
                logger.warning("%s: damaged record (opcode 0x%02x) at offset %d: %s", path, raw.opcode,
                               raw.offset, exc)
                break
            if isinstance(rec, DataEnd):
                data_end_seen = True
                kept_end = raw.end
                break
            if inner is not None:
                copier.chunk(inner)
            elif rec is not None:
                copier.record(rec)
            kept_end = raw.end
        writer.finish()
    return copier, data_end_seen, kept_end
