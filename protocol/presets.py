"""Preset files: a TOML table `NAME = value` of parameters of the one table, with a
comment header saying how it was made (`sitl tune` writes them). Pure but for reading
the file. Loaded by `--preset-file FILE.toml` on `sitl`, `sitl sim`, `gcs fly`,
`gcs compare` and in campaigns (docs/campaigns.md, "Presets").

Applied after CTRL_PRESET (so a file's gains win over the named preset's) and before
each `--param`.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from protocol.link_profiles import link_profile
from protocol.params import ParamError, param_specs, spec
from protocol.suggest import did_you_mean


class PresetFileError(ParamError):
    """A preset file that cannot be read or holds a bad entry; the message names file and entry."""


@dataclass(frozen=True, slots=True)
class PresetFile:
    """A loaded preset file: its path, the values in file order, and its comment header."""

    path: Path
    values: dict[str, float]
    header: str

    @property
    def name(self) -> str:
        return self.path.stem


def _line_of(text: str, key: str) -> int:
    """The line (1-based) where `key` is written: `KEY = v`, `"KEY" = v`, `KEY.x = v`, `[KEY]`, `[KEY.x]`,
    `[[KEY]]`; 1 if it cannot be found (never 0: an editor's line numbers start at 1)."""
    k = re.escape(key)
    pattern = re.compile(rf"""^\s*(?:\[{{1,2}}\s*)?(?:{k}|"{k}"|'{k}')\s*(?:=|\.|\]|$)""")
    for n, line in enumerate(text.splitlines(), 1):
        if pattern.match(line):
            return n
    return 1


_TOML_AT = re.compile(r"\s*\(at line (\d+), column \d+\)\s*$")


def _toml_error(path: Path, exc: tomllib.TOMLDecodeError) -> PresetFileError:
    """`FILE:LINE: not valid TOML: why`, the line taken from the parser's own words."""
    why = str(exc)
    m = _TOML_AT.search(why)
    line = getattr(exc, "lineno", None) or (int(m.group(1)) if m else 1)
    return PresetFileError(f"{path}:{line}: not valid TOML: {_TOML_AT.sub('', why)}")


def parse_preset_text(text: str, path: Path) -> PresetFile:
    """The values of a preset file's text; PresetFileError with `FILE:LINE: NAME: reason`."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _toml_error(path, exc) from None
    values: dict[str, float] = {}
    for key, value in doc.items():
        where = f"{path}:{_line_of(text, key)}"
        if isinstance(value, dict):
            raise PresetFileError(f"{where}: [{key}]: a preset file is one flat table NAME = value")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise PresetFileError(f"{where}: {key}: {value!r} is not a number")
        try:
            values[key] = spec(key).validate(float(value))
        except ParamError as exc:
            hint = did_you_mean(key, (p.name for p in param_specs())) if str(exc).startswith("unknown") else ""
            raise PresetFileError(f"{where}: {exc}" + (f"; {hint}" if hint else "")) from None
        if not math.isfinite(values[key]):  # pragma: no cover - validate refuses it
            raise PresetFileError(f"{where}: {key}: not finite")
    header = "\n".join(line[1:].strip() for line in text.splitlines() if line.startswith("#"))
    return PresetFile(path, values, header)


def load_preset_file(path: str | Path) -> PresetFile:
    """Read and check a preset file; PresetFileError (one line) if missing or malformed."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise PresetFileError(f"{p}: no such preset file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PresetFileError(f"{p}: cannot read the preset file: {exc}") from None
    return parse_preset_text(text, p)


def option_values(preset_file: str | Path | None, link: str | None) -> dict[str, float]:
    """What `--preset-file FILE` and `--link PROFILE` set, in that order (the file's values, then
    the profile's LINK_* values): the one composition `sitl`, `sitl sim`, campaigns and `gcs
    fly`/`compare` share. PresetFileError for a bad file, ParamError for an unknown profile."""
    out: dict[str, float] = {}
    if preset_file:
        out.update(load_preset_file(preset_file).values)
    if link:
        out.update(link_profile(link))
    return out


def format_preset_file(values: dict[str, float], header_lines: list[str]) -> str:
    """A preset file's text: `# ` header lines, then `NAME = value` in the order given."""
    out = [f"# {line}".rstrip() for line in header_lines]
    out.append("")
    for name, value in values.items():
        v = spec(name).validate(value)
        out.append(f"{name} = {int(v) if spec(name).is_int else repr(float(v))}")
    return "\n".join(out) + "\n"
