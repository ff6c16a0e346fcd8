"""Tuning over a distribution of plants: the objective is a quantile (or CVaR) over sampled
plants, with a divergence-rate and a delay constraint (docs/tuning.md, "Tuning over sampled
plants"). Pure: flights are asked of a runner the caller passes in.

A trial (one set of gains) flies the scenario once on each sampled plant (plant i at the
seed seeds[i % len(seeds)]), and, with a delay constraint, once on the nominal plant with
both sensor latencies raised by the delay. The plants are points of a scrambled Sobol
sequence over the `--vary` ranges; the held-out plants are the next points of the same
sequence, so they are never the tuning ones.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from protocol.params import ParamError, default, spec
from sitl.studies.tuning.problem import (
    CHATTER_BUDGET_RAD_S2,
    DIVERGED_ERROR_DEG,
    Gain,
    RunFigures,
    RunRequest,
    TuningProblem,
)

#: the statistics over plants an objective can be
OBJECTIVES = ("p90", "cvar90", "mean")
#: the tail share of the 90 % quantile and of CVaR90
TAIL_SHARE = 0.1


@dataclass(frozen=True, slots=True)
class PlantRange:
    """One varied parameter: its name and the range its values are sampled from (absolute
    values of the table; an integer parameter's values are rounded to whole units)."""

    name: str
    lo: float
    hi: float


#: the default ranges (docs/tuning.md): rotor lag 20-45 ms (SIM_MOTOR_TAU's 30 ms default is an
#: assumption, the paper gives no motor time constant), gyro latency 0-2 ticks (1 ms each), the
#: true inertia 0.9-1.3 of the nominal, and the loads' torque +-25 % (SIM_LOAD_G scales every hung
#: load's m g x torque: the load's size)
DEFAULT_RANGES = (PlantRange("SIM_MOTOR_TAU", 0.020, 0.045), PlantRange("SIM_GYRO_LAT", 0.0, 2.0),
                  PlantRange("SIM_J_SCALE", 0.9, 1.3), PlantRange("SIM_LOAD_G", 7.5, 12.5))

#: the delay flight's chatter limit, a multiple of the chatter budget: a limit cycle (the tuned
#: RDCDRC gains at 1 ms gyro latency: 60 rad/s^2) breaks it, a loop that only rings more does not
DELAY_CHATTER_FACTOR = 5.0


def plant_statistic(values: Sequence[float], kind: str) -> float:
    """The statistic `kind` of per-plant values: "mean"; "p90" the 90 % quantile with linear
    interpolation between order statistics (numpy's default: position 0.9 (n - 1) of the sorted
    values); "cvar90" the mean of the worst ceil(0.1 n) values (at least one)."""
    x = np.sort(np.asarray(values, dtype=float))
    if x.size == 0:
        raise ValueError("no value to take a statistic of")
    if kind == "mean":
        return float(np.mean(x))
    if kind == "p90":
        return float(np.quantile(x, 1.0 - TAIL_SHARE))
    if kind == "cvar90":
        k = max(1, math.ceil(TAIL_SHARE * x.size - 1e-9))
        return float(np.mean(x[-k:]))
    raise ValueError(f"unknown objective {kind!r}; valid: {', '.join(OBJECTIVES)}")


def parse_vary(text: str) -> PlantRange:
    """NAME=MIN:MAX, checked against the table (a parameter of the plant, MIN < MAX, both valid)."""
    name, sep, rng = text.partition("=")
    lo_txt, sep2, hi_txt = rng.partition(":")
    name = name.strip()
    if not sep or not sep2 or not name:
        raise ParamError(f"--vary {text!r}: expected NAME=MIN:MAX, e.g. SIM_MOTOR_TAU=0.02:0.045")
    s = spec(name)  # ParamError for an unknown name
    if s.group != "sim" or name == "SIM_SEED":
        raise ParamError(f"--vary {name}: only plant parameters (SIM_*, not SIM_SEED) are sampled")
    try:
        lo, hi = float(lo_txt), float(hi_txt)
    except ValueError:
        raise ParamError(f"--vary {text!r}: MIN and MAX must be numbers, e.g. SIM_MOTOR_TAU=0.02:0.045") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ParamError(f"--vary {text!r}: give MIN < MAX")
    s.validate(lo)
    s.validate(hi)
    return PlantRange(name, lo, hi)


def sample_plants(ranges: Sequence[PlantRange], n: int, seed: int, skip: int = 0) -> list[dict[str, float]]:
    """Points skip .. skip + n - 1 of the scrambled Sobol sequence (scipy.stats.qmc, seed `seed`)
    over the ranges, each as {name: value} (integer parameters rounded)."""
    from scipy.stats import qmc  # type: ignore[import-untyped]

    if n < 1 or not ranges:
        return []
    sobol = qmc.Sobol(d=len(ranges), scramble=True, seed=seed)
    if skip:
        sobol.fast_forward(skip)
    with warnings.catch_warnings():  # a count that is not a power of 2 loses balance, not validity
        warnings.simplefilter("ignore", UserWarning)
        u = sobol.random(n)
    out: list[dict[str, float]] = []
    for row in u:
        plant: dict[str, float] = {}
        for r, x in zip(ranges, row, strict=True):
            v = r.lo + float(x) * (r.hi - r.lo)
            s = spec(r.name)
            plant[r.name] = s.validate(float(round(v)) if s.is_int else round(v, 12))
        out.append(plant)
    return out


def _worst(fig: RunFigures) -> tuple[float, float, bool]:
    """(worst error deg, worst chatter, diverged) of one flight (§ Divergence of docs/campaigns.md)."""
    div = fig.diverged or not all(math.isfinite(v) for v in fig.max_abs_error_true_deg)
    return fig.worst_error_deg, fig.worst_chatter_rad_s2, div


@dataclass(frozen=True, slots=True)
class PlantTrialResult:
    """One trial over the sampled plants: its gains, the objective (the statistic of the plants'
    worst-axis max |true error|, deg) and its constraints (<= 0 feasible)."""

    values: dict[str, float]
    objective_deg: float
    plants: tuple[RunFigures, ...]
    delay: tuple[RunFigures, ...]
    objective_kind: str
    chatter_rad_s2: float
    chatter_budget_rad_s2: float
    divergence_share: float
    max_divergence: float
    delay_ms: int
    diverged_error_deg: float = DIVERGED_ERROR_DEG

    @property
    def plant_errors_deg(self) -> tuple[float, ...]:
        return tuple(f.worst_error_deg for f in self.plants)

    @property
    def flights(self) -> int:
        return len(self.plants) + len(self.delay)

    @property
    def delay_error_deg(self) -> float | None:
        return None if not self.delay else self.delay[0].worst_error_deg

    @property
    def delay_chatter_rad_s2(self) -> float | None:
        return None if not self.delay else self.delay[0].worst_chatter_rad_s2

    @property
    def constraint_names(self) -> tuple[str, ...]:
        names = ("chatter", "divergence rate")
        return names + (("delay error", "delay chatter") if self.delay else ())

    @property
    def constraints(self) -> tuple[float, ...]:
        """chatter statistic / budget - 1; the diverged share - the largest share allowed; with a
        delay flight: its worst error / the divergence limit - 1 and its chatter / (5 x budget) - 1."""
        chatter = self.chatter_rad_s2 / self.chatter_budget_rad_s2 - 1.0
        out = [chatter if math.isfinite(chatter) else 1e9, self.divergence_share - self.max_divergence]
        if self.delay:
            err, ch, _ = _worst(self.delay[0])
            out.append(err / self.diverged_error_deg - 1.0)
            c = ch / (DELAY_CHATTER_FACTOR * self.chatter_budget_rad_s2) - 1.0
            out.append(c if math.isfinite(c) else 1e9)
        return tuple(out)

    @property
    def feasible(self) -> bool:
        return all(c <= 0.0 for c in self.constraints)


ManyRunner = Callable[[Sequence[RunRequest]], list[RunFigures]]


@dataclass(frozen=True, slots=True)
class PlantProblem:
    """The tuning of one controller over sampled plants. core: the corners problem it takes its
    search space, fixed rows, seeds and base plant from (its corners are not flown)."""

    core: TuningProblem
    ranges: tuple[PlantRange, ...]
    plants: tuple[Mapping[str, float], ...]
    objective: str = "p90"
    max_divergence: float = 0.0
    delay_ms: int = 0
    plant_seed: int = 0
    chatter_budget_rad_s2: float = CHATTER_BUDGET_RAD_S2
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def controller(self) -> str:
        return self.core.controller

    @property
    def scenario(self) -> str:
        return self.core.scenario

    @property
    def gains(self) -> tuple[Gain, ...]:
        return self.core.gains

    @property
    def fixed(self) -> Mapping[str, float]:
        return self.core.fixed

    @property
    def seeds(self) -> tuple[int, ...]:
        return self.core.seeds

    @property
    def base(self) -> Mapping[str, float]:
        return self.core.base

    @property
    def rows(self) -> tuple[str, ...]:
        return self.core.rows

    def values(self, sampled: Mapping[str, float]) -> dict[str, float]:
        return self.core.values(sampled)

    def plant_requests(self, values: Mapping[str, float], plants: Sequence[Mapping[str, float]],
                       tag: str = "plant") -> list[RunRequest]:
        """One flight per plant: plant i at seed seeds[i % len(seeds)]."""
        out = []
        for i, plant in enumerate(plants):
            s = self.seeds[i % len(self.seeds)]
            out.append(RunRequest(self.controller, {**self.base, **values, **plant, "SIM_SEED": s}, s, f"{tag} {i}"))
        return out

    def delay_request(self, values: Mapping[str, float]) -> list[RunRequest]:
        """The delay flight (none without a delay constraint): the nominal plant, first seed, both
        sensor latencies (SIM_GYRO_LAT, SIM_ATT_LAT: 1 ms ticks) raised by delay_ms."""
        if self.delay_ms <= 0:
            return []
        s = self.seeds[0]
        lat = {n: spec(n).validate(float(int(self.base.get(n, default(n))) + self.delay_ms))
               for n in ("SIM_GYRO_LAT", "SIM_ATT_LAT")}
        return [RunRequest(self.controller, {**self.base, **values, **lat, "SIM_SEED": s}, s,
                           f"delay +{self.delay_ms} ms")]

    def requests(self, values: Mapping[str, float]) -> list[RunRequest]:
        return self.plant_requests(values, self.plants) + self.delay_request(values)

    def judge(self, values: Mapping[str, float], figures: Sequence[RunFigures]) -> PlantTrialResult:
        n = len(self.plants)
        expected = n + (1 if self.delay_ms > 0 else 0)
        if len(figures) != expected:
            raise ValueError(f"expected {expected} runs' figures, got {len(figures)}")
        plants, delay = tuple(figures[:n]), tuple(figures[n:])
        worst = [_worst(f) for f in plants]
        objective = plant_statistic([w[0] for w in worst], self.objective)
        flying = [w[1] for w in worst if not w[2]]
        chatter = plant_statistic(flying, self.objective) if flying else math.inf
        share = sum(w[2] for w in worst) / n
        return PlantTrialResult(dict(values), objective, plants, delay, self.objective, chatter,
                                self.chatter_budget_rad_s2, share, self.max_divergence, self.delay_ms)

    def evaluate(self, values: Mapping[str, float], runner: ManyRunner) -> PlantTrialResult:
        """Fly one trial's runs with `runner` (all at once: the batch path flies the plants together)."""
        return self.judge(values, runner(self.requests(values)))


def plant_problem(core: TuningProblem, ranges: Sequence[PlantRange], n_plants: int, *, objective: str = "p90",
                  max_divergence: float = 0.0, delay_ms: int = 0, plant_seed: int = 0) -> PlantProblem:
    """The problem over n_plants Sobol points (seed plant_seed). ParamError on a bad value."""
    if objective not in OBJECTIVES:
        raise ParamError(f"--objective {objective!r}: valid: {', '.join(OBJECTIVES)}")
    if n_plants < 2:
        raise ParamError(f"--plants {n_plants}: give at least 2 plant samples")
    if not 0.0 <= max_divergence <= 1.0:
        raise ParamError(f"--max-divergence {max_divergence:g}: give a share in [0, 1], e.g. 0.05")
    names = [r.name for r in ranges]
    if not ranges or len(set(names)) != len(names):
        raise ParamError("--vary: give each parameter at most once")
    clash = sorted(set(names) & set(core.rows))
    if clash:
        raise ParamError(f"--vary {', '.join(clash)}: set by the tuner")
    plants = tuple(sample_plants(ranges, n_plants, plant_seed))
    return PlantProblem(core, tuple(ranges), plants, objective, max_divergence, delay_ms, plant_seed)


def holdout_plants(problem: PlantProblem, n: int) -> list[dict[str, float]]:
    """The n held-out plants: the Sobol points after the tuning ones (never a tuning point)."""
    return sample_plants(problem.ranges, n, problem.plant_seed, skip=len(problem.plants))


@dataclass(frozen=True, slots=True)
class HoldoutSet:
    """Per-plant figures of one evaluation: the plants, their seeds, worst errors, chatter, divergence."""

    label: str
    plants: tuple[Mapping[str, float], ...]
    seeds: tuple[int, ...]
    figures: tuple[RunFigures, ...]

    def as_dict(self, kind: str) -> dict[str, object]:
        worst = [_worst(f) for f in self.figures]
        flying = [w[0] for w in worst if not w[2]]
        return {
            "label": self.label,
            "objective": kind,
            "value_deg": plant_statistic([w[0] for w in worst], kind),
            "divergence_share": sum(w[2] for w in worst) / len(worst),
            "median_flying_deg": float(np.median(flying)) if flying else None,
            "samples": [{"plant": dict(p), "seed": s, "worst_error_deg": w[0],
                         "worst_chatter_rad_s2": w[1] if math.isfinite(w[1]) else None, "diverged": w[2]}
                        for p, s, w in zip(self.plants, self.seeds, worst, strict=True)],
        }


def evaluate_set(problem: PlantProblem, values: Mapping[str, float], plants: Sequence[Mapping[str, float]],
                 runner: ManyRunner, label: str) -> HoldoutSet:
    """Fly `values` on each plant (seeds as in the tuning) with runner."""
    reqs = problem.plant_requests(values, plants, label)
    return HoldoutSet(label, tuple(plants), tuple(r.seed for r in reqs), tuple(runner(reqs)))
