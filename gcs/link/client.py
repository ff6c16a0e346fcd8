"""The link client (`LinkClient`): one pymavlink connection to the vehicle, its life cycle,
sending, waiting and the state and health it keeps (the package docstring of gcs.link says
what it does; its receive and housekeeping threads are gcs.link.threads)."""

from __future__ import annotations

import dataclasses
import logging
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mav

from gcs.commands import CommandManager, RoundTrip
from gcs.events import GcsEventBase, LinkStats
from gcs.link.connection import DEFAULT_CONNECTION, LinkConfigError, open_connection
from gcs.link.health import FrameWindow, LinkCounters, LinkHealth, LinkView, LinkViewTracker, stats_text
from gcs.link.identity import VehicleIdentity
from gcs.link.signing import SIGNED_VEHICLE_HINT, SignatureCheck
from gcs.link.threads import LinkThreads
from gcs.params_cache import ParamsCache
from protocol.link import GCS_COMPID, GCS_SYSID, VEHICLE_COMPID, VEHICLE_SYSID
from protocol.link_budget import LineShare, line_share
from protocol.mavfast import FastMAVLink
from protocol.mavfast import send as mavfast_send
from protocol.quantiles import percentiles
from protocol.statustext import StatustextAssembler

__all__ = ["DENSE_GAP_NS", "LOSSY_PCT", "RCVBUF_BYTES", "LinkClient", "RecorderLike"]

log = logging.getLogger(__name__)

#: a vehicle LINK_LOSS_PCT from which a command's first retry goes out early (gcs.commands)
LOSSY_PCT = 5.0
#: setpoints closer than this are a full-rate stream (the streamer yielding sends one every 100 ms)
DENSE_GAP_NS = 50_000_000
#: bytes of socket receive buffer asked for (a burst of hostile datagrams must not push out the vehicle's)
RCVBUF_BYTES = 4 * 1024 * 1024


class RecorderLike(Protocol):
    def record(self, direction: str, msg: Any, log_time_ns: int | None = None) -> None: ...


class LinkClient(LinkThreads):
    """One MAVLink link to a vehicle; see the docstring of gcs.link.

    connection: any pymavlink connection string (default udpout:127.0.0.1:14560).
    signing_key: 32-byte key (see load_signing_key) or None. recorder: anything with
    record(direction, msg, log_time_ns). target_system: the system id followed (others are
    counted and ignored). stats_period_s: how often a `LinkStats` event gives the LinkView
    (0: never). wall_clock_ns / mono_clock_ns: injected clocks.
    """

    def __init__(self, connection: str = DEFAULT_CONNECTION, *, signing_key: bytes | None = None,
                 recorder: RecorderLike | None = None, link_timeout_s: float = 1.0,
                 heartbeat_period_s: float = 1.0, timesync_period_s: float = 1.0,
                 housekeeping_period_s: float = 0.02, target_system: int = VEHICLE_SYSID,
                 stats_period_s: float = 1.0,
                 wall_clock_ns: Callable[[], int] = time.time_ns,
                 mono_clock_ns: Callable[[], int] = time.monotonic_ns,
                 opener: Callable[[str], Any] = open_connection) -> None:
        if not 1 <= int(target_system) <= 255:
            raise LinkConfigError(f"--target-system {target_system}: a MAVLink system id is 1-255")
        self.connection_string = connection
        self.target_system = int(target_system)
        self._signing_key = signing_key
        self._checker = SignatureCheck(signing_key) if signing_key is not None else None
        self._recorder = recorder
        self._send_listeners: list[Callable[[Any, int], None]] = []
        self._link_timeout_ns = int(link_timeout_s * 1e9)
        self._hb_period_ns = int(heartbeat_period_s * 1e9)
        self._ts_period_ns = int(timesync_period_s * 1e9)
        self._hk_period_s = housekeeping_period_s
        self._stats_period_ns = int(stats_period_s * 1e9)
        self._view = LinkViewTracker()
        self._view_lock = threading.Lock()
        self._wall = wall_clock_ns
        self._mono = mono_clock_ns
        self._opener = opener
        self._conn: Any = None
        # only its stateless decode() is used: pymavlink's, with less Python per frame (protocol.mavfast)
        self._decoder = FastMAVLink(None, GCS_SYSID, GCS_COMPID)
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._listeners: list[Callable[[GcsEventBase], None]] = []
        self._msg_listeners: list[Callable[[Any, int], None]] = []
        self._waiters: list[tuple[Callable[[Any], bool], Future]] = []
        self._vehicle_event = threading.Event()
        self._time_cond = threading.Condition()
        self._acked_time_ms: int | None = None  # last SYSTEM_TIME time_boot_ms (lockstep ack)
        self._ack_waiters: list[int] = []  # the stamps wait_vehicle_time callers wait for
        self._reset_vehicle_state()
        self._vehicle: tuple[int, int] | None = None
        self._identity: VehicleIdentity | None = None
        self._others: dict[int, str] = {}
        self._started_ns: int | None = None
        self._lost = False
        self._lost_count = 0
        self._rx_frames = 0
        self._tx_frames = 0
        self._counts: dict[str, int] = {f.name: 0 for f in dataclasses.fields(LinkCounters)}
        self._statustexts: deque[tuple[int, int, str]] = deque(maxlen=500)
        self._statustext_count = 0
        self._assembler = StatustextAssembler()
        self._system_status: int | None = None
        self._failsafe: tuple[str, ...] = ()
        self._health_causes: tuple[str, ...] = ()  # from the last SYS_STATUS
        self._flight_mode = ""
        self._quiet = False
        self._telemetry = FrameWindow(200)
        self._setpoints = FrameWindow(4000)
        self._rtt_ms: deque[float] = deque(maxlen=300)
        self._timesync_sent: dict[int, int] = {}
        self._latest: dict[str, Any] = {}
        # the round trip every retry waits on (gcs.commands.RoundTrip: TIMESYNC and first-attempt answers)
        self.rtt = RoundTrip()
        self._dense_sp_ns: int | None = None  # the last setpoint sent within DENSE_GAP_NS of the one before
        self._last_sp_ns: int | None = None
        self.commands = CommandManager(self.send, self._mono, hint=self.no_answer_hint, rtt=self.rtt,
                                       line_hold_s=self.line_hold_s, measured=self.real_time_vehicle,
                                       early_copy_s=self.early_copy_s)
        self.params = ParamsCache(self.send, self._mono, self.target, hint=self.no_answer_hint, rtt=self.rtt,
                                  line_hold_s=self.line_hold_s, measured=self.real_time_vehicle)

    def _reset_vehicle_state(self) -> None:
        self._last_rx_ns: int | None = None
        self._last_seq: int | None = None
        self._rx_vehicle_frames = 0
        self._rx_lost = 0
        self._armed: bool | None = None
        self._vehicle_time_ms: int | None = None
        self._clock_offset_ns: int | None = None  # min(rx mono ns - vehicle time ns)

    # --- life cycle ------------------------------------------------------------------------

    def start(self) -> LinkClient:
        """Open the connection (LinkConfigError if it cannot) and start the threads."""
        self._conn = self._opener(self.connection_string)
        if self._signing_key is not None:
            # signs what we send; what we receive is checked here (SignatureCheck), not by pymavlink
            self._conn.setup_signing(self._signing_key, sign_outgoing=True)
        sock = getattr(self._conn, "port", None)
        if isinstance(sock, socket.socket) and sock.type == socket.SOCK_DGRAM:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
            except OSError as exc:  # a smaller buffer still works
                log.debug("SO_RCVBUF: %s", exc)
        self._started_ns = self._mono()
        self._stop.clear()
        for name, target in (("gcs-link-rx", self._rx_loop), ("gcs-link-hk", self._housekeeping_loop)):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        """Stop the threads, fail outstanding requests and close the connection. Closing on purpose
        is quiet: no `LinkLost` or `LinkFault` is raised from here on."""
        self._quiet = True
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

    def __enter__(self) -> LinkClient:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- wiring ----------------------------------------------------------------------------

    def set_recorder(self, recorder: RecorderLike | None) -> None:
        """Record every frame from now on into `recorder` (None: stop recording)."""
        self._recorder = recorder

    def add_listener(self, callback: Callable[[GcsEventBase], None]) -> None:
        """callback(event) for every link event (a gcs.events dataclass; on the raising thread: keep it short)."""
        self._listeners.append(callback)

    def add_message_listener(self, callback: Callable[[Any, int], None]) -> None:
        """callback(msg, rx_wall_ns) for every frame of the followed system (receive thread: keep it short)."""
        self._msg_listeners.append(callback)

    def add_send_listener(self, callback: Callable[[Any, int], None]) -> None:
        """callback(msg, tx_wall_ns) for every frame sent, after it went out (the sending
        thread, e.g. the 200 Hz streamer: keep it short and never block)."""
        self._send_listeners.append(callback)

    def target(self) -> tuple[int, int]:
        """(sysid, compid) that commands and parameter requests go to."""
        return self._vehicle or (self.target_system, VEHICLE_COMPID)

    @property
    def signing(self) -> bool:
        return self._signing_key is not None

    @property
    def identity(self) -> VehicleIdentity | None:
        """The followed vehicle as its first HEARTBEAT told it (None before)."""
        return self._identity

    def counters(self) -> LinkCounters:
        """The link's counts of what was not simply the vehicle's good frames."""
        return LinkCounters(**self._counts)

    def no_answer_hint(self) -> str | None:
        """What probably keeps the vehicle from answering, when the link can see it (None: nothing seen):
        the vehicle signs its frames and the GCS has no key, or the vehicle's signatures do not check."""
        c = self._counts
        if not self.signing and c["signed_unverified"]:
            return SIGNED_VEHICLE_HINT
        if self.signing and c["signing_rejected"] and self._vehicle is None:
            return "the vehicle's frames fail the signature check: is --signing-key the vehicle's key?"
        return None

    # --- sending ---------------------------------------------------------------------------

    def send(self, msg: mav.MAVLink_message) -> int:
        """Pack (with sequence number and signature) and send one message; returns the wall ns
        at which it went out. Thread-safe; the frame is recorded."""
        conn = self._conn
        if conn is None:
            raise RuntimeError("link not started")
        with self._send_lock:
            mavfast_send(conn.mav, msg)  # pymavlink's MAVLink.send, packed by protocol.mavfast
            wall = self._wall()
            self._tx_frames += 1
        if msg.get_msgId() == mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            now = self._mono()
            self._setpoints.add(now)
            if self._last_sp_ns is not None and now - self._last_sp_ns < DENSE_GAP_NS:
                self._dense_sp_ns = now
            self._last_sp_ns = now
        rec = self._recorder
        if rec is not None:
            rec.record("tx", msg, log_time_ns=wall)
        for listener in self._send_listeners:
            listener(msg, wall)
        return wall

    def command(self, command: int, params=(), timeout_s: float = 0.5, retries: int = 3,
                total_s: float | None = None) -> Future:
        """COMMAND_LONG to the vehicle; Future[CommandResult]. timeout_s: the least an attempt waits
        (the measured round trip may make it longer, gcs.commands); total_s: a bound on the whole."""
        return self.commands.submit(command, params, self.target(), timeout_s, retries, total_s)

    def arm(self, arm: bool = True, timeout_s: float = 0.5, retries: int = 3, total_s: float | None = None) -> Future:
        """MAV_CMD_COMPONENT_ARM_DISARM; Future[CommandResult]."""
        return self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0,), timeout_s, retries, total_s)

    # --- the control plane on a narrow line (docs/link-gcs.md, "Commands and parameters") ----

    def line_share(self) -> LineShare:
        """The line as the vehicle's LINK_* values say (a PARAM_SET of one still unanswered counts as
        done: the line may already be the new one)."""
        values = self.params.values()
        values.update(self.params.requested())
        return line_share(values)

    def real_time_vehicle(self) -> bool:
        """No lockstep acknowledgement (SYSTEM_TIME) has come: retries wait the measured round trip alone."""
        return self._acked_time_ms is None

    def early_copy_s(self) -> float:
        """When a command's second copy goes out on a lossy line (LINK_LOSS_PCT of LOSSY_PCT or more,
        a real-time vehicle, a measured round trip): half the smoothed round trip, 20 ms at least; 0
        elsewhere (gcs.commands)."""
        srtt = self.rtt.srtt_s
        if srtt is None or not self.real_time_vehicle():
            return 0.0
        loss = self.params.get("LINK_LOSS_PCT")
        if loss is None or not loss >= LOSSY_PCT:
            return 0.0
        return max(0.02, srtt / 2)

    def control_pending(self) -> bool:
        """A command or a parameter exchange waits for the vehicle's answer."""
        return self.commands.pending() > 0 or self.params.pending() > 0

    def yield_slots(self) -> bool:
        """Whether the setpoint streamer should leave the line to commands and parameters now, on a
        line the stream fills (protocol.link_budget.LineShare.narrow): while one is pending, and
        while the vehicle is disarmed (its HEARTBEAT says so and no arm was accepted since: a
        disarmed vehicle needs a fresh setpoint, not 200 a second, and the arm then finds room)."""
        if self._acked_time_ms is not None:
            return False
        disarmed = self._armed is False and self.commands.last_arm_accepted is not True
        return (disarmed or self.control_pending()) and self.line_share().narrow

    def line_hold_s(self) -> float:
        """How long a command or parameter request should still wait before it goes out: on a
        narrow line, until the queue the full-rate stream kept full has room again (LineShare.room_s
        after the last full-rate setpoint; 0: send now)."""
        dense = self._dense_sp_ns
        if dense is None or self._acked_time_ms is not None:
            return 0.0  # nothing streamed yet, or a lockstep vehicle (its commands wait in no queue: docs/link.md)
        share = self.line_share()
        if not share.narrow:
            return 0.0
        return max(0.0, share.drain_s - (self._mono() - dense) / 1e9)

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
            if self._acked_time_ms is not None and self._acked_time_ms >= time_boot_ms:
                return self._acked_time_ms
            self._ack_waiters.append(time_boot_ms)
            try:
                while self._acked_time_ms is None or self._acked_time_ms < time_boot_ms:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0 or self._stop.is_set():
                        return None
                    self._time_cond.wait(remaining)
                return self._acked_time_ms
            finally:
                self._ack_waiters.remove(time_boot_ms)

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
        """(wall ns, severity, text) of the STATUSTEXTs received (the last 500), texts made safe."""
        with self._state_lock:
            return list(self._statustexts)

    def state_text(self, now_ns: int | None = None) -> tuple[str, str]:
        """(state, words): "waiting" / "connected" / "lost" and what that means on this link."""
        now = self._mono() if now_ns is None else now_ns
        conn = self.connection_string
        if self._vehicle is None:
            since = (now - self._started_ns) / 1e9 if self._started_ns is not None else 0.0
            who = "a vehicle" if self.target_system == VEHICLE_SYSID else f"vehicle sysid {self.target_system}"
            text = f"waiting for {who} on {conn} (no HEARTBEAT for {since:.0f} s)"
            others = self._others_text()
            if others:
                text += f"; heard {others}: --target-system N follows another"
            hint = self.no_answer_hint()
            if hint:
                text += f"; {hint}"
            return "waiting", text
        sysid, compid = self._vehicle
        if self._lost:
            last = self._last_rx_ns
            silence = (now - last) / 1e9 if last is not None else 0.0
            return "lost", f"no frame from vehicle {sysid}/{compid} for {silence:.0f} s on {conn}; still listening"
        ident = self._identity
        return "connected", f"{ident.describe() if ident else f'vehicle {sysid}/{compid}'} on {conn}"

    def _others_text(self) -> str:
        with self._state_lock:
            items = sorted(self._others.items())
        return ", ".join(f"sysid {s} ({name})" for s, name in items)

    def vehicle_armed(self) -> bool | None:
        """The followed vehicle's armed flag from its last HEARTBEAT (None: no HEARTBEAT yet)."""
        return self._armed

    def last_rx_age_s(self) -> float | None:
        """Seconds since the last frame from the vehicle (None before one): LinkHealth.last_rx_age_s
        without the rest of health(), whose windows' rates and percentiles cost a millisecond or more
        (the flight's watchdog asks ten times a second)."""
        last = self._last_rx_ns
        return None if last is None else (self._mono() - last) / 1e9

    def health(self) -> LinkHealth:
        now = self._mono()
        p50, p99 = self._telemetry.period_percentiles_ms((50.0, 99.0), 60)
        rtts = list(self._rtt_ms)
        r50, r99 = percentiles(rtts, (50.0, 99.0)) if rtts else (None, None)
        expected = self._rx_vehicle_frames + self._rx_lost
        last = self._last_rx_ns
        counters = self.counters()
        state, text = self.state_text(now)
        with self._state_lock:
            others = tuple(sorted(self._others.items()))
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
            bad_frames=counters.bad_frames + counters.truncated + counters.signing_rejected,
            signing=self.signing,
            signing_rejected=counters.signing_rejected,
            telemetry_rate_hz=self._telemetry.rate_hz(now, 2_000_000_000),
            telemetry_period_p50_ms=p50,
            telemetry_period_p99_ms=p99,
            setpoint_rate_hz=self._setpoints.rate_hz(now, 1_000_000_000),
            rtt_last_ms=rtts[-1] if rtts else None,
            rtt_p50_ms=r50,
            rtt_p99_ms=r99,
            vehicle_time_ms=self._vehicle_time_ms,
            statustexts=self._statustext_count,
            system_status=self._system_status,
            failsafe_causes=self._failsafe,
            flight_mode=self._flight_mode,
            state=state,
            state_text=text,
            counters=counters,
            target_system=self.target_system,
            identity=self._identity,
            other_systems=others,
            view=self.link_view(rtts),
        )

    def link_view(self, rtt_ms: list[float] | None = None) -> LinkView:
        """The link as it is (LinkView): the vehicle's setpoint counters, telemetry rate and loss, latency."""
        rtts = list(self._rtt_ms) if rtt_ms is None else rtt_ms
        with self._view_lock:
            return self._view.view(rtts)

    def link_stats_event(self) -> LinkStats:
        """The LinkStats event of the link now (what the housekeeping thread emits each stats period)."""
        v = self.link_view()
        expected = self._rx_vehicle_frames + self._rx_lost
        return LinkStats(stats_text(v), vehicle_sp_rate_hz=v.vehicle_sp_rate_hz,
                         vehicle_sp_age_ms=v.vehicle_sp_age_ms, vehicle_sp_refused=v.vehicle_sp_refused,
                         telemetry_rate_hz=v.telemetry_rate_hz, telemetry_loss_pct=v.telemetry_loss_pct,
                         telemetry_bundles=v.telemetry_bundles, telemetry_lost=v.telemetry_lost,
                         latency_ms=v.latency_ms,
                         frame_loss_pct=100.0 * self._rx_lost / expected if expected else 0.0,
                         time_boot_ms=v.vehicle_sp_time_ms)

    def rtt_samples_ms(self) -> list[float]:
        """TIMESYNC round trips measured so far (the last 300), ms."""
        return list(self._rtt_ms)

    def telemetry_periods_ms(self) -> list[float]:
        """Inter-arrival times of ATTITUDE frames (the last 200), ms."""
        ts = self._telemetry.times()
        return [(b - a) / 1e6 for a, b in zip(ts, ts[1:])]

