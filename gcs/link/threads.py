"""The link client's two threads (docs/architecture.md, "Timing and threads"): the receive
path, from a datagram to the state, health, events and listeners, and the housekeeping loop
(HEARTBEAT, TIMESYNC, link lost, retries, LinkStats). `LinkThreads` is a part of
gcs.link.client.LinkClient: the state it shares with the client is declared here and set
in `LinkClient.__init__`; what each does is in the docstring of gcs.link."""

from __future__ import annotations

import functools
import logging
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mav

from gcs.events import (
    FailsafeChanged,
    GcsEventBase,
    LinkFault,
    LinkLost,
    LinkRegained,
    LinkStats,
    StatusText,
    VehicleFound,
)
from gcs.link.health import FrameWindow, LinkViewTracker
from gcs.link.identity import VehicleIdentity, autopilot_name, with_article
from gcs.link.signing import SIGNED_VEHICLE_HINT, SignatureCheck
from protocol.framing import Frame, parse_bytes
from protocol.mavfast import has_nonfinite
from protocol.signing import signing_timestamp_now
from protocol.statustext import StatustextAssembler
from protocol.telemetry import SETPOINT_RX_NAME
from protocol.text_safety import is_safe, safe_text
from protocol.vehicle_state import GCS_HEARTBEAT_CAUSE, health_causes, mode_name
from runtime.mavlink_env import mavutil

if TYPE_CHECKING:
    from gcs.commands import CommandManager, RoundTrip
    from gcs.link.client import RecorderLike
    from gcs.params_cache import ParamsCache

__all__ = ["LinkThreads"]

log = logging.getLogger(__name__)


@functools.lru_cache(maxsize=256)
def _text(value: str | bytes) -> str:
    """safe_text of a short name that repeats (a DEBUG_VECT's: a bundle's dozen, every bundle)."""
    return safe_text(value)


class LinkThreads:
    """The receive and housekeeping threads of LinkClient (see the module docstring)."""

    # --- the state shared with the client (set in LinkClient.__init__) -------------------------

    connection_string: str
    target_system: int
    commands: CommandManager
    params: ParamsCache
    rtt: RoundTrip
    _conn: Any
    _decoder: Any
    _checker: SignatureCheck | None
    _recorder: RecorderLike | None
    _wall: Callable[[], int]
    _mono: Callable[[], int]
    _stop: threading.Event
    _quiet: bool
    _listeners: list[Callable[[GcsEventBase], None]]
    _msg_listeners: list[Callable[[Any, int], None]]
    _waiters: list[tuple[Callable[[Any], bool], Future]]
    _state_lock: threading.Lock
    _view_lock: threading.Lock
    _view: LinkViewTracker
    _time_cond: threading.Condition
    _acked_time_ms: int | None
    _ack_waiters: list[int]
    _vehicle_event: threading.Event
    _vehicle: tuple[int, int] | None
    _identity: VehicleIdentity | None
    _others: dict[int, str]
    _lost: bool
    _lost_count: int
    _rx_frames: int
    _counts: dict[str, int]
    _statustexts: deque[tuple[int, int, str]]
    _statustext_count: int
    _assembler: StatustextAssembler
    _system_status: int | None
    _failsafe: tuple[str, ...]
    _health_causes: tuple[str, ...]
    _flight_mode: str
    _telemetry: FrameWindow
    _rtt_ms: deque[float]
    _timesync_sent: dict[int, int]
    _latest: dict[str, Any]
    _hb_period_ns: int
    _ts_period_ns: int
    _hk_period_s: float
    _stats_period_ns: int
    _link_timeout_ns: int
    # the vehicle's state (LinkClient._reset_vehicle_state)
    _last_rx_ns: int | None
    _last_seq: int | None
    _rx_vehicle_frames: int
    _rx_lost: int
    _armed: bool | None
    _vehicle_time_ms: int | None
    _clock_offset_ns: int | None

    if TYPE_CHECKING:  # the client's, used here
        @property
        def signing(self) -> bool: ...

        def send(self, msg: mav.MAVLink_message) -> int: ...

        def link_stats_event(self) -> LinkStats: ...

        def _reset_vehicle_state(self) -> None: ...

    # --- receive thread --------------------------------------------------------------------

    def _rx_loop(self) -> None:
        conn = self._conn
        datagrams = isinstance(conn, (mavutil().mavudp, mavutil().mavmcast))
        tail = b""
        while not self._stop.is_set():
            try:
                conn.select(0.05)
                while not self._stop.is_set():
                    data = conn.recv() if datagrams else conn.recv(4096)
                    if isinstance(data, str) or data is None:
                        break  # pymavlink's "nothing waiting"
                    if not datagrams:
                        if not data:
                            break
                        data, tail = tail + bytes(data), b""
                    tail = self._bytes_in(bytes(data), self._wall(), self._mono(), stream=not datagrams)
            except OSError as exc:
                if not self._stop.is_set():
                    self._emit(LinkFault(f"receive failed: {exc}"))
                self._stop.wait(0.1)

    def receive_datagram(self, data: bytes, wall_ns: int | None = None, mono_ns: int | None = None) -> None:
        """Handle one datagram as if it had arrived now (the receive thread's path; also for tests)."""
        self._bytes_in(bytes(data), self._wall() if wall_ns is None else wall_ns,
                       self._mono() if mono_ns is None else mono_ns, stream=False)

    def _bytes_in(self, data: bytes, wall_ns: int, mono_ns: int, *, stream: bool) -> bytes:
        """One datagram (or one read of a stream): parse it on its own, handle its frames; the
        stream's unfinished frame is returned."""
        c = self._counts
        c["datagrams"] += 1
        try:
            parsed = parse_bytes(data, self._decoder, stream=stream)
        except Exception:  # a hostile datagram must never stop the receive thread
            log.debug("datagram of %d bytes could not be parsed", len(data), exc_info=True)
            c["bad_frames"] += 1
            c["flagged_datagrams"] += 1
            return b""
        flagged = parsed.faulty or (not stream and not data)
        c["bad_frames"] += parsed.bad + (1 if not stream and not data else 0)
        c["truncated"] += parsed.truncated
        # the frames of one datagram arrived together; each gets its own log time, 1 ns apart, so
        # a lockstep datagram holding several bundles still has one vehicle time per log time
        for i, frame in enumerate(parsed.frames):
            try:
                if not self._frame(frame, wall_ns + i, mono_ns):
                    flagged = True
            except Exception:  # a frame's odd content must never stop the receive thread
                log.warning("a %s frame from %d/%d could not be handled", frame.msg.get_type(), frame.sysid,
                            frame.compid, exc_info=True)
                flagged = True
        if flagged:
            c["flagged_datagrams"] += 1
        return parsed.tail

    def _frame(self, frame: Frame, wall_ns: int, mono_ns: int) -> bool:
        """Handle one decoded frame; False when it is counted as not the vehicle's good frame."""
        c = self._counts
        msg = frame.msg
        if self._checker is not None:
            our_ts = signing_timestamp_now(wall_ns / 1e9)
            if not frame.signed or not self._checker.check(bytes(msg.get_msgbuf()), frame.sysid, frame.compid,
                                                            our_ts):
                c["signing_rejected"] += 1
                return False
        if frame.sysid != self.target_system:
            c["foreign_frames"] += 1
            if frame.known and msg.get_msgId() == mav.MAVLINK_MSG_ID_HEARTBEAT:
                self._other_heartbeat(frame)
            return False
        good = True
        if not frame.known:
            c["unknown_frames"] += 1
            good = False
        elif has_nonfinite(msg):
            c["nonfinite_frames"] += 1
            good = False
        if frame.signed and self._checker is None:
            c["signed_unverified"] += 1
        self._rx_frames += 1
        rec = self._recorder
        if rec is not None:
            rec.record("rx", msg, log_time_ns=wall_ns)
        if not frame.known:
            return False
        mtype = msg.get_type()
        if self._vehicle is None and mtype == "HEARTBEAT" and msg.type != mav.MAV_TYPE_GCS:
            self._found(frame)
        vehicle = self._vehicle
        if vehicle is not None and (frame.sysid, frame.compid) == vehicle:
            self._vehicle_frame(msg, mtype, mono_ns, trusted=good)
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
        return good

    def _found(self, frame: Frame) -> None:
        msg = frame.msg
        ident = VehicleIdentity(frame.sysid, frame.compid, int(msg.autopilot), int(msg.type))
        self._identity = ident
        self._vehicle = (frame.sysid, frame.compid)
        self._vehicle_event.set()
        text = f"vehicle {frame.sysid}/{frame.compid} found"
        if ident.foreign:
            text += f": {with_article(autopilot_name(ident.autopilot))} autopilot, not the rdcdrc SITL"
        if not self.signing and frame.signed:
            text += f"; {SIGNED_VEHICLE_HINT}"
        self._emit(VehicleFound(text, sysid=frame.sysid, compid=frame.compid, autopilot=ident.autopilot,
                                vehicle_type=ident.vehicle_type))

    def _other_heartbeat(self, frame: Frame) -> None:
        msg = frame.msg
        name = "a GCS" if msg.type == mav.MAV_TYPE_GCS else autopilot_name(int(msg.autopilot))
        with self._state_lock:
            new = frame.sysid not in self._others and len(self._others) < 255
            if new:
                self._others[frame.sysid] = name
        if new:
            log.info("another system (sysid %d, %s) sends HEARTBEATs on %s; following sysid %d only",
                        frame.sysid, name, self.connection_string, self.target_system)

    def _vehicle_frame(self, msg, mtype: str, mono_ns: int, *, trusted: bool = True) -> None:
        """The followed vehicle's frame. trusted=False (a NaN/inf field): it still counts as a sign
        of life, but its sequence number and time_boot_ms move neither the loss figure nor the clock."""
        if self._lost:
            self._lost = False
            self._reset_vehicle_state()
            self._emit(LinkRegained("link to the vehicle regained", lost_count=self._lost_count))
        self._last_rx_ns = mono_ns
        if trusted:
            self._rx_vehicle_frames += 1
            seq = msg.get_seq()
            if self._last_seq is not None:
                gap = (seq - self._last_seq - 1) % 256
                self._rx_lost += gap
            self._last_seq = seq
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is not None and trusted:
            if self._vehicle_time_ms is None or t_ms > self._vehicle_time_ms:
                self._vehicle_time_ms = int(t_ms)
            off = mono_ns - int(t_ms) * 1_000_000
            if self._clock_offset_ns is None or off < self._clock_offset_ns:
                self._clock_offset_ns = off
        if mtype == "ATTITUDE":
            self._telemetry.add(mono_ns)
            if trusted:
                with self._view_lock:
                    self._view.on_bundle(int(msg.time_boot_ms))
        elif mtype == "DEBUG_VECT":
            if trusted and _text(msg.name) == SETPOINT_RX_NAME:
                with self._view_lock:
                    self._view.on_setpoint_rx(int(msg.time_usec), msg.x, msg.y, msg.z)
        elif mtype == "SYSTEM_TIME":
            t_ack = int(msg.time_boot_ms)
            with self._time_cond:
                self._acked_time_ms = t_ack
                # wake a waiter only when its stamp is reached: a lockstep window acknowledges 32
                # setpoints for each one the streamer waits for
                if self._ack_waiters and t_ack >= min(self._ack_waiters):
                    self._time_cond.notify_all()
        elif mtype == "HEARTBEAT":
            self._heartbeat(msg)
        elif mtype == "SYS_STATUS":
            self._health_causes = health_causes(int(msg.onboard_control_sensors_present),
                                                int(msg.onboard_control_sensors_health))
        elif mtype == "COMMAND_ACK":
            self.commands.on_ack(msg)
        elif mtype == "PARAM_VALUE":
            self.params.on_param_value(msg)
        elif mtype == "STATUSTEXT":
            self._statustext(msg)
        elif mtype == "TIMESYNC":
            self._timesync(msg, mono_ns)

    def _heartbeat(self, msg) -> None:
        self._armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        status = int(msg.system_status)
        self._system_status = status
        if msg.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._flight_mode = mode_name(int(msg.custom_mode))
        # failsafe causes: system_status CRITICAL, the cause in SYS_STATUS's health bits (the vehicle
        # sends it just before its HEARTBEAT); a disarmed CRITICAL vehicle without one: the GCS heartbeat
        causes: tuple[str, ...] = ()
        if status == mav.MAV_STATE_CRITICAL:
            causes = self._health_causes or ((GCS_HEARTBEAT_CAUSE,) if not self._armed else ("unknown",))
        if causes != self._failsafe:
            self._failsafe = causes
            text = f"failsafe: {', '.join(causes)}" if causes else "failsafe cleared"
            self._emit(FailsafeChanged(text, active=bool(causes), causes=causes))

    def _statustext(self, msg) -> None:
        done = self._assembler.feed_message(msg)
        if done is None:
            return  # more chunks to come
        text = safe_text(done.text)
        if not is_safe(done.text):
            self._counts["escaped_texts"] += 1
        wall = self._wall()
        with self._state_lock:
            self._statustexts.append((wall, done.severity, text))
            self._statustext_count += 1
        self.params.on_statustext(text)  # made safe: a refusal's reason is shown to people
        self._emit(StatusText(text, severity=done.severity))
    def _timesync(self, msg, mono_ns: int) -> None:
        if msg.tc1 == 0:  # a request from the vehicle: answer with our clock
            self.send(mav.MAVLink_timesync_message(self._mono(), msg.ts1))
            return
        with self._state_lock:
            sent = self._timesync_sent.pop(int(msg.ts1), None)
        if sent is not None:
            self._rtt_ms.append((mono_ns - sent) / 1e6)
            self.rtt.add((mono_ns - sent) / 1e9)

    # --- housekeeping thread ---------------------------------------------------------------

    def _housekeeping_loop(self) -> None:
        next_hb = next_ts = self._mono()
        next_stats = next_hb + self._stats_period_ns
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
                if self._stats_period_ns > 0 and now >= next_stats:
                    next_stats = now + self._stats_period_ns
                    if self._vehicle is not None and not self._lost and self._last_rx_ns is not None:
                        self._emit(self.link_stats_event())
                self._check_link(now)
                self.commands.poll()
                self.params.poll()
            except OSError as exc:
                if not self._stop.is_set():
                    self._emit(LinkFault(f"send failed: {exc}"))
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
        if silence > self._link_timeout_ns and not self._stop.is_set():
            self._lost = True
            self._lost_count += 1
            self._emit(LinkLost(f"no frame from the vehicle for {silence / 1e9:.2f} s", silence_s=silence / 1e9))

    def _emit(self, ev: GcsEventBase) -> None:
        if self._quiet and isinstance(ev, (LinkLost, LinkFault)):
            return  # the link is being closed on purpose
        if isinstance(ev, (LinkLost, LinkFault)):
            log.warning("%s", ev.text)
        else:
            log.debug("%s: %s", ev.kind, ev.text)
        for cb in list(self._listeners):
            try:
                cb(ev)
            except Exception:  # a listener's fault must not stop the link
                log.exception("link listener failed")

