"""The parameter protocol on the vehicle's side (docs/architecture.md, "The link").

PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET for `sitl.link.handler.LinkHandler`, which
routes those messages here. Values are encoded bytewise (protocol.telemetry.param_to_wire); a
PARAM_SET whose param_type is not the parameter's is refused, and every refused PARAM_SET is
answered with PARAM_VALUE (the unchanged value) and the STATUSTEXT `PARAM_SET refused: <NAME>:
<reason>`. The vehicle, the counters, the outbox and the STATUSTEXT sender are the handler's.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mav

from protocol import telemetry as tm
from protocol.params import ParamError, param_specs, spec
from protocol.vehicle_state import param_refusal_text
from sitl.link.endpoint import Address, Received
from sitl.link.outbox import HandlerCounters, Outbox, for_us
from sitl.vehicle.tick import Vehicle

__all__ = ["ParamProtocol", "refusal_reason"]

SEV_INFO = mav.MAV_SEVERITY_INFO
SEV_WARNING = mav.MAV_SEVERITY_WARNING

#: the handler's STATUSTEXT sender: notify(key, severity, text, also)
Notify = Callable[[str, int, str, Address | None], None]


def refusal_reason(name: str, exc: Exception) -> str:
    """The reason of a refused parameter, without the parameter's own name in front."""
    text = str(exc)
    prefix = f"{name}: "
    return text[len(prefix):] if text.startswith(prefix) else text


class ParamProtocol:
    """The vehicle's parameters over MAVLink; `on_list`, `on_read`, `on_set` take a `Received`."""

    def __init__(self, vehicle: Vehicle, counters: HandlerCounters, outbox: Outbox, notify: Notify) -> None:
        self.vehicle = vehicle
        self.counters = counters
        self.outbox = outbox
        self.notify = notify

    def on_list(self, rx: Received) -> None:
        """PARAM_REQUEST_LIST: every parameter, as bulk (the runner spreads them over ticks)."""
        m = rx.msg
        if not for_us(m.target_system, m.target_component):
            self.counters.not_for_us += 1
            return
        self.counters.param_lists += 1
        values = self.vehicle.params.as_dict()
        for s in param_specs():
            self.outbox.send_bulk(tm.param_value(s.name, values[s.name]), rx.addr)

    def on_read(self, rx: Received) -> None:
        """PARAM_REQUEST_READ by name or index: its PARAM_VALUE, or a STATUSTEXT when there is none."""
        m = rx.msg
        if not for_us(m.target_system, m.target_component):
            self.counters.not_for_us += 1
            return
        name = tm.param_id(m.param_id)
        if m.param_index >= 0:
            specs = param_specs()
            if m.param_index >= len(specs):
                self.counters.params_unknown += 1
                self.notify("param:?", SEV_WARNING, f"no parameter with index {m.param_index}", rx.addr)
                return
            name = specs[m.param_index].name
        try:
            spec(name)
        except ParamError as exc:
            self.counters.params_unknown += 1
            self.notify("param:?", SEV_WARNING, str(exc), rx.addr)
            return
        self.outbox.send(tm.param_value(name, self.vehicle.params[name]), rx.addr)

    def on_set(self, rx: Received) -> None:
        """PARAM_SET: applied and answered with the value kept (and every other parameter it
        changed), or refused with the unchanged value and the reason."""
        m = rx.msg
        if not for_us(m.target_system, m.target_component):
            self.counters.not_for_us += 1
            return
        self.counters.param_sets += 1
        name = tm.param_id(m.param_id)
        try:
            spec(name)
        except ParamError:
            self.counters.params_unknown += 1
            self.notify("param:?", SEV_WARNING, param_refusal_text(name, "unknown parameter"), rx.addr)
            return
        params = self.vehicle.params
        before = params.as_dict()
        s = spec(name)
        try:
            value = self.set_value(s.is_int, m.param_value, m.param_type)
            self.vehicle.set_param(name, value)
        except ParamError as exc:
            self.counters.params_refused += 1
            self.outbox.send(tm.param_value(name, params[name]), rx.addr)
            self.notify(f"param:{name}", SEV_WARNING, param_refusal_text(name, refusal_reason(name, exc)), rx.addr)
            return
        after = params.as_dict()
        self.outbox.send(tm.param_value(name, after[name]), rx.addr)
        for s in param_specs():
            if s.name != name and after[s.name] != before[s.name]:
                self.outbox.send(tm.param_value(s.name, after[s.name]), rx.addr)
        if name.startswith("SIM_") and self.vehicle.armed:
            self.notify(f"param:{name}", SEV_INFO, f"{name} takes effect at the next arm", rx.addr)

    @staticmethod
    def set_value(is_int: bool, raw: float, param_type: int) -> float:
        """The value a PARAM_SET carries, decoded by its param_type (bytewise integers; a C-cast
        whole number is read too: protocol.telemetry.param_from_wire); ParamError when the type is
        not the parameter's."""
        want = mav.MAV_PARAM_TYPE_INT32 if is_int else mav.MAV_PARAM_TYPE_REAL32
        is_int_type = param_type in tm.INT_PARAM_TYPES
        if is_int and param_type == mav.MAV_PARAM_TYPE_REAL32:
            # a client that does not know the parameter's type sends the number as a float (MAVProxy
            # with a generic autopilot, pymavlink's param_set_send): C-cast, so a whole number is it
            v = float(raw)
            if not (math.isfinite(v) and v == round(v)):
                raise ParamError(f"{v!r} is not a whole number: the parameter is an integer (MAV_PARAM_TYPE_INT32)")
            return v
        if is_int != is_int_type:
            got = mav.enums["MAV_PARAM_TYPE"].get(param_type)
            got_name = got.name if got is not None else str(param_type)
            kind = "an integer" if is_int else "a float"
            raise ParamError(f"param_type {got_name} does not match the parameter's: it is {kind} "
                             f"({mav.enums['MAV_PARAM_TYPE'][want].name})")
        try:
            value = tm.param_from_wire(raw, param_type)
        except ValueError as exc:
            raise ParamError(str(exc)) from None
        return tm.decimal_from_float32(value) if not is_int and math.isfinite(value) else value
