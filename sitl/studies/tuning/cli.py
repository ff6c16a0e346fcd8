"""`sitl tune --controller C --scenario S --trials N --out FILE.toml` (docs/tuning.md).

Tunes C's gains on S with Optuna (sitl.studies.tuning.optimise) under the one chatter budget and
the robustness constraints (sitl.studies.tuning.problem), and writes the best feasible trial as a
preset file (`--preset-file` loads it). Progress goes to stderr, the result to stdout.
No feasible trial: says so, exit 1, writes nothing. The common options `--preset-file`,
`--param`, `--link` set the plant every run flies (e.g. the hard plant's preset file);
`--seeds` are the objective's SIM_SEEDs (`--seed` does not apply), `--tune-seed` the
optimiser's seed: the same command gives the same file but for its date line.

Imports of the runner and of Optuna happen in `run`: `sitl` builds every command's parser
at start-up.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import logging
import os
import shlex
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from protocol.params import ParamError

if TYPE_CHECKING:
    from sitl.studies.tuning.optimise import Progress
    from sitl.studies.tuning.problem import TrialResult

EXIT_INFEASIBLE = 1


def add_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    g = p.add_argument_group("sitl tune")
    return [
        g.add_argument("--controller", required=True, help="the controller whose gains are tuned"),
        g.add_argument("--scenario", required=True, help="paper-1, paper-2, paper-3 or a scenario .toml file"),
        g.add_argument("--trials", type=int, default=60, metavar="N", help="optimiser trials (default 60)"),
        g.add_argument("--out", metavar="FILE.toml", required=True, help="the preset file to write"),
        g.add_argument("--seeds", default="1,2", metavar="S1,S2,..",
                       help="SIM_SEEDs the objective is averaged over (default 1,2); "
                            "the robustness runs fly the first"),
        g.add_argument("--tune-seed", type=int, default=0, metavar="N",
                       help="the optimiser's seed (default 0): the same seed gives the same trials"),
        g.add_argument("--duration-s", type=float, default=None, metavar="S",
                       help="fly the scenario cut to its first S seconds (default: all of it); paper-2's "
                            "loads and error peaks lie in its first 30 s"),
    ]


def _seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(w) for w in text.split(",") if w.strip())
    except ValueError:
        raise ParamError(f"--seeds {text!r}: expected comma-separated integers such as 1,2") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ParamError(f"--seeds {text!r}: give one or more different non-negative integers, e.g. 1,2")
    return seeds


def command_line(args: argparse.Namespace, seeds: tuple[int, ...]) -> str:
    """The command that makes the same file, every option spelled out."""
    words = ["sitl", "tune", "--controller", args.controller, "--scenario", args.scenario,
             "--trials", str(args.trials), "--seeds", ",".join(str(s) for s in seeds),
             "--tune-seed", str(args.tune_seed)]
    if args.duration_s is not None:
        words += ["--duration-s", f"{args.duration_s:g}"]
    if args.baselines != "paper":
        words += ["--baselines", args.baselines]
    if args.preset_file:
        words += ["--preset-file", args.preset_file]
    if args.link:
        words += ["--link", args.link]
    for a in args.param:
        words += ["--param", a]
    words += ["--out", args.out]
    return shlex.join(words)


def _base_overrides(args: argparse.Namespace) -> tuple[dict[str, float], set[str]]:
    """(the plant every run flies: the table's values that differ from the defaults, the laws'
    rows, CTRL_* and SIM_SEED left out; the names the user set explicitly)."""
    from protocol.controllers import controllers
    from protocol.params import default, param_specs
    from protocol.presets import load_preset_file
    from sitl.options import params_from_args, parse_param_assignments

    store = params_from_args(args).as_dict()
    groups = {c.name for c in controllers()}
    explicit = set(parse_param_assignments(args.param))
    if args.preset_file:
        explicit |= set(load_preset_file(args.preset_file).values)
    base = {s.name: store[s.name] for s in param_specs()
            if s.group not in groups and not s.name.startswith("CTRL_") and s.name != "SIM_SEED"
            and store[s.name] != default(s.name)}
    return base, explicit


def _stderr_progress(write: Callable[[str], object]) -> Progress:
    """One line per trial: its figures, whether it is feasible, the best so far, the ETA."""

    def progress(i: int, n: int, trial: TrialResult, best: TrialResult | None, elapsed_s: float) -> None:
        eta_s = elapsed_s / i * (n - i)
        robust = ", ".join(f"{e:.1f}" for e in trial.robust_error_deg)
        best_txt = f"{best.objective_deg:.3f} deg" if best is not None else "none feasible yet"
        write(f"trial {i:>3}/{n}: objective {trial.objective_deg:7.3f} deg  chatter {trial.chatter_rad_s2:6.3f}"
              f"/{trial.chatter_budget_rad_s2:g}  robust [{robust}]/{trial.diverged_error_deg:g} deg  "
              f"{'feasible  ' if trial.feasible else 'infeasible'}  best {best_txt}  "
              f"{elapsed_s:.0f} s, ETA {eta_s:.0f} s\n")
    return progress


def run(args: argparse.Namespace) -> int:
    from protocol.controllers import controllers
    from protocol.scenario import load_scenario
    from sitl.studies.tuning.optimise import preset_text, tune
    from sitl.studies.tuning.problem import tuning_problem
    from sitl.studies.tuning.runs import OfflineRunner

    if args.seed is not None:
        raise ParamError("--seed does not apply to sitl tune: the runs' seeds are --seeds (default 1,2)")
    if args.trials < 1:
        raise ParamError(f"--trials {args.trials}: give at least 1")
    name = args.controller.strip().lower()
    names = [c.name for c in controllers()]
    if name not in names:
        raise ParamError(f"unknown controller {args.controller!r}; valid: {', '.join(names)}")
    out = Path(args.out)
    if not out.parent.is_dir():
        raise ParamError(f"--out {out}: the folder {out.parent} does not exist (create it first)")
    seeds = _seeds(args.seeds)
    scenario = load_scenario(args.scenario)
    label = scenario.name
    if args.duration_s is not None:
        if not 0.0 < args.duration_s <= scenario.duration_s:
            raise ParamError(f"--duration-s {args.duration_s:g}: give a time in (0, {scenario.duration_s:g}] s, "
                             f"the length of {scenario.name}")
        if args.duration_s < scenario.duration_s:
            scenario = dataclasses.replace(scenario, duration_s=args.duration_s)
            label = f"{scenario.name} (its first {args.duration_s:g} s)"
    base, explicit = _base_overrides(args)
    problem = tuning_problem(name, label, seeds, base)
    clash = sorted(explicit & set(problem.rows))
    if clash:
        raise ParamError(f"{', '.join(clash)}: set by the tuner; do not give it with --param or a preset file")
    logging.getLogger("sitl.link").setLevel(logging.WARNING)
    sys.stderr.write(f"sitl tune: {name} on {label}, {args.trials} trials of "
                     f"{len(problem.seeds) + len(problem.cases)} offline flights each\n")
    outcome = tune(problem, OfflineRunner(scenario), args.trials, args.tune_seed,
                   progress=_stderr_progress(sys.stderr.write))
    best = outcome.best
    if best is None:
        closest = min(outcome.trials, key=lambda t: sum(max(c, 0.0) for c in t.constraints))
        sys.stderr.write(
            f"sitl tune: no trial of {len(outcome.trials)} met the constraints (closest: chatter "
            f"{closest.chatter_rad_s2:.3f} vs budget {closest.chatter_budget_rad_s2:g} rad/s^2, robustness runs' "
            f"worst error {', '.join(f'{e:.1f}' for e in closest.robust_error_deg)} vs {closest.diverged_error_deg:g}"
            f" deg); nothing written (more --trials, or another scenario)\n")
        return EXIT_INFEASIBLE
    text = preset_text(outcome, command_line(args, seeds), dt.datetime.now(dt.UTC))
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, out)
    sys.stdout.write(f"best of {len(outcome.trials)} trials ({outcome.feasible_count} feasible): objective "
                     f"{best.objective_deg:.3f} deg, chatter {best.chatter_rad_s2:.3f} rad/s^2 (margin "
                     f"{best.chatter_margin_rad_s2:+.3f}), robustness margins "
                     f"{', '.join(f'{m:+.1f}' for m in best.robust_margins_deg)} deg\n")
    for k, v in best.values.items():
        sys.stdout.write(f"  {k} = {v:g}\n")
    sys.stdout.write(f"wrote {out}\n")
    return 0

