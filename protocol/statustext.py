"""STATUSTEXT reassembly: the one place the chunks of a long STATUSTEXT become one text. Pure.

MAVLink 2's STATUSTEXT carries at most 50 bytes of text. A longer text goes out as
chunks sharing one nonzero `id`, numbered by `chunk_seq` from 0; every chunk but the last
is a full 50 bytes, and the last is shorter (an empty one ends a text whose length is a
multiple of 50): a text ends at its first NUL byte (protocol.telemetry.statustext
writes them so). A message with `id` 0 is a whole text by itself.

`StatustextAssembler.feed(fields)` takes one message's fields (anything with
`severity`, `text`, `id`, `chunk_seq`: a pymavlink message, a decoded JSON record, a
`StatustextFields`) and returns the whole text once it is complete, else None.
Chunks may arrive out of order; a text whose last chunk never comes is dropped once
`max_pending` newer ids are waiting (a lost frame must not hold memory forever). A
chunk id seen twice before completing restarts that text only if chunk 0 arrives again.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Protocol

#: bytes of text in one STATUSTEXT
CHUNK_BYTES = 50


class StatustextLike(Protocol):
    severity: int
    text: str | bytes


@dataclass(frozen=True, slots=True)
class StatustextFields:
    """The fields of one STATUSTEXT that reassembly needs (from a log record, for example)."""

    severity: int
    text: str | bytes
    id: int = 0
    chunk_seq: int = 0


@dataclass(frozen=True, slots=True)
class Statustext:
    """One whole STATUSTEXT: the severity of its first chunk and its text."""

    severity: int
    text: str


def _raw(text: str | bytes) -> bytes:
    """A text field as bytes, up to its first NUL (pymavlink gives str or bytes)."""
    data = text.encode("utf-8", errors="replace") if isinstance(text, str) else bytes(text)
    cut = data.find(b"\0")
    return data if cut < 0 else data[:cut]


def _decode(data: bytes) -> str:
    return data.decode("utf-8", errors="replace")


def _get(fields: Any, name: str, default: Any = 0) -> Any:
    if isinstance(fields, dict):
        return fields.get(name, default)
    return getattr(fields, name, default)


class StatustextAssembler:
    """Reassembles chunked STATUSTEXTs (see the module docstring). Not thread-safe: one feeder."""

    def __init__(self, max_pending: int = 16) -> None:
        self._max_pending = int(max_pending)
        #: chunk id -> (severity, {chunk_seq: bytes}, last chunk_seq or None)
        self._pending: OrderedDict[int, tuple[int, dict[int, bytes], int | None]] = OrderedDict()

    def feed(self, fields: Any) -> str | None:
        """The whole text once `fields` completes one, else None."""
        done = self.feed_message(fields)
        return None if done is None else done.text

    def feed_message(self, fields: Any) -> Statustext | None:
        """As `feed`, with the severity: a `Statustext` once complete, else None."""
        severity = int(_get(fields, "severity", 6) or 0)
        data = _raw(_get(fields, "text", b""))
        chunk_id = int(_get(fields, "id", 0) or 0)
        if chunk_id == 0:
            return Statustext(severity, _decode(data))
        seq = int(_get(fields, "chunk_seq", 0) or 0)
        entry = self._pending.get(chunk_id)
        if entry is None or (seq == 0 and 0 in entry[1]):
            entry = (severity, {}, None)
        sev0, parts, last = entry
        parts[seq] = data
        if len(data) < CHUNK_BYTES:
            last = seq
        if seq == 0:
            sev0 = severity
        self._pending[chunk_id] = (sev0, parts, last)
        self._pending.move_to_end(chunk_id)
        if last is not None and all(i in parts for i in range(last + 1)):
            del self._pending[chunk_id]
            return Statustext(sev0, _decode(b"".join(parts[i] for i in range(last + 1))))
        while len(self._pending) > self._max_pending:
            self._pending.popitem(last=False)
        return None

    def pending(self) -> int:
        """Texts waiting for more chunks."""
        return len(self._pending)

    def clear(self) -> None:
        self._pending.clear()
