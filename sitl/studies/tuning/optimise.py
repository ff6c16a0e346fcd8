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
from typing import cast

from protocol.params import PRESET_NAMES, param_specs
from protocol.presets import format_preset_file
from sitl.studies.tuning.distribution import DELAY_CHATTER_FACTOR, ManyRunner, PlantProblem, PlantTrialResult
from sitl.studies.tuning.problem import DIVERGED_RUN_ERROR_DEG, Runner, TrialResult, TuningProblem

#: a problem `tune` solves: the corners' (TuningProblem) or the sampled plants' (PlantProblem)
AnyProblem = TuningProblem | PlantProblem
#: a trial of either
AnyTrial = TrialResult | PlantTrialResult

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

    problem: AnyProblem
    trials: tuple[AnyTrial, ...]
    best: AnyTrial | None
    seed: int
    runs: int
    wall_s: float

    @property
    def feasible_count(self) -> int:
        return sum(t.feasible for t in self.trials)


def known_points(problem: AnyProblem) -> list[dict[str, float]]:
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


def best_trial(trials: Sequence[AnyTrial]) -> AnyTrial | None:
    """The feasible trial of the lowest objective (the earliest of equals); None if none is feasible."""
    best: AnyTrial | None = None
    for t in trials:
        if t.feasible and (best is None or t.objective_deg < best.objective_deg):
            best = t
    return best


Progress = Callable[[int, int, AnyTrial, AnyTrial | None, float], None]


def tune(problem: AnyProblem, runner: Runner | ManyRunner, trials: int, seed: int, *,
         progress: Progress | None = None, clock: Callable[[], float] = time.monotonic,
         start_points: Sequence[Mapping[str, float]] | None = None) -> TuneOutcome:
    """Run `trials` trials (the known points first, then TPE with seed `seed`).

    progress(i, n, trial, best so far, elapsed s) is called after each trial."""
    import optuna

    if trials < 1:
        raise ValueError("trials must be >= 1")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    results: list[AnyTrial] = []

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
        result: AnyTrial
        if isinstance(problem, PlantProblem):
            result = problem.evaluate(problem.values(sampled), cast(ManyRunner, runner))
        else:
            result = problem.evaluate(problem.values(sampled), cast(Runner, runner))
        for name, value in zip(result.constraint_names, result.constraints):
            trial.set_constraint(name, value)  # Optuna 5: what constraints_func did, read by TPE
        results.append(result)
        if progress is not None:
            progress(len(results), trials, result, best_trial(results), clock() - t0)
        return result.objective_deg if math.isfinite(result.objective_deg) else 1e9

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        study.optimize(objective, n_trials=trials, n_jobs=1)
    runs = sum(t.flights for t in results)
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
    ]
    if isinstance(p, PlantProblem) and isinstance(best, PlantTrialResult):
        lines += _plant_lines(p, best)
    elif isinstance(p, TuningProblem) and isinstance(best, TrialResult):
        lines += [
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
    else:
        raise TypeError("a trial of another problem")
    lines.append("")
    lines.append("searched (log-uniform, rounded to 4 significant digits): " + "; ".join(
        f"{g.name} [{g.lo:g}, {g.hi:g}]" + (f" -> {', '.join(g.rows)}" if g.rows != (g.name,) else "")
        for g in p.gains))
    if p.fixed:
        lines.append("fixed: " + _fmt_overrides(p.fixed))
    return lines


def _plant_lines(p: PlantProblem, best: PlantTrialResult) -> list[str]:
    """The header's account of a tuning over sampled plants."""
    ranges = ", ".join(f"{r.name} [{r.lo:g}, {r.hi:g}]" for r in p.ranges)
    lines = [
        f"plants: {len(p.plants)} scrambled Sobol points (seed {p.plant_seed}) over {ranges}; plant i flies "
        f"seed {'/'.join(str(s) for s in p.seeds)}[i mod {len(p.seeds)}]",
        f"objective: {p.objective} over the plants of the worst axis's max |true attitude error| = "
        f"{best.objective_deg:.3f} deg (a diverged plant counts {DIVERGED_RUN_ERROR_DEG:g})",
        f"constraint chatter: {p.objective} over the flying plants of the worst axis's RMS of u_D[k]-u_D[k-1] "
        f"<= {best.chatter_budget_rad_s2:g} rad/s^2: {best.chatter_rad_s2:.3f}",
        f"constraint divergence rate: share of plants diverged (|true angle| > 60 deg or non-finite) <= "
        f"{p.max_divergence:g}: {best.divergence_share:g}",
    ]
    if best.delay:
        lines.append(f"constraint delay: the nominal plant with SIM_GYRO_LAT and SIM_ATT_LAT +{p.delay_ms} ms "
                     f"(seed {p.seeds[0]}): worst max |true error| {best.delay_error_deg:.3f} deg <= "
                     f"{best.diverged_error_deg:g}, chatter {best.delay_chatter_rad_s2:.3f} <= "
                     f"{DELAY_CHATTER_FACTOR * best.chatter_budget_rad_s2:g} rad/s^2")
    return lines


def convergence_rows(outcome: TuneOutcome) -> list[tuple[int, float, float | None, bool]]:
    """(trial number from 1, objective, best feasible objective so far (None: none yet), feasible)."""
    rows: list[tuple[int, float, float | None, bool]] = []
    best: float | None = None
    for i, t in enumerate(outcome.trials, 1):
        if t.feasible and (best is None or t.objective_deg < best):
            best = t.objective_deg
        rows.append((i, t.objective_deg, best, t.feasible))
    return rows


def convergence_csv(outcome: TuneOutcome) -> str:
    """FILE.convergence.csv: trial,value,best_so_far,feasible (best_so_far empty before the first feasible)."""
    out = ["trial,value,best_so_far,feasible"]
    for i, v, b, f in convergence_rows(outcome):
        out.append(f"{i},{v:.6g},{'' if b is None else f'{b:.6g}'},{int(f)}")
    return "\n".join(out) + "\n"


def write_convergence_png(outcome: TuneOutcome, path: str) -> None:
    """FILE.convergence.png: every trial's objective (feasible filled, infeasible hollow) and the best
    feasible so far against the trial number."""
    from runtime.figures import agg_figure

    rows = convergence_rows(outcome)
    fig = agg_figure((7.0, 4.0))
    ax = fig.subplots()
    cap = 3.0 * max((b for _, _, b, _ in rows if b is not None), default=1.0)
    feas = [(i, min(v, cap)) for i, v, _, f in rows if f]
    infeas = [(i, min(v, cap)) for i, v, _, f in rows if not f]
    if feas:
        ax.plot(*zip(*feas), "o", color="tab:blue", ms=4, label="feasible trial")
    if infeas:
        ax.plot(*zip(*infeas), "o", mfc="none", color="tab:gray", ms=4, label="infeasible trial")
    best = [(i, b) for i, _, b, _ in rows if b is not None]
    if best:
        ax.step(*zip(*best), where="post", color="tab:red", label="best feasible so far")
    p = outcome.problem
    ax.set_xlabel("trial")
    ax.set_ylabel("objective, deg (capped at 3x the best)")
    ax.set_title(f"sitl tune: {p.controller} on {p.scenario}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def preset_text(outcome: TuneOutcome, command_line: str, when: dt.datetime) -> str:
    """The preset file of the best trial: the header, then every row of the problem."""
    if outcome.best is None:
        raise ValueError("no feasible trial: nothing to write")
    return format_preset_file(outcome.best.values, header_lines(outcome, command_line, when))
