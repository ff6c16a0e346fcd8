"""Replay of a GCS recording: windows read through the MCAP index, played on a clock.

No Textual here: `ReplayPlayer.run` is the body of the replay screen's thread worker and
reports through an `emit` callable (the screen posts what it gets as messages, the same
TelemetryBatch / VehicleText messages live telemetry uses). Nothing reads the whole
file: playback reads blocks of about a second of log time ahead of the cursor, a seek
reads the plot window before the new position, the event list reads only the small
/gcs/events and STATUSTEXT channels.

Times: the cursor is in log time (ns, the GCS's wall clock when the frame arrived);
the plots use the vehicle time the messages carry.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from gcs.logerrors import LogError, TruncatedLogError
from gcs.logread import LogFile, iter_messages, open_log
from gcs.tui.telemetry import TELEMETRY_MESSAGES, Sample, decode_message
from protocol.logschema import EVENTS_TOPIC, mavlink_topic

TELEMETRY_TOPICS = tuple(mavlink_topic("rx", n) for n in TELEMETRY_MESSAGES)
TEXT_TOPIC = mavlink_topic("rx", "STATUSTEXT")
HEARTBEAT_TOPIC = mavlink_topic("rx", "HEARTBEAT")
PLAY_TOPICS = TELEMETRY_TOPICS + (TEXT_TOPIC, EVENTS_TOPIC)
SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
SEEK_STEP_S = 5.0
FRAME_S = 0.066


@dataclass(frozen=True, slots=True)
class ReplayEvent:
    """An event to jump to: log time (ns), kind ('statustext', 'scenario_start', ...) and text."""

    log_ns: int
    kind: str
    text: str
    severity: int = 6


@dataclass(frozen=True, slots=True)
class ReplayPosition:
    cursor_ns: int
    start_ns: int
    end_ns: int
    playing: bool
    speed: float

    @property
    def position_s(self) -> float:
        return (self.cursor_ns - self.start_ns) / 1e9

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9


def describe_open_error(exc: BaseException) -> tuple[str, bool]:
    """(message for the user, whether `gcs recover` can help)."""
    if isinstance(exc, TruncatedLogError):
        return str(exc), True
    if isinstance(exc, LogError):
        return str(exc), False
    if isinstance(exc, OSError):
        return f"cannot open the log: {exc.strerror or exc}", False
    return f"cannot read the log: {exc}", False


class StatusTextJoiner:
    """Joins chunked STATUSTEXT (MAVLink 2 id/chunk_seq) from decoded field dicts."""

    def __init__(self) -> None:
        self._parts: dict[int, list[tuple[int, str]]] = {}

    def feed(self, fields: dict) -> tuple[int, str] | None:
        text = str(fields.get("text", "")).split("\0", 1)[0]
        sev = int(fields.get("severity", 6))
        cid = int(fields.get("id", 0) or 0)
        if cid == 0:
            return sev, text
        parts = self._parts.setdefault(cid, [])
        parts.append((int(fields.get("chunk_seq", 0) or 0), text))
        if len(text) >= 50:
            return None
        del self._parts[cid]
        return sev, "".join(t for _, t in sorted(parts))


class ReplaySource:
    """An open recording: its time span, metadata and windowed reads (one thread only)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.log: LogFile = open_log(self.path)  # LogNotFoundError / NotMcapError / TruncatedLogError
        self.size = self.log.size
        self.start_ns = self.log.start_ns or 0
        self.end_ns = self.log.end_ns or self.start_ns
        topics = set(self.log.channels)
        self.play_topics = [t for t in PLAY_TOPICS if t in topics]
        self.metadata = self.log.metadata
        if not any(t in topics for t in TELEMETRY_TOPICS):
            self.log.close()
            raise LogError(f"{self.path}: no telemetry channels (/mavlink/rx/ATTITUDE ...): "
                           "is it a GCS recording? (an onboard log has /fc/control)")

    def read(self, t0_ns: int, t1_ns: int) -> list[tuple[int, str, object]]:
        """(log_ns, topic, payload) with t0 <= log time < t1, in log-time order."""
        if t1_ns <= t0_ns or not self.play_topics:
            return []
        return [(lt, topic, payload) for topic, lt, _pt, payload in
                iter_messages(self.log, self.play_topics, t0_ns, t1_ns)]

    def close(self) -> None:
        self.log.close()


def read_events(path: str | Path) -> list[ReplayEvent]:
    """The recording's /gcs/events and STATUSTEXT messages (only those channels' chunks are read)."""
    out: list[ReplayEvent] = []
    with open_log(path) as log:
        topics = [t for t in (EVENTS_TOPIC, TEXT_TOPIC) if t in log.channels]
        if not topics:
            return out
        joiner = StatusTextJoiner()
        for topic, lt, _pt, payload in iter_messages(log, topics):
            if not isinstance(payload, dict):
                continue
            if topic == TEXT_TOPIC:
                got = joiner.feed(payload)
                if got is not None:
                    out.append(ReplayEvent(lt, "statustext", got[1], got[0]))
            else:
                out.append(ReplayEvent(lt, str(payload.get("kind", "event")), str(payload.get("text", ""))))
    return out


def decode_records(records, joiner: StatusTextJoiner) -> tuple[list[Sample], list[tuple[int, int, str]], list[tuple[int, str, str]]]:
    """Split read records into plot samples, (log_ns, severity, text) and (log_ns, kind, text) events."""
    samples: list[Sample] = []
    texts: list[tuple[int, int, str]] = []
    events: list[tuple[int, str, str]] = []
    for lt, topic, payload in records:
        if not isinstance(payload, dict):
            continue
        if topic == TEXT_TOPIC:
            got = joiner.feed(payload)
            if got is not None:
                texts.append((lt, got[0], got[1]))
        elif topic == EVENTS_TOPIC:
            events.append((lt, str(payload.get("kind", "")), str(payload.get("text", ""))))
        else:
            s = decode_message(topic.rsplit("/", 1)[1], payload)
            if s is not None:
                samples.append(s)
    return samples, texts, events


class ReplayPlayer:
    """Plays a ReplaySource (see the module docstring). Controls are thread-safe.

    emit(kind, payload): kind 'samples' (list[Sample], reset: bool), 'texts', 'events',
    'position' (ReplayPosition), 'end'.
    """

    def __init__(self, source: ReplaySource, emit: Callable[..., None], *, window_s: float = 20.0,
                 clock: Callable[[], float] = time.monotonic, tick_s: float = 1 / 30,
                 speed: float = 1.0, playing: bool = True) -> None:
        self.source = source
        self._emit = emit
        self.window_s = window_s
        self._clock = clock
        self.tick_s = tick_s
        self._lock = threading.Lock()
        self._speed = float(speed)
        self._playing = playing
        self._seek_to: int | None = source.start_ns
        self._step = 0
        self.cursor_ns = source.start_ns
        self._buffer: deque[tuple[int, str, object]] = deque()
        self._buffered_until = source.start_ns
        self._joiner = StatusTextJoiner()
        self.reads = 0  # windows read (tests: no whole-file reads)
        self.read_spans_ns: list[int] = []

    # --- controls (any thread) ---------------------------------------------------------

    @property
    def speed(self) -> float:
        return self._speed

    @property
    def playing(self) -> bool:
        return self._playing

    def play(self) -> None:
        with self._lock:
            if self.cursor_ns >= self.source.end_ns:
                self._seek_to = self.source.start_ns
            self._playing = True

    def pause(self) -> None:
        with self._lock:
            self._playing = False

    def toggle(self) -> bool:
        if self._playing:
            self.pause()
        else:
            self.play()
        return self._playing

    def set_speed(self, speed: float) -> float:
        with self._lock:
            self._speed = min(SPEEDS[-1], max(SPEEDS[0], float(speed)))
            return self._speed

    def change_speed(self, step: int) -> float:
        i = min(range(len(SPEEDS)), key=lambda k: abs(SPEEDS[k] - self._speed))
        return self.set_speed(SPEEDS[max(0, min(len(SPEEDS) - 1, i + step))])

    def seek(self, log_ns: int) -> None:
        with self._lock:
            self._seek_to = int(min(max(log_ns, self.source.start_ns), self.source.end_ns))

    def seek_relative(self, seconds: float) -> None:
        with self._lock:
            base = self._seek_to if self._seek_to is not None else self.cursor_ns
        self.seek(base + int(seconds * 1e9))

    def step(self, frames: int = 1) -> None:
        """One telemetry frame forward (or back); pauses."""
        with self._lock:
            self._playing = False
            self._step += frames

    # --- the worker's loop ---------------------------------------------------------------

    def run(self, cancelled: Callable[[], bool]) -> None:
        last = self._clock()
        last_pos = 0.0
        while not cancelled():
            now = self._clock()
            self.advance(now - last)
            last = now
            if now - last_pos >= 0.1:
                self._emit("position", self.position())
                last_pos = now
            time.sleep(self.tick_s)
        self._emit("position", self.position())

    def position(self) -> ReplayPosition:
        return ReplayPosition(self.cursor_ns, self.source.start_ns, self.source.end_ns, self._playing, self._speed)

    def advance(self, dt_s: float) -> None:
        """One step of the loop: apply controls, move the cursor by dt_s * speed, emit what it passed."""
        with self._lock:
            seek, self._seek_to = self._seek_to, None
            step, self._step = self._step, 0
            playing, speed = self._playing, self._speed
        if step > 0 and seek is None:
            self.cursor_ns = self._next_frame_ns(self.cursor_ns, step)
            self._release(self.cursor_ns + 1)
            self._emit("position", self.position())
            return
        if step < 0 and seek is None:
            seek = max(self.source.start_ns, self.cursor_ns + int(step * FRAME_S * 1e9))
        if seek is not None:
            self._do_seek(seek)
            return
        if playing:
            end = self.source.end_ns
            self.cursor_ns = min(end, self.cursor_ns + int(dt_s * speed * 1e9))
            if self.cursor_ns >= end:
                with self._lock:
                    self._playing = False
                self._release(end + 1)
                self._emit("position", self.position())
                self._emit("end", None)
                return
            self._release(self.cursor_ns + 1)

    def _read(self, t0: int, t1: int) -> list:
        self.reads += 1
        self.read_spans_ns.append(t1 - t0)
        return self.source.read(t0, t1)

    def _fill_to(self, t_ns: int) -> None:
        block = int(max(1.0, self._speed * 0.5) * 1e9)
        while self._buffered_until < t_ns and self._buffered_until <= self.source.end_ns:
            t1 = max(t_ns, self._buffered_until + block)
            self._buffer.extend(self._read(self._buffered_until, t1))
            self._buffered_until = t1

    def _release(self, until_ns: int) -> None:
        self._fill_to(until_ns)
        out = []
        buf = self._buffer
        while buf and buf[0][0] < until_ns:
            out.append(buf.popleft())
        if out:
            self._send(out, reset=False)

    def _send(self, records, reset: bool) -> None:
        samples, texts, events = decode_records(records, self._joiner)
        if samples or reset:
            self._emit("samples", samples, reset)
        if texts:
            self._emit("texts", texts)
        if events:
            self._emit("events", events)

    def _do_seek(self, target: int) -> None:
        t0 = max(self.source.start_ns, target - int(self.window_s * 1e9))
        records = self._read(t0, target + 1)
        self._buffer.clear()
        self._buffered_until = target + 1
        self._joiner = StatusTextJoiner()
        self.cursor_ns = target
        self._send(records, reset=True)
        self._emit("position", self.position())

    def _next_frame_ns(self, after_ns: int, frames: int) -> int:
        """Log time of the frames-th ATTITUDE after after_ns (end of the log if none)."""
        attitude = mavlink_topic("rx", "ATTITUDE")
        self._fill_to(after_ns + 1)
        while True:
            seen = 0
            for lt, topic, _ in self._buffer:
                if lt > after_ns and topic == attitude:
                    seen += 1
                    if seen == frames:
                        return lt
            if self._buffered_until > self.source.end_ns:
                return self.source.end_ns
            self._fill_to(self._buffered_until + int(1e9))
