"""The live engine on threads of this process: gcs.engine.session.GcsSession behind `UiEngine`.

Threads:
- its own "tui-engine" thread starts the embedded SITL (when no connection is given;
  its onboard log goes to `sitl_log_dir`, the log folder as `gcs fly`'s does), the
  session, waits for the vehicle (for ever: the link keeps trying, the status bar shows
  the link's own words, and after `vehicle_timeout_s` the log pane says what is wrong),
  fetches the parameters, starts the level manual stream, then serves the UI: every
  ~33 ms, in a slot after a setpoint went out (engine.slots), it decodes the telemetry
  frames received since (gcs.engine.telemetry, the same decoder replay uses) and posts
  them as one TelemetryBatch, at 5 Hz the status (engine.stats). It lives as long as
  the engine: the embedded SITL's PR_SET_PDEATHSIG fires when the thread that started
  the child exits.
- the link's receive thread only queues the frames the UI wants (no hand-over per frame
  to another thread, each a GIL switch in the streamer's way).
- the link's send listener feeds flight_table.SentSetpoints: it keeps the
  SET_ATTITUDE_TARGET frames sent, so a finished scenario is scored against the setpoints
  the vehicle flew, as its recording would be (gcs.flights), recording or not.
- the session's dispatcher thread delivers the typed events of gcs.events: `Armed` moves
  the plots' x axis origin (PlotOrigin), a `ManualCommand` or `ParamChanged` between a
  scenario's start and end marks its result as changed by hand (ScenarioResult.manual).
- Future callbacks (commands, PARAM_SET) run where the future resolves.
"""

from __future__ import annotations

import datetime as dt
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import Any

from gcs.engine.flight_table import FlightCollector, FlightWindow, SentSetpoints, flight_metrics_of
from gcs.engine.interface import DISTURBANCES, AttachedFrontEnd, FrontEndFactory, UiEngine
from gcs.engine.messages import (
    CommandDone,
    LinkNotice,
    ParamOutcome,
    ParamSetDone,
    ParamValue,
    PlotOrigin,
    ScenarioFinished,
    ScenarioResult,
    StatusSnapshot,
    StatusUpdate,
    TelemetryBatch,
    VehicleText,
)
from gcs.engine.rules import CommandAnswer, answered, command_answer, not_connected, scenario_refusal
from gcs.engine.scenario_files import ScenarioFolders, ScenarioRefused, open_scenario
from gcs.engine.slots import MAX_SKIPPED, CollectorSlots, Grid, SlotClock
from gcs.engine.stats import STALE_S, EngineCounters, flight_active, recorder_figure, status_snapshot
from gcs.engine.telemetry import TELEMETRY_MESSAGES, Sample, decode_message
from gcs.events import (
    Armed,
    CommandFailed,
    Disarmed,
    FailsafeChanged,
    GcsEventBase,
    LinkFault,
    LinkLost,
    LinkRegained,
    ManualCommand,
    ParamChanged,
    RecorderError,
    ScenarioEnded,
    ScenarioEventSent,
    ScenarioStarted,
    StatusText,
    VehicleFound,
    VehicleLost,
)
from gcs.flights import flight_faults
from logio.writer import default_log_path
from protocol.controllers import ControllerError, controller
from protocol.params import PRESET_NAMES, controller_index, preset_index
from protocol.params import default as param_default
from protocol.results import Fault
from protocol.scenario import Scenario, ScenarioError
from runtime.realtime_policy import RealtimePolicy

log = logging.getLogger(__name__)

#: frames the UI wants from the link: the telemetry, and PARAM_VALUE
UI_FRAMES = frozenset(TELEMETRY_MESSAGES) | {"PARAM_VALUE"}

#: the log pane's level of each event class shown there (the others are answered by their own message)
SHOWN_EVENTS: dict[type[GcsEventBase], str] = {
    LinkLost: "error", LinkRegained: "info", VehicleFound: "info", LinkFault: "warning",
    CommandFailed: "warning", RecorderError: "error", Armed: "info", Disarmed: "info",
    ScenarioStarted: "info", ScenarioEventSent: "info", ScenarioEnded: "info", FailsafeChanged: "warning",
    VehicleLost: "error",
}


def no_vehicle_text(link_words: str, connected_by_hand: bool) -> str:
    """The log pane's words when no vehicle answered for a while (the link keeps listening)."""
    hint = ("is the SITL running and listening there? (`python -m sitl`, or `gcs` without --connect "
            "starts one)" if connected_by_hand else "the local SITL started but does not answer")
    return f"no vehicle yet: {link_words or 'no HEARTBEAT'}; {hint}; still trying"


class LocalEngine(UiEngine):
    """The live engine behind the TUI (see the module docstring).

    connection: pymavlink string of a running SITL, or None to start a local SITL child
    (gcs.embedded.EmbeddedSitl, lockstep if `lockstep`). log_dir: folder of the
    recordings. sitl_log_dir: folder of that SITL's onboard log (None: none). record:
    start recording at once. vehicle_timeout_s: the wait after which "no vehicle yet" is
    said in the log pane (the link keeps waiting). session_config: extra SessionConfig
    fields (tests). stale_s: silence after which the link is shown lost. manage_gc: run
    the garbage collector from the slots (the engine's own process only). realtime: the entry
    point's real-time policy (runtime.realtime_policy.RealtimePolicy; None: the process is left
    as it is), which the session applies while it streams in real time: SCHED_FIFO for every
    thread of the process only in the engine's own process. scenario_dirs: the folders scenario files may be
    started from, besides the shipped scenarios (None: scenarios/ of the current directory).
    """

    def __init__(self, *, connection: str | None = None, lockstep: bool = False, signing_key_path: str | None = None,
                 log_dir: str | Path = "logs", record: bool = False, vehicle_timeout_s: float = 15.0,
                 sitl_log_dir: str | Path | None = None, sitl_args: tuple[str, ...] = (),
                 session_config: dict | None = None,
                 stale_s: float = STALE_S, status_hz: float = 5.0, telemetry_hz: float = 30.0,
                 manage_gc: bool = False, front_ends: tuple[tuple[str, FrontEndFactory], ...] = (),
                 realtime: RealtimePolicy | None = None, scenario_dirs: tuple[str, ...] | None = None) -> None:
        super().__init__()
        #: where scenario files may be read from (gcs --scenario-dir; gcs.engine.scenario_files)
        self.scenario_folders = ScenarioFolders.of(scenario_dirs)
        self.scenario_dirs = self.scenario_folders.shown  #: as named (the TUI's picker lists them)
        self.connection = connection or ""
        self.lockstep = lockstep
        self.signing_key_path = signing_key_path
        self.log_dir = Path(log_dir)
        self.record_at_start = record
        self.vehicle_timeout_s = vehicle_timeout_s
        self.sitl_log_dir = Path(sitl_log_dir) if sitl_log_dir is not None else None
        self.sitl_args = tuple(sitl_args)
        self.session_config = dict(session_config or {})
        self.stale_s = stale_s
        self.status_period_s = 1.0 / status_hz
        self.telemetry_period_s = 1.0 / telemetry_hz
        self.manage_gc = manage_gc
        #: the entry point's real-time policy, handed to the session (None: nothing of the process changes)
        self.realtime = realtime
        #: (label, factory) of the front ends served beside the link (the CLI passes Foxglove's,
        #: gcs.foxglove.live.EngineFrontEnd); each factory is called with the session and this engine
        self.front_ends = tuple(front_ends)
        self.bridge: Any = None  #: the first front end attached (Foxglove's bridge), None without one
        self._attached: list[AttachedFrontEnd] = []
        self.collector = CollectorSlots()
        self.slots = SlotClock(self._realtime_grid)
        self.counters = EngineCounters()
        # (type, frame) from the link's receive thread, drained by "tui-engine" (bounded: ~2 min of
        # telemetry, should that thread not serve, the start having failed)
        self._frames: deque = deque(maxlen=20000)
        self._frames_on = False
        self._drain_lock = threading.Lock()
        self.session: Any = None
        self.sitl: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self.start_error = ""
        self._reference_deg = (0.0, 0.0, 0.0)
        self._unsubs: list[Callable[[], None]] = []
        self._scenario: Scenario | None = None
        self._flight = FlightCollector()
        # every SET_ATTITUDE_TARGET sent (the reference the vehicle flew), from the link's send listener
        self._sent = SentSetpoints()
        self._started: ScenarioStarted | None = None
        self._by_hand: list[str] = []  # what was added by hand during the scenario in flight
        self._by_hand_on = False  # from the scenario's start (run_scenario) to its end
        #: the events of the scenario in flight (wall ns, event), for its faults (gcs.flights.event_faults)
        self._flight_events: list[tuple[int, GcsEventBase]] = []

    # --- life cycle ------------------------------------------------------------------------

    @property
    def ready(self) -> bool:
        return self._ready.is_set()

    def start(self) -> None:
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="tui-engine", daemon=True)
        self._thread.start()

    def wait_ready(self, timeout_s: float) -> bool:
        return self._ready.wait(timeout_s)

    def close(self) -> None:
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(10.0)

    def _run(self) -> None:
        try:
            self._start_engine()
        except Exception as exc:  # shown in the UI, never a traceback
            log.debug("engine start failed", exc_info=True)
            self.start_error = str(exc)
            self.post(LinkNotice(f"cannot start the ground station's link: {exc}", "error", "start"))
            self._ready.set()
            self._post_status()
            self._stop.wait()
        else:
            self._ready.set()
            self._serve()
        finally:
            self._shutdown()

    def _serve(self) -> None:
        """The "tui-engine" thread once connected: every telemetry period decode the frames received
        since the last slot and post them, every status period the status, and the collector's work
        when it is ours; each in a slot after a setpoint went out (engine.slots)."""
        next_status = time.monotonic_ns()
        status_ns = int(self.status_period_s * 1e9)
        period_ns = int(self.telemetry_period_s * 1e9)
        target = self.slots.slot_after(time.monotonic_ns() + period_ns)
        skipped = 0
        while True:
            if self._stop.wait(max(0.0, (target - time.monotonic_ns()) / 1e9)):
                return
            if not self.slots.in_slot(time.monotonic_ns()) and skipped < MAX_SKIPPED:
                # woke too late in the period (a busy CPU): the streamer is about to wake
                skipped += 1
                target = self.slots.slot_after(time.monotonic_ns())
                continue
            skipped = 0
            target = self.slots.slot_after(time.monotonic_ns() + period_ns)
            self._drain()
            now = time.monotonic_ns()
            if now >= next_status:
                self._post_status()
                next_status = max(next_status + status_ns, now)
                self._watch_vehicle()
            self.collector.step()

    def _watch_vehicle(self) -> None:
        """During a scenario flight: its vehicle gone (the embedded SITL exited) or silent for
        vehicle_timeout_s ends it there (GcsSession.check_vehicle; the result shows the fault)."""
        s = self.session
        if s is not None:
            s.check_vehicle(self.vehicle_timeout_s, self.sitl.exit_reason() if self.sitl is not None else None)

    def _realtime_grid(self) -> Grid | None:
        """The running real-time stream's deadlines, else None (lockstep has none)."""
        s = self.session
        if s is None or self.lockstep or not s.streaming:
            return None
        st = s.streamer
        return Grid(int(st.boot_ns), int(st.period_ns))

    def _start_engine(self) -> None:
        from gcs.engine.session import GcsSession, SessionConfig

        key = None
        if self.signing_key_path:
            from gcs.link import load_signing_key

            key = load_signing_key(self.signing_key_path)
        if not self.connection:
            from gcs.embedded import EmbeddedSitl

            self.post(LinkNotice(f"starting a local SITL{' (lockstep)' if self.lockstep else ''}...", "info", "start"))
            if self.sitl_log_dir is not None:
                self.sitl_log_dir.mkdir(parents=True, exist_ok=True)
            self.sitl = EmbeddedSitl(lockstep=self.lockstep, signing_key_path=self.signing_key_path,
                                     log_dir=self.sitl_log_dir, extra_args=self.sitl_args)
            self.sitl.start()
            self.connection = self.sitl.connection_string
        cfg = SessionConfig(connection=self.connection, lockstep=self.lockstep, signing_key=key,
                            **{"realtime": self.realtime, **self.session_config})
        self.session = session = GcsSession(cfg)
        self._unsubs.append(session.subscribe(self._on_event))
        # frames straight from the link's receive thread, queued as they are; "tui-engine" decodes
        # them in its slots (_drain)
        self._frames_on = True
        session.link.add_message_listener(self._on_frame)
        self._unsubs.append(self._frames_off)
        session.link.add_send_listener(self._sent.on_sent)
        for label, factory in self.front_ends:
            self._attach(label, factory, session)
        session.start()
        self.post(LinkNotice(f"link {self.connection} open, waiting for the vehicle", "info", "start"))
        # no vehicle: keep listening (the link keeps sending its HEARTBEAT), say so in words once
        # the wait is long, and show the link's own words in the status bar meanwhile
        said = False
        deadline = time.monotonic() + self.vehicle_timeout_s
        while not session.wait_vehicle(0.2):
            self._post_status()
            if self._stop.is_set():
                return
            if not said and time.monotonic() > deadline:
                said = True
                self.post(LinkNotice(no_vehicle_text(session.health().link.state_text, self.sitl is None),
                                     "warning", "waiting"))
        if said:
            self.post(LinkNotice(f"vehicle found on {self.connection}", "info", "start"))
        try:
            session.fetch_params(15.0)
        except Exception as exc:  # an incomplete table is shown, the rest works
            self.post(LinkNotice(f"parameter list incomplete: {exc}", "warning", "params"))
        for name, value in session.params().items():
            self.post(ParamValue(name, value))
        if self.manage_gc:
            self.collector.take()  # before streaming: its first full collection takes ~15 ms
        # the session puts this process's threads under SCHED_FIFO here (the policy's), after
        # the SITL child started (it keeps ordinary scheduling), and back when it closes
        session.start_manual(0.0, 0.0, 0.0)
        if self.record_at_start:
            self._start_recording()

    def _attach(self, label: str, factory: FrontEndFactory, session: Any) -> None:
        """A front end beside the link (Foxglove: its services on this engine, the TUI's keys' rules)."""
        handle = factory(session, self)
        self._attached.append(handle)
        if self.bridge is None:
            self.bridge = handle
        self.post(LinkNotice(f"{label}: {handle.url}", "info", label))

    def _shutdown(self) -> None:
        self.collector.release()
        for unsubscribe in self._unsubs:
            unsubscribe()
        for handle in self._attached:
            handle.close()
        s = self.session
        if s is not None:
            try:
                s.close()
            except Exception:  # closing goes on: the SITL child must still stop
                log.exception("closing the session")
        if self.sitl is not None:
            self.sitl.stop()

    # --- engine -> UI ------------------------------------------------------------------------

    def _on_frame(self, msg: Any, wall_ns: int) -> None:
        """The link's receive thread, every frame: keep the ones the UI wants (no decoding here)."""
        if self._frames_on:
            mtype = msg.get_type()
            if mtype in UI_FRAMES:
                self._frames.append((mtype, msg, wall_ns))

    def _frames_off(self) -> None:
        self._frames_on = False

    def _drain(self) -> None:
        """Decode the queued frames and post them: the telemetry as one TelemetryBatch ("tui-engine"
        thread, every slot; the dispatcher too, before a flight's result is computed)."""
        from gcs.params_cache import decode_param_value, param_id_text

        with self._drain_lock:
            frames = self._frames
            batch: list[Sample] = []
            flying = self._flight.active
            for _ in range(len(frames)):
                mtype, msg, wall_ns = frames.popleft()
                if mtype == "PARAM_VALUE":
                    self.post(ParamValue(param_id_text(msg.param_id),
                                         decode_param_value(msg.param_value, msg.param_type)))
                    continue
                s = decode_message(mtype, msg)
                if s is None:
                    continue
                batch.append(s)
                if flying and s.source == "ATTITUDE":
                    self._flight.add_attitude(wall_ns, int(msg.time_boot_ms), *s.values[:3])
                elif flying and s.source == "UD":
                    self._flight.add_u_D(int(msg.time_usec), (s.values[0], s.values[1], s.values[2]))
            if batch:
                self.counters.telemetry_posts += 1
                self.counters.samples_posted += len(batch)
                self.post(TelemetryBatch(batch, "live"))

    def _on_event(self, ev: GcsEventBase) -> None:
        """Dispatcher thread: one typed event (gcs.events)."""
        if self._by_hand_on:
            self._flight_events.append((time.time_ns(), ev))
        if isinstance(ev, StatusText):
            self.post(VehicleText(ev.severity, ev.text, time.time_ns()))
            return
        if isinstance(ev, ScenarioStarted):
            self._started = ev
            self._flight.set_window(FlightWindow(ev.arm_time_boot_ms, int(round(ev.duration_s * 1e9))))
        elif isinstance(ev, Disarmed):
            self._flight.disarmed(ev.time_boot_ms)
        elif isinstance(ev, Armed):
            self.post(PlotOrigin(ev.time_boot_ms / 1e3))
        elif isinstance(ev, (ManualCommand, ParamChanged)) and self._by_hand_on:
            self._by_hand.append(ev.text)
        level = SHOWN_EVENTS.get(type(ev))
        if level is not None:
            self.post(LinkNotice(ev.text, level, ev.kind))
        if isinstance(ev, (LinkLost, FailsafeChanged)):
            self._post_status()
        if isinstance(ev, ScenarioEnded):
            self._scenario_ended(ev)

    def _scenario_ended(self, ev: ScenarioEnded) -> None:
        self._drain()  # the flight's last ATTITUDE frames
        data = self._flight.take()
        sent = self._sent.sent()
        self._sent.collect(False)
        started, self._started = self._started, None
        by_hand, self._by_hand, self._by_hand_on = tuple(self._by_hand), [], False
        scenario = self._scenario
        ctrl = (started.controller if started else "") or self._controller_name() or "?"
        preset = (started.preset if started else "") or self._preset_name() or "?"
        metrics = None
        if data is not None:
            timeout_s = self._param("FS_SP_TIMEOUT") or param_default("FS_SP_TIMEOUT")
            metrics = flight_metrics_of(scenario, data, sent, lockstep=self.lockstep, timeout_ns=int(timeout_s * 1e9))
        events, self._flight_events = self._flight_events, []
        result = ScenarioResult(
            scenario=scenario.name if scenario else ev.scenario, title=scenario.title if scenario else "",
            controller=ctrl, preset=preset, ok=ev.ok, metrics=metrics,
            paper=dict(scenario.paper_max_error_deg) if scenario else {},
            paper_table=scenario.paper_table if scenario else "", error=ev.error or "", recording=self.recording,
            manual=by_hand, faults=_live_faults(events, data, lockstep=self.lockstep))
        self.post(ScenarioFinished(result))
        if self.session is not None and not self._stop.is_set():
            threading.Thread(target=self._resume_manual, name="tui-resume", daemon=True).start()

    def _resume_manual(self) -> None:
        s = self.session
        s.wait_flight(5.0)
        self._reference_deg = (0.0, 0.0, 0.0)
        s.start_manual(0.0, 0.0, 0.0)

    def _param(self, name: str) -> float | None:
        s = self.session
        v = s.params().get(name) if s is not None else None
        return v if v is not None and math.isfinite(v) else None

    def _controller_name(self) -> str | None:
        """The registered controller of the vehicle's CTRL_TYPE (protocol.controllers), None if unknown."""
        v = self._param("CTRL_TYPE")
        if v is None:
            return None
        try:
            return controller(v).name
        except ControllerError:
            return None

    def _preset_name(self) -> str | None:
        v = self._param("CTRL_PRESET")
        return PRESET_NAMES[int(v)] if v is not None and 0 <= int(v) < len(PRESET_NAMES) else None

    def status(self) -> StatusSnapshot:
        s = self.session
        mode = "lockstep" if self.lockstep else "realtime"
        if s is None or self.start_error:
            return StatusSnapshot(link="no link" if self.start_error else "connecting", connection=self.connection,
                                  mode=mode, reference_deg=self._reference_deg, link_text=self.start_error)
        return status_snapshot(s.health(), connection=self.connection,
                               controller=self._controller_name(), preset=self._preset_name(),
                               reference_deg=self._reference_deg,
                               scenario=self._scenario.name if self._scenario is not None else "",
                               stale_s=self.stale_s)

    def _post_status(self) -> None:
        self.post(StatusUpdate(self.status()))

    def param_values(self) -> dict[str, float]:
        s = self.session
        return s.params() if s is not None else {}

    # --- UI -> engine (all non-blocking) -----------------------------------------------------------

    def _session(self, what: str) -> Any:
        s = self.session
        if s is None or not self._ready.is_set() or self.start_error:
            self.post(LinkNotice(not_connected(what), "warning"))
            return None
        return s

    def _on_result(self, label: str, fut: Future) -> Future[CommandAnswer]:
        """The command's answer (engine.rules), posted as CommandDone when it comes."""
        answer = command_answer(label, fut)

        def done(f: Future[CommandAnswer]) -> None:
            a = f.result()
            self.post(CommandDone(label, a.accepted, a.text))

        answer.add_done_callback(done)
        return answer

    def _refused(self, text: str, level: str = "warning") -> Future[CommandAnswer]:
        """A refusal: said in the log pane, and the answer of the call."""
        self.post(LinkNotice(text, level))
        return answered(False, text)

    @property
    def flying(self) -> bool:
        s = self.session
        p = s.player if s is not None else None
        return p is not None and flight_active(p.state)

    def arm(self, on: bool) -> None:
        self.arm_command(on)

    def arm_command(self, on: bool) -> Future[CommandAnswer]:
        """Arm (streaming the manual reference first if nothing streams) or disarm; the answer."""
        label = "arm" if on else "disarm"
        s = self._session(label)
        if s is None:
            return answered(False, not_connected(label))
        if on and not s.streaming:
            s.start_manual(*(math.radians(x) for x in self._reference_deg))
        fut = s.arm(on)
        if on:
            fut.add_done_callback(lambda f: self._arm_unanswered(s, f))
        return self._on_result(label, fut)

    def _arm_unanswered(self, s: Any, fut: Future) -> None:
        """An arm the vehicle never acknowledged: make sure it is disarmed (gcs.commands.ensure_disarmed,
        on a thread of its own) and say which it is; the status bar's ARMED is the HEARTBEAT's alone."""
        res = fut.result()
        if not res.timed_out:
            return

        def check() -> None:
            from gcs.commands import ensure_disarmed

            verdict = ensure_disarmed(s.link)
            self.post(LinkNotice(f"arm unanswered: {verdict.text}", "info" if verdict.disarmed else "error"))

        threading.Thread(target=check, name="gcs-ensure-disarmed", daemon=True).start()

    def run_scenario(self, name_or_path: str) -> None:
        self.scenario_command(name_or_path)

    def scenario_command(self, name_or_path: str) -> Future[CommandAnswer]:
        """Fly a scenario (a shipped name or a .toml file under the scenario folders: anything else is
        refused before it is opened, engine.scenario_files), refused while one flies or while armed
        (engine.rules); the answer is known at once (the flight's end comes as ScenarioFinished)."""
        from gcs.engine.player import FlightInfo

        try:  # first: a refusal of the name says nothing of the vehicle, nor of what lies outside the folders
            found = open_scenario(name_or_path, self.scenario_folders)
        except ScenarioRefused as exc:
            return self._refused(str(exc), "error")
        except ScenarioError as exc:
            return self._refused(f"scenario: {exc}", "error")
        s = self._session("scenario")
        if s is None:
            return answered(False, not_connected("scenario"))
        refusal = scenario_refusal(self.flying, s.health().link.armed)
        if refusal is not None:
            return self._refused(refusal)
        scenario = found.scenario
        self._scenario = scenario
        ctrl = self._controller_name() or "?"
        preset = self._preset_name() or "?"
        text = found.toml_text if found.path is not None else ""
        s.update_metadata({"scenario": scenario.name, "scenario_arg": name_or_path, "controller": ctrl,
                           "baselines": preset, **({"scenario_toml": text} if text else {})})
        self._by_hand, self._by_hand_on, self._flight_events = [], True, []
        self._flight.begin()  # before arming: every frame of the flight, every setpoint sent for it
        self._sent.collect(True)
        try:
            s.fly(scenario, info=FlightInfo(controller=ctrl, preset=preset, scenario_toml=text))
        except RuntimeError as exc:
            self._by_hand_on = False
            self._flight.take()
            self._sent.collect(False)
            return self._refused(f"scenario: {exc}", "error")
        text = f"scenario {scenario.name} ({scenario.duration_s:g} s) with {ctrl.upper()}/{preset}"
        self.post(LinkNotice(text, "info"))
        return answered(True, text)

    def stop_scenario(self) -> None:
        self.stop_command()

    def stop_command(self) -> Future[CommandAnswer]:
        """Stop the scenario in flight (it disarms); refused when none flies."""
        s = self._session("stop")
        if s is None:
            return answered(False, not_connected("stop"))
        p = s.player
        if p is None or not flight_active(p.state):
            return self._refused("no scenario in flight", "info")
        p.abort("stopped by the user")
        self.post(LinkNotice("stopping the scenario (disarms)", "warning"))
        return answered(True, "stopping the scenario (disarms)")

    def set_reference_deg(self, roll_deg: float, pitch_deg: float, yaw_deg: float) -> None:
        s = self._session("reference")
        if s is None:
            return
        if self.flying:
            self.post(LinkNotice("the scenario sets the reference while it flies", "warning"))
            return
        self._reference_deg = (float(roll_deg), float(pitch_deg), float(yaw_deg))
        rad = tuple(math.radians(x) for x in self._reference_deg)
        s.set_manual_reference(*rad)
        if not s.streaming:
            s.start_manual(*rad)

    def disturbance(self, key: str) -> None:
        self.disturbance_command(key)

    def disturbance_command(self, key: str) -> Future[CommandAnswer]:
        """One of the disturbance buttons (interface.DISTURBANCES); the vehicle's answer."""
        label, event = DISTURBANCES[key]
        s = self._session(label)
        if s is None:
            return answered(False, not_connected(label))
        return self._on_result(label, s.send_event(event))

    def set_param(self, name: str, value: float) -> None:
        s = self._session(f"set {name}")
        if s is None:
            return
        fut = s.set_param(name, value)

        def done(f: Future) -> None:
            try:
                r = f.result()
            except Exception as exc:  # shown as a refusal with its reason
                self.post(ParamSetDone(ParamOutcome(name, float(value), None, False, str(exc))))
                return
            reason = r.reason or ("no answer from the vehicle" if r.timed_out else "")
            self.post(ParamSetDone(ParamOutcome(r.name, r.requested, r.value, r.accepted, reason)))

        fut.add_done_callback(done)

    def fetch_params(self) -> None:
        s = self._session("parameters")
        if s is None:
            return
        fut = s.fetch_params_async()

        def done(f: Future) -> None:
            try:
                values = f.result()
            except Exception as exc:  # an incomplete table: what is known is shown
                self.post(LinkNotice(f"parameter list: {exc}", "warning"))
                values = s.params()
            for n, v in values.items():
                self.post(ParamValue(n, v))

        fut.add_done_callback(done)

    def set_controller(self, name: str) -> None:
        self.set_param("CTRL_TYPE", float(controller_index(name)))

    def set_preset(self, name: str) -> None:
        self.set_param("CTRL_PRESET", float(preset_index(name)))

    @property
    def recording(self) -> str:
        s = self.session
        if s is None or s.recorder is None or s.recording_path is None:
            return ""
        return str(s.recording_path)

    def toggle_recording(self) -> None:
        s = self._session("recording")
        if s is None:
            return
        if s.recorder is not None:
            path = s.recording_path
            threading.Thread(target=self._stop_recording, args=(path,), name="tui-rec-stop", daemon=True).start()
        else:
            self._start_recording()

    def _stop_recording(self, path: Path | None) -> None:
        stats = self.session.stop_recording()
        size = int(recorder_figure(stats, "bytes", 0))
        secs = float(recorder_figure(stats, "duration_s", 0.0))
        self.post(LinkNotice(f"recording closed: {path} ({size / 1e6:.2f} MB, {secs:.0f} s)", "info", "recording"))
        self._post_status()

    def _start_recording(self) -> None:
        s = self.session
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            self.post(LinkNotice(f"recording: cannot create {self.log_dir}: {exc.strerror}", "error", "recording"))
            return
        path = default_log_path(self.log_dir, "gcs", dt.datetime.now(dt.UTC))
        meta = {"params": s.params(), "controller": self._controller_name() or "",
                "baselines": self._preset_name() or "", "command": "gcs (tui)"}
        rec = s.start_recording(path, meta)
        if rec.error:
            return  # reported as a RecorderError event
        self.post(LinkNotice(f"recording to {path}", "info", "recording"))
        self._post_status()


def _live_faults(events: list[tuple[int, GcsEventBase]], data: Any, *, lockstep: bool) -> tuple[Fault, ...]:
    """The faults of the flight just ended (gcs.flights.flight_faults): its events and its telemetry's gaps."""
    arm_wall = next((w for w, ev in events if isinstance(ev, Armed)), None)
    att = data.attitude if data is not None else None
    arm_ns = data.window.arm_ns if data is not None else 0
    return tuple(flight_faults(events, arm_wall, arm_ns, att[:, 1] if att is not None else None,
                               att[:, 0] if att is not None else None, lockstep=lockstep))
