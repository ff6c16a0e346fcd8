"""Replay of a GCS recording: windows read through the MCAP index, played on a clock.

No Textual here: `ReplayPlayer.run` is the body of the replay screen's thread worker and
reports through an `emit` callable (the screen posts what it gets as messages, the same
TelemetryBatch / VehicleText messages live telemetry uses). Nothing reads the whole
file: playback reads blocks of about a second of log time ahead of the cursor, a seek
reads the plot window before the new position, the event list reads only the small
/gcs/events and STATUSTEXT channels.

Times: a recording's log time is the GCS's wall clock when a frame arrived, but a lockstep
vehicle runs faster than the wall (60 s of flight in ~11 s), so playback runs on the
*vehicle's* clock: `VehicleClock` maps log time <-> vehicle time through the recorded
ATTITUDE frames (their log time and time_boot_ms), the player's cursor moves in vehicle
time and reads the log-time window it maps to. The plots use the vehicle time the
messages carry, their x axis counted from the arming at or before the cursor
(`ReplayPosition.origin_s`, from the recording's Armed events), as on the live screen.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.engine.telemetry import TELEMETRY_MESSAGES, Sample, decode_message
from gcs.events import Armed, EventDecodeError, GcsEventBase, LinkStats, ScenarioStarted, from_json
from gcs.logread import LogFile, check_mcap_file, iter_messages, open_log, read_columns
from gcs.logread import read_events as logread_events
from logio.errors import LogError, TruncatedLogError
from protocol.logschema import EVENTS_TOPIC, mavlink_topic
from protocol.statustext import StatustextAssembler

TELEMETRY_TOPICS = tuple(mavlink_topic("rx", n) for n in TELEMETRY_MESSAGES)
TEXT_TOPIC = mavlink_topic("rx", "STATUSTEXT")
HEARTBEAT_TOPIC = mavlink_topic("rx", "HEARTBEAT")
ATTITUDE_TOPIC = mavlink_topic("rx", "ATTITUDE")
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
    """Where playback is. cursor/start/end: log time (ns, wall clock of the recording);
    vehicle_ns/vehicle_start_ns/vehicle_end_ns: the same on the vehicle's clock;
    origin_s: vehicle time (s) the plots' x axis counts from (the arming at or before the
    cursor, else the first one; the vehicle's boot when the recording has no arming);
    armed: whether that arming is at or before the cursor."""

    cursor_ns: int
    start_ns: int
    end_ns: int
    playing: bool
    speed: float
    vehicle_ns: int = 0
    vehicle_start_ns: int = 0
    vehicle_end_ns: int = 0
    origin_s: float = 0.0
    armed: bool = False

    @property
    def position_s(self) -> float:
        """Seconds into the recording on the vehicle's clock."""
        return (self.vehicle_ns - self.vehicle_start_ns) / 1e9

    @property
    def duration_s(self) -> float:
        """The recording's length on the vehicle's clock (s)."""
        return (self.vehicle_end_ns - self.vehicle_start_ns) / 1e9

    @property
    def since_origin_s(self) -> float:
        """Vehicle seconds since the arming the x axis counts from (negative before it)."""
        return self.vehicle_ns / 1e9 - self.origin_s


class VehicleClock:
    """Log time (ns) <-> vehicle time (ns) of one recording, from pairs (log_ns, vehicle_ns)
    of the frames that carry the vehicle's time (ATTITUDE's time_boot_ms). Pure.

    Between pairs the map is linear; beyond the first and last pair it runs at the wall's
    rate. A vehicle clock that goes back (a restarted vehicle) is held at its highest
    value so the map stays monotonic. No pairs: vehicle time = log time - the first log time.
    """

    def __init__(self, log_ns: np.ndarray, vehicle_ns: np.ndarray, start_ns: int) -> None:
        lt = np.asarray(log_ns, dtype=np.int64)
        vt = np.asarray(vehicle_ns, dtype=np.int64)
        order = np.argsort(lt, kind="stable")
        lt, vt = lt[order], np.maximum.accumulate(vt[order]) if len(vt) else vt[order]
        keep = np.ones(len(lt), dtype=bool)
        if len(lt) > 1:  # strictly increasing in both, for interpolation both ways
            keep[1:] = (np.diff(lt) > 0) & (np.diff(vt) > 0)
        self.log_ns, self.vehicle_ns = lt[keep], vt[keep]
        self.start_ns = int(start_ns)

    @classmethod
    def of_log(cls, log: LogFile, start_ns: int) -> VehicleClock:
        if ATTITUDE_TOPIC not in log.channels:
            return cls(np.empty(0), np.empty(0), start_ns)
        cols = read_columns(log, {ATTITUDE_TOPIC: ["time_boot_ms"]})[ATTITUDE_TOPIC]
        ms = np.asarray(cols.get("time_boot_ms", np.empty(0)), dtype=float)
        lt = np.asarray(cols.get("log_time_ns", np.empty(0)), dtype=np.int64)
        ok = np.isfinite(ms)
        return cls(lt[ok], (ms[ok] * 1e6).astype(np.int64), start_ns)

    def vehicle_at(self, log_ns: int) -> int:
        lt, vt = self.log_ns, self.vehicle_ns
        if len(lt) == 0:
            return int(log_ns) - self.start_ns
        if log_ns <= lt[0]:
            return int(vt[0] - (lt[0] - log_ns))
        if log_ns >= lt[-1]:
            return int(vt[-1] + (log_ns - lt[-1]))
        return int(round(float(np.interp(float(log_ns), lt.astype(float), vt.astype(float)))))

    def log_at(self, vehicle_ns: int) -> int:
        lt, vt = self.log_ns, self.vehicle_ns
        if len(lt) == 0:
            return int(vehicle_ns) + self.start_ns
        if vehicle_ns <= vt[0]:
            return int(lt[0] - (vt[0] - vehicle_ns))
        if vehicle_ns >= vt[-1]:
            return int(lt[-1] + (vehicle_ns - vt[-1]))
        i = int(np.searchsorted(vt, vehicle_ns, side="right"))  # vt[i-1] <= v < vt[i]
        v0, v1, l0, l1 = int(vt[i - 1]), int(vt[i]), int(lt[i - 1]), int(lt[i])
        return l0 + (l1 - l0) * (int(vehicle_ns) - v0) // (v1 - v0)


def arming_times_s(events: list[tuple[int, GcsEventBase]]) -> list[float]:
    """The vehicle times (s) of the recording's armings, in order: its Armed events, and the
    arming a ScenarioStarted names (the same arming counted once)."""
    times = {ev.time_boot_ms for _lt, ev in events if isinstance(ev, Armed)}
    times |= {ev.arm_time_boot_ms for _lt, ev in events if isinstance(ev, ScenarioStarted)}
    return [ms / 1e3 for ms in sorted(times)]


def axis_origin_s(armings_s: list[float], vehicle_s: float) -> tuple[float, bool]:
    """(origin, armed): the last arming at or before vehicle_s, else the first arming
    (not armed yet), else 0 (the vehicle's boot)."""
    before = [a for a in armings_s if a <= vehicle_s + 1e-9]
    if before:
        return before[-1], True
    return (armings_s[0], False) if armings_s else (0.0, False)


def recording_state(path: str | Path, live: str | Path = "") -> str:
    """"live" (`live`: the recording this ground station is writing), "whole" (ends with
    its footer), "cut" (no footer: a killed writer, `gcs recover` helps) or "bad" (not
    readable as MCAP at all). Only the writer knows a file is live: a cut file and one
    being written look alike on disk."""
    p = Path(path)
    if live and _same_file(p, Path(live)):
        return "live"
    try:
        _size, complete = check_mcap_file(p)
    except (LogError, OSError):
        return "bad"
    return "whole" if complete else "cut"


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return False


def live_snapshot(path: str | Path, folder: str | Path) -> Path:
    """A readable copy of a recording still being written, up to its last flushed chunk,
    in `folder` (a temporary one: nothing is left beside the recording); LogError when
    nothing is readable yet."""
    from gcs.recover import recover

    out = Path(folder) / f"{Path(path).stem}.live.mcap"
    res = recover(path, out)
    return Path(path) if res.intact else out


def describe_open_error(exc: BaseException) -> tuple[str, bool]:
    """(message for the user, whether `gcs recover` can help)."""
    if isinstance(exc, TruncatedLogError):
        return str(exc), True
    if isinstance(exc, LogError):
        return str(exc), False
    if isinstance(exc, OSError):
        return f"cannot open the log: {exc.strerror or exc}", False
    return f"cannot read the log: {exc}", False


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
        try:
            self.clock = VehicleClock.of_log(self.log, self.start_ns)
            self.armings_s = arming_times_s(logread_events(self.log)) if EVENTS_TOPIC in topics else []
        except Exception:
            self.log.close()
            raise
        self.vehicle_start_ns = self.clock.vehicle_at(self.start_ns)
        self.vehicle_end_ns = self.clock.vehicle_at(self.end_ns)

    def read(self, t0_ns: int, t1_ns: int) -> list[tuple[int, str, object]]:
        """(log_ns, topic, payload) with t0 <= log time < t1, in log-time order."""
        if t1_ns <= t0_ns or not self.play_topics:
            return []
        return [(lt, topic, payload) for topic, lt, _pt, payload in
                iter_messages(self.log, self.play_topics, t0_ns, t1_ns)]

    def close(self) -> None:
        self.log.close()


#: events recorded on a period, not because something happened (LinkStats: once a second); the
#: replay's event navigation (n / N, the event list) leaves them out, or they would bury the
#: weights, failures and link losses one looks for
PERIODIC_EVENT_KINDS = frozenset({LinkStats.kind})


def read_events(path: str | Path, *, periodic: bool = False) -> list[ReplayEvent]:
    """The recording's typed /gcs/events (gcs.logread.read_events) and whole STATUSTEXTs
    (protocol.statustext), in log-time order; only those channels' chunks are read. Without
    `periodic`, the events of PERIODIC_EVENT_KINDS are left out (the replay's navigation)."""
    out: list[ReplayEvent] = []
    with open_log(path) as log:
        if EVENTS_TOPIC in log.channels:
            out += [ReplayEvent(lt, ev.kind, ev.text) for lt, ev in logread_events(log)
                    if periodic or ev.kind not in PERIODIC_EVENT_KINDS]
        if TEXT_TOPIC in log.channels:
            assembler = StatustextAssembler()
            for _topic, lt, _pt, payload in iter_messages(log, [TEXT_TOPIC]):
                got = assembler.feed_message(payload) if isinstance(payload, dict) else None
                if got is not None:
                    out.append(ReplayEvent(lt, "statustext", got.text, got.severity))
    return sorted(out, key=lambda e: e.log_ns)


def decode_records(records, assembler: StatustextAssembler) -> tuple[list[Sample], list[tuple[int, int, str]],
                                                                     list[tuple[int, GcsEventBase]]]:
    """Split read records into plot samples, (log_ns, severity, text) and (log_ns, typed event);
    an /gcs/events record that is not a known kind is left out."""
    samples: list[Sample] = []
    texts: list[tuple[int, int, str]] = []
    events: list[tuple[int, GcsEventBase]] = []
    for lt, topic, payload in records:
        if not isinstance(payload, dict):
            continue
        if topic == TEXT_TOPIC:
            got = assembler.feed_message(payload)
            if got is not None:
                texts.append((lt, got.severity, got.text))
        elif topic == EVENTS_TOPIC:
            try:
                events.append((lt, from_json(payload)))
            except EventDecodeError:
                continue
        else:
            s = decode_message(topic.rsplit("/", 1)[1], payload)
            if s is not None:
                samples.append(s)
    return samples, texts, events


class ReplayPlayer:
    """Plays a ReplaySource on the vehicle's clock (see the module docstring). Controls are
    thread-safe.

    emit(kind, payload): kind 'samples' (list[Sample], reset: bool), 'texts' (list of
    (log_ns, severity, text)), 'events' (list of (log_ns, gcs.events event)), 'position'
    (ReplayPosition), 'end'.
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
        self.cursor_ns = source.start_ns  #: log time of the cursor
        self.vehicle_ns = source.vehicle_start_ns  #: the cursor on the vehicle's clock
        self._buffer: deque[tuple[int, str, object]] = deque()
        self._buffered_until = source.start_ns
        self._assembler = StatustextAssembler()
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
            if self.vehicle_ns >= self.source.vehicle_end_ns:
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
        """Move the cursor to this log time (an event's)."""
        with self._lock:
            self._seek_to = int(min(max(log_ns, self.source.start_ns), self.source.end_ns))

    def seek_relative(self, seconds: float) -> None:
        """Move the cursor by seconds of the vehicle's clock."""
        clock = self.source.clock
        with self._lock:
            base = clock.vehicle_at(self._seek_to) if self._seek_to is not None else self.vehicle_ns
        self.seek(clock.log_at(base + int(seconds * 1e9)))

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
        src = self.source
        origin, armed = axis_origin_s(src.armings_s, self.vehicle_ns / 1e9)
        return ReplayPosition(self.cursor_ns, src.start_ns, src.end_ns, self._playing, self._speed,
                              self.vehicle_ns, src.vehicle_start_ns, src.vehicle_end_ns, origin, armed)

    def _set_cursor_log(self, log_ns: int) -> None:
        self.cursor_ns = int(log_ns)
        self.vehicle_ns = min(max(self.source.clock.vehicle_at(log_ns), self.source.vehicle_start_ns),
                              self.source.vehicle_end_ns)

    def advance(self, dt_s: float) -> None:
        """One step of the loop: apply controls, move the cursor by dt_s * speed seconds of the
        vehicle's clock, emit what it passed."""
        with self._lock:
            seek, self._seek_to = self._seek_to, None
            step, self._step = self._step, 0
            playing, speed = self._playing, self._speed
        if step > 0 and seek is None:
            self._set_cursor_log(self._next_frame_ns(self.cursor_ns, step))
            self._release(self.cursor_ns + 1)
            self._emit("position", self.position())
            return
        if step < 0 and seek is None:
            seek = max(self.source.start_ns,
                       self.source.clock.log_at(self.vehicle_ns + int(step * FRAME_S * 1e9)))
        if seek is not None:
            self._do_seek(seek)
            return
        if playing:
            src = self.source
            self.vehicle_ns = min(src.vehicle_end_ns, self.vehicle_ns + int(dt_s * speed * 1e9))
            if self.vehicle_ns >= src.vehicle_end_ns:
                self.cursor_ns = src.end_ns
                with self._lock:
                    self._playing = False
                self._release(src.end_ns + 1)
                self._emit("position", self.position())
                self._emit("end", None)
                return
            self.cursor_ns = min(src.end_ns, max(src.start_ns, src.clock.log_at(self.vehicle_ns)))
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
        samples, texts, events = decode_records(records, self._assembler)
        if samples or reset:
            self._emit("samples", samples, reset)
        if texts:
            self._emit("texts", texts)
        if events:
            self._emit("events", events)

    def _do_seek(self, target: int) -> None:
        clock = self.source.clock
        t0 = max(self.source.start_ns, clock.log_at(clock.vehicle_at(target) - int(self.window_s * 1e9)))
        records = self._read(t0, target + 1)
        self._buffer.clear()
        self._buffered_until = target + 1
        self._assembler = StatustextAssembler()
        self._set_cursor_log(target)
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
