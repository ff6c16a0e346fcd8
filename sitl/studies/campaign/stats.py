"""A campaign's statistics, from its rows: paired differences between laws with a bootstrap
interval and a Wilcoxon signed-rank p-value, divergence rates with a Clopper–Pearson interval,
and each metric against each varied parameter (where each law stops). Pure: no I/O.

The unit is the plant sample (one set of varied values): two runs are the same *case* when
every column of runs.csv but controller, preset and run agrees (the seed and the varied
values); the paired difference a − b of a case is taken, then averaged over the seeds of its
plant sample, so a plant sample counts once however many seeds flew it. A campaign that
varies nothing has the seed as its unit. A case where either run diverged, failed, or has no
finite value of the metric is left out of that comparison (`excluded` says how many).
docs/campaigns.md, "Statistics".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from protocol.results import (
    AXIS_NAMES,
    CHATTER_RMS,
    EFFORT_RMS,
    MAX_ABS_ERROR_TRUE_DEG,
    METRIC_NAMES,
    RMS_ERROR_TRUE_DEG,
)
from sitl.studies.campaign.runner import RunRow

#: the metrics summary.md tabulates and by_param.png draws (summary.json has every metric)
HEADLINE = (MAX_ABS_ERROR_TRUE_DEG, RMS_ERROR_TRUE_DEG, CHATTER_RMS, EFFORT_RMS)
#: the bootstrap: resamples and the seed of its generator (the same rows give the same interval)
RESAMPLES = 10_000
BOOTSTRAP_SEED = 20261223
#: confidence of every interval
CONFIDENCE = 0.95
#: a varied parameter with more distinct values than this is tabulated per quantile bin
MAX_LEVELS = 10
#: the number of quantile bins then
BINS = 5
#: the axis name of "the largest of roll, pitch, yaw in that run"
WORST = "worst"


@dataclass(frozen=True, slots=True)
class Interval:
    lo: float
    hi: float


@dataclass(frozen=True, slots=True)
class PairStat:
    """a − b on one metric and axis over the plant samples both flew normally: n of them, the
    median difference, its bootstrap interval, the Wilcoxon signed-rank p-value (two-sided);
    excluded: cases left out (a diverged, failed or valueless run on either side)."""

    a: str
    b: str
    metric: str
    axis: str
    n: int
    median_diff: float
    ci95: Interval
    p_value: float
    excluded: int


@dataclass(frozen=True, slots=True)
class Rate:
    """k of n units, k / n, and its Clopper–Pearson interval (NaN when n = 0)."""

    k: int
    n: int
    rate: float
    ci95: Interval


@dataclass(frozen=True, slots=True)
class DivergenceStat:
    """A law's divergence: per plant sample (diverged if any of its seeds did) with its
    interval; the run counts beside it; failed rows, left out of both."""

    controller: str
    preset: str
    rate: Rate
    runs: int
    diverged_runs: int
    failed: int


@dataclass(frozen=True, slots=True)
class ParamCell:
    """One law at one value (or quantile bin [lo, hi]) of one varied parameter: the runs there,
    the median of each metric (worst axis) over its normal runs, and its divergence rate."""

    controller: str
    preset: str
    value: float
    bin: Interval | None
    runs: int
    medians: Mapping[str, float]
    divergence: Rate


@dataclass(frozen=True, slots=True)
class CampaignStats:
    unit: str
    pairs: tuple[PairStat, ...]
    divergence: tuple[DivergenceStat, ...]
    by_param: Mapping[str, tuple[ParamCell, ...]] = field(default_factory=dict)
    resamples: int = RESAMPLES
    seed: int = BOOTSTRAP_SEED


# --- the three estimators -----------------------------------------------------------------------

def clopper_pearson(k: int, n: int, confidence: float = CONFIDENCE) -> Rate:
    """k successes in n trials: the rate and its exact (Clopper–Pearson) interval, from the beta
    quantiles: lo = B(α/2; k, n−k+1), hi = B(1−α/2; k+1, n−k), lo = 0 at k = 0, hi = 1 at k = n."""
    if n <= 0:
        return Rate(k, n, math.nan, Interval(math.nan, math.nan))
    alpha = 1.0 - confidence
    from scipy import stats as sps  # type: ignore[import-untyped]  # here: its import costs seconds

    lo = 0.0 if k == 0 else float(sps.beta.ppf(alpha / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(sps.beta.ppf(1 - alpha / 2, k + 1, n - k))
    return Rate(k, n, k / n, Interval(lo, hi))


def bootstrap_median_ci(d: np.ndarray, *, resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED,
                        confidence: float = CONFIDENCE) -> Interval:
    """Percentile bootstrap interval of the median of d: `resamples` resamples of len(d) with
    replacement from numpy.random.default_rng(seed), the α/2 and 1 − α/2 percentiles of their medians."""
    n = len(d)
    if n == 0:
        return Interval(math.nan, math.nan)
    rng = np.random.default_rng(seed)
    meds = np.empty(resamples)
    chunk = max(1, 2_000_000 // n)
    for start in range(0, resamples, chunk):
        m = min(chunk, resamples - start)
        meds[start:start + m] = np.median(d[rng.integers(0, n, size=(m, n))], axis=1)
    alpha = 1.0 - confidence
    lo, hi = np.percentile(meds, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return Interval(float(lo), float(hi))


def wilcoxon_p(d: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p-value of d (scipy.stats.wilcoxon, zero differences
    dropped, exact for small samples): 1.0 when every difference is 0, NaN when d is empty."""
    if len(d) == 0:
        return math.nan
    if not np.any(d != 0):
        return 1.0
    from scipy import stats as sps  # here: its import costs seconds

    return float(sps.wilcoxon(d).pvalue)


# --- cases and units ------------------------------------------------------------------------------

def law(row: RunRow) -> str:
    """A group's name: controller/preset."""
    return f"{row.run.controller}/{row.run.preset}"


def _unit(row: RunRow, by_seed: bool) -> tuple[object, ...]:
    return (row.run.seed,) if by_seed else tuple(row.run.varied)


def _case(row: RunRow) -> tuple[object, ...]:
    return (row.run.seed, tuple(row.run.varied))


def _value(row: RunRow, metric: str, axis: str) -> float:
    """The run's value for a comparison; NaN when the run does not count (diverged, failed, absent, inf)."""
    if row.diverged or row.failed:
        return math.nan
    v = row.worst(metric) if axis == WORST else row.value(metric, axis)
    return v if math.isfinite(v) else math.nan


def _groups(rows: Sequence[RunRow]) -> dict[tuple[str, str], list[RunRow]]:
    out: dict[tuple[str, str], list[RunRow]] = {}
    for r in sorted(rows, key=lambda r: r.run.run):
        out.setdefault((r.run.controller, r.run.preset), []).append(r)
    return out


def paired_units(a: Sequence[RunRow], b: Sequence[RunRow], metric: str, axis: str,
                 by_seed: bool) -> tuple[np.ndarray, int]:
    """The per-unit differences a − b (sorted by unit, so the order of rows does not matter) and
    the number of cases both flew that were left out."""
    bs = {_case(r): r for r in b}
    per_unit: dict[tuple[object, ...], list[float]] = {}
    excluded = 0
    for ra in a:
        rb = bs.get(_case(ra))
        if rb is None:
            continue
        d = _value(ra, metric, axis) - _value(rb, metric, axis)
        if math.isnan(d):
            excluded += 1
            continue
        per_unit.setdefault(_unit(ra, by_seed), []).append(d)
    keys = sorted(per_unit, key=repr)
    return np.array([float(np.mean(per_unit[k])) for k in keys], dtype=float), excluded


def _comparable(ka: tuple[str, str], kb: tuple[str, str]) -> bool:
    """Two laws are compared when they differ in the controller or in the preset, not both."""
    return (ka[0] == kb[0]) != (ka[1] == kb[1])


def pair_stats(rows: Sequence[RunRow], metrics: Sequence[str] = METRIC_NAMES, *,
               axes: Mapping[str, Sequence[str]] | None = None, resamples: int = RESAMPLES,
               seed: int = BOOTSTRAP_SEED) -> list[PairStat]:
    """Every comparable pair of laws (same preset, two controllers; or one controller, two
    presets), a the later of the two in the campaign's order, on each metric's worst axis (and
    the axes `axes` adds for a metric)."""
    g = _groups(rows)
    by_seed = not any(r.run.varied for r in rows)
    keys = list(g)
    out = []
    for j in range(len(keys)):
        for i in range(j):
            ka, kb = keys[j], keys[i]
            if not _comparable(ka, kb):
                continue
            for m in metrics:
                for axis in (WORST, *((axes or {}).get(m, ()))):
                    d, excluded = paired_units(g[ka], g[kb], m, axis, by_seed)
                    if len(d) == 0 and excluded == 0:
                        continue  # no case, or a metric neither has (settling without steps)
                    out.append(PairStat("/".join(ka), "/".join(kb), m, axis, len(d),
                                        float(np.median(d)) if len(d) else math.nan,
                                        bootstrap_median_ci(d, resamples=resamples, seed=seed),
                                        wilcoxon_p(d), excluded))
    return out


def divergence_rate(rows: Sequence[RunRow], by_seed: bool) -> Rate:
    """Over the normal (not failed) rows: units diverged (any of their runs) of units flown."""
    units: dict[tuple[object, ...], bool] = {}
    for r in rows:
        if r.failed:
            continue
        u = _unit(r, by_seed)
        units[u] = units.get(u, False) or r.diverged
    return clopper_pearson(sum(units.values()), len(units))


def divergence_stats(rows: Sequence[RunRow]) -> list[DivergenceStat]:
    by_seed = not any(r.run.varied for r in rows)
    out = []
    for (c, p), rs in _groups(rows).items():
        normal = [r for r in rs if not r.failed]
        out.append(DivergenceStat(c, p, divergence_rate(rs, by_seed), len(normal),
                                  sum(r.diverged for r in normal), len(rs) - len(normal)))
    return out


# --- against each varied parameter ------------------------------------------------------------

def levels(values: Sequence[float], max_levels: int = MAX_LEVELS, bins: int = BINS) -> list[Interval]:
    """The cells of a parameter: each distinct value (lo = hi = it) when there are at most
    max_levels, else `bins` quantile bins of the distinct values (numpy's linear quantiles),
    each [lo, hi) and the last [lo, hi]."""
    distinct = sorted(set(values))
    if len(distinct) <= max_levels:
        return [Interval(v, v) for v in distinct]
    edges = np.quantile(np.array(distinct), np.linspace(0.0, 1.0, bins + 1))
    return [Interval(float(lo), float(hi)) for lo, hi in zip(edges[:-1], edges[1:])]


def _in(v: float, cell: Interval, last: bool) -> bool:
    if cell.lo == cell.hi:
        return v == cell.lo
    return cell.lo <= v < cell.hi or (last and v == cell.hi)


def by_param(rows: Sequence[RunRow], metrics: Sequence[str] = METRIC_NAMES) -> dict[str, tuple[ParamCell, ...]]:
    """For each varied parameter, per law and per value (or bin): the median of each metric on
    its worst axis over the normal runs there (not diverged, not failed, finite) and the
    divergence rate over its plant samples."""
    names = list(dict.fromkeys(n for r in rows for n, _ in r.run.varied))
    g = _groups(rows)
    out: dict[str, tuple[ParamCell, ...]] = {}
    for name in names:
        vals = [float(dict(r.run.varied)[name]) for r in rows if name in dict(r.run.varied)]
        cells = levels(vals)
        entries = []
        for (c, p), rs in g.items():
            for i, cell in enumerate(cells):
                last = i == len(cells) - 1
                here = [r for r in rs if name in dict(r.run.varied)
                        and _in(float(dict(r.run.varied)[name]), cell, last)]
                if not here:
                    continue
                meds = {}
                for m in metrics:
                    xs = [x for x in (_value(r, m, WORST) for r in here) if not math.isnan(x)]
                    meds[m] = float(np.median(xs)) if xs else math.nan
                binned = cell.lo != cell.hi
                value = float(np.median([dict(r.run.varied)[name] for r in here])) if binned else cell.lo
                entries.append(ParamCell(c, p, value, cell if binned else None, len(here), meds,
                                         divergence_rate(here, False)))
        out[name] = tuple(entries)
    return out


def campaign_stats(rows: Sequence[RunRow], *, resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED) -> CampaignStats:
    """Everything summary.json holds, from the rows (in any order)."""
    varied = any(r.run.varied for r in rows)
    unit = "plant sample (the varied values; seeds averaged)" if varied else "seed (nothing varied)"
    return CampaignStats(unit,
                         tuple(pair_stats(rows, axes={MAX_ABS_ERROR_TRUE_DEG: AXIS_NAMES},
                                          resamples=resamples, seed=seed)),
                         tuple(divergence_stats(rows)), by_param(rows), resamples, seed)


# --- JSON ----------------------------------------------------------------------------------------

def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _iv(i: Interval | None) -> list[float | None] | None:
    return None if i is None else [_num(i.lo), _num(i.hi)]


def _rate(r: Rate) -> dict[str, object]:
    return {"rate": _num(r.rate), "ci95": _iv(r.ci95), "n": r.n, "diverged": r.k}


def to_json(s: CampaignStats) -> dict[str, object]:
    """summary.json's object (docs/campaigns.md, "Statistics"): non-finite numbers are null."""
    return {
        "unit": s.unit,
        "confidence": CONFIDENCE,
        "bootstrap": {"resamples": s.resamples, "seed": s.seed, "method": "percentile"},
        "pairs": [{"a": p.a, "b": p.b, "metric": p.metric, "axis": p.axis, "n": p.n,
                   "median_diff": _num(p.median_diff), "ci95": _iv(p.ci95), "p_value": _num(p.p_value),
                   "excluded": p.excluded} for p in s.pairs],
        "divergence": [{"controller": d.controller, "preset": d.preset, **_rate(d.rate), "runs": d.runs,
                        "diverged_runs": d.diverged_runs, "failed": d.failed} for d in s.divergence],
        "by_param": {name: [{"controller": c.controller, "preset": c.preset, "value": _num(c.value),
                             "bin": _iv(c.bin), "runs": c.runs,
                             "median": {m: _num(v) for m, v in c.medians.items()},
                             "divergence": _rate(c.divergence)} for c in cells]
                     for name, cells in s.by_param.items()},
    }
