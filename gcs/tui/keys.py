"""The keys that work on every screen (the screens' own are in their modules; the help screen lists all),
and the fly screen's failure-injection and link-profile keys (docs/failures.md)."""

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

_fail = Binding.Group("Failures")

#: On the fly screen: motor 1 at half thrust, the motors back to OK, the next link profile. Listed
#: on the help screen (F1), not in the footer (the fly screen's footer is full at 80 columns).
FAILURE_KEYS: list[BindingType] = [
    Binding("f", "disturb('motor1_wrong')", "Motor 1 half", show=False, group=_fail),
    Binding("F", "disturb('motors_ok')", "Motors OK", show=False, key_display="F", group=_fail),
    Binding("k", "link_cycle", "Link profile", show=False),
]
