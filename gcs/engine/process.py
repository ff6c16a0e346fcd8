"""The engine in a child process: `ProcessEngine` (docs/architecture.md, "Timing and threads").

The whole ground station (LocalEngine and its GcsSession: link, 200 Hz streamer,
recorder) runs in a child process, so the TUI's pure-Python rendering cannot hold the
streamer's GIL (benchmarks/bench_tui.py has the figures). The same calls and the same
messages as LocalEngine: each call goes down a pipe as one typed request (a dataclass
below), the child's messages come back as typed replies and a reader thread posts them.
The child dies with its parent however the parent dies, and its SITL with it (see child_main).
"""

from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass
from multiprocessing import resource_tracker
from typing import Any

from gcs.engine.interface import UiEngine
from gcs.engine.local import LocalEngine
from gcs.engine.messages import EngineMessage, LinkNotice, ParamValue, StatusSnapshot, StatusUpdate
from runtime.priority import (
    ENGINE_NICE,
    ENGINE_THREAD_FIFO,
    UI_NICE,
    Renice,
    restore,
    set_priority,
    shift_priority,
)
from runtime.realtime_policy import RealtimePolicy

log = logging.getLogger(__name__)

#: the project's loggers in the child, whose warnings reach the TUI's log pane (its stderr is the
#: terminal the TUI draws on: nothing may print there)
CHILD_LOGGERS = ("gcs", "logio", "protocol", "runtime")


# --- requests: parent -> child (one per UiEngine call) ---------------------------------------


@dataclass(frozen=True, slots=True)
class Arm:
    on: bool


@dataclass(frozen=True, slots=True)
class RunScenario:
    name_or_path: str


@dataclass(frozen=True, slots=True)
class StopScenario:
    pass


@dataclass(frozen=True, slots=True)
class SetReference:
    roll_deg: float
    pitch_deg: float
    yaw_deg: float


@dataclass(frozen=True, slots=True)
class Disturb:
    key: str


@dataclass(frozen=True, slots=True)
class SetParam:
    name: str
    value: float


@dataclass(frozen=True, slots=True)
class FetchParams:
    pass


@dataclass(frozen=True, slots=True)
class SetController:
    name: str


@dataclass(frozen=True, slots=True)
class SetPreset:
    name: str


@dataclass(frozen=True, slots=True)
class ToggleRecording:
    pass


@dataclass(frozen=True, slots=True)
class Close:
    """End the child: its engine closes, then it answers Closed."""


Request = (Arm | RunScenario | StopScenario | SetReference | Disturb | SetParam | FetchParams | SetController
           | SetPreset | ToggleRecording | Close)


def dispatch(engine: UiEngine, req: Request) -> None:
    """Perform one request on the child's engine (Close is the caller's)."""
    match req:
        case Arm(on):
            engine.arm(on)
        case RunScenario(name_or_path):
            engine.run_scenario(name_or_path)
        case StopScenario():
            engine.stop_scenario()
        case SetReference(roll, pitch, yaw):
            engine.set_reference_deg(roll, pitch, yaw)
        case Disturb(key):
            engine.disturbance(key)
        case SetParam(name, value):
            engine.set_param(name, value)
        case FetchParams():
            engine.fetch_params()
        case SetController(name):
            engine.set_controller(name)
        case SetPreset(name):
            engine.set_preset(name)
        case ToggleRecording():
            engine.toggle_recording()
        case _:
            raise TypeError(f"not an engine request: {req!r}")


# --- replies: child -> parent -------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class EngineState:
    """The child engine's state, sent before every status update."""

    ready: bool
    recording: str
    flying: bool
    connection: str
    error: str


@dataclass(frozen=True, slots=True)
class Posted:
    """A message the child's engine posted (a gcs.engine.messages dataclass: picklable as it is)."""

    message: EngineMessage


@dataclass(frozen=True, slots=True)
class Closed:
    pass


@dataclass(frozen=True, slots=True)
class Priority:
    """The child's first reply: whether its threads run at nice `nice` (runtime.priority); if not
    (`error` says why), the parent's threads give way instead."""

    nice: int
    applied: bool
    error: str = ""


Reply = EngineState | Posted | Closed | Priority


class _LogToParent(logging.Handler):
    """The child's warnings and errors, shown in the TUI's log pane."""

    def __init__(self, post) -> None:
        super().__init__(logging.WARNING)
        self._post = post

    def emit(self, record: logging.LogRecord) -> None:
        try:
            level = "error" if record.levelno >= logging.ERROR else "warning"
            self._post(LinkNotice(record.getMessage(), level, "log"))
        except Exception:  # a log handler never raises
            self.handleError(record)


def child_main(conn: Any, kwargs: dict, parent_pid: int | None = None, engine_nice: int | None = ENGINE_NICE,
               engine_fifo: int | None = ENGINE_THREAD_FIFO) -> None:
    """The engine's process: a LocalEngine whose messages go back through `conn`.

    It dies with the TUI however the TUI dies: PR_SET_PDEATHSIG (SIGTERM) from its first
    line, and should the TUI have died before that line ran (a SIGKILL during start-up), the
    parent it was started by is no longer its parent: it leaves at once. Its embedded SITL is
    started by its "tui-engine" thread, which lives as long as this process, with a death
    signal of its own (gcs.embedded), so it goes too.

    Before any thread starts, its priority goes to `engine_nice` (runtime.priority; None: left
    as it is) and the first reply says whether that was permitted; once it streams in real time
    its threads go SCHED_FIFO at `engine_fifo` (None: never).
    """
    from gcs.embedded import set_parent_death_signal

    set_parent_death_signal()
    if parent_pid is not None and os.getppid() != parent_pid:
        return  # the TUI died before the death signal was armed
    if engine_nice is not None:
        done = set_priority(engine_nice)
        conn.send(Priority(engine_nice, done.applied, done.error))
    send_lock = threading.Lock()
    # this process is the engine's own: its entry point's real-time policy covers all its threads
    eng = LocalEngine(**{"manage_gc": True, "realtime": RealtimePolicy.ground_station(engine_fifo), **kwargs})

    def send(item: Reply) -> None:
        with send_lock:
            try:
                conn.send(item)
            except (OSError, EOFError):  # the parent has gone
                pass

    def post(msg) -> None:
        if isinstance(msg, StatusUpdate):
            send(EngineState(eng.ready, eng.recording, eng.flying, eng.connection, eng.start_error))
        send(Posted(msg))

    handler = _LogToParent(post)
    loggers = [logging.getLogger(name) for name in CHILD_LOGGERS]
    for logger in loggers:
        logger.addHandler(handler)
    eng.bind(post)
    eng.start()
    try:
        while True:
            try:
                req = conn.recv()
            except (EOFError, OSError):
                break
            if isinstance(req, Close):
                break
            try:
                dispatch(eng, req)
            except Exception as exc:  # shown in the UI
                post(LinkNotice(f"{type(req).__name__}: {exc}", "error"))
    finally:
        eng.close()
        for logger in loggers:
            logger.removeHandler(handler)
        send(Closed())


class ProcessEngine(UiEngine):
    """LocalEngine in a child process (see the module doc). Takes LocalEngine's keyword arguments,
    and (runtime.priority) engine_nice: the child's nice value (None: as it is); ui_nice: should
    the child's not be permitted, this process's threads run that much nicer (0: never) until
    close(); engine_fifo: the child's threads' SCHED_FIFO priority while it streams in real time
    (None: never)."""

    def __init__(self, *, engine_nice: int | None = ENGINE_NICE, ui_nice: int = UI_NICE,
                 engine_fifo: int | None = ENGINE_THREAD_FIFO, **kwargs: Any) -> None:
        super().__init__()
        self.kwargs = kwargs
        self.engine_nice = engine_nice
        self.engine_fifo = engine_fifo
        self.ui_nice = int(ui_nice)
        self.priority: Priority | None = None  #: the child's answer
        self.renice = Renice()  #: what was done to this process's priority
        self.lockstep = bool(kwargs.get("lockstep", False))
        self.connection = kwargs.get("connection") or ""
        #: the folders its scenario files may come from (LocalEngine's scenario_dirs; the TUI's picker lists them)
        self.scenario_dirs: tuple[str, ...] = tuple(kwargs.get("scenario_dirs") or ("scenarios",))
        self._proc: Any = None
        self._conn: Any = None
        self._reader: threading.Thread | None = None
        self._ready = threading.Event()
        self._state = EngineState(False, "", False, self.connection, "")
        self._params: dict[str, float] = {}
        self._status = StatusSnapshot(link="connecting", mode="lockstep" if self.lockstep else "realtime")
        self._send_lock = threading.Lock()
        # multiprocessing's resource tracker passes stderr's descriptor to its own child: start it
        # now, before a running Textual app (whose on_mount calls start) has replaced sys.stderr
        # with a capture that has none.
        resource_tracker.ensure_running()

    def start(self) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        self._conn = parent
        args = (child, self.kwargs, os.getpid(), self.engine_nice, self.engine_fifo)
        self._proc = ctx.Process(target=child_main, args=args, name="gcs-engine", daemon=True)
        self._proc.start()
        child.close()
        self._reader = threading.Thread(target=self._read, name="tui-engine-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        conn = self._conn
        while True:
            try:
                reply = conn.recv()
            except (EOFError, OSError):
                break
            if isinstance(reply, Posted):
                msg = reply.message
                if isinstance(msg, StatusUpdate):
                    self._status = msg.status
                elif isinstance(msg, ParamValue):
                    self._params[msg.name] = msg.value
                self.post(msg)
            elif isinstance(reply, EngineState):
                self._state = reply
                self.connection = reply.connection or self.connection
                if reply.ready:
                    self._ready.set()
            elif isinstance(reply, Priority):
                self.priority = reply
                if not reply.applied and self.ui_nice > 0:
                    self.renice = shift_priority(self.ui_nice)
            elif isinstance(reply, Closed):
                break
        self._ready.set()

    def _request(self, req: Request) -> None:
        conn = self._conn
        if conn is None:
            self.post(LinkNotice(f"{type(req).__name__}: the engine is not running", "warning"))
            return
        with self._send_lock:
            try:
                conn.send(req)
            except OSError:
                self.post(LinkNotice(f"{type(req).__name__}: the engine process has gone", "error"))

    def wait_ready(self, timeout_s: float) -> bool:
        return self._ready.wait(timeout_s)

    def close(self) -> None:
        conn, proc = self._conn, self._proc
        if conn is not None:
            with self._send_lock:
                try:
                    conn.send(Close())
                except OSError:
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
        if self.renice.before:
            restore(self.renice)
            self.renice = Renice()

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def status(self) -> StatusSnapshot:
        return self._status

    def param_values(self) -> dict[str, float]:
        return dict(self._params)

    @property
    def recording(self) -> str:
        return self._state.recording

    @property
    def flying(self) -> bool:
        return self._state.flying

    def arm(self, on: bool) -> None:
        self._request(Arm(bool(on)))

    def run_scenario(self, name_or_path: str) -> None:
        self._request(RunScenario(str(name_or_path)))

    def stop_scenario(self) -> None:
        self._request(StopScenario())

    def set_reference_deg(self, roll_deg: float, pitch_deg: float, yaw_deg: float) -> None:
        self._request(SetReference(float(roll_deg), float(pitch_deg), float(yaw_deg)))

    def disturbance(self, key: str) -> None:
        self._request(Disturb(key))

    def set_param(self, name: str, value: float) -> None:
        self._request(SetParam(name, float(value)))

    def fetch_params(self) -> None:
        self._request(FetchParams())

    def set_controller(self, name: str) -> None:
        self._request(SetController(name))

    def set_preset(self, name: str) -> None:
        self._request(SetPreset(name))

    def toggle_recording(self) -> None:
        self._request(ToggleRecording())
