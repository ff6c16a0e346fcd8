"""The replay screen: a recording's telemetry through the same messages and plots as live flight.

Playback runs on the vehicle's clock (gcs.engine.replay.VehicleClock: a lockstep recording
plays its 60 s in 60 s at x1, not in the ~11 s of wall time it took), the plots' x axis
in seconds since the arming, as on the live screen.

A thread worker owns the file (gcs.engine.replay.ReplayPlayer) and posts TelemetryBatch /
VehicleText messages to this screen, exactly the messages the live link produces; the
plots and the log pane are the fly screen's widgets. A missing, non-MCAP or truncated
file gives a message (no traceback); a truncated one offers `gcs recover`. The recording
being written (the engine's) is never offered for recovery: it plays from a temporary copy of its readable part (up to
its last flushed chunk), marked RECORDING.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import cast

from rich.text import Text
from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.message import Message
from textual.screen import Screen
from textual.widget import Widget
from textual.widgets import Button, Footer, OptionList, Static
from textual.widgets.option_list import Option
from textual.worker import get_current_worker

from gcs.engine.replay import (
    PERIODIC_EVENT_KINDS,
    ReplayEvent,
    ReplayPlayer,
    ReplayPosition,
    ReplaySource,
    describe_open_error,
    live_snapshot,
    read_events,
    recording_state,
)
from gcs.engine.telemetry import PlotStore
from gcs.tui.messages import LinkNotice, TelemetryBatch, VehicleText
from gcs.tui.model import GroundStation
from gcs.tui.screens.dialogs import Dialog
from gcs.tui.widgets.logpane import LogPane
from gcs.tui.widgets.plots import TelemetryPlots


class ReplayOpened(Message):
    """live: the recording is being written; what plays is its readable part, copied at `wall_s`."""

    def __init__(self, path: str, size: int, duration_s: float, metadata: dict, live: bool = False,
                 wall_s: float = 0.0) -> None:
        super().__init__()
        self.path, self.size, self.duration_s, self.metadata = path, size, duration_s, metadata
        self.live, self.wall_s = live, wall_s


class ReplayFailed(Message):
    def __init__(self, path: str, text: str, recoverable: bool) -> None:
        super().__init__()
        self.path, self.text, self.recoverable = path, text, recoverable


class ReplayMoved(Message):
    def __init__(self, position: ReplayPosition) -> None:
        super().__init__()
        self.position = position


class ReplayEvents(Message):
    def __init__(self, events: list[ReplayEvent]) -> None:
        super().__init__()
        self.events = events


class ReplayRecovered(Message):
    def __init__(self, path: str, text: str) -> None:
        super().__init__()
        self.path, self.text = path, text


def _clock(s: float) -> str:
    s = max(0.0, s)
    return f"{int(s) // 60:02d}:{s % 60:04.1f}"


class ReplayBar(Widget):
    DEFAULT_CSS = "ReplayBar { height: 2; background: $boost; }"

    def __init__(self) -> None:
        super().__init__(id="replaybar")
        self.name_text = ""
        self.size_bytes = 0
        self.pos: ReplayPosition | None = None
        self.note = ""
        self.extra = ""

    def render(self) -> Text:
        t = Text(no_wrap=True, overflow="ellipsis")
        t.append(" REPLAY ", "bold black on cyan")
        t.append(f" {self.name_text}", "bold")
        if self.size_bytes:
            t.append(f" {self.size_bytes / 1e6:.1f} MB", "dim")
        p = self.pos
        if p is not None:
            state = "\u25b6 playing" if p.playing else "\u23f8 paused"
            t.append(f"  {state} x{p.speed:g}", "bold green" if p.playing else "bold yellow")
            t.append(f"  {_clock(p.position_s)} / {_clock(p.duration_s)}")
            t.append(" vehicle clock", "dim")
            if p.armed:
                t.append(f"  armed +{p.since_origin_s:.1f} s", "bold")
            elif p.origin_s:
                t.append(f"  arms in {-p.since_origin_s:.1f} s", "dim")
        t.append("\n")
        if p is not None and p.duration_s > 0:
            width = 30
            k = int(round(width * min(1.0, max(0.0, p.position_s / p.duration_s))))
            t.append(" [" + "\u2501" * k + "\u25cf" + "\u2500" * (width - k) + "] ", "cyan")
        if self.note:
            t.append(self.note, "dim")
        if self.extra:
            t.append(f"  {self.extra}", "dim")
        return t


class ReplayScreen(Screen):
    """Replay of one recording (space play/pause, +/- speed, left/right seek 5 s, . step, n/N events)."""

    BINDINGS = [
        Binding("space", "play_pause", "Play/Pause", key_display="space"),
        Binding("plus,equals_sign", "speed(1)", "Faster", key_display="+"),
        Binding("minus", "speed(-1)", "Slower", key_display="-"),
        Binding("left", "seek(-5)", "-5 s", key_display="\u2190"),
        Binding("right", "seek(5)", "+5 s", key_display="\u2192"),
        Binding("full_stop", "step(1)", "Step", key_display="."),
        Binding("comma", "step(-1)", "Step back", show=False, key_display=","),
        Binding("n", "event(1)", "Next event"),
        Binding("N", "event(-1)", "Prev event", show=False),
        Binding("e", "events", "Events"),
        Binding("home", "home", "Start", show=False),
        Binding("o", "open", "Open"),
        Binding("v", "view", "View", show=False),
        Binding("x", "axis", "Axis", show=False),
        Binding("left_square_bracket", "window(-1)", "Window -", show=False, key_display="["),
        Binding("right_square_bracket", "window(1)", "Window +", show=False, key_display="]"),
    ]

    DEFAULT_CSS = """
    ReplayScreen #error { display: none; height: auto; border: thick $error; padding: 1 2; margin: 1 2; }
    ReplayScreen.failed #error { display: block; }
    ReplayScreen.failed TelemetryPlots { display: none; }
    ReplayScreen #error Horizontal { height: auto; margin-top: 1; }
    ReplayScreen #error Button { margin-right: 2; }
    """

    @property
    def station(self) -> GroundStation:
        """The app's model (gcs.tui.model)."""
        return cast(GroundStation, self.app)

    def __init__(self, path: str | Path | None, *, speed: float = 1.0, playing: bool = True,
                 fps: float | None = None, tick_s: float = 1 / 30) -> None:
        super().__init__(name="replay", id="replay")
        self.path = str(path) if path is not None else None
        self.store = PlotStore()
        self.start_speed = speed
        self.start_playing = playing
        self.fps = fps
        self.tick_s = tick_s
        self.player: ReplayPlayer | None = None
        self.events: list[ReplayEvent] = []
        self.position: ReplayPosition | None = None
        self.error_text = ""
        self.recoverable = False
        self.live = False  #: what plays is the readable part of a recording still being written
        self.batches = 0
        self._tmp: str | None = None  # the live snapshots' temporary folder

    def compose(self) -> ComposeResult:
        yield ReplayBar()
        with Vertical(id="error"):
            yield Static("", id="error-text")
            with Horizontal():
                yield Button("Recover (gcs recover)", id="recover", variant="warning")
                yield Button("Open another file", id="open-other")
        yield TelemetryPlots(self.store, fps=self.fps if self.fps is not None else self.station.plot_fps, id="plots")
        yield LogPane(id="log", clock=self.station.log_clock)
        yield Footer()

    def on_unmount(self) -> None:
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def on_mount(self) -> None:
        self.query_one(LogPane).border_title = "Recorded messages and events"
        if self.path is None:
            self.call_after_refresh(self.action_open)
        else:
            self.open(self.path)

    @property
    def plots(self) -> TelemetryPlots:
        return self.query_one(TelemetryPlots)

    # --- opening ------------------------------------------------------------------------------

    def open(self, path: str) -> None:
        self.path = path
        self.remove_class("failed")
        bar = self.query_one(ReplayBar)
        bar.name_text, bar.note, bar.pos = Path(path).name, "opening...", None
        bar.refresh()
        self.store.clear()
        self.player = None
        self.events = []
        self._play(path, self.station.engine.recording)

    @work(thread=True, exclusive=True, group="replay", exit_on_error=False)
    def _play(self, path: str, live_path: str = "") -> None:
        worker = get_current_worker()
        readable = path
        live = recording_state(path, live_path) == "live"
        try:
            if live:
                if self._tmp is None:
                    self._tmp = tempfile.mkdtemp(prefix="gcs-live-")
                readable = str(live_snapshot(path, self._tmp))
            source = ReplaySource(readable)
        except Exception as exc:  # shown on the screen, never a traceback
            if live:
                self.post_message(ReplayFailed(path, f"{Path(path).name} is being recorded and nothing of it is "
                                               f"readable yet ({exc}); its chunks reach the disk each second: "
                                               "open it again in a moment", False))
                return
            text, recoverable = describe_open_error(exc)
            self.post_message(ReplayFailed(path, text, recoverable))
            return
        try:
            self.post_message(ReplayOpened(path, source.size, (source.vehicle_end_ns - source.vehicle_start_ns) / 1e9,
                                           source.metadata, live, time.time()))
            self._load_events(readable)
            player = ReplayPlayer(source, self._emit, window_s=self.plots.window_s, speed=self.start_speed,
                                  playing=self.start_playing, tick_s=self.tick_s)
            self.player = player
            player.run(lambda: worker.is_cancelled)
        except Exception as exc:
            text, _ = describe_open_error(exc)
            self.post_message(ReplayFailed(path, text, True))
        finally:
            source.close()

    @work(thread=True, group="replay-events", exit_on_error=False)
    def _load_events(self, path: str) -> None:
        try:
            events = read_events(path)
        except Exception as exc:
            self.post_message(LinkNotice(f"events: {exc}", "warning"))
            return
        self.post_message(ReplayEvents(events))

    def _emit(self, kind: str, *payload) -> None:
        """Worker thread -> messages (the same TelemetryBatch/VehicleText as live telemetry)."""
        if kind == "samples":
            samples, reset = payload
            self.post_message(TelemetryBatch(samples, "replay", reset=reset))
        elif kind == "texts":
            for log_ns, sev, text in payload[0]:
                self.post_message(VehicleText(sev, text, log_ns, "replay"))
        elif kind == "events":
            for log_ns, event in payload[0]:
                if event.kind in PERIODIC_EVENT_KINDS:  # once a second: the live log pane does not show them either
                    continue
                self.post_message(LinkNotice(f"[{event.kind}] {event.text}", "info", "replay-event", log_ns))
        elif kind == "position":
            self.post_message(ReplayMoved(payload[0]))

    # --- messages ---------------------------------------------------------------------------------

    def on_telemetry_batch(self, msg: TelemetryBatch) -> None:
        msg.stop()
        if msg.reset:
            self.store.clear()
        self.store.extend(msg.samples)
        self.batches += 1

    def on_vehicle_text(self, msg: VehicleText) -> None:
        msg.stop()
        self.query_one(LogPane).add("vehicle", msg.severity, msg.text, msg.wall_ns)

    def on_link_notice(self, msg: LinkNotice) -> None:
        msg.stop()
        self.query_one(LogPane).add("gcs", msg.level, msg.text, msg.wall_ns)

    def on_replay_opened(self, msg: ReplayOpened) -> None:
        bar = self.query_one(ReplayBar)
        bar.size_bytes = msg.size
        meta = msg.metadata
        bits = [meta.get("scenario", ""), meta.get("controller", ""), meta.get("baselines", "")]
        bar.note = " ".join(b for b in bits if b) or "recording"
        self.live = msg.live
        if msg.live:
            at = time.strftime("%H:%M:%S", time.localtime(msg.wall_s))
            bar.note = f"\u25cf RECORDING: read to its last flushed chunk at {at} (o opens it again for more)"
        bar.refresh()

    def on_replay_failed(self, msg: ReplayFailed) -> None:
        self.error_text = msg.text
        self.recoverable = msg.recoverable
        self.add_class("failed")
        text = Text()
        text.append("Cannot replay this file\n", "bold")
        text.append(msg.text)
        if msg.recoverable:
            text.append("\n\nThe recording ends early (the ground station was killed?). "
                        "Recovery writes a repaired copy beside it (LOG.recovered.mcap) and opens it.")
        self.query_one("#error-text", Static).update(text)
        self.query_one("#recover", Button).display = msg.recoverable
        bar = self.query_one(ReplayBar)
        bar.note = "cannot open"
        bar.refresh()
        self.query_one("#recover" if msg.recoverable else "#open-other", Button).focus()

    def on_replay_moved(self, msg: ReplayMoved) -> None:
        self.position = msg.position
        self.store.set_origin(msg.position.origin_s)
        bar = self.query_one(ReplayBar)
        bar.pos = msg.position
        bar.extra = self._view_text()
        bar.refresh()

    def on_replay_events(self, msg: ReplayEvents) -> None:
        self.events = msg.events

    def on_replay_recovered(self, msg: ReplayRecovered) -> None:
        self.station.log_add("gcs", "info", msg.text)
        self.query_one(LogPane).add("gcs", "info", msg.text)
        self.open(msg.path)

    @on(Button.Pressed, "#recover")
    def _recover_pressed(self) -> None:
        self._recover(self.path)

    @on(Button.Pressed, "#open-other")
    def _open_other(self) -> None:
        self.action_open()

    @work(thread=True, exclusive=True, group="recover", exit_on_error=False)
    def _recover(self, path: str) -> None:
        from gcs.recover import recover

        try:
            res = recover(path)
        except Exception as exc:
            self.post_message(ReplayFailed(path, f"recovery failed: {exc}", False))
            return
        self.post_message(ReplayRecovered(str(res.output), f"recovered {res.messages} messages into {res.output}"
                                          f" ({res.bytes_discarded} bytes of a cut tail dropped)"))

    # --- actions ------------------------------------------------------------------------------------

    def _view_text(self) -> str:
        p = self.plots
        axis = "all" if p.focus_axis is None else ("roll", "pitch", "yaw")[p.focus_axis]
        return f"win {p.window_s:g}s axis {axis}"

    def action_play_pause(self) -> None:
        if self.player:
            self.player.toggle()

    def action_speed(self, step: int) -> None:
        if self.player:
            self.player.change_speed(step)

    def action_seek(self, seconds: float) -> None:
        if self.player:
            self.player.seek_relative(seconds)

    def action_step(self, frames: int) -> None:
        if self.player:
            self.player.step(frames)

    def action_home(self) -> None:
        if self.player:
            self.player.seek(self.player.source.start_ns)

    def action_event(self, direction: int) -> None:
        if not self.player or not self.events:
            self.notify("no events in this recording" if self.player else "nothing open")
            return
        cur = self.player.cursor_ns
        if direction > 0:
            nxt = [e for e in self.events if e.log_ns > cur + 1_000_000]
            target = nxt[0] if nxt else None
        else:
            prv = [e for e in self.events if e.log_ns < cur - 1_000_000]
            target = prv[-1] if prv else None
        if target is None:
            self.notify("no further event")
            return
        self.player.seek(target.log_ns)
        self.query_one(LogPane).add("gcs", "info", f"jump to {target.kind}: {target.text}")

    def action_events(self) -> None:
        if not self.events or not self.player:
            self.notify("no events in this recording")
            return

        def chosen(log_ns: int | None) -> None:
            if log_ns is not None and self.player:
                self.player.seek(log_ns)

        src = self.player.source
        self.app.push_screen(EventPicker(self.events, lambda log_ns: (src.clock.vehicle_at(log_ns)
                                                                      - src.vehicle_start_ns) / 1e9), chosen)

    def action_open(self) -> None:
        from gcs.tui.screens.dialogs import LogPicker

        def chosen(path: str | None) -> None:
            if path:
                self.workers.cancel_group(self, "replay")
                self.open(path)
            elif self.path is None:
                self.station.switch_to("fly")

        self.app.push_screen(LogPicker(self.station.log_dir, live=self.station.engine.recording), chosen)

    async def action_view(self) -> None:
        await self.plots.cycle_group()

    async def action_axis(self) -> None:
        await self.plots.cycle_axis()

    def action_window(self, step: int) -> None:
        w = self.plots.change_window(step)
        if self.player:
            self.player.window_s = w


class EventPicker(Dialog):
    """Jump to one of the recording's events; at_s(log_ns) gives the time shown (the replay
    bar's: seconds into the recording on the vehicle's clock)."""

    def __init__(self, events: list[ReplayEvent], at_s: Callable[[int], float]) -> None:
        super().__init__()
        self.events = events
        self.at_s = at_s

    def compose(self) -> ComposeResult:
        opts = [Option(f"{self.at_s(e.log_ns):8.2f} s  {e.kind:<15} {e.text}", id=str(e.log_ns))
                for e in self.events[:500]]
        with Vertical(classes="dialog"):
            yield Static("[b]Jump to an event[/b]  (Enter jumps, Esc cancels)")
            yield OptionList(*opts)

    def on_mount(self) -> None:
        self.query_one(OptionList).focus()

    @on(OptionList.OptionSelected)
    def _picked(self, ev: OptionList.OptionSelected) -> None:
        self.dismiss(int(str(ev.option.id)))
