"""What reaches the UI: the engine's messages (gcs.engine.messages) wrapped as Textual messages.

The engine posts plain dataclasses; the app's `post` wraps each one in the Textual message of
the same name (`as_ui_message`), so handlers keep Textual's naming (`on_telemetry_batch`).
A wrapper reads as its payload (`msg.samples`, `msg.status`). The replay workers and tests build
them directly, with the payload's own arguments (`TelemetryBatch(samples, "replay")`).
Textual's post_message is thread-safe: any thread may post.
"""

from __future__ import annotations

from typing import Any, ClassVar

from textual.message import Message

from gcs.engine import messages as em
from gcs.engine.messages import ParamOutcome, ScenarioResult, StatusSnapshot

__all__ = ["CommandDone", "LinkNotice", "ParamOutcome", "ParamSetDone", "ParamValue", "PlotOrigin",
           "ScenarioFinished", "ScenarioResult", "StatusSnapshot", "StatusUpdate", "TelemetryBatch", "UiMessage",
           "VehicleText", "as_ui_message"]


class UiMessage(Message):
    """An engine message as a Textual message: built from the payload or from its arguments."""

    PAYLOAD: ClassVar[type] = object

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__()
        if len(args) == 1 and not kwargs and isinstance(args[0], self.PAYLOAD):
            self.payload = args[0]
        else:
            self.payload = self.PAYLOAD(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        if name == "payload":  # not set yet (during Message.__init__)
            raise AttributeError(name)
        return getattr(self.payload, name)


class TelemetryBatch(UiMessage):
    PAYLOAD = em.TelemetryBatch


class VehicleText(UiMessage):
    PAYLOAD = em.VehicleText


class LinkNotice(UiMessage):
    PAYLOAD = em.LinkNotice


class StatusUpdate(UiMessage):
    PAYLOAD = em.StatusUpdate


class ParamValue(UiMessage):
    PAYLOAD = em.ParamValue


class ParamSetDone(UiMessage):
    PAYLOAD = em.ParamSetDone


class CommandDone(UiMessage):
    PAYLOAD = em.CommandDone


class ScenarioFinished(UiMessage):
    PAYLOAD = em.ScenarioFinished


class PlotOrigin(UiMessage):
    PAYLOAD = em.PlotOrigin


_BY_PAYLOAD: dict[type, type[UiMessage]] = {c.PAYLOAD: c for c in (
    TelemetryBatch, VehicleText, LinkNotice, StatusUpdate, ParamValue, ParamSetDone, CommandDone, ScenarioFinished,
    PlotOrigin)}


def as_ui_message(msg: object) -> Message:
    """The Textual message for an engine message (a Textual message passes as it is)."""
    if isinstance(msg, Message):
        return msg
    return _BY_PAYLOAD[type(msg)](msg)
