"""`sitl`: the flight controller's command line.

    sitl [--listen HOST:PORT] [--lockstep] ...        the real-time SITL behind MAVLink (see sitl.server)
    sitl sim --scenario paper-2 --controller rdcdrc   the offline runner
    sitl sim --scenario paper-2 --compare             PID, CDRC and RDCDRC side by side (Table 1 layout)
"""

from __future__ import annotations

import argparse
import datetime as dt
import logging
import sys
from pathlib import Path
from typing import Sequence

from protocol.metrics import AXIS_NAMES, format_table
from protocol.params import CONTROLLER_NAMES, PRESET_NAMES, ParamError, ParamStore, preset_index
from protocol.scenario import ScenarioError, load_scenario

EXIT_USAGE = 2

log = logging.getLogger("sitl")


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
    store = ParamStore()
    store.set("CTRL_PRESET", preset_index(baselines))
    if seed is not None:
        store.set("SIM_SEED", seed)
    store.update(parse_param_assignments(assignments))
    return store


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--baselines", default="paper", choices=PRESET_NAMES,
                   help="gain preset of the PID and CDRC baselines (default paper)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter before starting (repeatable)")
    p.add_argument("--seed", type=int, default=None, help="SIM_SEED: sensor noise and turbulence seed")


def _sim_parser(sub) -> None:
    p = sub.add_parser("sim", help="fly a scenario offline, as fast as the CPU allows")
    p.add_argument("--scenario", required=True, help="paper-1, paper-2, paper-3 or a scenario .toml file")
    p.add_argument("--controller", default="rdcdrc", help=f"one of {', '.join(CONTROLLER_NAMES)}")
    p.add_argument("--compare", action="store_true", help="run all three controllers and print the paper's table")
    p.add_argument("--log-dir", default="logs", help="folder of the onboard log (default logs/)")
    p.add_argument("--no-log", action="store_true", help="do not write the onboard log")
    _add_common(p)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sitl", description="rdcdrc SITL flight controller")
    sub = parser.add_subparsers(dest="command")
    _sim_parser(sub)
    from sitl.server import add_server_arguments  # the real-time SITL's own options

    add_server_arguments(parser)
    _add_common(parser)
    return parser


def _run_sim(args) -> int:
    from sitl.offline import run_offline
    from sitl.onboard_log import OnboardLog, default_log_path

    scenario = load_scenario(args.scenario)
    if args.compare:
        controllers = list(CONTROLLER_NAMES)
    else:
        if args.controller.strip().lower() not in CONTROLLER_NAMES:
            raise ParamError(f"unknown controller {args.controller!r}; valid: {', '.join(CONTROLLER_NAMES)}")
        controllers = [args.controller.strip().lower()]
    results = {}
    for ctrl in controllers:
        params = build_params(args.baselines, args.param, args.seed)
        onboard = None
        if not args.no_log:
            Path(args.log_dir).mkdir(parents=True, exist_ok=True)
            path = default_log_path(Path(args.log_dir), "sitl", dt.datetime.now(dt.timezone.utc))
            onboard = OnboardLog(path, {"scenario": scenario.name, "controller": ctrl, "mode": "offline",
                                        "baselines": args.baselines, "params": params.as_dict()},
                                 background=False)
        try:
            res = run_offline(scenario, ctrl, params, on_tick=onboard.append if onboard else None)
        finally:
            if onboard is not None:
                onboard.close()
        results[ctrl] = res
        out = sys.stdout
        out.write(f"{scenario.name} / {ctrl}: 60 s simulated in {res.wall_s:.2f} s wall "
                  f"({scenario.duration_s / max(res.wall_s, 1e-9):.0f}x real time)\n")
        for ax, name in enumerate(AXIS_NAMES):
            out.write(f"  {name:<5}  max |e| {res.stats.max_deg[ax]:7.3f} deg   rms {res.stats.rms_deg[ax]:7.3f} deg\n")
        if onboard is not None:
            out.write(f"  onboard log: {onboard.path}\n")
    if args.compare:
        title = f"{scenario.paper_table or scenario.name}: max |tracking error| ({scenario.title}, baselines {args.baselines})"
        sys.stdout.write("\n" + format_table({c: r.stats for c, r in results.items()},
                                             scenario.paper_max_error_deg or None, title) + "\n")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "sim":
            return _run_sim(args)
        from sitl.server import run_server

        return run_server(args)
    except (ParamError, ScenarioError) as exc:
        parser.exit(EXIT_USAGE, f"sitl: error: {exc}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
