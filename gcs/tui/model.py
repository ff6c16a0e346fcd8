"""The app's model as the screens see it: `GroundStation` (a Protocol of what they read of
the app and ask of it), `ParamRow` (what the UI knows of one parameter) and `ParamState`
(where its last PARAM_SET stands).

The screens depend on this, not on gcs.tui.app (which imports the screens), so no import
circle forms; GroundStationApp satisfies the Protocol.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from gcs.engine.interface import UiEngine
from gcs.engine.telemetry import PlotStore
from gcs.tui.messages import ScenarioResult, StatusSnapshot


class ParamState(enum.Enum):
    """Where a parameter's last PARAM_SET from this UI stands."""

    NONE = "none"  #: none sent (the value is the vehicle's)
    SENT = "sent"  #: PARAM_SET sent, no answer yet
    ACCEPTED = "accepted"  #: the vehicle reports the value asked for
    REFUSED = "refused"  #: the vehicle kept its value (`ParamRow.reason` says why)


@dataclass(slots=True)
class ParamRow:
    """What the UI knows of one parameter."""

    value: float | None = None
    state: ParamState = ParamState.NONE
    reason: str = ""
    requested: float | None = None


class GroundStation(Protocol):
    """The model the screens draw from (see GroundStationApp)."""

    engine: UiEngine
    status: StatusSnapshot
    live_store: PlotStore
    param_rows: dict[str, ParamRow]
    log_history: list[tuple[str, Any, str, int]]
    results: list[ScenarioResult]
    plot_fps: float
    log_clock: bool
    log_dir: Path

    def switch_to(self, name: str) -> None: ...

    def log_add(self, kind: str, sev_or_level: Any, text: str, wall_ns: int = 0) -> None: ...
