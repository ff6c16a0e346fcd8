"""The keys that work on every screen (the screens' own are in their modules; the help screen lists all)."""

from __future__ import annotations

from textual.binding import Binding, BindingType

APP_KEYS: list[BindingType] = [
    Binding("f1,question_mark", "help", "Help", key_display="?/F1"),
    Binding("f2", "switch('fly')", "Fly"),
    Binding("f3", "switch('params')", "Params"),
    Binding("f4", "switch('replay')", "Replay"),
    Binding("f5", "switch('compare')", "Compare"),
    Binding("q", "quit", "Quit"),
]
