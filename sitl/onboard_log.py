"""The onboard log ``logs/sitl-<UTC time>.mcap`` (docs/architecture.md, "The logs").

Channels: ``/fc/control`` and ``/fc/truth`` once per 1 ms tick, ``/fc/loop`` once a
second, JSON messages with the jsonschema schemas of protocol/logschema.py; log_time =
publish_time = vehicle time t_ns (ns since boot). ``/fc/truth`` carries ``saturated``
(the mixer clipped a rotor command on that tick). ``/fc/events`` (registered at its first
message, so a flight without failures has only the three channels): one message per failure
injected or cleared (sitl/failures.py), at the first tick it acts on, with ``t_ns``, ``text``
(the STATUSTEXT's), ``motor_thrust_scale`` (4 floats, 1.0 = OK) and ``gyro`` (OK, STUCK,
GARBAGE, DELAYED): the faults active after it (docs/failures.md). A metadata record "rdcdrc" holds the
vehicle's identity (``sysid``, ``compid``: the report pairs a recording's flight with its
onboard log by them) and the caller's dict (values as strings).

Written through logio.writer (the one MCAP writing path): chunks of one whole second of
vehicle time ([k s, k+1 s)) or 8 MiB, so the same records give the same bytes whichever
mode wrote them, and a killed SITL loses at most the chunk in progress (about 1 s).

Two modes:
- ``background=True`` (live SITL): ``append`` only queues the record (well under a
  microsecond); logio's BackgroundWriter thread encodes with orjson and writes, yielding
  the GIL between small slices so the 1 kHz loop's thread is not held back
  (docs/architecture.md, "Timing and threads").
- ``background=False`` (offline runner, lockstep): ``append`` encodes in the caller; a
  sealed chunk is compressed and written by the writer's sealer thread (zstd releases the
  GIL, so that runs on the other core), write errors surfacing at the next chunk or close.

Write errors (OSError: full disk, unwritable folder) are caught, counted, reported
through ``error``/``on_error``, and never raised into the caller; the file is then cut
back to its last whole chunk and closed with a summary when the disk allows it (else it
stays recoverable with ``gcs recover``).
"""

from __future__ import annotations

import logging
import operator
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import orjson

from logio.writer import (
    JSON_OPTIONS,
    BackgroundWriter,
    McapWriter,
    chunk_header_bytes,
    default_log_path,
    json_default,
    message_index_bytes,
)
from protocol.link import VEHICLE_COMPID, VEHICLE_SYSID
from protocol.logschema import (
    CONTROL_SCHEMA,
    LOOP_SCHEMA,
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

__all__ = ["EVENTS_SCHEMA", "TOPIC_EVENTS", "OnboardLog", "chunk_header_bytes", "default_log_path",
           "message_index_bytes"]

logger = logging.getLogger(__name__)

LIBRARY = "rdcdrc-onboard-log/2 (logio)"
SLICE = 16  #: background writer: items encoded per slice (~70 us holding the GIL), then a pause
MAX_QUEUE = 120_000  #: queued items (2 min of ticks) before append counts drops

CH_CONTROL, CH_TRUTH, CH_LOOP = 1, 2, 3

#: failures injected or cleared (registered on first use)
TOPIC_EVENTS = "/fc/events"
EVENTS_SCHEMA = {
    "title": "fc.FaultEvent",
    "type": "object",
    "properties": {
        "t_ns": {"type": "integer"},
        "text": {"type": "string"},
        "motor_thrust_scale": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
        "gyro": {"type": "string", "enum": ["OK", "STUCK", "GARBAGE", "DELAYED"]},
    },
    "required": ["t_ns", "text", "motor_thrust_scale", "gyro"],
}


_CHANNELS = (
    (CH_CONTROL, TOPIC_CONTROL, CONTROL_SCHEMA),
    (CH_TRUTH, TOPIC_TRUTH, TRUTH_SCHEMA),
    (CH_LOOP, TOPIC_LOOP, LOOP_SCHEMA),
)


def _open_unbuffered(path: Path) -> BinaryIO:
    return open(path, "wb", buffering=0)


class OnboardLog:
    """The 1 kHz onboard log (see the module docstring).

    path: the .mcap file to create (its folder must exist). metadata: written as the
    "rdcdrc" metadata record after the vehicle's sysid and compid (which it may override),
    values converted to strings. background: True for the live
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
        self.ticks = 0
        self.background = background
        self._dropped = 0
        self._on_error = on_error
        self._failed = False
        self._closed = False
        self._last_t = 0
        self._w: McapWriter | None = None
        self._stream: BinaryIO | None = None
        self._bg: BackgroundWriter | None = None
        self._dumps = orjson.dumps
        try:
            self._stream = (opener or _open_unbuffered)(self.path)
            # encoding in the caller's thread: chunks are compressed and written on the other core
            w = McapWriter(self._stream, library=LIBRARY, seal_in_thread=not background)
            sids = [w.register_schema(str(schema.get("title", topic)), SCHEMA_ENCODING, orjson.dumps(schema))
                    for _, topic, schema in _CHANNELS]
            for (cid, topic, _), sid in zip(_CHANNELS, sids):
                if w.register_channel(topic, MESSAGE_ENCODING, sid) != cid:
                    raise RuntimeError("onboard log: channel ids out of order")  # pragma: no cover - a bug
            w.add_metadata(METADATA_NAME, metadata_strings({"sysid": VEHICLE_SYSID, "compid": VEHICLE_COMPID,
                                                            **metadata}))
            self._w = w
        except OSError as exc:
            self._fail(exc)
            return
        if background:
            self._bg = BackgroundWriter("onboard-log", self._encode_unguarded, on_finish=w.finish,
                                        on_error=self._fail, max_queue=MAX_QUEUE, slice_len=SLICE)

    # -- the caller's side ----------------------------------------------------
    def append(self, record: TickRecord) -> None:
        """Log one tick (both /fc/control and /fc/truth). Never raises on write errors."""
        bg = self._bg
        if bg is not None:
            bg.put(record)
        elif self._failed or self._closed:
            self._dropped += 1
        else:
            try:
                self._encode_tick(record)
            except OSError as exc:
                self._fail(exc)

    def append_loop(self, stats: dict) -> None:
        """Log the loop's timing statistics (/fc/loop, LOOP_SCHEMA fields; t_ns = vehicle
        time in ns, else the last tick's time). Call once a second."""
        item = dict(stats)
        if self._bg is not None:
            self._bg.put(item)
        elif not (self._failed or self._closed):
            self._encode(item)

    @property
    def dropped(self) -> int:
        return self._dropped + (self._bg.dropped if self._bg is not None else 0)

    def close(self) -> None:
        """Write everything still queued, the summary and the footer; close the file."""
        if self._closed:
            return
        self._closed = True
        if self._bg is not None:
            self._bg.close()
        elif not self._failed and self._w is not None:
            try:
                self._w.finish()
            except OSError as exc:
                self._fail(exc)
        self._close_stream()

    def stats(self) -> dict:
        """ticks logged, messages and chunks written, bytes in the file, dropped ticks,
        queued items, error count and text."""
        w = self._w
        return {
            "ticks": self.ticks,
            "messages": w.message_count if w else 0,
            "chunks": w.chunk_count if w else 0,
            "bytes": w.pos if w else 0,
            "dropped": self.dropped,
            "queued": self._bg.queued if self._bg is not None else 0,
            "error_count": self.error_count,
            "error": self.error,
        }

    def __enter__(self) -> OnboardLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- encoding (the caller's thread, or the writer thread) ---------------------------
    def _encode(self, item) -> None:
        try:
            self._encode_unguarded(item)
        except OSError as exc:
            self._fail(exc)

    def _encode_unguarded(self, item) -> None:
        w = self._w
        if w is None:  # pragma: no cover - nothing is encoded without a file
            return
        add = w.add
        dumps = self._dumps
        if type(item) is dict:
            try:
                t = operator.index(item.get("t_ns", -1))  # int or numpy integer
            except TypeError:
                t = -1
            if t < 0:
                t = self._last_t
            item["t_ns"] = t
            add(CH_LOOP, t, t, dumps(item, default=json_default, option=JSON_OPTIONS))
            return
        self._encode_tick(item)

    def _encode_tick(self, rec: TickRecord) -> None:
        """/fc/control and /fc/truth of one tick (the 1 kHz path: kept short)."""
        w = self._w
        if w is None:  # pragma: no cover - nothing is encoded without a file
            return
        add = w.add
        dumps = self._dumps
        t = rec.t_ns
        add(CH_CONTROL, t, t, dumps(rec.control_fields(), default=json_default, option=JSON_OPTIONS))
        add(CH_TRUTH, t, t, dumps(rec.truth_fields(), default=json_default, option=JSON_OPTIONS))
        if rec.events:
            cid = w.json_channel(TOPIC_EVENTS, EVENTS_SCHEMA)
            for ev in rec.events:
                add(cid, t, t, dumps(ev.fields(t), option=JSON_OPTIONS))
        self._last_t = t
        self.ticks += 1

    def _fail(self, exc: OSError) -> None:
        self.error_count += 1
        if self._failed:
            return
        self._failed = True
        self.error = f"onboard log {self.path}: {exc.strerror or exc}"
        logger.error("%s; logging stopped", self.error)
        if self._w is not None:
            self._w.salvage()
        if self._on_error is not None:
            self._on_error(self.error)

    def _close_stream(self) -> None:
        if self._stream is not None:
            try:
                self._stream.close()
            except OSError as exc:
                self._fail(exc)
            self._stream = None
