"""`sitl edge`: where a parameter's stable range ends, by bisection (docs/margins.md, "Edges").

    sitl edge --controller cdrc --param SIM_MOTOR_TAU --from 0.03 --to 0.08
              [--scenario paper-2] [--seeds N] [--duration-s S] [--preset-file F] [--param NAME=VALUE ...] [--json]

The value is walked from --from towards --to. At each value probed, every seed (SIM_SEED 1..N)
flies the scenario offline as one campaign run would (`sitl.studies.campaign.runner.run_chunk`:
the batch stepper flies all the seeds of one value together where it models the run, the
scalar offline runner otherwise), and the value diverges if any seed does (|true angle| > 60°
or a non-finite state: docs/campaigns.md, "Divergence"). The bracket [last flying, first
diverging] is bisected until it is at most a thousandth of |to − from| wide (whole steps for
an integer parameter). If the law already diverges at --from, or still flies at --to, the
answer says so (first_diverging = from and last_flying = None, or last_flying = to and
first_diverging = None). Bisection finds one end of the stable range; a range with several
(flying again further on) shows only the first one that the halving meets.

--param is the one option every sitl command takes: the entry without '=' names the parameter
walked, those with '=' are fixed values under every run. --baselines, --preset-file and --link
mean what they mean to a campaign; --seed is refused (give --seeds), --log-dir too (no log).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from protocol.params import PRESET_NAMES, ParamError, spec
from protocol.scenario import Scenario, ScenarioError, load_scenario

#: the bracket's width at the end, as a share of |to − from|
BRACKET_SHARE = 1e-3


class EdgeError(Exception):
    """An edge search that cannot be done; the message is the one line to print."""


@dataclass(frozen=True, slots=True)
class Probe:
    """One value flown: whether any seed diverged, and which."""

    value: float
    diverged: bool
    seeds_diverged: tuple[int, ...] = ()


@dataclass(frozen=True, slots=True)
class Edge:
    """The outcome: last_flying (None if --from already diverges), first_diverging (None if
    --to still flies), the runs flown (probes × seeds), every probe in order, and a note."""

    param: str
    from_value: float
    to_value: float
    last_flying: float | None
    first_diverging: float | None
    runs: int
    probes: tuple[Probe, ...]
    note: str

    def as_dict(self) -> dict[str, object]:
        return {
            "param": self.param, "last_flying": self.last_flying, "first_diverging": self.first_diverging,
            "runs": self.runs, "from": self.from_value, "to": self.to_value,
            "bracket_tolerance": abs(self.to_value - self.from_value) * BRACKET_SHARE, "note": self.note,
            "probes": [{"value": p.value, "diverged": p.diverged, "seeds_diverged": list(p.seeds_diverged)}
                       for p in self.probes],
        }


def bisect_edge(probe: Callable[[float], Probe], a: float, b: float, *, integer: bool = False,
                share: float = BRACKET_SHARE) -> tuple[float | None, float | None, list[Probe], str]:
    """(last flying, first diverging, the probes, a note) walking from a towards b. Pure but for
    what probe does."""
    probes: list[Probe] = []

    def fly(x: float) -> bool:
        p = probe(x)
        probes.append(p)
        return not p.diverged

    if not fly(a):
        return None, a, probes, "diverges already at --from"
    if not fly(b):
        lo, hi = a, b
        tol = max(abs(b - a) * share, 1.0 if integer else 0.0)
        while abs(hi - lo) > tol:
            mid = (lo + hi) / 2.0
            if integer:
                mid = float(math.floor(mid) if hi > lo else math.ceil(mid))
                if mid in (lo, hi):
                    break
            if fly(mid):
                lo = mid
            else:
                hi = mid
        return lo, hi, probes, f"bracket {abs(hi - lo):.6g} wide (tolerance {tol:.6g})"
    return b, None, probes, "flies at --to: no divergence in the range"


def find_edge(controller: str, param: str, a: float, b: float, scenario: Scenario, seeds: Sequence[int], *,
              preset: str = "paper", base_params: Mapping[str, float] | None = None,
              batch: bool = True) -> Edge:
    """Bisect param over [a, b] for controller on scenario with these seeds (every run's table:
    the named preset, then base_params, then SIM_SEED, then the value walked)."""
    from sitl.studies.campaign.runner import run_chunk
    from sitl.studies.campaign.spec import RunSpec

    base = dict(base_params or {})
    count = [0]

    def probe(x: float) -> Probe:
        runs = [RunSpec(i, controller, preset, s, ((param, x),)) for i, s in enumerate(seeds)]
        rows = run_chunk(runs, scenario, base, batch=batch)
        count[0] += len(rows)
        bad = tuple(r.run.seed for r in rows if r.diverged)
        return Probe(x, bool(bad), bad)

    last, first, probes, note = bisect_edge(probe, a, b, integer=spec(param).is_int)
    return Edge(param, a, b, last, first, count[0], tuple(probes), note)


# --- the command ------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    g = p.add_argument_group("sitl edge (--param NAME names the parameter walked)")
    return [
        g.add_argument("--controller", required=True, help="the law flown (pid, cdrc, rdcdrc, ...)"),
        g.add_argument("--from", dest="from_value", type=float, required=True, metavar="A",
                       help="the value to start from (expected to fly)"),
        g.add_argument("--to", dest="to_value", type=float, required=True, metavar="B",
                       help="the value to walk towards (expected to diverge)"),
        g.add_argument("--scenario", default="paper-2", help="paper-1, paper-2, paper-3 or a .toml (default paper-2)"),
        g.add_argument("--seeds", type=int, default=2, metavar="N", help="fly SIM_SEED 1..N at each value (default 2)"),
        g.add_argument("--duration-s", type=float, default=None, metavar="S",
                       help="fly only the scenario's first S seconds"),
        g.add_argument("--json", action="store_true",
                       help="print one JSON document on stdout (human text goes to stderr)"),
    ]


@dataclass(frozen=True, slots=True)
class EdgeRequest:
    """A checked command line: what find_edge is given."""

    controller: str
    param: str
    a: float
    b: float
    scenario: Scenario
    seeds: tuple[int, ...]
    preset: str
    base_params: dict[str, float]
    preset_file: str | None = None


def parse_request(args: argparse.Namespace) -> EdgeRequest:
    """The checked request; EdgeError, ParamError or ScenarioError with the one line to print."""
    from protocol.controllers import controllers
    from protocol.params import ParamStore, controller_index
    from protocol.presets import option_values
    from sitl.options import parse_param_assignments
    from sitl.studies.campaign.spec import RESERVED_PARAMS

    if args.seed is not None:
        raise EdgeError("--seed does not apply to sitl edge: give --seeds N (SIM_SEED 1..N at every value)")
    if args.log_dir != "logs":
        raise EdgeError("--log-dir does not apply to sitl edge: it writes no onboard log")
    walked = [p for p in args.param if "=" not in p]
    fixed = [p for p in args.param if "=" in p]
    if len(walked) != 1:
        raise EdgeError("give exactly one --param NAME without '=' (the parameter walked); "
                        f"got {len(walked)}{': ' + ', '.join(walked) if walked else ''}")
    name = walked[0].strip()
    if name in RESERVED_PARAMS:
        raise EdgeError(f"--param {name}: cannot be walked (--controller, --baselines and --seeds set it)")
    ps = spec(name)  # ParamError for an unknown name
    a, b = ps.validate(args.from_value), ps.validate(args.to_value)
    if a == b:
        raise EdgeError(f"--from and --to are the same value ({a:g}): give a range")
    if not 1 <= args.seeds <= 64:
        raise EdgeError(f"--seeds {args.seeds}: give 1 to 64")
    names = [c.name for c in controllers()]
    ctrl = args.controller.strip().lower()
    if ctrl not in names:
        raise ParamError(f"unknown controller {args.controller!r}; valid: {', '.join(names)}")
    scenario = load_scenario(args.scenario)
    if args.duration_s is not None:
        if not (math.isfinite(args.duration_s) and 0.0 < args.duration_s <= scenario.duration_s):
            raise EdgeError(f"--duration-s {args.duration_s:g}: give a time in (0, {scenario.duration_s:g}] s")
        scenario = dataclasses.replace(scenario, duration_s=args.duration_s)
    base = dict(option_values(args.preset_file, args.link))
    base.update(parse_param_assignments(fixed))
    check = ParamStore()  # every table the walk builds is valid at both ends
    check.set("CTRL_TYPE", controller_index(ctrl))
    check.update(base)
    for x in (a, b):
        check.set(name, x)
    assert args.baselines in PRESET_NAMES
    return EdgeRequest(ctrl, name, a, b, scenario, tuple(range(1, args.seeds + 1)), args.baselines, base,
                       args.preset_file)


def run(args: argparse.Namespace) -> int:
    """`sitl edge`: 0, or 2 with one line on a fault of the command line."""
    try:
        req = parse_request(args)
    except (EdgeError, ParamError, ScenarioError) as exc:
        sys.stderr.write(f"sitl edge: error: {exc}\n")
        return 2
    human = sys.stderr if args.json else sys.stdout
    t0 = time.monotonic()
    edge = find_edge(req.controller, req.param, req.a, req.b, req.scenario, req.seeds, preset=req.preset,
                     base_params=req.base_params)
    wall = time.monotonic() - t0
    human.write(format_edge(req, edge)
                + f"\n  {edge.runs} runs of {req.scenario.duration_s:g} s in {wall:.1f} s wall\n")
    if args.json:
        doc = {"edge": edge.as_dict(), "controller": req.controller, "preset": req.preset,
               "preset_file": req.preset_file,
               "scenario": req.scenario.name, "duration_s": req.scenario.duration_s, "seeds": list(req.seeds)}
        sys.stdout.write(json.dumps(doc) + "\n")
    return 0


def format_edge(req: EdgeRequest, edge: Edge) -> str:
    def v(x: float | None) -> str:
        return "none" if x is None else f"{x:.6g}"

    preset = req.preset + (f" + {req.preset_file}" if req.preset_file else "")
    lines = [f"{req.controller} ({preset}) on {req.scenario.name} ({req.scenario.duration_s:g} s), "
             f"seeds {req.seeds[0]}..{req.seeds[-1]}: {edge.param} from {edge.from_value:g} to {edge.to_value:g}",
             f"  last flying {v(edge.last_flying)}, first diverging {v(edge.first_diverging)} ({edge.note})"]
    for p in edge.probes:
        what = f"diverged (seeds {', '.join(map(str, p.seeds_diverged))})" if p.diverged else "flies"
        lines.append(f"    {edge.param} = {p.value:.6g}: {what}")
    return "\n".join(lines)
