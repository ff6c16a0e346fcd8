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
import json
import logging
import math
import os
import shlex
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from protocol.params import ParamError

if TYPE_CHECKING:
    from protocol.scenario import Scenario
    from sitl.studies.tuning.distribution import PlantRange
    from sitl.studies.tuning.optimise import AnyTrial, Progress
    from sitl.studies.tuning.problem import TuningProblem

EXIT_INFEASIBLE = 1
#: the most plant samples (tuning or held out) a command flies per trial
MAX_PLANTS = 4096
#: the largest --min-delay-margin-ms (SIM_GYRO_LAT and SIM_ATT_LAT stop at 200 ticks)
MAX_DELAY_MS = 100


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
        g.add_argument("--plants", type=int, default=None, metavar="N",
                       help="tune over N sampled plants (Sobol over --vary) instead of the corners "
                            "(docs/tuning.md, \"Tuning over sampled plants\")"),
        g.add_argument("--vary", action="append", default=[], metavar="NAME=MIN:MAX",
                       help="a plant parameter's range (repeatable; default SIM_MOTOR_TAU=0.02:0.045 "
                            "SIM_GYRO_LAT=0:2 SIM_J_SCALE=0.9:1.3 SIM_LOAD_G=7.5:12.5); with --plants"),
        g.add_argument("--objective", default=None, metavar="p90|cvar90|mean",
                       help="the statistic over the plants minimised (default p90); with --plants"),
        g.add_argument("--max-divergence", type=float, default=None, metavar="RATE",
                       help="the largest share of plants that may diverge (default 0); with --plants"),
        g.add_argument("--min-delay-margin-ms", type=float, default=None, metavar="X",
                       help="whole ms of extra gyro and attitude latency the nominal plant must fly "
                            "(default 0: none); with --plants"),
        g.add_argument("--holdout", type=int, default=None, metavar="N",
                       help="held-out plants the best trial is evaluated on (default: as many as --plants; "
                            "0: none), on the scenario and on --holdout-scenario; with --plants"),
        g.add_argument("--holdout-scenario", default=None, metavar="S",
                       help="the second held-out scenario (default paper-3); with --plants"),
        g.add_argument("--plant-seed", type=int, default=None, metavar="N",
                       help="the Sobol sequence's seed (default 7); with --plants"),
    ]

#: the options of the sampled-plant mode, refused without --plants
PLANT_OPTIONS = (("vary", "--vary"), ("objective", "--objective"), ("max_divergence", "--max-divergence"),
                 ("min_delay_margin_ms", "--min-delay-margin-ms"), ("holdout", "--holdout"),
                 ("holdout_scenario", "--holdout-scenario"), ("plant_seed", "--plant-seed"))
#: the defaults of the sampled-plant mode
DEFAULT_OBJECTIVE = "p90"
DEFAULT_PLANT_SEED = 7
DEFAULT_HOLDOUT_SCENARIO = "paper-3"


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
    if args.plants is not None:
        words += ["--plants", str(args.plants)]
        for v in args.vary:
            words += ["--vary", v]
        for opt in ("objective", "max_divergence", "min_delay_margin_ms", "holdout", "holdout_scenario",
                    "plant_seed"):
            val = getattr(args, opt)
            if val is not None:
                words += ["--" + opt.replace("_", "-"), f"{val:g}" if isinstance(val, float) else str(val)]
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
    from sitl.studies.tuning.problem import TrialResult

    def progress(i: int, n: int, trial: AnyTrial, best: AnyTrial | None, elapsed_s: float) -> None:
        assert isinstance(trial, TrialResult)  # the corners' problem gives only these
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
    from sitl.studies.tuning.problem import TrialResult, tuning_problem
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
    settings = _plant_settings(args)
    base, explicit = _base_overrides(args)
    problem = tuning_problem(name, label, seeds, base)
    clash = sorted(explicit & set(problem.rows))
    if clash:
        raise ParamError(f"{', '.join(clash)}: set by the tuner; do not give it with --param or a preset file")
    logging.getLogger("sitl.link").setLevel(logging.WARNING)
    if settings is not None:
        return _run_plants(args, settings, problem, scenario, seeds, out)
    sys.stderr.write(f"sitl tune: {name} on {label}, {args.trials} trials of "
                     f"{len(problem.seeds) + len(problem.cases)} offline flights each\n")
    outcome = tune(problem, OfflineRunner(scenario), args.trials, args.tune_seed,
                   progress=_stderr_progress(sys.stderr.write))
    best = outcome.best
    if not isinstance(best, TrialResult):
        closest = min(outcome.trials, key=lambda t: sum(max(c, 0.0) for c in t.constraints))
        assert isinstance(closest, TrialResult)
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



@dataclass(frozen=True, slots=True)
class PlantSettings:
    """The checked options of the sampled-plant mode."""

    ranges: tuple[PlantRange, ...]
    objective: str
    max_divergence: float
    delay_ms: int
    holdout: int
    holdout_scenario: str
    plant_seed: int


def _plant_settings(args: argparse.Namespace) -> PlantSettings | None:
    """The sampled-plant mode's options (None without --plants); ParamError with one line on a bad value."""
    from sitl.studies.tuning.distribution import DEFAULT_RANGES, OBJECTIVES, parse_vary

    if args.plants is None:
        given = [flag for attr, flag in PLANT_OPTIONS if getattr(args, attr) not in (None, [])]
        if given:
            raise ParamError(f"{', '.join(given)}: only with --plants N (tuning over sampled plants)")
        return None
    if not 2 <= args.plants <= MAX_PLANTS:
        raise ParamError(f"--plants {args.plants}: give 2 to {MAX_PLANTS} plant samples")
    ranges = tuple(parse_vary(v) for v in args.vary) or DEFAULT_RANGES
    names = [r.name for r in ranges]
    if len(set(names)) != len(names):
        raise ParamError(f"--vary: {', '.join(sorted({n for n in names if names.count(n) > 1}))} given twice")
    objective = (args.objective or DEFAULT_OBJECTIVE).strip().lower()
    if objective not in OBJECTIVES:
        raise ParamError(f"--objective {args.objective!r}: valid: {', '.join(OBJECTIVES)}")
    max_div = 0.0 if args.max_divergence is None else args.max_divergence
    if not (math.isfinite(max_div) and 0.0 <= max_div <= 1.0):
        raise ParamError(f"--max-divergence {max_div:g}: give a share of the plants in [0, 1], e.g. 0.05")
    delay = 0.0 if args.min_delay_margin_ms is None else args.min_delay_margin_ms
    if not (math.isfinite(delay) and 0.0 <= delay <= MAX_DELAY_MS and delay == round(delay)):
        raise ParamError(f"--min-delay-margin-ms {delay:g}: give whole milliseconds (1 ms ticks) in "
                         f"[0, {MAX_DELAY_MS}], e.g. 10")
    holdout = args.plants if args.holdout is None else args.holdout
    if not 0 <= holdout <= MAX_PLANTS:
        raise ParamError(f"--holdout {holdout}: give 0 to {MAX_PLANTS} held-out plants")
    seed = DEFAULT_PLANT_SEED if args.plant_seed is None else args.plant_seed
    if seed < 0:
        raise ParamError(f"--plant-seed {seed}: give a non-negative integer")
    return PlantSettings(ranges, objective, max_div, int(delay), holdout,
                         args.holdout_scenario or DEFAULT_HOLDOUT_SCENARIO, seed)


def _plant_progress(write: Callable[[str], object]) -> Progress:
    """One line per trial of the sampled-plant mode."""

    from sitl.studies.tuning.distribution import PlantTrialResult

    def progress(i: int, n: int, trial: AnyTrial, best: AnyTrial | None, elapsed_s: float) -> None:
        eta_s = elapsed_s / i * (n - i)
        best_txt = f"{best.objective_deg:.3f} deg" if best is not None else "none feasible yet"
        extra = ""
        if isinstance(trial, PlantTrialResult):
            extra = f"chatter {trial.chatter_rad_s2:6.3f}  diverged {trial.divergence_share:.2f}"
            if trial.delay:
                extra += f"  delay {trial.delay_error_deg:.1f} deg/{trial.delay_chatter_rad_s2:.2f}"
        write(f"trial {i:>3}/{n}: {trial.objective_deg:7.3f} deg  {extra}  "
              f"{'feasible  ' if trial.feasible else 'infeasible'}  best {best_txt}  "
              f"{elapsed_s:.0f} s, ETA {eta_s:.0f} s\n")
    return progress


def _cut(scenario: Scenario, duration_s: float | None) -> Scenario:
    if duration_s is not None and duration_s < scenario.duration_s:
        return dataclasses.replace(scenario, duration_s=duration_s)
    return scenario


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def beside(out: Path, suffix: str) -> Path:
    """FILE.toml -> FILE.<suffix> (e.g. FILE.convergence.csv)."""
    return out.with_name((out.name[:-5] if out.name.endswith(".toml") else out.name) + "." + suffix)


def _run_plants(args: argparse.Namespace, st: PlantSettings, core: TuningProblem, scenario: Scenario,
                seeds: tuple[int, ...], out: Path) -> int:
    """`sitl tune --plants N`: the sampled-plant mode (docs/tuning.md, "Tuning over sampled plants")."""
    from protocol.scenario import load_scenario
    from sitl.studies.tuning.distribution import (
        HoldoutSet,
        PlantTrialResult,
        evaluate_set,
        holdout_plants,
        plant_problem,
    )
    from sitl.studies.tuning.optimise import (
        convergence_csv,
        preset_text,
        tune,
        write_convergence_png,
    )
    from sitl.studies.tuning.runs import ChunkRunner

    problem = plant_problem(core, st.ranges, args.plants, objective=st.objective,
                            max_divergence=st.max_divergence, delay_ms=st.delay_ms, plant_seed=st.plant_seed)
    second = _cut(load_scenario(st.holdout_scenario), args.duration_s) if st.holdout else None
    runner = ChunkRunner(scenario)
    sys.stderr.write(f"sitl tune: {core.controller} on {core.scenario}, {args.trials} trials over "
                     f"{len(problem.plants)} plants ({st.objective})"
                     + (f" + a +{st.delay_ms} ms delay flight" if st.delay_ms else "") + "\n")
    outcome = tune(problem, runner, args.trials, args.tune_seed, progress=_plant_progress(sys.stderr.write))
    best = outcome.best
    if not isinstance(best, PlantTrialResult):
        closest = min(outcome.trials, key=lambda t: sum(max(c, 0.0) for c in t.constraints))
        sys.stderr.write(f"sitl tune: no trial of {len(outcome.trials)} met the constraints (closest: "
                         + ", ".join(f"{n} {c:+.3f}" for n, c in zip(closest.constraint_names, closest.constraints))
                         + "; <= 0 meets); nothing written (more --trials, a larger --max-divergence or a "
                           "smaller --min-delay-margin-ms)\n")
        return EXIT_INFEASIBLE
    command = command_line(args, seeds)
    doc: dict[str, object] = {"command": command, "controller": core.controller, "scenario": core.scenario,
                              "objective": st.objective, "values": best.values}
    tuned = HoldoutSet("tuning plants (in-sample)", problem.plants,
                       tuple(seeds[i % len(seeds)] for i in range(len(problem.plants))), best.plants)
    doc["tuning"] = tuned.as_dict(st.objective)
    if st.holdout and second is not None:
        sys.stderr.write(f"sitl tune: the best trial on {st.holdout} held-out plants, on {core.scenario} "
                         f"and on {second.name}\n")
        held = holdout_plants(problem, st.holdout)
        doc["holdout"] = evaluate_set(problem, best.values, held, runner, "held-out plants").as_dict(st.objective)
        runner2 = ChunkRunner(second)
        doc["holdout_scenario"] = {
            "scenario": second.name, "duration_s": second.duration_s,
            "held_out_plants": evaluate_set(problem, best.values, held, runner2,
                                            f"held-out plants on {second.name}").as_dict(st.objective),
            "nominal_plant": evaluate_set(problem, best.values, [{} for _ in seeds], runner2,
                                          f"nominal plant on {second.name}").as_dict(st.objective),
        }
    _write(out, preset_text(outcome, command, dt.datetime.now(dt.UTC)))
    _write(beside(out, "convergence.csv"), convergence_csv(outcome))
    write_convergence_png(outcome, str(beside(out, "convergence.png")))
    _write(beside(out, "holdout.json"), json.dumps(doc, indent=1) + "\n")
    sys.stdout.write(f"best of {len(outcome.trials)} trials ({outcome.feasible_count} feasible): {st.objective} "
                     f"{best.objective_deg:.3f} deg over the tuning plants, chatter {best.chatter_rad_s2:.3f} "
                     f"rad/s^2, diverged share {best.divergence_share:g}\n")
    for key in ("holdout",):
        if key in doc:
            h = doc[key]
            assert isinstance(h, dict)
            sys.stdout.write(f"  held out: {st.objective} {h['value_deg']:.3f} deg, diverged share "
                             f"{h['divergence_share']:g}\n")
    for k, v in best.values.items():
        sys.stdout.write(f"  {k} = {v:g}\n")
    sys.stdout.write(f"wrote {out} and its .convergence.csv, .convergence.png, .holdout.json\n")
    return 0
