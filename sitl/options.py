"""Options that mean the same for every `sitl` command, and the parameter table they build. Pure.

`--baselines`, `--param NAME=VALUE`, `--seed`, `--log-dir`, `--no-log` apply to the
real-time SITL (`sitl`) and to the offline runner (`sitl sim`) alike, before or after
the sub-command; `sitl.cli` refuses an option where it does not apply.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from protocol.params import PRESET_NAMES, ParamError, ParamStore, preset_index


def parse_param_assignments(items: Sequence[str]) -> dict[str, float]:
    """NAME=VALUE strings to a dict; ParamError on a malformed one."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ParamError(f"--param {item!r}: expected NAME=VALUE")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ParamError(f"--param {item!r}: {value!r} is not a number") from None
    return out


def build_params(baselines: str, assignments: Sequence[str], seed: int | None) -> ParamStore:
    """The parameter table: the baselines' preset, then SIM_SEED, then each --param in order."""
    store = ParamStore()
    store.set("CTRL_PRESET", preset_index(baselines))
    if seed is not None:
        store.set("SIM_SEED", seed)
    store.update(parse_param_assignments(assignments))
    return store


def add_common_arguments(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The options every sitl command takes; returns their actions."""
    g = parser.add_argument_group("every sitl command")
    return [
        g.add_argument("--baselines", default="paper", choices=PRESET_NAMES,
                            help="gain preset of the PID and CDRC baselines (default paper)"),
        g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                            help="set a parameter before starting (repeatable)"),
        g.add_argument("--seed", type=int, default=None, help="SIM_SEED: sensor noise and turbulence seed"),
        g.add_argument("--log-dir", default="logs", help="folder of the onboard log (default logs/)"),
        g.add_argument("--no-log", action="store_true", help="do not write the onboard log"),
    ]
