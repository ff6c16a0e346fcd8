"""Record decoding of the MCAP logs: the messages of one chunk, and the top-level records of
any file (docs/architecture.md, "The logs"). The reader (logio.reader) orders and decodes
what these give; recovery (logio.recover) copies what they give.

- ``chunk_messages_parsed`` / ``chunk_messages_scanned`` / ``chunk_messages_indexed``: the
  wanted channels' messages of one chunk inside a time window, in file order, as
  mcap.records.Message objects (bytes untouched): through mcap's record parser; through a
  struct scan of the chunk's records (~10x faster); through the chunk's message indexes
  (a recording's 32 events among 65,000 frames: 32 messages, not a scan of every record),
  the scan when an index is missing or does not point at messages.
- ``scan_records``: the whole top-level records of any MCAP file (recovery);
  ``parse_record`` and ``chunk_records`` turn one into mcap.records objects, ``chunk_items``
  a chunk into its schemas and channels and its messages as tuples (a struct scan);
  ``chunks_end_ns``: how far in log time the whole chunks of a file being written reach.

``DAMAGE_ERRORS``: what damaged bytes can raise while being parsed or decompressed.
"""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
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
from mcap.stream_reader import breakup_chunk, get_chunk_data_stream

from logio.errors import DamagedLogError

if TYPE_CHECKING:
    from logio.reader import LogReader

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")
# What damaged bytes can raise while being parsed or decompressed.
DAMAGE_ERRORS = (McapError, struct.error, ValueError, UnicodeDecodeError, zstandard.ZstdError, RuntimeError,
                 EOFError, KeyError)


# --- the messages of one chunk ----------------------------------------------------------------

def chunk_messages_parsed(log: LogReader, ci: ChunkIndex, wanted: set[int], start_ns: int | None,
                          end_ns: int | None) -> list[Message]:
    """The wanted messages of one chunk inside the window, in file order."""
    log.stream.seek(ci.chunk_start_offset + 9)  # past the record's opcode and length
    chunk = Chunk.read(ReadDataStream(log.stream))
    log.chunks_read += 1
    return [r for r in breakup_chunk(chunk) if isinstance(r, Message) and r.channel_id in wanted
            and (start_ns is None or r.log_time >= start_ns) and (end_ns is None or r.log_time < end_ns)]


_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log_time, publish_time


def chunk_messages_scanned(log: LogReader, ci: ChunkIndex, wanted: set[int], start_ns: int | None,
                           end_ns: int | None) -> list[Message]:
    """chunk_messages_parsed by a struct scan of the chunk's records (Message objects only for the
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


def chunk_messages_indexed(log: LogReader, ci: ChunkIndex, wanted: set[int], start_ns: int | None,
                           end_ns: int | None) -> list[Message]:
    """chunk_messages_parsed through the chunk's message indexes: Message objects for the wanted
    channels' entries only (a recording's 32 events among 60,000 frames cost 32, not a scan
    of every record); the struct scan when an index is missing or does not point at messages."""
    offsets = ci.message_index_offsets
    cids = [cid for cid in wanted if cid in offsets] if offsets else []
    if not offsets or not cids:
        return chunk_messages_scanned(log, ci, wanted, start_ns, end_ns)
    buf = log.read_chunk(ci)
    f = log.stream
    places: list[int] = []
    for cid in cids:
        f.seek(offsets[cid])
        head = f.read(_INDEX_HEAD.size)
        if len(head) != _INDEX_HEAD.size:
            return chunk_messages_scanned(log, ci, wanted, start_ns, end_ns)
        op, _, index_cid, nbytes = _INDEX_HEAD.unpack(head)
        entries = f.read(nbytes)
        if op != Opcode.MESSAGE_INDEX or index_cid != cid or len(entries) != nbytes or nbytes % 16:
            return chunk_messages_scanned(log, ci, wanted, start_ns, end_ns)
        places.extend(struct.unpack_from(f"<{nbytes // 8}Q", entries)[1::2])
    places.sort()  # file order
    out: list[Message] = []
    n, message_op = len(buf), Opcode.MESSAGE
    head_s, msg_head = _RECORD_HEAD, _MESSAGE_HEAD
    for at in places:
        if at + 31 > n:
            return chunk_messages_scanned(log, ci, wanted, start_ns, end_ns)
        op, length = head_s.unpack_from(buf, at)
        body = at + 9
        end = body + length
        if op != message_op or end > n or length < 22:
            return chunk_messages_scanned(log, ci, wanted, start_ns, end_ns)
        cid, seq, lt, pt = msg_head.unpack_from(buf, body)
        if cid in wanted and (start_ns is None or lt >= start_ns) and (end_ns is None or lt < end_ns):
            out.append(Message(channel_id=cid, sequence=seq, log_time=lt, publish_time=pt, data=buf[body + 22:end]))
    return out


# --- top-level records (recovery) ------------------------------------------------------------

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


def chunks_end_ns(path: str | Path) -> int | None:
    """The latest message end time of the whole chunk records in an MCAP file, one still being
    written included (None: no whole chunk yet, or not readable): the records' heads only, each
    body skipped, so that a reader waiting for a writer in another process can poll it."""
    last: int | None = None
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            pos = len(MCAP_MAGIC)
            f.seek(pos)
            while True:
                head = f.read(_RECORD_HEAD.size + 16)
                if len(head) < _RECORD_HEAD.size:
                    return last
                opcode, length = _RECORD_HEAD.unpack_from(head)
                end = pos + _RECORD_HEAD.size + length
                if end > size:
                    return last  # cut off inside this record (being written)
                if opcode == Opcode.CHUNK and len(head) == _RECORD_HEAD.size + 16:
                    _, end_ns = _CHUNK_TIMES.unpack_from(head, _RECORD_HEAD.size)
                    last = end_ns if last is None else max(last, end_ns)
                pos = end
                f.seek(pos)
    except OSError:
        return last


_CHUNK_TIMES = struct.Struct("<QQ")  # a chunk record's message_start_time, message_end_time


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


#: a message inside a chunk as chunk_items gives it: (channel id, sequence, log_time, publish_time, data)
MessageTuple = tuple[int, int, int, int, bytes]


def chunk_items(chunk: Chunk) -> list[McapRecord | MessageTuple]:
    """chunk_records with each message as a MessageTuple (its bytes a copy, as Message.read's):
    a struct scan of the records, mcap's parser for the schemas and channels only (recovery
    copies every message of a log: mcap's parser for each was most of its time). Raises one of
    DAMAGE_ERRORS, as chunk_records does, for a CRC mismatch or a record cut off."""
    stream, n = get_chunk_data_stream(chunk, validate_crc=True)
    buf = stream.read(n)
    out: list[McapRecord | MessageTuple] = []
    at, message_op = 0, Opcode.MESSAGE
    head, msg_head = _RECORD_HEAD, _MESSAGE_HEAD
    while at < n:
        op, length = head.unpack_from(buf, at)
        body = at + 9
        at = body + length
        if at > n:
            raise EOFError(f"a record of {length} bytes runs past the end of its chunk")
        if op == message_op:
            if length < msg_head.size:
                raise EOFError(f"a message record of {length} bytes (at least {msg_head.size})")
            cid, seq, lt, pt = msg_head.unpack_from(buf, body)
            out.append((cid, seq, lt, pt, buf[body + msg_head.size:at]))
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
            rec = (Schema if op == Opcode.SCHEMA else Channel).read(ReadDataStream(io.BytesIO(buf[body:at])))
            out.append(rec)
        # any other record in a chunk is skipped, as mcap's breakup_chunk skips it
    return out
