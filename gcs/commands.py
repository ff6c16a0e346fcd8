"""COMMAND_LONG with COMMAND_ACK and retries (the MAVLink command protocol), no I/O of its own.

One command per command id is in flight at a time (COMMAND_ACK names only the command
id, so two outstanding commands with the same id could not be told apart); later ones
with the same id wait in a FIFO and go out when the one ahead is answered or gives up.
A retry goes out with `confirmation` incremented. MAV_RESULT_IN_PROGRESS extends the
wait. Results arrive as `concurrent.futures.Future[CommandResult]`; the future never
raises, a timeout is a result with `timed_out=True` whose `describe()` names the command
that went unanswered and, when the link can see why (`hint`), says so.

Thread use: `submit` from any thread, `on_ack` from the receive thread, `poll` from the
housekeeping thread; one internal lock; sends go through the injected `send` callable
(which serialises them) and are never made while the lock is held.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mav

from protocol.scenario import CommandAction, ParamAction

log = logging.getLogger(__name__)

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


class CommandManager:
    """Tracks outstanding COMMAND_LONGs; see the module docstring."""

    def __init__(self, send: Callable[[mav.MAVLink_message], object], clock_ns: Callable[[], int], *,
                 hint: Callable[[], str | None] = lambda: None) -> None:
        self._send = send
        self._clock_ns = clock_ns
        self._hint = hint
        self._lock = threading.Lock()
        self._queues: dict[int, deque[_Pending]] = {}

    def submit(self, command: int, params: Sequence[float] = (), target: tuple[int, int] = (1, 1),
               timeout_s: float = 0.5, retries: int = 3) -> Future:
        """Queue COMMAND_LONG `command` with up to 7 params; returns Future[CommandResult]."""
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        if len(p) != 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        fut: Future = Future()
        item = _Pending(int(command), p, target, int(timeout_s * 1e9), int(retries), fut)
        with self._lock:
            q = self._queues.setdefault(item.command, deque())
            q.append(item)
            head = q[0] is item
        if head:
            self._transmit(item)
        return fut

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
        head.future.set_result(CommandResult(head.command, int(msg.result), head.attempts,
                                             result_param2=int(getattr(msg, "result_param2", 0))))
        if nxt is not None:
            self._transmit(nxt)

    def poll(self) -> None:
        """Retry or give up on commands whose ack is overdue (housekeeping thread)."""
        now = self._clock_ns()
        resend: list[_Pending] = []
        failed: list[_Pending] = []
        with self._lock:
            for q in self._queues.values():
                if not q:
                    continue
                head = q[0]
                if head.attempts == 0 or now < head.deadline_ns:
                    continue
                if head.attempts <= head.retries:
                    resend.append(head)
                else:
                    q.popleft()
                    failed.append(head)
                    if q:
                        resend.append(q[0])
        for item in failed:
            item.future.set_result(CommandResult(item.command, None, item.attempts, timed_out=True,
                                                 hint=self._hint() or ""))
        for item in resend:
            self._transmit(item)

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
            item.attempts += 1
            item.deadline_ns = self._clock_ns() + item.timeout_ns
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
