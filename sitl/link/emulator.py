"""The emulated radio link between the ground station and the vehicle (docs/link.md). Pure.

No socket, no clock, no logger: the caller passes every time (`now_ns`) and gets back the
items whose delivery time has come. One `LinkDirection` each way (`uplink` GCS -> vehicle,
`downlink` vehicle -> GCS); with `LINK_HALF_DUPLEX` = 1 both share one line (one byte
budget and one queue).

A frame offered at `now_ns` on a *timed* path (`offer`):

1. byte budget (`LINK_BAUD` > 0): the line carries 10 bits a byte, so a frame of n bytes
   holds it for n * 10 / LINK_BAUD s. Frames wait for the line in a FIFO of `LINK_QUEUE`
   frames; a frame that finds the queue full is dropped (`queue_dropped`). Without a
   budget the line is free at once.
2. loss (`LINK_LOSS_PCT`, `LINK_BURST`): decided when the frame leaves the line (it took
   line time even if lost). `LINK_BURST` = 1: independent losses. Otherwise Gilbert-Elliott
   with a loss-free Good state and an all-loss Bad state: P(Bad -> Good) = 1 / LINK_BURST
   (mean burst LINK_BURST frames), P(Good -> Bad) = r L / (1 - L), so the stationary loss is L.
   Above L = B / (B + 1) that probability would exceed 1: it is clamped (the loss is then
   B / (B + 1)); L = 100 % loses everything.
3. delay: the end of its serialisation + `LINK_LAT_MS` + a half-normal |N(0, s)| whose
   standard deviation is `LINK_JIT_MS` (s = JIT / sqrt(1 - 2/pi); its mean is 1.324 JIT).
   Order is kept (delivery = max(own, the previous frame's)) unless `LINK_REORDER` = 1.

`pass_untimed` is the lockstep path of frames that carry no vehicle time (commands,
parameters, heartbeats; docs/link.md, "Time"): loss only, independent, from a generator of
their own per message id, so they never move the random stream of the timed frames.

Every generator is a numpy Generator seeded from (LINK_SEED, direction, stream), so the
same offers at the same times give the same deliveries. `reconfigure` (a LINK_* change)
reseeds them and keeps the counters and the frames already in flight.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

T = TypeVar("T")

#: the LINK_* parameters, in the table's order
LINK_PARAM_NAMES = ("LINK_LAT_MS", "LINK_JIT_MS", "LINK_REORDER", "LINK_LOSS_PCT", "LINK_BURST", "LINK_BAUD",
                    "LINK_QUEUE", "LINK_HALF_DUPLEX", "LINK_SEED")
#: bits on the line per byte (start bit, 8 data bits, stop bit)
BITS_PER_BYTE = 10
#: std of |N(0, 1)|: the half-normal jitter's scale is LINK_JIT_MS / this
HALF_NORMAL_STD = math.sqrt(1.0 - 2.0 / math.pi)
UPLINK = 0
DOWNLINK = 1
_DIRECTION_NAMES = ("uplink", "downlink")
#: stream number of the timed frames' generator (untimed ones use 1 + message id)
_TIMED_STREAM = 0


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """The LINK_* values. `active` is False for a perfect link (then nothing is emulated)."""

    lat_ms: float = 0.0
    jit_ms: float = 0.0
    reorder: bool = False
    loss_pct: float = 0.0
    burst: float = 1.0
    baud: int = 0
    queue: int = 16
    half_duplex: bool = False
    seed: int = 1

    @classmethod
    def from_values(cls, values: Mapping[str, float]) -> LinkConfig:
        """From parameter values (a ParamStore's as_dict(), or any mapping with the LINK_* names)."""
        return cls(lat_ms=float(values["LINK_LAT_MS"]), jit_ms=float(values["LINK_JIT_MS"]),
                   reorder=bool(values["LINK_REORDER"]), loss_pct=float(values["LINK_LOSS_PCT"]),
                   burst=float(values["LINK_BURST"]), baud=int(values["LINK_BAUD"]),
                   queue=int(values["LINK_QUEUE"]), half_duplex=bool(values["LINK_HALF_DUPLEX"]),
                   seed=int(values["LINK_SEED"]))

    @property
    def active(self) -> bool:
        """True when the link changes anything (latency, jitter, loss or a byte budget)."""
        return self.lat_ms > 0.0 or self.jit_ms > 0.0 or self.loss_pct > 0.0 or self.baud > 0

    def serialisation_ns(self, size_bytes: int) -> int:
        """Time a frame of size_bytes holds the line (0 without a budget)."""
        if self.baud <= 0:
            return 0
        return (size_bytes * BITS_PER_BYTE * 1_000_000_000) // self.baud

    def describe(self) -> str:
        return (f"LINK_LAT_MS={self.lat_ms:g} LINK_JIT_MS={self.jit_ms:g} LINK_LOSS_PCT={self.loss_pct:g} "
                f"LINK_BURST={self.burst:g} LINK_BAUD={self.baud} LINK_QUEUE={self.queue} "
                f"LINK_HALF_DUPLEX={int(self.half_duplex)} LINK_REORDER={int(self.reorder)} LINK_SEED={self.seed}")


@dataclass(frozen=True, slots=True)
class DirectionCounters:
    """What one direction did: frames offered, delivered, lost at random, dropped by a full queue;
    bytes delivered; the longest queue seen (frames waiting for the line); frames in flight now."""

    offered: int = 0
    delivered: int = 0
    lost: int = 0
    queue_dropped: int = 0
    bytes: int = 0
    max_queue: int = 0
    in_flight: int = 0

    @property
    def dropped(self) -> int:
        return self.lost + self.queue_dropped

    def as_dict(self) -> dict[str, int]:
        return {"offered": self.offered, "delivered": self.delivered, "lost": self.lost,
                "queue_dropped": self.queue_dropped, "bytes": self.bytes, "max_queue": self.max_queue,
                "in_flight": self.in_flight}


class _Line:
    """One byte budget: when the line is free, and the start times of the frames waiting for it."""

    __slots__ = ("free_ns", "waiting")

    def __init__(self) -> None:
        self.free_ns = 0
        self.waiting: deque[int] = deque()  # start times of accepted frames not yet on the line

    def queue_length(self, now_ns: int) -> int:
        w = self.waiting
        while w and w[0] <= now_ns:
            w.popleft()
        return len(w)


def _generator(seed: int, direction: int, stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), direction, stream])


class LinkDirection(Generic[T]):
    """One direction of the link; see the module docstring. Items are opaque to it."""

    def __init__(self, direction: int, cfg: LinkConfig, line: _Line) -> None:
        self.direction = direction
        self.name = _DIRECTION_NAMES[direction]
        self._pending: list[tuple[int, int, T]] = []  # heap of (due_ns, order, item)
        self._order = 0
        self._last_due_ns = 0
        self._offered = self._delivered = self._lost = self._queue_dropped = self._bytes = self._max_queue = 0
        self.overflowed = False  #: a frame found the queue full since the last (re)configuration
        self._line = line
        self._configure(cfg, line)

    def _configure(self, cfg: LinkConfig, line: _Line) -> None:
        self.cfg = cfg
        self._line = line
        self._rng = _generator(cfg.seed, self.direction, _TIMED_STREAM)
        self._untimed: dict[int, np.random.Generator] = {}
        loss = min(1.0, max(0.0, cfg.loss_pct / 100.0))
        self._loss = loss
        self._ge = cfg.burst > 1.0 and 0.0 < loss < 1.0
        r = 1.0 / cfg.burst if cfg.burst > 0 else 1.0
        self._p_recover = r
        self._p_enter = min(1.0, r * loss / (1.0 - loss)) if loss < 1.0 else 1.0
        # the chain starts in its stationary distribution
        self._bad = bool(self._ge and self._rng.random() < loss)
        self._jit_scale_ns = cfg.jit_ms * 1e6 / HALF_NORMAL_STD
        self._lat_ns = int(round(cfg.lat_ms * 1e6))
        self.overflowed = False

    # --- the model ------------------------------------------------------------------------

    def _lose(self) -> bool:
        loss = self._loss
        if loss <= 0.0:
            return False
        if loss >= 1.0:
            return True
        u = self._rng.random()
        if not self._ge:
            return bool(u < loss)
        if self._bad:
            self._bad = not (u < self._p_recover)
        else:
            self._bad = bool(u < self._p_enter)
        return self._bad

    def offer(self, item: T, size_bytes: int, now_ns: int) -> bool:
        """The full model (budget, loss, delay). False when the frame was dropped (queue or loss)."""
        cfg = self.cfg
        self._offered += 1
        end_ns = now_ns
        if cfg.baud > 0:
            line = self._line
            queued = line.queue_length(now_ns)
            start_ns = max(now_ns, line.free_ns)
            if start_ns > now_ns:  # it would wait for the line
                if queued >= cfg.queue:
                    self._queue_dropped += 1
                    self.overflowed = True
                    return False
                line.waiting.append(start_ns)
                if queued + 1 > self._max_queue:
                    self._max_queue = queued + 1
            end_ns = start_ns + cfg.serialisation_ns(size_bytes)
            line.free_ns = end_ns
        if self._lose():
            self._lost += 1
            return False
        due = end_ns + self._lat_ns
        if self._jit_scale_ns > 0.0:
            due += int(abs(self._rng.standard_normal()) * self._jit_scale_ns)
        if not cfg.reorder:
            if due < self._last_due_ns:
                due = self._last_due_ns
            self._last_due_ns = due
        self._order += 1
        heapq.heappush(self._pending, (due, self._order, item))
        self._bytes += size_bytes
        return True

    def pass_untimed(self, size_bytes: int, stream: int) -> bool:
        """Loss only (lockstep frames without vehicle time): True when the frame gets through now."""
        self._offered += 1
        loss = self._loss
        lost = False
        if loss >= 1.0:
            lost = True
        elif loss > 0.0:
            rng = self._untimed.get(stream)
            if rng is None:
                rng = self._untimed[stream] = _generator(self.cfg.seed, self.direction, 1 + stream)
            lost = bool(rng.random() < loss)
        if lost:
            self._lost += 1
            return False
        self._delivered += 1
        self._bytes += size_bytes
        return True

    def room(self, now_ns: int) -> int:
        """Frames that can still wait for the line now without a queue drop (a large number
        without a budget): a sender's flow control, as an autopilot reads its radio's free buffer."""
        cfg = self.cfg
        if cfg.baud <= 0:
            return 1 << 30
        line = self._line
        if line.free_ns <= now_ns:
            return cfg.queue + 1
        return max(0, cfg.queue - line.queue_length(now_ns))

    def due(self, now_ns: int) -> list[T]:
        """The frames whose delivery time is <= now_ns, in delivery order (ties: offer order)."""
        pending = self._pending
        if not pending or pending[0][0] > now_ns:
            return []
        out: list[T] = []
        while pending and pending[0][0] <= now_ns:
            out.append(heapq.heappop(pending)[2])
        self._delivered += len(out)
        return out

    def next_due_ns(self) -> int | None:
        """Delivery time of the next frame in flight, or None."""
        return self._pending[0][0] if self._pending else None

    def drain(self) -> list[T]:
        """Every frame in flight, in delivery order (the link is being switched off)."""
        out = [heapq.heappop(self._pending)[2] for _ in range(len(self._pending))]
        self._delivered += len(out)
        return out

    @property
    def counters(self) -> DirectionCounters:
        return DirectionCounters(self._offered, self._delivered, self._lost, self._queue_dropped, self._bytes,
                                 self._max_queue, len(self._pending))


class LinkEmulator(Generic[T]):
    """Both directions (see the module docstring); `uplink` GCS -> vehicle, `downlink` vehicle -> GCS."""

    def __init__(self, cfg: LinkConfig) -> None:
        self.cfg = cfg
        up_line = _Line()
        down_line = up_line if cfg.half_duplex else _Line()
        self.uplink: LinkDirection[T] = LinkDirection(UPLINK, cfg, up_line)
        self.downlink: LinkDirection[T] = LinkDirection(DOWNLINK, cfg, down_line)
        self._overflow_told = False

    @classmethod
    def from_values(cls, values: Mapping[str, float]) -> LinkEmulator[T]:
        return cls(LinkConfig.from_values(values))

    def reconfigure(self, cfg: LinkConfig) -> None:
        """New LINK_* values, live: counters and frames in flight kept, generators reseeded."""
        if cfg.half_duplex != self.cfg.half_duplex:
            up_line = _Line()
            up_line.free_ns = max(self.uplink._line.free_ns, self.downlink._line.free_ns)
            down_line = up_line if cfg.half_duplex else _Line()
            down_line.free_ns = up_line.free_ns
        else:
            up_line, down_line = self.uplink._line, self.downlink._line
        self.cfg = cfg
        self.uplink._configure(cfg, up_line)
        self.downlink._configure(cfg, down_line)
        self._overflow_told = False

    def next_due_ns(self) -> int | None:
        a, b = self.uplink.next_due_ns(), self.downlink.next_due_ns()
        if a is None:
            return b
        return a if b is None else min(a, b)

    def take_overflow(self) -> bool:
        """True once after a frame first found the queue full since the last (re)configuration."""
        if self._overflow_told or not (self.uplink.overflowed or self.downlink.overflowed):
            return False
        self._overflow_told = True
        return True
