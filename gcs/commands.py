"""COMMAND_LONG with COMMAND_ACK and retries (the MAVLink command protocol), no I/O of its own.

One command per command id is in flight at a time (COMMAND_ACK names only the command
id, so two outstanding commands with the same id could not be told apart); later ones
with the same id wait in a FIFO and go out when the one ahead is answered or gives up.
A retry goes out with `confirmation` incremented. MAV_RESULT_IN_PROGRESS extends the
wait. Results arrive as `concurrent.futures.Future[CommandResult]`; the future never
raises, a timeout is a result with `timed_out=True` whose `describe()` names the command
that went unanswered and, when the link can see why (`hint`), says so.

Timeouts come from the measured round trip (docs/link-gcs.md, "Commands and parameters"): a
`RoundTrip` is fed the TIMESYNC round trips and the exchanges answered at their first attempt
(Karn's rule: an answer to a retried request could be the answer to any of its copies), and an
attempt waits `RoundTrip.attempt_timeout_s`: SRTT + 2 RTTVAR (RFC 6298's estimator; its 4 RTTVAR
guards a congested path, and on a line the stream fills the streamer yields instead), growing 1.2
times per retry (to 4 times at most, and 2 s). The caller's `timeout_s` is the wait before any round trip
was measured, and the least wait whenever `measured()` is false (a lockstep vehicle, whose clock
stands still while it answers: its waits stay the caller's); `total_s` bounds the whole exchange
(`default_total_s` when the caller gives none and the round trip decides: the retries are then
as many as fit, the caller's count a least). On a lossy line (`early_copy_s()` > 0: gcs.link,
from the vehicle's LINK_LOSS_PCT) the first retry goes out that early, half a round trip after
the first copy, and the next ones a round trip apart rather than a whole timeout: copies a few
setpoints apart are lost together far less often than one, the vehicle answers each (a command
is idempotent there), and a command must often be answered within a flight's 0.5 s. On a
line the setpoint stream fills (`line_hold_s`: the time still to leave the line free, from
gcs.link), a transmission waits until the streamer has yielded the line long enough for the
queue to drain.

Thread use: `submit` from any thread, `on_ack` from the receive thread, `poll` from the
housekeeping thread; one internal lock; sends go through the injected `send` callable
(which serialises them) and are never made while the lock is held.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mav

from protocol.scenario import CommandAction, ParamAction

log = logging.getLogger(__name__)

#: RTTVARs above SRTT an attempt waits
RTO_K = 2.0
#: the bound on a command's retries when the caller gives none and the round trip decides (s)
DEFAULT_TOTAL_S = 3.0
#: growth of an attempt's timeout per retry
BACKOFF = 1.2
#: an attempt's timeout grows to at most this many round-trip timeouts (a lossy line is not a congested one)
MAX_GROWTH = 4.0
#: no attempt waits longer than this (s), whatever the round trip says
MAX_ATTEMPT_S = 2.0
#: an attempt's timeout before any round trip was measured (s)
INITIAL_RTO_S = 0.5
#: the least an attempt waits (s): the housekeeping thread polls every 20 ms
MIN_ATTEMPT_S = 0.04


class RoundTrip:
    """The link's round trip as RFC 6298 estimates it (SRTT, RTTVAR); thread-safe.

    `add(rtt_s)` with every unambiguous round trip; `rto_s` is SRTT + RTO_K RTTVAR (INITIAL_RTO_S
    before the first sample), `attempt_timeout_s(k, floor_s)` the wait of attempt k (0: first).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._srtt_s: float | None = None
        self._rttvar_s = 0.0
        self.samples = 0

    def add(self, rtt_s: float) -> None:
        if not rtt_s >= 0.0:
            return
        with self._lock:
            if self._srtt_s is None:
                self._srtt_s, self._rttvar_s = rtt_s, rtt_s / 2
            else:
                self._rttvar_s = 0.75 * self._rttvar_s + 0.25 * abs(self._srtt_s - rtt_s)
                self._srtt_s = 0.875 * self._srtt_s + 0.125 * rtt_s
            self.samples += 1

    @property
    def srtt_s(self) -> float | None:
        return self._srtt_s

    @property
    def rto_s(self) -> float:
        with self._lock:
            if self._srtt_s is None:
                return INITIAL_RTO_S
            return self._srtt_s + RTO_K * self._rttvar_s

    def attempt_timeout_s(self, attempt: int, floor_s: float = 0.0, measured: bool = False) -> float:
        """The wait of attempt `attempt` (0: the first): the round trip's timeout, grown per retry; at
        least floor_s unless `measured` (the round trip alone decides) and a round trip was measured."""
        if not self.samples and floor_s > 0.0:
            return floor_s  # nothing measured yet: the caller's wait
        if measured:
            floor_s = 0.0
        base = max(self.rto_s, MIN_ATTEMPT_S)
        grown = min(base * BACKOFF ** max(attempt, 0), MAX_GROWTH * base, MAX_ATTEMPT_S)
        return max(grown, floor_s)


def _no_hold() -> float:
    return 0.0


MAV_RESULT_NAMES: dict[int, str] = {k: v.name for k, v in mav.enums["MAV_RESULT"].items()}


@dataclass(frozen=True, slots=True)
class CommandResult:
    """The outcome of one command: the ack's result (None if never acknowledged)."""

    command: int
    result: int | None
    attempts: int
    timed_out: bool = False
    result_param2: int = 0
    #: what probably kept the vehicle from answering, when the link could see it
    #: (gcs.link.LinkClient.no_answer_hint), e.g. "the vehicle signs its frames: give --signing-key FILE"
    hint: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == mav.MAV_RESULT_ACCEPTED

    @property
    def command_name(self) -> str:
        """'MAV_CMD_COMPONENT_ARM_DISARM (400)', or the number alone for a command the dialect does not name."""
        return command_name(self.command)

    def describe(self) -> str:
        if self.timed_out:
            text = f"{self.command_name}: the vehicle did not answer (no COMMAND_ACK after {self.attempts} attempt(s))"
            return f"{text}; {self.hint}" if self.hint else text
        name = MAV_RESULT_NAMES.get(self.result, str(self.result)) if self.result is not None else "no result"
        return f"{self.command_name}: {name}"


def command_name(command: int) -> str:
    """A command id as people read it: its MAV_CMD name and number, or 'command N' (31010: ours)."""
    entry = mav.enums["MAV_CMD"].get(int(command))
    return f"{entry.name} ({int(command)})" if entry is not None else f"command {int(command)}"


@dataclass(slots=True)
class _Pending:
    command: int
    params: tuple[float, ...]
    target: tuple[int, int]
    timeout_ns: int
    retries: int
    future: Future
    attempts: int = 0
    deadline_ns: int = 0
    extra: dict = field(default_factory=dict)
    #: give up at this time whatever the attempts (0: no bound but the retries)
    give_up_ns: int = 0
    first_sent_ns: int = 0


class CommandManager:
    """Tracks outstanding COMMAND_LONGs; see the module docstring."""

    def __init__(self, send: Callable[[mav.MAVLink_message], object], clock_ns: Callable[[], int], *,
                 hint: Callable[[], str | None] = lambda: None, rtt: RoundTrip | None = None,
                 line_hold_s: Callable[[], float] = _no_hold, measured: Callable[[], bool] = lambda: False,
                 early_copy_s: Callable[[], float] = _no_hold) -> None:
        self._send = send
        self._early_copy_s = early_copy_s
        self._measured = measured
        self.default_total_s = DEFAULT_TOTAL_S
        self._clock_ns = clock_ns
        self._hint = hint
        self.rtt = rtt if rtt is not None else RoundTrip()
        self._line_hold_s = line_hold_s
        self._lock = threading.Lock()
        self._queues: dict[int, deque[_Pending]] = {}
        #: (attempts, answered) of every exchange ended, for the reports
        self.history: deque[tuple[int, bool]] = deque(maxlen=1000)
        #: what the last accepted MAV_CMD_COMPONENT_ARM_DISARM asked (True: arm; None: none yet)
        self.last_arm_accepted: bool | None = None

    def submit(self, command: int, params: Sequence[float] = (), target: tuple[int, int] = (1, 1),
               timeout_s: float = 0.5, retries: int = 3, total_s: float | None = None) -> Future:
        """Queue COMMAND_LONG `command` with up to 7 params; returns Future[CommandResult].

        timeout_s: the least an attempt waits (the round trip may make it longer); retries: at
        most this many retries; total_s: give up this long after submitting, whatever the retries."""
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        if len(p) != 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        fut: Future = Future()
        item = _Pending(int(command), p, target, int(timeout_s * 1e9), int(retries), fut)
        if total_s is None and self._measured():
            total_s = self.default_total_s
        if total_s is not None:
            item.give_up_ns = self._clock_ns() + int(total_s * 1e9)
        with self._lock:
            q = self._queues.setdefault(item.command, deque())
            q.append(item)
            head = q[0] is item
        if head and self._line_hold_s() <= 0.0:
            self._transmit(item)
        return fut

    def cancel(self, command: int, why: str = "superseded") -> int:
        """Resolve every queued COMMAND_LONG `command` as unanswered now (a disarm that must not
        wait behind an arm still being retried); returns how many there were."""
        with self._lock:
            items = list(self._queues.pop(int(command), ()))
        for it in items:
            self.history.append((it.attempts, False))
            if not it.future.done():
                it.future.set_result(CommandResult(it.command, None, it.attempts, timed_out=True, hint=why))
        return len(items)

    def on_ack(self, msg: mav.MAVLink_command_ack_message) -> None:
        """A COMMAND_ACK arrived (receive thread)."""
        nxt = None
        with self._lock:
            q = self._queues.get(int(msg.command))
            if not q:
                return
            head = q[0]
            if msg.result == mav.MAV_RESULT_IN_PROGRESS:
                head.deadline_ns = self._clock_ns() + head.timeout_ns
                return
            q.popleft()
            if q:
                nxt = q[0]
            if head.attempts == 1 and head.first_sent_ns:
                self.rtt.add((self._clock_ns() - head.first_sent_ns) / 1e9)
            self.history.append((head.attempts, True))
            if head.command == mav.MAV_CMD_COMPONENT_ARM_DISARM and msg.result == mav.MAV_RESULT_ACCEPTED:
                self.last_arm_accepted = head.params[0] >= 0.5
        head.future.set_result(CommandResult(head.command, int(msg.result), head.attempts,
                                             result_param2=int(getattr(msg, "result_param2", 0))))
        if nxt is not None:
            self._transmit(nxt)

    def poll(self) -> None:
        """Retry or give up on commands whose ack is overdue (housekeeping thread)."""
        now = self._clock_ns()
        resend: list[_Pending] = []
        failed: list[_Pending] = []
        hold = self._line_hold_s() > 0.0
        with self._lock:
            for q in self._queues.values():
                while q:
                    head = q[0]
                    if head.give_up_ns and now >= head.give_up_ns and head.attempts > 0 and now >= head.deadline_ns:
                        q.popleft()
                        failed.append(head)
                        continue
                    if head.attempts == 0:
                        if not hold:  # held back until the line is free (see the module docstring)
                            resend.append(head)
                        break
                    if now < head.deadline_ns:
                        break
                    if head.attempts <= head.retries or (head.give_up_ns and now < head.give_up_ns):
                        if not hold:
                            resend.append(head)
                        break
                    q.popleft()
                    failed.append(head)
            for item in failed:
                self.history.append((item.attempts, False))
        for item in failed:
            item.future.set_result(CommandResult(item.command, None, item.attempts, timed_out=True,
                                                 hint=self._hint() or ""))
        for item in resend:
            self._transmit(item)

    def exchanges(self) -> tuple[int, int, int]:
        """(exchanges ended, attempts they took, exchanges unanswered) so far."""
        with self._lock:
            h = list(self.history)
        return len(h), sum(a for a, _ in h), sum(1 for _, ok in h if not ok)

    def cancel_all(self) -> None:
        """Resolve every outstanding command as timed out (the link is closing)."""
        with self._lock:
            items = [it for q in self._queues.values() for it in q]
            self._queues.clear()
        for it in items:
            if not it.future.done():
                it.future.set_result(CommandResult(it.command, None, it.attempts, timed_out=True))

    def pending(self) -> int:
        with self._lock:
            return sum(len(q) for q in self._queues.values())

    def _transmit(self, item: _Pending) -> None:
        with self._lock:
            confirmation = item.attempts
            now = self._clock_ns()
            if item.attempts == 0:
                item.first_sent_ns = now
            wait_s = self.rtt.attempt_timeout_s(item.attempts, item.timeout_ns / 1e9, self._measured())
            early_s = self._early_copy_s()
            if early_s > 0.0:  # a lossy line: a copy every round trip (the first after half of one)
                wait_s = min(wait_s, early_s if item.attempts == 0 else 2.0 * early_s)
            item.deadline_ns = now + int(wait_s * 1e9)
            item.attempts += 1
        msg = mav.MAVLink_command_long_message(item.target[0], item.target[1], item.command,
                                               min(confirmation, 255), *item.params)
        self._send(msg)


def run_actions(actions: Sequence[object], command: Callable[[int, tuple[float, ...]], Future],
                param_set: Callable[[str, float], Future]) -> Future:
    """Send a scenario event's actions (protocol.scenario.CommandAction / ParamAction) one after
    the other, each once the one before was answered and accepted: a failure event's PARAM_SET
    SYS_FAILURE_EN = 1 reaches the vehicle before its MAV_CMD_INJECT_FAILURE, even over a lossy
    link. The future resolves to the first refused answer (CommandResult or
    gcs.params_cache.ParamSetResult: both have `accepted` and `describe()`), else the last one."""
    out: Future = Future()
    todo = list(actions)
    if not todo:
        raise ValueError("an event without actions")

    def send(i: int) -> None:
        a = todo[i]
        if isinstance(a, CommandAction):
            fut = command(int(a.command), tuple(float(x) for x in a.params))
        elif isinstance(a, ParamAction):
            fut = param_set(a.name, float(a.value))
        else:
            raise TypeError(f"not an event action: {a!r}")

        def done(f: Future) -> None:
            try:
                res = f.result()
            except Exception as exc:  # noqa: BLE001 - the chain's failure is its answer, never lost
                out.set_exception(exc)
                return
            if not res.accepted or i + 1 == len(todo):
                out.set_result(res)
            else:
                send(i + 1)

        fut.add_done_callback(done)

    send(0)
    return out


@dataclass(frozen=True, slots=True)
class DisarmCheck:
    """What a GCS that gave up on arming made sure of: `disarmed` when a HEARTBEAT after the
    disarm says so; `text` says it for people (plainly that the vehicle may be armed otherwise)."""

    disarmed: bool
    attempts: int
    text: str


def ensure_disarmed(link: Any, total_s: float = 5.0) -> DisarmCheck:
    """After giving up on arming (or on a flight): drop the arm still being retried, send
    MAV_CMD_COMPONENT_ARM_DISARM 0 with retries for `total_s`, and wait for a HEARTBEAT that says
    disarmed (blocking; link: a gcs.link.LinkClient). Never raises."""
    arm_cmd = mav.MAV_CMD_COMPONENT_ARM_DISARM
    link.commands.cancel(arm_cmd, "superseded by a disarm")
    heartbeat = link.wait_for(lambda m: m.get_type() == "HEARTBEAT"
                              and not int(m.base_mode) & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    t0 = time.monotonic()
    try:
        res: CommandResult = link.arm(False, 0.1, 1000, total_s).result(total_s + 2.0)
    except Exception as exc:  # noqa: BLE001 - a link closing under us: said as its answer
        return DisarmCheck(False, 0, f"the vehicle may still be ARMED: the disarm could not be sent ({exc})")
    left = max(0.5, total_s - (time.monotonic() - t0)) if res.accepted else 0.5
    try:
        heartbeat.result(left)
        seen = True
    except Exception:  # noqa: BLE001 - no HEARTBEAT in time (a timeout, or the link closed)
        seen = False
    finally:
        heartbeat.cancel()
    if seen:
        return DisarmCheck(True, res.attempts, f"the vehicle is disarmed (its HEARTBEAT says so; disarm sent "
                                               f"{res.attempts} time(s))")
    why = res.describe() if not res.accepted else "disarm accepted, but no HEARTBEAT has said disarmed since"
    return DisarmCheck(False, res.attempts, f"the vehicle may still be ARMED: {why}")
