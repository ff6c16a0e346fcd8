"""The link client: one pymavlink connection to the vehicle, its threads and its health.

Threads (DESIGN section 5):
- the receive thread parses every frame, records it, and feeds the parameter cache, the
  command manager, the lockstep acknowledgement, the health figures and the listeners;
- the housekeeping thread (every 20 ms) sends the 1 Hz HEARTBEAT and TIMESYNC, declares
  the link lost after `link_timeout_s` without a frame from the vehicle, and drives the
  command and parameter retries.
Sends from any thread are serialised by one lock (a pymavlink connection is not safe
for concurrent sends: sequence numbers, signing timestamps); with signing on, parsing
takes the same lock, since checking a signature moves the signing timestamp too.

Every frame sent and received goes to the recorder (`set_recorder`), whose `record`
never blocks. Events (vehicle found, link lost/regained, STATUSTEXT, faults) go to the
listeners as `LinkEvent`s; listeners run on the thread that raised the event and must
be short (the session's dispatcher queues them for slower consumers).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections import deque
from concurrent.futures import Future
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mav

from gcs.commands import CommandManager
from gcs.params_cache import ParamsCache
from protocol.signing import SigningKeyError, signing_key_from_bytes
from protocol.link import GCS_COMPID, GCS_SYSID, VEHICLE_COMPID, VEHICLE_SYSID

log = logging.getLogger(__name__)

DEFAULT_CONNECTION = "udpout:127.0.0.1:14560"

_UDP_PREFIXES = ("udp:", "udpin:", "udpout:", "udpbcast:")
_TCP_PREFIXES = ("tcp:", "tcpin:")
_OUTGOING = ("udpout:", "udpbcast:", "tcp:")


class LinkConfigError(ValueError):
    """A connection string, or a signing key file, that cannot be used; the message says why."""


class RecorderLike(Protocol):
    def record(self, direction: str, msg: Any, log_time_ns: int | None = None) -> None: ...


# --- configuration -------------------------------------------------------------------------


def load_signing_key(path: str | Path) -> bytes:
    """The MAVLink 2 signing key in `path` (protocol.signing: 32 raw bytes, else a passphrase)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise LinkConfigError(f"--signing-key {p}: cannot read: {exc.strerror}") from None
    try:
        return signing_key_from_bytes(data)
    except SigningKeyError as exc:
        raise LinkConfigError(f"--signing-key {p}: {exc}") from None


def validate_connection_string(conn: str) -> None:
    """Check a pymavlink connection string before opening it; LinkConfigError says what is wrong.

    udp:/udpin:/udpout:/udpbcast:/tcp:/tcpin: need HOST:PORT with a numeric port (an
    outgoing one a resolvable host and a port above 0); anything else is taken as a serial
    device or file (DEVICE[,BAUD]) and must exist.
    """
    if not conn or conn != conn.strip():
        raise LinkConfigError(f"--connect {conn!r}: empty or padded with spaces")
    low = conn.lower()
    prefix = next((p for p in _UDP_PREFIXES + _TCP_PREFIXES if low.startswith(p)), None)
    if prefix is None:
        if low.startswith(("mcast:", "udpmcast:")):
            return
        device = conn.split(",", 1)[0]
        if not os.path.exists(device):
            raise LinkConfigError(
                f"--connect {conn!r}: not a udp:/udpin:/udpout:/tcp:/tcpin: HOST:PORT string, and no device or "
                f"file {device!r} exists (example: udpout:127.0.0.1:14560)")
        return
    rest = conn[len(prefix):]
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise LinkConfigError(f"--connect {conn!r}: expected {prefix}HOST:PORT (example: udpout:127.0.0.1:14560)")
    try:
        port = int(port_text)
    except ValueError:
        raise LinkConfigError(f"--connect {conn!r}: port {port_text!r} is not a number") from None
    outgoing = prefix in _OUTGOING
    if not (0 <= port <= 65535) or (outgoing and port == 0):
        raise LinkConfigError(f"--connect {conn!r}: port {port} is out of range (1-65535)")
    try:
        socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM if prefix in _UDP_PREFIXES else socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise LinkConfigError(f"--connect {conn!r}: host {host!r} does not resolve ({exc})") from None


def open_connection(conn: str, source_system: int = GCS_SYSID, source_component: int = GCS_COMPID):
    """A pymavlink connection speaking MAVLink 2 with the common dialect; LinkConfigError if it fails."""
    validate_connection_string(conn)
    from pymavlink import mavutil

    # mavutil picks the MAVLink 2 dialect module by this variable when the dialect is set.
    os.environ["MAVLINK20"] = "1"
    try:
        c = mavutil.mavlink_connection(conn, source_system=source_system, source_component=source_component,
                                       dialect="common", autoreconnect=False)
    except (OSError, ValueError) as exc:
        raise LinkConfigError(f"--connect {conn!r}: cannot open: {exc}") from None
    if getattr(c, "WIRE_PROTOCOL_VERSION", "2.0") != "2.0":
        c.close()
        raise LinkConfigError(f"--connect {conn!r}: pymavlink did not select MAVLink 2")
    return c


# --- events and health ---------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LinkEvent:
    """Something that happened on the link. kind: vehicle_found, link_lost, link_regained,
    statustext, link_fault, recv_error. wall_ns: wall clock (ns since the Unix epoch)."""

    kind: str
    text: str
    data: dict = field(default_factory=dict)
    wall_ns: int = 0


@dataclass(frozen=True, slots=True)
class LinkHealth:
    """A snapshot of the link (all figures over the last few seconds unless said).

    Rates in Hz, periods and round trips in ms, ages in s. None: not measured yet.
    """

    connection: str
    vehicle: tuple[int, int] | None
    connected: bool
    link_lost: bool
    lost_count: int
    armed: bool | None
    last_rx_age_s: float | None
    rx_frames: int
    tx_frames: int
    rx_lost: int
    rx_loss_pct: float
    bad_frames: int
    signing: bool
    signing_rejected: int
    telemetry_rate_hz: float
    telemetry_period_p50_ms: float | None
    telemetry_period_p99_ms: float | None
    setpoint_rate_hz: float
    rtt_last_ms: float | None
    rtt_p50_ms: float | None
    rtt_p99_ms: float | None
    vehicle_time_ms: int | None
    statustexts: int


class _Window:
    """Timestamps (monotonic ns) of one kind of frame: rate and inter-arrival percentiles."""

    def __init__(self, maxlen: int) -> None:
        self._t: deque[int] = deque(maxlen=maxlen)

    def add(self, t_ns: int) -> None:
        self._t.append(t_ns)

    def rate_hz(self, now_ns: int, window_ns: int) -> float:
        ts = list(self._t)
        n = sum(1 for t in ts if now_ns - t <= window_ns)
        return n / (window_ns / 1e9)

    def period_percentiles_ms(self, q: tuple[float, ...], recent: int) -> tuple[float | None, ...]:
        ts = np.fromiter(list(self._t)[-(recent + 1):], dtype=np.int64)
        if len(ts) < 3:
            return tuple(None for _ in q)
        d = np.diff(ts) / 1e6
        return tuple(float(x) for x in np.percentile(d, q))


def _text(value: str | bytes) -> str:
    if isinstance(value, bytes):
        return value.rstrip(b"\0").decode("ascii", errors="replace")
    return value.rstrip("\0")


# --- the client ----------------------------------------------------------------------------


class LinkClient:
    """One MAVLink link to a vehicle; see the module docstring.

    connection: any pymavlink connection string (default udpout:127.0.0.1:14560).
    signing_key: 32-byte key (see load_signing_key) or None. recorder: anything with
    record(direction, msg, log_time_ns). wall_clock_ns / mono_clock_ns: injected clocks.
    """

    def __init__(self, connection: str = DEFAULT_CONNECTION, *, signing_key: bytes | None = None,
                 recorder: RecorderLike | None = None, link_timeout_s: float = 1.0,
                 heartbeat_period_s: float = 1.0, timesync_period_s: float = 1.0,
                 housekeeping_period_s: float = 0.02, wall_clock_ns: Callable[[], int] = time.time_ns,
                 mono_clock_ns: Callable[[], int] = time.monotonic_ns,
                 opener: Callable[[str], Any] = open_connection) -> None:
        self.connection_string = connection
        self._signing_key = signing_key
        self._recorder = recorder
        self._link_timeout_ns = int(link_timeout_s * 1e9)
        self._hb_period_ns = int(heartbeat_period_s * 1e9)
        self._ts_period_ns = int(timesync_period_s * 1e9)
        self._hk_period_s = housekeeping_period_s
        self._wall = wall_clock_ns
        self._mono = mono_clock_ns
        self._opener = opener
        self._conn = None
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._listeners: list[Callable[[LinkEvent], None]] = []
        self._msg_listeners: list[Callable[[Any, int], None]] = []
        self._waiters: list[tuple[Callable[[Any], bool], Future]] = []
        self._vehicle_event = threading.Event()
        self._time_cond = threading.Condition()
        self._acked_time_ms: int | None = None  # last SYSTEM_TIME time_boot_ms (lockstep ack)
        self._reset_vehicle_state()
        self._vehicle: tuple[int, int] | None = None
        self._lost = False
        self._lost_count = 0
        self._rx_frames = 0
        self._tx_frames = 0
        self._bad_frames = 0
        self._statustexts: deque[tuple[int, int, str]] = deque(maxlen=500)
        self._statustext_count = 0
        self._chunks: dict[int, list] = {}
        self._telemetry = _Window(200)
        self._setpoints = _Window(4000)
        self._rtt_ms: deque[float] = deque(maxlen=300)
        self._timesync_sent: dict[int, int] = {}
        self._latest: dict[str, Any] = {}
        self.commands = CommandManager(self.send, self._mono)
        self.params = ParamsCache(self.send, self._mono, self.target)

    def _reset_vehicle_state(self) -> None:
        self._last_rx_ns: int | None = None
        self._last_seq: int | None = None
        self._rx_vehicle_frames = 0
        self._rx_lost = 0
        self._armed: bool | None = None
        self._vehicle_time_ms: int | None = None
        self._clock_offset_ns: int | None = None  # min(rx mono ns - vehicle time ns)

    # --- life cycle ------------------------------------------------------------------------

    def start(self) -> "LinkClient":
        """Open the connection (LinkConfigError if it cannot) and start the threads."""
        self._conn = self._opener(self.connection_string)
        if self._signing_key is not None:
            # the callback refuses every unsigned or badly signed frame; pymavlink then counts them
            self._conn.setup_signing(self._signing_key, sign_outgoing=True,
                                     allow_unsigned_callback=lambda _mav, _msg_id: False)
        self._stop.clear()
        for name, target in (("gcs-link-rx", self._rx_loop), ("gcs-link-hk", self._housekeeping_loop)):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        """Stop the threads, fail outstanding requests and close the connection."""
        self._stop.set()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        self._threads.clear()
        self.commands.cancel_all()
        self.params.cancel_all()
        with self._state_lock:
            waiters, self._waiters = self._waiters, []
        for _, fut in waiters:
            if not fut.done():
                fut.cancel()
        if self._conn is not None:
            with self._send_lock:
                self._conn.close()

    def __enter__(self) -> "LinkClient":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- wiring ----------------------------------------------------------------------------

    def set_recorder(self, recorder: RecorderLike | None) -> None:
        """Record every frame from now on into `recorder` (None: stop recording)."""
        self._recorder = recorder

    def add_listener(self, callback: Callable[[LinkEvent], None]) -> None:
        self._listeners.append(callback)

    def add_message_listener(self, callback: Callable[[Any, int], None]) -> None:
        """callback(msg, rx_wall_ns) for every frame received (receive thread: keep it short)."""
        self._msg_listeners.append(callback)

    def target(self) -> tuple[int, int]:
        """(sysid, compid) that commands and parameter requests go to."""
        return self._vehicle or (VEHICLE_SYSID, VEHICLE_COMPID)

    @property
    def signing(self) -> bool:
        return self._signing_key is not None

    # --- sending ---------------------------------------------------------------------------

    def send(self, msg: mav.MAVLink_message) -> int:
        """Pack (with sequence number and signature) and send one message; returns the wall ns
        at which it went out. Thread-safe; the frame is recorded."""
        conn = self._conn
        if conn is None:
            raise RuntimeError("link not started")
        with self._send_lock:
            conn.mav.send(msg)
            wall = self._wall()
            self._tx_frames += 1
        if msg.get_msgId() == mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            self._setpoints.add(self._mono())
        rec = self._recorder
        if rec is not None:
            rec.record("tx", msg, log_time_ns=wall)
        return wall

    def command(self, command: int, params=(), timeout_s: float = 0.5, retries: int = 3) -> Future:
        """COMMAND_LONG to the vehicle; Future[CommandResult]."""
        return self.commands.submit(command, params, self.target(), timeout_s, retries)

    def arm(self, arm: bool = True, timeout_s: float = 0.5, retries: int = 3) -> Future:
        """MAV_CMD_COMPONENT_ARM_DISARM; Future[CommandResult]."""
        return self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0,), timeout_s, retries)

    # --- waiting ---------------------------------------------------------------------------

    def wait_vehicle(self, timeout_s: float) -> bool:
        """Block until a vehicle's HEARTBEAT has been seen (True) or the timeout passes."""
        return self._vehicle_event.wait(timeout_s)

    def wait_for(self, predicate: Callable[[Any], bool]) -> Future:
        """Future resolved with the first received message for which predicate(msg) is true."""
        fut: Future = Future()
        with self._state_lock:
            self._waiters.append((predicate, fut))
        return fut

    def wait_vehicle_time(self, time_boot_ms: int, timeout_s: float) -> int | None:
        """Block until a SYSTEM_TIME with time_boot_ms >= the given one arrives (the lockstep
        acknowledgement); returns that time, or None on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._time_cond:
            while self._acked_time_ms is None or self._acked_time_ms < time_boot_ms:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._stop.is_set():
                    return None
                self._time_cond.wait(remaining)
            return self._acked_time_ms

    # --- state -----------------------------------------------------------------------------

    def vehicle_time_ms(self) -> int | None:
        """The latest vehicle time seen in any frame (time_boot_ms), or None."""
        return self._vehicle_time_ms

    def acked_time_ms(self) -> int | None:
        """The latest SYSTEM_TIME time_boot_ms (the lockstep acknowledgement), or None."""
        return self._acked_time_ms

    def estimate_vehicle_time_ms(self, mono_ns: int | None = None) -> int | None:
        """Real time: the vehicle's clock at monotonic time mono_ns (default now), from the least
        delayed frame carrying time_boot_ms (exact to a millisecond or so on one machine)."""
        off = self._clock_offset_ns
        if off is None:
            return None
        return int(((self._mono() if mono_ns is None else mono_ns) - off) // 1_000_000)

    def latest(self, name: str | None = None):
        """The latest received message of a type ('ATTITUDE', 'DEBUG_VECT[FC]', ...), or a dict of all."""
        with self._state_lock:
            return self._latest.get(name) if name else dict(self._latest)

    def statustexts(self) -> list[tuple[int, int, str]]:
        """(wall ns, severity, text) of the STATUSTEXTs received (the last 500)."""
        with self._state_lock:
            return list(self._statustexts)

    def health(self) -> LinkHealth:
        now = self._mono()
        p50, p99 = self._telemetry.period_percentiles_ms((50.0, 99.0), 60)
        rtts = list(self._rtt_ms)
        r50, r99 = (float(x) for x in np.percentile(rtts, (50.0, 99.0))) if rtts else (None, None)
        sig = self._conn.mav.signing if self._conn is not None and self.signing else None
        expected = self._rx_vehicle_frames + self._rx_lost
        last = self._last_rx_ns
        return LinkHealth(
            connection=self.connection_string,
            vehicle=self._vehicle,
            connected=self._vehicle is not None and not self._lost,
            link_lost=self._lost,
            lost_count=self._lost_count,
            armed=self._armed,
            last_rx_age_s=None if last is None else (now - last) / 1e9,
            rx_frames=self._rx_frames,
            tx_frames=self._tx_frames,
            rx_lost=self._rx_lost,
            rx_loss_pct=100.0 * self._rx_lost / expected if expected else 0.0,
            bad_frames=self._bad_frames,
            signing=self.signing,
            signing_rejected=int(sig.reject_count) if sig is not None else 0,
            telemetry_rate_hz=self._telemetry.rate_hz(now, 2_000_000_000),
            telemetry_period_p50_ms=p50,
            telemetry_period_p99_ms=p99,
            setpoint_rate_hz=self._setpoints.rate_hz(now, 1_000_000_000),
            rtt_last_ms=rtts[-1] if rtts else None,
            rtt_p50_ms=r50,
            rtt_p99_ms=r99,
            vehicle_time_ms=self._vehicle_time_ms,
            statustexts=self._statustext_count,
        )

    def rtt_samples_ms(self) -> list[float]:
        """TIMESYNC round trips measured so far (the last 300), ms."""
        return list(self._rtt_ms)

    def telemetry_periods_ms(self) -> list[float]:
        """Inter-arrival times of ATTITUDE frames (the last 200), ms."""
        ts = list(self._telemetry._t)
        return [(b - a) / 1e6 for a, b in zip(ts, ts[1:])]

    # --- receive thread --------------------------------------------------------------------

    def _rx_loop(self) -> None:
        conn = self._conn
        lock = self._send_lock if self.signing else nullcontext()
        while not self._stop.is_set():
            try:
                conn.select(0.05)
                while not self._stop.is_set():
                    with lock:
                        msg = conn.recv_msg()
                    if msg is None:
                        break
                    self._handle(msg, self._wall(), self._mono())
            except OSError as exc:
                self._emit("recv_error", f"receive failed: {exc}")
                self._stop.wait(0.1)

    def _handle(self, msg, wall_ns: int, mono_ns: int) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self._bad_frames += 1
            return
        self._rx_frames += 1
        rec = self._recorder
        if rec is not None:
            rec.record("rx", msg, log_time_ns=wall_ns)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self._vehicle is None and mtype == "HEARTBEAT" and msg.type != mav.MAV_TYPE_GCS:
            self._vehicle = src
            self._vehicle_event.set()
            self._emit("vehicle_found", f"vehicle {src[0]}/{src[1]} found", {"sysid": src[0], "compid": src[1]})
        if self._vehicle is not None and src[0] == self._vehicle[0]:
            self._vehicle_frame(msg, mtype, mono_ns)
        key = mtype if mtype != "DEBUG_VECT" else f"DEBUG_VECT[{_text(msg.name)}]"
        with self._state_lock:
            self._latest[key] = msg
            waiters = [w for w in self._waiters if not w[1].done()]
            self._waiters = waiters
        for pred, fut in waiters:
            try:
                hit = pred(msg)
            except Exception:  # a caller's predicate must not stop the receive thread
                log.exception("message predicate failed")
                hit = False
            if hit and not fut.done():
                fut.set_result(msg)
        for cb in list(self._msg_listeners):
            try:
                cb(msg, wall_ns)
            except Exception:  # a listener's fault must not stop the receive thread
                log.exception("message listener failed")

    def _vehicle_frame(self, msg, mtype: str, mono_ns: int) -> None:
        if self._lost:
            self._lost = False
            self._reset_vehicle_state()
            self._emit("link_regained", "link to the vehicle regained", {"lost_count": self._lost_count})
        self._last_rx_ns = mono_ns
        self._rx_vehicle_frames += 1
        seq = msg.get_seq()
        if self._last_seq is not None:
            gap = (seq - self._last_seq - 1) % 256
            self._rx_lost += gap
        self._last_seq = seq
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is not None:
            if self._vehicle_time_ms is None or t_ms > self._vehicle_time_ms:
                self._vehicle_time_ms = int(t_ms)
            off = mono_ns - int(t_ms) * 1_000_000
            if self._clock_offset_ns is None or off < self._clock_offset_ns:
                self._clock_offset_ns = off
        if mtype == "ATTITUDE":
            self._telemetry.add(mono_ns)
        elif mtype == "SYSTEM_TIME":
            with self._time_cond:
                self._acked_time_ms = int(msg.time_boot_ms)
                self._time_cond.notify_all()
        elif mtype == "HEARTBEAT":
            self._armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        elif mtype == "COMMAND_ACK":
            self.commands.on_ack(msg)
        elif mtype == "PARAM_VALUE":
            self.params.on_param_value(msg)
        elif mtype == "STATUSTEXT":
            self._statustext(msg)
        elif mtype == "TIMESYNC":
            self._timesync(msg, mono_ns)

    def _statustext(self, msg) -> None:
        from protocol.telemetry import join_statustext

        chunk_id = int(getattr(msg, "id", 0) or 0)
        if chunk_id == 0:
            parts = [msg]
        else:
            parts = self._chunks.setdefault(chunk_id, [])
            parts.append(msg)
            raw = msg.text.encode() if isinstance(msg.text, str) else msg.text
            if len(raw.rstrip(b"\0")) >= 50:
                return  # more chunks to come
            del self._chunks[chunk_id]
        text = join_statustext(parts)
        wall = self._wall()
        with self._state_lock:
            self._statustexts.append((wall, int(msg.severity), text))
            self._statustext_count += 1
        self.params.on_statustext(text)
        self._emit("statustext", text, {"severity": int(msg.severity)})

    def _timesync(self, msg, mono_ns: int) -> None:
        if msg.tc1 == 0:  # a request from the vehicle: answer with our clock
            self.send(mav.MAVLink_timesync_message(self._mono(), msg.ts1))
            return
        with self._state_lock:
            sent = self._timesync_sent.pop(int(msg.ts1), None)
        if sent is not None:
            self._rtt_ms.append((mono_ns - sent) / 1e6)

    # --- housekeeping thread ---------------------------------------------------------------

    def _housekeeping_loop(self) -> None:
        next_hb = next_ts = self._mono()
        while not self._stop.is_set():
            now = self._mono()
            try:
                if now >= next_hb:
                    next_hb = now + self._hb_period_ns
                    self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                                            mav.MAV_STATE_ACTIVE, 3))
                if now >= next_ts and self._vehicle is not None and not self._lost:
                    next_ts = now + self._ts_period_ns
                    self.send_timesync()
                self._check_link(now)
                self.commands.poll()
                self.params.poll()
            except OSError as exc:
                self._emit("link_fault", f"send failed: {exc}")
            self._stop.wait(self._hk_period_s)

    def send_timesync(self) -> None:
        """Send one TIMESYNC request (the round trip lands in health())."""
        ts = self._mono()
        with self._state_lock:
            if len(self._timesync_sent) > 100:
                self._timesync_sent.clear()
            self._timesync_sent[ts] = ts
        self.send(mav.MAVLink_timesync_message(0, ts))

    def _check_link(self, now_ns: int) -> None:
        last = self._last_rx_ns
        if self._vehicle is None or self._lost or last is None:
            return
        silence = now_ns - last
        if silence > self._link_timeout_ns:
            self._lost = True
            self._lost_count += 1
            self._emit("link_lost", f"no frame from the vehicle for {silence / 1e9:.2f} s",
                       {"silence_s": silence / 1e9, "lost_count": self._lost_count})

    def _emit(self, kind: str, text: str, data: dict | None = None) -> None:
        ev = LinkEvent(kind, text, data or {}, self._wall())
        if kind in ("link_lost", "link_fault", "recv_error"):
            log.warning("%s", text)
        else:
            log.debug("%s: %s", kind, text)
        for cb in list(self._listeners):
            try:
                cb(ev)
            except Exception:  # a listener's fault must not stop the link
                log.exception("link listener failed")

