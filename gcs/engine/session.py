"""The ground station's engine: one link, one setpoint streamer, a recording, flights.

`GcsSession` composes the link client (gcs.link), the parameter cache, the command
manager, the setpoint streamer (gcs.engine.streamer, real time or lockstep), the recorder
(gcs.recorder) and the scenario player (gcs.engine.player). The headless commands (gcs.cli)
and the TUI sit on exactly this API. Nothing here blocks its caller except the methods
documented as blocking (`wait_vehicle`, `fetch_params`, `wait_flight`); everything else
returns at once, with a `concurrent.futures.Future` where an answer comes later.

Events are the typed dataclasses of gcs.events (one per kind: `VehicleFound`,
`LinkLost`, `FailsafeChanged` (from the vehicle's HEARTBEAT fields), `StatusText`,
`Armed`, `ScenarioStarted`, `ParamChanged` (a user's accepted PARAM_SET), `ParamRefused`,
`ManualCommand` (a simulation command sent by hand), `RecorderError`, ...). Each is written
to the recording's /gcs/events as it happens (`recorder.record_event(event, log_time_ns)`)
and delivered to subscribers on the session's own dispatcher thread, never on the link's
or the streamer's threads, so a slow subscriber cannot delay a setpoint. A Textual app
subscribes with a callback that calls `app.call_from_thread(...)`, or polls `events()`
(a queue), and polls `health()` for the link's figures (`health().link.failsafe_causes`).
"""

from __future__ import annotations

import datetime as dt
import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mav

from gcs import __version__
from gcs.commands import CommandResult, ensure_disarmed, run_actions
from gcs.engine.event_words import event_words
from gcs.engine.player import FlightInfo, FlightProgress, FlightState, ScenarioPlayer
from gcs.engine.streamer import (
    DEFAULT_LOCKSTEP_WINDOW,
    LockstepFault,
    LockstepStreamer,
    ManualSource,
    RealtimeStreamer,
    StreamerStats,
    nominal_thrust_norm,
)
from gcs.events import GcsEventBase, LinkFault, ManualCommand, ParamChanged, ParamRefused, RecorderError, VehicleLost
from gcs.link import DEFAULT_CONNECTION, LinkClient, LinkHealth
from gcs.params_cache import ParamSetResult
from protocol.scenario import Event, Scenario
from protocol.vehicle_state import MODE_OFFBOARD
from runtime.realtime_policy import RealtimePolicy

log = logging.getLogger(__name__)

#: MAV_CMD_DO_SET_MODE OFFBOARD in PX4's custom-mode layout (protocol.vehicle_state)
SET_MODE_OFFBOARD = (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(MODE_OFFBOARD))


#: between two arming tries of a real-time flight: how long the disarm is retried (s) before the tries end
RETRY_DISARM_S = 2.0


def offboard_then_arm(link, timeout_s: float, retries: int) -> Future:
    """DO_SET_MODE OFFBOARD, then ARM once it is accepted: Future[CommandResult] (the mode's if refused)."""
    out: Future = Future()

    def armed(f: Future) -> None:
        try:
            out.set_result(f.result())
        except Exception as exc:  # noqa: BLE001 - handed on to the caller's Future
            out.set_exception(exc)

    def moded(f: Future) -> None:
        try:
            res = f.result()
        except Exception as exc:  # noqa: BLE001 - handed on to the caller's Future
            out.set_exception(exc)
            return
        if not res.accepted:
            out.set_result(res)
            return
        link.arm(True, timeout_s, retries).add_done_callback(armed)

    link.command(mav.MAV_CMD_DO_SET_MODE, SET_MODE_OFFBOARD, timeout_s, retries).add_done_callback(moded)
    return out


@dataclass(frozen=True, slots=True)
class SessionConfig:
    """How to reach the vehicle and how to stream.

    connection: pymavlink connection string. lockstep: the vehicle runs lockstep (the
    streamer's virtual clock). signing_key: 32 bytes or None. link_timeout_s: silence
    that declares the link lost. lockstep_ack_timeout_s: wait for SYSTEM_TIME before a
    link fault. flight_real_time_factor: lockstep flights as fast as possible (None) or
    paced; manual_real_time_factor: manual streaming in lockstep (1.0 = real time).
    command_timeout_s/retries: COMMAND_LONG (lockstep flights wait longer since the
    vehicle clock stands still). realtime: what the session may change in its process
    while it streams in real time (runtime.realtime_policy.RealtimePolicy: the GIL switch
    interval, SCHED_FIFO for the streamer's thread and for the threads of the process),
    applied at start and undone at close; never in lockstep. None (the default): the
    session changes nothing of the process; the entry points that own their process
    (`gcs fly`, the TUI's engine child) pass `RealtimePolicy.ground_station()`. On the
    2-core machine under other load the streamer's SCHED_FIFO took the setpoint
    inter-arrival p99 from 5.6-6.3 ms to 5.1 ms (benchmarks/bench_link.py); it sleeps
    4.8 ms of every 5, so it cannot starve anything.
    target_system: the system id followed on a link that several vehicles share.
    lockstep_window: lockstep setpoints sent before their acknowledgement (gcs.engine.streamer; 1 is
    stop-and-wait). In lockstep no deadline is kept, and the switch interval stays as it is
    (measured on paper-2, window 256: GCS CPU 1.1-1.3 s at Python's 5 ms instead of 1.3-1.7 s
    at 100 us, docs/architecture.md "Lockstep through the GCS").
    """

    connection: str = DEFAULT_CONNECTION
    lockstep: bool = False
    signing_key: bytes | None = None
    link_timeout_s: float = 1.0
    lockstep_ack_timeout_s: float = 1.0
    flight_real_time_factor: float | None = None
    manual_real_time_factor: float | None = 1.0
    command_timeout_s: float = 0.1
    command_retries: int = 3
    lockstep_command_timeout_s: float = 0.5
    timesync_period_s: float = 1.0
    #: the vehicle's system id (--target-system): frames of other systems are counted and ignored
    target_system: int = 1
    lockstep_window: int = DEFAULT_LOCKSTEP_WINDOW
    #: the entry point's real-time policy (see above; None: nothing of the process is changed).
    #: Its thread_fifo_priority raises every thread of the process once it streams in real time
    #: (the thread holding the streamer's GIL is then not preempted by ordinary processes): for a
    #: process of its own (headless `gcs fly`, the TUI's engine child), after any SITL child started.
    realtime: RealtimePolicy | None = None


_DONE_STATES = (FlightState.DONE, FlightState.FAILED)


@dataclass(frozen=True, slots=True)
class SessionHealth:
    """Everything a status bar needs, in one snapshot."""

    lockstep: bool
    link: LinkHealth
    streamer: StreamerStats
    recorder: dict | None
    recording_path: str | None
    flight: FlightProgress | None
    params_known: int
    params_expected: int | None


class GcsSession:
    """The engine (see the module docstring). Use as a context manager or start()/close().

    recorder_factory(path, metadata, on_error) -> recorder: how recordings are created
    (default gcs.recorder.Recorder). wall_clock_ns / mono_clock_ns: injected clocks.
    """

    def __init__(self, config: SessionConfig = SessionConfig(), *,
                 recorder_factory: Callable[..., Any] | None = None,
                 wall_clock_ns: Callable[[], int] = time.time_ns,
                 mono_clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.config = config
        self._wall = wall_clock_ns
        self._mono = mono_clock_ns
        self._recorder_factory = recorder_factory
        self.boot_ns = mono_clock_ns()  # the GCS clock's zero: time_boot_ms of real-time setpoints
        self.link = LinkClient(config.connection, signing_key=config.signing_key, link_timeout_s=config.link_timeout_s,
                               timesync_period_s=config.timesync_period_s, target_system=config.target_system,
                               wall_clock_ns=wall_clock_ns, mono_clock_ns=mono_clock_ns)
        self._recorder = None
        self._recording_path: Path | None = None
        self._subscribers: list[Callable[[GcsEventBase], None]] = []
        self._msg_subscribers: list[Callable[[Any, int], None]] = []
        self._queues: list[queue.Queue] = []
        self._dispatch_q: queue.SimpleQueue = queue.SimpleQueue()
        self._dispatcher: threading.Thread | None = None
        self._manual = ManualSource(self.thrust_norm())
        self._player: ScenarioPlayer | None = None
        self._vehicle_lost: ScenarioPlayer | None = None  #: the flight whose vehicle was lost (check_vehicle)
        self._policy_applied = False
        self._started = False
        self._threads_raised = False
        self.fifo_threads: list[int] = []  #: thread ids put under SCHED_FIFO (the policy's thread_fifo_priority)
        self.streamer: LockstepStreamer | RealtimeStreamer
        if config.lockstep:
            self.streamer = LockstepStreamer(self.link.send, self.link.wait_vehicle_time, start_ms=self._vehicle_ms,
                                             ack_timeout_s=config.lockstep_ack_timeout_s, on_fault=self._on_fault,
                                             window=config.lockstep_window, target=self.link.target,
                                             clock_ns=mono_clock_ns)
        else:
            self.streamer = RealtimeStreamer(self.link.send, boot_ns=self.boot_ns, target=self.link.target,
                                             clock_ns=mono_clock_ns, yield_slots=self.link.yield_slots)
        if not config.lockstep and config.realtime is not None:  # lockstep waits on acknowledgements: no deadlines
            self.streamer.fifo_priority = config.realtime.streamer_fifo_priority
        self.link.add_listener(self._on_link_event)
        self.link.add_message_listener(self._on_message)

    # --- life cycle ------------------------------------------------------------------------

    def start(self) -> GcsSession:
        """Open the link (gcs.link.LinkConfigError if the connection cannot be opened)."""
        cfg = self.config
        if cfg.realtime is not None and not cfg.lockstep:
            cfg.realtime.apply()
            self._policy_applied = True
        self._dispatcher = threading.Thread(target=self._dispatch_loop, name="gcs-events", daemon=True)
        self._dispatcher.start()
        try:
            self.link.start()
        except BaseException:
            self.close()
            raise
        self._started = True
        return self

    def close(self) -> None:
        """Stop streaming (aborting a flight), close the link, then the recording."""
        if self._player is not None and self._player.state not in _DONE_STATES:
            self._player.abort("session closed")
            self.streamer.wait_done(2.0)
        self.streamer.stop()
        if self._started:
            self.link.close()
        self.stop_recording()
        self._dispatch_q.put(None)
        if self._dispatcher is not None:
            self._dispatcher.join(2.0)
        if self._policy_applied and self.config.realtime is not None:
            self.config.realtime.undo()
            self._policy_applied = False
        self.fifo_threads = []
        self._threads_raised = False
        self._started = False

    def __enter__(self) -> GcsSession:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- events ----------------------------------------------------------------------------

    def subscribe(self, callback: Callable[[GcsEventBase], None]) -> Callable[[], None]:
        """callback(event) on the dispatcher thread for every event (a gcs.events dataclass);
        returns an unsubscribe function."""
        self._subscribers.append(callback)
        return lambda: self._subscribers.remove(callback) if callback in self._subscribers else None

    def subscribe_messages(self, callback: Callable[[Any, int], None]) -> Callable[[], None]:
        """callback(msg, rx_wall_ns) on the dispatcher thread for every received frame."""
        self._msg_subscribers.append(callback)
        return lambda: self._msg_subscribers.remove(callback) if callback in self._msg_subscribers else None

    def events(self, maxsize: int = 10_000) -> queue.Queue:
        """A queue that receives every event (gcs.events dataclasses) from now on (oldest dropped when full)."""
        q: queue.Queue = queue.Queue(maxsize)
        self._queues.append(q)
        return q

    def record_event(self, event: GcsEventBase) -> None:
        """Write an event to /gcs/events and deliver it to subscribers (any thread, non-blocking)."""
        if not isinstance(event, GcsEventBase):
            raise TypeError(f"record_event takes a gcs.events event, got {type(event).__name__}")
        rec = self._recorder
        if rec is not None:
            rec.record_event(event, log_time_ns=self._wall())
        self._dispatch_q.put(("event", event))

    def _on_link_event(self, ev: GcsEventBase) -> None:
        self.record_event(ev)

    def _on_fault(self, fault: LockstepFault) -> None:
        self.record_event(LinkFault(fault.text))

    def _on_message(self, msg: Any, wall_ns: int) -> None:
        if self._msg_subscribers:
            self._dispatch_q.put(("msg", msg, wall_ns))

    def _dispatch_loop(self) -> None:
        while True:
            item = self._dispatch_q.get()
            if item is None:
                return
            if item[0] == "event":
                ev = item[1]
                for q in list(self._queues):
                    try:
                        q.put_nowait(ev)
                    except queue.Full:
                        try:
                            q.get_nowait()
                            q.put_nowait(ev)
                        except (queue.Empty, queue.Full):
                            pass
                targets: list[Callable[..., None]] = list(self._subscribers)
                args: tuple[Any, ...] = (ev,)
            else:
                targets = list(self._msg_subscribers)
                args = (item[1], item[2])
            for cb in targets:
                try:
                    cb(*args)
                except Exception:  # a subscriber's fault must not stop the dispatcher
                    log.exception("event subscriber failed")

    # --- recording -------------------------------------------------------------------------

    def default_metadata(self) -> dict:
        return {"version": __version__, "tool": "rdcdrc gcs", "connection": self.config.connection,
                "target_system": self.config.target_system, "lockstep": self.config.lockstep,
                "signing": self.config.signing_key is not None,
                "started_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")}

    def start_recording(self, path: str | Path, metadata: dict | None = None):
        """Record every frame and event from now on into a new MCAP file at `path` (its folder
        is created). A recording already running is closed first. Returns the recorder.
        A write failure is reported as a `recorder_error` event; the session goes on."""
        self.stop_recording()
        p = Path(path)
        meta = {**self.default_metadata(), **(metadata or {})}
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            self.record_event(RecorderError(f"recording {p}: cannot create the folder: {exc.strerror}", path=str(p)))
        factory = self._recorder_factory
        if factory is None:
            from gcs.recorder import LOCKSTEP_SLICE, SLICE, Recorder

            slice_len = LOCKSTEP_SLICE if self.config.lockstep else SLICE

            def factory(path_, metadata_, on_error):
                return Recorder(path_, metadata_, clock=self._wall, on_error=on_error, slice_len=slice_len)

        rec = factory(p, meta, lambda text: self.record_event(RecorderError(text, path=str(p))))
        self._recorder = rec
        self._recording_path = p
        self.link.set_recorder(rec)
        err = getattr(rec, "error", None)
        if err:
            self.record_event(RecorderError(err, path=str(p)))
        return rec

    def update_metadata(self, metadata: dict) -> None:
        rec = self._recorder
        if rec is not None:
            rec.update_metadata(metadata)

    def stop_recording(self) -> dict | None:
        """Close the recording (summary and footer written); returns its final stats. The link's
        counts of what was not the vehicle's good frames (gcs.link.LinkCounters) are written first,
        as the metadata key `link_counters` (with `link_other_systems`, the other systems heard)."""
        rec, self._recorder = self._recorder, None
        self.link.set_recorder(None)
        if rec is None:
            return None
        health = self.link.health()
        rec.update_metadata({"link_counters": health.counters.as_dict(),
                             "link_other_systems": {str(s): name for s, name in health.other_systems}})
        rec.close()
        return rec.stats()

    @property
    def recorder(self):
        return self._recorder

    @property
    def recording_path(self) -> Path | None:
        return self._recording_path

    # --- vehicle ---------------------------------------------------------------------------

    def wait_vehicle(self, timeout_s: float) -> bool:
        """Blocking: until a vehicle's HEARTBEAT has arrived."""
        return self.link.wait_vehicle(timeout_s)

    def fetch_params_async(self) -> Future:
        """Future[dict[str, float]] of the whole table (gcs.params_cache.ParamFetchError if incomplete)."""
        return self.link.params.fetch_all()

    def fetch_params(self, timeout_s: float = 15.0) -> dict[str, float]:
        """Blocking: the whole parameter table."""
        return self.fetch_params_async().result(timeout_s)

    def params(self) -> dict[str, float]:
        """The cached parameter values (non-blocking)."""
        return self.link.params.values()

    def set_param(self, name: str, value: float) -> Future:
        """PARAM_SET; Future[ParamSetResult]. The answer is also an event: `ParamChanged` when
        the vehicle accepted it, `ParamRefused` (with its reason) when it did not."""
        fut = self.link.params.set(name, value)

        def done(f: Future) -> None:
            res: ParamSetResult = f.result()
            if not res.accepted:
                self.record_event(ParamRefused(res.describe(), name=name, requested=float(value), value=res.value,
                                               reason=res.reason, timed_out=res.timed_out))
            else:
                self.record_event(ParamChanged(res.describe(), name=name,
                                               value=float(res.value if res.value is not None else value)))
                self._manual.set_thrust(self.thrust_norm())

        fut.add_done_callback(done)
        return fut

    def _command_timing(self) -> tuple[float, int]:
        if self.config.lockstep:
            return self.config.lockstep_command_timeout_s, self.config.command_retries
        return self.config.command_timeout_s, self.config.command_retries

    def arm(self, arm: bool = True) -> Future:
        """Arm (or disarm); Future[CommandResult]. The standard flow (docs/link.md, "Flight modes"):
        while this session streams setpoints, MAV_CMD_DO_SET_MODE OFFBOARD first, then ARM (the
        Future: the mode's result if it was refused, else the ARM's); without a stream, ARM alone
        (the vehicle arms holding level, STABILIZED)."""
        timeout, retries = self._command_timing()
        if arm and self.streaming:
            return offboard_then_arm(self.link, timeout, retries)
        return self.link.arm(arm, timeout, retries)

    def arm_offboard(self) -> Future:
        """DO_SET_MODE OFFBOARD then ARM, whether or not this session streams now (a caller that
        streamed setpoints just before); Future[CommandResult]."""
        timeout, retries = self._command_timing()
        return offboard_then_arm(self.link, timeout, retries)

    def disarm(self) -> Future:
        return self.arm(False)

    def command(self, command: int, params=(), text: str = "") -> Future:
        """A COMMAND_LONG sent by hand (a simulation command: load, gust, clear, reset...);
        Future[CommandResult]. Its answer is recorded as a `ManualCommand` event (text: what
        it was, for people; default the command id)."""
        timeout, retries = self._command_timing()
        p = tuple(float(x) for x in params)
        sent_ms = self._vehicle_ms_now()
        fut = self.link.command(command, p, timeout, retries)
        label = text or f"command {int(command)}"

        def done(f: Future) -> None:
            res: CommandResult = f.result()
            # with words given (send_event: "load 0.1 kg at (0, 0.1) m for 10 s"), an accepted answer is
            # "accepted", not the raw MAVLink names (a clear travels as the load's own command)
            answer = "accepted" if text and res.accepted else res.describe()
            self.record_event(ManualCommand(f"{label}: {answer}", command=int(command), params=p,
                                            accepted=res.accepted, time_boot_ms=sent_ms))

        fut.add_done_callback(done)
        return fut

    def send_event(self, event: Event) -> Future:
        """A scenario event now, by hand: its actions (protocol.scenario), one after the other
        (gcs.commands.run_actions): a disturbance's simulation command, a failure's PARAM_SET
        SYS_FAILURE_EN = 1 then MAV_CMD_INJECT_FAILURE, a link event's PARAM_SETs."""
        label = event_words(event)  # gcs.engine.event_words: what it does, never the raw command
        return run_actions(event.actions(), lambda cmd, params: self.command(cmd, params, text=label),
                           self.set_param)

    def _vehicle_ms_now(self) -> int | None:
        if self.config.lockstep:
            t = self._vehicle_ms()
            return t if t or self.link.vehicle_time_ms() is not None else None
        return self.link.estimate_vehicle_time_ms()

    def thrust_norm(self) -> float:
        """The normalised thrust to stream: SIM_MASS * SIM_THRUST_ACC / max total thrust, from the
        vehicle's parameters where known (the table's defaults otherwise)."""
        return nominal_thrust_norm(self.link.params.values())

    def latest(self, name: str | None = None):
        """The latest received message of a type ('ATTITUDE', 'DEBUG_VECT[FC]'...) or all of them."""
        return self.link.latest(name)

    def statustexts(self) -> list[tuple[int, int, str]]:
        return self.link.statustexts()

    # --- streaming -------------------------------------------------------------------------

    def start_manual(self, roll_rad: float = 0.0, pitch_rad: float = 0.0, yaw_rad: float = 0.0) -> None:
        """Stream the user's reference (set it with set_manual_reference) from now on."""
        self._manual.set_reference(roll_rad, pitch_rad, yaw_rad)
        self._manual.set_thrust(self.thrust_norm())
        if isinstance(self.streamer, LockstepStreamer):
            self.streamer.real_time_factor = self.config.manual_real_time_factor
        self.streamer.set_source(self._manual)
        self.streamer.start()
        self._raise_threads()

    def start_stream(self, source, real_time_factor: float | None = None) -> None:
        """Stream from any gcs.engine.streamer.SetpointSource (a script: gcs.engine.streamer.FunctionSource) from
        now on; the stream ends when the source returns None. real_time_factor: lockstep pacing."""
        if isinstance(self.streamer, LockstepStreamer):
            self.streamer.real_time_factor = real_time_factor
        self.streamer.set_source(source)
        self.streamer.start()
        self._raise_threads()

    def set_manual_reference(self, roll_rad: float, pitch_rad: float, yaw_rad: float) -> None:
        """The user's reference (rad); thread-safe, takes effect at the next setpoint."""
        self._manual.set_reference(roll_rad, pitch_rad, yaw_rad)

    def stop_streaming(self) -> None:
        """Stop sending setpoints (the vehicle's failsafe levels the reference after 0.5 s)."""
        self.streamer.stop()

    @property
    def streaming(self) -> bool:
        return self.streamer.running

    # --- flights ---------------------------------------------------------------------------

    def _make_sure_disarmed_async(self) -> Future:
        """gcs.commands.ensure_disarmed on a thread of its own: Future[DisarmCheck] (the player's
        check between two arming tries; it never blocks the streamer). The try's DO_SET_MODE still
        retried is dropped first, so its late answer cannot send an ARM of the old try."""
        out: Future = Future()
        link = self.link

        def run() -> None:
            try:
                link.commands.cancel(mav.MAV_CMD_DO_SET_MODE, "superseded by the next arming try")
                out.set_result(ensure_disarmed(link, total_s=RETRY_DISARM_S))
            except Exception as exc:  # noqa: BLE001 - handed on to the player
                out.set_exception(exc)

        threading.Thread(target=run, name="gcs-make-sure-disarmed", daemon=True).start()
        return out

    def fly(self, scenario: Scenario, info: FlightInfo | None = None) -> ScenarioPlayer:
        """Start flying `scenario` (non-blocking): pre-arm stream, arm, play, disarm, stop.
        Returns the player (progress(), wait(), abort()). info: what the ScenarioStarted
        event says of the flight (controller, preset, seed, the scenario file's text)."""
        if self._player is not None and self._player.state not in _DONE_STATES:
            raise RuntimeError("a flight is already in progress")
        lockstep = self.config.lockstep
        timeout, retries = self._command_timing()
        wait_s = (timeout * (retries + 1) + 1.0) if lockstep else 3.0
        player = ScenarioPlayer(
            scenario, thrust_norm=self.thrust_norm(), lockstep=lockstep,
            arm=lambda on: (offboard_then_arm(self.link, timeout, retries) if on
                            else self.link.arm(on, timeout, retries)),
            command=lambda cmd, params: self.link.command(cmd, params, timeout, retries),
            param_set=self.set_param,
            report=self.record_event,
            vehicle_time_now=self.link.estimate_vehicle_time_ms,
            armed_now=self.link.vehicle_armed,
            make_sure_disarmed=None if lockstep else self._make_sure_disarmed_async,
            info=info, command_wait_s=wait_s)
        self._player = player
        if isinstance(self.streamer, LockstepStreamer):
            self.streamer.real_time_factor = self.config.flight_real_time_factor
        if self.streamer.running:
            self.streamer.set_source(player)
        else:
            self.streamer.set_source(player)
            self.streamer.start()
            self._raise_threads()
        return player

    def _raise_threads(self) -> None:
        """The policy's thread_fifo_priority (SessionConfig.realtime): once, at the first real-time stream,
        every thread of the process (the entry point that passed the policy owns it)."""
        policy = self.config.realtime
        if policy is None or not self._policy_applied or self._threads_raised:
            return
        self._threads_raised = True
        self.fifo_threads = policy.raise_threads()

    def wait_flight(self, timeout_s: float | None = None) -> FlightProgress | None:
        """Blocking: until the current flight is over and the stream has stopped."""
        player = self._player
        if player is None:
            return None
        if not player.wait(timeout_s):
            return player.progress()
        self.streamer.wait_done(5.0)
        return player.progress()

    @property
    def player(self) -> ScenarioPlayer | None:
        return self._player

    def check_vehicle(self, timeout_s: float, process_gone: str | None = None) -> str | None:
        """During a flight: whether the vehicle stopped answering, i.e. its process is gone
        (`process_gone`: why, e.g. an embedded SITL's exit_reason()) or no frame came from it for
        `timeout_s`. If so (once a flight), the VehicleLost event is recorded and the flight ended
        there (a disarm is tried; its scenario_end says not ok); returns why, else None."""
        player = self._player
        if player is None or player.state in _DONE_STATES or self._vehicle_lost is player:
            return None
        age_s = self.link.last_rx_age_s()
        if process_gone is not None:
            reason = f"the vehicle's process {process_gone}"
        elif age_s is not None and age_s >= timeout_s:
            reason = f"no frame from the vehicle for {age_s:.1f} s"
        else:
            return None
        self._vehicle_lost = player
        self.record_event(VehicleLost(f"the vehicle stopped answering: {reason}", silence_s=float(age_s or 0.0),
                                      reason=reason))
        player.abort(f"the vehicle stopped answering: {reason}")
        if self.config.lockstep:  # no step can be acknowledged any more: no disarm either
            self.streamer.stop()
            player.fail_now(f"the vehicle stopped answering: {reason}")
        return reason

    def _vehicle_ms(self) -> int:
        known = [t for t in (self.link.acked_time_ms(), self.link.vehicle_time_ms()) if t is not None]
        return max(known) if known else 0

    # --- health ----------------------------------------------------------------------------

    def health(self) -> SessionHealth:
        rec = self._recorder
        player = self._player
        return SessionHealth(
            lockstep=self.config.lockstep,
            link=self.link.health(),
            streamer=self.streamer.stats(),
            recorder=rec.stats() if rec is not None else None,
            recording_path=str(self._recording_path) if self._recording_path is not None else None,
            flight=player.progress() if player is not None else None,
            params_known=len(self.link.params.values()),
            params_expected=self.link.params.expected_count,
        )
