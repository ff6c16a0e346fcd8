"""The help screen: every key of every screen, generated from the bindings themselves."""

from __future__ import annotations

from rich.table import Table
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Static

_NAMES = {"left_square_bracket": "[", "right_square_bracket": "]", "full_stop": ".", "comma": ",", "plus": "+",
          "equals_sign": "=", "minus": "-", "slash": "/", "space": "space", "left": "\u2190", "right": "\u2192",
          "up": "\u2191", "down": "\u2193", "escape": "Esc", "enter": "Enter", "delete": "Del", "home": "Home"}


def key_label(b: Binding) -> str:
    keys = [k.strip() for k in b.key.split(",")]
    return "/".join(_NAMES.get(k, k.upper() if k.startswith("f") and k[1:].isdigit() else k) for k in keys)


def keymap_rows() -> list[tuple[str, str, str]]:
    """(screen, keys, what) for every binding of the app and its screens."""
    from gcs.tui.app import APP_KEYS
    from gcs.tui.screens.compare import CompareScreen
    from gcs.tui.screens.fly import FLY_KEYS
    from gcs.tui.screens.params import ParamsScreen
    from gcs.tui.screens.replay import ReplayScreen

    rows = [("everywhere", key_label(b), b.description) for b in APP_KEYS]
    rows += [("fly", key_label(b), b.description) for b in FLY_KEYS]
    rows += [("parameters", key_label(b), b.description) for b in ParamsScreen.BINDINGS]
    rows += [("replay", key_label(b), b.description) for b in ReplayScreen.BINDINGS]
    rows += [("comparison", key_label(b), b.description) for b in CompareScreen.BINDINGS]
    return rows


def keymap_text() -> str:
    """The key map as plain text (the README's)."""
    out, last = [], None
    for screen, key, what in keymap_rows():
        if screen != last:
            out.append(f"{screen}:")
            last = screen
        out.append(f"  {key:<12} {what}")
    return "\n".join(out)


class HelpScreen(ModalScreen):
    BINDINGS = [Binding("escape,f1,question_mark,q", "close", "Close")]

    def compose(self) -> ComposeResult:
        table = Table(title="Keys (Esc closes)", expand=True, show_lines=False)
        table.add_column("Screen", style="cyan", no_wrap=True)
        table.add_column("Key", style="bold", no_wrap=True)
        table.add_column("What it does")
        last = None
        for screen, key, what in keymap_rows():
            table.add_row(screen if screen != last else "", key, what)
            last = screen
        with VerticalScroll(classes="dialog help"):
            yield Static(table)
            yield Static("Manual reference: the arrows step roll and pitch, [ and ] yaw, by the step size "
                         "(+/-, shown in the status bar); l levels. Disturbances: COMMAND_LONG 31010 (loads) "
                         "and 31011 (gust). Controller and preset changes go to the vehicle as PARAM_SET: "
                         "it refuses them while armed and says why.")

    def action_close(self) -> None:
        self.dismiss(None)
