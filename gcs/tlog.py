"""MAVProxy's telemetry log (.tlog) to and from a GCS recording.

A tlog is a sequence of (8-byte big-endian uint64: microseconds since the Unix epoch,
then one MAVLink frame's bytes). Export writes the raw channels (/mavlink/raw/rx and
/mavlink/raw/tx) in log-time order; import splits the frames by their headers, decodes
each with pymavlink's parser (robust parsing: a bad frame is kept raw, not lost), and
writes the raw and decoded channels through the recorder's own encoding. Frames from
system 255 (the GCS) are 'tx', the others 'rx'. export -> import -> export gives the same
bytes (log times are kept to the microsecond; signed frames are kept byte for byte).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from pymavlink.dialects.v20 import common as mavlink

from gcs.recorder import MavlinkLogWriter
from logio.errors import LogNotFoundError, TlogFormatError
from logio.reader import iter_messages
from protocol.link import GCS_SYSID
from protocol.logschema import RAW_RX_TOPIC, RAW_TX_TOPIC
from protocol.signing import SIGNATURE_BYTES

_TS = struct.Struct(">Q")
_V1, _V2 = 0xFE, 0xFD


@dataclass(frozen=True)
class TlogImportResult:
    """What import_tlog wrote: frames (raw messages), decoded (messages on decoded
    channels), undecoded (bad CRC / unknown id: raw only), truncated (a cut last frame)."""

    frames: int
    decoded: int
    undecoded: int
    truncated: bool


def frame_length(header: bytes) -> int:
    """Length of the MAVLink frame whose first bytes (>= 3) are given: v2 is 12 + payload
    (+13 when signed), v1 is 8 + payload. Raises TlogFormatError for a bad start byte."""
    magic = header[0]
    if magic == _V2:
        return 12 + header[1] + (SIGNATURE_BYTES if header[2] & mavlink.MAVLINK_IFLAG_SIGNED else 0)
    if magic == _V1:
        return 8 + header[1]
    raise TlogFormatError(f"byte 0x{magic:02x} where a MAVLink frame should start")


def frame_direction(frame: bytes) -> str:
    """'tx' for a frame from the GCS (srcSystem 255), else 'rx'."""
    sysid = frame[5] if frame[0] == _V2 else frame[3]
    return "tx" if sysid == GCS_SYSID else "rx"


def export_tlog(mcap_path: str | Path, tlog_path: str | Path) -> int:
    """Write the recording's raw frames as a tlog; returns the number of frames."""
    tlog_path = Path(tlog_path)
    part = tlog_path.with_name(tlog_path.name + ".part")
    n = 0
    try:
        with open(part, "wb") as out:
            pack = _TS.pack
            for topic, log_time, _, frame in iter_messages(mcap_path, [RAW_RX_TOPIC, RAW_TX_TOPIC]):
                if not isinstance(frame, bytes):
                    raise TlogFormatError(f"{mcap_path}: {topic} holds decoded JSON, not raw frames")
                out.write(pack(log_time // 1000))
                out.write(frame)
                n += 1
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    os.replace(part, tlog_path)
    return n


def iter_tlog(f: BinaryIO) -> Generator[tuple[int, bytes], None, bool]:
    """(timestamp in us since the epoch, frame bytes) of each whole record; a cut last
    record ends the iteration (the generator's return value is True then)."""
    offset = 0
    while True:
        ts = f.read(_TS.size)
        if not ts:
            return False
        head = f.read(3)
        if len(ts) < _TS.size or len(head) < 3:
            return True
        try:
            length = frame_length(head)
        except TlogFormatError as exc:
            raise TlogFormatError(f"offset {offset + _TS.size}: {exc}") from None
        rest = f.read(length - 3)
        if len(rest) < length - 3:
            return True
        yield _TS.unpack(ts)[0], head + rest
        offset += _TS.size + length


def import_tlog(tlog_path: str | Path, mcap_path: str | Path,
                metadata: dict[str, Any] | None = None) -> TlogImportResult:
    """Write a GCS recording from a tlog (log_time = the tlog's timestamp, us -> ns).

    metadata: added to the "rdcdrc" metadata record (which names the source tlog).
    Raises LogNotFoundError, TlogFormatError (not a tlog), OSError (output).
    """
    tlog_path, mcap_path = Path(tlog_path), Path(mcap_path)
    if not tlog_path.is_file():
        raise LogNotFoundError(f"{tlog_path}: no such tlog")
    parser = _new_parser()
    decoded = undecoded = frames = 0
    part = mcap_path.with_name(mcap_path.name + ".part")
    meta = {"source": "tlog", "tlog": tlog_path.name, **(metadata or {})}
    try:
        with open(tlog_path, "rb") as src, open(part, "wb") as dst:
            core = MavlinkLogWriter(dst, meta)
            records = iter_tlog(src)
            truncated = False
            while True:
                try:
                    ts_us, frame = next(records)
                except StopIteration as stop:
                    truncated = bool(stop.value)
                    break
                msgs = parser.parse_buffer(frame)
                if parser.buf_len():  # a frame the parser did not consume whole: start afresh
                    parser = _new_parser()
                msg = msgs[0] if msgs and len(msgs) == 1 else None
                if msg is not None and msg.get_type() != "BAD_DATA" and not msg.get_type().startswith("UNKNOWN_"):
                    decoded += 1
                else:
                    msg = None
                    undecoded += 1
                core.write_frame(frame_direction(frame), frame, msg, ts_us * 1000)
                frames += 1
            core.finish()
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    os.replace(part, mcap_path)
    return TlogImportResult(frames=frames, decoded=decoded, undecoded=undecoded, truncated=truncated)


def _new_parser() -> mavlink.MAVLink:
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser
