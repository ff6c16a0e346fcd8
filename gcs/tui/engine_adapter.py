"""The one place where the TUI meets the ground station's engine (gcs.session.GcsSession).

The UI calls the methods of `UiEngine` (all non-blocking) and receives everything as
Textual messages (gcs.tui.messages) through the `post` callable given to `bind`
(Textual's post_message is thread-safe). Nothing in gcs.tui outside this file imports
the engine, so only this file changes when the engine does.

`EngineAdapter` runs on the engine's threads only:
- its own "tui-engine" thread starts the embedded SITL (when no --connect), the session,
  waits for the vehicle, fetches the parameters, starts the level manual stream, then
  stays alive serving the UI (`_serve`): every ~33 ms it decodes the telemetry frames
  received since (gcs.tui.telemetry.decode_message, the same decoder replay uses) and
  posts them as one TelemetryBatch, at 5 Hz the status (`session.health()` ->
  StatusUpdate). In real time these slots start just after a setpoint went out, so this
  Python work runs while the streamer sleeps. It lives as long as the adapter, which
  matters: the embedded SITL's PR_SET_PDEATHSIG fires when the thread that started the
  child exits.
- the link's receive thread only queues the frames the UI wants (a listener on the link:
  no hand-over per frame to another thread, each a GIL switch in the streamer's way).
- the session's dispatcher thread delivers events (subscribe: STATUSTEXT, link
  lost/regained, flight events...).
- Future callbacks (commands, PARAM_SET) run where the future resolves.
In its own process (ProcessEngine) the adapter also runs the garbage collector from its
slots (`manage_gc`): a collection holds the GIL for its whole run.
A lost link is shown when no frame came for `stale_s` (0.5 s; telemetry comes every
66 ms), before the link's own 1 s timeout fires.
"""

from __future__ import annotations

import datetime as dt
import gc
import logging
import math
import threading
import time
from collections import deque
from concurrent.futures import Future
from pathlib import Path
from typing import Any, Callable

import numpy as np

from gcs.tui.messages import (CommandDone, LinkNotice, ParamOutcome, ParamSetDone, ParamValue, ScenarioFinished,
                              ScenarioResult, StatusSnapshot, StatusUpdate, TelemetryBatch, VehicleText)
from gcs.tui.telemetry import TELEMETRY_MESSAGES, Sample, decode_message
from protocol.metrics import error_stats
from protocol.params import CONTROLLER_NAMES, PRESET_NAMES, controller_index, preset_index
from protocol.scenario import Event, Scenario, ScenarioError, load_scenario

log = logging.getLogger(__name__)

Post = Callable[[Any], None]

#: Disturbance buttons (DESIGN section 3; the paper's scenario 2 weights and scenario 3 gust).
ROLL_WEIGHT = Event(0.0, "load", mass_kg=0.1, x_m=0.0, y_m=0.1, duration_s=0.0)
PITCH_WEIGHT = Event(0.0, "load", mass_kg=0.2, x_m=0.1, y_m=0.0, duration_s=0.0)
GUST = Event(0.0, "gust", peak1_N=0.60, peak2_N=0.40, decay_s=2.0)
CLEAR = Event(0.0, "clear")
DISTURBANCES = {"roll_weight": ("hang the roll weight (0.1 kg at y = 0.1 m)", ROLL_WEIGHT),
                "pitch_weight": ("hang the pitch weight (0.2 kg at x = 0.1 m)", PITCH_WEIGHT),
                "gust": ("fire the gust (0.60 N / 0.40 N, decay 2 s)", GUST),
                "clear": ("clear the disturbances", CLEAR)}

#: frames the UI wants from the link: the telemetry, and PARAM_VALUE
_UI_FRAMES = frozenset(TELEMETRY_MESSAGES) | {"PARAM_VALUE"}

_SHOWN_EVENT_LEVELS = {"link_lost": "error", "link_regained": "info", "vehicle_found": "info",
                       "link_fault": "warning", "recv_error": "error", "command_failed": "warning",
                       "recorder_error": "error", "arm": "info", "disarm": "info", "scenario_start": "info",
                       "scenario_event": "info", "scenario_end": "info"}


class UiEngine:
    """What the UI may ask of the ground station; every call returns at once.

    This base does nothing (a UI with no vehicle: replay only, tests, snapshots); the
    answers come as messages through `post`.
    """

    lockstep = False
    connection = ""

    def __init__(self) -> None:
        self._post: Post = lambda msg: None

    def bind(self, post: Post) -> None:
        self._post = post

    def post(self, msg: Any) -> None:
        try:
            self._post(msg)
        except Exception:  # the app is closing
            log.debug("post failed", exc_info=True)

    def start(self) -> None: ...
    def close(self) -> None: ...

    def status(self) -> StatusSnapshot:
        return StatusSnapshot()

    def param_values(self) -> dict[str, float]:
        return {}

    def _none(self, what: str) -> None:
        self.post(LinkNotice(f"{what}: no vehicle (replay only)", "warning"))

    def arm(self, on: bool) -> None: self._none("arm" if on else "disarm")
    def run_scenario(self, name_or_path: str) -> None: self._none("scenario")
    def stop_scenario(self) -> None: self._none("stop")
    def set_reference_deg(self, roll: float, pitch: float, yaw: float) -> None: ...
    def disturbance(self, key: str) -> None: self._none("disturbance")
    def set_param(self, name: str, value: float) -> None: self._none(f"set {name}")
    def fetch_params(self) -> None: ...
    def set_controller(self, name: str) -> None: self._none("controller")
    def set_preset(self, name: str) -> None: self._none("preset")
    def toggle_recording(self) -> None: self._none("recording")

    @property
    def recording(self) -> str:
        return ""

    @property
    def flying(self) -> bool:
        return False


def _describe_command(res) -> tuple[bool, str]:
    accepted = bool(getattr(res, "accepted", False))
    return accepted, res.describe() if hasattr(res, "describe") else str(res)


class EngineAdapter(UiEngine):
    """The live engine behind the TUI (see the module docstring).

    connection: pymavlink string of a running SITL, or None to start a local SITL child
    (gcs.embedded.EmbeddedSitl, lockstep if `lockstep`). log_dir: folder of the
    recordings. record: start recording at once. session_config: extra SessionConfig
    fields (tests). stale_s: silence after which the link is shown lost.
    """

    def __init__(self, *, connection: str | None = None, lockstep: bool = False, signing_key_path: str | None = None,
                 log_dir: str | Path = "logs", record: bool = False, vehicle_timeout_s: float = 15.0,
                 sitl_args: tuple[str, ...] = (), session_config: dict | None = None,
                 stale_s: float = 0.5, status_hz: float = 5.0, telemetry_hz: float = 30.0,
                 manage_gc: bool = False) -> None:
        super().__init__()
        self.connection = connection or ""
        self.lockstep = lockstep
        self.signing_key_path = signing_key_path
        self.log_dir = Path(log_dir)
        self.record_at_start = record
        self.vehicle_timeout_s = vehicle_timeout_s
        self.sitl_args = tuple(sitl_args)
        self.session_config = dict(session_config or {})
        self.stale_s = stale_s
        self.status_period_s = 1.0 / status_hz
        self.telemetry_period_s = 1.0 / telemetry_hz
        self.manage_gc = manage_gc
        self._gc_managed = False
        # (type, frame) from the link's receive thread, drained by "tui-engine" (bounded: ~2 min of
        # telemetry, should that thread not serve, the start having failed)
        self._frames: deque = deque(maxlen=20000)
        self._frames_on = False
        self._drain_lock = threading.Lock()
        self.session = None
        self.sitl = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._state = "connecting"
        self._start_error = ""
        self._lock = threading.Lock()
        self._reference_deg = (0.0, 0.0, 0.0)
        self._failsafe = ""
        self._unsubs: list[Callable[[], None]] = []
        # the flight in progress: its scenario, and ATTITUDE samples (vehicle ms, eta) for its error table
        self._scenario: Scenario | None = None
        self._flight: dict | None = None
        self._flight_samples: list[tuple[int, float, float, float]] = []
        self._last_status = StatusSnapshot(link="connecting", connection=self.connection,
                                           mode="lockstep" if lockstep else "realtime")
        self.telemetry_posts = 0
        self.samples_posted = 0

    @classmethod
    def from_args(cls, args) -> "EngineAdapter":
        """From `gcs` command-line arguments (--connect, --lockstep, --signing-key, --log-dir, --record)."""
        return cls(connection=getattr(args, "connect", None), lockstep=bool(getattr(args, "lockstep", False)),
                   signing_key_path=getattr(args, "signing_key", None), log_dir=getattr(args, "log_dir", None) or "logs",
                   record=bool(getattr(args, "record", False)),
                   vehicle_timeout_s=float(getattr(args, "vehicle_timeout", 15.0) or 15.0))

    # --- life cycle ------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="tui-engine", daemon=True)
        self._thread.start()

    def wait_ready(self, timeout_s: float) -> bool:
        """Tests: block until the vehicle was found and the parameters fetched (or start failed)."""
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
            log.exception("engine start failed")
            self._start_error = str(exc)
            self._state = "no link"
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
        """The "tui-engine" thread once connected: every telemetry period (~33 ms) decode the
        frames received since the last slot and post them, every status period the status,
        and the collector's work when it is ours (manage_gc). In real time each slot starts
        just after a setpoint went out (_slot_after): this thread's Python work then runs
        while the streamer sleeps, not when it needs the GIL for its next setpoint."""
        next_status = time.monotonic_ns()
        status_ns = int(self.status_period_s * 1e9)
        period_ns = int(self.telemetry_period_s * 1e9)
        target = self._slot_after(time.monotonic_ns() + period_ns)
        skipped = 0
        while True:
            if self._stop.wait(max(0.0, (target - time.monotonic_ns()) / 1e9)):
                return
            if not self._in_slot() and skipped < 3:
                # woke too late in the period (a busy CPU): the streamer is about to wake; take
                # the next period's slot, at most 3 times in a row
                skipped += 1
                target = self._slot_after(time.monotonic_ns())
                continue
            skipped = 0
            target = self._slot_after(time.monotonic_ns() + period_ns)
            self._drain()
            now = time.monotonic_ns()
            if now >= next_status:
                self._post_status()
                next_status = max(next_status + status_ns, now)
            if self._gc_managed:
                self._gc_step()

    #: the slots of the "tui-engine" thread's work, after the setpoint deadline (ns): late enough that
    #: the setpoint went out (the streamer spins from 0.2 ms before it, sends in ~0.1 ms), with ~4 ms
    #: to the streamer's next wake-up
    SLOT_AFTER_NS = 400_000
    SLOT_LATEST_NS = 2_500_000

    def _realtime_grid(self) -> tuple[int, int] | None:
        """(boot_ns, period_ns) of a running real-time stream's deadlines, else None."""
        s = self.session
        st = getattr(s, "streamer", None) if s is not None else None
        period = getattr(st, "period_ns", None)
        if st is None or period is None or not st.running:
            return None
        return int(st.boot_ns), int(period)

    def _slot_after(self, t_ns: int) -> int:
        """The first slot at or after t_ns (t_ns itself when no real-time stream runs)."""
        grid = self._realtime_grid()
        if grid is None:
            return t_ns
        boot, period = grid
        k = -(-(t_ns - boot - self.SLOT_AFTER_NS) // period)
        return boot + k * period + self.SLOT_AFTER_NS

    def _in_slot(self) -> bool:
        grid = self._realtime_grid()
        if grid is None:
            return True
        boot, period = grid
        phase = (time.monotonic_ns() - boot) % period
        return phase <= self.SLOT_LATEST_NS

    # --- the garbage collector, in the engine's own process ----------------------------------

    def _take_gc(self) -> None:
        """The engine's process only (ProcessEngine's child): freeze what start-up built (modules,
        the session: never garbage) and run the collector from the slots instead of wherever an
        allocation trips it, since a collection holds the GIL for its whole run (gen 1 ~1 ms,
        gen 2 ~10 ms here) whatever the switch interval."""
        gc.collect()
        gc.freeze()
        gc.disable()
        self._gc_managed = True

    def _gc_step(self) -> None:
        """The collection the automatic thresholds would have run by now (CPython's 700/10/10)."""
        c0, c1, c2 = gc.get_count()
        t0, t1, t2 = gc.get_threshold()
        if c2 >= t2 and c1 >= t1:
            gc.collect(2)
        elif c1 >= t1:
            gc.collect(1)
        elif c0 >= t0:
            gc.collect(0)

    def _release_gc(self) -> None:
        if self._gc_managed:
            self._gc_managed = False
            gc.enable()

    def _start_engine(self) -> None:
        from gcs.session import GcsSession, SessionConfig

        key = None
        if self.signing_key_path:
            from gcs.link import load_signing_key

            key = load_signing_key(self.signing_key_path)
        if not self.connection:
            from gcs.embedded import EmbeddedSitl

            self.post(LinkNotice(f"starting a local SITL{' (lockstep)' if self.lockstep else ''}...", "info", "start"))
            self.sitl = EmbeddedSitl(lockstep=self.lockstep, signing_key_path=self.signing_key_path, log_dir=None,
                                     extra_args=self.sitl_args)
            self.sitl.start()
            self.connection = self.sitl.connection_string
        cfg = SessionConfig(connection=self.connection, lockstep=self.lockstep, signing_key=key, **self.session_config)
        self.session = session = GcsSession(cfg)
        self._unsubs.append(session.subscribe(self._on_event))
        # frames straight from the link's receive thread, queued as they are: no per-frame hand-over
        # to the session's dispatcher thread (two threads trading the GIL ~150 times a second, each
        # time in the streamer's way); "tui-engine" decodes them in its slots (_drain)
        self._frames_on = True
        session.link.add_message_listener(self._on_frame)
        self._unsubs.append(self._frames_off)
        session.start()
        self.post(LinkNotice(f"link {self.connection} open, waiting for the vehicle", "info", "start"))
        deadline = time.monotonic() + self.vehicle_timeout_s
        while not session.wait_vehicle(0.2):
            self._post_status()
            if self._stop.is_set():
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"no vehicle HEARTBEAT on {self.connection} within {self.vehicle_timeout_s:g} s")
        try:
            session.fetch_params(15.0)
        except Exception as exc:
            self.post(LinkNotice(f"parameter list incomplete: {exc}", "warning", "params"))
        for name, value in session.params().items():
            self.post(ParamValue(name, value))
        if self.manage_gc:
            self._take_gc()  # before streaming: its first full collection takes ~15 ms
        session.start_manual(0.0, 0.0, 0.0)
        if self.record_at_start:
            self._start_recording()

    def _shutdown(self) -> None:
        self._release_gc()
        for u in self._unsubs:
            try:
                u()
            except Exception:
                pass
        s = self.session
        if s is not None:
            try:
                s.close()
            except Exception:
                log.exception("closing the session")
        if self.sitl is not None:
            self.sitl.stop()

    # --- engine -> UI ------------------------------------------------------------------------

    def _on_frame(self, msg, wall_ns: int) -> None:
        """The link's receive thread, every frame: keep the ones the UI wants (no decoding here)."""
        if self._frames_on:
            mtype = msg.get_type()
            if mtype in _UI_FRAMES:
                self._frames.append((mtype, msg))

    def _frames_off(self) -> None:
        self._frames_on = False

    def _drain(self) -> None:
        """Decode the queued frames and post them: the telemetry as one TelemetryBatch ("tui-engine"
        thread, every slot; the dispatcher too, before a flight's result is computed)."""
        with self._drain_lock:
            frames = self._frames
            batch: list[Sample] = []
            for _ in range(len(frames)):
                mtype, msg = frames.popleft()
                if mtype == "PARAM_VALUE":
                    from gcs.params_cache import decode_param_value, param_id_text

                    self.post(ParamValue(param_id_text(msg.param_id),
                                         decode_param_value(msg.param_value, msg.param_type)))
                    continue
                s = decode_message(mtype, msg)
                if s is None:
                    continue
                batch.append(s)
                if mtype == "ATTITUDE" and self._flight is not None:
                    with self._lock:
                        if self._flight is not None:
                            self._flight_samples.append((int(msg.time_boot_ms), s.values[0], s.values[1],
                                                         s.values[2]))
            if batch:
                self.telemetry_posts += 1
                self.samples_posted += len(batch)
                self.post(TelemetryBatch(batch, "live"))

    def _on_event(self, ev) -> None:
        """Dispatcher thread: a GcsEvent."""
        kind, text = ev.kind, ev.text
        if kind == "statustext":
            sev = int(ev.data.get("severity", 6))
            low = text.lower()
            if low.startswith("failsafe"):
                self._failsafe = "setpoint lost" if "setpoint" in low else ("heartbeat lost" if "heartbeat" in low
                                                                             else text)
            elif "resumed" in low and "setpoint" in low:
                self._failsafe = ""
            self.post(VehicleText(sev, text, ev.wall_ns))
            return
        if kind == "param_refused":
            return  # shown with the ParamSetDone that answers the request
        if kind == "scenario_start":
            with self._lock:
                self._flight = dict(ev.data)
                self._flight_samples = []
        if kind == "arm":
            self._failsafe = ""
        level = _SHOWN_EVENT_LEVELS.get(kind)
        if level is not None:
            self.post(LinkNotice(text, level, kind))
        if kind == "link_lost":
            self._post_status()
        if kind == "scenario_end":
            self._scenario_ended(ev.data)

    def _scenario_ended(self, data: dict) -> None:
        self._drain()  # the flight's last ATTITUDE frames
        with self._lock:
            flight, self._flight = self._flight, None
            samples, self._flight_samples = self._flight_samples, []
        scenario = self._scenario
        ok = bool(data.get("ok"))
        ctrl = self._param_name("CTRL_TYPE", CONTROLLER_NAMES) or "?"
        preset = self._param_name("CTRL_PRESET", PRESET_NAMES) or "?"
        stats = None
        if scenario is not None and flight is not None and samples:
            stats = flight_stats(scenario, int(flight.get("arm_time_boot_ms", 0)),
                                 int(flight.get("n_ticks", round(scenario.duration_s * 1e3))), samples)
        result = ScenarioResult(
            scenario=scenario.name if scenario else str(data.get("scenario", "?")),
            title=scenario.title if scenario else "", controller=ctrl, preset=preset, ok=ok, stats=stats,
            paper=dict(scenario.paper_max_error_deg) if scenario else {},
            paper_table=scenario.paper_table if scenario else "", error=str(data.get("error", "")),
            recording=self.recording)
        self.post(ScenarioFinished(result))
        s = self.session
        if s is not None and not self._stop.is_set():
            threading.Thread(target=self._resume_manual, name="tui-resume", daemon=True).start()

    def _resume_manual(self) -> None:
        s = self.session
        s.wait_flight(5.0)
        self._reference_deg = (0.0, 0.0, 0.0)
        s.start_manual(0.0, 0.0, 0.0)

    def _param_name(self, name: str, names: tuple[str, ...]) -> str | None:
        s = self.session
        v = s.params().get(name) if s is not None else None
        if v is None or not math.isfinite(v) or not 0 <= int(v) < len(names):
            return None
        return names[int(v)]

    def status(self) -> StatusSnapshot:
        s = self.session
        mode = "lockstep" if self.lockstep else "realtime"
        if s is None or not self._ready.is_set():
            return StatusSnapshot(link="no link" if self._start_error else "connecting", connection=self.connection,
                                  mode=mode, reference_deg=self._reference_deg)
        h = s.health()
        lk = h.link
        age = lk.last_rx_age_s
        if lk.vehicle is None:
            link = "connecting"
        elif lk.link_lost or age is None or age > self.stale_s:
            link = "lost"
        else:
            link = "ok"
        rec = h.recorder or {}
        fl = h.flight
        flying = fl is not None and fl.state.value not in ("done", "failed")
        return StatusSnapshot(
            link=link, connection=self.connection, mode=mode, armed=lk.armed,
            controller=self._param_name("CTRL_TYPE", CONTROLLER_NAMES),
            preset=self._param_name("CTRL_PRESET", PRESET_NAMES), failsafe=self._failsafe,
            setpoint_rate_hz=lk.setpoint_rate_hz, telemetry_rate_hz=lk.telemetry_rate_hz,
            rtt_ms=lk.rtt_p50_ms if lk.rtt_p50_ms is not None else lk.rtt_last_ms, loss_pct=lk.rx_loss_pct,
            last_rx_age_s=age,
            recording=Path(h.recording_path).name if h.recorder is not None and h.recording_path else "",
            recording_bytes=int(rec.get("bytes", 0) or 0), recording_s=float(rec.get("duration_s", 0.0) or 0.0),
            recording_error=str(rec.get("error") or ""),
            scenario=self._scenario.name if flying and self._scenario is not None else "",
            scenario_time_s=fl.scenario_time_s if flying else None,
            scenario_duration_s=fl.duration_s if flying else None,
            scenario_state=fl.state.value if flying else "",
            reference_deg=self._reference_deg,
            vehicle_time_s=lk.vehicle_time_ms / 1e3 if lk.vehicle_time_ms is not None else None)

    def _post_status(self) -> None:
        try:
            st = self.status()
        except Exception:
            log.exception("status snapshot failed")
            return
        self._last_status = st
        self.post(StatusUpdate(st))

    def param_values(self) -> dict[str, float]:
        s = self.session
        return s.params() if s is not None else {}

    # --- UI -> engine (all non-blocking) -----------------------------------------------------------

    def _session(self, what: str):
        s = self.session
        if s is None or not self._ready.is_set() or self._start_error:
            self.post(LinkNotice(f"{what}: not connected to a vehicle yet", "warning"))
            return None
        return s

    def _on_result(self, label: str, fut: Future) -> None:
        def done(f: Future) -> None:
            try:
                res = f.result()
            except Exception as exc:
                self.post(CommandDone(label, False, f"{label}: {exc}"))
                return
            accepted, text = _describe_command(res)
            self.post(CommandDone(label, accepted, f"{label}: {'accepted' if accepted else text}"))

        fut.add_done_callback(done)

    @property
    def flying(self) -> bool:
        s = self.session
        p = s.player if s is not None else None
        return p is not None and p.state.value not in ("done", "failed")

    def arm(self, on: bool) -> None:
        s = self._session("arm" if on else "disarm")
        if s is None:
            return
        if on and not s.streaming:
            s.start_manual(*(math.radians(x) for x in self._reference_deg))
        self._on_result("arm" if on else "disarm", s.arm(on))

    def run_scenario(self, name_or_path: str) -> None:
        s = self._session("scenario")
        if s is None:
            return
        if self.flying:
            self.post(LinkNotice("a scenario is already in flight (s stops it)", "warning"))
            return
        if s.health().link.armed:
            self.post(LinkNotice("disarm first: a scenario arms the vehicle itself (its clock starts at arming)",
                                 "warning"))
            return
        try:
            scenario = load_scenario(name_or_path)
        except ScenarioError as exc:
            self.post(LinkNotice(f"scenario: {exc}", "error"))
            return
        self._scenario = scenario
        ctrl = self._param_name("CTRL_TYPE", CONTROLLER_NAMES) or "?"
        preset = self._param_name("CTRL_PRESET", PRESET_NAMES) or "?"
        try:
            text = Path(name_or_path).read_text() if Path(name_or_path).suffix == ".toml" else ""
        except OSError:
            text = ""
        s.update_metadata({"scenario": scenario.name, "scenario_arg": name_or_path, "controller": ctrl,
                           "baselines": preset, **({"scenario_toml": text} if text else {})})
        try:
            s.fly(scenario, info={"controller": ctrl, "baselines": preset})
        except RuntimeError as exc:
            self.post(LinkNotice(f"scenario: {exc}", "error"))
            return
        self.post(LinkNotice(f"scenario {scenario.name} ({scenario.duration_s:g} s) with {ctrl.upper()}/{preset}",
                             "info"))

    def stop_scenario(self) -> None:
        s = self._session("stop")
        if s is None:
            return
        p = s.player
        if p is None or p.state.value in ("done", "failed"):
            self.post(LinkNotice("no scenario in flight", "info"))
            return
        p.abort("stopped by the user")
        self.post(LinkNotice("stopping the scenario (disarms)", "warning"))

    def set_reference_deg(self, roll: float, pitch: float, yaw: float) -> None:
        s = self._session("reference")
        if s is None:
            return
        if self.flying:
            self.post(LinkNotice("the scenario sets the reference while it flies", "warning"))
            return
        self._reference_deg = (float(roll), float(pitch), float(yaw))
        s.set_manual_reference(math.radians(roll), math.radians(pitch), math.radians(yaw))
        if not s.streaming:
            s.start_manual(math.radians(roll), math.radians(pitch), math.radians(yaw))

    def disturbance(self, key: str) -> None:
        label, event = DISTURBANCES[key]
        s = self._session(label)
        if s is None:
            return
        self._on_result(label, s.send_event(event))

    def set_param(self, name: str, value: float) -> None:
        s = self._session(f"set {name}")
        if s is None:
            return
        fut = s.set_param(name, value)

        def done(f: Future) -> None:
            try:
                r = f.result()
            except Exception as exc:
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
            except Exception as exc:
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

    def _stop_recording(self, path) -> None:
        stats = self.session.stop_recording() or {}
        size = stats.get("bytes", 0)
        self.post(LinkNotice(f"recording closed: {path} ({size / 1e6:.2f} MB, {stats.get('duration_s', 0):.0f} s)",
                             "info", "recording"))
        self._post_status()

    def _start_recording(self) -> None:
        from sitl.onboard_log import default_log_path

        s = self.session
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            self.post(LinkNotice(f"recording: cannot create {self.log_dir}: {exc.strerror}", "error", "recording"))
            return
        path = default_log_path(self.log_dir, "gcs", dt.datetime.now(dt.timezone.utc))
        meta = {"params": s.params(), "controller": self._param_name("CTRL_TYPE", CONTROLLER_NAMES) or "",
                "baselines": self._param_name("CTRL_PRESET", PRESET_NAMES) or "", "command": "gcs (tui)"}
        rec = s.start_recording(path, meta)
        if getattr(rec, "error", None):
            return  # reported as a recorder_error event
        self.post(LinkNotice(f"recording to {path}", "info", "recording"))
        self._post_status()


def flight_stats(scenario: Scenario, arm_ms: int, n_ticks: int, samples: list[tuple[int, float, float, float]]):
    """Error figures of a flight from its ATTITUDE samples (vehicle ms, roll, pitch, yaw), computed as
    gcs.errors computes them from a recording: against the reference the vehicle held."""
    from gcs.errors import held_reference_rad

    arr = np.array(samples, dtype=float).reshape(-1, 4)
    ticks = arr[:, 0].astype(np.int64) - int(arm_ms)
    sel = (ticks >= 0) & (ticks < n_ticks)
    ticks, first = np.unique(ticks[sel], return_index=True)
    eta = arr[sel][first, 1:]
    if len(ticks) == 0:
        return None
    return error_stats(eta, held_reference_rad(scenario, ticks))


# --- the engine in a child process ---------------------------------------------------------------

#: The UiEngine calls a ProcessEngine forwards to the child's EngineAdapter.
_FORWARDED = ("arm", "run_scenario", "stop_scenario", "set_reference_deg", "disturbance", "set_param", "fetch_params",
              "set_controller", "set_preset", "toggle_recording")


def _child_main(conn, kwargs: dict) -> None:
    """The engine's process: an EngineAdapter whose messages go back through `conn`.

    Its state (ready, recording path, flying, connection) goes with every status update.
    Commands arrive as ("call", name, args); ("close",) ends it. Dies with its parent.
    """
    import logging as _logging

    try:
        from gcs.embedded import _set_pdeathsig

        _set_pdeathsig()
    except Exception:
        pass
    from gcs.tui.messages import to_wire

    send_lock = threading.Lock()
    eng = EngineAdapter(**{"manage_gc": True, **kwargs})

    class _WireLog(_logging.Handler):
        def emit(self, record):
            try:
                post(LinkNotice(f"{record.name}: {record.getMessage()}",
                                "error" if record.levelno >= _logging.ERROR else "warning", "log"))
            except Exception:
                pass

    def send(item) -> None:
        with send_lock:
            try:
                conn.send(item)
            except (OSError, EOFError, BrokenPipeError):
                pass

    def post(msg) -> None:
        if isinstance(msg, StatusUpdate):
            send(("state", {"ready": eng._ready.is_set(), "recording": eng.recording, "flying": eng.flying,
                            "connection": eng.connection, "error": eng._start_error}))
        send(("msg", to_wire(msg)))

    root = _logging.getLogger()
    root.handlers[:] = [_WireLog(_logging.WARNING)]
    eng.bind(post)
    eng.start()
    try:
        while True:
            try:
                item = conn.recv()
            except (EOFError, OSError):
                break
            if item[0] == "close":
                break
            if item[0] == "call" and item[1] in _FORWARDED:
                try:
                    getattr(eng, item[1])(*item[2])
                except Exception as exc:  # shown in the UI
                    post(LinkNotice(f"{item[1]}: {exc}", "error"))
    finally:
        eng.close()
        send(("closed", None))


class ProcessEngine(UiEngine):
    """The engine (EngineAdapter and the whole GcsSession: link, 200 Hz streamer, recorder) in a
    child process, so the TUI's pure-Python rendering cannot hold the streamer's GIL
    (DESIGN section 5; benchmarks/bench_tui.py has the figures). Same calls, same messages:
    commands go down a pipe, messages come back on it and a reader thread posts them.
    Takes EngineAdapter's keyword arguments.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__()
        self.kwargs = kwargs
        self.lockstep = bool(kwargs.get("lockstep", False))
        self.connection = kwargs.get("connection") or ""
        self._proc = None
        self._conn = None
        self._reader: threading.Thread | None = None
        self._ready = threading.Event()
        self._state: dict = {}
        self._params: dict[str, float] = {}
        self._status = StatusSnapshot(link="connecting", mode="lockstep" if self.lockstep else "realtime")
        self._send_lock = threading.Lock()
        # multiprocessing's resource tracker passes stderr's descriptor to its own child: start it
        # now, before a running Textual app has replaced sys.stderr with a capture that has none.
        try:
            from multiprocessing import resource_tracker

            resource_tracker.ensure_running()
        except Exception:
            log.debug("resource tracker", exc_info=True)

    @classmethod
    def from_args(cls, args) -> "ProcessEngine":
        a = EngineAdapter.from_args(args)
        return cls(connection=a.connection or None, lockstep=a.lockstep, signing_key_path=a.signing_key_path,
                   log_dir=str(a.log_dir), record=a.record_at_start, vehicle_timeout_s=a.vehicle_timeout_s)

    def start(self) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        self._conn = parent
        self._proc = ctx.Process(target=_child_main, args=(child, self.kwargs), name="gcs-engine", daemon=True)
        self._proc.start()
        child.close()
        self._reader = threading.Thread(target=self._read, name="tui-engine-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        from gcs.tui.messages import from_wire

        conn = self._conn
        while True:
            try:
                kind, payload = conn.recv()
            except (EOFError, OSError):
                break
            if kind == "msg":
                msg = from_wire(payload)
                if isinstance(msg, StatusUpdate):
                    self._status = msg.status
                elif isinstance(msg, ParamValue):
                    self._params[msg.name] = msg.value
                self.post(msg)
            elif kind == "state":
                self._state = payload
                self.connection = payload.get("connection") or self.connection
                if payload.get("ready"):
                    self._ready.set()
            elif kind == "closed":
                break
        self._ready.set()

    def _call(self, name: str, *args) -> None:
        conn = self._conn
        if conn is None:
            self.post(LinkNotice(f"{name}: the engine is not running", "warning"))
            return
        with self._send_lock:
            try:
                conn.send(("call", name, args))
            except (OSError, BrokenPipeError):
                self.post(LinkNotice(f"{name}: the engine process has gone", "error"))

    def wait_ready(self, timeout_s: float) -> bool:
        return self._ready.wait(timeout_s)

    def close(self) -> None:
        conn, proc = self._conn, self._proc
        if conn is not None:
            with self._send_lock:
                try:
                    conn.send(("close",))
                except (OSError, BrokenPipeError):
                    pass
        if proc is not None:
            proc.join(10.0)
            if proc.is_alive():
                proc.terminate()
                proc.join(2.0)
        if self._reader is not None:
            self._reader.join(2.0)
        if conn is not None:
            conn.close()
        self._conn = None

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def status(self) -> StatusSnapshot:
        return self._status

    def param_values(self) -> dict[str, float]:
        return dict(self._params)

    @property
    def recording(self) -> str:
        return self._state.get("recording", "")

    @property
    def flying(self) -> bool:
        return bool(self._state.get("flying"))


def _forward(name: str):
    def method(self, *args):
        self._call(name, *args)

    method.__name__ = name
    method.__doc__ = f"Forwarded to the engine process's EngineAdapter.{name}."
    return method


for _name in _FORWARDED:
    setattr(ProcessEngine, _name, _forward(_name))
del _name
