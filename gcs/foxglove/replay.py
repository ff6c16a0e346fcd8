"""Foxglove replay: `gcs replay LOG.mcap --foxglove [HOST:]PORT` serves a recording over the
Foxglove WebSocket protocol (subprotocol foxglove.sdk.v1) with the playback-control
capability: the Foxglove app's play, pause, seek and speed drive it (docs/foxglove-replay.md).

Parts, pure first:
- `TimeRule`: the vehicle time a message is played at (the rule below).
- `MessageCursor`: a cursor over the recording's messages ordered by vehicle time, reading
  blocks of vehicle time ahead through a `read(v0, v1)` callable (no whole-file read).
- `ReplayPlayer`: play/pause/seek/speed state over a cursor, stepped with the time of an
  injected clock; `advance(now_s)` says what to publish and what time to broadcast.
- `RecordingSource`: the recording through logio's reader (the one the TUI's replay uses):
  its JSON channels with their schema records as they are, messages with their bytes as
  they are (`logio.reader.iter_records`), and the vehicle clock of the TUI's replay
  (`gcs.engine.replay.VehicleClock`, from the recorded ATTITUDE frames).
- `ParameterTimeline`: the vehicle's parameters at a vehicle time (the recording's
  PARAM_VALUE frames over its "params" metadata), served read-only through the parameters
  capability so the layout's Parameters panel shows the values at the playback cursor.
- `ReplayServer`: the thin part: foxglove-sdk's server in its own Context, a listener that
  hands the app's playback and parameter requests to the player, one thread stepping it.

The vehicle's clock (times in ns). In a GCS recording publish_time is the vehicle's time
where the message carries one and log_time the wall clock. A message received from the
vehicle (`/mavlink/rx/...`) with a carried time within `TOLERANCE_NS` of the vehicle time
its log time maps to is played at that carried time; every other message (sent frames,
whose time_boot_ms is the ground station's own clock in real time; events; frames without
a time; a carried time that disagrees, as after a vehicle restart) at its log time mapped
onto the vehicle's clock through the ATTITUDE frames (linear between them, at the wall's
rate beyond them). Times before the vehicle's boot are held at 0. In an onboard log
(no /mavlink/ topic) log time is already vehicle time. The message data sent to the app
carries that vehicle time as its log time; the time broadcast is the playback cursor.
"""

from __future__ import annotations

import bisect
import enum
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import foxglove
import numpy as np
from foxglove.websocket import (
    Capability,
    Client,
    PlaybackCommand,
    PlaybackControlRequest,
    PlaybackState,
    PlaybackStatus,
    ServerListener,
)

from gcs.foxglove.channels import ChannelSet, ChannelSpec, spec_from_mcap
from gcs.foxglove.server import FoxgloveAddress, FoxgloveAddressError, check_port, parse_address
from gcs.params_cache import decode_param_value
from logio.reader import LogReader, iter_messages, iter_records, open_log
from protocol.logschema import MESSAGE_ENCODING

if TYPE_CHECKING:
    from gcs.engine.replay import VehicleClock


TOLERANCE_NS = 1_000_000_000  #: a carried vehicle time further than this from the mapped one is not trusted
BLOCK_NS = 1_000_000_000  #: vehicle time read ahead of the cursor at a time (scaled up with the speed)
MIN_SPEED, MAX_SPEED = 0.01, 64.0
TICK_S = 0.02  #: the stepping thread's period
TIME_EVERY_S = 0.5  #: the time is broadcast at least this often, paused or not
MAX_STEP_S = 0.1  #: at most this much of the clock counts per step: a late step slows playback, never bursts
BACKLOG = 8192  #: messages the SDK queues per client before it drops the oldest (replay bursts at 64x)
RX_PREFIX = "/mavlink/rx/"
PARAM_VALUE_TOPIC = "/mavlink/rx/PARAM_VALUE"
MAVLINK_PREFIX = "/mavlink/"
_READ_MARGIN_NS = 1_000_000


# --- pure core ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ReplayMessage:
    """One recorded message as it is played: vehicle_ns (the time it is played at, the
    log time the app sees), log_ns and publish_ns (the recording's), topic, data (the
    recording's bytes, untouched)."""

    vehicle_ns: int
    log_ns: int
    publish_ns: int
    topic: str
    data: bytes


class TimeRule:
    """The vehicle time of a message (the module docstring's rule). Pure.

    vehicle_at: log time (ns) -> vehicle time (ns), monotonic (a VehicleClock's); None when
    log time is vehicle time (an onboard log). vehicle_at_many: the same over an int64 array
    (`vehicle_at_array` of the clock); without it the scalar map is applied to each."""

    def __init__(self, vehicle_at: Callable[[int], int] | None, tolerance_ns: int = TOLERANCE_NS,
                 vehicle_at_many: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self._vehicle_at = vehicle_at
        self._vehicle_at_many = vehicle_at_many
        self.tolerance_ns = tolerance_ns

    def vehicle_ns_many(self, rx: np.ndarray, log_ns: np.ndarray, publish_ns: np.ndarray) -> np.ndarray:
        """vehicle_ns for many messages at once (rx: whether each one's topic is a received
        one); the same numbers as the scalar rule."""
        log_ns = np.asarray(log_ns, dtype=np.int64)
        publish_ns = np.asarray(publish_ns, dtype=np.int64)
        if self._vehicle_at is None:
            return np.asarray(np.maximum(log_ns, 0), dtype=np.int64)
        if self._vehicle_at_many is not None:
            mapped = np.asarray(self._vehicle_at_many(log_ns), dtype=np.int64)
        else:
            mapped = np.array([self._vehicle_at(int(t)) for t in log_ns], dtype=np.int64)
        carried = rx & (publish_ns != log_ns) & (np.abs(publish_ns - mapped) <= self.tolerance_ns)
        return np.maximum(np.where(carried, publish_ns, mapped), 0)

    def mapped(self, log_ns: int) -> int:
        """The vehicle time a log time maps to (not held at 0)."""
        return int(log_ns) if self._vehicle_at is None else int(self._vehicle_at(int(log_ns)))

    def vehicle_ns(self, topic: str, log_ns: int, publish_ns: int) -> int:
        if self._vehicle_at is None:
            return max(0, int(log_ns))
        mapped = self.mapped(log_ns)
        if topic.startswith(RX_PREFIX) and publish_ns != log_ns and abs(publish_ns - mapped) <= self.tolerance_ns:
            return max(0, int(publish_ns))
        return max(0, mapped)


ReadWindow = Callable[[int | None, int | None], list[ReplayMessage]]
"""read(v0, v1): the messages with v0 <= vehicle_ns < v1 (None: unbounded) ordered by
(vehicle_ns, log_ns), ties in file order."""


class MessageCursor:
    """A cursor over messages ordered by vehicle time, reading blocks ahead through `read`.
    Pure (the reading is the callable's). `take(until)` gives, once each, the messages from
    the position up to `until` (exclusive); past `end_ns` it gives everything left."""

    def __init__(self, read: ReadWindow, start_ns: int, end_ns: int, block_ns: int = BLOCK_NS) -> None:
        self._read = read
        self.start_ns = int(start_ns)
        self.end_ns = int(end_ns)
        self.block_ns = int(block_ns)
        self._buffer: deque[ReplayMessage] = deque()
        self._position_ns = self.start_ns  # messages before it were given (or skipped by a seek)
        self._read_until: int | None = self.start_ns  # buffered up to here (exclusive); None: to the end
        self._from_start = True  # nothing read yet since the start: the first read is unbounded below
        self.reads = 0

    @property
    def position_ns(self) -> int:
        return self._position_ns

    def seek(self, vehicle_ns: int) -> None:
        v = min(max(int(vehicle_ns), self.start_ns), self.end_ns)
        self._buffer.clear()
        self._position_ns = v
        self._read_until = v
        self._from_start = v <= self.start_ns

    def take(self, until_ns: int, block_ns: int | None = None) -> list[ReplayMessage]:
        """The messages with position <= vehicle_ns < until_ns (every one left when until_ns is
        past end_ns); the position moves to until_ns."""
        to_end = until_ns > self.end_ns
        self._fill(None if to_end else int(until_ns), block_ns or self.block_ns)
        out: list[ReplayMessage] = []
        buf = self._buffer
        while buf and (to_end or buf[0].vehicle_ns < until_ns):
            out.append(buf.popleft())
        self._position_ns = max(self._position_ns, min(int(until_ns), self.end_ns))
        return out

    def _fill(self, until_ns: int | None, block_ns: int) -> None:
        while self._read_until is not None and (until_ns is None or self._read_until < until_ns):
            v0 = None if self._from_start else self._read_until
            v1: int | None = None
            if until_ns is not None and max(self._read_until + block_ns, until_ns) <= self.end_ns:
                v1 = max(self._read_until + block_ns, until_ns)
            self.reads += 1
            self._buffer.extend(self._read(v0, v1))
            self._from_start = False
            self._read_until = v1


class Status(enum.Enum):
    PLAYING = "playing"
    PAUSED = "paused"
    ENDED = "ended"


class Command(enum.Enum):
    PLAY = "play"
    PAUSE = "pause"


@dataclass(frozen=True, slots=True)
class PlaybackSnapshot:
    """The playback state as the protocol's PlaybackState carries it."""

    status: Status
    current_ns: int
    speed: float
    did_seek: bool = False
    request_id: str | None = None


@dataclass(frozen=True, slots=True)
class ReplayStep:
    """What one step publishes: seeked_to (a time to broadcast first: where a seek landed),
    messages (in order), time_ns (the time to broadcast after them, None: nothing new),
    state (a playback state to broadcast: playback ended on its own)."""

    messages: list[ReplayMessage]
    seeked_to: int | None = None
    time_ns: int | None = None
    state: PlaybackSnapshot | None = None


class ReplayPlayer:
    """Play/pause/seek/speed over a MessageCursor, on the vehicle's clock. Pure: no thread, no
    clock of its own (every call is given the time `now_s` of the caller's clock, seconds);
    not thread-safe (the server serialises calls). Starts paused at the start."""

    def __init__(self, cursor: MessageCursor, now_s: float, speed: float = 1.0,
                 time_every_s: float = TIME_EVERY_S, max_step_s: float = MAX_STEP_S) -> None:
        self.cursor = cursor
        self.start_ns = cursor.start_ns
        self.end_ns = cursor.end_ns
        self.status = Status.PAUSED
        self.speed = clamp_speed(speed, 1.0)
        self.current_ns = self.start_ns
        self.time_every_s = time_every_s
        self.max_step_s = max_step_s
        self._last_s = float(now_s)
        self._last_time_sent_s: float | None = None
        self._last_time_sent_ns: int | None = None
        self._seeked_to: int | None = None

    def snapshot(self, did_seek: bool = False, request_id: str | None = None) -> PlaybackSnapshot:
        return PlaybackSnapshot(self.status, self.current_ns, self.speed, did_seek, request_id)

    def control(self, command: Command, speed: float, seek_ns: int | None, now_s: float,
                request_id: str | None = None) -> PlaybackSnapshot:
        """A playback request: seek first (if any), then the speed, then play or pause."""
        self._catch_up(now_s)
        did_seek = False
        if seek_ns is not None:
            self._seek(int(seek_ns))
            did_seek = True
        self.speed = clamp_speed(speed, self.speed)
        if command is Command.PLAY:
            if self.current_ns >= self.end_ns:  # played to the end: play again from the start
                self._seek(self.start_ns)
                did_seek = True
            self.status = Status.PLAYING
        elif self.status is Status.PLAYING or self.current_ns < self.end_ns:
            self.status = Status.PAUSED
        return self.snapshot(did_seek, request_id)

    def _seek(self, vehicle_ns: int) -> None:
        self.cursor.seek(vehicle_ns)
        self.current_ns = self.cursor.position_ns
        self._seeked_to = self.current_ns
        if self.status is Status.ENDED:
            self.status = Status.PAUSED

    def _catch_up(self, now_s: float) -> None:
        """Time spent not playing does not count: the next advance measures from now."""
        if self.status is not Status.PLAYING:
            self._last_s = float(now_s)

    def advance(self, now_s: float) -> ReplayStep:
        """Move the cursor by the clock's time since the last call times the speed (when
        playing) and say what to publish."""
        dt_s = min(self.max_step_s, max(0.0, float(now_s) - self._last_s))
        self._last_s = float(now_s)
        seeked, self._seeked_to = self._seeked_to, None
        messages: list[ReplayMessage] = []
        state = None
        if self.status is Status.PLAYING and dt_s > 0:
            target = self.current_ns + int(round(dt_s * self.speed * 1e9))
            block = int(BLOCK_NS * max(1.0, self.speed / 4))
            if target >= self.end_ns:
                messages = self.cursor.take(self.end_ns + 1, block)
                self.current_ns = self.end_ns
                self.status = Status.ENDED
                state = self.snapshot()
            else:
                messages = self.cursor.take(target, block)
                self.current_ns = target
        time_ns = None
        due = self._last_time_sent_s is None or now_s - self._last_time_sent_s >= self.time_every_s
        if self.current_ns != self._last_time_sent_ns or due or seeked is not None:
            time_ns = self.current_ns
            self._last_time_sent_ns = time_ns
            self._last_time_sent_s = float(now_s)
        return ReplayStep(messages, seeked, time_ns, state)


def clamp_speed(speed: float, previous: float) -> float:
    """A requested speed within [MIN_SPEED, MAX_SPEED]; a non-finite or non-positive one
    keeps the previous."""
    try:
        s = float(speed)
    except (TypeError, ValueError):
        return previous
    if not math.isfinite(s) or s <= 0:
        return previous
    return min(MAX_SPEED, max(MIN_SPEED, s))


class ParameterTimeline:
    """The vehicle's parameters at a vehicle time, from a recording: each name's value is its
    last PARAM_VALUE at or before the time, else the recording's metadata value (the table the
    flight was flown with). Pure. updates: (vehicle_ns, name, value), any order."""

    def __init__(self, initial: dict[str, float], updates: Iterable[tuple[int, str, float]]) -> None:
        self.initial = dict(initial)
        self.updates = sorted(updates, key=lambda u: u[0])  # stable: same-time updates keep their order
        self.times = [u[0] for u in self.updates]

    def index_at(self, vehicle_ns: int) -> int:
        """How many updates are at or before vehicle_ns (the table changes when this does)."""
        return bisect.bisect_right(self.times, vehicle_ns)

    def at(self, vehicle_ns: int) -> dict[str, float]:
        """The table at vehicle_ns. A PARAM_VALUE carries a float32: one equal to the metadata's
        value rounded to float32 shows the metadata's (0.1, not 0.10000000149)."""
        table = dict(self.initial)
        for _t, name, value in self.updates[:self.index_at(vehicle_ns)]:
            known = self.initial.get(name)
            same = known is not None and np.float32(known) == np.float32(value)
            table[name] = known if same and known is not None else value
        return table


def metadata_params(metadata: dict[str, str]) -> dict[str, float]:
    """The recording's "params" metadata (a JSON object NAME -> number); {} when absent or not one."""
    import json

    try:
        raw = json.loads(metadata.get("params", "{}"))
    except ValueError:
        return {}
    if not isinstance(raw, dict):
        return {}
    return {str(k): float(v) for k, v in raw.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


# --- the recording --------------------------------------------------------------------------


class RecordingSource:
    """A recording opened for replay: its served channels (JSON channels with a schema; the
    raw-frame channels have none and are left out), the time rule, the vehicle-time span and
    windowed reads. Raises logio's LogError for a file that cannot be read (missing, not MCAP,
    cut short)."""

    def __init__(self, path: str | Path, tolerance_ns: int = TOLERANCE_NS) -> None:
        from gcs.engine.replay import VehicleClock

        self.path = Path(path)
        self.log: LogReader = open_log(self.path)
        try:
            summary = self.log.summary
            channels: list[ChannelSpec] = []
            if summary is not None:
                for ch in sorted(summary.channels.values(), key=lambda c: c.id):
                    schema = summary.schemas.get(ch.schema_id) if ch.schema_id else None
                    if schema is None or ch.message_encoding != MESSAGE_ENCODING:
                        continue
                    channels.append(spec_from_mcap(ch.topic, ch.message_encoding, schema.name, schema.encoding,
                                                   bytes(schema.data)))
            self.channels = channels
            self.topics = [c.topic for c in channels]
            start = self.log.start_ns or 0
            end = self.log.end_ns if self.log.end_ns is not None else start
            self.onboard = not any(t.startswith(MAVLINK_PREFIX) for t in self.log.channels)
            self.clock: VehicleClock | None = None if self.onboard else VehicleClock.of_log(self.log, start)
            clock = self.clock
            self.rule = (TimeRule(None, tolerance_ns) if clock is None else
                         TimeRule(clock.vehicle_at, tolerance_ns, lambda a: vehicle_at_array(clock, a)))
            self.start_ns, self.end_ns = self._span(start, end)
            self.parameters = ParameterTimeline(metadata_params(self.log.metadata), self._param_updates())
        except Exception:
            self.log.close()
            raise

    def _param_updates(self) -> list[tuple[int, str, float]]:
        """(vehicle_ns, name, value) of every PARAM_VALUE the recording received (one small channel)."""
        if PARAM_VALUE_TOPIC not in self.log.channels:
            return []
        out = []
        for topic, lt, pt, payload in iter_messages(self.log, PARAM_VALUE_TOPIC):
            if isinstance(payload, dict) and isinstance(payload.get("param_id"), str):
                value = payload.get("param_value")
                ptype = payload.get("param_type")
                if isinstance(value, (int, float)) and isinstance(ptype, int):
                    value = decode_param_value(float(value), ptype)  # integers bytewise (docs/link.md)
                if isinstance(value, (int, float)) and math.isfinite(value):
                    out.append((self.rule.vehicle_ns(topic, lt, pt), payload["param_id"], float(value)))
        return out

    def _log_at(self, vehicle_ns: int) -> int:
        return int(vehicle_ns) if self.clock is None else self.clock.log_at(int(vehicle_ns))

    def _span(self, start_log_ns: int, end_log_ns: int) -> tuple[int, int]:
        """(first, last) vehicle time of the served messages: a carried time may lie up to the
        tolerance before or after the mapped one, so the log's first and last stretches are
        read (not the whole file); (mapped start, mapped end) when nothing is served."""
        v_first = max(0, self.rule.mapped(start_log_ns))
        v_last = max(v_first, self.rule.mapped(end_log_ns))
        reach = 2 * self.rule.tolerance_ns
        head = [m.vehicle_ns for m in self._scan(None, self._log_at(v_first + reach) + _READ_MARGIN_NS)]
        tail = [m.vehicle_ns for m in self._scan(self._log_at(v_last - reach) - _READ_MARGIN_NS, None)]
        if not head or not tail:
            return v_first, v_last
        first = min(head)
        return first, max(first, max(tail))

    def _scan(self, t0: int | None, t1: int | None) -> list[ReplayMessage]:
        """The served messages with t0 <= log time < t1 (None: unbounded), in log order; their
        vehicle times computed over arrays (one interpolation for the whole window)."""
        records = list(iter_records(self.log, self.topics, t0, t1))
        if not records:
            return []
        log_ns = np.fromiter((m.log_time for _c, m in records), dtype=np.int64, count=len(records))
        pub_ns = np.fromiter((m.publish_time for _c, m in records), dtype=np.int64, count=len(records))
        rx = np.fromiter((c.topic.startswith(RX_PREFIX) for c, _m in records), dtype=bool, count=len(records))
        vt = self.rule.vehicle_ns_many(rx, log_ns, pub_ns).tolist()
        return [ReplayMessage(v, m.log_time, m.publish_time, c.topic, bytes(m.data))
                for v, (c, m) in zip(vt, records)]

    def read(self, v0: int | None, v1: int | None) -> list[ReplayMessage]:
        """The messages with v0 <= vehicle time < v1 (None: unbounded), ordered by (vehicle
        time, log time), ties in file order. Reads the log-time window that can hold them."""
        tol = self.rule.tolerance_ns
        t0 = None if v0 is None else self._log_at(v0 - tol) - _READ_MARGIN_NS
        t1 = None if v1 is None else self._log_at(v1 + tol) + _READ_MARGIN_NS
        out = [m for m in self._scan(t0, t1)
               if (v0 is None or m.vehicle_ns >= v0) and (v1 is None or m.vehicle_ns < v1)]
        out.sort(key=_ORDER)
        return out

    def cursor(self, block_ns: int = BLOCK_NS) -> MessageCursor:
        return MessageCursor(self.read, self.start_ns, self.end_ns, block_ns)

    def close(self) -> None:
        self.log.close()


def vehicle_at_array(clock: VehicleClock, log_ns: np.ndarray) -> np.ndarray:
    """VehicleClock.vehicle_at over an int64 array, the same numbers element for element."""
    x = np.asarray(log_ns, dtype=np.int64)
    lt, vt = clock.log_ns, clock.vehicle_ns
    if len(lt) == 0:
        return np.asarray(x - int(clock.start_ns), dtype=np.int64)
    out = np.rint(np.interp(x.astype(float), lt.astype(float), vt.astype(float))).astype(np.int64)
    before, after = x <= lt[0], x >= lt[-1]
    out[before] = vt[0] - (lt[0] - x[before])
    out[after] = vt[-1] + (x[after] - lt[-1])
    return np.asarray(out, dtype=np.int64)


def _ORDER(m: ReplayMessage) -> tuple[int, int]:
    return m.vehicle_ns, m.log_ns


# --- the server (thin) ----------------------------------------------------------------------


class ServeError(FoxgloveAddressError):
    """The server could not start (the port is taken, the host does not resolve); str() is
    the one line to show."""


class ReplayServer:
    """foxglove-sdk's WebSocket server on a RecordingSource with playback control, and the
    thread that steps its ReplayPlayer. clock: seconds (monotonic) for the player."""

    def __init__(self, source: RecordingSource, address: FoxgloveAddress | None = None, *,
                 clock: Callable[[], float] = time.monotonic, tick_s: float = TICK_S,
                 name: str | None = None) -> None:
        address = address or parse_address("0")
        self.source = source
        self._clock = clock
        self.tick_s = tick_s
        self.lock = threading.Lock()  #: held while the player is stepped or controlled
        self.player = ReplayPlayer(source.cursor(), clock())
        self._context = foxglove.Context()
        self._channels = ChannelSet(self._context)
        self._specs = {spec.topic: spec for spec in source.channels}
        for spec in source.channels:  # every channel advertised from the start
            self._channels.channel(spec)
        try:
            self._server = foxglove.start_server(
                name=name or f"rdcdrc replay: {source.path.name}", host=address.host, port=address.port,
                capabilities=[Capability.Time, Capability.Parameters], server_listener=_Listener(self),
                playback_time_range=(source.start_ns, source.end_ns), context=self._context,
                message_backlog_size=BACKLOG)
        except RuntimeError as exc:
            self._channels.close()
            raise ServeError(f"--foxglove {address.host}:{address.port}: cannot serve: {_sdk_reason(exc)}") from None
        self.address = FoxgloveAddress(address.host, self._server.port)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foxglove-replay", daemon=True)
        self.published = 0  #: messages handed to the server so far
        self._param_index = source.parameters.index_at(self.player.current_ns)

    @property
    def url(self) -> str:
        return self.address.url

    def start(self) -> ReplayServer:
        self._thread.start()
        return self

    def control(self, command: Command, speed: float, seek_ns: int | None,
                request_id: str | None = None) -> PlaybackSnapshot:
        with self.lock:
            return self.player.control(command, speed, seek_ns, self._clock(), request_id)

    def step(self) -> None:
        """One step of the player; what it passed is published (under the lock, so a seek
        never lands between a step and its publishing)."""
        with self.lock:
            got = self.player.advance(self._clock())
            if got.seeked_to is not None:
                self._server.broadcast_time(got.seeked_to)
            for m in got.messages:
                self._channels.log(self._specs[m.topic], m.data, m.vehicle_ns)
            self.published += len(got.messages)
            if got.time_ns is not None:
                self._server.broadcast_time(got.time_ns)
            if got.state is not None:
                self._server.broadcast_playback_state(_to_sdk_state(got.state))
            index = self.source.parameters.index_at(self.player.current_ns)
            if index != self._param_index:  # played (or seeked) across a PARAM_VALUE: subscribers told
                self._param_index = index
                self._server.publish_parameter_values(_to_sdk_params(self.parameters_now()))

    def parameters_now(self, names: Iterable[str] = ()) -> dict[str, float]:
        """The vehicle's parameters at the playback cursor (only `names`, if given)."""
        table = self.source.parameters.at(self.player.current_ns)
        wanted = list(names)
        return {n: table[n] for n in wanted if n in table} if wanted else table

    def _run(self) -> None:
        while not self._stop.wait(self.tick_s):
            self.step()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self._server.stop()
        self._channels.close()


def _sdk_reason(exc: BaseException) -> str:
    text = str(exc).removeprefix("FoxgloveError: ")
    return text.splitlines()[0] if text else type(exc).__name__


def _to_sdk_state(s: PlaybackSnapshot) -> PlaybackState:
    status = {Status.PLAYING: PlaybackStatus.Playing, Status.PAUSED: PlaybackStatus.Paused,
              Status.ENDED: PlaybackStatus.Ended}[s.status]
    return PlaybackState(status=status, current_time=s.current_ns, playback_speed=s.speed,
                         did_seek=s.did_seek, request_id=s.request_id)


def _to_sdk_params(table: dict[str, float]) -> list[foxglove.Parameter]:
    return [foxglove.Parameter(name, value=value, type=foxglove.ParameterType.Float64)
            for name, value in sorted(table.items())]


class _Listener(ServerListener):
    """Hands the app's playback-control requests to the server's player; parameters are the
    recording's at the cursor, read-only (a set is answered with the unchanged values)."""

    def __init__(self, server: ReplayServer) -> None:
        self._server = server

    def on_get_parameters(self, client: Client, param_names: list[str],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        with self._server.lock:
            return _to_sdk_params(self._server.parameters_now(param_names))

    def on_set_parameters(self, client: Client, parameters: list[foxglove.Parameter],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        with self._server.lock:
            return _to_sdk_params(self._server.parameters_now(p.name for p in parameters))

    def on_playback_control_request(self, request: PlaybackControlRequest) -> PlaybackState:
        command = Command.PLAY if request.playback_command == PlaybackCommand.Play else Command.PAUSE
        snap = self._server.control(command, request.playback_speed, request.seek_time, request.request_id)
        return _to_sdk_state(snap)


def serve_replay(path: str | Path, address: str, say: Callable[[str], None],
                 stop_signals: Iterable[int] | None = None) -> int:
    """`gcs replay LOG.mcap --foxglove [HOST:]PORT`: serve until SIGINT/SIGTERM, then 0.
    A file that cannot be replayed raises logio's LogError (the CLI: one line, exit 1); a
    bad address or a port that cannot be served FoxgloveAddressError (the CLI: exit 2)."""
    import signal

    from runtime.stop_flag import StopFlag

    where = parse_address(address)
    source = RecordingSource(path)
    try:
        check_port(where)
        server = ReplayServer(source, where)
    except FoxgloveAddressError:
        source.close()
        raise
    stop = StopFlag()
    signals = tuple(stop_signals) if stop_signals is not None else (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda _sig, _frame: stop.set()) for s in signals}
    try:
        server.start()
        span_s = (source.end_ns - source.start_ns) / 1e9
        say(f"foxglove: {server.url} — open it in Foxglove (Open connection > Foxglove WebSocket); "
            f"Ctrl-C to stop")
        say(f"replay: {source.path.name}, {len(source.channels)} channels, {span_s:.1f} s of vehicle time "
            f"from t = {source.start_ns / 1e9:.3f} s")
        while not stop.is_set():
            time.sleep(0.1)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        server.stop()
        source.close()
    return 0
