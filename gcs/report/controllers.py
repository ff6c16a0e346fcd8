"""Controllers as the report names, orders and colours them: from the registry (protocol.controllers).

Adding a controller needs no edit here: its name, CTRL_TYPE, title and colour come
from its ControllerSpec. Without the registry (or for a name it does not know) the
built-in names of protocol.params and a fixed palette keyed by the name are used.
Every run in one comparison figure gets its own colour: a controller's colour for its
first run, the palette's next unused colour for a repeat.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

from protocol.params import CONTROLLER_NAMES

#: colours for names the registry does not give one, and for repeats (matplotlib's "tab" colours)
PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
           "#bcbd22", "#17becf")


@dataclass(frozen=True, slots=True)
class ControllerInfo:
    name: str
    ctrl_type: int | None
    title: str
    color: str


def _registry() -> tuple[ControllerInfo, ...]:
    try:
        from protocol.controllers import ControllerError, controllers
    except ImportError:
        return ()
    try:
        return tuple(ControllerInfo(s.name, s.ctrl_type, s.title, s.color) for s in controllers())
    except ControllerError:
        return ()


def controller_info(name: str) -> ControllerInfo:
    """What the report shows for the controller `name` (its title, colour, order)."""
    for c in _registry():
        if c.name == name:
            return c
    ctrl_type = CONTROLLER_NAMES.index(name) if name in CONTROLLER_NAMES else None
    return ControllerInfo(name, ctrl_type, name.upper(), PALETTE[zlib.crc32(name.encode()) % len(PALETTE)])


def controller_name_of(ctrl_type: float | int | None) -> str | None:
    """The controller name of a CTRL_TYPE value (None when it names none)."""
    if ctrl_type is None or not float(ctrl_type).is_integer():
        return None
    i = int(ctrl_type)
    for c in _registry():
        if c.ctrl_type == i:
            return c.name
    return CONTROLLER_NAMES[i] if 0 <= i < len(CONTROLLER_NAMES) else None


def order_key(name: str) -> tuple[int, str]:
    """Columns in CTRL_TYPE order (unknown controllers last, by name)."""
    t = controller_info(name).ctrl_type
    return (t if t is not None else 1 << 16, name)


def run_colors(runs: list[tuple[str, str]]) -> dict[str, str]:
    """{run name: colour} for (run name, controller) pairs, every run its own colour: each
    controller's first run its colour, a repeat (or a colour already taken) the palette's
    first colour nobody has."""
    out: dict[str, str] = {}
    firsts: set[str] = set()
    used: set[str] = set()
    for name, ctrl in runs:
        color = controller_info(ctrl).color
        if ctrl not in firsts and color not in used:
            firsts.add(ctrl)
            out[name] = color
            used.add(color)
    for name, _ in runs:
        if name not in out:
            out[name] = next((c for c in PALETTE if c not in used), PALETTE[len(used) % len(PALETTE)])
            used.add(out[name])
    return out
