"""The optimiser of a tuning problem: Optuna's TPE sampler with constraints, one trial at a
time, so a seed gives the same trials every time (docs/tuning.md, "The optimiser").

The first trial is the paper preset's gains (where the search ranges hold them), so the
result is never worse than the paper's point when that meets the constraints; TPE then
samples the rest. Each sampled
gain is rounded to 4 significant digits before it is flown, so the values written to the
preset file are exactly the values that were measured.
"""

from __future__ import annotations

import datetime as dt
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from protocol.params import PRESET_NAMES, param_specs
from protocol.presets import format_preset_file
from sitl.studies.tuning.problem import Runner, TrialResult, TuningProblem

#: the preset whose gains are the first trial
PAPER = PRESET_NAMES[0]

#: significant digits of a flown gain
GAIN_DIGITS = 4
#: TPE's random start-up trials (Optuna's default); fewer when the whole run is shorter
STARTUP_TRIALS = 10


def round_gain(v: float, digits: int = GAIN_DIGITS) -> float:
    """v to `digits` significant digits (0 stays 0)."""
    return float(f"{v:.{digits}g}")


@dataclass(frozen=True, slots=True)
class TuneOutcome:
    """A finished tuning: every trial in order, the best feasible one (None: none was), the
    optimiser's seed, the flights flown and the wall time they took (s)."""

    problem: TuningProblem
    trials: tuple[TrialResult, ...]
    best: TrialResult | None
    seed: int
    runs: int
    wall_s: float

    @property
    def feasible_count(self) -> int:
        return sum(t.feasible for t in self.trials)


def known_points(problem: TuningProblem) -> list[dict[str, float]]:
    """The paper preset's values of the problem's gains (a row without one: its default), as one
    point, when its rows give each gain one value inside its search range; else none.

    Only the paper's: the `tuned` preset is this command's own output, and starting from it
    would make the next run depend on the last one's result."""
    by_name = {s.name: s for s in param_specs()}
    point: dict[str, float] = {}
    for g in problem.gains:
        vals = {by_name[r].preset(PAPER) for r in g.rows}
        if len(vals) != 1:
            return []
        (v,) = vals
        v = by_name[g.rows[0]].default if v is None else v
        if not g.lo <= v <= g.hi:
            return []
        point[g.name] = v
    return [point]


def best_trial(trials: Sequence[TrialResult]) -> TrialResult | None:
    """The feasible trial of the lowest objective (the earliest of equals); None if none is feasible."""
    best: TrialResult | None = None
    for t in trials:
        if t.feasible and (best is None or t.objective_deg < best.objective_deg):
            best = t
    return best


Progress = Callable[[int, int, TrialResult, TrialResult | None, float], None]


def tune(problem: TuningProblem, runner: Runner, trials: int, seed: int, *,
         progress: Progress | None = None, clock: Callable[[], float] = time.monotonic,
         start_points: Sequence[Mapping[str, float]] | None = None) -> TuneOutcome:
    """Run `trials` trials (the known points first, then TPE with seed `seed`).

    progress(i, n, trial, best so far, elapsed s) is called after each trial."""
    import optuna

    if trials < 1:
        raise ValueError("trials must be >= 1")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    results: list[TrialResult] = []

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True,
                                             n_startup_trials=min(STARTUP_TRIALS, max(1, trials // 4)))
    study = optuna.create_study(direction="minimize", sampler=sampler)
    points = list(known_points(problem) if start_points is None else start_points)
    for p in points[:trials]:
        study.enqueue_trial(dict(p))
    t0 = clock()

    def objective(trial: optuna.trial.Trial) -> float:
        sampled = {g.name: round_gain(trial.suggest_float(g.name, g.lo, g.hi, log=g.log)) for g in problem.gains}
        sampled = {g.name: min(max(v, g.lo), g.hi) for g, v in zip(problem.gains, sampled.values())}
        result = problem.evaluate(problem.values(sampled), runner)
        for name, value in zip(result.constraint_names, result.constraints):
            trial.set_constraint(name, value)  # Optuna 5: what constraints_func did, read by TPE
        results.append(result)
        if progress is not None:
            progress(len(results), trials, result, best_trial(results), clock() - t0)
        return result.objective_deg if math.isfinite(result.objective_deg) else 1e9

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        study.optimize(objective, n_trials=trials, n_jobs=1)
    runs = sum(len(t.nominal) + len(t.robust) for t in results)
    return TuneOutcome(problem, tuple(results), best_trial(results), seed, runs, clock() - t0)


def _fmt_overrides(overrides: Mapping[str, float]) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in overrides.items())


def header_lines(outcome: TuneOutcome, command_line: str, when: dt.datetime) -> list[str]:
    """The preset file's comment header: how it was made and what the best trial measured."""
    import optuna

    p, best = outcome.problem, outcome.best
    if best is None:
        raise ValueError("no feasible trial: nothing to write")
    seeds = ", ".join(str(s) for s in p.seeds)
    lines = [
        f"Tuned gains of {p.controller} on {p.scenario}, written by `sitl tune` (docs/tuning.md).",
        f"made by: {command_line}",
        f"date: {when.astimezone(dt.UTC):%Y-%m-%d %H:%M} UTC; optuna {optuna.__version__} TPESampler "
        f"(multivariate, seed {outcome.seed}); {len(outcome.trials)} trials ({outcome.feasible_count} feasible), "
        f"{outcome.runs} offline flights in {outcome.wall_s:.0f} s",
        f"base overrides under every run: {_fmt_overrides(p.base) if p.base else 'none (the default plant)'}",
        "",
        f"objective: mean over seeds {seeds} of the worst axis's max |true attitude error| = "
        f"{best.objective_deg:.3f} deg (per seed: "
        + ", ".join(f"{f.worst_error_deg:.3f}" for f in best.nominal) + ")",
        f"constraint chatter: worst axis RMS of u_D[k]-u_D[k-1] over the seeds <= {p.chatter_budget_rad_s2:g} "
        f"rad/s^2 (one budget for every controller): {best.chatter_rad_s2:.3f}, margin "
        f"{best.chatter_margin_rad_s2:+.3f}",
    ]
    for case, err, margin in zip(p.cases, best.robust_error_deg, best.robust_margins_deg):
        lines.append(f"constraint no divergence at {case.name} ({_fmt_overrides(case.overrides)}, seed "
                     f"{p.seeds[0]}): worst-axis max |true error| {err:.3f} deg <= {p.diverged_error_deg:g}, "
                     f"margin {margin:+.3f}")
    lines.append("")
    lines.append("searched (log-uniform, rounded to 4 significant digits): " + "; ".join(
        f"{g.name} [{g.lo:g}, {g.hi:g}]" + (f" -> {', '.join(g.rows)}" if g.rows != (g.name,) else "")
        for g in p.gains))
    if p.fixed:
        lines.append("fixed: " + _fmt_overrides(p.fixed))
    return lines


def preset_text(outcome: TuneOutcome, command_line: str, when: dt.datetime) -> str:
    """The preset file of the best trial: the header, then every row of the problem."""
    if outcome.best is None:
        raise ValueError("no feasible trial: nothing to write")
    return format_preset_file(outcome.best.values, header_lines(outcome, command_line, when))
