"""The controller registry: every attitude law the vehicle can fly, built-in or plug-in.

A law is declared by a `ControllerSpec`: its name, its CTRL_TYPE value, a title and
a colour for reports and the TUI, its own parameters (rows of the one parameter
table, protocol.params) and the import path of the class that implements it. Specs
are found through the entry point group ``rdcdrc.controllers`` (each entry point
loads to a ControllerSpec), so a package outside this repository adds a law by
declaring one entry point; docs/controllers.md says how.

The law's class is named by a string ("pkg.module:ClassName") and imported only on
the vehicle side (sitl.control.factory), so a ground station that reads the
registry imports no flight code. The registry is loaded on first use and cached.
Pure: no I/O beyond reading installed package metadata.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable
from dataclasses import dataclass
from importlib import metadata

from protocol.params import ParamError, ParamSpec

ENTRY_POINT_GROUP = "rdcdrc.controllers"
MAX_CTRL_TYPE = 255

_NAME_RE = re.compile(r"[a-z][a-z0-9_]{0,23}")
_COLOR_RE = re.compile(r"#[0-9a-fA-F]{6}")
_LAW_RE = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*")


class ControllerError(ParamError):
    """A controller that is unknown, or a spec the registry refuses; the message says why."""


@dataclass(frozen=True, slots=True)
class ControllerSpec:
    """One attitude law, as the vehicle, the ground station and the reports know it.

    name: lower-case identifier used on command lines and in logs ("rdcdrc");
    ctrl_type: the CTRL_TYPE parameter value (pid 0, cdrc 1, rdcdrc 2 are fixed by
    the link); title: how figures and tables name it ("RDCDRC"); color: "#rrggbb" for
    figures and the TUI; law: "pkg.module:ClassName" of a class implementing
    sitl.control.base.AttitudeController (resolved only on the vehicle side);
    params: the law's own parameters, with their preset values where CTRL_PRESET
    sets them; description: one line for help texts.
    """

    name: str
    ctrl_type: int
    title: str
    color: str
    law: str
    params: tuple[ParamSpec, ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME_RE.fullmatch(self.name):
            raise ControllerError(f"controller name {self.name!r} must be a lower-case identifier (a-z, 0-9, _)")
        if isinstance(self.ctrl_type, bool) or not isinstance(self.ctrl_type, int) \
                or not 0 <= self.ctrl_type <= MAX_CTRL_TYPE:
            raise ControllerError(f"controller {self.name!r}: ctrl_type {self.ctrl_type!r} must be an int in "
                                  f"0..{MAX_CTRL_TYPE}")
        if not self.title:
            raise ControllerError(f"controller {self.name!r}: title is empty")
        if not isinstance(self.color, str) or not _COLOR_RE.fullmatch(self.color):
            raise ControllerError(f"controller {self.name!r}: color {self.color!r} must be '#rrggbb'")
        if not isinstance(self.law, str) or not _LAW_RE.fullmatch(self.law):
            raise ControllerError(f"controller {self.name!r}: law {self.law!r} must be 'package.module:ClassName'")
        if not isinstance(self.params, tuple) or not all(isinstance(p, ParamSpec) for p in self.params):
            raise ControllerError(f"controller {self.name!r}: params must be a tuple of protocol.params.ParamSpec")
        names = [p.name for p in self.params]
        if len(set(names)) != len(names):
            raise ControllerError(f"controller {self.name!r}: a parameter is declared twice in {names}")

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)


def build_registry(specs: Iterable[object]) -> tuple[ControllerSpec, ...]:
    """The specs ordered by ctrl_type, or ControllerError on a non-spec, a duplicate name or
    a duplicate ctrl_type. The same spec given twice (an entry point seen twice) counts once."""
    out: list[ControllerSpec] = []
    for s in specs:
        if not isinstance(s, ControllerSpec):
            raise ControllerError(f"{s!r} is not a protocol.controllers.ControllerSpec")
        if s in out:
            continue
        for o in out:
            if o.name == s.name:
                raise ControllerError(f"two controllers are named {s.name!r} ({o.law} and {s.law})")
            if o.ctrl_type == s.ctrl_type:
                raise ControllerError(f"controllers {o.name!r} and {s.name!r} both claim CTRL_TYPE {s.ctrl_type}")
        out.append(s)
    return tuple(sorted(out, key=lambda c: c.ctrl_type))


def _entry_point_specs() -> list[object]:
    found: list[object] = []
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            found.append(ep.load())
        except (ImportError, AttributeError, ValueError, SyntaxError) as exc:
            raise ControllerError(f"entry point {ep.name} = {ep.value!r} in group {ENTRY_POINT_GROUP} "
                                  f"does not load: {exc}") from exc
    return found


@functools.cache
def controllers() -> tuple[ControllerSpec, ...]:
    """Every registered controller, ordered by ctrl_type (loaded on first use, then cached).

    The built-ins (protocol.builtin_controllers) are always there, even when the
    installed package metadata predates their entry points; everything else comes
    from the ``rdcdrc.controllers`` entry points.
    """
    from protocol.builtin_controllers import BUILTINS

    return build_registry([*BUILTINS, *_entry_point_specs()])


def controller(name_or_ctrl_type: str | int | float) -> ControllerSpec:
    """The registered controller with this name ('rdcdrc', any case) or CTRL_TYPE value
    (2 and 2.0 both work), or ControllerError naming the valid ones."""
    specs = controllers()
    if isinstance(name_or_ctrl_type, str):
        key = name_or_ctrl_type.strip().lower()
        for c in specs:
            if c.name == key:
                return c
        raise ControllerError(f"unknown controller {name_or_ctrl_type!r}; valid: {', '.join(c.name for c in specs)}")
    for c in specs:
        if not isinstance(name_or_ctrl_type, bool) and name_or_ctrl_type == c.ctrl_type:
            return c
    valid = ", ".join(f"{c.ctrl_type} {c.name}" for c in specs)
    raise ControllerError(f"CTRL_TYPE: {name_or_ctrl_type!r} is not a controller; valid: {valid}")
