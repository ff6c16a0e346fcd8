"""The link client: one pymavlink connection to the vehicle, its threads and its health.

Threads (docs/architecture.md, "Timing and threads"):
- the receive thread reads one datagram at a time and parses it on its own
  (protocol.framing: what one datagram holds never changes how the next is read), checks
  signatures, records every frame of the followed system, and feeds the parameter cache,
  the command manager, the lockstep acknowledgement, the health figures and the listeners;
- the housekeeping thread (every 20 ms) sends the 1 Hz HEARTBEAT and TIMESYNC, declares
  the link lost after `link_timeout_s` without a frame from the vehicle, and drives the
  command and parameter retries. It keeps sending HEARTBEATs while no vehicle answers, so
  a vehicle started later is found; `health().state_text` says what the link waits for.
Sends from any thread are serialised by one lock (a pymavlink connection is not safe
for concurrent sends: sequence numbers, signing timestamps).

A vehicle that lies (docs/architecture.md, "The link"): everything that is not simply the
vehicle's good frames is counted in `LinkCounters` and never stops the receive thread:
- garbage, bad CRCs, bad lengths, datagrams cut inside a frame (`bad_frames`,
  `truncated`); a good frame after a bad one in the same datagram is kept;
- frames from another system than `target_system` (sysid 1 by default) are counted in
  `foreign_frames`, neither recorded nor delivered; the systems that sent a HEARTBEAT are
  listed in `LinkHealth.other_systems`;
- the vehicle's frames with a NaN or infinite field are kept and recorded (the recorder
  writes the strings "NaN"/"Infinity"/"-Infinity") and counted in `nonfinite_frames`; their
  time_boot_ms does not move the link's vehicle clock;
- with a key, unsigned, badly signed and replayed frames are refused (`signing_rejected`;
  the stream's timestamp moves only on a good signature); without one, signed frames from
  the vehicle are counted (`signed_unverified`) and every "no answer" says
  `the vehicle signs its frames: give --signing-key FILE` (`no_answer_hint`);
- text from the vehicle is made safe (protocol.text_safety.safe_text) before it becomes
  an event, a log entry or a `statustexts()` entry;
- the vehicle's first HEARTBEAT says what it is (`VehicleIdentity`): a PX4 or ArduPilot
  autopilot is named as such (`identity.refusal()` says why a scenario cannot be flown).

Every frame sent, and every frame received from the followed system, goes to the
recorder (`set_recorder`), whose `record` never blocks. A received frame's log time is its
datagram's receive time (wall clock) plus its place in the datagram in ns (0, 1, 2...).
Events go to the listeners as the typed events of gcs.events: `VehicleFound`, `LinkLost`,
`LinkRegained`, `LinkFault` (a send or receive failure), `StatusText` (reassembled by
protocol.statustext) and `FailsafeChanged`. Listeners run on the thread that raised the event and must be short
(the session's dispatcher queues them for slower consumers).

The link as it is (docs/link-gcs.md): `LinkHealth.view` (`LinkView`) holds the setpoints as the
vehicle received them (its own counters, DEBUG_VECT SPRX in every bundle), the telemetry rate and
the bundles missing from the vehicle's 66 ms cadence, and the latency (TIMESYNC round trip / 2);
the housekeeping thread emits them as a `LinkStats` event once a second (`stats_period_s`).

Vehicle state comes from MAVLink fields, never from STATUSTEXT words: armed from HEARTBEAT
base_mode, the flight mode from HEARTBEAT custom_mode (PX4's layout, protocol.vehicle_state.mode_name:
`LinkHealth.flight_mode`), the failsafe from HEARTBEAT system_status (MAV_STATE_CRITICAL) and its
causes from SYS_STATUS's health bits (protocol.vehicle_state.health_causes; a disarmed CRITICAL
vehicle without one: the GCS heartbeat's disarm), kept in `LinkHealth.failsafe_causes`; a change
raises `FailsafeChanged`.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mav

from gcs.commands import CommandManager, RoundTrip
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
from gcs.params_cache import ParamsCache
from protocol.framing import Frame, has_nonfinite, parse_bytes
from protocol.link import GCS_COMPID, GCS_SYSID, TELEMETRY_PERIOD_NS, VEHICLE_COMPID, VEHICLE_SYSID
from protocol.link_budget import LineShare, line_share
from protocol.mavfast import FastMAVLink
from protocol.mavfast import send as mavfast_send
from protocol.signing import SignatureChecker, signing_timestamp_now
from protocol.statustext import StatustextAssembler
from protocol.telemetry import SETPOINT_RX_NAME
from protocol.text_safety import is_safe, safe_text
from protocol.vehicle_state import GCS_HEARTBEAT_CAUSE, health_causes, mode_name
from runtime.mavlink_env import mavlink2_environment, mavutil
from runtime.signing_key import SigningKeyFileError, load_signing_key

__all__ = ["DEFAULT_CONNECTION", "SIGNED_VEHICLE_HINT", "LinkClient", "LinkConfigError", "LinkCounters", "LinkHealth",
           "SignatureCheck", "SigningKeyFileError", "VehicleIdentity", "autopilot_name", "load_signing_key",
           "open_connection", "safe_text", "validate_connection_string"]

log = logging.getLogger(__name__)

DEFAULT_CONNECTION = "udpout:127.0.0.1:14560"
#: a vehicle LINK_LOSS_PCT from which a command's first retry goes out early (gcs.commands)
LOSSY_PCT = 5.0
#: setpoints closer than this are a full-rate stream (the streamer yielding sends one every 100 ms)
DENSE_GAP_NS = 50_000_000

_UDP_PREFIXES = ("udp:", "udpin:", "udpout:", "udpbcast:")
_TCP_PREFIXES = ("tcp:", "tcpin:")
_OUTGOING = ("udpout:", "udpbcast:", "tcp:")


class LinkConfigError(ValueError):
    """A connection string that cannot be used; the message says why.

    (A signing key file that cannot be used raises runtime.signing_key.SigningKeyFileError,
    re-exported here with `load_signing_key`.)"""


class RecorderLike(Protocol):
    def record(self, direction: str, msg: Any, log_time_ns: int | None = None) -> None: ...


# --- configuration -------------------------------------------------------------------------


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
    # mavutil picks the MAVLink 2 dialect module by MAVLINK20 when the dialect is set: in this block
    # only, the process's environment is left as it was (runtime.mavlink_env)
    try:
        with mavlink2_environment():
            c = mavutil().mavlink_connection(conn, source_system=source_system, source_component=source_component,
                                             dialect="common", autoreconnect=False)
    except (OSError, ValueError) as exc:
        raise LinkConfigError(f"--connect {conn!r}: cannot open: {exc}") from None
    if getattr(c, "WIRE_PROTOCOL_VERSION", "2.0") != "2.0":
        c.close()
        raise LinkConfigError(f"--connect {conn!r}: pymavlink did not select MAVLink 2")
    return c


# --- events and health ---------------------------------------------------------------------

#: the autopilot this project's SITL says it is in its HEARTBEAT
OUR_AUTOPILOT = mav.MAV_AUTOPILOT_GENERIC
#: autopilots named as people know them
AUTOPILOT_NAMES = {mav.MAV_AUTOPILOT_PX4: "PX4", mav.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}
#: what the GCS says when a vehicle signs its frames and the GCS has no key
SIGNED_VEHICLE_HINT = "the vehicle signs its frames: give --signing-key FILE"
#: bytes of socket receive buffer asked for (a burst of hostile datagrams must not push out the vehicle's)
RCVBUF_BYTES = 4 * 1024 * 1024


def _a(name: str) -> str:
    return f"an {name}" if name[:1] in "AEIOU" else f"a {name}"


def autopilot_name(autopilot: int) -> str:
    """'PX4', 'ArduPilot', or the MAV_AUTOPILOT enum's name without its prefix ('GENERIC')."""
    if autopilot in AUTOPILOT_NAMES:
        return AUTOPILOT_NAMES[autopilot]
    entry = mav.enums["MAV_AUTOPILOT"].get(autopilot)
    return entry.name.removeprefix("MAV_AUTOPILOT_") if entry is not None else f"autopilot {autopilot}"


@dataclass(frozen=True, slots=True)
class VehicleIdentity:
    """The vehicle the link follows, from its first HEARTBEAT."""

    sysid: int
    compid: int
    autopilot: int
    vehicle_type: int

    @property
    def foreign(self) -> bool:
        """Another autopilot than this project's SITL (PX4, ArduPilot...)."""
        return self.autopilot != OUR_AUTOPILOT

    def describe(self) -> str:
        what = f"{_a(autopilot_name(self.autopilot))} autopilot" if self.foreign else "the rdcdrc SITL"
        return f"vehicle {self.sysid}/{self.compid} ({what})"

    def refusal(self) -> str | None:
        """Why a scenario cannot be flown on this vehicle (None: it can)."""
        if not self.foreign:
            return None
        return (f"vehicle {self.sysid}/{self.compid} is {_a(autopilot_name(self.autopilot))} autopilot "
                f"(HEARTBEAT autopilot {self.autopilot}), not the rdcdrc SITL: its parameters, simulation "
                f"commands and lockstep are not this project's")


@dataclass(frozen=True, slots=True)
class LinkCounters:
    """What came in that was not simply the vehicle's good frames (counts since the link started).

    A datagram is parsed on its own (protocol.framing), so none of these ever costs the
    vehicle a frame in another datagram.
    """

    datagrams: int = 0  #: datagrams received (a stream: reads)
    flagged_datagrams: int = 0  #: datagrams holding anything counted below except signed_unverified
    bad_frames: int = 0  #: pieces that are not a frame: garbage, bad CRC, bad length, bad flags
    truncated: int = 0  #: datagrams that end inside a frame
    unknown_frames: int = 0  #: frames of a message id the common dialect does not know
    foreign_frames: int = 0  #: frames from another system than the vehicle followed
    nonfinite_frames: int = 0  #: the vehicle's frames with a NaN or infinite field (kept and recorded)
    signing_rejected: int = 0  #: with a key: unsigned, badly signed or replayed frames refused
    signed_unverified: int = 0  #: without a key: signed frames from the vehicle, taken unchecked
    escaped_texts: int = 0  #: vehicle texts that held characters shown escaped

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def describe(self) -> str:
        """One line of the non-zero counts ('' when all are zero), for people."""
        parts = [(self.bad_frames + self.truncated, "bad frame(s)"), (self.unknown_frames, "unknown frame(s)"),
                 (self.foreign_frames, "frame(s) from other systems"),
                 (self.nonfinite_frames, "frame(s) with NaN/inf fields"),
                 (self.signing_rejected, "frame(s) refused for their signature"),
                 (self.escaped_texts, "text(s) with control characters (shown escaped)")]
        return ", ".join(f"{n} {what}" for n, what in parts if n)


#: the telemetry bundle's period on the vehicle clock, ms (its ATTITUDE stamps are multiples of it)
BUNDLE_PERIOD_MS = TELEMETRY_PERIOD_NS // 1_000_000
#: bundles in the window of the recent telemetry rate and loss (30 x 66 ms: about 2 s of vehicle time)
RECENT_BUNDLES = 30
#: a SPRX whose setpoint is at most this old (ms) counts as "setpoints streaming"
STREAMING_AGE_MS = 100.0
#: the vehicle's SPRX window (1 s of vehicle time) must be full of a stream before its rate counts
SPRX_WINDOW_US = 1_000_000
#: a vehicle time this far behind the latest (ms) is a vehicle that restarted
RESTART_BACK_MS = 1000
#: TIMESYNC round trips (one a second) whose median makes the latency: few, so a link that
#: changes (a LINK_* set) shows within seconds
LATENCY_SAMPLES = 5


@dataclass(frozen=True, slots=True)
class LinkView:
    """The link as it is (docs/link-gcs.md): the setpoints as the vehicle received them (its own
    counters, DEBUG_VECT SPRX), the telemetry rate and loss on the vehicle's 66 ms cadence, the
    latency. None: not measured yet. Rates Hz, ages and latency ms; rates per vehicle second."""

    #: setpoints the vehicle accepted in its last second of vehicle time (latest SPRX)
    vehicle_sp_rate_hz: float | None = None
    #: age of its last accepted setpoint when the vehicle sent that SPRX
    vehicle_sp_age_ms: float | None = None
    #: setpoints the vehicle refused so far
    vehicle_sp_refused: int | None = None
    #: vehicle time of the latest SPRX
    vehicle_sp_time_ms: int | None = None
    #: bundles received per second of vehicle time over the last RECENT_BUNDLES periods
    telemetry_rate_hz: float | None = None
    #: bundles missing from the 66 ms cadence over the same window (%)
    telemetry_loss_pct: float | None = None
    telemetry_bundles: int = 0  #: bundles received since the link started
    telemetry_lost: int = 0  #: bundles missing from the cadence since the link started
    #: one-way latency: TIMESYNC round trip / 2, median of the last LATENCY_SAMPLES round trips
    latency_ms: float | None = None
    #: over the SPRX sent while setpoints streamed (age <= STREAMING_AGE_MS, the vehicle's 1 s
    #: window full of the stream): the median and lowest rate, the largest age, how many
    streaming_sp_rate_hz: float | None = None
    streaming_sp_rate_min_hz: float | None = None
    streaming_sp_age_max_ms: float | None = None
    streaming_samples: int = 0

    @property
    def telemetry_total_loss_pct(self) -> float | None:
        expected = self.telemetry_bundles + self.telemetry_lost
        return 100.0 * self.telemetry_lost / expected if expected else None

    def describe(self) -> str:
        """One line for people ('' when nothing was measured): what `gcs fly` prints at the end."""
        parts = []
        if self.streaming_sp_rate_hz is not None:
            lowest, oldest = self.streaming_sp_rate_min_hz or 0.0, self.streaming_sp_age_max_ms or 0.0
            parts.append(f"the vehicle received setpoints at {self.streaming_sp_rate_hz:.0f}/s (median; lowest "
                         f"{lowest:.0f}/s, oldest {oldest:.0f} ms when a bundle left, "
                         f"{self.vehicle_sp_refused or 0} refused)")
        elif self.vehicle_sp_rate_hz is not None:
            parts.append(f"the vehicle received setpoints at {self.vehicle_sp_rate_hz:.0f}/s "
                         f"({self.vehicle_sp_refused or 0} refused)")
        total = self.telemetry_total_loss_pct
        if total is not None:
            parts.append(f"telemetry {self.telemetry_bundles} bundles, {self.telemetry_lost} lost "
                         f"({total:.1f} %) on the 66 ms cadence")
        if self.latency_ms is not None:
            parts.append(f"latency {self.latency_ms:.1f} ms (TIMESYNC round trip / 2)")
        return "; ".join(parts)


class LinkViewTracker:
    """Builds the LinkView from the vehicle's frames. Pure: no clock, no lock (the client locks)."""

    def __init__(self, streaming_maxlen: int = 20_000) -> None:
        self._recent: deque[int] = deque()
        self._recent_set: set[int] = set()
        self._first_k: int | None = None
        self._last_k: int | None = None
        self._epoch_received = 0
        self._done_expected = 0
        self._done_received = 0
        self._cadence = True
        self._sprx: tuple[float, float, float, int] | None = None
        self._episode_start_us: int | None = None
        self._last_sprx_us: int | None = None
        # rings of the last streaming_maxlen SPRX while streaming, written whole now so a long
        # flight's memory does not grow (docs/architecture.md, "Endurance")
        self._rates = np.full(streaming_maxlen, 0.0)
        self._ages = np.full(streaming_maxlen, 0.0)
        self._streaming_n = 0

    def on_bundle(self, time_boot_ms: int) -> None:
        """One ATTITUDE (the bundle's first frame) with its vehicle time."""
        t = int(time_boot_ms)
        if t % BUNDLE_PERIOD_MS:
            self._cadence = False  # not this project's 66 ms cadence: no loss figure
            return
        k = t // BUNDLE_PERIOD_MS
        last = self._last_k
        if last is not None and (last - k) * BUNDLE_PERIOD_MS > RESTART_BACK_MS:
            self._new_epoch()
            last = None
        if k in self._recent_set:
            return  # the same bundle again
        self._recent.append(k)
        self._recent_set.add(k)
        while len(self._recent) > 2 * RECENT_BUNDLES:
            self._recent_set.discard(self._recent.popleft())
        self._epoch_received += 1
        self._first_k = k if self._first_k is None else min(self._first_k, k)
        self._last_k = k if last is None else max(last, k)

    def _new_epoch(self) -> None:
        if self._first_k is not None and self._last_k is not None:
            self._done_expected += self._last_k - self._first_k + 1
            self._done_received += self._epoch_received
        self._first_k = self._last_k = None
        self._epoch_received = 0
        self._recent.clear()
        self._recent_set.clear()
        self._episode_start_us = None

    def on_setpoint_rx(self, time_usec: int, rate_hz: float, age_ms: float, refused: float) -> None:
        """One DEBUG_VECT SPRX (protocol.telemetry.setpoint_rx_message)."""
        t_us = int(time_usec)
        if self._last_sprx_us is not None and t_us < self._last_sprx_us - RESTART_BACK_MS * 1000:
            self._episode_start_us = None  # the vehicle restarted
        self._last_sprx_us = t_us
        self._sprx = (float(rate_hz), float(age_ms), float(refused), t_us)
        streaming = 0.0 <= age_ms <= STREAMING_AGE_MS
        if not streaming:
            self._episode_start_us = None
            return
        if self._episode_start_us is None:
            self._episode_start_us = t_us
        if t_us - self._episode_start_us >= SPRX_WINDOW_US:
            i = self._streaming_n % self._rates.size
            self._rates[i] = rate_hz
            self._ages[i] = age_ms
            self._streaming_n += 1

    def view(self, rtt_ms: list[float]) -> LinkView:
        """The figures now; rtt_ms: the TIMESYNC round trips measured (oldest first)."""
        sp_rate = sp_age = None
        sp_refused = sp_t = None
        if self._sprx is not None:
            rate, age, refused, t_us = self._sprx
            sp_rate, sp_age = rate, (age if age >= 0 else None)
            sp_refused, sp_t = int(refused), t_us // 1000
        tm_rate = tm_loss = None
        bundles, lost = self._done_received, 0
        if self._cadence and self._first_k is not None and self._last_k is not None:
            first, last = self._first_k, self._last_k
            lo = max(first, last - RECENT_BUNDLES + 1)
            expected = last - lo + 1
            got = sum(1 for k in self._recent if lo <= k <= last)
            tm_rate = got / (expected * BUNDLE_PERIOD_MS / 1000.0)
            tm_loss = 100.0 * (1.0 - got / expected)
            bundles += self._epoch_received
            lost = max(0, self._done_expected + (last - first + 1) - bundles)
        elif self._cadence:
            lost = max(0, self._done_expected - bundles)
        else:
            bundles = 0
        recent_rtt = rtt_ms[-LATENCY_SAMPLES:]
        latency = float(np.median(recent_rtt)) / 2.0 if recent_rtt else None
        n = min(self._streaming_n, self._rates.size)
        rates = self._rates[:n] if n else None
        return LinkView(
            vehicle_sp_rate_hz=sp_rate, vehicle_sp_age_ms=sp_age, vehicle_sp_refused=sp_refused,
            vehicle_sp_time_ms=sp_t, telemetry_rate_hz=tm_rate, telemetry_loss_pct=tm_loss,
            telemetry_bundles=bundles, telemetry_lost=lost, latency_ms=latency,
            streaming_sp_rate_hz=float(np.median(rates)) if rates is not None else None,
            streaming_sp_rate_min_hz=float(rates.min()) if rates is not None else None,
            streaming_sp_age_max_ms=float(self._ages[:n].max()) if n else None,
            streaming_samples=n)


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
    #: every piece refused: not a frame, cut short, or (with a key) refused for its signature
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
    #: the vehicle's HEARTBEAT system_status (MAV_STATE), None before its first HEARTBEAT
    system_status: int | None = None
    #: the active failsafe causes (protocol.vehicle_state names, e.g. ("setpoint_timeout",)): HEARTBEAT
    #: system_status CRITICAL, the cause from SYS_STATUS's health bits; empty: none
    failsafe_causes: tuple[str, ...] = ()
    #: the flight mode from HEARTBEAT custom_mode (PX4's layout: "OFFBOARD", "STABILIZED"); "" before one
    flight_mode: str = ""
    #: "waiting" (no vehicle yet), "connected" or "lost"; `state_text` says it in words
    state: str = "waiting"
    #: e.g. "waiting for a vehicle on udpout:127.0.0.1:14560 (no HEARTBEAT for 12 s)"
    state_text: str = ""
    counters: LinkCounters = LinkCounters()
    #: the system id followed (--target-system)
    target_system: int = VEHICLE_SYSID
    identity: VehicleIdentity | None = None
    #: other systems that sent a HEARTBEAT on this link (sysid -> autopilot name), ignored
    other_systems: tuple[tuple[int, str], ...] = ()
    #: the link as it is: the vehicle's own setpoint counters, telemetry rate and loss, latency
    view: LinkView = LinkView()

    @property
    def failsafe(self) -> bool:
        """Whether the vehicle reports an active failsafe."""
        return bool(self.failsafe_causes)


class _Window:
    """Timestamps (monotonic ns) of one kind of frame: rate and inter-arrival percentiles."""

    def __init__(self, maxlen: int) -> None:
        self._t: deque[int] = deque(maxlen=maxlen)

    def add(self, t_ns: int) -> None:
        self._t.append(t_ns)

    def times(self) -> list[int]:
        return list(self._t)

    def rate_hz(self, now_ns: int, window_ns: int) -> float:
        ts = np.fromiter(list(self._t), dtype=np.int64)
        n = int(np.count_nonzero(now_ns - ts <= window_ns))
        return n / (window_ns / 1e9)

    def period_percentiles_ms(self, q: tuple[float, ...], recent: int) -> tuple[float | None, ...]:
        ts = np.fromiter(list(self._t)[-(recent + 1):], dtype=np.int64)
        if len(ts) < 3:
            return tuple(None for _ in q)
        d = np.diff(ts) / 1e6
        return tuple(float(x) for x in np.percentile(d, q))


def _text(value: str | bytes) -> str:
    return safe_text(value)


def _stats_text(v: LinkView) -> str:
    """The words of a LinkStats event: what the vehicle received, the telemetry, the latency."""
    parts = []
    if v.vehicle_sp_rate_hz is not None:
        age = "--" if v.vehicle_sp_age_ms is None else f"{v.vehicle_sp_age_ms:.0f}"
        parts.append(f"vehicle rx {v.vehicle_sp_rate_hz:.0f} setpoints/s, last {age} ms old, "
                     f"{v.vehicle_sp_refused or 0} refused")
    if v.telemetry_rate_hz is not None and v.telemetry_loss_pct is not None:
        parts.append(f"telemetry {v.telemetry_rate_hz:.1f}/s, {v.telemetry_loss_pct:.1f} % lost")
    if v.latency_ms is not None:
        parts.append(f"latency {v.latency_ms:.1f} ms")
    return "link: " + ("; ".join(parts) if parts else "nothing measured yet")


class SignatureCheck:
    """Incoming MAVLink 2 signatures with one key: protocol.signing.SignatureChecker (the SITL's
    endpoint checks with the same one: digest, and a timestamp per (link id, sysid, compid)
    stream that only moves on a good signature), its verdict as True (good) or False."""

    def __init__(self, key: bytes) -> None:
        self._checker = SignatureChecker(key)

    def check(self, frame: bytes, sysid: int, compid: int, our_timestamp: int) -> bool:
        return self._checker.check(frame, sysid, compid, our_timestamp)[0] == SignatureChecker.OK


# --- the client ----------------------------------------------------------------------------


def _send(sender: Any, msg: mav.MAVLink_message) -> None:
    """pymavlink's `MAVLink.send(msg)`, packing as protocol.mavfast does (the same bytes)."""
    if not isinstance(sender, mav.MAVLink):
        sender.send(msg)  # a test's stand-in
        return
    mavfast_send(sender, msg)


class LinkClient:
    """One MAVLink link to a vehicle; see the module docstring.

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
        self._telemetry = _Window(200)
        self._setpoints = _Window(4000)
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
            _send(conn.mav, msg)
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

    def health(self) -> LinkHealth:
        now = self._mono()
        p50, p99 = self._telemetry.period_percentiles_ms((50.0, 99.0), 60)
        rtts = list(self._rtt_ms)
        r50, r99 = (float(x) for x in np.percentile(rtts, (50.0, 99.0))) if rtts else (None, None)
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
        return LinkStats(_stats_text(v), vehicle_sp_rate_hz=v.vehicle_sp_rate_hz,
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
            text += f": {_a(autopilot_name(ident.autopilot))} autopilot, not the rdcdrc SITL"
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

