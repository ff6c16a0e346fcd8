"""Scenario files: TOML text in, a Scenario (protocol.scenario_model) out. Pure.

A scenario file is TOML (see protocol/scenarios/*.toml). Parsing is pure (text in,
Scenario out); `load_scenario` only reads the file or the packaged resource.

    name = "paper-2"
    duration_s = 60.0
    [[setpoint]]              # segments add up per axis; no segment = 0
    axis = "roll"             # roll | pitch | yaw
    kind = "step"             # step | ramp | sine | csv
    start_s = 10.0            # active for start_s < t <= end_s
    end_s = 25.0
    value_deg = 10.0          # step: value_deg; ramp: from_deg, to_deg; sine: amplitude_deg,
                              # freq_hz, phase_deg; csv: file or data ("t_s,value_deg" rows)
    [[event]]
    at_s = 10.0
    kind = "load"             # load | gust | clear | reset | failure | link
    mass_kg = 0.1             # load: mass_kg, x_m, y_m, duration_s, torque_Nm = [x, y, z]
    x_m = 0.0                 # gust: peak1_N, peak2_N, decay_s
    y_m = 0.1                 # failure: unit (motor | gyro), type, instance (0 = all)
    duration_s = 10.0         # link: profile and/or LINK_* = value

Every fault is refused with file, line and field: a missing or mistyped value, a kind
that does not exist, and a key the kind does not have (a misspelt `duraton_s` would
otherwise be silently ignored).

The model's names (segments, events, actions, Scenario, the limits, tick_time_s, ...) are
re-exported here, the one import of the callers; protocol.scenario_model holds them.
"""

from __future__ import annotations

import csv
import io
import math
import re
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from protocol.link_profiles import PROFILE_NAMES, link_profile
from protocol.params import ParamError, spec
from protocol.scenario_model import (
    AXES,
    DEFAULT_GUST_DECAY_S,
    EVENT_KINDS,
    EVENT_TYPES,
    FAILURE_ENABLE_PARAM,
    FAILURE_INSTANCES,
    FAILURE_TYPES,
    FAILURE_UNIT_TYPES,
    FAILURE_UNITS,
    MAX_DURATION_S,
    MAX_GUST_DECAY_S,
    MAX_GUST_N,
    MAX_LOAD_ARM_M,
    MAX_LOAD_KG,
    MAX_LOAD_TORQUE_NM,
    SEGMENT_KINDS,
    TICK_NS,
    ClearEvent,
    CommandAction,
    CsvSegment,
    Event,
    EventAction,
    FailureEvent,
    GustEvent,
    LinkEvent,
    LoadEvent,
    ParamAction,
    Params7,
    RampSegment,
    ResetEvent,
    Scenario,
    ScenarioError,
    Segment,
    SineSegment,
    StepSegment,
    event_tick,
    link_param_names,
    tick_time_s,
)

__all__ = [
    "AXES", "DEFAULT_GUST_DECAY_S", "EVENT_KINDS", "EVENT_TYPES", "FAILURE_ENABLE_PARAM", "FAILURE_INSTANCES",
    "FAILURE_TYPES", "FAILURE_UNITS", "FAILURE_UNIT_TYPES", "MAX_DURATION_S", "MAX_GUST_DECAY_S", "MAX_GUST_N",
    "MAX_LOAD_ARM_M", "MAX_LOAD_KG", "MAX_LOAD_TORQUE_NM", "SEGMENT_KINDS", "TICK_NS", "ClearEvent", "CommandAction",
    "CsvSegment", "Event", "EventAction", "FailureEvent", "GustEvent", "LinkEvent", "LoadEvent", "ParamAction",
    "Params7", "RampSegment", "ResetEvent", "Scenario", "ScenarioError", "Segment", "SineSegment", "StepSegment",
    "builtin_scenario_names", "event_tick", "link_param_names", "load_scenario", "parse_scenario", "tick_time_s",
]


_NUMBER = (int, float)

_SEGMENT_COMMON = ("axis", "kind", "start_s", "end_s")
_SEGMENT_KEYS: dict[str, tuple[str, ...]] = {
    "step": ("value_deg",),
    "ramp": ("from_deg", "to_deg"),
    "sine": ("amplitude_deg", "freq_hz", "phase_deg"),
    "csv": ("file", "data"),
}
_EVENT_COMMON = ("at_s", "kind")
_EVENT_KEYS: dict[str, tuple[str, ...]] = {
    "load": ("mass_kg", "x_m", "y_m", "duration_s", "torque_Nm"),
    "gust": ("peak1_N", "peak2_N", "decay_s"),
    "clear": (),
    "reset": (),
    "failure": ("unit", "type", "instance"),
    "link": ("profile",),  # and any LINK_* parameter (link_param_names())
}
_TOP_KEYS = ("name", "title", "duration_s", "paper_table", "paper_max_error_deg", "setpoint", "event")


class _Ctx:
    """Locates a table's line in the source text for error messages."""

    def __init__(self, text: str, source: str) -> None:
        self.source = source
        self.lines = text.splitlines()

    def line_of_table(self, array_name: str, index: int) -> int:
        pat = re.compile(rf"^\s*\[\[\s*{re.escape(array_name)}\s*\]\]")
        n = -1
        for i, line in enumerate(self.lines, start=1):
            if pat.match(line):
                n += 1
                if n == index:
                    return i
        return 0

    def line_of_key(self, key: str, after_line: int = 0) -> int:
        """The line of `key = ...` in the table starting at after_line (0: the top level); after_line if absent."""
        pat = re.compile(rf"^\s*{re.escape(key)}\s*=")
        for i in range(max(after_line, 1), len(self.lines) + 1):
            text = self.lines[i - 1]
            if i > after_line and text.lstrip().startswith("["):
                break
            if pat.match(text):
                return i
        return after_line

    def error(self, line: int, fieldname: str, why: str) -> ScenarioError:
        where = f"{self.source}:{line}" if line else self.source
        return ScenarioError(f"{where}: field '{fieldname}': {why}")

    def refuse_unknown(self, table: dict[str, Any], allowed: tuple[str, ...], line: int, what: str) -> None:
        for key in table:
            if key not in allowed:
                raise self.error(self.line_of_key(key, line) or line, key,
                                 f"unknown field of {what}; valid: {', '.join(allowed)}")


def _num(table: dict[str, Any], key: str, ctx: _Ctx, line: int, *, required: bool = True, default: float = 0.0,
         positive: bool = False, nonneg: bool = False, top: float | None = None,
         magnitude: float | None = None) -> float:
    """A finite number; positive: > 0; nonneg: >= 0; top: at most this (the vehicle's limit,
    said with the whole range); magnitude: |v| at most this."""
    if key not in table:
        if required:
            raise ctx.error(line, key, "missing")
        return default
    v = table[key]
    kline = ctx.line_of_key(key, line)
    if isinstance(v, bool) or not isinstance(v, _NUMBER):
        raise ctx.error(kline, key, f"expected a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ctx.error(kline, key, f"{v} is not finite")
    if top is not None:
        low_ok = v > 0 if positive else v >= 0 if nonneg else True
        if not low_ok or v > top:
            lo = "(0" if positive else "[0" if nonneg else "(-inf"
            raise ctx.error(kline, key, f"{v:g} is out of range; the vehicle takes {lo}, {top:g}]")
    if magnitude is not None and abs(v) > magnitude:
        raise ctx.error(kline, key, f"{v:g} is out of range; the vehicle takes [-{magnitude:g}, {magnitude:g}]")
    if positive and v <= 0:
        raise ctx.error(kline, key, f"{v} must be > 0")
    if nonneg and v < 0:
        raise ctx.error(kline, key, f"{v} must be >= 0")
    return v


def _kind(tab: dict[str, Any], kinds: tuple[str, ...], ctx: _Ctx, line: int) -> str:
    kind = tab.get("kind")
    if kind not in kinds:
        raise ctx.error(ctx.line_of_key("kind", line) or line, "kind", f"{kind!r} is not one of {', '.join(kinds)}")
    return str(kind)


def _parse_segment(tab: dict[str, Any], i: int, ctx: _Ctx, duration_s: float, base_dir: Path | None,
                   read_file: Callable[[Path], str] | None = None) -> Segment:
    line = ctx.line_of_table("setpoint", i)
    axis = tab.get("axis")
    if axis not in AXES:
        raise ctx.error(ctx.line_of_key("axis", line) or line, "axis", f"{axis!r} is not one of {', '.join(AXES)}")
    kind = _kind(tab, SEGMENT_KINDS, ctx, line)
    ctx.refuse_unknown(tab, _SEGMENT_COMMON + _SEGMENT_KEYS[kind], line, f"a {kind} setpoint")
    start = _num(tab, "start_s", ctx, line, required=False, default=0.0, nonneg=True)
    end = _num(tab, "end_s", ctx, line, required=False, default=duration_s)
    if end <= start:
        raise ctx.error(ctx.line_of_key("end_s", line), "end_s", f"{end} must be after start_s ({start})")
    d2r = math.radians
    ax = AXES.index(str(axis))
    if kind == "step":
        return StepSegment(ax, start, end, d2r(_num(tab, "value_deg", ctx, line)))
    if kind == "ramp":
        return RampSegment(ax, start, end, d2r(_num(tab, "from_deg", ctx, line)), d2r(_num(tab, "to_deg", ctx, line)))
    if kind == "sine":
        return SineSegment(ax, start, end, d2r(_num(tab, "amplitude_deg", ctx, line)),
                           _num(tab, "freq_hz", ctx, line, positive=True),
                           d2r(_num(tab, "phase_deg", ctx, line, required=False)))
    ts, vs = _csv_samples(tab, ctx, line, base_dir, read_file)
    return CsvSegment(ax, start, end, ts, vs)


def _csv_samples(tab: dict[str, Any], ctx: _Ctx, line: int, base_dir: Path | None,
                 read_file: Callable[[Path], str] | None = None) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A csv segment's samples: a file of "t_s,value_deg" rows (times relative to start_s), or inline `data`;
    `read_file` reads the file (OSError if it may not: the ground station's bounded reader), else read_text."""
    if "file" in tab:
        name = tab["file"]
        path = Path(name) if base_dir is None else base_dir / name
        try:
            text = read_file(path) if read_file is not None else path.read_text()
        except OSError as exc:
            raise ctx.error(ctx.line_of_key("file", line), "file", f"cannot read {path}: {exc.strerror}") from None
    elif "data" in tab:
        text = str(tab["data"])
    else:
        raise ctx.error(line, "file", "a csv segment needs 'file' or 'data'")
    ts: list[float] = []
    vs: list[float] = []
    for row_no, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        if not row or row[0].strip().startswith("#"):
            continue
        try:
            t, v = float(row[0]), float(row[1])
        except (ValueError, IndexError):
            if row_no == 1:
                continue  # a header row
            raise ctx.error(line, "data",
                            f"csv row {row_no}: expected 't_s,value_deg', got {','.join(row)!r}") from None
        if not (math.isfinite(t) and math.isfinite(v)):
            raise ctx.error(line, "data", f"csv row {row_no}: non-finite value")
        if ts and t <= ts[-1]:
            raise ctx.error(line, "data", f"csv row {row_no}: time {t} does not increase")
        ts.append(t)
        vs.append(math.radians(v))
    if len(ts) < 1:
        raise ctx.error(line, "data", "csv has no samples")
    return tuple(ts), tuple(vs)


def _parse_event(tab: dict[str, Any], i: int, ctx: _Ctx, duration_s: float) -> Event:
    line = ctx.line_of_table("event", i)
    kind = _kind(tab, EVENT_KINDS, ctx, line)
    allowed = _EVENT_COMMON + _EVENT_KEYS[kind] + (link_param_names() if kind == "link" else ())
    ctx.refuse_unknown(tab, allowed, line, f"a {kind} event")
    at = _num(tab, "at_s", ctx, line, nonneg=True)
    if at > duration_s:
        raise ctx.error(ctx.line_of_key("at_s", line), "at_s", f"{at} is after the end ({duration_s} s)")
    if kind == "failure":
        return _parse_failure(tab, at, ctx, line)
    if kind == "link":
        return _parse_link(tab, at, ctx, line)
    if kind == "load":
        torque = tab.get("torque_Nm", [0.0, 0.0, 0.0])
        tline = ctx.line_of_key("torque_Nm", line)
        if not (isinstance(torque, list) and len(torque) == 3
                and all(isinstance(x, _NUMBER) and not isinstance(x, bool) and math.isfinite(x) for x in torque)):
            raise ctx.error(tline, "torque_Nm", f"expected 3 finite numbers, got {torque!r}")
        big = next((float(x) for x in torque if abs(x) > MAX_LOAD_TORQUE_NM), None)
        if big is not None:
            raise ctx.error(tline, "torque_Nm", f"{big:g} is out of range; the vehicle takes "
                                                f"[-{MAX_LOAD_TORQUE_NM:g}, {MAX_LOAD_TORQUE_NM:g}] per axis")
        return LoadEvent(at, mass_kg=_num(tab, "mass_kg", ctx, line, required=False, nonneg=True, top=MAX_LOAD_KG),
                         x_m=_num(tab, "x_m", ctx, line, required=False, magnitude=MAX_LOAD_ARM_M),
                         y_m=_num(tab, "y_m", ctx, line, required=False, magnitude=MAX_LOAD_ARM_M),
                         duration_s=_num(tab, "duration_s", ctx, line, required=False, nonneg=True,
                                         top=MAX_DURATION_S),
                         torque_Nm=(float(torque[0]), float(torque[1]), float(torque[2])))
    if kind == "gust":
        return GustEvent(at, peak1_N=_num(tab, "peak1_N", ctx, line, nonneg=True, top=MAX_GUST_N),
                         peak2_N=_num(tab, "peak2_N", ctx, line, nonneg=True, top=MAX_GUST_N),
                         decay_s=_num(tab, "decay_s", ctx, line, required=False, default=DEFAULT_GUST_DECAY_S,
                                      positive=True, top=MAX_GUST_DECAY_S))
    if kind == "clear":
        return ClearEvent(at)
    return ResetEvent(at)


def _parse_failure(tab: dict[str, Any], at: float, ctx: _Ctx, line: int) -> FailureEvent:
    unit = tab.get("unit")
    if unit not in FAILURE_UNITS:
        raise ctx.error(ctx.line_of_key("unit", line), "unit", f"{unit!r} is not one of {', '.join(FAILURE_UNITS)}")
    types = FAILURE_UNIT_TYPES[str(unit)]
    ftype = tab.get("type")
    if ftype not in types:
        raise ctx.error(ctx.line_of_key("type", line), "type", f"{ftype!r} is not a failure of a {unit}; valid: "
                                                               f"{', '.join(types)}")
    top = FAILURE_INSTANCES[str(unit)]
    instance = tab.get("instance", 0)
    if isinstance(instance, bool) or not isinstance(instance, int) or not 0 <= instance <= top:
        raise ctx.error(ctx.line_of_key("instance", line), "instance",
                        f"{instance!r} must be a whole number from 0 (all) to {top}")
    return FailureEvent(at, unit=str(unit), type=str(ftype), instance=instance)


def _parse_link(tab: dict[str, Any], at: float, ctx: _Ctx, line: int) -> LinkEvent:
    values: dict[str, float] = {}
    profile = tab.get("profile", "")
    if profile != "":
        if not isinstance(profile, str) or profile not in PROFILE_NAMES:
            raise ctx.error(ctx.line_of_key("profile", line), "profile",
                            f"{profile!r} is not one of {', '.join(PROFILE_NAMES)}")
        values.update(link_profile(profile))
    for name in link_param_names():
        if name not in tab:
            continue
        v = tab[name]
        kline = ctx.line_of_key(name, line)
        if isinstance(v, bool) or not isinstance(v, _NUMBER):
            raise ctx.error(kline, name, f"expected a number, got {v!r}")
        try:
            values[name] = spec(name).validate(float(v))
        except ParamError as exc:
            raise ctx.error(kline, name, str(exc).removeprefix(f"{name}: ")) from None
    if not values:
        raise ctx.error(line, "profile", f"a link event needs a profile or LINK_* values "
                                         f"({', '.join(link_param_names())})")
    order = link_param_names()
    return LinkEvent(at, values=tuple((n, values[n]) for n in order if n in values), profile=str(profile))


def _controller_names() -> tuple[str, ...]:
    """The registered controllers' names (protocol.controllers: the built-in ones and the plug-ins)."""
    from protocol.params import CONTROLLER_NAMES

    return CONTROLLER_NAMES


def _tables(doc: dict[str, Any], key: str, ctx: _Ctx) -> list[dict[str, Any]]:
    value = doc.get(key, [])
    if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
        raise ctx.error(ctx.line_of_key(key), key, f"must be an array of tables ([[{key}]])")
    return value


def parse_scenario(text: str, source: str = "<text>", base_dir: Path | None = None,
                   read_file: Callable[[Path], str] | None = None) -> Scenario:
    """Parse scenario TOML text; ScenarioError names the file, line and field of any fault. read_file:
    what reads a csv segment's file (None: Path.read_text)."""
    ctx = _Ctx(text, source)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    for key in doc:
        if key not in _TOP_KEYS:
            line = ctx.line_of_key(key) or next((i for i, t in enumerate(ctx.lines, start=1)
                                                 if re.match(rf"^\s*\[+\s*{re.escape(key)}\b", t)), 0)
            raise ctx.error(line, key, f"unknown field of a scenario; valid: {', '.join(_TOP_KEYS)}")
    name = doc.get("name")
    if not isinstance(name, str) or not name:
        raise ctx.error(ctx.line_of_key("name"), "name", "missing or not a string")
    duration = _num(doc, "duration_s", ctx, ctx.line_of_key("duration_s"), positive=True)
    segments = tuple(_parse_segment(t, i, ctx, duration, base_dir, read_file)
                     for i, t in enumerate(_tables(doc, "setpoint", ctx)))
    parsed = [_parse_event(t, i, ctx, duration) for i, t in enumerate(_tables(doc, "event", ctx))]
    events = tuple(sorted(parsed, key=lambda e: e.at_s))
    paper: dict[str, tuple[float, float, float]] = {}
    table = doc.get("paper_max_error_deg", {})
    if not isinstance(table, dict):
        raise ctx.error(ctx.line_of_key("paper_max_error_deg"), "paper_max_error_deg", "expected a table")
    known = _controller_names()
    head = next((i for i, t in enumerate(ctx.lines, start=1) if re.match(r"^\s*\[\s*paper_max_error_deg\s*\]", t)), 0)
    for ctrl, vals in table.items():
        if ctrl not in known:
            raise ctx.error(ctx.line_of_key(ctrl, head) if head else ctx.line_of_key(f"paper_max_error_deg.{ctrl}"),
                            f"paper_max_error_deg.{ctrl}", f"unknown controller; valid: {', '.join(known)}")
        if (isinstance(vals, list) and len(vals) == 3
                and all(isinstance(x, _NUMBER) and not isinstance(x, bool) for x in vals)):
            paper[ctrl] = (float(vals[0]), float(vals[1]), float(vals[2]))
        else:
            raise ctx.error(ctx.line_of_key(ctrl), f"paper_max_error_deg.{ctrl}", "expected [roll, pitch, yaw]")
    return Scenario(name=name, title=str(doc.get("title", name)), duration_s=duration, segments=segments,
                    events=events, paper_table=str(doc.get("paper_table", "")), paper_max_error_deg=paper,
                    source=source)


def builtin_scenario_names() -> list[str]:
    """Names of the scenarios shipped with the package (paper-1, paper-2, paper-3)."""
    folder = resources.files("protocol") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A shipped scenario by name, or a user file by path; ScenarioError if neither."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        try:
            text = path.read_text()
        except OSError as exc:
            raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
        return parse_scenario(text, source=str(path), base_dir=path.parent)
    names = builtin_scenario_names()
    if name_or_path not in names:
        raise ScenarioError(f"unknown scenario {name_or_path!r}; valid: {', '.join(names)} or a .toml file")
    res = resources.files("protocol") / "scenarios" / f"{name_or_path}.toml"
    return parse_scenario(res.read_text(), source=f"{name_or_path}.toml")
