"""The live front end composed: a session served to Foxglove (docs/foxglove.md).

`serve_session(address, session, host)` starts a `FoxgloveBridge` with the parameters
capability on the session (gcs.foxglove.params) and the services on `host`
(gcs.foxglove.services), and attaches it to the session's link and events. Used by
`gcs fly` / `gcs compare` (host: SessionCommands) and by the TUI's engine (host: the
engine itself, in its own process beside the link).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from gcs.foxglove.params import ParamsListener
from gcs.foxglove.server import FoxgloveAddress, FoxgloveBridge, parse_address
from gcs.foxglove.services import CommandHost, build_services


def serve_session(address: FoxgloveAddress, session: Any, host: CommandHost, **bridge_kwargs: Any) -> FoxgloveBridge:
    """A running bridge serving `session` (gcs.foxglove.server.FoxgloveAddressError if the port
    cannot be served); attach it before session.start() to serve every frame. Close it
    (bridge.close()) after the session, so the session's last frames and events are served
    too (before is safe as well: later frames are counted as dropped)."""
    listener = ParamsListener(session)
    bridge = FoxgloveBridge(address, listener=listener, services=build_services(host), **bridge_kwargs)
    listener.bind(bridge)
    bridge.attach_session(session)
    return bridge


@dataclass(frozen=True, slots=True)
class EngineFrontEnd:
    """Foxglove as a front end of the TUI's engine (gcs.engine.local.LocalEngine's `front_ends`):
    picklable, so it crosses to the engine's child process; called there with the session and the
    engine, whose services are the TUI keys' rules."""

    address: str  #: --foxglove [HOST:]PORT

    def __call__(self, session: Any, engine: CommandHost) -> FoxgloveBridge:
        return serve_session(parse_address(self.address), session, engine)
