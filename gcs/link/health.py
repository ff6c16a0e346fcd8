"""The link's health: what came in that was not the vehicle's good frames (`LinkCounters`), the
link as it is (`LinkView`, built by the pure `LinkViewTracker`; docs/link-gcs.md), the snapshot
`LinkHealth`, and the words of a `LinkStats` event. No I/O, no clock, no lock: the client
(gcs.link.client) feeds them and locks."""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass

import numpy as np

from gcs.link.identity import VehicleIdentity
from protocol.link import TELEMETRY_PERIOD_NS, VEHICLE_SYSID
from protocol.quantiles import median, percentiles

__all__ = ["BUNDLE_PERIOD_MS", "LATENCY_SAMPLES", "RECENT_BUNDLES", "RESTART_BACK_MS", "SPRX_WINDOW_US",
           "STREAMING_AGE_MS", "FrameWindow", "LinkCounters", "LinkHealth", "LinkView", "LinkViewTracker",
           "stats_text"]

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
        latency = median(recent_rtt) / 2.0 if recent_rtt else None
        n = min(self._streaming_n, self._rates.size)
        rates = self._rates[:n] if n else None
        return LinkView(
            vehicle_sp_rate_hz=sp_rate, vehicle_sp_age_ms=sp_age, vehicle_sp_refused=sp_refused,
            vehicle_sp_time_ms=sp_t, telemetry_rate_hz=tm_rate, telemetry_loss_pct=tm_loss,
            telemetry_bundles=bundles, telemetry_lost=lost, latency_ms=latency,
            streaming_sp_rate_hz=median(rates) if rates is not None else None,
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


class FrameWindow:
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
        return tuple(percentiles(d, q))



def stats_text(v: LinkView) -> str:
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
