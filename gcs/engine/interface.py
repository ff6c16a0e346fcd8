"""What the UI may ask of the ground station (docs/architecture.md, "Parts and imports").

The UI calls the methods of a `UiEngine` (all non-blocking) and receives everything as
plain dataclasses (gcs.engine.messages) through the `post` callable given to `bind`
(any thread may post; the TUI wraps them as Textual messages). `UiEngine` itself has no vehicle: replay only,
tests, snapshots; `LocalEngine` and `ProcessEngine` are the live ones.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, Protocol

from gcs.engine.messages import EngineMessage, LinkNotice, StatusSnapshot
from gcs.engine.rules import CLEAR, DISTURBANCES, GUST, PITCH_WEIGHT, ROLL_WEIGHT

log = logging.getLogger(__name__)

Post = Callable[[EngineMessage], object]


class AttachedFrontEnd(Protocol):
    """A front end served beside the engine's link (Foxglove's bridge): where, and how to stop it."""

    @property
    def url(self) -> str: ...

    def close(self) -> None: ...


#: makes a front end on (session, engine); picklable when the engine runs in a child process
FrontEndFactory = Callable[[Any, Any], AttachedFrontEnd]

#: the disturbance buttons (engine.rules, where the Foxglove services read them too)
__all__ = ["CLEAR", "DISTURBANCES", "GUST", "PITCH_WEIGHT", "ROLL_WEIGHT", "AttachedFrontEnd", "FrontEndFactory",
           "Post", "UiEngine"]


def _drop(msg: EngineMessage) -> object:
    """The `post` of an engine not bound to an app yet."""


class UiEngine:
    """What the UI may ask of the ground station; every call returns at once.

    This base does nothing (a UI with no vehicle); the answers come as messages
    through `post`.
    """

    lockstep = False
    connection = ""

    def __init__(self) -> None:
        self._post: Post = _drop

    def bind(self, post: Post) -> None:
        self._post = post

    def post(self, msg: EngineMessage) -> None:
        try:
            self._post(msg)
        except RuntimeError:  # the app's loop has closed
            log.debug("post after the app closed", exc_info=True)

    def start(self) -> None:
        """Begin (connect, start a local SITL...): non-blocking."""

    def close(self) -> None:
        """End everything started; blocks until done."""

    def wait_ready(self, timeout_s: float) -> bool:
        """Tests: block until the vehicle was found and its parameters fetched (or the start failed)."""
        return True

    def status(self) -> StatusSnapshot:
        return StatusSnapshot()

    def param_values(self) -> dict[str, float]:
        return {}

    def _none(self, what: str) -> None:
        self.post(LinkNotice(f"{what}: no vehicle (replay only)", "warning"))

    def arm(self, on: bool) -> None:
        self._none("arm" if on else "disarm")

    def run_scenario(self, name_or_path: str) -> None:
        self._none("scenario")

    def stop_scenario(self) -> None:
        self._none("stop")

    def set_reference_deg(self, roll_deg: float, pitch_deg: float, yaw_deg: float) -> None:
        """The manual reference (deg); nothing without a vehicle."""

    def disturbance(self, key: str) -> None:
        self._none("disturbance")

    def set_param(self, name: str, value: float) -> None:
        self._none(f"set {name}")

    def fetch_params(self) -> None:
        """Read the parameter table again; nothing without a vehicle."""

    def set_controller(self, name: str) -> None:
        self._none("controller")

    def set_preset(self, name: str) -> None:
        self._none("preset")

    def toggle_recording(self) -> None:
        self._none("recording")

    @property
    def recording(self) -> str:
        """The path being recorded to, "" when not recording."""
        return ""

    @property
    def flying(self) -> bool:
        """A scenario is in flight."""
        return False
