"""The tuning problem of one controller, and how one trial is judged. Pure: flights are
asked of a runner the caller passes in (docs/tuning.md).

A trial is a set of gains. It is flown on the scenario at each objective seed (the
nominal plant) and at each robustness case (the first seed, the plant changed by a few
parameter overrides). Its objective is the mean over the seeds of the worst axis's
max |error| of the TRUE attitude (degrees): the estimate carries sensor noise the
controller cannot remove. It is feasible when every constraint value is <= 0:

- chatter: the worst axis's `chatter_rms_rad_s2` over every run at the nominal plant,
  minus CHATTER_BUDGET_RAD_S2 (one budget for every controller);
- one per robustness case: the worst axis's max |true error| minus DIVERGED_ERROR_DEG,
  a run that diverged (|angle| > 60 deg, a non-finite state, a flight that stopped)
  counting as DIVERGED_RUN_ERROR_DEG.

The gains searched are rows of the controller's own group of the parameter table
(`protocol.params` specs with `group` == the controller's name), each log-uniform in a
sub-range of the row's valid range; rows that share a gain (roll and pitch of the PID:
the airframe's Jxx and Jyy differ by 4 %) take one value.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from protocol.params import ParamError, default, param_specs, spec

#: one chatter budget for every controller (rad/s^2, RMS of u_D[k] - u_D[k-1], worst axis).
#: Measured on paper-2, seed 1: PID (paper gains) 0.81, CDRC (paper) 0.05, PID (the old tuned
#: gains) 1.74, RDCDRC (paper) 2.80. 1.0 is the round figure just above what the paper's own
#: PX4-style PID produces: a chatter level a real ESC and rotor accept without complaint,
#: met by two of the three paper controllers, and it makes RDCDRC pay for its switching term.
CHATTER_BUDGET_RAD_S2 = 1.0
#: a robustness run whose worst-axis max |true error| exceeds this has failed (deg)
DIVERGED_ERROR_DEG = 30.0
#: the error a diverged run counts as (deg): worse than any flight that stayed up
DIVERGED_RUN_ERROR_DEG = 180.0
#: attitude latency of the robustness cases: +3 ms (SIM_ATT_LAT counts 1 ms ticks)
ROBUST_ATT_LAT_TICKS = 3
#: inertia error of the robustness cases: the true inertia x0.8 and x1.2 of the nominal plant's
ROBUST_J_FACTORS = (0.8, 1.2)
#: the objective seeds when none are given
DEFAULT_SEEDS = (1, 2)


@dataclass(frozen=True, slots=True)
class Gain:
    """One searched dimension: a name, the table rows it sets (one value for all), its range.

    The range is a sub-range of every row's valid range; searched log-uniformly when `log`."""

    name: str
    rows: tuple[str, ...]
    lo: float
    hi: float
    log: bool = True


@dataclass(frozen=True, slots=True)
class RobustnessCase:
    """A plant the gains must not diverge on: a name and the parameter overrides that make it."""

    name: str
    overrides: Mapping[str, float]


@dataclass(frozen=True, slots=True)
class RunRequest:
    """One flight a trial needs: the controller, every parameter override (gains, case, SIM_SEED)."""

    controller: str
    overrides: Mapping[str, float]
    seed: int
    case: str = "nominal"


@dataclass(frozen=True, slots=True)
class RunFigures:
    """What a trial needs of one flight: per axis (roll, pitch, yaw) the max |true error| (deg),
    the chatter and the effort (rad/s^2), and whether it diverged."""

    max_abs_error_true_deg: tuple[float, float, float]
    chatter_rms_rad_s2: tuple[float, float, float]
    effort_rms_rad_s2: tuple[float, float, float]
    diverged: bool

    @property
    def worst_error_deg(self) -> float:
        """The worst axis's max |true error|; DIVERGED_RUN_ERROR_DEG when diverged or not finite."""
        if self.diverged or not all(math.isfinite(v) for v in self.max_abs_error_true_deg):
            return DIVERGED_RUN_ERROR_DEG
        return max(self.max_abs_error_true_deg)

    @property
    def worst_chatter_rad_s2(self) -> float:
        """The worst axis's chatter; +inf when not finite (a diverged run has no usable figure)."""
        if not all(math.isfinite(v) for v in self.chatter_rms_rad_s2):
            return math.inf
        return max(self.chatter_rms_rad_s2)


Runner = Callable[[RunRequest], RunFigures]


@dataclass(frozen=True, slots=True)
class TuningProblem:
    """The tuning of one controller on one scenario: what is searched, what is fixed, how judged.

    fixed: rows of the controller's group set to one value in every trial (and written to the
    preset file with the searched ones); base: overrides under every run (e.g. a preset file's
    plant parameters); j_scale: the nominal plant's true-inertia factor the cases scale.
    """

    controller: str
    scenario: str
    gains: tuple[Gain, ...]
    fixed: Mapping[str, float]
    seeds: tuple[int, ...]
    cases: tuple[RobustnessCase, ...]
    base: Mapping[str, float] = field(default_factory=dict)
    chatter_budget_rad_s2: float = CHATTER_BUDGET_RAD_S2
    diverged_error_deg: float = DIVERGED_ERROR_DEG

    @property
    def rows(self) -> tuple[str, ...]:
        """Every row the preset file sets, in the table's order."""
        mine = {r for g in self.gains for r in g.rows} | set(self.fixed)
        return tuple(s.name for s in param_specs() if s.name in mine)

    def values(self, sampled: Mapping[str, float]) -> dict[str, float]:
        """The rows' values for one trial: each gain's value on its rows, then the fixed rows;
        in the table's order. ParamError if a gain is missing or out of its range."""
        out: dict[str, float] = dict(self.fixed)
        for g in self.gains:
            if g.name not in sampled:
                raise ParamError(f"trial has no value for the gain {g.name}")
            v = float(sampled[g.name])
            if not g.lo <= v <= g.hi:
                raise ParamError(f"gain {g.name} = {v!r} is outside its search range [{g.lo:g}, {g.hi:g}]")
            for r in g.rows:
                out[r] = spec(r).validate(v)
        return {r: out[r] for r in self.rows}

    def requests(self, values: Mapping[str, float]) -> list[RunRequest]:
        """The flights of one trial: every seed at the nominal plant, then each robustness case."""
        runs = [RunRequest(self.controller, {**self.base, **values, "SIM_SEED": s}, s) for s in self.seeds]
        first = self.seeds[0]
        runs += [RunRequest(self.controller, {**self.base, **values, **c.overrides, "SIM_SEED": first}, first,
                            c.name) for c in self.cases]
        return runs

    def judge(self, values: Mapping[str, float], figures: Sequence[RunFigures]) -> TrialResult:
        """A trial's result from the figures of `requests(values)`, in that order."""
        n = len(self.seeds)
        if len(figures) != n + len(self.cases):
            raise ValueError(f"expected {n + len(self.cases)} runs' figures, got {len(figures)}")
        nominal, robust = tuple(figures[:n]), tuple(figures[n:])
        objective = sum(f.worst_error_deg for f in nominal) / n
        chatter = max(f.worst_chatter_rad_s2 for f in nominal)
        nominal_diverged = any(f.worst_error_deg > self.diverged_error_deg for f in nominal)
        return TrialResult(
            values=dict(values), objective_deg=objective, nominal=nominal, robust=robust,
            case_names=tuple(c.name for c in self.cases),
            chatter_rad_s2=chatter, chatter_budget_rad_s2=self.chatter_budget_rad_s2,
            robust_error_deg=tuple(f.worst_error_deg for f in robust),
            diverged_error_deg=self.diverged_error_deg, nominal_diverged=nominal_diverged)

    def evaluate(self, values: Mapping[str, float], runner: Runner) -> TrialResult:
        """Fly one trial's runs with `runner` and judge them."""
        return self.judge(values, [runner(r) for r in self.requests(values)])


@dataclass(frozen=True, slots=True)
class TrialResult:
    """One trial: its gains, objective (deg) and constraints with their margins.

    A margin is how far a figure is inside its limit (budget - figure: positive = slack, in the
    figure's unit); `constraints` are the same limits as the optimiser reads them (<= 0 feasible).
    A nominal run that diverged (worst error above the divergence limit) makes the trial
    infeasible too."""

    values: dict[str, float]
    objective_deg: float
    nominal: tuple[RunFigures, ...]
    robust: tuple[RunFigures, ...]
    case_names: tuple[str, ...]
    chatter_rad_s2: float
    chatter_budget_rad_s2: float
    robust_error_deg: tuple[float, ...]
    diverged_error_deg: float
    nominal_diverged: bool = False

    @property
    def flights(self) -> int:
        return len(self.nominal) + len(self.robust)

    @property
    def chatter_margin_rad_s2(self) -> float:
        return self.chatter_budget_rad_s2 - self.chatter_rad_s2

    @property
    def robust_margins_deg(self) -> tuple[float, ...]:
        return tuple(self.diverged_error_deg - e for e in self.robust_error_deg)

    @property
    def constraint_names(self) -> tuple[str, ...]:
        return ("chatter", *(f"robust {n}" for n in self.case_names), "nominal divergence")

    @property
    def constraints(self) -> tuple[float, ...]:
        """The optimiser's constraint values, <= 0 feasible, each relative to its limit so that
        violations add up comparably: chatter / budget - 1, each case's error / the divergence
        limit - 1, then the nominal runs' divergence (1.0 diverged, -1.0 not)."""
        chatter = self.chatter_rad_s2 / self.chatter_budget_rad_s2 - 1.0
        return (chatter if math.isfinite(chatter) else 1e9,
                *(e / self.diverged_error_deg - 1.0 for e in self.robust_error_deg),
                1.0 if self.nominal_diverged else -1.0)

    @property
    def feasible(self) -> bool:
        return all(c <= 0.0 for c in self.constraints)


# ---- the controllers' search spaces ---------------------------------------------------------


def _pid_space() -> tuple[tuple[Gain, ...], dict[str, float]]:
    """Roll and pitch share each gain; yaw has its own but no D (the built-in presets have none).
    The D filter (MC_DTERM_CUTOFF 30 Hz) and the integrator clamp are fixed at their defaults:
    the gains are tuned for the filter the PID flies with."""
    rp = ("ROLL", "PITCH")
    gains = (
        Gain("RP_P", tuple(f"MC_{a}_P" for a in rp), 2.0, 30.0),
        Gain("RP_RATE_P", tuple(f"MC_{a}RATE_P" for a in rp), 5.0, 150.0),
        Gain("RP_RATE_I", tuple(f"MC_{a}RATE_I" for a in rp), 5.0, 500.0),
        Gain("RP_RATE_D", tuple(f"MC_{a}RATE_D" for a in rp), 0.02, 5.0),
        Gain("YAW_P", ("MC_YAW_P",), 1.0, 20.0),
        Gain("YAW_RATE_P", ("MC_YAWRATE_P",), 3.0, 100.0),
        Gain("YAW_RATE_I", ("MC_YAWRATE_I",), 1.0, 200.0),
    )
    return gains, {"MC_YAWRATE_D": 0.0}


def _cdrc_space() -> tuple[tuple[Gain, ...], dict[str, float]]:
    """k1, k2 and the observer bandwidth; the exponent d stays at the paper's -0.1."""
    return (Gain("CDRC_K1", ("CDRC_K1",), 0.5, 30.0), Gain("CDRC_K2", ("CDRC_K2",), 1.0, 300.0),
            Gain("CDRC_ZETA", ("CDRC_ZETA",), 5.0, 300.0)), {"CDRC_D": -0.1}


def _rdcdrc_space() -> tuple[tuple[Gain, ...], dict[str, float]]:
    """k1, k2, k3, the boundary layer delta, k_w and the observer bandwidth; d stays at -0.1."""
    return (Gain("RD_K1", ("RD_K1",), 0.5, 30.0), Gain("RD_K2", ("RD_K2",), 1.0, 300.0),
            Gain("RD_K3", ("RD_K3",), 0.05, 20.0), Gain("RD_DELTA", ("RD_DELTA",), 0.02, 5.0),
            Gain("RD_KW", ("RD_KW",), 0.5, 200.0), Gain("RD_ZETA", ("RD_ZETA",), 5.0, 300.0)), {"RD_D": -0.1}


_SPACES: dict[str, Callable[[], tuple[tuple[Gain, ...], dict[str, float]]]] = {
    "pid": _pid_space, "cdrc": _cdrc_space, "rdcdrc": _rdcdrc_space}


def _generic_space(controller: str) -> tuple[tuple[Gain, ...], dict[str, float]]:
    """A plug-in's rows: each row with a positive default, log-uniform over default/10 .. x10
    clipped to its valid range; the other rows fixed at their defaults."""
    gains: list[Gain] = []
    fixed: dict[str, float] = {}
    for s in param_specs():
        if s.group != controller:
            continue
        if s.is_int or s.default <= 0.0:
            fixed[s.name] = s.default
            continue
        lo = max(s.default / 10.0, s.minimum)
        hi = min(s.default * 10.0, s.maximum)
        gains.append(Gain(s.name, (s.name,), lo, hi))
    return tuple(gains), fixed


def _check_space(controller: str, gains: Sequence[Gain], fixed: Mapping[str, float]) -> None:
    for g in gains:
        if not 0.0 < g.lo < g.hi:
            raise ParamError(f"gain {g.name}: search range [{g.lo:g}, {g.hi:g}] must be positive and increasing")
        for r in g.rows:
            s = spec(r)
            if s.group != controller:
                raise ParamError(f"gain {g.name}: {r} is not a row of controller {controller!r}")
            s.validate(g.lo)
            s.validate(g.hi)
    for r, v in fixed.items():
        if spec(r).group != controller:
            raise ParamError(f"fixed row {r} is not a row of controller {controller!r}")
        spec(r).validate(v)


def robustness_cases(j_scale: float, att_lat_ticks: int = 0, extra_lat_ticks: int = ROBUST_ATT_LAT_TICKS,
                     j_factors: Sequence[float] = ROBUST_J_FACTORS) -> tuple[RobustnessCase, ...]:
    """The corners: the nominal plant's attitude latency (att_lat_ticks) + extra_lat_ticks ms,
    together with the true inertia at each factor of the nominal plant's (SIM_J_SCALE =
    j_scale x factor). Both at once: a stronger condition than each alone, in fewer flights."""
    lat = spec("SIM_ATT_LAT").validate(float(att_lat_ticks + extra_lat_ticks))
    return tuple(RobustnessCase(f"+{extra_lat_ticks} ms attitude latency, inertia x{f:g}",
                                {"SIM_ATT_LAT": lat,
                                 "SIM_J_SCALE": spec("SIM_J_SCALE").validate(round(j_scale * f, 12))})
                 for f in j_factors)


def tuning_problem(controller: str, scenario: str, seeds: Sequence[int] = DEFAULT_SEEDS,
                   base: Mapping[str, float] | None = None) -> TuningProblem:
    """The problem of `controller` on `scenario` (its name, for the record), over `seeds`, with
    `base` overrides under every run. ParamError: a controller without rows, no seed, or a
    base that sets one of the rows being tuned."""
    base = dict(base or {})
    if not seeds:
        raise ParamError("at least one seed is needed")
    gains, fixed = _SPACES[controller]() if controller in _SPACES else _generic_space(controller)
    if not gains:
        raise ParamError(f"controller {controller!r} has no gain to tune (no positive row of its group)")
    _check_space(controller, gains, fixed)
    clash = sorted(r for g in gains for r in g.rows if r in base) + sorted(r for r in fixed if r in base)
    if clash:
        raise ParamError(f"{', '.join(clash)}: set by the tuner; do not give it with --param or a preset file")
    j_scale = float(base.get("SIM_J_SCALE", default("SIM_J_SCALE")))
    lat = int(base.get("SIM_ATT_LAT", default("SIM_ATT_LAT")))
    return TuningProblem(controller, scenario, tuple(gains), fixed, tuple(int(s) for s in seeds),
                         robustness_cases(j_scale, lat), base)
