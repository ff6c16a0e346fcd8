"""The parameters capability: the vehicle's parameter table to Foxglove (docs/foxglove.md, "Parameters").

`ParamsListener` is the server's listener (foxglove.websocket.ServerListener):
- get: the names asked for (all when none), from the session's parameter cache (the
  values the vehicle last reported, float64);
- set: each parameter becomes a PARAM_SET (gcs.engine.session.GcsSession.set_param, so the
  recording holds its `param_set` or `param_refused` event); the reply carries the value
  the vehicle reports after its answer. A refusal (its STATUSTEXT reason, e.g. out of
  range), a value that is not a number, or no answer is a status message (level warning)
  to every client, and the reply carries the unchanged value;
- subscribe: every PARAM_VALUE the vehicle sends of a subscribed name is published
  (`publish_parameter_values`) from the bridge's thread.

The SDK calls get and set from the requesting client's connection, one request at a time;
a set waits for the vehicle's answer (at most `set_timeout_s`), which holds that client's
messages meanwhile, never the other clients', the bridge's thread or the streamer.
"""

from __future__ import annotations

import logging
import math
import threading
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any

import foxglove
from foxglove.websocket import Client, Parameter, ServerListener

from gcs.foxglove.server import FoxgloveBridge
from gcs.params_cache import decode_param_value, param_id_text

log = logging.getLogger(__name__)

#: the status id of parameter refusals (each new one replaces the last in a client's list)
STATUS_ID = "param"


def refusal_text(name: str, requested: Any, result: Any) -> str:
    """The status message of a PARAM_SET not done (gcs.params_cache.ParamSetResult.describe)."""
    return f"PARAM_SET {result.describe()}" if result is not None else f"PARAM_SET {name} = {requested!r} not set"


class ParamsListener(ServerListener):
    """Get, set and subscribe on the session's parameters (see the module docstring).

    session: anything with params() -> dict[str, float] and set_param(name, value) ->
    Future[ParamSetResult] (gcs.engine.session.GcsSession). Call `bind(bridge)` once the bridge runs.
    """

    def __init__(self, session: Any, *, set_timeout_s: float = 5.0) -> None:
        self._session = session
        self.set_timeout_s = set_timeout_s
        self._bridge: FoxgloveBridge | None = None
        self._subscribed: set[str] = set()
        self._lock = threading.Lock()

    def bind(self, bridge: FoxgloveBridge) -> None:
        """Publish status messages and subscribed PARAM_VALUEs through `bridge`."""
        self._bridge = bridge
        bridge.on_frame(self._on_frame)

    # --- the SDK's callbacks -------------------------------------------------------------------

    def on_get_parameters(self, client: Client, param_names: list[str],
                          request_id: str | None = None) -> list[Parameter]:
        values = self._session.params()
        names = list(param_names) if param_names else sorted(values)
        return [Parameter(n, value=float(values[n])) for n in names if n in values]

    def on_set_parameters(self, client: Client, parameters: list[Parameter],
                          request_id: str | None = None) -> list[Parameter]:
        return [self._set_one(p) for p in parameters]

    def on_parameters_subscribe(self, param_names: list[str]) -> None:
        with self._lock:
            self._subscribed.update(param_names)

    def on_parameters_unsubscribe(self, param_names: list[str]) -> None:
        with self._lock:
            self._subscribed.difference_update(param_names)

    # --- the work --------------------------------------------------------------------------------

    def _current(self, name: str) -> Parameter:
        v = self._session.params().get(name)
        return Parameter(name, value=float(v)) if v is not None else Parameter(name)

    def _set_one(self, p: Parameter) -> Parameter:
        name = p.name
        value = p.get_value()
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
            self._status(f"PARAM_SET {name}: {value!r} is not a number (a parameter's value is a finite number)")
            return self._current(name)
        try:
            result = self._session.set_param(name, float(value)).result(self.set_timeout_s)
        except FutureTimeout:
            self._status(f"PARAM_SET {name} = {float(value):g}: no answer from the vehicle within "
                         f"{self.set_timeout_s:g} s")
            return self._current(name)
        if not result.accepted:
            self._status(refusal_text(name, value, result))
            return Parameter(name, value=float(result.value)) if result.value is not None else self._current(name)
        return Parameter(name, value=float(result.value if result.value is not None else value))

    def _status(self, text: str) -> None:
        bridge = self._bridge
        if bridge is not None:
            bridge.publish_status(text, foxglove.StatusLevel.Warning, STATUS_ID)
        log.info("foxglove: %s", text)

    def _on_frame(self, direction: str, msg: Any) -> None:
        """The bridge's thread, every frame: a subscribed PARAM_VALUE is published."""
        if direction != "rx" or not self._subscribed or msg.get_type() != "PARAM_VALUE":
            return
        name = param_id_text(msg.param_id)
        with self._lock:
            wanted = name in self._subscribed
        bridge = self._bridge
        if wanted and bridge is not None:
            value = decode_param_value(msg.param_value, msg.param_type)
            bridge.server.publish_parameter_values([Parameter(name, value=value)])
