"""A campaign's statistics (sitl.studies.campaign.stats): Clopper–Pearson, Wilcoxon and the
bootstrap against known answers, the pairing by case and by plant sample, by_param, and a real
tiny campaign writing summary.json in the contract's shape."""

from __future__ import annotations

import csv
import json
import math
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from protocol.results import AxisValues, FlightMetrics
from sitl.studies.campaign.runner import RunRow
from sitl.studies.campaign.spec import RunSpec
from sitl.studies.campaign.stats import (
    bootstrap_median_ci,
    by_param,
    campaign_stats,
    clopper_pearson,
    levels,
    pair_stats,
    to_json,
    wilcoxon_p,
)

SHORT = ('name = "short"\nduration_s = 1.5\n[[setpoint]]\naxis = "roll"\nkind = "step"\nstart_s = 0.3\n'
         'value_deg = 10.0\n')


def _row(run: int, ctrl: str, err: float, *, seed: int = 1, j: float = 1.0, preset: str = "paper",
         div: bool = False, failed: str = "") -> RunRow:
    spec = RunSpec(run, ctrl, preset, seed, (("SIM_J_SCALE", j),))
    m = FlightMetrics({"max_abs_error_true_deg": AxisValues(err / 2, err, 0.1),
                       "chatter_rms_rad_s2": AxisValues(1.0, 2.0, 3.0)}, 10)
    return RunRow(spec, m, div, failed=failed)


# --- known answers ------------------------------------------------------------------------------

@pytest.mark.parametrize("k, n, lo, hi", [
    (0, 10, 0.0, 1 - 0.025 ** 0.1),       # 0.3085: the one-sided form at k = 0
    (3, 10, 0.066739, 0.652453),           # the textbook interval for 3/10
    (10, 10, 0.025 ** 0.1, 1.0),           # 0.6915
])
def test_clopper_pearson_known_answers(k, n, lo, hi):
    r = clopper_pearson(k, n)
    assert r.rate == k / n
    assert abs(r.ci95.lo - lo) < 1e-6 and abs(r.ci95.hi - hi) < 1e-6
    # and scipy's own exact interval agrees
    ci = sps.binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    assert abs(ci.low - r.ci95.lo) < 1e-9 and abs(ci.high - r.ci95.hi) < 1e-9


def test_clopper_pearson_of_nothing_is_nan():
    r = clopper_pearson(0, 0)
    assert math.isnan(r.rate) and math.isnan(r.ci95.lo)


def test_wilcoxon_by_hand():
    # |d| ranks 1..5; W- = 2 (the rank of -2), W+ = 13; exact two-sided p: subsets of {1..5}
    # with a sum <= 2 are {}, {1}, {2}: p = 2 * 3 / 32
    d = np.array([1.0, -2.0, 3.0, 4.0, 5.0])
    res = sps.wilcoxon(d)
    assert res.statistic == 2.0
    assert wilcoxon_p(d) == pytest.approx(0.1875, abs=1e-12)
    assert wilcoxon_p(np.zeros(4)) == 1.0
    assert math.isnan(wilcoxon_p(np.array([])))


def test_bootstrap_contains_the_true_shift_and_repeats():
    rng = np.random.default_rng(5)
    d = 2.5 + rng.standard_normal(60)  # a shift of 2.5 with noise
    ci = bootstrap_median_ci(d)
    assert ci.lo < 2.5 < ci.hi
    assert ci.hi - ci.lo < 1.5
    assert ci.lo <= float(np.median(d)) <= ci.hi
    assert bootstrap_median_ci(d) == ci  # the seed is fixed
    assert bootstrap_median_ci(d, seed=6) != ci


# --- pairing ----------------------------------------------------------------------------------------

def _campaign_rows() -> list[RunRow]:
    """pid vs rdcdrc on 4 plant samples (J) x 2 seeds; rdcdrc 1 deg better everywhere, except
    that its run at J = 1.3 seed 2 diverged and pid's at J = 1.2 seed 1 failed."""
    rows = []
    for ctrl in ("pid", "rdcdrc"):
        for seed in (1, 2):
            for j in (1.0, 1.1, 1.2, 1.3):
                err = 10.0 * j + 0.1 * seed - (1.0 if ctrl == "rdcdrc" else 0.0)
                div = ctrl == "rdcdrc" and j == 1.3 and seed == 2
                failed = "the worker raised X" if ctrl == "pid" and j == 1.2 and seed == 1 else ""
                rows.append(_row(len(rows), ctrl, 90.0 if div else err, seed=seed, j=j, div=div, failed=failed))
    return rows


def test_pairing_by_case_and_plant_sample():
    rows = _campaign_rows()
    pairs = {(p.a, p.b, p.metric, p.axis): p for p in pair_stats(rows, axes={"max_abs_error_true_deg": ("roll",)})}
    p = pairs[("rdcdrc/paper", "pid/paper", "max_abs_error_true_deg", "worst")]
    assert p.n == 4  # four plant samples, each seen by at least one seed
    assert p.excluded == 2  # the diverged and the failed case
    assert p.median_diff == pytest.approx(-1.0, abs=1e-12)
    assert p.ci95.lo == pytest.approx(-1.0, abs=1e-12) and p.ci95.hi == pytest.approx(-1.0, abs=1e-12)
    roll = pairs[("rdcdrc/paper", "pid/paper", "max_abs_error_true_deg", "roll")]
    assert roll.median_diff == pytest.approx(-0.5, abs=1e-12)  # roll carries half the error
    chatter = pairs[("rdcdrc/paper", "pid/paper", "chatter_rms_rad_s2", "worst")]
    assert chatter.median_diff == 0.0 and chatter.p_value == 1.0


def test_seeds_are_averaged_per_plant_sample():
    # two seeds of one plant sample with differences -1 and -3: one unit of -2
    rows = [_row(0, "pid", 5.0, seed=1), _row(1, "pid", 5.0, seed=2),
            _row(2, "cdrc", 4.0, seed=1), _row(3, "cdrc", 2.0, seed=2)]
    (p,) = [p for p in pair_stats(rows, ["max_abs_error_true_deg"])]
    assert (p.a, p.b, p.n, p.median_diff) == ("cdrc/paper", "pid/paper", 1, pytest.approx(-2.0))


def test_a_shuffled_campaign_gives_the_same_statistics():
    rows = _campaign_rows()
    shuffled = rows[:]
    random.Random(3).shuffle(shuffled)
    assert shuffled != rows
    assert to_json(campaign_stats(shuffled, resamples=500)) == to_json(campaign_stats(rows, resamples=500))


def test_divergence_per_plant_sample_and_by_param():
    rows = _campaign_rows()
    s = campaign_stats(rows, resamples=200)
    div = {(d.controller, d.preset): d for d in s.divergence}
    rd = div[("rdcdrc", "paper")]
    assert (rd.rate.k, rd.rate.n, rd.runs, rd.diverged_runs, rd.failed) == (1, 4, 8, 1, 0)
    assert rd.rate.ci95 == clopper_pearson(1, 4).ci95
    pid = div[("pid", "paper")]
    assert (pid.rate.k, pid.rate.n, pid.runs, pid.failed) == (0, 4, 7, 1)
    cells = {(c.controller, c.value): c for c in s.by_param["SIM_J_SCALE"]}
    assert len(cells) == 8 and all(c.bin is None for c in cells.values())
    c13 = cells[("rdcdrc", 1.3)]
    assert (c13.runs, c13.divergence.k, c13.divergence.n) == (2, 1, 1)
    assert c13.medians["max_abs_error_true_deg"] == pytest.approx(12.1)  # the diverged run left out
    assert cells[("pid", 1.0)].medians["max_abs_error_true_deg"] == pytest.approx(10.15)
    doc = json.loads(json.dumps(to_json(s), allow_nan=False))
    assert doc["by_param"]["SIM_J_SCALE"][0]["median"]["settling_s"] is None  # no value: null, never NaN


def test_a_sampled_range_is_cut_in_quantile_bins():
    vals = [0.02 + 0.001 * i for i in range(31)]
    cells = levels(vals)
    assert len(cells) == 5
    assert cells[0].lo == pytest.approx(0.02) and cells[-1].hi == pytest.approx(0.05)
    assert levels([1.0, 1.1, 1.0]) [0].lo == levels([1.0, 1.1])[0].hi == 1.0
    rows = [_row(i, "pid", 1.0 + i, j=0.9 + 0.01 * i) for i in range(31)]
    bp = by_param(rows, ["max_abs_error_true_deg"])["SIM_J_SCALE"]
    assert len(bp) == 5 and sum(c.runs for c in bp) == 31
    assert all(c.bin is not None and c.bin.lo <= c.value <= c.bin.hi for c in bp)


# --- a real tiny campaign ---------------------------------------------------------------------------

def test_a_campaign_writes_summary_json_in_the_contract_shape(tmp_path: Path):
    (tmp_path / "short.toml").write_text(SHORT)
    (tmp_path / "c.toml").write_text('scenario = "short.toml"\ncontrollers = ["pid", "rdcdrc"]\nseeds = [1, 2]\n'
                                     '[vary]\nSIM_J_SCALE = [0.9, 1.2, 1.5]\n')
    proc = subprocess.run([sys.executable, "-m", "sitl", "campaign", "c.toml", "--out", "out", "--workers", "2"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "out"
    text = (out / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    doc = json.loads(text)
    assert set(doc) >= {"pairs", "divergence", "by_param"}
    keys = {"a", "b", "metric", "axis", "n", "median_diff", "ci95", "p_value"}
    assert doc["pairs"] and all(keys <= set(p) for p in doc["pairs"])
    head = [p for p in doc["pairs"] if (p["metric"], p["axis"]) == ("max_abs_error_true_deg", "worst")]
    assert len(head) == 1
    p = head[0]
    assert (p["a"], p["b"], p["n"]) == ("rdcdrc/paper", "pid/paper", 3)
    lo, hi = p["ci95"]
    assert lo <= p["median_diff"] <= hi and 0.0 < p["p_value"] <= 1.0
    # the same difference from runs.csv by hand: per J, the seeds' mean of rdcdrc - pid
    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    worst = {(r["controller"], r["seed"], r["SIM_J_SCALE"]): max(float(r[f"max_abs_error_true_deg_{a}"])
                                                                 for a in ("roll", "pitch", "yaw")) for r in rows}
    by_j = [np.mean([worst[("rdcdrc", s, j)] - worst[("pid", s, j)] for s in ("1", "2")])
            for j in ("0.9", "1.2", "1.5")]
    assert p["median_diff"] == pytest.approx(float(np.median(by_j)), abs=1e-12)
    assert [{k: d[k] for k in ("controller", "preset", "rate", "n")} for d in doc["divergence"]] == [
        {"controller": "pid", "preset": "paper", "rate": 0.0, "n": 3},
        {"controller": "rdcdrc", "preset": "paper", "rate": 0.0, "n": 3}]
    assert doc["divergence"][0]["ci95"] == [0.0, pytest.approx(1 - 0.025 ** (1 / 3))]
    cells = doc["by_param"]["SIM_J_SCALE"]
    assert sorted((c["controller"], c["value"]) for c in cells) == [
        (c, j) for c in ("pid", "rdcdrc") for j in (0.9, 1.2, 1.5)]
    assert all(c["runs"] == 2 and c["median"]["max_abs_error_true_deg"] > 0 for c in cells)
    summary = (out / "summary.md").read_text()
    assert "## Statistics (unit: plant sample" in summary and "## Against SIM_J_SCALE" in summary
    assert "| rdcdrc/paper | pid/paper | max_abs_error_true_deg | 3 |" in summary
    assert (out / "by_param.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the same runs.csv gives the same summary.json: a second, identical campaign
    again = subprocess.run([sys.executable, "-m", "sitl", "campaign", "c.toml", "--out", "out", "--workers", "1",
                            "--force"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert (out / "summary.json").read_text() == text


def test_a_case_only_one_law_flew_is_not_a_pair_nor_excluded():
    rows = [r for r in _campaign_rows() if not (r.run.controller == "pid" and r.run.seed == 2 and
                                               dict(r.run.varied)["SIM_J_SCALE"] == 1.0)]
    (p,) = pair_stats(rows, ["max_abs_error_true_deg"])
    assert (p.n, p.excluded) == (4, 2)  # J = 1.0 still has seed 1's pair
    rows = [r for r in rows if not (r.run.controller == "pid" and dict(r.run.varied)["SIM_J_SCALE"] == 1.0)]
    (p,) = pair_stats(rows, ["max_abs_error_true_deg"])
    assert (p.n, p.excluded) == (3, 2)
