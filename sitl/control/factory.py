"""Build a controller (or its gains) from CTRL_TYPE and the parameter values."""

from __future__ import annotations

from typing import Mapping, Union

from protocol.params import CONTROLLER_NAMES, ParamError
from sitl.control.base import AttitudeController
from sitl.control.cdrc import CdrcController, CdrcGains
from sitl.control.pid import PidController, PidGains
from sitl.control.rdcdrc import RdcdrcController, RdcdrcGains

Gains = Union[PidGains, CdrcGains, RdcdrcGains]

#: Index = CTRL_TYPE (protocol.params.CONTROLLER_NAMES: pid, cdrc, rdcdrc).
_GAINS = (PidGains, CdrcGains, RdcdrcGains)
_CONTROLLERS = (PidController, CdrcController, RdcdrcController)


def _index(ctrl_type: int) -> int:
    """CTRL_TYPE as an index (2 and 2.0 both work), or ParamError."""
    for i in range(len(CONTROLLER_NAMES)):
        if ctrl_type == i:
            return i
    raise ParamError(f"CTRL_TYPE: {ctrl_type!r} is not a controller; valid 0..{len(CONTROLLER_NAMES) - 1}")


def gains_from_params(ctrl_type: int, values: Mapping[str, float]) -> Gains:
    """The gains of controller ctrl_type (0 PID, 1 CDRC, 2 RDCDRC) from parameter values."""
    return _GAINS[_index(ctrl_type)].from_params(values)


def make_controller(ctrl_type: int, values: Mapping[str, float], dt_s: float = 0.001) -> AttitudeController:
    """A new controller of type ctrl_type (0 PID, 1 CDRC, 2 RDCDRC), zeroed, stepped every dt_s s."""
    i = _index(ctrl_type)
    return _CONTROLLERS[i](_GAINS[i].from_params(values), dt_s)
