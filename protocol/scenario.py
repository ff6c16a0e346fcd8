"""Scenarios as data: time-stamped setpoint segments and disturbance events.

A scenario file is TOML (see protocol/scenarios/*.toml). Parsing is pure (text in,
Scenario out); `load_scenario` only reads the file or the packaged resource.

    name = "paper-2"
    duration_s = 60.0
    [[setpoint]]              # segments add up per axis; no segment = 0
    axis = "roll"             # roll | pitch | yaw
    kind = "step"             # step | ramp | sine | csv
    start_s = 10.0            # active for start_s < t <= end_s
    end_s = 25.0
    value_deg = 10.0          # step: value; ramp: from_deg/to_deg; sine: amplitude_deg, freq_hz, phase_deg
    [[event]]
    at_s = 10.0
    kind = "load"             # load | gust | clear | reset
    mass_kg = 0.1
    x_m = 0.0
    y_m = 0.1
    duration_s = 10.0
"""

from __future__ import annotations

import bisect
import csv
import io
import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

AXES = ("roll", "pitch", "yaw")
SEGMENT_KINDS = ("step", "ramp", "sine", "csv")
EVENT_KINDS = ("load", "gust", "clear", "reset")


class ScenarioError(ValueError):
    """A scenario that cannot be played; the message names the file, line and field."""


@dataclass(frozen=True, slots=True)
class Segment:
    """One reference segment on one axis; contributes for start_s < t <= end_s."""

    axis: int
    kind: str
    start_s: float
    end_s: float
    value_rad: float = 0.0
    from_rad: float = 0.0
    to_rad: float = 0.0
    amplitude_rad: float = 0.0
    freq_hz: float = 0.0
    phase_rad: float = 0.0
    csv_t_s: tuple[float, ...] = ()
    csv_value_rad: tuple[float, ...] = ()

    def value(self, t_s: float) -> float:
        if not (self.start_s < t_s <= self.end_s):
            return 0.0
        if self.kind == "step":
            return self.value_rad
        if self.kind == "ramp":
            span = self.end_s - self.start_s
            return self.from_rad + (self.to_rad - self.from_rad) * (t_s - self.start_s) / span
        if self.kind == "sine":
            return self.amplitude_rad * math.sin(2 * math.pi * self.freq_hz * (t_s - self.start_s) + self.phase_rad)
        # csv: piecewise linear through the samples (times relative to start_s), held at the ends
        rel = t_s - self.start_s
        ts, vs = self.csv_t_s, self.csv_value_rad
        i = bisect.bisect_right(ts, rel)
        if i == 0:
            return vs[0]
        if i >= len(ts):
            return vs[-1]
        f = (rel - ts[i - 1]) / (ts[i] - ts[i - 1])
        return vs[i - 1] + f * (vs[i] - vs[i - 1])


@dataclass(frozen=True, slots=True)
class Event:
    """A disturbance event sent as a simulation command at scenario time at_s."""

    at_s: float
    kind: str
    mass_kg: float = 0.0
    x_m: float = 0.0
    y_m: float = 0.0
    duration_s: float = 0.0
    torque_Nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    peak1_N: float = 0.0
    peak2_N: float = 0.0
    decay_s: float = 2.0


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    title: str
    duration_s: float
    segments: tuple[Segment, ...]
    events: tuple[Event, ...]
    paper_table: str = ""
    #: controller name -> (roll, pitch, yaw) max |error| in degrees, as printed in the paper
    paper_max_error_deg: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    source: str = "<text>"

    def reference_rad(self, t_s: float) -> tuple[float, float, float]:
        """The (roll, pitch, yaw) reference at scenario time t_s, radians."""
        out = [0.0, 0.0, 0.0]
        for seg in self.segments:
            out[seg.axis] += seg.value(t_s)
        return out[0], out[1], out[2]


_NUMBER = (int, float)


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
        pat = re.compile(rf"^\s*{re.escape(key)}\s*=")
        for i in range(max(after_line, 1), len(self.lines) + 1):
            if pat.match(self.lines[i - 1]):
                return i
            if i > after_line and after_line and self.lines[i - 1].lstrip().startswith("[") and i != after_line:
                break
        return after_line

    def error(self, line: int, fieldname: str, why: str) -> ScenarioError:
        where = f"{self.source}:{line}" if line else self.source
        return ScenarioError(f"{where}: field '{fieldname}': {why}")


def _num(table: dict, key: str, ctx: _Ctx, line: int, *, required: bool = True, default: float = 0.0,
         positive: bool = False, nonneg: bool = False) -> float:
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
    if positive and v <= 0:
        raise ctx.error(kline, key, f"{v} must be > 0")
    if nonneg and v < 0:
        raise ctx.error(kline, key, f"{v} must be >= 0")
    return v


def _parse_segment(tab: dict, i: int, ctx: _Ctx, duration_s: float, base_dir: Path | None) -> Segment:
    line = ctx.line_of_table("setpoint", i)
    axis = tab.get("axis")
    if axis not in AXES:
        raise ctx.error(ctx.line_of_key("axis", line) or line, "axis", f"{axis!r} is not one of {', '.join(AXES)}")
    kind = tab.get("kind")
    if kind not in SEGMENT_KINDS:
        raise ctx.error(ctx.line_of_key("kind", line) or line, "kind", f"{kind!r} is not one of {', '.join(SEGMENT_KINDS)}")
    start = _num(tab, "start_s", ctx, line, required=False, default=0.0, nonneg=True)
    end = _num(tab, "end_s", ctx, line, required=False, default=duration_s)
    if end <= start:
        raise ctx.error(ctx.line_of_key("end_s", line), "end_s", f"{end} must be after start_s ({start})")
    d2r = math.radians
    ax = AXES.index(axis)
    if kind == "step":
        return Segment(ax, kind, start, end, value_rad=d2r(_num(tab, "value_deg", ctx, line)))
    if kind == "ramp":
        return Segment(ax, kind, start, end, from_rad=d2r(_num(tab, "from_deg", ctx, line)),
                       to_rad=d2r(_num(tab, "to_deg", ctx, line)))
    if kind == "sine":
        return Segment(ax, kind, start, end, amplitude_rad=d2r(_num(tab, "amplitude_deg", ctx, line)),
                       freq_hz=_num(tab, "freq_hz", ctx, line, positive=True),
                       phase_rad=d2r(_num(tab, "phase_deg", ctx, line, required=False)))
    # csv: a file of "t_s,value_deg" rows (times relative to start_s), or inline text under `data`
    if "file" in tab:
        name = tab["file"]
        path = Path(name) if base_dir is None else base_dir / name
        try:
            text = path.read_text()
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
            raise ctx.error(line, "data", f"csv row {row_no}: expected 't_s,value_deg', got {','.join(row)!r}") from None
        if not (math.isfinite(t) and math.isfinite(v)):
            raise ctx.error(line, "data", f"csv row {row_no}: non-finite value")
        if ts and t <= ts[-1]:
            raise ctx.error(line, "data", f"csv row {row_no}: time {t} does not increase")
        ts.append(t)
        vs.append(math.radians(v))
    if len(ts) < 1:
        raise ctx.error(line, "data", "csv has no samples")
    return Segment(ax, kind, start, end, csv_t_s=tuple(ts), csv_value_rad=tuple(vs))


def _parse_event(tab: dict, i: int, ctx: _Ctx) -> Event:
    line = ctx.line_of_table("event", i)
    kind = tab.get("kind")
    if kind not in EVENT_KINDS:
        raise ctx.error(ctx.line_of_key("kind", line) or line, "kind", f"{kind!r} is not one of {', '.join(EVENT_KINDS)}")
    at = _num(tab, "at_s", ctx, line, nonneg=True)
    if kind == "load":
        torque = tab.get("torque_Nm", [0.0, 0.0, 0.0])
        if not (isinstance(torque, list) and len(torque) == 3 and all(isinstance(x, _NUMBER) and math.isfinite(x) for x in torque)):
            raise ctx.error(ctx.line_of_key("torque_Nm", line), "torque_Nm", f"expected 3 finite numbers, got {torque!r}")
        return Event(at, kind, mass_kg=_num(tab, "mass_kg", ctx, line, required=False, nonneg=True),
                     x_m=_num(tab, "x_m", ctx, line, required=False), y_m=_num(tab, "y_m", ctx, line, required=False),
                     duration_s=_num(tab, "duration_s", ctx, line, required=False, nonneg=True),
                     torque_Nm=(float(torque[0]), float(torque[1]), float(torque[2])))
    if kind == "gust":
        return Event(at, kind, peak1_N=_num(tab, "peak1_N", ctx, line, nonneg=True),
                     peak2_N=_num(tab, "peak2_N", ctx, line, nonneg=True),
                     decay_s=_num(tab, "decay_s", ctx, line, required=False, default=2.0, positive=True))
    return Event(at, kind)


def parse_scenario(text: str, source: str = "<text>", base_dir: Path | None = None) -> Scenario:
    """Parse scenario TOML text; ScenarioError names the file, line and field of any fault."""
    ctx = _Ctx(text, source)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    name = doc.get("name")
    if not isinstance(name, str) or not name:
        raise ctx.error(ctx.line_of_key("name"), "name", "missing or not a string")
    duration = _num(doc, "duration_s", ctx, ctx.line_of_key("duration_s"), positive=True)
    segs = doc.get("setpoint", [])
    evs = doc.get("event", [])
    if not isinstance(segs, list) or not isinstance(evs, list):
        raise ctx.error(0, "setpoint", "setpoint and event must be arrays of tables ([[setpoint]], [[event]])")
    segments = tuple(_parse_segment(t, i, ctx, duration, base_dir) for i, t in enumerate(segs))
    events = tuple(sorted((_parse_event(t, i, ctx) for i, t in enumerate(evs)), key=lambda e: e.at_s))
    for i, e in enumerate(events):
        if e.at_s > duration:
            raise ctx.error(ctx.line_of_table("event", i), "at_s", f"{e.at_s} is after the end ({duration} s)")
    paper: dict[str, tuple[float, float, float]] = {}
    for ctrl, vals in doc.get("paper_max_error_deg", {}).items():
        if isinstance(vals, list) and len(vals) == 3:
            paper[ctrl] = (float(vals[0]), float(vals[1]), float(vals[2]))
        else:
            raise ctx.error(ctx.line_of_key(ctrl), f"paper_max_error_deg.{ctrl}", "expected [roll, pitch, yaw]")
    return Scenario(name=name, title=str(doc.get("title", name)), duration_s=duration, segments=segments,
                    events=events, paper_table=str(doc.get("paper_table", "")), paper_max_error_deg=paper,
                    source=source)


#: Scenario time runs on the vehicle's 1 ms control grid, counted from arming.
TICK_NS = 1_000_000


def tick_time_s(tick: int) -> float:
    """Scenario time (s) of control tick `tick` since arming; exact for whole milliseconds.

    The offline runner and the ground station both sample the reference with this, so
    a step at 10.0 s switches on the same tick on both sides.
    """
    return tick * TICK_NS / 1e9


def event_tick(event: Event) -> int:
    """The control tick (1 ms, since arming) at which an event applies."""
    return int(round(event.at_s * 1e9 / TICK_NS))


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
