"""The services: the TUI's commands over Foxglove (docs/foxglove.md, "Services").

`arm`, `disarm`, `scenario_start` (request ``{"name": "paper-2"}``, a shipped name or a
.toml file under the scenario folders named at start: gcs.engine.scenario_files; anything
else is refused before it is opened, in one line that says nothing of the file),
`scenario_stop`, `load` (request ``{"weight": "roll"}`` or ``"pitch"``, the TUI's two weights;
default roll), `gust`, `clear`. Each asks a `CommandHost`:
the TUI's engine (gcs.engine.local.LocalEngine, whose keys do the same) or, in
`gcs fly` / `gcs compare`, `SessionCommands` over the session. The refusals are the
engine's (gcs.engine.rules): a scenario while one flies or while armed; arming is
refused by the vehicle without a fresh setpoint stream (COMMAND_ACK DENIED; the TUI's
engine starts its manual stream first, as its key does).

Requests and responses are JSON. Done: the response ``{"accepted": true, "text": ...}``.
Refused: the call fails (the protocol's serviceCallFailure) with ``Refused: <why>``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any, Protocol

import foxglove
import orjson
from foxglove import MessageSchema, Schema, Service, ServiceRequest, ServiceSchema

from gcs.engine.rules import (
    DISTURBANCES,
    CommandAnswer,
    answered,
    command_answer,
    scenario_refusal,
)

log = logging.getLogger(__name__)

SERVICE_NAMES = ("arm", "disarm", "scenario_start", "scenario_stop", "load", "gust", "clear")
#: load's request values -> the disturbance buttons (gcs.engine.rules.DISTURBANCES)
WEIGHTS = {"roll": "roll_weight", "pitch": "pitch_weight"}
ANSWER_TIMEOUT_S = 10.0  #: the longest a service waits for the vehicle (a lockstep command's retries fit)


class Refused(Exception):
    """A service refused; the client sees ``Refused: <text>``."""


class CommandHost(Protocol):
    """What the services ask; each call returns at once with the answer to come."""

    def arm_command(self, on: bool) -> Future[CommandAnswer]: ...

    def scenario_command(self, name_or_path: str) -> Future[CommandAnswer]: ...

    def stop_command(self) -> Future[CommandAnswer]: ...

    def disturbance_command(self, key: str) -> Future[CommandAnswer]: ...


class SessionCommands:
    """A CommandHost over a gcs.engine.session.GcsSession (gcs fly, gcs compare, scripts, tests).

    own_flights: the text of the refusal of scenario_start when the caller flies its own
    scenarios (gcs fly, compare); None: scenarios are flown here (the same rules as the TUI's).
    scenario_dirs: the folders scenario files may come from (gcs.engine.scenario_files; None:
    its default, scenarios/ of the current directory).
    """

    def __init__(self, session: Any, *, own_flights: str | None = None,
                 scenario_dirs: tuple[str, ...] | None = None) -> None:
        from gcs.engine.scenario_files import ScenarioFolders

        self._session = session
        self.own_flights = own_flights
        self.folders = ScenarioFolders.of(scenario_dirs)

    def _flying(self) -> bool:
        from gcs.engine.player import FlightState

        p = self._session.player
        return p is not None and p.state not in (FlightState.DONE, FlightState.FAILED)

    def arm_command(self, on: bool) -> Future[CommandAnswer]:
        return command_answer("arm" if on else "disarm", self._session.arm(on))

    def scenario_command(self, name_or_path: str) -> Future[CommandAnswer]:
        from gcs.engine.player import FlightInfo
        from gcs.engine.scenario_files import ScenarioRefused, open_scenario
        from protocol.scenario import ScenarioError

        if self.own_flights is not None:  # nothing is read for a caller that flies its own
            return answered(False, self.own_flights)
        try:  # a name outside the folders is refused before anything is opened, in one line
            found = open_scenario(name_or_path, self.folders)
        except ScenarioRefused as exc:
            return answered(False, str(exc))
        except ScenarioError as exc:
            return answered(False, f"scenario: {exc}")
        refusal = scenario_refusal(self._flying(), self._session.health().link.armed)
        if refusal is not None:
            return answered(False, refusal)
        scenario = found.scenario
        try:
            self._session.fly(scenario, FlightInfo(scenario_toml=found.toml_text if found.path else ""))
        except RuntimeError as exc:
            return answered(False, f"scenario: {exc}")
        return answered(True, f"scenario {scenario.name} ({scenario.duration_s:g} s)")

    def stop_command(self) -> Future[CommandAnswer]:
        if not self._flying():
            return answered(False, "no scenario in flight")
        self._session.player.abort("stopped from Foxglove")
        return answered(True, "stopping the scenario (disarms)")

    def disturbance_command(self, key: str) -> Future[CommandAnswer]:
        label, event = DISTURBANCES[key]
        return command_answer(label, self._session.send_event(event))


# --- requests ---------------------------------------------------------------------------------

def _request(req: ServiceRequest, allowed: dict[str, type]) -> dict[str, Any]:
    """The request's JSON object (empty payload: {}), its fields checked; Refused if bad."""
    payload = bytes(req.payload).strip()
    if not payload:
        return {}
    try:
        obj = orjson.loads(payload)
    except orjson.JSONDecodeError:
        raise Refused(f"{req.service_name}: the request is not JSON") from None
    if not isinstance(obj, dict):
        raise Refused(f"{req.service_name}: the request is a JSON object")
    for key, value in obj.items():
        kind = allowed.get(key)
        if kind is None:
            valid = ", ".join(sorted(allowed)) or "none"
            raise Refused(f"{req.service_name}: unknown field {key!r} (valid: {valid})")
        if not isinstance(value, kind):
            raise Refused(f"{req.service_name}: field {key!r} is a {kind.__name__}")
    return obj


def _wait(fut: Future[CommandAnswer], what: str, timeout_s: float) -> bytes:
    try:
        answer = fut.result(timeout_s)
    except FutureTimeout:
        raise Refused(f"{what}: no answer within {timeout_s:g} s") from None
    if not answer.accepted:
        raise Refused(answer.text)
    return orjson.dumps({"accepted": True, "text": answer.text})


def _schema(name: str, properties: dict[str, Any]) -> MessageSchema:
    doc = {"title": name, "type": "object", "properties": properties}
    return MessageSchema(encoding="json", schema=Schema(name=name, encoding="jsonschema", data=orjson.dumps(doc)))


_RESPONSE = {"accepted": {"type": "boolean"}, "text": {"type": "string"}}


def build_services(host: CommandHost, *, timeout_s: float = ANSWER_TIMEOUT_S) -> list[foxglove.Service]:
    """The seven services on `host` (see the module docstring)."""

    def simple(call: Callable[[], Future[CommandAnswer]]) -> Callable[[ServiceRequest], bytes]:
        """A service with no request fields."""

        def handler(req: ServiceRequest) -> bytes:
            _request(req, {})
            return _wait(call(), req.service_name, timeout_s)

        return handler

    def scenario_start(req: ServiceRequest) -> bytes:
        name = _request(req, {"name": str}).get("name")
        if not name:
            raise Refused('scenario_start: give {"name": "paper-2"} (a scenario name or a .toml path)')
        return _wait(host.scenario_command(name), "scenario_start", timeout_s)

    def load(req: ServiceRequest) -> bytes:
        weight = _request(req, {"weight": str}).get("weight", "roll")
        key = WEIGHTS.get(weight)
        if key is None:
            raise Refused(f"load: weight {weight!r}: valid are {', '.join(WEIGHTS)}")
        return _wait(host.disturbance_command(key), "load", timeout_s)

    empty: dict[str, Any] = {}
    table: list[tuple[str, dict[str, Any], Callable[[ServiceRequest], bytes]]] = [
        ("arm", empty, simple(lambda: host.arm_command(True))),
        ("disarm", empty, simple(lambda: host.arm_command(False))),
        ("scenario_start", {"name": {"type": "string", "description": "paper-1, paper-2, paper-3 or a .toml file "
                                                                      "under the scenario folders"}},
         scenario_start),
        ("scenario_stop", empty, simple(host.stop_command)),
        ("load", {"weight": {"type": "string", "enum": list(WEIGHTS)}}, load),
        ("gust", empty, simple(lambda: host.disturbance_command("gust"))),
        ("clear", empty, simple(lambda: host.disturbance_command("clear"))),
    ]
    return [Service(name, schema=ServiceSchema(f"rdcdrc.{name}", request=_schema(f"rdcdrc.{name}.request", props),
                                               response=_schema(f"rdcdrc.{name}.response", _RESPONSE)),
                    handler=handler)
            for name, props, handler in table]
