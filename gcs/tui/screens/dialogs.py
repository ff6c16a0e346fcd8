"""Modal dialogs: scenario and log file pickers (filtered as you type), controller/preset
choice, parameter editor, the quit question while armed.

Directory listings run in thread workers (the UI never waits on the file system).
"""

from __future__ import annotations

import time
from pathlib import Path

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Label, OptionList, Static
from textual.widgets.option_list import Option

from protocol.controllers import controllers
from protocol.params import PRESET_NAMES, ParamSpec
from protocol.scenario import builtin_scenario_names


class Dialog(ModalScreen):
    BINDINGS = [Binding("escape", "cancel", "Cancel")]

    def action_cancel(self) -> None:
        self.dismiss(None)


class FilterPicker(Dialog):
    """A list filtered as you type: the typed words (any case) must all be in an entry;
    up/down move the highlight, Enter opens what is highlighted (or, when nothing matches,
    the typed text as a path), Esc cancels. Entries come from `entries()` and, later, from
    `add_entries` (a scan in a worker)."""

    HEADING = ""  #: the dialog's first line (markup)
    PLACEHOLDER = "type to filter, or a path"
    BINDINGS = [
        Binding("escape", "cancel", "Cancel"),
        Binding("down", "move(1)", "Down", show=False),
        Binding("up", "move(-1)", "Up", show=False),
        Binding("pagedown", "move(10)", "Page down", show=False),
        Binding("pageup", "move(-10)", "Page up", show=False),
    ]

    def __init__(self) -> None:
        super().__init__()
        self.heading = self.HEADING
        self._entries: list[tuple[str, str]] = []  # (label, value)

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label(self.heading)
            yield Input(placeholder=self.PLACEHOLDER, id="filter")
            yield OptionList(id="choices")
            yield Static("", classes="hint", id="hint")

    def on_mount(self) -> None:
        self._entries = list(self.entries())
        self._refilter()
        self.query_one("#filter", Input).focus()

    def entries(self) -> list[tuple[str, str]]:
        """The first entries (label, value), before any scan."""
        return []

    def add_entries(self, rows: list[tuple[str, str]]) -> None:
        self._entries += rows
        self._refilter()

    @property
    def typed(self) -> str:
        return self.query_one("#filter", Input).value.strip()

    def matches(self) -> list[tuple[str, str]]:
        words = self.typed.lower().split()
        return [(label, value) for label, value in self._entries
                if all(w in label.lower() or w in value.lower() for w in words)]

    def _refilter(self) -> None:
        ol = self.query_one("#choices", OptionList)
        ol.clear_options()
        shown = self.matches()
        ol.add_options([Option(label, id=value) for label, value in shown])
        if shown:
            ol.highlighted = 0
        self.show_hint(len(shown))

    def show_hint(self, shown: int) -> None:
        hint = self.query_one("#hint", Static)
        if shown:
            hint.update(f"{shown} of {len(self._entries)}: Enter opens the highlighted one")
        elif self.typed:
            hint.update(f"nothing matches {self.typed!r}: Enter opens it as a path")
        else:
            hint.update("nothing to choose: type a path")

    @on(Input.Changed, "#filter")
    def _changed(self, ev: Input.Changed) -> None:
        self._refilter()

    def action_move(self, step: int) -> None:
        ol = self.query_one("#choices", OptionList)
        if ol.option_count == 0:
            return
        cur = ol.highlighted if ol.highlighted is not None else -1
        ol.highlighted = max(0, min(ol.option_count - 1, cur + step))

    def highlighted_value(self) -> str | None:
        ol = self.query_one("#choices", OptionList)
        if ol.highlighted is None or ol.option_count == 0:
            return None
        return str(ol.get_option_at_index(ol.highlighted).id)

    @on(Input.Submitted, "#filter")
    def _submitted(self, ev: Input.Submitted) -> None:
        value = self.highlighted_value()
        if value is not None:
            self.dismiss(value)
        elif self.typed:
            self.dismiss(self.typed)

    @on(OptionList.OptionSelected)
    def _picked(self, ev: OptionList.OptionSelected) -> None:
        self.dismiss(str(ev.option.id))


class ScenarioPicker(FilterPicker):
    """Choose a scenario: the shipped ones, a .toml in the scenario folders (gcs --scenario-dir; default
    scenarios/: the engine flies files from there only, gcs.engine.scenario_files), or a typed path."""

    HEADING = "[b]Run a scenario[/b]  (type to filter, Enter runs the highlighted one, Esc cancels)"
    PLACEHOLDER = "type to filter (e.g. 2), or the path of a scenario .toml file"

    def __init__(self, folders: tuple[str, ...] = ("scenarios",)) -> None:
        super().__init__()
        self.folders = folders

    def entries(self) -> list[tuple[str, str]]:
        return [(f"{n}  (shipped)", n) for n in builtin_scenario_names()]

    def on_mount(self) -> None:
        super().on_mount()
        self._scan()

    @work(thread=True, exclusive=True)
    def _scan(self) -> None:
        found: list[str] = []
        for folder in self.folders:
            try:
                found += sorted(str(p) for p in Path(folder).glob("*.toml") if p.name != "pyproject.toml")
            except OSError:
                continue
        self.app.call_from_thread(self.add_entries, [(p, p) for p in found])


def _size(n: int) -> str:
    return f"{n / 1e6:7.1f} MB" if n >= 1e5 else f"{n / 1e3:7.1f} kB"


class LogPicker(FilterPicker):
    """Choose a recording to replay: the .mcap files of the log folder (newest first) or a
    typed path. The one being written (`live`, the engine's recording) is marked
    "recording now": it opens readable up to its last flushed chunk, never as a file to
    recover; one without its footer otherwise is marked for recovery."""

    PLACEHOLDER = "type to filter, or the path of an .mcap recording"

    def __init__(self, folder: str | Path = "logs", live: str = "") -> None:
        super().__init__()
        self.folder = Path(folder)
        self.live = live
        self.heading = f"[b]Replay a recording[/b] from {self.folder}/  (type to filter, Enter opens, Esc cancels)"

    def on_mount(self) -> None:
        super().on_mount()
        self.query_one("#hint", Static).update("scanning...")
        self._scan()

    @work(thread=True, exclusive=True)
    def _scan(self) -> None:
        from gcs.engine.replay import recording_state

        rows = []
        try:
            for p in self.folder.glob("*.mcap"):
                try:
                    st = p.stat()
                except OSError:
                    continue
                rows.append((st.st_mtime, p, st.st_size, recording_state(p, self.live)))
        except OSError:
            pass
        rows.sort(reverse=True)
        out = []
        for mtime, p, size, state in rows[:200]:
            when = time.strftime("%Y-%m-%d %H:%M", time.localtime(mtime))
            note = {"live": "  \u25cf recording now", "cut": "  no footer (recover)"}.get(state, "")
            out.append((f"{p.name:<40} {_size(size)}  {when}{note}", str(p)))
        self.app.call_from_thread(self.add_entries, out)

    def show_hint(self, shown: int) -> None:
        if not self._entries and not self.typed:
            self.query_one("#hint", Static).update(f"no .mcap recordings in {self.folder}/: type a path")
            return
        super().show_hint(shown)


class ConfirmQuit(Dialog):
    """q while armed: quit only when the user says so (y / Enter on Quit); n or Esc stays."""

    BINDINGS = [Binding("escape,n", "cancel", "Stay"), Binding("y", "quit_now", "Quit")]

    def __init__(self, what: str) -> None:
        super().__init__()
        self.what = what

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label(f"[b]Quit while {self.what}?[/b]")
            yield Static("Quitting disarms the vehicle and closes the link; a scenario in flight stops and "
                         "its table is lost.", classes="warn")
            yield OptionList(Option("Stay (n, Esc)", id="stay"), Option("Quit (y)", id="quit"), id="choices")

    def on_mount(self) -> None:
        self.query_one(OptionList).focus()

    def action_quit_now(self) -> None:
        self.dismiss(True)

    def action_cancel(self) -> None:
        self.dismiss(False)

    @on(OptionList.OptionSelected)
    def _picked(self, ev: OptionList.OptionSelected) -> None:
        self.dismiss(ev.option.id == "quit")


class ControllerPicker(Dialog):
    """Choose the controller (CTRL_TYPE) or the baselines' preset (CTRL_PRESET)."""

    def __init__(self, controller: str | None, preset: str | None, armed: bool) -> None:
        super().__init__()
        self.controller = controller
        self.preset = preset
        self.armed = armed

    def compose(self) -> ComposeResult:
        opts = [Option(f"controller {c.title}{'   (now)' if c.name == self.controller else ''}",
                       id=f"controller:{c.name}") for c in controllers()]
        opts += [Option(f"preset {n}{'   (now)' if n == self.preset else ''}", id=f"preset:{n}") for n in PRESET_NAMES]
        with Vertical(classes="dialog"):
            yield Label("[b]Controller and baseline preset[/b]  (sent as PARAM_SET; Esc cancels)")
            if self.armed:
                yield Static("Armed: the vehicle refuses CTRL_TYPE and CTRL_PRESET while armed; "
                             "its reason will show in the log.", classes="warn")
            yield OptionList(*opts)

    def on_mount(self) -> None:
        self.query_one(OptionList).focus()

    @on(OptionList.OptionSelected)
    def _picked(self, ev: OptionList.OptionSelected) -> None:
        kind, name = str(ev.option.id).split(":", 1)
        self.dismiss((kind, name))


class ParamEditor(Dialog):
    """Edit one parameter: Enter sends PARAM_SET with the typed value."""

    def __init__(self, spec: ParamSpec, value: float | None) -> None:
        super().__init__()
        self.spec = spec
        self.value = value

    def compose(self) -> ComposeResult:
        s = self.spec
        cur = "unknown" if self.value is None else f"{self.value:.7g}"
        with Vertical(classes="dialog"):
            yield Label(f"[b]{s.name}[/b]  {s.unit}".rstrip())
            yield Static(s.description, classes="hint")
            yield Static(f"range {s.range_text()} {s.unit}   default {s.default:.7g}   vehicle {cur}".rstrip())
            yield Input(value="" if self.value is None else f"{self.value:.7g}", id="value")
            yield Static("Enter sends PARAM_SET, Esc cancels", classes="hint", id="err")

    def on_mount(self) -> None:
        self.query_one(Input).focus()

    @on(Input.Submitted)
    def _submit(self, ev: Input.Submitted) -> None:
        try:
            v = float(ev.value.strip())
        except ValueError:
            err = self.query_one("#err", Static)
            err.set_classes("error")
            err.update(f"{ev.value.strip()!r} is not a number")
            return
        self.dismiss(v)
