"""The ground station's Textual app and its entry points.

    run_tui(args) -> int      `gcs` with no sub-command: fly screen on a live vehicle
    run_replay(path) -> int   `gcs replay LOG.mcap`: the replay screen, no vehicle (a file
                              that cannot be replayed: LogError before the screen opens)

`q` quits at once when disarmed and asks first while armed. A finished scenario's table
goes to the comparison screen (shown at once from the fly screen), one line to the log pane.

The app is the hub of the messages (gcs.tui.messages): the engine (gcs.engine) posts
them from its threads, the app updates its model (live plot store, parameter rows,
log history, status, flight results) and the screens draw from it. Plots redraw on
their own timer (TelemetryPlots), never per message.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from textual.app import App

from gcs.engine.interface import UiEngine
from gcs.engine.telemetry import PlotStore
from gcs.tui.keys import APP_KEYS
from gcs.tui.messages import (
    CommandDone,
    LinkNotice,
    ParamSetDone,
    ParamValue,
    PlotOrigin,
    ScenarioFinished,
    ScenarioResult,
    StatusSnapshot,
    StatusUpdate,
    TelemetryBatch,
    VehicleText,
    as_ui_message,
)
from gcs.tui.model import ParamRow, ParamState


class GroundStationApp(App):
    """The TUI. engine: a UiEngine (ProcessEngine or LocalEngine for a live vehicle; UiEngine() for none).

    replay: open this recording on the replay screen at start. plot_fps: plot redraw
    rate (0: only on demand, for snapshots). log_clock: time stamps in the log pane
    (off for snapshots). auto_compare: show the comparison view when a scenario ends.
    """

    CSS_PATH = "gcs.tcss"
    TITLE = "rdcdrc ground station"
    BINDINGS = APP_KEYS
    ENABLE_COMMAND_PALETTE = False

    def __init__(self, engine: UiEngine | None = None, *, replay: str | None = None, plot_fps: float = 12.0,
                 log_clock: bool = True, log_dir: str | Path = "logs", auto_compare: bool = True,
                 start: str = "fly", replay_speed: float = 1.0, replay_playing: bool = True) -> None:
        super().__init__()
        self.engine = engine if engine is not None else UiEngine()
        self.replay_path = replay
        self.plot_fps = plot_fps
        self.log_clock = log_clock
        self.log_dir = Path(log_dir)
        self.auto_compare = auto_compare
        self.start_screen = start
        self.replay_speed = replay_speed
        self.replay_playing = replay_playing
        self.live_store = PlotStore()
        self.status = StatusSnapshot(link="replay" if start == "replay" else "connecting")
        self.param_rows: dict[str, ParamRow] = {}
        self.log_history: list[tuple] = []
        self.results: list[ScenarioResult] = []
        self.telemetry_batches = 0
        self._gc_frozen = False

    # --- life cycle --------------------------------------------------------------------------

    def on_mount(self) -> None:
        from gcs.tui.screens.compare import CompareScreen
        from gcs.tui.screens.fly import FlyScreen
        from gcs.tui.screens.params import ParamsScreen

        self.install_screen(FlyScreen(), "fly")
        self.install_screen(ParamsScreen(), "params")
        self.install_screen(CompareScreen(), "compare")
        self.push_screen("fly")
        if self.replay_path is not None or self.start_screen == "replay":
            self.open_replay(self.replay_path)
        elif self.start_screen != "fly":
            self.switch_to(self.start_screen)
        self.engine.bind(self._post_engine_message)
        self.engine.start()
        self.set_timer(1.0, self._freeze_gc)

    def _freeze_gc(self) -> None:
        """Move what start-up built (Textual, the screens, the widgets) out of the collector's
        reach: each full collection then scans only what came after (~30 ms -> a few ms here,
        a skipped frame each time). Undone at exit."""
        if not self._gc_frozen:
            gc.freeze()
            self._gc_frozen = True

    def _post_engine_message(self, msg: object) -> object:
        """The engine's `post`: its dataclass as the Textual message of the same name (any thread)."""
        return self.post_message(as_ui_message(msg))

    def on_unmount(self) -> None:
        if self._gc_frozen:
            gc.unfreeze()
            self._gc_frozen = False
        self.engine.close()

    # --- navigation ----------------------------------------------------------------------------

    def switch_to(self, name: str) -> None:
        if name == "replay" and not self.is_screen_installed("replay"):
            self.open_replay(None)
            return
        if self.screen.id == name:
            return
        while len(self.screen_stack) > 1 and self.screen.is_modal:
            self.pop_screen()
        self.switch_screen(name)

    def open_replay(self, path: str | None) -> None:
        from gcs.tui.screens.replay import ReplayScreen

        if self.is_screen_installed("replay"):
            old = self.get_screen("replay")
            if self.screen is old:
                self.switch_screen("fly")
            self.uninstall_screen("replay")
        self.install_screen(ReplayScreen(path, speed=self.replay_speed, playing=self.replay_playing), "replay")
        self.switch_screen("replay")

    def action_switch(self, name: str) -> None:
        self.switch_to(name)

    async def action_quit(self) -> None:
        """q: quit at once when disarmed; while armed (or a scenario flies) ask first."""
        from gcs.tui.screens.dialogs import ConfirmQuit

        st = self.status
        if not (st.armed or self.engine.flying):
            self.exit()
            return
        if isinstance(self.screen, ConfirmQuit):
            return

        def chosen(yes: bool | None) -> None:
            if yes:
                self.exit()

        what = f"scenario {st.scenario} in flight" if st.scenario else "armed"
        self.push_screen(ConfirmQuit(what), chosen)

    def action_help(self) -> None:
        from gcs.tui.screens.help import HelpScreen

        if not isinstance(self.screen, HelpScreen):
            self.push_screen(HelpScreen())

    # --- the model ------------------------------------------------------------------------------

    def _screen(self, name: str):
        return self.get_screen(name) if self.is_screen_installed(name) else None

    def log_add(self, kind: str, sev_or_level, text: str, wall_ns: int = 0) -> None:
        entry = (kind, sev_or_level, text, wall_ns)
        self.log_history.append(entry)
        if len(self.log_history) > 1000:
            del self.log_history[:200]
        fly = self._screen("fly")
        if fly is not None and fly.is_mounted:
            from gcs.tui.widgets.logpane import LogPane

            panes = fly.query(LogPane)
            if panes:
                panes.first().add(*entry)

    def on_telemetry_batch(self, msg: TelemetryBatch) -> None:
        if msg.origin == "live":
            self.live_store.extend(msg.samples)
            self.telemetry_batches += 1

    def on_vehicle_text(self, msg: VehicleText) -> None:
        if msg.origin == "live":
            self.log_add("vehicle", msg.severity, msg.text, msg.wall_ns)

    def on_link_notice(self, msg: LinkNotice) -> None:
        self.log_add("gcs", msg.level, msg.text)
        if msg.level == "error" and msg.kind == "start":
            self.notify(msg.text, severity="error", timeout=8)

    def on_status_update(self, msg: StatusUpdate) -> None:
        self.status = msg.status
        fly = self._screen("fly")
        if fly is not None:
            fly.update_status()

    def on_plot_origin(self, msg: PlotOrigin) -> None:
        self.live_store.set_origin(msg.t_s)

    def on_param_value(self, msg: ParamValue) -> None:
        r = self.param_rows.setdefault(msg.name, ParamRow())
        r.value = msg.value
        if msg.name == "CTRL_TYPE" or msg.name == "CTRL_PRESET":
            name = _choice_name(msg.name, msg.value)
            if name is not None:
                if msg.name == "CTRL_TYPE":
                    self.status = replace(self.status, controller=name)
                else:
                    self.status = replace(self.status, preset=name)
                fly = self._screen("fly")
                if fly is not None:
                    fly.update_status()
        self._param_changed(msg.name)

    def on_param_set_done(self, msg: ParamSetDone) -> None:
        o = msg.outcome
        r = self.param_rows.setdefault(o.name, ParamRow())
        if o.value is not None:
            r.value = o.value
        r.requested = o.requested
        if o.accepted:
            r.state, r.reason = ParamState.ACCEPTED, ""
            self.log_add("gcs", "info", f"{o.name} = {o.value:.7g} accepted")
        else:
            r.state, r.reason = ParamState.REFUSED, o.reason
            why = o.reason or "the vehicle kept its value"
            self.log_add("gcs", "error", f"{o.name} = {o.requested:.7g} refused: {why}")
            self.notify(f"{o.name} = {o.requested:.7g} refused: {why}", severity="error", timeout=6)
        self._param_changed(o.name)

    def _param_changed(self, name: str) -> None:
        params = self._screen("params")
        if params is not None:
            params.update_param(name)

    def on_command_done(self, msg: CommandDone) -> None:
        self.log_add("gcs", "info" if msg.accepted else "warning", msg.text)
        if not msg.accepted:
            self.notify(msg.text, severity="warning", timeout=5)

    def on_scenario_finished(self, msg: ScenarioFinished) -> None:
        """A flight's error table goes to the comparison screen (shown at once from the fly
        screen, completed or not); the log pane gets one line pointing there."""
        r = msg.result
        self.results.append(r)
        ended = "ended" if r.ok else f"did not complete{f' ({r.error})' if r.error else ''}"
        self.log_add("gcs", "info" if r.ok else "warning",
                     f"scenario {r.scenario} / {r.controller.upper()} {ended}: its error table is on F5")
        compare = self._screen("compare")
        if compare is not None:
            compare.refresh_tables()
        if self.auto_compare and self.screen.id == "fly":
            self.switch_to("compare")


class _LogToPane(logging.Handler):
    """While the TUI runs, the `gcs` loggers' warnings go to its log pane, not to the terminal under it."""

    def __init__(self, app: App) -> None:
        super().__init__(logging.WARNING)
        self.app = app

    def emit(self, record: logging.LogRecord) -> None:
        try:
            level = "error" if record.levelno >= logging.ERROR else "warning"
            self.app.post_message(LinkNotice(record.getMessage(), level, "log"))
        except Exception:  # a log handler never raises
            self.handleError(record)


#: the project's loggers, whose records the TUI shows in its log pane
PROJECT_LOGGERS = ("gcs", "logio", "protocol", "runtime")


@contextlib.contextmanager
def logs_into(app: App, logger_names: tuple[str, ...] = PROJECT_LOGGERS) -> Iterator[None]:
    """While in the block, the named loggers' records go to the app's log pane only: a handler
    of its own on each, which stops passing them up to the root's (terminal) handlers; all
    undone on leaving. The root logger is not touched."""
    handler = _LogToPane(app)
    saved = []
    for name in logger_names:
        logger = logging.getLogger(name)
        saved.append((logger, logger.propagate))
        logger.addHandler(handler)
        logger.propagate = False
    try:
        yield
    finally:
        for logger, propagate in saved:
            logger.removeHandler(handler)
            logger.propagate = propagate


def _choice_name(param: str, value: float) -> str | None:
    """The controller (registry) or preset name of a CTRL_TYPE / CTRL_PRESET value, None if none."""
    from protocol.controllers import ControllerError
    from protocol.params import PRESET_NAMES, controller_name

    if param == "CTRL_TYPE":
        try:
            return controller_name(value)
        except ControllerError:
            return None
    return PRESET_NAMES[int(value)] if 0 <= int(value) < len(PRESET_NAMES) else None


def engine_kwargs(args: Any, front_ends: tuple[tuple[str, Any], ...] = ()) -> dict[str, Any]:
    """LocalEngine's keyword arguments from `gcs` command-line arguments (--connect, --lockstep,
    --signing-key, --log-dir, --record, --vehicle-timeout, --sitl-log-dir, --no-sitl-log; `front_ends` from the CLI: the
    embedded SITL writes its onboard log into the log folder, as `gcs fly`'s does)."""
    log_dir = getattr(args, "log_dir", None) or "logs"
    sitl_log_dir = None if getattr(args, "no_sitl_log", False) else (getattr(args, "sitl_log_dir", None) or log_dir)
    return dict(connection=getattr(args, "connect", None), lockstep=bool(getattr(args, "lockstep", False)),
                signing_key_path=getattr(args, "signing_key", None), log_dir=log_dir,
                record=bool(getattr(args, "record", False)), sitl_log_dir=sitl_log_dir,
                vehicle_timeout_s=float(getattr(args, "vehicle_timeout", 15.0) or 15.0),
                front_ends=tuple(front_ends), scenario_dirs=tuple(getattr(args, "scenario_dir", None) or ()) or None)


def run_tui(args: Any, front_ends: tuple[tuple[str, Any], ...] = ()) -> int:
    """`gcs` with no sub-command. args: --connect, --lockstep, --signing-key, --vehicle-timeout
    (and, if present, --log-dir, --record, --replay). Blocks until the user quits; returns 0."""
    replay = getattr(args, "replay", None) or getattr(args, "log", None)
    if replay:
        return run_replay(replay, args)
    # The engine (link, 200 Hz streamer, recorder) runs in a child process: rendering in this one
    # cannot hold its GIL (benchmarks/bench_tui.py). RDCDRC_TUI_ENGINE=thread keeps it in-process.
    engine: UiEngine
    if os.environ.get("RDCDRC_TUI_ENGINE", "process") == "thread":
        from gcs.engine.local import LocalEngine
        from runtime.realtime_policy import RealtimePolicy

        # this process is the entry point: the streamer's policy, never the UI's threads under SCHED_FIFO
        engine = LocalEngine(**engine_kwargs(args, front_ends), realtime=RealtimePolicy.ground_station(None))
    else:
        from gcs.engine.process import ProcessEngine

        engine = ProcessEngine(**engine_kwargs(args, front_ends))
    app = GroundStationApp(engine, log_dir=getattr(args, "log_dir", None) or "logs")
    with logs_into(app):
        app.run()
    return int(app.return_code or 0)


def check_replayable(path: str | Path) -> None:
    """Raise logio.errors.LogError (LogNotFoundError, NotMcapError, TruncatedLogError naming
    `gcs recover`, or not a GCS recording) when `path` cannot be replayed; the message is one
    line for the user."""
    from gcs.engine.replay import ReplaySource

    ReplaySource(path).close()


def run_replay(path: str | Path, args: Any = None) -> int:
    """`gcs replay LOG.mcap`: the replay screen on `path` (no vehicle). The file is checked
    first: a bad one raises LogError (the CLI prints its one line and exits 1), as every other
    command does with a bad file; returns the app's exit code."""
    check_replayable(path)
    app = GroundStationApp(UiEngine(), replay=str(path), start="replay",
                           log_dir=getattr(args, "log_dir", None) or Path(path).parent or "logs")
    with logs_into(app):
        app.run()
    return int(app.return_code or 0)
