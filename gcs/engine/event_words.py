"""A scenario event in words, for people (the TUI's last-flight panel, the log pane, recordings'
ManualCommand events): "load 0.1 kg at (0, 0.1) m for 10 s", "clear all loads and gusts",
never the raw MAVLink command it travels as (a clear is a 31010 with every parameter zero,
the load's own command). Pure."""

from __future__ import annotations

from protocol.scenario import (
    ClearEvent,
    Event,
    FailureEvent,
    GustEvent,
    LinkEvent,
    LoadEvent,
    ResetEvent,
)


def _g(x: float) -> str:
    return f"{x:g}"


def event_words(event: Event) -> str:
    """What `event` does, in a few words."""
    if isinstance(event, LoadEvent):
        text = f"load {_g(event.mass_kg)} kg at ({_g(event.x_m)}, {_g(event.y_m)}) m"
        if any(event.torque_Nm):
            text += f" and a torque ({', '.join(_g(t) for t in event.torque_Nm)}) N m"
        return text + (f" for {_g(event.duration_s)} s" if event.duration_s > 0 else " until cleared")
    if isinstance(event, GustEvent):
        return f"gust {_g(event.peak1_N)} N / {_g(event.peak2_N)} N, decay {_g(event.decay_s)} s"
    if isinstance(event, ClearEvent):
        return "clear all loads and gusts"
    if isinstance(event, ResetEvent):
        return "reset the vehicle (level, at rest, loads cleared)"
    if isinstance(event, FailureEvent):
        which = f"{event.unit} {event.instance}" if event.instance else f"every {event.unit}"
        return f"clear the failures of {which}" if event.type == "ok" else f"failure: {which} {event.type}"
    if isinstance(event, LinkEvent):
        values = ", ".join(f"{n} = {_g(v)}" for n, v in event.values)
        if event.profile:
            return f"link profile {event.profile}" + (f" ({values})" if values else "")
        return f"link {values}"
    return f"{event.kind} event"
