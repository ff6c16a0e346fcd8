"""The setpoint streamer: SET_ATTITUDE_TARGET every 5 ms on its own thread.

(docs/architecture.md, "The link" and "Timing and threads".)

Real time (`RealtimeStreamer`): absolute deadlines t0 + k * 5 ms on the GCS's monotonic
clock, not asyncio timers. It sleeps until `spin_ns` (200 us) before a deadline and
busy-waits the rest, and sets the thread's timer slack to 1 ns where permitted: the
SITL's loop does the same through the same module, runtime.realtime.
A deadline missed by a whole period or more is skipped (a burst of stale setpoints
would help nobody) and counted. time_boot_ms is the deadline on the GCS's own clock (ms
since the session's start), so setpoints are stamped on an exact 5 ms grid.
On a line the stream cannot share (`yield_slots()` true: the link's
gcs.link.LinkClient.yield_slots, a command or parameter exchange pending on a narrow line),
the streamer yields its slots to the control plane: it sends one setpoint every
`yield_period_ns` (100 ms, well inside the vehicle's 0.5 s setpoint timeout) and skips the
rest, still asking the source for each (a player's clock and checks go on); the skipped
slots are counted (`StreamerStats.yielded`; docs/link-gcs.md, "Commands and parameters").

Lockstep (`LockstepStreamer`): a virtual clock. It sends the setpoint stamped T, calls the
source's `after_step` (where scenario events go out: the vehicle handles its frames in the
order sent, so a command sent after the setpoint stamped T and before the next one applies
exactly at T; the player waits for the command's answer before the next setpoint), then
sends the next, as fast as the link allows (or paced to a real-time factor). Up to `window`
setpoints may wait for the vehicle's SYSTEM_TIME acknowledgement (time_boot_ms >= T) at
once; when that many are out, it waits until half of them are acknowledged. The first step
of a stream waits for its own acknowledgement (the vehicle's clock may be ahead: a GCS
joining a running lockstep SITL), and a stream that ends waits for all of them, so the
vehicle stands at the last stamp when `wait_done` returns. window=1 is stop-and-wait. A
missing acknowledgement is a link fault: reported through `on_fault` as a `LockstepFault`,
and the newest setpoint is sent again (it moves the vehicle's clock to the newest stamp,
so it acknowledges every one before it).

The reference comes from a `SetpointSource`: a scenario player, a script
(`FunctionSource`) or the user (`ManualSource.set_reference`, thread-safe). A source
returning None from `setpoint_at` ends the stream. Clocks and the sleep function are
injected, so tests drive the loop with a fake clock.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mav

from protocol.link import SETPOINT_PERIOD_NS, SETPOINT_TYPE_MASK
from protocol.mapping import euler_to_quat, max_total_thrust_n, thrust_to_normalised
from protocol.params import default
from protocol.quantiles import percentiles
from runtime.realtime import DEFAULT_SPIN_NS, set_timer_slack_ns, try_fifo_priority, wait_until_ns

log = logging.getLogger(__name__)

SETPOINT_PERIOD_MS = SETPOINT_PERIOD_NS // 1_000_000
#: while yielding to commands and parameters, one setpoint this often (ns)
YIELD_PERIOD_NS = 100_000_000
#: lockstep setpoints sent before their acknowledgement (docs/architecture.md, "Lockstep through the GCS")
DEFAULT_LOCKSTEP_WINDOW = 256
_UINT32 = 0xFFFF_FFFF

Vec3 = tuple[float, float, float]


def nominal_thrust_norm(values: Mapping[str, float] | None = None) -> float:
    """Total thrust / maximum total thrust: SIM_MASS * SIM_THRUST_ACC / (4 SIM_KF SIM_OMEGA_MAX^2).

    `values` are parameter values (the vehicle's, from the cache); missing names take the
    table's defaults. 0.291 for the paper's 11 m/s^2.
    """
    v = values or {}

    def get(name: str) -> float:
        x = v.get(name)
        return default(name) if x is None or not math.isfinite(x) else float(x)

    total_n = get("SIM_MASS") * get("SIM_THRUST_ACC")
    return thrust_to_normalised(total_n, max_total_thrust_n(get("SIM_KF"), get("SIM_OMEGA_MAX")))


@dataclass(frozen=True, slots=True)
class LockstepFault:
    """A lockstep setpoint not acknowledged in time (recovered: acknowledged after `resends`)."""

    time_boot_ms: int
    ack_timeout_s: float
    resends: int = 0
    recovered: bool = False

    @property
    def text(self) -> str:
        if self.recovered:
            return f"lockstep: setpoint {self.time_boot_ms} ms acknowledged after {self.resends} resend(s)"
        return (f"lockstep: no SYSTEM_TIME for the setpoint stamped {self.time_boot_ms} ms within "
                f"{self.ack_timeout_s:g} s; resending")


@dataclass(frozen=True, slots=True)
class Setpoint:
    """One reference: Euler angles (roll, pitch, yaw) in rad and normalised thrust in [0, 1]."""

    eta_ref_rad: Vec3
    thrust_norm: float
    #: real time: a step the source keeps its clock on but that sends nothing (a scenario player
    #: silent between arming tries, docs/link-gcs.md); lockstep sends every step
    silent: bool = False


def setpoint_message(time_boot_ms: int, sp: Setpoint,
                     target: tuple[int, int]) -> mav.MAVLink_set_attitude_target_message:
    """SET_ATTITUDE_TARGET: q from the Euler reference, body rates ignored, thrust normalised."""
    q = euler_to_quat(sp.eta_ref_rad[0], sp.eta_ref_rad[1], sp.eta_ref_rad[2])
    return mav.MAVLink_set_attitude_target_message(int(time_boot_ms) & _UINT32, target[0], target[1],
                                                   SETPOINT_TYPE_MASK, list(q), 0.0, 0.0, 0.0,
                                                   float(sp.thrust_norm))


class SetpointSource(Protocol):
    """What the streamer asks for at every step (both called on the streamer's thread)."""

    def setpoint_at(self, time_boot_ms: int) -> Setpoint | None:
        """The setpoint stamped time_boot_ms, or None to end the stream."""

    def after_step(self, time_boot_ms: int) -> None:
        """Called after the step went out (real time) or was acknowledged (lockstep)."""


class ManualSource:
    """The user's reference, settable from any thread."""

    def __init__(self, thrust_norm: float, eta_ref_rad: Vec3 = (0.0, 0.0, 0.0)) -> None:
        self._lock = threading.Lock()
        r, p, y = (float(x) for x in eta_ref_rad)
        self._sp = Setpoint((r, p, y), float(thrust_norm))

    def set_reference(self, roll_rad: float, pitch_rad: float, yaw_rad: float) -> None:
        r = (float(roll_rad), float(pitch_rad), float(yaw_rad))
        if not all(math.isfinite(x) for x in r):
            raise ValueError(f"reference must be finite, got {r}")
        with self._lock:
            self._sp = Setpoint(r, self._sp.thrust_norm)

    def set_thrust(self, thrust_norm: float) -> None:
        if not (0.0 <= thrust_norm <= 1.0):
            raise ValueError(f"thrust must be in [0, 1], got {thrust_norm}")
        with self._lock:
            self._sp = Setpoint(self._sp.eta_ref_rad, float(thrust_norm))

    @property
    def setpoint(self) -> Setpoint:
        return self._sp

    def setpoint_at(self, time_boot_ms: int) -> Setpoint | None:
        return self._sp

    def after_step(self, time_boot_ms: int) -> None:
        return None


class FunctionSource:
    """A scripted reference: fn(t_s) -> (roll, pitch, yaw) rad, t_s from the first step;
    ends after duration_s (None: never)."""

    def __init__(self, fn: Callable[[float], Vec3], thrust_norm: float, duration_s: float | None = None) -> None:
        self._fn = fn
        self._thrust = thrust_norm
        self._duration_s = duration_s
        self._t0_ms: int | None = None

    def setpoint_at(self, time_boot_ms: int) -> Setpoint | None:
        if self._t0_ms is None:
            self._t0_ms = time_boot_ms
        t_s = (time_boot_ms - self._t0_ms) * 1e-3
        if self._duration_s is not None and t_s > self._duration_s:
            return None
        r = self._fn(t_s)
        return Setpoint((float(r[0]), float(r[1]), float(r[2])), self._thrust)

    def after_step(self, time_boot_ms: int) -> None:
        return None


@dataclass(frozen=True, slots=True)
class StreamerStats:
    """Counters and timing of the stream. Periods/waits in ms over the last 2000 steps."""

    mode: str
    running: bool
    sent: int
    skipped: int
    last_time_boot_ms: int | None
    timer_slack_set: bool
    period_p50_ms: float | None
    period_p99_ms: float | None
    period_max_ms: float | None
    ack_wait_p50_ms: float | None = None
    ack_wait_p99_ms: float | None = None
    ack_timeouts: int = 0
    fifo: bool = False
    #: slots left to commands and parameters on a narrow line (real time)
    yielded: int = 0
    #: the stream's first and last send on the streamer's clock (ns; None before the first)
    first_sent_ns: int | None = None
    last_sent_ns: int | None = None

    def sent_rate_hz(self) -> float | None:
        """Setpoints sent per second between the first and the last send (None: fewer than two)."""
        if self.first_sent_ns is None or self.last_sent_ns is None or self.sent < 2:
            return None
        span_ns = self.last_sent_ns - self.first_sent_ns
        return (self.sent - 1) * 1e9 / span_ns if span_ns > 0 else None


def _percentiles(values: list[float] | np.ndarray) -> tuple[float | None, float | None, float | None]:
    if len(values) < 2:
        return None, None, None
    a = np.asarray(values)
    p50, p99 = percentiles(a, (50.0, 99.0))
    return p50, p99, float(a.max())


class _StreamerBase:
    mode = "?"

    def __init__(self, send: Callable[[Any], Any], source: SetpointSource | None,
                 target: Callable[[], tuple[int, int]], clock_ns: Callable[[], int],
                 sleep_s: Callable[[float], None]) -> None:
        self._send = send
        self._source = source
        self._target = target
        self._clock = clock_ns
        self._sleep = sleep_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._done = threading.Event()
        self._done.set()
        self._sent = 0
        self._skipped = 0
        self._last_ms: int | None = None
        self._slack_set = False
        self._send_times: deque[int] = deque(maxlen=2001)
        self._first_sent_ns: int | None = None
        self._error: BaseException | None = None
        self.fifo_priority: int | None = None  #: SCHED_FIFO priority to ask for on the thread (None: no)
        self._fifo_set = False

    # --- control ---------------------------------------------------------------------------

    def set_source(self, source: SetpointSource) -> None:
        """Take the reference from `source` from the next step on (thread-safe)."""
        self._source = source

    @property
    def source(self) -> SetpointSource | None:
        return self._source

    def start(self) -> None:
        """Start streaming on a new thread (no-op if already running)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._done.clear()
        self._thread = threading.Thread(target=self.run, name=f"gcs-streamer-{self.mode}", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop streaming and wait for the thread."""
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout_s)

    def wait_done(self, timeout_s: float | None = None) -> bool:
        """Block until the stream has ended (source exhausted or stopped)."""
        return self._done.wait(timeout_s)

    @property
    def running(self) -> bool:
        return not self._done.is_set()

    @property
    def error(self) -> BaseException | None:
        """The exception that ended the stream, if one did."""
        return self._error

    def run(self) -> None:
        """The loop, in the calling thread (start() runs it on a new one)."""
        try:
            self._slack_set = set_timer_slack_ns(1)
            if self.fifo_priority is not None:
                self._fifo_set = try_fifo_priority(self.fifo_priority)
            self._loop()
        except Exception as exc:  # reported through .error and the log; the thread must end cleanly
            self._error = exc
            log.exception("setpoint streamer failed")
        finally:
            self._done.set()

    def _loop(self) -> None:
        raise NotImplementedError

    def _emit(self, t_ms: int, sp: Setpoint) -> None:
        self._send(setpoint_message(t_ms, sp, self._target()))
        now = self._clock()
        if self._first_sent_ns is None:
            self._first_sent_ns = now
        self._send_times.append(now)
        self._sent += 1
        self._last_ms = t_ms

    def _periods_ms(self) -> np.ndarray:
        ts = np.array(list(self._send_times), dtype=np.int64)
        return np.diff(ts) / 1e6

    @property
    def last_time_boot_ms(self) -> int | None:
        return self._last_ms


class RealtimeStreamer(_StreamerBase):
    """200 Hz on absolute deadlines (see the module docstring).

    send(msg): the link's send. boot_ns: the GCS clock's zero on clock_ns's scale
    (time_boot_ms = (deadline - boot_ns) / 1 ms). target: () -> (sysid, compid).
    """

    mode = "realtime"

    def __init__(self, send: Callable[[Any], Any], source: SetpointSource | None = None, *,
                 boot_ns: int | None = None, period_ns: int = SETPOINT_PERIOD_NS, spin_ns: int = DEFAULT_SPIN_NS,
                 target: Callable[[], tuple[int, int]] = lambda: (1, 1),
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 sleep_s: Callable[[float], None] = time.sleep,
                 yield_slots: Callable[[], bool] | None = None,
                 yield_period_ns: int = YIELD_PERIOD_NS) -> None:
        super().__init__(send, source, target, clock_ns, sleep_s)
        self.yield_slots = yield_slots
        self.yield_period_ns = int(yield_period_ns)
        self._yielded = 0
        self.period_ns = int(period_ns)
        self.spin_ns = int(spin_ns)
        self.boot_ns = clock_ns() if boot_ns is None else int(boot_ns)

    def _wait_until(self, deadline_ns: int) -> None:
        wait_until_ns(deadline_ns, self.spin_ns, self._clock, self._sleep)

    def _loop(self) -> None:
        period = self.period_ns
        now = self._clock()
        # first deadline: the next point of the period grid counted from boot
        k0 = -(-(now - self.boot_ns) // period)
        t0 = self.boot_ns + k0 * period
        k = 0
        while not self._stop.is_set():
            deadline = t0 + k * period
            self._wait_until(deadline)
            late = self._clock() - deadline
            if late >= period:
                missed = late // period
                self._skipped += missed
                k += missed
                deadline = t0 + k * period
            source = self._source
            if source is None:
                k += 1
                continue
            t_ms = ((deadline - self.boot_ns) // 1_000_000) & _UINT32
            sp = source.setpoint_at(t_ms)
            if sp is None:
                return
            if sp.silent:
                pass
            elif self._yielding(deadline):
                self._yielded += 1
            else:
                self._emit(t_ms, sp)
            source.after_step(t_ms)
            k += 1

    def _yielding(self, now_ns: int) -> bool:
        """Whether this slot is left to the control plane (see the module docstring)."""
        ask = self.yield_slots
        # half a period early counts as due: the last send went out a little after its own deadline
        due = self.yield_period_ns - self.period_ns // 2
        if ask is None or not self._send_times or now_ns - self._send_times[-1] >= due:
            return False
        return bool(ask())

    def stats(self) -> StreamerStats:
        p50, p99, pmax = _percentiles(self._periods_ms())
        last = self._send_times[-1] if self._send_times else None
        return StreamerStats(self.mode, self.running, self._sent, self._skipped, self._last_ms, self._slack_set,
                             p50, p99, pmax, fifo=self._fifo_set, yielded=self._yielded,
                             first_sent_ns=self._first_sent_ns, last_sent_ns=last)


class LockstepStreamer(_StreamerBase):
    """The lockstep virtual clock (see the module docstring).

    wait_ack(t_ms, timeout_s) -> acknowledged vehicle time (>= t_ms) or None: the link's
    wait_vehicle_time. start_ms() -> the vehicle time to continue from (the session
    passes what it knows of the vehicle clock). on_fault(LockstepFault): a link fault.
    real_time_factor: None = as fast as the link allows; 1.0 = vehicle time paced to the
    wall clock, etc. The source may define next_step_ms(t_ms) to choose the next stamp
    (default: the next multiple of step_ms). window: setpoints sent before their
    acknowledgement (1: stop-and-wait).
    """

    mode = "lockstep"

    def __init__(self, send: Callable[[Any], Any], wait_ack: Callable[[int, float], int | None],
                 source: SetpointSource | None = None, *, start_ms: Callable[[], int] = lambda: 0,
                 step_ms: int = SETPOINT_PERIOD_MS, ack_timeout_s: float = 1.0,
                 on_fault: Callable[[LockstepFault], None] | None = None, real_time_factor: float | None = None,
                 window: int = DEFAULT_LOCKSTEP_WINDOW,
                 target: Callable[[], tuple[int, int]] = lambda: (1, 1),
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 sleep_s: Callable[[float], None] = time.sleep) -> None:
        super().__init__(send, source, target, clock_ns, sleep_s)
        if int(window) < 1:
            raise ValueError(f"window must be at least 1, got {window}")
        self._wait_ack = wait_ack
        self._start_ms = start_ms
        self.step_ms = int(step_ms)
        self.ack_timeout_s = float(ack_timeout_s)
        self._on_fault = on_fault
        self.real_time_factor = real_time_factor
        self.window = int(window)
        self.vclock_ms: int | None = None
        self._ack_waits: deque[int] = deque(maxlen=2000)
        self._ack_timeouts = 0
        #: (stamp, setpoint) sent and not acknowledged yet, oldest first
        self._unacked: deque[tuple[int, Setpoint]] = deque()

    def _next_ms(self, source: SetpointSource, t_ms: int) -> int:
        nxt = getattr(source, "next_step_ms", None)
        if nxt is not None:
            return int(nxt(t_ms))
        return (t_ms // self.step_ms + 1) * self.step_ms

    def _loop(self) -> None:
        start = int(self._start_ms())
        if self.vclock_ms is None or start > self.vclock_ms:
            self.vclock_ms = start
        wall0 = self._clock()
        v0 = self.vclock_ms
        self._unacked.clear()
        synced = False  # the stream's first step waits for its acknowledgement: the vehicle may be ahead
        while not self._stop.is_set():
            source = self._source
            if source is None:
                if not self._settle(0):
                    return
                self._sleep(0.005)
                continue
            t_ms = self._next_ms(source, self.vclock_ms)
            sp = source.setpoint_at(t_ms)
            if sp is None:
                self._settle(0)  # the stream ends with the vehicle at its last stamp
                return
            if self.real_time_factor:
                due = wall0 + int((t_ms - v0) * 1e6 / self.real_time_factor)
                rem = due - self._clock()
                if rem > 0:
                    self._sleep(rem / 1e9)
            if not synced or self.window == 1:
                if not self._settle(0):
                    return
                acked = self._step(t_ms, sp)
                if acked is None:
                    return  # stopped while waiting
                if acked > t_ms:
                    # the vehicle's clock was ahead (a GCS joining a running lockstep SITL): pace from here
                    v0, wall0 = acked, self._clock()
                self.vclock_ms = max(t_ms, acked)
                synced = True
            else:
                self._emit(t_ms, sp)
                self._unacked.append((t_ms, sp))
                self.vclock_ms = t_ms
                if len(self._unacked) >= self.window and not self._settle(self.window // 2):
                    return
            source.after_step(self.vclock_ms)

    def _settle(self, at_most: int) -> bool:
        """Wait until at most `at_most` setpoints are unacknowledged (resending the newest when an
        acknowledgement is late); False when stopped first."""
        unacked = self._unacked
        faults = 0
        while len(unacked) > at_most:
            need = unacked[len(unacked) - at_most - 1][0]
            t0 = self._clock()
            acked = self._wait_ack(need, self.ack_timeout_s)
            if acked is not None:
                self._ack_waits.append(self._clock() - t0)
                while unacked and unacked[0][0] <= acked:
                    unacked.popleft()
                if faults and self._on_fault is not None:
                    self._on_fault(LockstepFault(need, self.ack_timeout_s, faults, recovered=True))
                faults = 0
                continue
            if self._stop.is_set():
                return False
            faults += 1
            self._ack_timeouts += 1
            if self._on_fault is not None and faults == 1:
                self._on_fault(LockstepFault(need, self.ack_timeout_s))
            t_last, sp_last = unacked[-1]
            self._emit(t_last, sp_last)
        return True

    def _step(self, t_ms: int, sp: Setpoint) -> int | None:
        faults = 0
        while not self._stop.is_set():
            t_sent = self._clock()
            self._emit(t_ms, sp)
            acked = self._wait_ack(t_ms, self.ack_timeout_s)
            if acked is not None:
                self._ack_waits.append(self._clock() - t_sent)
                if faults and self._on_fault is not None:
                    self._on_fault(LockstepFault(t_ms, self.ack_timeout_s, faults, recovered=True))
                return acked
            faults += 1
            self._ack_timeouts += 1
            if self._on_fault is not None and faults == 1:
                self._on_fault(LockstepFault(t_ms, self.ack_timeout_s))
        return None

    def stats(self) -> StreamerStats:
        p50, p99, pmax = _percentiles(self._periods_ms())
        w50, w99, _ = _percentiles(np.array(list(self._ack_waits), dtype=np.int64) / 1e6)
        return StreamerStats(self.mode, self.running, self._sent, self._skipped, self._last_ms, self._slack_set,
                             p50, p99, pmax, w50, w99, self._ack_timeouts, self._fifo_set)
