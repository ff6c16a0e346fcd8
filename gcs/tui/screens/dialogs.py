"""Modal dialogs: scenario and log file pickers, controller/preset choice, parameter editor.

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

from protocol.params import CONTROLLER_NAMES, PRESET_NAMES, ParamSpec
from protocol.scenario import builtin_scenario_names


class Dialog(ModalScreen):
    BINDINGS = [Binding("escape", "cancel", "Cancel")]

    def action_cancel(self) -> None:
        self.dismiss(None)


class ScenarioPicker(Dialog):
    """Choose a scenario: the paper's three, a .toml in ., ./scenarios or logs/, or a typed path."""

    def __init__(self, folders: tuple[str, ...] = (".", "scenarios", "logs")) -> None:
        super().__init__()
        self.folders = folders

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label("[b]Run a scenario[/b]  (Enter runs, Esc cancels)")
            yield OptionList(*[Option(f"{n}  (shipped)", id=n) for n in builtin_scenario_names()], id="choices")
            yield Input(placeholder="or type the path of a scenario .toml file", id="path")
            yield Static("", classes="error", id="err")

    def on_mount(self) -> None:
        self.query_one(OptionList).focus()
        self._scan()

    @work(thread=True, exclusive=True)
    def _scan(self) -> None:
        found: list[str] = []
        for folder in self.folders:
            try:
                found += sorted(str(p) for p in Path(folder).glob("*.toml") if p.name != "pyproject.toml")
            except OSError:
                continue
        self.app.call_from_thread(self._add, found)

    def _add(self, paths: list[str]) -> None:
        ol = self.query_one(OptionList)
        for p in paths:
            ol.add_option(Option(p, id=p))

    @on(OptionList.OptionSelected)
    def _picked(self, ev: OptionList.OptionSelected) -> None:
        self.dismiss(ev.option.id)

    @on(Input.Submitted, "#path")
    def _typed(self, ev: Input.Submitted) -> None:
        text = ev.value.strip()
        if not text:
            self.query_one("#err", Static).update("type a path, or pick one above")
            return
        self.dismiss(text)


def _size(n: int) -> str:
    return f"{n / 1e6:7.1f} MB" if n >= 1e5 else f"{n / 1e3:7.1f} kB"


class LogPicker(Dialog):
    """Choose a recording to replay: the .mcap files of the log folder (newest first) or a typed path."""

    def __init__(self, folder: str | Path = "logs") -> None:
        super().__init__()
        self.folder = Path(folder)

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog"):
            yield Label(f"[b]Replay a recording[/b] from {self.folder}/  (Enter opens, Esc cancels)")
            yield Static("scanning...", classes="hint", id="hint")
            yield OptionList(id="choices")
            yield Input(placeholder="or type the path of an .mcap recording", id="path")

    def on_mount(self) -> None:
        self._scan()

    @work(thread=True, exclusive=True)
    def _scan(self) -> None:
        rows = []
        try:
            for p in self.folder.glob("*.mcap"):
                try:
                    st = p.stat()
                except OSError:
                    continue
                rows.append((st.st_mtime, p, st.st_size))
        except OSError:
            pass
        rows.sort(reverse=True)
        self.app.call_from_thread(self._show, rows)

    def _show(self, rows) -> None:
        ol = self.query_one(OptionList)
        for mtime, p, size in rows[:200]:
            when = time.strftime("%Y-%m-%d %H:%M", time.localtime(mtime))
            ol.add_option(Option(f"{p.name:<40} {_size(size)}  {when}", id=str(p)))
        hint = self.query_one("#hint", Static)
        hint.update(f"{len(rows)} recording(s)" if rows else f"no .mcap recordings in {self.folder}/")
        (ol if rows else self.query_one(Input)).focus()

    @on(OptionList.OptionSelected)
    def _picked(self, ev: OptionList.OptionSelected) -> None:
        self.dismiss(ev.option.id)

    @on(Input.Submitted, "#path")
    def _typed(self, ev: Input.Submitted) -> None:
        if ev.value.strip():
            self.dismiss(ev.value.strip())


class ControllerPicker(Dialog):
    """Choose the controller (CTRL_TYPE) or the baselines' preset (CTRL_PRESET)."""

    def __init__(self, controller: str | None, preset: str | None, armed: bool) -> None:
        super().__init__()
        self.controller = controller
        self.preset = preset
        self.armed = armed

    def compose(self) -> ComposeResult:
        opts = [Option(f"controller {n.upper()}{'   (now)' if n == self.controller else ''}", id=f"controller:{n}")
                for n in CONTROLLER_NAMES]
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
        kind, name = ev.option.id.split(":", 1)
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
