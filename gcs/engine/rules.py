"""The ground station's command rules, as answers (no UI, no I/O).

What the TUI's keys and the Foxglove services (gcs.foxglove.services) ask of the engine
is refused or answered here in one place: a `CommandAnswer` (accepted, text), in a
`Future` since the vehicle answers later. The TUI shows the text in its log pane; Foxglove
gets it as the service's response (accepted) or its failure (refused).
"""

from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

from protocol.link_profiles import PROFILE_NAMES, link_profile
from protocol.scenario import ClearEvent, Event, FailureEvent, GustEvent, LinkEvent, LoadEvent

#: Disturbance buttons: the paper's scenario 2 weights and scenario 3 gust (docs/architecture.md, "The link").
ROLL_WEIGHT = LoadEvent(0.0, mass_kg=0.1, x_m=0.0, y_m=0.1, duration_s=0.0)
PITCH_WEIGHT = LoadEvent(0.0, mass_kg=0.2, x_m=0.1, y_m=0.0, duration_s=0.0)
GUST = GustEvent(0.0, peak1_N=0.60, peak2_N=0.40, decay_s=2.0)
CLEAR = ClearEvent(0.0)
DISTURBANCES: dict[str, tuple[str, Event]] = {
    "roll_weight": ("hang the roll weight (0.1 kg at y = 0.1 m)", ROLL_WEIGHT),
    "pitch_weight": ("hang the pitch weight (0.2 kg at x = 0.1 m)", PITCH_WEIGHT),
    "gust": ("fire the gust (0.60 N / 0.40 N, decay 2 s)", GUST),
    "clear": ("clear the disturbances", CLEAR),
    # failure injection (docs/failures.md): PARAM_SET SYS_FAILURE_EN = 1, then MAV_CMD_INJECT_FAILURE
    "motor1_wrong": ("motor 1 at half thrust (MAV_CMD_INJECT_FAILURE)",
                     FailureEvent(0.0, unit="motor", type="wrong", instance=1)),
    "motors_ok": ("clear the motor failures", FailureEvent(0.0, unit="motor", type="ok", instance=0)),
    # the named link profiles (protocol.link_profiles), one PARAM_SET per LINK_* value
    **{f"link_{name}": (f"link profile {name}", LinkEvent(0.0, values=tuple(link_profile(name).items()),
                                                         profile=name))
       for name in PROFILE_NAMES},
}
#: the link profiles in the order the TUI's key cycles them
LINK_CYCLE: tuple[str, ...] = PROFILE_NAMES
#: the refusal of a scenario while one flies (the TUI's words: its key `s` stops it)
SCENARIO_IN_FLIGHT = "a scenario is already in flight (s stops it)"
#: the refusal of a scenario while armed
DISARM_FIRST = "disarm first: a scenario arms the vehicle itself (its clock starts at arming)"


@dataclass(frozen=True, slots=True)
class CommandAnswer:
    """accepted: the command was done (or the vehicle acknowledged it); text: what happened, for people."""

    accepted: bool
    text: str


def answered(accepted: bool, text: str) -> Future[CommandAnswer]:
    """An answer known at once (a refusal before anything is sent)."""
    fut: Future[CommandAnswer] = Future()
    fut.set_result(CommandAnswer(accepted, text))
    return fut


def not_connected(what: str) -> str:
    return f"{what}: not connected to a vehicle yet"


def scenario_refusal(flying: bool, armed: bool) -> str | None:
    """Why a scenario cannot start now (None: it can)."""
    if flying:
        return SCENARIO_IN_FLIGHT
    if armed:
        return DISARM_FIRST
    return None


def command_answer(label: str, fut: Future[Any]) -> Future[CommandAnswer]:
    """The answer of a COMMAND_LONG (Future[gcs.commands.CommandResult]): accepted, or the
    result's own words (`MAV_CMD_COMPONENT_ARM_DISARM (400): MAV_RESULT_DENIED`)."""
    out: Future[CommandAnswer] = Future()

    def done(f: Future[Any]) -> None:
        try:
            res = f.result()
        except Exception as exc:  # the command's failure, as its answer
            out.set_result(CommandAnswer(False, f"{label}: {exc}"))
            return
        accepted = bool(res.accepted)
        out.set_result(CommandAnswer(accepted, f"{label}: {'accepted' if accepted else res.describe()}"))

    fut.add_done_callback(done)
    return out
