"""The `sitl` command line's options, and the parameter table they build. Pure.

`--baselines`, `--param NAME=VALUE`, `--seed`, `--log-dir`, `--no-log` apply to the
real-time SITL (`sitl`) and to the offline runner (`sitl sim`) alike, before or after
the sub-command; `sitl.cli` refuses an option where it does not apply. The serving
SITL's own options are here too (`add_server_arguments`), so that `sitl sim` can tell
them apart without importing the server.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence

from protocol.link import DEFAULT_LISTEN_HOST, DEFAULT_LISTEN_PORT
from protocol.link_profiles import PROFILE_NAMES
from protocol.logschema import ONBOARD_TICK_HZ, log_rate_error
from protocol.params import PRESET_NAMES, ParamError, ParamStore, param_specs, preset_index
from protocol.presets import option_values
from protocol.suggest import did_you_mean
from runtime.realtime import DEFAULT_SPIN_NS, SPIN_ENV

DEFAULT_SWITCH_INTERVAL_US = 100.0


def parse_param_assignments(items: Sequence[str]) -> dict[str, float]:
    """NAME=VALUE strings to a dict; ParamError on a malformed one, or an unknown name (with the
    closest names: `RD_K9` -> did you mean RD_K1, ...)."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ParamError(f"--param {item!r}: expected NAME=VALUE")
        known = [p.name for p in param_specs()]
        if name.strip() not in known:
            hint = did_you_mean(name.strip(), known)
            raise ParamError(f"unknown parameter {name.strip()!r}" + (f"; {hint}" if hint else ""))
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ParamError(f"--param {item!r}: {value!r} is not a number") from None
    return out


def build_params(baselines: str, assignments: Sequence[str], seed: int | None,
                 preset_file: str | None = None, link: str | None = None) -> ParamStore:
    """The parameter table: the baselines' preset, then the preset file's values, then the
    link profile's LINK_* values, then SIM_SEED, then each --param in order."""
    store = ParamStore()
    store.set("CTRL_PRESET", preset_index(baselines))
    store.update(option_values(preset_file, link))
    if seed is not None:
        store.set("SIM_SEED", seed)
    store.update(parse_param_assignments(assignments))
    return store


def log_rate_hz(text: str) -> int:
    """--log-rate's value: a rate (Hz) dividing the 1 kHz tick; ArgumentTypeError naming the valid ones."""
    try:
        hz: int | str = int(text)
    except ValueError:
        hz = text
    why = log_rate_error(hz)
    if why is not None:
        raise argparse.ArgumentTypeError(why)
    return int(hz)


def params_from_args(args: argparse.Namespace) -> ParamStore:
    """build_params from the common options of a parsed sitl command line."""
    return build_params(args.baselines, args.param, args.seed, args.preset_file, args.link)


TICK_CHOICES = ("compiled", "python")
#: The environment variable an entry point reads for --tick when the option gives none.
TICK_ENV = "RDCDRC_TICK"
AOT_ENV = "RDCDRC_AOT"  #: 0: the compiled tick from numba's JIT, not the ahead-of-time module (sitl.numerics.aot)


def add_tick_argument(group: argparse._ArgumentGroup) -> argparse.Action:
    """--tick: which tick flies the armed vehicle (sitl.vehicle.compiled; the same floats either way)."""
    return group.add_argument(
        "--tick", choices=TICK_CHOICES, default=None,
        help="the armed tick: compiled (numba, the default where it is installed) or python (the readable "
             f"classes); the figures and logs are the same to the bit (default ${TICK_ENV} when set)")


def compiled_from_args(args: argparse.Namespace) -> bool:
    """Whether to fly the compiled tick, warmed up here (before any loop starts): --tick, else
    $RDCDRC_TICK, else compiled where numba is installed. ValueError when compiled is asked for
    without numba, or $RDCDRC_TICK is neither name."""
    from sitl.vehicle import compiled as compiled_tick

    choice = getattr(args, "tick", None)
    if choice is None:
        env = os.environ.get(TICK_ENV, "").strip()  # an entry point reads its own environment
        if env and env not in TICK_CHOICES:
            raise ValueError(f"${TICK_ENV}={env!r}: set it to {' or '.join(TICK_CHOICES)}, or unset it")
        choice = env or None
    if choice == "python":
        return False
    why = compiled_tick.available()
    if why is not None:
        if choice == "compiled":
            raise ValueError(f"the compiled tick (--tick or ${TICK_ENV}): {why}")
        return False
    aot = os.environ.get(AOT_ENV, "1").strip() or "1"
    if aot not in ("0", "1"):
        raise ValueError(f"${AOT_ENV}={aot!r}: set it to 0 (numba's JIT) or 1 (the ahead-of-time module), or unset it")
    compiled_tick.warm_up(blas=False, aot=aot == "1")  # this entry point's own process: it compiles nothing else
    return True


def add_common_arguments(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The options every sitl command takes; returns their actions."""
    g = parser.add_argument_group("every sitl command")
    return [
        g.add_argument("--baselines", default="paper", choices=PRESET_NAMES,
                            help="gain preset of the PID and CDRC baselines (default paper)"),
        g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                            help="set a parameter before starting (repeatable)"),
        g.add_argument("--seed", type=int, default=None, help="SIM_SEED: sensor noise and turbulence seed"),
        g.add_argument("--preset-file", metavar="FILE.toml", default=None,
                       help="load a preset file (NAME = value; `sitl tune` writes them) after --baselines"),
        g.add_argument("--link", metavar="PROFILE", default=None, choices=PROFILE_NAMES,
                       help=f"emulate a radio link: {', '.join(PROFILE_NAMES)} (sets the LINK_* parameters)"),
        g.add_argument("--log-dir", default="logs", help="folder of the onboard log (default logs/)"),
        g.add_argument("--no-log", action="store_true",
                       help="do not write the onboard log (every 1 kHz tick: about 20 MB a 60 s flight; "
                            "sitl sim prints what its logs took)"),
        g.add_argument("--log-rate", type=log_rate_hz, default=ONBOARD_TICK_HZ, metavar="HZ",
                       help=f"ticks per second the onboard log keeps of /fc/control and /fc/truth: a divisor of "
                            f"{ONBOARD_TICK_HZ} (default {ONBOARD_TICK_HZ}: every tick; 50: about 90 MB an hour "
                            "of real-time flight instead of 1.6 GB)"),
    ]


def add_server_arguments(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The real-time SITL's own options (sitl.options adds those every command takes); their actions."""
    g = parser.add_argument_group("flight controller (sitl with no sub-command)")
    add = g.add_argument
    return [
        add("--listen", default=f"{DEFAULT_LISTEN_HOST}:{DEFAULT_LISTEN_PORT}", metavar="HOST:PORT",
            help=f"address to bind (default {DEFAULT_LISTEN_HOST}:{DEFAULT_LISTEN_PORT}; port 0 = any free "
                 "port, printed as 'listening on HOST:PORT')"),
        add("--lockstep", action="store_true",
            help="the vehicle clock advances only with setpoints, to their time_boot_ms (acknowledged "
                 "with SYSTEM_TIME)"),
        add("--signing-key", metavar="FILE", default=None,
            help="MAVLink 2 signing: FILE holds 32 raw bytes or a passphrase (key = its SHA-256)"),
        add("--duration", type=float, default=0.0, metavar="S",
            help="stop after S seconds of wall time (default 0: run until SIGINT/SIGTERM)"),
        add("--stats-json", metavar="FILE", default=None,
            help="write the loop statistics and link counters to FILE as JSON at exit"),
        add("--spin-us", type=float, default=None, metavar="US",
            help=f"busy-wait this long before each deadline (default {DEFAULT_SPIN_NS // 1000}, or "
                 f"${SPIN_ENV} when set)"),
        add_tick_argument(g),
        add("--no-timer-slack", action="store_true",
            help="leave the thread's timer slack at the kernel default (50 us) instead of 1 ns"),
        add("--realtime", action=argparse.BooleanOptionalAction, default=True,
            help="SCHED_FIFO and pinning to one CPU, falling back quietly where not permitted "
                 "(default on: benchmarks/bench_loop.py measured it best; --no-realtime for plain scheduling)"),
        add("--rt-priority", type=int, default=50, help="SCHED_FIFO priority with --realtime (default 50)"),
        add("--cpu", type=int, default=None, help="CPU to pin to with --realtime (default: the last one)"),
        add("--switch-interval-us", type=float, default=DEFAULT_SWITCH_INTERVAL_US, metavar="US",
            help="the interpreter's thread switch interval (default 100 us; Python's own is 5000)"),
    ]
