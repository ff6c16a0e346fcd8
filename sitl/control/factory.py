"""Build any registered attitude law (protocol.controllers) from CTRL_TYPE and the parameter values.

The vehicle side is the only place a ControllerSpec's `law` import path is resolved
(docs/controllers.md, "The law's class").
"""

from __future__ import annotations

import functools
import importlib
import math
from collections.abc import Mapping
from typing import Any

from protocol.controllers import ControllerError, ControllerSpec, controller
from protocol.params import ParamError
from sitl.control.base import AttitudeController

#: What a law's class must have (docs/controllers.md, "The law's class").
REQUIRED_METHODS = ("from_params", "set_params", "reset", "update")


def _spec(ctrl: int | float | str | ControllerSpec) -> ControllerSpec:
    """The spec of a CTRL_TYPE value (2 and 2.0 both work), a name or a spec; ParamError if none."""
    if isinstance(ctrl, ControllerSpec):
        return ctrl
    if isinstance(ctrl, float) and not math.isfinite(ctrl):
        raise ControllerError(f"CTRL_TYPE: {ctrl!r} is not a controller")
    return controller(ctrl)


@functools.cache
def _resolve(law: str) -> type[AttitudeController]:
    module_name, _, class_name = law.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ControllerError(f"law {law!r}: module {module_name!r} does not import: {exc}") from exc
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type):
        raise ControllerError(f"law {law!r}: {module_name} has no class {class_name!r}")
    missing = [m for m in REQUIRED_METHODS if not callable(getattr(cls, m, None))]
    if missing:
        raise ControllerError(f"law {law!r}: the class lacks {', '.join(missing)} "
                              "(see sitl.control.base.AttitudeController)")
    return cls


def law_class(ctrl: int | float | str | ControllerSpec) -> type[AttitudeController]:
    """The class implementing a registered controller (imported on first use, then cached)."""
    return _resolve(_spec(ctrl).law)


def make_controller(ctrl: int | float | str | ControllerSpec, values: Mapping[str, float],
                    dt_s: float = 0.001) -> AttitudeController:
    """A new, zeroed controller of CTRL_TYPE (or name) ctrl, gains from values, stepped every dt_s s."""
    return law_class(ctrl).from_params(values, dt_s)


def gains_from_params(ctrl: int | float | str | ControllerSpec, values: Mapping[str, float]) -> Any:
    """The gains object of a law with a `Gains` class (every law built on TdLaw), for its set_gains.

    Prefer `controller.set_params(values)`, which every law has.
    """
    spec = _spec(ctrl)
    gains_cls = getattr(law_class(spec), "Gains", None)
    if gains_cls is None:
        raise ParamError(f"controller {spec.name!r} has no Gains class; use set_params(values)")
    return gains_cls.from_params(values)
