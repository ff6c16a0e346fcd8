"""What `gcs fly` and `gcs compare` check before anything starts: scenario, key, connection,
parameters, controllers, the Foxglove address (UsageError, exit 2, for each)."""

from __future__ import annotations

import argparse
import datetime as dt
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from gcs.cli.errors import UsageError


@dataclass(frozen=True)
class FlightInputs:
    """What fly and compare check before anything starts."""

    scenario: Any
    scenario_toml: str
    signing_key: bytes | None
    overrides: dict[str, float]
    #: --foxglove's address (gcs.foxglove.server.FoxgloveAddress), its port found free; None without it
    foxglove: Any = None


def load_inputs(args: argparse.Namespace) -> FlightInputs:
    """Scenario, signing key, connection and parameters checked before anything starts (UsageError).
    Light on imports: the embedded SITL is spawned right after, while the GCS loads its engine."""
    from protocol.scenario import ScenarioError, load_scenario
    from runtime.signing_key import SigningKeyFileError, load_signing_key

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    key = None
    if args.signing_key:
        try:
            key = load_signing_key(args.signing_key)
        except SigningKeyFileError as exc:
            raise UsageError(f"--signing-key: {exc}") from None
    if args.connect is not None:
        from gcs.link import LinkConfigError, validate_connection_string

        try:
            validate_connection_string(args.connect)
        except LinkConfigError as exc:
            raise UsageError(str(exc)) from None
    if not 1 <= args.target_system <= 255:
        raise UsageError(f"--target-system {args.target_system}: a MAVLink system id is 1-255")
    overrides = _preset_and_link(args)
    overrides.update(_parse_params(args.param))
    return FlightInputs(scenario, scenario_text(args.scenario), key, overrides, foxglove_address(args))


def _preset_and_link(args: argparse.Namespace) -> dict[str, float]:
    """The preset file's values, then the link profile's LINK_* values (UsageError if either is bad)."""
    from protocol.params import ParamError
    from protocol.presets import PresetFileError, option_values

    try:
        return option_values(args.preset_file, args.link)
    except ParamError as exc:
        raise UsageError(f"{'--preset-file' if isinstance(exc, PresetFileError) else '--link'}: {exc}") from None


def _parse_params(items: Sequence[str]) -> dict[str, float]:
    from protocol.params import ParamError, spec

    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise UsageError(f"--param {item!r}: expected NAME=VALUE")
        try:
            spec(name)
            out[name] = float(value)
        except ParamError as exc:
            from protocol.params import param_specs
            from protocol.suggest import did_you_mean

            hint = did_you_mean(name, (p.name for p in param_specs())) if f"parameter {name!r}" in str(exc) else ""
            raise UsageError(f"--param {item!r}: {exc}" + (f"; {hint}" if hint else "")) from None
        except ValueError:
            raise UsageError(f"--param {item!r}: {value!r} is not a number") from None
    return out


def controller_name(name: str) -> str:
    from protocol.params import CONTROLLER_NAMES

    key = name.strip().lower()
    if key not in CONTROLLER_NAMES:
        raise UsageError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLER_NAMES)}")
    return key


def scenario_text(arg: str) -> str:
    """The TOML text of a scenario argument (a shipped name or a file), for the recording."""
    path = Path(arg)
    if path.suffix == ".toml" or path.exists():
        return path.read_text()
    return (resources.files("protocol") / "scenarios" / f"{arg}.toml").read_text()


def timestamped_log_path(folder: str | Path, prefix: str, now_utc: dt.datetime | None = None,
                         taken: Collection[Path] = ()) -> Path:
    """`<folder>/<prefix>-<YYYYmmddTHHMMSSZ>.mcap` (logio.writer.default_log_path, the name the
    SITL's onboard logs have too), now unless `now_utc` is given; not one of `taken` (paths given
    to recordings not yet opened)."""
    from logio.writer import default_log_path

    return default_log_path(folder, prefix, now_utc or dt.datetime.now(dt.UTC), taken=taken)


def foxglove_address(args: argparse.Namespace) -> Any:
    """--foxglove [HOST:]PORT parsed, its port checked free now (UsageError: exit 2 before anything flies)."""
    if args.foxglove is None:
        return None
    from gcs.foxglove.server import FoxgloveAddressError, check_port, parse_address

    try:
        address = parse_address(args.foxglove)
        check_port(address)
    except FoxgloveAddressError as exc:
        raise UsageError(str(exc)) from None
    return address
