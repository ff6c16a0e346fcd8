"""The column path of the MCAP reader: JSON topics' fields as numpy columns
(docs/architecture.md, "The logs"). Built on logio.reader (open logs, iter_messages).

- ``read_series``: one topic's fields as numpy columns, from iter_messages.
- ``read_columns``: several topics' fields as columns in one pass over the chunks (the
  fast column path: each chunk decompressed once, a chunk's messages of one topic decoded
  in one orjson call straight from the message index offsets); a topic it cannot take
  (null values, ragged vectors) falls back to read_series, with the same result.
  ``read_columns_detailed`` also says which topics took the fast path.

Non-finite strings ("NaN", "Infinity", "-Infinity") of a marked field become floats, and
``null`` becomes NaN. Errors as logio.reader's (logio.errors).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.opcode import Opcode

from logio.errors import DamagedLogError, LogError, recover_hint
from logio.reader import LogReader, iter_messages, opened_log
from logio.records import DAMAGE_ERRORS
from logio.schema import has_non_finite_marker, restore_non_finite
from protocol.logschema import MESSAGE_ENCODING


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
    with opened_log(source) as log:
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
                if set(map(type, vals)) != {list} or set(map(len, vals)) != {width}:  # two passes in C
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

