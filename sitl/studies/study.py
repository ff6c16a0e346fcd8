"""`sitl study SPEC.toml --out DIR [--workers N] [--force]`: one report of campaigns, margins and edges.

    [[campaign]]                       # a campaign file (docs/campaigns.md), relative to this file
    path = "quick.toml"
    name = "quick"                     # optional (default: the file's stem): flown into DIR/campaign-quick/
    [[margins]]                        # the options of `sitl margins` (docs/margins.md)
    controller = "rdcdrc"
    axis = "roll"                      # roll | pitch | yaw | all (default all)
    amplitude = [5.0]                  # rad/s^2 at u_D (default [5.0])
    preset_file = "../presets/x.toml"  # optional
    param = ["SIM_J_SCALE=1.1"]        # optional NAME=VALUE list
    [[edge]]                           # the options of `sitl edge` (docs/margins.md, "Edges")
    controller = "cdrc"
    param = "SIM_MOTOR_TAU"            # the parameter walked
    from = 0.03
    to = 0.08
    scenario = "paper-2"               # optional (default paper-2)
    seeds = 2                          # optional (default 2)
    duration_s = 4.0                   # optional: fly only the scenario's first seconds
    preset_file = "../presets/x.toml"  # optional
    params = ["SIM_J_SCALE=1.1"]       # optional fixed NAME=VALUE list
    [[rejection]]                      # the options of `sitl rejection` (docs/margins.md, "Rejection")
    controllers = ["pid", "rdcdrc"]    # every law named is swept; one figure overlays them
    axis = "roll"                      # roll | pitch | yaw | all (default all)
    amplitude = 5.0                    # optional, rad/s^2 at u_D
    freqs_hz = [0.5, 1, 2, 5, 10]      # optional (default the margins' 30 from 0.3 to 120 Hz)
    noise = [0.0025, 0.005, 0.01]      # optional gyro noise sweep, rad/s ([] or [0]: none)
    scenario = "paper-2"               # optional, and seeds, duration_s, preset_file, param as above

A campaign file is a study file too (the report of that one campaign). Every campaign is flown by
the campaign code itself (`sitl.studies.campaign.cli.run`: runs.csv, summary.md, summary.json when
it writes one, the box plots in DIR/campaign-NAME/), every margins entry by `identify_axis`
(DIR/margins-K.json and its Bode figure), every edge entry by `find_edge` (DIR/edge-K.json), every
rejection entry by `sitl.studies.rejection.run_request` (DIR/rejection-K.json and its figure); then
DIR/report.html (sitl.studies.report_html) shows every table, each row with the command that
reproduces it. Every entry is checked before anything flies; a fault is one line
`FILE:LINE: [[margins]] 1 amplitude: why`. docs/study.md, "sitl study".

A DIR holding a report.html is refused unless --force (then every part is run again); without
it, a campaign already in DIR/campaign-NAME/ (a study stopped half-way) is continued (--resume).
Of the options every sitl command takes, --no-log is accepted (a study writes no onboard log);
the others are refused (the study file holds every value).
"""

from __future__ import annotations

import argparse
import datetime as dt
import difflib
import json
import math
import re
import shlex
import sys
import time
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from protocol.params import ParamError
from protocol.scenario import ScenarioError
from sitl.studies.campaign.cli import write_whole
from sitl.studies.campaign.spec import TOP_KEYS as CAMPAIGN_KEYS
from sitl.studies.report_html import Figure, Report, Section, Table, parse_summary_markdown, records_table

if TYPE_CHECKING:
    from sitl.studies.campaign.cli import Campaign
    from sitl.studies.edge import EdgeRequest
    from sitl.studies.rejection import RejectionRequest

STUDY_KEYS = ("campaign", "margins", "edge", "rejection")
CAMPAIGN_ENTRY_KEYS = ("path", "name")
MARGINS_KEYS = ("controller", "axis", "amplitude", "preset_file", "param")
EDGE_KEYS = ("controller", "param", "from", "to", "scenario", "seeds", "duration_s", "preset_file", "params")
REJECTION_KEYS = ("controllers", "axis", "amplitude", "freqs_hz", "noise", "scenario", "seeds", "duration_s",
                  "preset_file", "param")
AXES = ("roll", "pitch", "yaw", "all")
#: the page the study writes in --out
REPORT = "report.html"
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


class StudyError(ParamError):
    """A study that cannot run; the message is the one line to print (`FILE:LINE: field: why`)."""


# --- the study file ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CampaignEntry:
    """A campaign of the study: its name (DIR/campaign-NAME/), its file (resolved), the study file's line."""

    name: str
    path: str
    line: int = 0


@dataclass(frozen=True, slots=True)
class MarginsEntry:
    """A `sitl margins` run: its options."""

    index: int
    controller: str
    axis: str
    amplitudes: tuple[float, ...]
    preset_file: str | None
    params: tuple[str, ...]
    line: int = 0

    def argv(self, axis: str | None = None, amplitudes: Sequence[float] | None = None) -> list[str]:
        """The options of `sitl margins` (one axis and amplitude when given: one row's command)."""
        out = ["--controller", self.controller, "--axis", axis or self.axis]
        for a in (self.amplitudes if amplitudes is None else amplitudes):
            out += ["--amplitude", f"{a:g}"]
        if self.preset_file:
            out += ["--preset-file", self.preset_file]
        for p in self.params:
            out += ["--param", p]
        return out

    def command(self, axis: str | None = None, amplitudes: Sequence[float] | None = None) -> str:
        return shlex.join(["sitl", "margins", *self.argv(axis, amplitudes), "--json"])


def _flight_argv(scenario: str, seeds: int, duration_s: float | None, preset_file: str | None,
                 params: Sequence[str]) -> list[str]:
    """The options of the flights an edge or rejection entry flies: scenario, seeds, duration,
    preset file and fixed values."""
    out = ["--scenario", scenario, "--seeds", str(seeds)]
    if duration_s is not None:
        out += ["--duration-s", f"{duration_s:g}"]
    if preset_file:
        out += ["--preset-file", preset_file]
    for p in params:
        out += ["--param", p]
    return out


@dataclass(frozen=True, slots=True)
class EdgeEntry:
    """A `sitl edge` run: its options."""

    index: int
    controller: str
    param: str
    from_value: float
    to_value: float
    scenario: str
    seeds: int
    duration_s: float | None
    preset_file: str | None
    params: tuple[str, ...]
    line: int = 0

    def argv(self) -> list[str]:
        out = ["--controller", self.controller, "--param", self.param, "--from", f"{self.from_value:g}",
               "--to", f"{self.to_value:g}"]
        return out + _flight_argv(self.scenario, self.seeds, self.duration_s, self.preset_file, self.params)

    def command(self) -> str:
        return shlex.join(["sitl", "edge", *self.argv(), "--json"])


@dataclass(frozen=True, slots=True)
class RejectionEntry:
    """A `sitl rejection` run per law: its options."""

    index: int
    controllers: tuple[str, ...]
    axis: str
    amplitude: float | None
    freqs_hz: tuple[float, ...]
    noise: tuple[float, ...] | None
    scenario: str
    seeds: int
    duration_s: float | None
    preset_file: str | None
    params: tuple[str, ...]
    line: int = 0

    def argv(self, controller: str, axis: str | None = None, noise: Sequence[float] | None = None) -> list[str]:
        """The options of `sitl rejection` for one law (one axis, or one noise value: one row's command)."""
        out = ["--controller", controller, "--axis", axis or self.axis]
        if self.amplitude is not None:
            out += ["--amplitude", f"{self.amplitude:g}"]
        for f in self.freqs_hz:
            out += ["--freq", f"{f:g}"]
        vals = self.noise if noise is None else tuple(noise)
        for x in vals or ():
            out += ["--noise", f"{x:g}"]
        if vals is not None and not vals:
            out += ["--noise", "0"]  # no sweep
        return out + _flight_argv(self.scenario, self.seeds, self.duration_s, self.preset_file, self.params)

    def command(self, controller: str, axis: str | None = None, noise: Sequence[float] | None = None) -> str:
        return shlex.join(["sitl", "rejection", *self.argv(controller, axis, noise), "--json"])


@dataclass(frozen=True, slots=True)
class StudySpec:
    """A checked study file (or a campaign file, then one campaign and nothing else)."""

    source: str
    campaigns: tuple[CampaignEntry, ...]
    margins: tuple[MarginsEntry, ...]
    edges: tuple[EdgeEntry, ...]
    is_campaign_file: bool = False
    rejections: tuple[RejectionEntry, ...] = ()


def entry_line(text: str, table: str, index: int, key: str | None = None) -> int:
    """The 1-based line of `key` in the index-th (0-based) `[[table]]` of the text, or of that
    entry's header when key is None or not in it; 0 if there is no such entry."""
    seen = -1
    header = 0
    inside = False
    for n, line in enumerate(text.splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if s.startswith("["):
            inside = False
            if s.startswith("[[") and s.strip("[]").strip().strip('"') == table:
                seen += 1
                if seen == index:
                    header, inside = n, True
            elif header:
                break
            continue
        if inside and key is not None and s.split("=", 1)[0].strip().strip('"') == key:
            return n
    return header


def top_line(text: str, key: str) -> int:
    """The line of a top-level key (before any table), or of a `[key]` / `[[key]]` header; 0 if none."""
    for n, line in enumerate(text.splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if s.startswith("["):
            if s.strip("[]").strip().strip('"').split(".", 1)[0] == key:
                return n
            continue
        if s.split("=", 1)[0].strip().strip('"') == key:
            return n
    return 0


class _Entry:
    """The checks of one `[[table]]` entry, each fault `FILE:LINE: [[table]] K key: why`."""

    def __init__(self, text: str, source: str, table: str, index: int, doc: object, valid: Sequence[str]) -> None:
        self.text, self.source, self.table, self.index = text, source, table, index
        if not isinstance(doc, dict):
            raise self.fail(None, "must be a table of keys ([[" + table + "]] then key = value lines)")
        self.doc: dict[str, Any] = doc
        for key in doc:
            if key not in valid:
                close = difflib.get_close_matches(key, valid, n=1)
                hint = f"did you mean '{close[0]}'? " if close else ""
                raise self.fail(key, f"unknown key; {hint}valid: {', '.join(valid)}")

    @property
    def line(self) -> int:
        return entry_line(self.text, self.table, self.index)

    def where(self, key: str | None) -> str:
        line = entry_line(self.text, self.table, self.index, key)
        return f"{self.source}:{line}" if line else self.source

    def fail(self, key: str | None, why: str) -> StudyError:
        label = f"[[{self.table}]] {self.index + 1}" + (f" {key}" if key else "")
        return StudyError(f"{self.where(key)}: {label}: {why}")

    def string(self, key: str, default: str | None = None) -> str | None:
        if key not in self.doc:
            if default is None:
                return None
            return default
        v = self.doc[key]
        if not isinstance(v, str) or not v.strip():
            raise self.fail(key, f"{v!r} is not a non-empty string")
        return v.strip()

    def required_string(self, key: str) -> str:
        v = self.string(key)
        if v is None:
            raise self.fail(key, "missing")
        return v

    def number(self, key: str, required: bool = True) -> float | None:
        if key not in self.doc:
            if required:
                raise self.fail(key, "missing (a number)")
            return None
        v = self.doc[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise self.fail(key, f"{v!r} is not a number")
        return float(v)

    def assignments(self, key: str) -> tuple[str, ...]:
        v = self.doc.get(key, [])
        if isinstance(v, str):
            v = [v]
        if not isinstance(v, list) or not all(isinstance(x, str) and "=" in x for x in v):
            raise self.fail(key, f"{v!r}: give a list of \"NAME=VALUE\" strings")
        return tuple(x.strip() for x in v)

    def path(self, key: str, base: Path) -> str | None:
        v = self.string(key)
        if v is None:
            return None
        if not v.endswith(".toml"):
            raise self.fail(key, f"{v!r} is not a .toml path")
        return _resolve(base, v)


def _resolve(base: Path, entry: str) -> str:
    p = Path(entry)
    return str(p if p.is_absolute() else base / p)


def parse_study(text: str, source: str, base_dir: Path | None = None) -> StudySpec:
    """Check a study file's text (or a campaign file's: then the study of that one campaign);
    StudyError `FILE:LINE: field: why` on a fault of the study's own keys. base_dir: where
    relative paths start (default: the folder of `source`)."""
    base = base_dir if base_dir is not None else Path(source).parent
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{source}: not valid TOML: {exc}") from None
    if not any(k in doc for k in STUDY_KEYS):
        if not doc:
            raise StudyError(f"{source}: an empty study: give [[campaign]], [[margins]] or [[edge]] entries, "
                             "or a campaign's keys (docs/study.md, \"sitl study\")")
        return StudySpec(source, (CampaignEntry(Path(source).stem, source, 0),), (), (), is_campaign_file=True)
    for key in doc:
        if key in STUDY_KEYS:
            continue
        line = top_line(text, key)
        where = f"{source}:{line}" if line else source
        if key in CAMPAIGN_KEYS:
            raise StudyError(f"{where}: {key}: a campaign's key in a study file; put the campaign in its own "
                             "file and name it in a [[campaign]] entry (path = \"FILE.toml\")")
        close = difflib.get_close_matches(key, STUDY_KEYS, n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        raise StudyError(f"{where}: {key}: unknown key of a study file; {hint}valid: "
                         f"[[campaign]], [[margins]], [[edge]] (or a campaign file's keys alone)")
    for key in STUDY_KEYS:
        if key in doc and not isinstance(doc[key], list):
            line = top_line(text, key)
            raise StudyError(f"{source}:{line}: {key}: give entries as [[{key}]] tables")
    campaigns: list[CampaignEntry] = []
    for i, d in enumerate(doc.get("campaign", [])):
        e = _Entry(text, source, "campaign", i, d, CAMPAIGN_ENTRY_KEYS)
        path = e.path("path", base)
        if path is None:
            raise e.fail("path", "missing (the campaign file, relative to this file)")
        name = e.string("name") or Path(path).stem
        if not _NAME.match(name):
            raise e.fail("name", f"{name!r}: letters, digits, '.', '_' and '-' only (it names a folder)")
        if any(c.name == name for c in campaigns):
            raise e.fail("name" if "name" in e.doc else "path",
                         f"a second campaign named {name!r}; give each a name = \"...\"")
        campaigns.append(CampaignEntry(name, path, e.line))
    margins: list[MarginsEntry] = []
    for i, d in enumerate(doc.get("margins", [])):
        e = _Entry(text, source, "margins", i, d, MARGINS_KEYS)
        axis = e.string("axis", "all") or "all"
        if axis not in AXES:
            raise e.fail("axis", f"{axis!r}: give one of {', '.join(AXES)}")
        raw = e.doc.get("amplitude", [5.0])
        if not isinstance(raw, list):
            raw = [raw]
        amps: list[float] = []
        for a in raw:
            if isinstance(a, bool) or not isinstance(a, int | float) or not (math.isfinite(a) and 0 < a <= 500):
                raise e.fail("amplitude", f"{a!r}: give amplitudes in (0, 500] rad/s^2")
            amps.append(float(a))
        if not amps:
            raise e.fail("amplitude", "an empty list: give at least one amplitude")
        margins.append(MarginsEntry(i, e.required_string("controller").lower(), axis, tuple(amps),
                                    e.path("preset_file", base), e.assignments("param"), e.line))
    edges: list[EdgeEntry] = []
    for i, d in enumerate(doc.get("edge", [])):
        e = _Entry(text, source, "edge", i, d, EDGE_KEYS)
        param = e.required_string("param")
        if "=" in param:
            raise e.fail("param", f"{param!r}: the parameter walked is a name (fixed values go in params)")
        scen = e.string("scenario", "paper-2") or "paper-2"
        seeds = e.doc.get("seeds", 2)
        if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= 64:
            raise e.fail("seeds", f"{seeds!r}: give a whole number of seeds, 1 to 64")
        a, b = e.number("from"), e.number("to")
        assert a is not None and b is not None
        edges.append(EdgeEntry(i, e.required_string("controller").lower(), param, a, b,
                               _resolve(base, scen) if scen.endswith(".toml") else scen, seeds,
                               e.number("duration_s", required=False), e.path("preset_file", base),
                               e.assignments("params"), e.line))
    rejections: list[RejectionEntry] = []
    for i, d in enumerate(doc.get("rejection", [])):
        e = _Entry(text, source, "rejection", i, d, REJECTION_KEYS)
        ctrls = e.doc.get("controllers")
        if isinstance(ctrls, str):
            ctrls = [ctrls]
        if not isinstance(ctrls, list) or not ctrls or not all(isinstance(c, str) and c.strip() for c in ctrls):
            raise e.fail("controllers", f"{ctrls!r}: give a list of laws, e.g. [\"pid\", \"rdcdrc\"]")
        axis = e.string("axis", "all") or "all"
        if axis not in AXES:
            raise e.fail("axis", f"{axis!r}: give one of {', '.join(AXES)}")
        lists: dict[str, tuple[float, ...] | None] = {}
        for key in ("freqs_hz", "noise"):
            raw = e.doc.get(key)
            if raw is None:
                lists[key] = None
                continue
            if not isinstance(raw, list) or any(isinstance(x, bool) or not isinstance(x, int | float) for x in raw):
                raise e.fail(key, f"{raw!r}: give a list of numbers")
            lists[key] = tuple(float(x) for x in raw if key != "noise" or x != 0)
        seeds = e.doc.get("seeds", 1)
        if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= 64:
            raise e.fail("seeds", f"{seeds!r}: give a whole number of seeds, 1 to 64")
        scen = e.string("scenario", "paper-2") or "paper-2"
        rejections.append(RejectionEntry(
            i, tuple(c.strip().lower() for c in ctrls), axis, e.number("amplitude", required=False),
            lists["freqs_hz"] or (), lists["noise"], _resolve(base, scen) if scen.endswith(".toml") else scen, seeds,
            e.number("duration_s", required=False), e.path("preset_file", base), e.assignments("param"), e.line))
    return StudySpec(source, tuple(campaigns), tuple(margins), tuple(edges), rejections=tuple(rejections))


# --- checking every entry with the commands' own code --------------------------------------------------


class _Raising(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise StudyError(message)


def _namespace(add: Any, argv: Sequence[str]) -> argparse.Namespace:
    """argv parsed by a command's own options and those every sitl command takes."""
    from sitl.options import add_common_arguments

    p = _Raising(prog="sitl", add_help=False, allow_abbrev=False)
    add(p)
    add_common_arguments(p)
    return p.parse_args(list(argv))


def margins_values(entry: MarginsEntry) -> dict[str, float]:
    """The parameter table `sitl margins` flies for this entry (ParamError on a fault)."""
    from protocol.controllers import controllers
    from protocol.params import controller_index
    from sitl.options import params_from_args
    from sitl.studies.margins_run import add_arguments

    args = _namespace(add_arguments, entry.argv())
    names = [c.name for c in controllers()]
    if entry.controller not in names:
        raise ParamError(f"unknown controller {entry.controller!r}; valid: {', '.join(names)}")
    store = params_from_args(args)
    store.set("CTRL_TYPE", controller_index(entry.controller))
    return store.as_dict()


def rejection_requests(entry: RejectionEntry) -> tuple[RejectionRequest, ...]:
    """What `sitl rejection` flies for each law of this entry (RejectionError, ParamError or ScenarioError)."""
    from sitl.studies.rejection import add_arguments, parse_request

    return tuple(parse_request(_namespace(add_arguments, entry.argv(c))) for c in entry.controllers)


def edge_request(entry: EdgeEntry) -> EdgeRequest:
    """What `sitl edge` flies for this entry (EdgeError, ParamError or ScenarioError on a fault)."""
    from sitl.studies.edge import add_arguments, parse_request

    return parse_request(_namespace(add_arguments, entry.argv()))


@dataclass(frozen=True, slots=True)
class Checked:
    """Every entry ready: the campaigns loaded, each margins entry's values, each edge's request."""

    campaigns: tuple[Campaign, ...]
    margins: tuple[dict[str, float], ...]
    edges: tuple[EdgeRequest, ...]
    rejections: tuple[tuple[RejectionRequest, ...], ...] = ()


def check_study(spec: StudySpec, text: str) -> Checked:
    """Load and check every entry before anything flies; StudyError (one line, file and line) on a fault."""
    from sitl.studies.campaign.cli import load_campaign
    from sitl.studies.edge import EdgeError
    from sitl.studies.rejection import RejectionError

    campaigns = []
    for c in spec.campaigns:
        try:
            campaigns.append(load_campaign(c.path))
        except ParamError as exc:
            if spec.is_campaign_file:
                raise
            raise StudyError(f"{spec.source}:{c.line}: [[campaign]] {c.name}: {exc}") from None
    values = []
    for m in spec.margins:
        try:
            values.append(margins_values(m))
        except ParamError as exc:
            raise StudyError(f"{spec.source}:{m.line}: [[margins]] {m.index + 1}: {exc}") from None
    requests = []
    for e in spec.edges:
        try:
            requests.append(edge_request(e))
        except (EdgeError, ParamError, ScenarioError) as exc:
            raise StudyError(f"{spec.source}:{e.line}: [[edge]] {e.index + 1}: {exc}") from None
    rejections = []
    for r in spec.rejections:
        try:
            rejections.append(rejection_requests(r))
        except (RejectionError, ParamError, ScenarioError) as exc:
            raise StudyError(f"{spec.source}:{r.line}: [[rejection]] {r.index + 1}: {exc}") from None
    return Checked(tuple(campaigns), tuple(values), tuple(requests), tuple(rejections))


# --- the report's sections (pure: what the parts wrote in, sections out) --------------------------------


def campaign_command(entry: CampaignEntry, folder: Path) -> str:
    return shlex.join(["sitl", "campaign", entry.path, "--out", str(folder)])


def campaign_section(entry: CampaignEntry, scenario_name: str, scenario_title: str, command: str,
                     summary_md: str, summary_json: Mapping[str, Any] | None,
                     figures: Sequence[Figure]) -> Section:
    """A campaign's tables: those of its summary.md, then summary.json's pairs, divergence and
    by_param tables (with their intervals) when it has them; every row's command is the campaign's."""
    md = parse_summary_markdown(summary_md)
    tables = [Table(title, cols, rows, (command,)) for title, cols, rows in md.tables]
    if summary_json:
        for key, title in (("pairs", "Paired differences a - b (summary.json): median, bootstrap 95 % "
                                     "interval, Wilcoxon p"),
                           ("divergence", "Divergence rates (summary.json): Clopper-Pearson 95 % interval")):
            recs = summary_json.get(key)
            if isinstance(recs, list) and recs and all(isinstance(r, Mapping) for r in recs):
                tables.append(records_table(title, recs, command))
        by_param = summary_json.get("by_param")
        if isinstance(by_param, Mapping):
            for name, recs in by_param.items():
                if isinstance(recs, list) and recs and all(isinstance(r, Mapping) for r in recs):
                    tables.append(records_table(f"By {name} (summary.json)", recs, command))
    facts = (("scenario title", f"{scenario_name}: {scenario_title}"), *md.facts)
    return Section(f"Campaign {entry.name}", command, facts, md.notes, tuple(tables), tuple(figures))


#: a margins table's columns: (heading, key of the axis's JSON object)
MARGIN_COLUMNS = (("GM dB", "gain_margin_db"), ("PM deg", "phase_margin_deg"), ("DM ms", "delay_margin_ms"),
                  ("disk alpha", "disk_margin"), ("disk +-dB", "disk_gain_margin_db"),
                  ("disk +-deg", "disk_phase_margin_deg"), ("crossover Hz", "crossover_hz"),
                  ("phase crossover Hz", "phase_crossover_hz"), ("max angle deg", "max_angle_deg"),
                  ("saturation %", "saturation_pct"))


def margins_section(entry: MarginsEntry, doc: Mapping[str, Any], figure: Figure | None) -> Section:
    """One table per axis of a `sitl margins --json` document (rows: the amplitudes), each row
    with the `sitl margins` command of that axis and amplitude."""
    from sitl.studies.report_html import fmt_value

    levels = doc.get("by_amplitude") or [{"amplitude_rad_s2": doc.get("amplitude_rad_s2"),
                                          "margins": doc.get("margins", {})}]
    axes: list[str] = []
    for lv in levels:
        axes += [a for a in lv["margins"] if a not in axes]
    tables, notes = [], []
    for axis in axes:
        rows, cmds = [], []
        for lv in levels:
            m = lv["margins"].get(axis)
            if m is None:
                continue
            amp = float(lv["amplitude_rad_s2"])
            rows.append((f"{amp:g}", *(fmt_value(m.get(k)) for _, k in MARGIN_COLUMNS)))
            cmds.append(entry.command(axis, [amp]))
            for k, why in (m.get("reasons") or {}).items():
                notes.append(f"{axis} at {amp:g} rad/s^2: {k}: {why}")
        tables.append(Table(f"{axis}: loop broken at u_D", ("amplitude rad/s^2", *(h for h, _ in MARGIN_COLUMNS)),
                            tuple(rows), tuple(cmds)))
    facts = (("controller", str(doc.get("controller", entry.controller))), ("preset", str(doc.get("preset", "-"))),
             ("preset file", entry.preset_file or "none"), ("fixed values", ", ".join(entry.params) or "none"))
    return Section(f"Margins {entry.index + 1}: {entry.controller}, {entry.axis}", entry.command(), facts,
                   tuple(dict.fromkeys(notes)), tuple(tables), (figure,) if figure else ())


def edge_section(entry: EdgeEntry, doc: Mapping[str, Any]) -> Section:
    """The bracket of a `sitl edge --json` document, and its probes."""
    from sitl.studies.report_html import fmt_value

    e = doc["edge"]
    cmd = entry.command()
    bracket = Table("Bracket", ("param", "from", "to", "last flying", "first diverging", "runs", "note"),
                    ((str(e["param"]), fmt_value(e["from"]), fmt_value(e["to"]), fmt_value(e["last_flying"]),
                      fmt_value(e["first_diverging"]), fmt_value(e["runs"]), str(e["note"])),), (cmd,))
    probes = Table("Values probed, in order", ("value", "verdict", "seeds diverged"),
                   tuple((fmt_value(p["value"]), "diverged" if p["diverged"] else "flies",
                          fmt_value(p["seeds_diverged"]) or "-") for p in e["probes"]), (cmd,))
    facts = (("controller", str(doc.get("controller", entry.controller))), ("preset", str(doc.get("preset", "-"))),
             ("scenario", f"{doc.get('scenario', entry.scenario)} ({fmt_value(doc.get('duration_s'))} s)"),
             ("seeds", fmt_value(doc.get("seeds"))), ("fixed values", ", ".join(entry.params) or "none"))
    return Section(f"Edge {entry.index + 1}: {entry.controller}, {entry.param}", cmd, facts, (),
                   (bracket, probes))


def rejection_section(entry: RejectionEntry, docs: Sequence[Mapping[str, Any]], figure: Figure | None) -> Section:
    """The sensitivity peaks (a row per law and axis) and the gyro-noise sweep (a row per law and
    noise) of `sitl rejection --json` documents, each row with its command."""
    from sitl.studies.report_html import fmt_value

    peaks, peak_cmds, sweep, sweep_cmds, notes = [], [], [], [], []
    for d in docs:
        ctrl = str(d["controller"])
        for axis, s in d["sensitivity"].items():
            peaks.append((ctrl, axis, fmt_value(s.get("peak_db")), fmt_value(s.get("peak_hz")),
                          fmt_value(s.get("rejection_bandwidth_hz")), fmt_value(s.get("max_angle_deg")),
                          fmt_value(s.get("saturation_pct")), "diverged" if s.get("diverged") else "flies"))
            peak_cmds.append(entry.command(ctrl, axis, noise=()))
            if s.get("diverged"):
                notes.append(f"{ctrl} {axis}: the sweep diverged (|angle| > 60 deg): no sensitivity")
        for p in d["noise_sweep"]["points"]:
            sweep.append((ctrl, fmt_value(p["gyro_noise_rad_s"]), *(fmt_value(x) for x in p["chatter_rms_rad_s2"]),
                          *(fmt_value(x) for x in p["rms_error_true_deg"]), f"{p['diverged']}/{p['seeds']}"))
            sweep_cmds.append(entry.command(ctrl, "roll", noise=[p["gyro_noise_rad_s"]]))
    tables = [Table("Sensitivity S = V/D to a sine torque disturbance at u_D: its peak",
                    ("law", "axis", "peak |S| dB", "at Hz", "|S| < 1 up to Hz", "max angle deg", "saturation %",
                     "verdict"), tuple(peaks), tuple(peak_cmds))]
    if sweep:
        first = docs[0]["noise_sweep"]
        tables.append(Table(f"Gyro-noise sweep on {first['scenario']} ({fmt_value(first['duration_s'])} s): "
                            "mean over the seeds that flew",
                            ("law", "gyro noise rad/s", "chatter roll rad/s^2", "chatter pitch", "chatter yaw",
                             "rms true error roll deg", "error pitch", "error yaw", "diverged"),
                            tuple(sweep), tuple(sweep_cmds)))
    facts = (("laws", ", ".join(entry.controllers)), ("axis", entry.axis),
             ("amplitude rad/s^2", fmt_value(docs[0]["amplitude_rad_s2"]) if docs else "-"),
             ("preset file", entry.preset_file or "none"), ("fixed values", ", ".join(entry.params) or "none"))
    whole = "; ".join(entry.command(c) for c in entry.controllers)
    return Section(f"Rejection {entry.index + 1}: {', '.join(entry.controllers)}, {entry.axis}", whole, facts,
                   tuple(notes), tuple(tables), (figure,) if figure else ())


# --- the command -------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    g = p.add_argument_group("sitl study")
    return [
        g.add_argument("spec", metavar="SPEC.toml", help="the study file (or a campaign file)"),
        g.add_argument("--out", metavar="DIR", required=True,
                       help="folder of report.html and of every part's own files"),
        g.add_argument("--workers", type=int, default=None, metavar="N",
                       help="processes to fly each campaign's runs in (default: every core)"),
        g.add_argument("--force", action="store_true",
                       help="run the study again even if --out holds its report (every part is run again)"),
    ]


def _refuse_common(args: argparse.Namespace) -> None:
    for flag, given in (("--param", bool(args.param)), ("--preset-file", args.preset_file is not None),
                        ("--link", args.link is not None), ("--seed", args.seed is not None),
                        ("--baselines", args.baselines != "paper"), ("--log-dir", args.log_dir != "logs")):
        if given:
            raise StudyError(f"{flag} does not apply to sitl study: the study file holds every value "
                             "(a [[margins]] or [[edge]] entry's keys, a campaign file's)")
    if args.workers is not None and args.workers < 1:
        raise StudyError(f"--workers {args.workers}: give at least 1")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("rdcdrc")
    except PackageNotFoundError:
        return "unknown"


def _read_png(path: Path, caption: str) -> Figure | None:
    try:
        return Figure(caption, path.read_bytes())
    except OSError:
        return None


def _fly_campaign(entry: CampaignEntry, campaign: Campaign, folder: Path, args: argparse.Namespace) -> int:
    from sitl.studies.campaign import cli as campaign_cli

    argv = [entry.path, "--out", str(folder), "--force" if args.force else "--resume"]
    if args.workers is not None:
        argv += ["--workers", str(args.workers)]
    return int(campaign_cli.run(_namespace(campaign_cli.add_arguments, argv)))


def _campaign_part(entry: CampaignEntry, campaign: Campaign, folder: Path) -> Section:
    from sitl.studies.campaign.summary import FIGURES

    try:
        md = (folder / "summary.md").read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError(f"cannot read {folder / 'summary.md'}: {exc}") from None
    doc: dict[str, Any] | None = None
    if (folder / "summary.json").exists():
        try:
            doc = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise StudyError(f"cannot read {folder / 'summary.json'}: {exc}") from None
    figures = [f for f in (_read_png(folder / name, label) for name, _, label in FIGURES) if f is not None]
    return campaign_section(entry, campaign.scenario.name, campaign.scenario.title, campaign_command(entry, folder),
                            md, doc if isinstance(doc, dict) else None, figures)


def _margins_part(entry: MarginsEntry, values: Mapping[str, float], out: Path) -> Section:
    from protocol.results import AXIS_NAMES
    from sitl.studies.margins_run import identify_axis, margins_document, write_bode

    axes = list(AXIS_NAMES) if entry.axis == "all" else [entry.axis]
    t0 = time.monotonic()
    results = [[identify_axis(values, ax, a) for ax in axes] for a in entry.amplitudes]
    doc = margins_document(entry.controller, values, results, by_amplitude=True, preset_file=entry.preset_file)
    stem = f"margins-{entry.index + 1}"
    write_whole(out / f"{stem}.json", json.dumps(doc) + "\n")
    label = f"{entry.controller} ({_preset_name(values)}{' + ' + entry.preset_file if entry.preset_file else ''})"
    write_bode(out / f"{stem}.png", label, results)
    sys.stderr.write(f"study: margins {entry.index + 1} ({entry.controller}, {entry.axis}) in "
                     f"{time.monotonic() - t0:.1f} s: {out / (stem + '.json')}\n")
    return margins_section(entry, doc, _read_png(out / f"{stem}.png", f"Bode plot of L(jw): {label}"))


def _preset_name(values: Mapping[str, float]) -> str:
    from protocol.params import PRESET_NAMES

    return PRESET_NAMES[int(values["CTRL_PRESET"])]


def _edge_part(entry: EdgeEntry, req: EdgeRequest, out: Path) -> Section:
    from sitl.studies.edge import find_edge

    t0 = time.monotonic()
    edge = find_edge(req.controller, req.param, req.a, req.b, req.scenario, req.seeds, preset=req.preset,
                     base_params=req.base_params)
    doc = {"edge": edge.as_dict(), "controller": req.controller, "preset": req.preset,
           "preset_file": req.preset_file, "scenario": req.scenario.name, "duration_s": req.scenario.duration_s,
           "seeds": list(req.seeds)}
    stem = f"edge-{entry.index + 1}"
    write_whole(out / f"{stem}.json", json.dumps(doc) + "\n")
    sys.stderr.write(f"study: edge {entry.index + 1} ({entry.controller}, {entry.param}): {edge.runs} runs in "
                     f"{time.monotonic() - t0:.1f} s: {out / (stem + '.json')}\n")
    return edge_section(entry, doc)


def _rejection_part(entry: RejectionEntry, requests: Sequence[RejectionRequest], out: Path) -> Section:
    from sitl.studies.rejection import run_request, write_figure

    t0 = time.monotonic()
    docs = [run_request(r) for r in requests]
    stem = f"rejection-{entry.index + 1}"
    write_whole(out / f"{stem}.json", json.dumps({"rejection": docs}) + "\n")
    write_figure(out / f"{stem}.png", docs)
    sys.stderr.write(f"study: rejection {entry.index + 1} ({', '.join(entry.controllers)}, {entry.axis}) in "
                     f"{time.monotonic() - t0:.1f} s: {out / (stem + '.json')}\n")
    return rejection_section(entry, docs, _read_png(out / f"{stem}.png",
                                                    "|S(jw)| per law and axis; chatter and error against gyro noise"))


def run(args: argparse.Namespace) -> int:
    """`sitl study`: 0; 2 with one line on a fault of the study; a campaign's own exit status if it stops."""
    _refuse_common(args)
    src = Path(args.spec)
    try:
        text = src.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise StudyError(f"{src}: no such study file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError(f"{src}: cannot read the study file: {exc}") from None
    spec = parse_study(text, str(src))
    checked = check_study(spec, text)
    if spec.margins:  # the margins' dwells fly the compiled tick where it models the vehicle, warmed here
        from sitl.options import compiled_from_args

        try:
            compiled_from_args(args)
        except ValueError as exc:
            raise StudyError(str(exc)) from None
    out = Path(args.out)
    if (out / REPORT).exists() and not args.force:
        raise StudyError(f"--out {out}: holds a finished study already ({REPORT}); --force to run it again")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StudyError(f"--out {out}: cannot create the folder: {exc.strerror or exc}") from None
    (out / REPORT).unlink(missing_ok=True)  # --force: no stale page while the study runs
    started = dt.datetime.now(dt.UTC)
    sys.stderr.write(f"study {src}: {len(spec.campaigns)} campaign(s), {len(spec.margins)} margins, "
                     f"{len(spec.edges)} edge(s) into {out}\n")
    sections: list[Section] = []
    for entry, campaign in zip(spec.campaigns, checked.campaigns):
        folder = out / f"campaign-{entry.name}"
        rc = _fly_campaign(entry, campaign, folder, args)
        if rc != 0:
            sys.stderr.write(f"sitl study: campaign {entry.name} stopped (exit {rc}); no report written\n")
            return rc
        sections.append(_campaign_part(entry, campaign, folder))
    for m, values in zip(spec.margins, checked.margins):
        sections.append(_margins_part(m, values, out))
    for e, req in zip(spec.edges, checked.edges):
        sections.append(_edge_part(e, req, out))
    for r, reqs in zip(spec.rejections, checked.rejections):
        sections.append(_rejection_part(r, reqs, out))
    from sitl.studies.report_html import report_html

    command = shlex.join(["sitl", "study", str(src), "--out", str(out)])
    report = Report(f"Study: {src.name}", command, f"{started:%Y-%m-%d %H:%M:%S} UTC", _version(), tuple(sections))
    try:
        write_whole(out / REPORT, report_html(report))
    except OSError as exc:
        sys.stderr.write(f"sitl study: error: cannot write {out / REPORT}: {exc.strerror or exc}\n")
        return 1
    sys.stderr.write(f"study: {out / REPORT}\n")
    return 0
