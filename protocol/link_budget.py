"""What the link's streams need against what a link profile carries (`gcs link-budget`). Pure.

Every frame length is a real one: the messages are built with `protocol.telemetry`'s builders
(the ones the SITL and the ground station send) and packed with pymavlink as MAVLink 2,
whose trailing-zero truncation shortens a payload that ends in zeros. The values packed are
those of a flight, chosen non-zero wherever truncation could otherwise shorten a frame, so a
length is the longest that stream sends. Signed frames carry 13 bytes more. A byte costs 10
bits on the UART (start, 8 data, stop), as `LINK_BAUD` counts it (docs/link-gcs.md).

Streams (real time; lockstep's SYSTEM_TIME acknowledgements are for the loopback only):

- uplink (GCS -> vehicle): SET_ATTITUDE_TARGET 200 Hz, HEARTBEAT 1 Hz, TIMESYNC 1 Hz;
- downlink (vehicle -> GCS): the bundle every 66 ms (ATTITUDE, DEBUG_VECT SPRX, ATTITUDE_TARGET,
  DEBUG_VECT FC/FV/GAIN/UD/DIST, ACTUATOR_OUTPUT_STATUS), HEARTBEAT 1 Hz, SYS_STATUS 1 Hz,
  TIMESYNC 1 Hz (the answer).

Half duplex the figure is a steady-state average: the emulator's one FIFO line (sitl/link/emulator.py)
drops the frames that find its queue full, and a bundle arrives as a burst of 9 frames, so its
tail is dropped more often than its head (which is why SPRX rides second, behind ATTITUDE).

Against the budget, `link_budget` runs the offered schedule through the byte budget as the
SITL's link emulator models it (docs/link.md, sitl/link/emulator.py): a line that a frame of n
bytes holds for n * 10 / LINK_BAUD s, each direction its own (`LINK_HALF_DUPLEX` 0) or one
shared by both (1); a frame that would wait joins a FIFO of `LINK_QUEUE` frames and is dropped
when that queue is full. The schedule is the real one: a setpoint every 5 ms, the bundle's
frames offered together every 66 ms in their order, the 1 Hz frames; 10 s after 2 s of warm-up,
averaged over ten phases of the setpoint grid against the bundle's. What gets through is counted
per stream, so the verdict says which frames are lost (a bundle's tail before its head: SPRX
rides second, behind ATTITUDE, for that reason). `LINK_BAUD` 0 is no budget: nothing is lost to
it. `LINK_LOSS_PCT` losses come on top and are said separately; the latency and jitter, and the
queueing delay, are not part of the budget.
"""

from __future__ import annotations

import functools
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from protocol import telemetry as tm
from protocol.link import GCS_COMPID, GCS_SYSID, SETPOINT_PERIOD_NS, TELEMETRY_PERIOD_NS, VEHICLE_COMPID, VEHICLE_SYSID
from protocol.link_profiles import link_profile
from protocol.signing import SIGNATURE_BYTES

#: bits a byte costs on the UART (start, 8 data bits, stop)
BITS_PER_BYTE = 10
SETPOINT_RATE_HZ = 1e9 / SETPOINT_PERIOD_NS
BUNDLE_RATE_HZ = 1e9 / TELEMETRY_PERIOD_NS
#: a monotonic clock in ns with every byte non-zero (TIMESYNC's ts1/tc1 as long as they get)
_LONG_NS = 0x0123_4567_89AB_CDEF


@dataclass(frozen=True, slots=True)
class Stream:
    """One stream of frames: its name, one frame's bytes (as sent, unsigned), frames per second,
    and when it is offered (the first frame at offset_ns, then every 1 / rate_hz s)."""

    direction: str  #: "uplink" (GCS -> vehicle) or "downlink"
    name: str
    frame_bytes: int
    rate_hz: float
    offset_ns: int = 0
    #: the uplink's setpoint grid moves with the simulated phase (the two clocks are not aligned)
    follows_phase: bool = False

    def bits_per_s(self, signed: bool = False) -> float:
        extra = SIGNATURE_BYTES if signed else 0
        return (self.frame_bytes + extra) * BITS_PER_BYTE * self.rate_hz

    def size(self, signed: bool) -> int:
        return self.frame_bytes + (SIGNATURE_BYTES if signed else 0)


@dataclass(frozen=True, slots=True)
class StreamRow:
    """A stream against the budget: bit/s needed, its share of the budget (None: no budget) and
    the frames a second that get through it."""

    stream: Stream
    bits_per_s: float
    share_pct: float | None
    through_hz: float

    @property
    def lost_pct(self) -> float:
        return 100.0 * (1.0 - self.through_hz / self.stream.rate_hz)


@dataclass(frozen=True, slots=True)
class DirectionBudget:
    """One direction: its streams, what they need, the budget it has."""

    direction: str
    rows: tuple[StreamRow, ...]
    bits_per_s: float
    #: the bit/s of its line (its own, or the one both share); None: unlimited
    budget_bits_per_s: float | None

    @property
    def offered_hz(self) -> float:
        return sum(r.stream.rate_hz for r in self.rows)

    @property
    def through_hz(self) -> float:
        return sum(r.through_hz for r in self.rows)

    @property
    def lost_pct(self) -> float:
        """Share of this direction's frames dropped by the budget."""
        return 100.0 * (1.0 - self.through_hz / self.offered_hz) if self.offered_hz else 0.0

    def row(self, name: str) -> StreamRow:
        return next(r for r in self.rows if r.stream.name == name)


@dataclass(frozen=True, slots=True)
class LinkBudget:
    """The whole answer of `gcs link-budget --profile P`."""

    profile: str
    baud: int  #: LINK_BAUD, bit/s (0: unlimited)
    queue: int  #: LINK_QUEUE, frames
    half_duplex: bool
    signed: bool
    loss_pct: float  #: LINK_LOSS_PCT (random losses, on top of the budget)
    burst: float  #: LINK_BURST
    latency_ms: float  #: LINK_LAT_MS (one way)
    uplink: DirectionBudget
    downlink: DirectionBudget

    @property
    def total_bits_per_s(self) -> float:
        return self.uplink.bits_per_s + self.downlink.bits_per_s

    @property
    def setpoints(self) -> StreamRow:
        return self.uplink.row("SET_ATTITUDE_TARGET")

    def verdicts(self) -> list[str]:
        """What will be lost, in words: the shared budget, each direction, the random losses."""
        out: list[str] = []
        if not self.baud:
            out.append(f"no byte budget (LINK_BAUD 0): uplink {_k(self.uplink.bits_per_s)} and downlink "
                       f"{_k(self.downlink.bits_per_s)} kbit/s all get through")
        else:
            if self.half_duplex:
                total = self.total_bits_per_s
                out.append(f"half duplex: both directions need {_k(total)} kbit/s of one {_k(self.baud)} "
                           f"({100.0 * total / self.baud:.0f} %)")
            for d in (self.uplink, self.downlink):
                of = f" of {_k(self.baud)}" + (" shared" if self.half_duplex else "")
                need = f"{d.direction} needs {_k(d.bits_per_s)} kbit/s{of}"
                if d.direction == "uplink":
                    sp = self.setpoints
                    if sp.lost_pct < 0.5:
                        out.append(f"{need}: all setpoints get through")
                    else:
                        out.append(f"{need}: {sp.lost_pct:.0f} % of setpoints will be dropped or queued (about "
                                   f"{sp.through_hz:.0f} of {sp.stream.rate_hz:.0f} per second get through)")
                    continue
                if d.lost_pct < 0.5:
                    out.append(f"{need}: all telemetry frames get through")
                    continue
                bundle = [r for r in d.rows if r.stream.rate_hz == BUNDLE_RATE_HZ]
                head, tail = bundle[0], bundle[-1]
                out.append(f"{need}: {d.lost_pct:.0f} % of telemetry frames will be dropped (of the bundle's "
                           f"{head.stream.rate_hz:.1f}/s, {head.stream.name} {head.through_hz:.1f}/s get through, "
                           f"{tail.stream.name} {tail.through_hz:.1f}/s)")
        if self.loss_pct > 0:
            burst = "independent losses" if self.burst <= 1 else f"in bursts of about {self.burst:g} frames"
            out.append(f"and LINK_LOSS_PCT: {self.loss_pct:g} % of the frames that fit are lost at random "
                       f"in each direction ({burst})")
        return out


def _k(bits: float) -> str:
    return f"{bits / 1000:.1f}"


def frame_bytes(msg: mav.MAVLink_message, sysid: int, compid: int) -> int:
    """One message packed as MAVLink 2 (unsigned, trailing zeros truncated): its length in bytes."""
    return len(msg.pack(mav.MAVLink(None, sysid, compid)))


@dataclass(frozen=True, slots=True)
class _Control:
    eta_r1: tuple[float, float, float] = (0.0524, -0.0349, 0.0175)
    sigma_r: tuple[float, float, float] = (0.31, -0.12, 0.05)
    u_D: tuple[float, float, float] = (12.5, -8.25, 1.5)
    f_c: tuple[float, float, float] = (3.25, -2.5, 0.125)
    fv_hat: tuple[float, float, float] = (0.5, -0.25, 0.0625)
    gain: tuple[float, float, float] = (1.25, 1.5, 1.75)


@dataclass(frozen=True, slots=True)
class _Tick:
    t_ns: int = 12_345_678_000_000  # 3 h 25 min of vehicle time: every byte of time_usec used
    eta: tuple[float, float, float] = (0.0512, -0.0331, 0.0163)
    sigma: tuple[float, float, float] = (0.12, -0.08, 0.02)
    control: _Control = _Control()
    omega_rad_s: tuple[float, ...] = (812.5, 790.25, 805.75, 798.5)
    dist_torque_Nm: tuple[float, float, float] = (0.098, -0.196, 0.0125)


def streams() -> tuple[Stream, ...]:
    """The streams of the link with their real frame lengths (see the module doc)."""
    up_ids = (GCS_SYSID, GCS_COMPID)
    down_ids = (VEHICLE_SYSID, VEHICLE_COMPID)
    tick = _Tick()
    sp = tm.setpoint_message(tick.t_ns // 1_000_000, (0.0524, -0.0349, 0.0175), 0.291)
    gcs_hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3)
    ts_req = mav.MAVLink_timesync_message(0, _LONG_NS)
    out = [
        Stream("uplink", "SET_ATTITUDE_TARGET", frame_bytes(sp, *up_ids), SETPOINT_RATE_HZ, 0, True),
        Stream("uplink", "HEARTBEAT", frame_bytes(gcs_hb, *up_ids), 1.0, 300_000_000, True),
        Stream("uplink", "TIMESYNC", frame_bytes(ts_req, *up_ids), 1.0, 300_000_001, True),
    ]
    rx = tm.SetpointRx(200.0, 3.0, 1)
    bundle = tm.telemetry_bundle(tick, 0.291, rx)
    for m in bundle:
        # a DEBUG_VECT's length depends on its name (the name's trailing NULs are truncated)
        name = m.get_type() if m.get_type() != "DEBUG_VECT" else f"DEBUG_VECT {tm.param_id(m.name)}"
        out.append(Stream("downlink", name, frame_bytes(m, *down_ids), BUNDLE_RATE_HZ, 0))
    out += [
        Stream("downlink", "HEARTBEAT", frame_bytes(tm.heartbeat(True), *down_ids), 1.0, 100_000_000),
        Stream("downlink", "SYS_STATUS", frame_bytes(tm.sys_status(150.0, 3, 1), *down_ids), 1.0, 100_000_001),
        Stream("downlink", "TIMESYNC", frame_bytes(tm.timesync_reply(_LONG_NS, _LONG_NS), *down_ids), 1.0,
               301_000_000, True),
    ]
    return tuple(out)


def bundle_bytes() -> int:
    """Bytes of one 66 ms telemetry bundle as sent (unsigned)."""
    return sum(s.frame_bytes for s in streams() if s.direction == "downlink" and s.rate_hz != 1.0)


#: the simulated stretch and its warm-up, s; the phases of the setpoint grid, ns
SIM_SECONDS = 10.0
SIM_WARMUP_S = 2.0
SIM_PHASES_NS = tuple(range(0, 5_000_000, 500_000))


class _Line:
    """One byte budget (as the emulator's): when it is free, the start times of the frames waiting."""

    __slots__ = ("free_ns", "waiting")

    def __init__(self) -> None:
        self.free_ns = 0
        self.waiting: deque[int] = deque()


def _offers(all_streams: tuple[Stream, ...], phase_ns: int, end_ns: int) -> list[tuple[int, int]]:
    """(time ns, stream index) of every frame offered before end_ns, in time order (ties: stream order)."""
    out: list[tuple[int, int]] = []
    for i, s in enumerate(all_streams):
        period = round(1e9 / s.rate_hz)
        t = s.offset_ns + (phase_ns if s.follows_phase else 0)
        while t < end_ns:
            out.append((t, i))
            t += period
    out.sort()
    return out


def simulate_through(all_streams: tuple[Stream, ...], baud: int, queue: int, half_duplex: bool,
                     signed: bool = False) -> tuple[float, ...]:
    """Frames a second of each stream that get through the byte budget (see the module doc)."""
    if baud <= 0:
        return tuple(s.rate_hz for s in all_streams)
    sizes = [s.size(signed) for s in all_streams]
    hold_ns = [n * BITS_PER_BYTE * 1e9 / baud for n in sizes]
    start_ns, end_ns = int(SIM_WARMUP_S * 1e9), int((SIM_WARMUP_S + SIM_SECONDS) * 1e9)
    through = [0] * len(all_streams)
    offered = [0] * len(all_streams)
    for phase in SIM_PHASES_NS:
        up = _Line()
        down = up if half_duplex else _Line()
        for t, i in _offers(all_streams, phase, end_ns):
            line = up if all_streams[i].direction == "uplink" else down
            counted = t >= start_ns
            if counted:
                offered[i] += 1
            waiting = line.waiting
            while waiting and waiting[0] <= t:
                waiting.popleft()
            begin = max(t, line.free_ns)
            if begin > t:
                if len(waiting) >= queue:
                    continue  # the queue is full: dropped
                waiting.append(begin)
            line.free_ns = int(begin + hold_ns[i])
            if counted:
                through[i] += 1
    # the share of each stream's frames that got through, times its rate (a 66 ms stream offers
    # 151 or 152 frames in 10 s, by phase)
    return tuple(s.rate_hz * got / n if n else s.rate_hz for s, got, n in zip(all_streams, through, offered))


def link_budget(values: Mapping[str, float], profile: str = "", signed: bool = False) -> LinkBudget:
    """The budget of a link with these LINK_* values (a profile's, or any)."""
    baud = int(values.get("LINK_BAUD", 0))
    queue = int(values.get("LINK_QUEUE", 16))
    half = int(values.get("LINK_HALF_DUPLEX", 0)) == 1
    all_streams = streams()
    through = simulate_through(all_streams, baud, queue, half, signed)
    budget = float(baud) if baud > 0 else None

    def direction(name: str) -> DirectionBudget:
        rows = tuple(StreamRow(s, s.bits_per_s(signed),
                               None if budget is None else 100.0 * s.bits_per_s(signed) / budget, min(s.rate_hz, hz))
                     for s, hz in zip(all_streams, through) if s.direction == name)
        return DirectionBudget(name, rows, sum(r.bits_per_s for r in rows), budget)

    return LinkBudget(profile=profile, baud=baud, queue=queue, half_duplex=half, signed=signed,
                      loss_pct=float(values.get("LINK_LOSS_PCT", 0.0)), burst=float(values.get("LINK_BURST", 1.0)),
                      latency_ms=float(values.get("LINK_LAT_MS", 0.0)),
                      uplink=direction("uplink"), downlink=direction("downlink"))


def profile_budget(name: str, signed: bool = False) -> LinkBudget:
    """The budget of a named profile (protocol.link_profiles); ParamError naming the valid ones otherwise."""
    values = link_profile(name)
    return link_budget(values, name.strip().lower(), signed)


# --- the control plane on a narrow line (docs/link-gcs.md, "Commands and parameters") ----------

#: the largest frame that waits in a line's queue (bytes, unsigned): a PARAM_VALUE / PARAM_SET is 33-37,
#: a COMMAND_LONG 41, SET_ATTITUDE_TARGET 51; the figure bounds how long a full queue takes to drain
QUEUED_FRAME_BYTES = 51
#: frames served after the stream yields before a command is sent (one for it, two for a bundle's head)
ROOM_FRAMES = 3


@dataclass(frozen=True, slots=True)
class LineShare:
    """Whether the setpoint stream can share a line with commands and parameters, from its LINK_* values.

    narrow: a byte budget the stream fills (half duplex, or less than the uplink's own need), so a
    command sent while it streams finds the queue full; room_s: how long the line takes to serve
    ROOM_FRAMES frames once the stream stops (then the queue has room for a command: what the
    control plane waits before it sends); drain_s: how long a full queue takes to drain, plus the
    one-way latency and three standard deviations of jitter (the most a frame waits one way);
    stream_bits_per_s: what the uplink's streams need.
    """

    baud: int
    half_duplex: bool
    queue: int
    latency_ms: float
    jitter_ms: float
    stream_bits_per_s: float

    @property
    def narrow(self) -> bool:
        return self.baud > 0 and (self.half_duplex or self.baud < self.stream_bits_per_s)

    @property
    def room_s(self) -> float:
        if self.baud <= 0:
            return 0.0
        return ROOM_FRAMES * QUEUED_FRAME_BYTES * BITS_PER_BYTE / self.baud

    @property
    def drain_s(self) -> float:
        if self.baud <= 0:
            return 0.0
        queued_s = max(self.queue, 1) * QUEUED_FRAME_BYTES * BITS_PER_BYTE / self.baud
        return queued_s + (self.latency_ms + 3.0 * self.jitter_ms) / 1e3


@functools.lru_cache(maxsize=1)
def uplink_bits_per_s() -> float:
    """What the uplink's streams need (bit/s, unsigned): the setpoints, HEARTBEAT and TIMESYNC."""
    return sum(s.frame_bytes * BITS_PER_BYTE * s.rate_hz for s in streams() if s.direction == "uplink")


def line_share(values: Mapping[str, float]) -> LineShare:
    """The LineShare of a vehicle's LINK_* values (missing names: no budget, the table's defaults)."""
    def get(name: str, default: float) -> float:
        v = values.get(name)
        return default if v is None or v != v else float(v)

    return LineShare(baud=int(get("LINK_BAUD", 0.0)), half_duplex=bool(get("LINK_HALF_DUPLEX", 0.0)),
                     queue=int(get("LINK_QUEUE", 16.0)), latency_ms=get("LINK_LAT_MS", 0.0),
                     jitter_ms=get("LINK_JIT_MS", 0.0), stream_bits_per_s=uplink_bits_per_s())
