"""The scenario player: a `SetpointSource` that flies one scenario (docs/architecture.md, "The link", "The logs").

A scenario's clock starts at arming. The player streams the scenario's reference at
t = 0 for `prearm_ms` (100 ms; at most 0.5 s in all), arms (`arm(True)`: the standard flow,
MAV_CMD_DO_SET_MODE OFFBOARD then MAV_CMD_COMPONENT_ARM_DISARM, each acknowledged: the session's
`offboard_then_arm`; docs/link.md, "Flight modes"), plays the reference and the disturbance
events to the end, disarms, and ends the stream.

Lockstep: everything happens between acknowledged setpoints on the vehicle's clock, so
a flight repeats the offline runner (sitl.runners.offline) tick for tick: it arms when the
vehicle time is a multiple of 5 ms (T_arm); the setpoint stamped T_arm + k carries the
reference at scenario time k ms (k on the 5 ms grid, computed as sitl.runners.offline does);
an event at tick n goes out after the setpoint stamped T_arm + n is acknowledged and
before the next one, and commands are waited for. An event off the 5 ms grid gets a
step of its own, carrying the held reference.

Real time: the same sequence on the GCS's clock; commands are sent without blocking the
streamer and their acknowledgements are checked at the following steps. An arm that got no
answer (and no HEARTBEAT saying armed) is tried again, `ARM_TRIES` in all, when the session
gives `make_sure_disarmed`: the player goes silent (`Setpoint.silent`), has the vehicle made
sure of disarmed, waits `RETRY_SILENCE_MS` past the vehicle's setpoint timeout and starts the
pre-arm afresh, so each try streams at most 0.5 s before its ARM (docs/link-gcs.md, "Arming
over a lossy radio").

Scenario events become what the event's own `actions()` says (protocol.scenario): a
disturbance is its simulation command (`event_command`: load -> 31010, gust -> 31011,
clear -> 31010 with every param 0, reset -> 31012); a failure event is PARAM_SET
SYS_FAILURE_EN = 1 then MAV_CMD_INJECT_FAILURE; a link event one PARAM_SET per LINK_*
value. They go out one after the other, each once the one before is accepted
(`gcs.commands.run_actions`); parameter sets through `param_set`. What the player
reports goes to `report(event)` as the typed events of gcs.events: `Armed`,
`ScenarioStarted` (with the flight's `FlightInfo`: controller, preset, seed, the scenario
file's text), `ScenarioEventSent`, `CommandFailed`, `Disarmed`, `ScenarioEnded`.
"""

from __future__ import annotations

import enum
import logging
import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mav

from gcs.commands import CommandResult, run_actions
from gcs.engine.streamer import Setpoint
from gcs.events import Armed, CommandFailed, Disarmed, GcsEventBase, ScenarioEnded, ScenarioEventSent, ScenarioStarted
from protocol.link import SETPOINT_PERIOD_NS
from protocol.scenario import TICK_NS, CommandAction, Event, Scenario, event_tick
from protocol.scenario import tick_time_s as scenario_time_s

log = logging.getLogger(__name__)

STEP_MS = SETPOINT_PERIOD_NS // 1_000_000
DEFAULT_PREARM_MS = 100
MAX_PREARM_MS = 500
#: real time: how long past the arm window the player waits to learn that an arm went through
#: (a late COMMAND_ACK of a retried ARM, or the vehicle's 1 Hz HEARTBEAT saying armed when every
#: acknowledgement was lost) before it calls the arming failed
ARM_CONFIRM_MS = 1200
#: real time: tries of the whole pre-arm (stream, OFFBOARD, ARM) before the flight fails; between two
#: the vehicle is made sure of disarmed and the stream stays silent for RETRY_SILENCE_MS
#: (docs/link-gcs.md, "Arming over a lossy radio")
ARM_TRIES = 3
#: the silence between two arming tries: past the vehicle's setpoint timeout (FS_SP_TIMEOUT, 0.5 s),
#: so the next try's stream starts afresh and is again at most 0.5 s long when the ARM goes out
RETRY_SILENCE_MS = 700


class FlightState(enum.Enum):
    PREARM = "prearm"
    PLAYING = "playing"
    DISARMING = "disarming"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True, slots=True)
class FlightInfo:
    """What the ScenarioStarted event says of a flight beyond the scenario itself."""

    controller: str = ""
    preset: str = ""
    seed: int | None = None
    #: the scenario file's text, so a report can rebuild the reference exactly
    scenario_toml: str = ""


@dataclass(frozen=True, slots=True)
class FlightProgress:
    """Where the flight is: scenario time since arming (s) of the last step, and the outcome."""

    state: FlightState
    scenario_time_s: float
    duration_s: float
    arm_time_boot_ms: int | None
    events_sent: int
    error: str | None


def event_command(event: Event) -> tuple[int, tuple[float, ...]]:
    """The command (id, params 1-7) of a scenario event: what `event.command()` says
    (protocol.scenario: the one place an event's meaning is coded); (0, ()) for an event
    that is parameter sets only (a link event)."""
    cmds = [a for a in event.actions() if isinstance(a, CommandAction)]
    if not cmds:
        return 0, ()
    return int(cmds[-1].command), tuple(float(x) for x in cmds[-1].params)


def _no_param_set(name: str, value: float) -> Future[Any]:
    fut: Future[Any] = Future()
    fut.set_exception(RuntimeError(f"this player cannot set parameters ({name} = {value:g})"))
    return fut


Reporter = Callable[[GcsEventBase], None]


@dataclass(frozen=True, slots=True)
class _Refused:
    """An event whose actions could not be sent (no way to set parameters)."""

    why: str
    accepted: bool = False
    result: int | None = None

    def describe(self) -> str:
        return self.why


class ScenarioPlayer:
    """Flies `scenario`; plug it into a streamer with `set_source` (see the module docstring).

    arm(bool) -> Future[CommandResult] (arm(True): OFFBOARD, then ARM); command(cmd, params) -> Future[CommandResult];
    report(event): flight events (gcs.events) for /gcs/events; vehicle_time_now(): the
    vehicle clock's estimate in real time (unused in lockstep); info: the flight's
    controller, preset, seed and scenario text for the ScenarioStarted event.
    param_set(name, value) -> Future[ParamSetResult]: the PARAM_SETs of failure and link events.
    """

    def __init__(self, scenario: Scenario, *, thrust_norm: float, lockstep: bool,
                 arm: Callable[[bool], Future[CommandResult]],
                 command: Callable[[int, tuple[float, ...]], Future[CommandResult]],
                 report: Reporter = lambda event: None,
                 vehicle_time_now: Callable[[], int | None] = lambda: None,
                 info: FlightInfo | None = None, prearm_ms: int = DEFAULT_PREARM_MS,
                 command_wait_s: float = 3.0,
                 param_set: Callable[[str, float], Future[Any]] = _no_param_set,
                 armed_now: Callable[[], bool | None] = lambda: None,
                 make_sure_disarmed: Callable[[], Future[Any]] | None = None,
                 arm_tries: int = ARM_TRIES) -> None:
        if not 0 < prearm_ms <= MAX_PREARM_MS - 5 * STEP_MS:
            raise ValueError(f"prearm_ms must be in (0, {MAX_PREARM_MS - 5 * STEP_MS}], got {prearm_ms}")
        self.scenario = scenario
        self.thrust_norm = float(thrust_norm)
        self.lockstep = lockstep
        self._arm = arm
        self._command = command
        self._param_set = param_set
        self._report = report
        self._vehicle_time_now = vehicle_time_now
        self._armed_now = armed_now
        self._make_sure_disarmed = make_sure_disarmed
        self._arm_tries = max(1, int(arm_tries)) if make_sure_disarmed is not None and not lockstep else 1
        self._arm_try = 1
        self._disarm_check: Future[Any] | None = None  # between two tries: the disarm being made sure of
        self._silent_until_ms: int | None = None
        self._arm_note = ""
        self._info = info if info is not None else FlightInfo()
        self._prearm_steps = -(-prearm_ms // STEP_MS)
        self._command_wait_s = command_wait_s
        self.n_ticks = int(round(scenario.duration_s * 1e9 / TICK_NS))
        self._events = sorted(scenario.events, key=event_tick)
        self._next_event = 0
        self._state = FlightState.PREARM
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._prearm_start_ms: int | None = None
        self._prearm_count = 0
        self._arm_future: Future[CommandResult] | None = None
        self._disarm_future: Future[CommandResult] | None = None
        self._pending: list[tuple[Event, int, Future[Any]]] = []
        self._t_arm_ms: int | None = None  # stamp of the arming step (GCS clock = vehicle clock in lockstep)
        self._arm_vehicle_ms: int | None = None
        self._tick = 0
        self._error: str | None = None
        self._abort: str | None = None
        self._hold: tuple[float, float, float] = self._reference(0)

    # --- public ----------------------------------------------------------------------------

    @property
    def state(self) -> FlightState:
        return self._state

    def progress(self) -> FlightProgress:
        return FlightProgress(self._state, self._tick * 1e-3 if self._t_arm_ms is not None else 0.0,
                              self.scenario.duration_s, self._arm_vehicle_ms, self._next_event, self._error)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the flight is over (done or failed)."""
        return self._done.wait(timeout_s)

    def abort(self, reason: str = "aborted") -> None:
        """End the flight early: disarm at the next step and stop (any thread)."""
        self._abort = reason

    def fail_now(self, reason: str) -> None:
        """End the flight at once, failed, without another step: for a lockstep vehicle that
        stopped answering (no step can be acknowledged, so no disarm can be sent); stop the
        stream first. Nothing if the flight is over."""
        if self._state in (FlightState.DONE, FlightState.FAILED):
            return
        self._finish(FlightState.FAILED, (self._t_arm_ms or 0) + self._tick, reason)

    @property
    def arm_time_boot_ms(self) -> int | None:
        """The vehicle's time_boot_ms at arming (exact in lockstep, estimated in real time)."""
        return self._arm_vehicle_ms

    # --- SetpointSource --------------------------------------------------------------------

    def next_step_ms(self, t_ms: int) -> int:
        """Lockstep: the next stamp: the next 5 ms grid point, or an event's tick before it."""
        nxt = (t_ms // STEP_MS + 1) * STEP_MS
        if self._state is FlightState.PLAYING and self._t_arm_ms is not None:
            end = self._t_arm_ms + self.n_ticks
            if self._next_event < len(self._events):
                ev_at = self._t_arm_ms + event_tick(self._events[self._next_event])
                if t_ms < ev_at < nxt:
                    nxt = ev_at
            if t_ms < end < nxt:
                nxt = end
        return nxt

    def setpoint_at(self, t_ms: int) -> Setpoint | None:
        st = self._state
        if st in (FlightState.DONE, FlightState.FAILED):
            return None
        if st is FlightState.PREARM:
            if self._disarm_check is not None or self._silent_until_ms is not None:
                return Setpoint(self._hold, self.thrust_norm, silent=True)
            if self._prearm_start_ms is None:
                self._prearm_start_ms = t_ms
            return Setpoint(self._hold, self.thrust_norm)
        tick = t_ms - (self._t_arm_ms or 0)
        if st is FlightState.PLAYING and tick <= self.n_ticks:
            held = (tick // STEP_MS) * STEP_MS if self.lockstep else tick
            self._hold = self._reference(held)
        return Setpoint(self._hold, self.thrust_norm)

    def after_step(self, t_ms: int) -> None:
        st = self._state
        if st is FlightState.PREARM:
            self._prearm_step(t_ms)
        elif st is FlightState.PLAYING:
            self._play_step(t_ms)
        elif st is FlightState.DISARMING:
            self._check_disarm(t_ms)

    # --- phases ----------------------------------------------------------------------------

    def _reference(self, tick: int) -> tuple[float, float, float]:
        return self.scenario.reference_rad(scenario_time_s(tick))

    def _prearm_step(self, t_ms: int) -> None:
        if self._abort:
            self._finish(FlightState.FAILED, t_ms, f"{self._abort} before arming")
            return
        if self._disarm_check is not None or self._silent_until_ms is not None:
            self._between_tries(t_ms)
            return
        self._prearm_count += 1
        elapsed = t_ms - (self._prearm_start_ms if self._prearm_start_ms is not None else t_ms)
        if self._arm_future is None:
            if self._prearm_count < self._prearm_steps or (self.lockstep and t_ms % STEP_MS):
                return
            self._arm_future = self._arm(True)
            if self.lockstep:
                self._wait(self._arm_future)
        fut = self._arm_future
        unanswered = fut.done() and getattr(self._result(fut), "timed_out", False)
        if not fut.done() or (unanswered and not self.lockstep):
            if elapsed < MAX_PREARM_MS - STEP_MS and not unanswered:
                return
            # real time over a lossy radio: the ARM (sent within the window) may have gone through
            # with every acknowledgement lost; the vehicle's HEARTBEAT says so (docs/link-gcs.md)
            if not self.lockstep and self._armed_now() is True:
                self._arm_note = " (its COMMAND_ACK lost: armed per the vehicle's HEARTBEAT)"
            elif not self.lockstep and elapsed < MAX_PREARM_MS + ARM_CONFIRM_MS:
                return
            elif self._arm_try < self._arm_tries and self._make_sure_disarmed is not None:
                self._retry_arming(t_ms)
                return
            else:
                tries = f" ({self._arm_tries} tries)" if self._arm_tries > 1 else ""
                self._finish(FlightState.FAILED, t_ms, f"arming not acknowledged within 0.5 s of streaming{tries}")
                return
        else:
            res = self._result(fut)
            if not res.accepted:
                if (not self.lockstep and res.command == mav.MAV_CMD_DO_SET_MODE
                        and res.result in (mav.MAV_RESULT_DENIED, mav.MAV_RESULT_TEMPORARILY_REJECTED)
                        and self._arm_try < self._arm_tries and self._make_sure_disarmed is not None):
                    # OFFBOARD refused for want of setpoints: over a slow or lossy radio this try's
                    # stream had not reached the vehicle yet (docs/link-gcs.md, "Arming over a lossy radio")
                    self._retry_arming(t_ms, f"not accepted ({res.describe()})")
                    return
                self._finish(FlightState.FAILED, t_ms, f"arming refused: {res.describe()}")
                return
        if self._arm_try > 1:
            self._arm_note += f" (arming try {self._arm_try} of {self._arm_tries})"
        self._t_arm_ms = t_ms
        vt = t_ms if self.lockstep else self._vehicle_time_now()
        self._arm_vehicle_ms = vt if vt is not None else t_ms
        self._tick = 0
        self._state = FlightState.PLAYING
        self._report(Armed(f"armed at vehicle time {self._arm_vehicle_ms} ms{self._arm_note}",
                           time_boot_ms=self._arm_vehicle_ms,
                           gcs_time_boot_ms=t_ms, lockstep=self.lockstep, prearm_setpoints=self._prearm_count,
                           vehicle_time_estimated=not self.lockstep))
        info = self._info
        self._report(ScenarioStarted(
            f"scenario {self.scenario.name} started", scenario=self.scenario.name, title=self.scenario.title,
            source=self.scenario.source, duration_s=self.scenario.duration_s, n_ticks=self.n_ticks,
            arm_time_boot_ms=self._arm_vehicle_ms, lockstep=self.lockstep, thrust_norm=self.thrust_norm,
            controller=info.controller, preset=info.preset, seed=info.seed, scenario_toml=info.scenario_toml))
        self._play_step(t_ms)

    def _retry_arming(self, t_ms: int, why: str = "not acknowledged within 0.5 s of streaming") -> None:
        """Real time: this try's OFFBOARD + ARM went unanswered (or OFFBOARD was refused for want of
        setpoints): go silent, make sure the vehicle is disarmed (an ARM may have gone through
        unheard), and try again after RETRY_SILENCE_MS."""
        assert self._make_sure_disarmed is not None
        self._report(CommandFailed(
            f"arming try {self._arm_try} of {self._arm_tries} {why}; "
            f"making sure of the disarm, then {RETRY_SILENCE_MS} ms without setpoints and again",
            command=mav.MAV_CMD_COMPONENT_ARM_DISARM, result=None))
        self._disarm_check = self._make_sure_disarmed()

    def _between_tries(self, t_ms: int) -> None:
        check = self._disarm_check
        if check is not None:
            if not check.done():
                return
            self._disarm_check = None
            try:
                verdict = check.result(0)
                disarmed, text = bool(verdict.disarmed), str(verdict.text)
            except Exception as exc:  # noqa: BLE001 - a check that could not run: the vehicle may be armed
                disarmed, text = False, f"the vehicle may still be ARMED: the disarm could not be made sure of ({exc})"
            if not disarmed:
                self._finish(FlightState.FAILED, t_ms, f"arming not acknowledged within 0.5 s of streaming (try "
                                                       f"{self._arm_try} of {self._arm_tries}); {text}")
                return
            self._silent_until_ms = t_ms + RETRY_SILENCE_MS
            return
        if self._silent_until_ms is not None and t_ms < self._silent_until_ms:
            return
        self._silent_until_ms = None
        self._arm_try += 1
        self._prearm_start_ms = None
        self._prearm_count = 0
        self._arm_future = None
        self._arm_note = ""

    def _play_step(self, t_ms: int) -> None:
        tick = t_ms - (self._t_arm_ms or 0)
        self._tick = max(0, min(tick, self.n_ticks))
        self._check_pending()
        while self._next_event < len(self._events) and event_tick(self._events[self._next_event]) <= tick:
            ev = self._events[self._next_event]
            self._next_event += 1
            fut = run_actions(ev.actions(), self._command, self._param_set)
            self._pending.append((ev, t_ms, fut))
            if self.lockstep:
                self._wait(fut)
                self._check_pending()
        if self._abort or tick >= self.n_ticks:
            self._start_disarm(t_ms)

    def _check_pending(self) -> None:
        still = []
        for ev, t_ms, fut in self._pending:
            if not fut.done():
                still.append((ev, t_ms, fut))
                continue
            res = self._event_result(fut)
            cmd, params = event_command(ev)
            if res.accepted:
                self._report(ScenarioEventSent(f"{ev.kind} at {ev.at_s:g} s sent", event=ev.kind, at_s=ev.at_s,
                                               time_boot_ms=t_ms, command=cmd, params=params,
                                               result=getattr(res, "result", None), accepted=True))
            else:
                self._report(CommandFailed(f"{ev.kind} at {ev.at_s:g} s: {res.describe()}", command=cmd,
                                           result=getattr(res, "result", None), event=ev.kind, at_s=ev.at_s))
        self._pending = still

    def _start_disarm(self, t_ms: int) -> None:
        self._state = FlightState.DISARMING
        self._disarm_future = self._arm(False)
        if self.lockstep:
            self._wait(self._disarm_future)
        self._check_disarm(t_ms)

    def _check_disarm(self, t_ms: int) -> None:
        self._check_pending()
        fut = self._disarm_future
        if fut is None or not fut.done():
            return
        for _, _, f in self._pending:
            self._wait(f)
        self._check_pending()
        res = self._result(fut)
        if not res.accepted:
            self._report(CommandFailed(f"disarm: {res.describe()}", command=mav.MAV_CMD_COMPONENT_ARM_DISARM,
                                       result=res.result))
        else:
            vt = t_ms if self.lockstep else self._vehicle_time_now()
            self._report(Disarmed("disarmed", time_boot_ms=vt, gcs_time_boot_ms=t_ms))
        if self._abort:
            self._finish(FlightState.FAILED, t_ms, self._abort)
        else:
            self._finish(FlightState.DONE, t_ms, None)

    def _finish(self, state: FlightState, t_ms: int, error: str | None) -> None:
        self._error = error
        self._state = state
        text = f"scenario {self.scenario.name} " + ("ended" if state is FlightState.DONE else f"failed: {error}")
        self._report(ScenarioEnded(text, scenario=self.scenario.name, ok=state is FlightState.DONE, time_boot_ms=t_ms,
                                   arm_time_boot_ms=self._arm_vehicle_ms or 0, scenario_time_s=self._tick * 1e-3,
                                   error=error))
        self._done.set()

    def _wait(self, fut: Future[Any]) -> None:
        try:
            fut.result(self._command_wait_s)
        except TimeoutError:
            return

    @staticmethod
    def _event_result(fut: Future[Any]) -> Any:
        """An event's answer: a CommandResult or a ParamSetResult (both have accepted, describe())."""
        try:
            return fut.result(0)
        except TimeoutError:
            return CommandResult(0, None, 0, timed_out=True)
        except Exception as exc:  # noqa: BLE001 - a chain that could not be sent: reported as its failure
            return _Refused(str(exc))

    @staticmethod
    def _result(fut: Future[CommandResult]) -> CommandResult:
        try:
            return fut.result(0)
        except TimeoutError:
            return CommandResult(0, None, 0, timed_out=True)
