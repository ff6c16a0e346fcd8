"""The ground station's copy of the vehicle's parameters and the MAVLink parameter protocol.

- `fetch_all`: PARAM_REQUEST_LIST, then PARAM_REQUEST_READ by index for every index still
  missing once the stream has gone quiet (at most MAX_READS_PER_ROUND a round), round after
  round until the table is complete or an overall deadline that scales with the link (as
  QGroundControl does: `fetch_timeout_s` or FETCH_ROUNDS round-trip timeouts, whichever is
  longer, the quiet time itself twice the round-trip timeout at least); the future gets the
  whole table or a `ParamFetchError` naming what the vehicle did not answer. A param_count
  above MAX_PARAMS is not believed.
- `read`: PARAM_REQUEST_READ by name, retried.
- `set`: PARAM_SET, retried until a PARAM_VALUE for the name answers, each attempt waiting the
  round-trip timeout (gcs.commands.RoundTrip; `item_timeout_s` before one is measured, and at
  least while `measured()` is false), for `set_total_s` in
  all. A PARAM_SET is idempotent on the vehicle: a retry whose first copy arrived sets the same
  value again and answers again. The vehicle answers
  a refused value with the unchanged value and a STATUSTEXT in the fixed form
  `PARAM_SET refused: <NAME>: <reason>` (protocol.vehicle_state; docs/architecture.md,
  "The link"), matched to the pending set by its exact name; the result carries the
  reason.

Values arrive as float32. Integers are read either byte-wise (the SITL's convention, as PX4's,
see protocol.telemetry; an integer-typed value that is not a whole number is reinterpreted) or
C-cast, and are sent byte-wise; every value is shown as the shortest decimal that gives the same
float32 (2.12e-06, not 2.1199999e-06), as QGroundControl displays them.

On a line the setpoint stream fills, a request waits until the streamer has left the line free
(`line_hold_s`, from gcs.link; docs/link-gcs.md, "Commands and parameters").

No I/O of its own: messages go out through the injected `send`, PARAM_VALUE and
STATUSTEXT come in through `on_param_value` / `on_statustext` (receive thread), and
`poll` (housekeeping thread) drives the timeouts. Futures are resolved outside the lock.
"""

from __future__ import annotations

import functools
import logging
import math
import struct
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mav

from gcs.commands import RoundTrip
from protocol.params import PARAMS
from protocol.text_safety import safe_text
from protocol.vehicle_state import parse_param_refusal

log = logging.getLogger(__name__)

_INT_TYPES = {
    mav.MAV_PARAM_TYPE_UINT8, mav.MAV_PARAM_TYPE_INT8, mav.MAV_PARAM_TYPE_UINT16, mav.MAV_PARAM_TYPE_INT16,
    mav.MAV_PARAM_TYPE_UINT32, mav.MAV_PARAM_TYPE_INT32,
}


#: a param_count above this is not believed (a vehicle that lies would make the GCS ask for 65534 indexes)
MAX_PARAMS = 4096
#: PARAM_REQUEST_READs sent at most per retry round
MAX_READS_PER_ROUND = 64
#: the list's overall deadline is at least this many round-trip timeouts
FETCH_ROUNDS = 40


class ParamFetchError(RuntimeError):
    """The parameter list could not be completed; the message names what is missing."""


class ParamTimeout(TimeoutError):
    """No PARAM_VALUE answered a read."""


@dataclass(frozen=True, slots=True)
class ParamSetResult:
    """Outcome of a PARAM_SET: the value the vehicle reports and, if refused, its reason."""

    name: str
    requested: float
    value: float | None
    accepted: bool
    reason: str = ""
    timed_out: bool = False
    #: what probably kept the vehicle from answering, when the link could see it (see ParamsCache)
    hint: str = ""

    def describe(self) -> str:
        if self.accepted:
            return f"{self.name} = {self.value:g}"
        if self.timed_out and not self.reason:
            why = "the vehicle did not answer PARAM_SET (no PARAM_VALUE)"
            if self.hint:
                why += f"; {self.hint}"
            return f"{self.name} = {self.requested:g} not set: {why}"
        why = self.reason or "refused"
        shown = "none" if self.value is None else f"{self.value:g}"
        return f"{self.name} = {self.requested:g} refused (value stays {shown}): {why}"


def decode_param_value(value: float, param_type: int) -> float:
    """A received param_value as the number it stands for (see the module docstring)."""
    v = float(value)
    if param_type in _INT_TYPES and math.isfinite(v) and v != round(v):
        return float(struct.unpack("<i", struct.pack("<f", v))[0])
    if not math.isfinite(v):
        return v
    return float(str(np.float32(v)))


def same_float32(a: float, b: float) -> bool:
    """Whether two values are the same once sent as float32."""
    return bool(np.float32(a) == np.float32(b))


def param_id_text(field_value: str | bytes) -> str:
    """A PARAM_VALUE's param_id as text safe to show (protocol.text_safety: control characters escaped)."""
    return safe_text(field_value)


@dataclass(slots=True)
class _Fetch:
    future: Future
    started_ns: int
    deadline_ns: int
    last_activity_ns: int
    rounds: int = 0


@dataclass(slots=True)
class _SetOp:
    name: str
    requested: float
    param_type: int
    future: Future
    attempts: int = 0
    deadline_ns: int = 0
    give_up_ns: int = 0
    first_sent_ns: int = 0
    value: float | None = None
    refused_at_ns: int = 0
    reason: str = ""
    reason_at_ns: int = 0


@dataclass(slots=True)
class _ReadOp:
    name: str
    futures: list = field(default_factory=list)
    attempts: int = 0
    deadline_ns: int = 0


class ParamsCache:
    """The parameter table as the vehicle reports it; thread-safe (see the module docstring).

    send: sends one message (serialised by the link). clock_ns: monotonic ns.
    target: () -> (sysid, compid) of the vehicle. Timeouts in seconds. hint: () -> what
    probably keeps the vehicle from answering (gcs.link.LinkClient.no_answer_hint), added to
    every "did not answer" result and error.
    """

    def __init__(self, send: Callable[[mav.MAVLink_message], object], clock_ns: Callable[[], int],
                 target: Callable[[], tuple[int, int]] = lambda: (1, 1), *, quiet_s: float = 0.25,
                 item_timeout_s: float = 0.1, retries: int = 5, reason_wait_s: float = 0.3,
                 fetch_timeout_s: float = 10.0, set_total_s: float = 8.0,
                 hint: Callable[[], str | None] = lambda: None, rtt: RoundTrip | None = None,
                 line_hold_s: Callable[[], float] = lambda: 0.0, measured: Callable[[], bool] = lambda: False) -> None:
        self._hint = hint
        self._measured = measured
        self.rtt = rtt if rtt is not None else RoundTrip()
        self._line_hold_s = line_hold_s
        self._set_total_ns = int(set_total_s * 1e9)
        #: (attempts, answered) of every PARAM_SET ended, for the reports
        self.set_history: deque[tuple[int, bool]] = deque(maxlen=1000)
        self._send = send
        self._clock_ns = clock_ns
        self._target = target
        self._quiet_ns = int(quiet_s * 1e9)
        self._item_timeout_ns = int(item_timeout_s * 1e9)
        self._retries = retries
        self._reason_wait_ns = int(reason_wait_s * 1e9)
        self._fetch_timeout_ns = int(fetch_timeout_s * 1e9)
        self._lock = threading.Lock()
        self._values: dict[str, float] = {}
        self._types: dict[str, int] = {}
        self._by_index: dict[int, str] = {}
        self._count: int | None = None
        self._fetch: _Fetch | None = None
        self._sets: dict[str, _SetOp] = {}
        self._reads: dict[str, _ReadOp] = {}
        self._listeners: list[Callable[[str, float], None]] = []

    # --- queries ---------------------------------------------------------------------------

    def values(self) -> dict[str, float]:
        with self._lock:
            return dict(self._values)

    def get(self, name: str, default: float | None = None) -> float | None:
        with self._lock:
            return self._values.get(name, default)

    @property
    def expected_count(self) -> int | None:
        """param_count as the vehicle reports it (None before the first PARAM_VALUE)."""
        return self._count

    @property
    def complete(self) -> bool:
        with self._lock:
            return self._count is not None and len(self._by_index) >= self._count

    def pending(self) -> int:
        """Exchanges waiting for the vehicle's answer: sets, reads and a list being fetched."""
        with self._lock:
            f = self._fetch
            return len(self._sets) + len(self._reads) + (1 if f is not None and not f.future.done() else 0)

    def requested(self) -> dict[str, float]:
        """The values of the PARAM_SETs still waiting for their answer."""
        with self._lock:
            return {n: op.requested for n, op in self._sets.items()}

    def add_listener(self, callback: Callable[[str, float], None]) -> None:
        """callback(name, value) on every PARAM_VALUE (called on the receive thread: keep it short)."""
        self._listeners.append(callback)

    def invalidate(self) -> None:
        """Forget the table (a new vehicle appeared)."""
        with self._lock:
            self._values.clear()
            self._types.clear()
            self._by_index.clear()
            self._count = None

    # --- requests --------------------------------------------------------------------------

    def fetch_all(self) -> Future:
        """Request the whole table; Future[dict[str, float]] (ParamFetchError on failure)."""
        now = self._clock_ns()
        with self._lock:
            if self._fetch is not None and not self._fetch.future.done():
                return self._fetch.future
            fut: Future = Future()
            self._fetch = _Fetch(fut, now, now + max(self._fetch_timeout_ns, int(FETCH_ROUNDS * self.rtt.rto_s * 1e9)),
                                 now)
            self._by_index.clear()
            self._count = None
        self._send_list_request()
        return fut

    def read(self, name: str) -> Future:
        """Request one value by name; Future[float] (ParamTimeout if unanswered)."""
        fut: Future = Future()
        with self._lock:
            found = self._reads.get(name)
            first = found is None
            op = found if found is not None else _ReadOp(name)
            self._reads[name] = op
            op.futures.append(fut)
        if first:
            self._send_read(op)
        return fut

    def set(self, name: str, value: float) -> Future:
        """PARAM_SET; Future[ParamSetResult]. A second set of the same name replaces the first."""
        with self._lock:
            ptype = self._types.get(name)
        if ptype is None:
            known = PARAMS.get(name)
            ptype = mav.MAV_PARAM_TYPE_INT32 if known is not None and known.is_int else mav.MAV_PARAM_TYPE_REAL32
        op = _SetOp(name, float(value), ptype, Future())
        op.give_up_ns = self._clock_ns() + self._set_total_ns
        with self._lock:
            old = self._sets.get(name)
            self._sets[name] = op
        if old is not None and not old.future.done():
            old.future.set_result(ParamSetResult(name, old.requested, old.value, False, "superseded", True))
        if self._line_hold_s() <= 0.0:
            self._send_set(op)
        return op.future

    # --- incoming --------------------------------------------------------------------------

    def on_param_value(self, msg: mav.MAVLink_param_value_message) -> None:
        name = param_id_text(msg.param_id)
        value = decode_param_value(msg.param_value, msg.param_type)
        now = self._clock_ns()
        done: list[tuple[Future, object]] = []
        with self._lock:
            self._values[name] = value
            self._types[name] = int(msg.param_type)
            if 0 <= msg.param_index < 0xFFFF:
                self._by_index[int(msg.param_index)] = name
            if msg.param_count and msg.param_count != 0xFFFF and msg.param_count <= MAX_PARAMS:
                self._count = int(msg.param_count)
            f = self._fetch
            if f is not None and not f.future.done():
                f.last_activity_ns = now
                if self._count is not None and len(self._by_index) >= self._count:
                    done.append((f.future, dict(self._values)))
                    self._fetch = None
            r = self._reads.pop(name, None)
            if r is not None:
                done.extend((fut, value) for fut in r.futures)
            op = self._sets.get(name)
            if op is not None and op.value is None and op.attempts > 0:
                if op.attempts == 1 and op.first_sent_ns:
                    self.rtt.add((now - op.first_sent_ns) / 1e9)
                op.value = value
                if self._matches(op, value):
                    del self._sets[name]
                    self.set_history.append((op.attempts, True))
                    done.append((op.future, ParamSetResult(name, op.requested, value, True)))
                elif op.reason:
                    del self._sets[name]
                    done.append((op.future, ParamSetResult(name, op.requested, value, False, op.reason)))
                else:
                    op.refused_at_ns = now
        for fut, result in done:
            if not fut.done():
                fut.set_result(result)
        for cb in list(self._listeners):
            try:
                cb(name, value)
            except Exception:  # a listener's fault must not stop the receive thread
                log.exception("parameter listener failed")

    def on_statustext(self, text: str) -> None:
        """A complete STATUSTEXT from the vehicle. Only a refusal in the fixed form
        `PARAM_SET refused: <NAME>: <reason>` (protocol.vehicle_state) counts, and only for a
        pending set of exactly <NAME>: a refusal of TD_H0 never fails a pending TD_H."""
        refusal = parse_param_refusal(text)
        if refusal is None:
            return
        name, reason = refusal
        done: list[tuple[Future, ParamSetResult]] = []
        now = self._clock_ns()
        with self._lock:
            op = self._sets.get(name)
            if op is not None:
                if not op.reason:
                    op.reason_at_ns = now
                op.reason = reason
                if op.value is not None:
                    del self._sets[name]
                    done.append((op.future, ParamSetResult(name, op.requested, op.value, False, reason)))
        for fut, result in done:
            if not fut.done():
                fut.set_result(result)

    def poll(self) -> None:
        """Timeouts and retries (housekeeping thread)."""
        now = self._clock_ns()
        actions: list[Callable[[], None]] = []
        resolve: list[tuple[Future, object, bool]] = []
        hold = self._line_hold_s() > 0.0
        with self._lock:
            f = self._fetch
            if f is not None and not f.future.done():
                if now >= f.deadline_ns:
                    self._fetch = None
                    resolve.append((f.future, ParamFetchError(self._missing_text()), True))
                elif now - f.last_activity_ns >= max(self._quiet_ns, int(2e9 * self.rtt.rto_s)) and not hold:
                    # round after round until the deadline (see the module docstring)
                    f.rounds += 1
                    f.last_activity_ns = now
                    if self._count is None:
                        actions.append(self._send_list_request)
                    else:
                        missing = [i for i in range(self._count) if i not in self._by_index]
                        missing = missing[:MAX_READS_PER_ROUND]
                        actions.append(functools.partial(self._send_index_reads, missing))
            for name, op in list(self._sets.items()):
                if op.value is not None:
                    if now - op.refused_at_ns >= self._reason_wait_ns:
                        del self._sets[name]
                        resolve.append((op.future, ParamSetResult(name, op.requested, op.value, False,
                                                                  op.reason or "refused by the vehicle"), False))
                elif op.reason and now - op.reason_at_ns >= self._reason_wait_ns:
                    # refused without a PARAM_VALUE (an unknown name): the STATUSTEXT is the answer
                    del self._sets[name]
                    resolve.append((op.future, ParamSetResult(name, op.requested, self._values.get(name), False,
                                                              op.reason), False))
                elif op.reason:
                    pass  # the vehicle answered with its refusal: its PARAM_VALUE may still come, no retry
                elif op.attempts == 0 or now >= op.deadline_ns:
                    if op.attempts == 0 or now < op.give_up_ns:
                        if not hold:
                            actions.append(functools.partial(self._send_set, op))
                    else:
                        del self._sets[name]
                        self.set_history.append((op.attempts, False))
                        resolve.append((op.future, ParamSetResult(name, op.requested, None, False, op.reason,
                                                                  timed_out=True, hint=self._hint() or ""), False))
            for name, r in list(self._reads.items()):
                if now >= r.deadline_ns and not hold:
                    if r.attempts <= self._retries:
                        actions.append(functools.partial(self._send_read, r))
                    else:
                        del self._reads[name]
                        for fut in r.futures:
                            resolve.append((fut, ParamTimeout(self._with_hint(
                                f"{name}: the vehicle did not answer PARAM_REQUEST_READ (no PARAM_VALUE after "
                                f"{r.attempts} requests)")), True))
        for fut, value, is_exc in resolve:
            if fut.done():
                continue
            if is_exc and isinstance(value, BaseException):
                fut.set_exception(value)
            else:
                fut.set_result(value)
        for act in actions:
            act()

    def cancel_all(self) -> None:
        """Fail everything outstanding (the link is closing)."""
        with self._lock:
            f, self._fetch = self._fetch, None
            sets, self._sets = list(self._sets.values()), {}
            reads, self._reads = list(self._reads.values()), {}
        if f is not None and not f.future.done():
            f.future.set_exception(ParamFetchError("link closed"))
        for op in sets:
            if not op.future.done():
                op.future.set_result(ParamSetResult(op.name, op.requested, op.value, False, "link closed", True))
        for r in reads:
            for fut in r.futures:
                if not fut.done():
                    fut.set_exception(ParamTimeout(f"{r.name}: link closed"))

    # --- internals -------------------------------------------------------------------------

    @staticmethod
    def _matches(op: _SetOp, value: float) -> bool:
        if op.param_type in _INT_TYPES:
            return round(op.requested) == round(value)
        return same_float32(op.requested, value)

    def _with_hint(self, text: str) -> str:
        hint = self._hint()
        return f"{text}; {hint}" if hint else text

    def _missing_text(self) -> str:
        if self._count is None:
            return self._with_hint("the vehicle did not answer PARAM_REQUEST_LIST (no PARAM_VALUE received)")
        missing = [i for i in range(self._count) if i not in self._by_index]
        more = "..." if len(missing) > 10 else ""
        return self._with_hint(f"the parameter list stayed incomplete: {len(missing)} of {self._count} parameters "
                               f"missing (indexes {missing[:10]}{more})")

    def _send_list_request(self) -> None:
        sysid, compid = self._target()
        self._send(mav.MAVLink_param_request_list_message(sysid, compid))

    def _send_index_reads(self, indexes: list[int]) -> None:
        sysid, compid = self._target()
        for i in indexes:
            self._send(mav.MAVLink_param_request_read_message(sysid, compid, b"", i))

    def _attempt_ns(self, attempt: int) -> int:
        return int(self.rtt.attempt_timeout_s(attempt, self._item_timeout_ns / 1e9, self._measured()) * 1e9)

    def _send_read(self, op: _ReadOp) -> None:
        with self._lock:
            op.deadline_ns = self._clock_ns() + self._attempt_ns(op.attempts)
            op.attempts += 1
        sysid, compid = self._target()
        self._send(mav.MAVLink_param_request_read_message(sysid, compid, op.name.encode("ascii"), -1))

    def _send_set(self, op: _SetOp) -> None:
        with self._lock:
            now = self._clock_ns()
            if op.attempts == 0:
                op.first_sent_ns = now
            op.deadline_ns = now + self._attempt_ns(op.attempts)
            op.attempts += 1
        sysid, compid = self._target()
        wire = op.requested
        if op.param_type in _INT_TYPES:  # integers bytewise, as the vehicle's AUTOPILOT_VERSION says (docs/link.md)
            wire = struct.unpack("<f", struct.pack("<i", int(round(op.requested))))[0]
        self._send(mav.MAVLink_param_set_message(sysid, compid, op.name.encode("ascii"), wire, op.param_type))
