"""The campaign file: parsed, checked and expanded into runs. Pure (text in, runs out).

    scenario = "paper-2"                       # a name or a .toml path (relative to this file)
    controllers = ["pid", "cdrc", "rdcdrc"]
    presets = ["paper"]                        # paper | tuned | a preset file (relative to this file)
    seeds = [1, 2, 3]                          # or {first = 1, count = 50}
    base_preset_file = "../presets/hard-plant.toml"   # optional: fixed values under every run
    [params]                                   # optional: fixed NAME = value under every run
    SIM_ATT_LAT = 3
    [vary]                                     # parameters of the one table
    SIM_J_SCALE = [1.0, 1.1, 1.2]              # a list: these values (lists are crossed as a grid)
    SIM_MOTOR_TAU = {min = 0.02, max = 0.06}   # a range: sampled
    [sample]                                   # how ranges are sampled
    method = "sobol"                           # grid | random | sobol
    n = 16
    seed = 7

Every combination of controller x preset x seed x (grid of lists) x (sampled points) is one
run, in that nesting order (controller outermost), so the same file always gives the same
numbered runs. Every fault is refused as `FILE:LINE: field: why` (tomllib gives no line
numbers; the key's line is found in the text). See docs/campaigns.md.
"""

from __future__ import annotations

import difflib
import itertools
import tomllib
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from protocol.params import PRESET_NAMES, ParamError, spec

TOP_KEYS = ("scenario", "controllers", "presets", "seeds", "base_preset_file", "params", "vary", "sample")
SAMPLE_KEYS = ("method", "n", "seed")
SEEDS_KEYS = ("first", "count")
RANGE_KEYS = ("min", "max")
SAMPLE_METHODS = ("grid", "random", "sobol")
#: set by the campaign itself for every run: not variable, not fixed by [params]
RESERVED_PARAMS = ("CTRL_TYPE", "CTRL_PRESET", "SIM_SEED")
#: a campaign larger than this is refused (a typo in `count` or `n`)
MAX_RUNS = 1_000_000


class CampaignSpecError(ParamError):
    """A campaign file that cannot be flown; the message is `FILE:LINE: field: why`."""


@dataclass(frozen=True, slots=True)
class Range:
    """A sampled range of one parameter, [minimum, maximum]."""

    minimum: float
    maximum: float


@dataclass(frozen=True, slots=True)
class SampleSpec:
    """How the ranges of [vary] are sampled: method (grid | random | sobol), n points, seed.

    grid: n evenly spaced values per range, crossed (n ** ranges points); random: n points,
    uniform, numpy Generator(seed); sobol: n points of a scrambled Sobol sequence seeded by seed."""

    method: str = "sobol"
    n: int = 0
    seed: int = 0


@dataclass(frozen=True, slots=True)
class CampaignSpec:
    """A checked campaign file. Paths (scenario file, preset files) are resolved against the
    file's folder; `preset_paths` maps each preset entry that is a file to its resolved path."""

    source: str
    scenario: str
    controllers: tuple[str, ...]
    presets: tuple[str, ...]
    seeds: tuple[int, ...]
    #: [vary] in file order: (name, values) for lists, (name, Range) for ranges
    grid: tuple[tuple[str, tuple[float, ...]], ...]
    ranges: tuple[tuple[str, Range], ...]
    varied_names: tuple[str, ...]
    sample: SampleSpec
    params: tuple[tuple[str, float], ...] = ()
    base_preset_file: str | None = None
    preset_paths: tuple[tuple[str, str], ...] = ()

    @property
    def n_points(self) -> int:
        """Combinations of varied values (grid of lists x sampled points)."""
        n = 1
        for _, values in self.grid:
            n *= len(values)
        return n * _n_sampled(self.sample, len(self.ranges))

    @property
    def n_runs(self) -> int:
        return len(self.controllers) * len(self.presets) * len(self.seeds) * self.n_points

    def preset_path(self, preset: str) -> str | None:
        """The resolved path of a preset entry that is a file, else None (paper, tuned)."""
        return dict(self.preset_paths).get(preset)


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One run of a campaign: its index (0-based, the row of runs.csv), controller, preset
    entry (paper | tuned | a preset file as the campaign file writes it), SIM_SEED, and the
    varied values in column order. preset_values: a preset file's values (empty for a named
    preset); the run then starts from the paper preset and loads them over it."""

    run: int
    controller: str
    preset: str
    seed: int
    varied: tuple[tuple[str, float], ...] = ()
    preset_values: tuple[tuple[str, float], ...] = ()

    @property
    def pairing_key(self) -> tuple[object, ...]:
        """What two controllers' runs share when they are the same case: preset, seed, varied values."""
        return (self.preset, self.seed, self.varied)


def line_of(text: str, key: str, table: str | None = None) -> int:
    """The 1-based line where `key` is set in `table` (None: the top level), or where the
    table `[key]` starts; 0 if not found."""
    current: str | None = None
    header_line = 0
    for n, line in enumerate(text.splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if s.startswith("["):
            current = s.strip("[]").strip().strip('"')
            if table is None and current == key:
                header_line = header_line or n
            continue
        if current == table and s.split("=", 1)[0].strip().strip('"') == key:
            return n
    return header_line


def _n_sampled(sample: SampleSpec, n_ranges: int) -> int:
    if n_ranges == 0:
        return 1
    return int(sample.n) ** n_ranges if sample.method == "grid" else int(sample.n)


class _Checker:
    """Builds `FILE:LINE: field: why` messages for one file's text."""

    def __init__(self, text: str, source: str) -> None:
        self.text = text
        self.source = source

    def fail(self, key: str, why: str, table: str | None = None, label: str | None = None) -> CampaignSpecError:
        line = line_of(self.text, key, table) or (line_of(self.text, table) if table else 0)
        where = f"{self.source}:{line}" if line else self.source  # a missing key has no line
        return CampaignSpecError(f"{where}: {label or key}: {why}")

    def unknown(self, keys: Sequence[str], valid: Sequence[str], table: str | None, what: str) -> None:
        for key in keys:
            if key in valid:
                continue
            close = difflib.get_close_matches(key, valid, n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            label = f"[{table}] {key}" if table else key
            raise self.fail(key, f"unknown {what}; {hint}valid: {', '.join(valid)}", table, label)


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _string_list(ck: _Checker, doc: Mapping[str, Any], key: str) -> tuple[str, ...]:
    if key not in doc:
        raise ck.fail(key, "missing (a list of strings)")
    v = doc[key]
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not v or not all(isinstance(x, str) and x.strip() for x in v):
        raise ck.fail(key, f"{v!r} is not a non-empty list of strings")
    out = tuple(x.strip() for x in v)
    dup = next((x for x in out if out.count(x) > 1), None)
    if dup is not None:
        raise ck.fail(key, f"{dup!r} is listed twice")
    return out


def _param_name(ck: _Checker, name: str, table: str) -> None:
    try:
        spec(name)
    except ParamError:
        from protocol.params import param_specs

        names = [s.name for s in param_specs()]
        close = difflib.get_close_matches(name, names, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else " (protocol/params.py lists them)"
        raise ck.fail(name, f"unknown parameter{hint}", table, f"[{table}] {name}") from None
    if name in RESERVED_PARAMS:
        raise ck.fail(name, "set by the campaign itself (controllers, presets, seeds); not settable here",
                      table, f"[{table}] {name}")


def _param_value(ck: _Checker, name: str, value: object, table: str) -> float:
    if not _is_number(value):
        raise ck.fail(name, f"{value!r} is not a number", table, f"[{table}] {name}")
    try:
        return spec(name).validate(float(value))  # type: ignore[arg-type]
    except ParamError as exc:
        raise ck.fail(name, str(exc).split(": ", 1)[-1], table, f"[{table}] {name}") from None


def _resolve(base_dir: Path, entry: str) -> str:
    p = Path(entry)
    return str(p if p.is_absolute() else base_dir / p)


def parse_spec(text: str, source: str, controller_names: Sequence[str] | None = None,
               base_dir: Path | None = None) -> CampaignSpec:
    """Check a campaign file's text; CampaignSpecError (`FILE:LINE: field: why`) on any fault.

    controller_names: the registered controllers (default: the registry's); base_dir: where
    relative paths start (default: the folder of `source`)."""
    ck = _Checker(text, source)
    base = base_dir if base_dir is not None else Path(source).parent
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignSpecError(f"{source}: not valid TOML: {exc}") from None
    ck.unknown(list(doc), TOP_KEYS, None, "key of a campaign file")

    if "scenario" not in doc:
        raise ck.fail("scenario", "missing (a scenario name such as \"paper-2\" or a .toml path)")
    scen = doc["scenario"]
    if not isinstance(scen, str) or not scen.strip():
        raise ck.fail("scenario", f"{scen!r} is not a scenario name or a .toml path")
    scen = scen.strip()
    scenario = _resolve(base, scen) if scen.endswith(".toml") else scen

    if controller_names is None:
        from protocol.controllers import controllers as registry

        controller_names = tuple(c.name for c in registry())
    ctrls = tuple(c.lower() for c in _string_list(ck, doc, "controllers"))
    for c in ctrls:
        if c not in controller_names:
            raise ck.fail("controllers", f"unknown controller {c!r}; valid: {', '.join(controller_names)}")

    presets = _string_list(ck, doc, "presets") if "presets" in doc else ("paper",)
    preset_paths: list[tuple[str, str]] = []
    for p in presets:
        if p.endswith(".toml"):
            preset_paths.append((p, _resolve(base, p)))
        elif p not in PRESET_NAMES:
            raise ck.fail("presets", f"unknown preset {p!r}; valid: {', '.join(PRESET_NAMES)} or a preset .toml file")

    seeds = _seeds(ck, doc)

    base_file = doc.get("base_preset_file")
    if base_file is not None and (not isinstance(base_file, str) or not base_file.endswith(".toml")):
        raise ck.fail("base_preset_file", f"{base_file!r} is not a preset .toml path")

    params: list[tuple[str, float]] = []
    fixed = doc.get("params", {})
    if not isinstance(fixed, dict):
        raise ck.fail("params", "must be a table [params] of NAME = value")
    for name, value in fixed.items():
        _param_name(ck, name, "params")
        params.append((name, _param_value(ck, name, value, "params")))

    vary = doc.get("vary", {})
    if not isinstance(vary, dict):
        raise ck.fail("vary", "must be a table [vary] of NAME = [values] or NAME = {min, max}")
    grid: list[tuple[str, tuple[float, ...]]] = []
    ranges: list[tuple[str, Range]] = []
    for name, value in vary.items():
        _param_name(ck, name, "vary")
        if name in fixed:
            raise ck.fail(name, "also fixed in [params]; keep one", "vary", f"[vary] {name}")
        if isinstance(value, list):
            if not value:
                raise ck.fail(name, "an empty list of values", "vary", f"[vary] {name}")
            vals = tuple(_param_value(ck, name, v, "vary") for v in value)
            if len(set(vals)) != len(vals):
                raise ck.fail(name, "a value is listed twice", "vary", f"[vary] {name}")
            grid.append((name, vals))
        elif isinstance(value, dict):
            extra = [k for k in value if k not in RANGE_KEYS]
            if extra:
                close = difflib.get_close_matches(extra[0], RANGE_KEYS, n=1)
                hint = f"did you mean '{close[0]}'? " if close else ""
                raise ck.fail(name, f"unknown field {extra[0]!r} of a range; {hint}valid: min, max", "vary",
                              f"[vary] {name}")
            for k in RANGE_KEYS:
                if k not in value:
                    raise ck.fail(name, f"a range needs min and max ({k} missing)", "vary", f"[vary] {name}")
            lo = _param_value(ck, name, value["min"], "vary")
            hi = _param_value(ck, name, value["max"], "vary")
            if not lo < hi:
                raise ck.fail(name, f"min ({lo:g}) must be below max ({hi:g})", "vary", f"[vary] {name}")
            ranges.append((name, Range(lo, hi)))
        else:
            raise ck.fail(name, f"{value!r}: give a list [a, b, ...] or a range {{min = a, max = b}}",
                          "vary", f"[vary] {name}")

    sample = _sample(ck, doc, bool(ranges))
    out = CampaignSpec(source=source, scenario=scenario, controllers=ctrls, presets=presets, seeds=seeds,
                       grid=tuple(grid), ranges=tuple(ranges), varied_names=tuple(vary), sample=sample,
                       params=tuple(params),
                       base_preset_file=_resolve(base, base_file) if base_file else None,
                       preset_paths=tuple(preset_paths))
    if out.n_runs > MAX_RUNS:
        raise _too_many(ck, out)
    return out


def _too_many(ck: _Checker, s: CampaignSpec) -> CampaignSpecError:
    """More than MAX_RUNS runs: blamed on the largest factor (the seeds, [sample] n, the [vary] lists)."""
    n_grid = 1
    for _, values in s.grid:
        n_grid *= len(values)
    n_sampled = _n_sampled(s.sample, len(s.ranges))
    why = (f"{s.n_runs} runs is more than {MAX_RUNS} ({len(s.controllers)} controllers x {len(s.presets)} presets "
           f"x {len(s.seeds)} seeds x {n_grid} listed x {n_sampled} sampled points)")
    biggest = max(len(s.seeds), n_grid, n_sampled)
    if n_sampled == biggest and s.ranges:
        what = "n" if s.sample.method != "grid" else f"n ** {len(s.ranges)} ranges (grid)"
        return ck.fail("n", f"{why}; a smaller {what}", "sample", "[sample] n")
    if n_grid == biggest and s.grid and n_grid > len(s.seeds):
        return ck.fail("vary", f"{why}; fewer listed values", label="[vary]")
    return ck.fail("seeds", f"{why}; fewer seeds, values or points")


def _seeds(ck: _Checker, doc: Mapping[str, Any]) -> tuple[int, ...]:
    lo, hi = int(spec("SIM_SEED").minimum), int(spec("SIM_SEED").maximum)
    if "seeds" not in doc:
        raise ck.fail("seeds", "missing (a list [1, 2, 3] or {first = 1, count = 50})")
    v = doc["seeds"]
    if isinstance(v, dict):
        extra = [k for k in v if k not in SEEDS_KEYS]
        if extra:
            close = difflib.get_close_matches(extra[0], SEEDS_KEYS, n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise ck.fail("seeds", f"unknown field {extra[0]!r}; {hint}valid: first, count")
        for k in SEEDS_KEYS:
            if k not in v or not _is_int(v[k]):
                raise ck.fail("seeds", f"{{first, count}}: {k} must be a whole number", label=f"seeds.{k}")
        first, count = int(v["first"]), int(v["count"])
        if count < 1:
            raise ck.fail("seeds", f"count {count} must be at least 1", label="seeds.count")
        seeds = tuple(range(first, first + count))
    elif isinstance(v, list) and v and all(_is_int(x) for x in v):
        seeds = tuple(int(x) for x in v)
        if len(set(seeds)) != len(seeds):
            raise ck.fail("seeds", "a seed is listed twice")
    else:
        raise ck.fail("seeds", f"{v!r} is not a list of whole numbers nor {{first = N, count = M}}")
    bad = next((s for s in seeds if not lo <= s <= hi), None)
    if bad is not None:
        raise ck.fail("seeds", f"{bad} is out of range; SIM_SEED takes [{lo}, {hi}]")
    return seeds


def _sample(ck: _Checker, doc: Mapping[str, Any], has_ranges: bool) -> SampleSpec:
    raw = doc.get("sample")
    if raw is None:
        if has_ranges:
            raise ck.fail("vary", "has ranges {min, max}: add [sample] with method and n", label="[vary]")
        return SampleSpec()
    if not isinstance(raw, dict):
        raise ck.fail("sample", "must be a table [sample] with method, n, seed")
    ck.unknown(list(raw), SAMPLE_KEYS, "sample", "field of [sample]")
    if not has_ranges:
        raise ck.fail("sample", "no range {min, max} in [vary] to sample; remove [sample] or add a range",
                      label="[sample]")
    method = raw.get("method", "sobol")
    if method not in SAMPLE_METHODS:
        raise ck.fail("method", f"{method!r}; valid: {', '.join(SAMPLE_METHODS)}", "sample", "[sample] method")
    if "n" not in raw:
        raise ck.fail("sample", "n (the number of points) is missing", label="[sample] n")
    n = raw["n"]
    if not _is_int(n) or n < 1:
        raise ck.fail("n", f"{n!r} must be a whole number >= 1", "sample", "[sample] n")
    seed = raw.get("seed", 0)
    if not _is_int(seed) or seed < 0:
        raise ck.fail("seed", f"{seed!r} must be a whole number >= 0", "sample", "[sample] seed")
    return SampleSpec(str(method), int(n), int(seed))


def sampled_points(spec_: CampaignSpec) -> list[tuple[float, ...]]:
    """The sampled values of the ranges, one tuple per point (ranges in file order). Integer
    parameters are rounded to whole numbers."""
    ranges = spec_.ranges
    if not ranges:
        return [()]
    d = len(ranges)
    lo = np.array([r.minimum for _, r in ranges])
    hi = np.array([r.maximum for _, r in ranges])
    n, method = spec_.sample.n, spec_.sample.method
    if method == "grid":
        axes = [[float(a) * (1 - i / (n - 1)) + float(b) * (i / (n - 1)) for i in range(n)] if n > 1
                else [(float(a) + float(b)) / 2] for a, b in zip(lo, hi)]
        pts = np.array(list(itertools.product(*axes)), dtype=float).reshape(-1, d)
    elif method == "random":
        pts = lo + np.random.default_rng(spec_.sample.seed).random((n, d)) * (hi - lo)
    else:
        from scipy.stats import qmc  # type: ignore[import-untyped]

        with warnings.catch_warnings():  # n not a power of two: scipy warns of lost balance
            warnings.simplefilter("ignore", UserWarning)
            unit = qmc.Sobol(d, scramble=True, rng=spec_.sample.seed).random(n)
        pts = qmc.scale(unit, lo, hi)
    out: list[tuple[float, ...]] = []
    for row in pts:
        vals = []
        for (name, _), x in zip(ranges, row):
            v = float(x)
            vals.append(float(round(v)) if spec(name).is_int else v)
        out.append(tuple(vals))
    return out


def varied_points(spec_: CampaignSpec) -> list[tuple[tuple[str, float], ...]]:
    """Every combination of varied values, each as (name, value) pairs in column order:
    the grid of lists (first list outermost) x the sampled points."""
    grid_names = [n for n, _ in spec_.grid]
    range_names = [n for n, _ in spec_.ranges]
    samples = sampled_points(spec_)
    out = []
    for combo in itertools.product(*(vals for _, vals in spec_.grid)):
        for pt in samples:
            values = dict(zip(grid_names, combo)) | dict(zip(range_names, pt))
            out.append(tuple((n, values[n]) for n in spec_.varied_names))
    return out


def expand_runs(spec_: CampaignSpec,
                preset_values: Mapping[str, Mapping[str, float]] | None = None) -> list[RunSpec]:
    """Every run, numbered in order: controller x preset x seed x varied point (controller
    outermost). preset_values: each preset-file entry's values (its preset file loaded)."""
    pv = preset_values or {}
    points = varied_points(spec_)
    runs: list[RunSpec] = []
    for ctrl in spec_.controllers:
        for preset in spec_.presets:
            values = tuple(pv.get(preset, {}).items())
            if spec_.preset_path(preset) is not None and preset not in pv:
                raise CampaignSpecError(f"{spec_.source}: preset file {preset!r} was not loaded")
            for seed in spec_.seeds:
                for varied in points:
                    runs.append(RunSpec(len(runs), ctrl, preset, seed, varied, values))
    return runs
