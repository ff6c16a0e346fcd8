"""`sitl tune --plants N` (docs/tuning.md, "Tuning over sampled plants"): the quantile and CVaR
objective on hand-computed numbers, held-out plants disjoint from the tuning ones, a delay
constraint that excludes gains which fly the nominal plant best but diverge with a few ms of
sensor latency (real flights), the same seed giving the same trials, and bad option values
refused with one line and exit 2. Every flight is a 3 s scenario on few plants."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import pytest
from test_tuning import SHORT_SCENARIO  # the 3 s scenario of the corners' tests

from protocol.params import ParamError
from protocol.presets import load_preset_file
from protocol.scenario import load_scenario
from sitl.cli import main
from sitl.studies.tuning.distribution import (
    DEFAULT_RANGES,
    PlantRange,
    holdout_plants,
    parse_vary,
    plant_problem,
    plant_statistic,
    sample_plants,
)
from sitl.studies.tuning.optimise import known_points, tune
from sitl.studies.tuning.problem import DIVERGED_RUN_ERROR_DEG, RunFigures, tuning_problem
from sitl.studies.tuning.runs import ChunkRunner

REPO = Path(__file__).resolve().parent.parent

NARROW = (PlantRange("SIM_MOTOR_TAU", 0.025, 0.032), PlantRange("SIM_J_SCALE", 1.0, 1.2))


@pytest.fixture
def short(tmp_path: Path) -> Path:
    p = tmp_path / "short.toml"
    p.write_text(SHORT_SCENARIO, encoding="utf-8")
    return p


def figs(err: float, chatter: float = 0.5, diverged: bool = False) -> RunFigures:
    return RunFigures((err, err / 2, 0.1), (chatter, chatter, chatter), (1.0, 1.0, 1.0), diverged)


# ---- the statistic, by hand -----------------------------------------------------------------------


def test_quantile_cvar_and_mean_by_hand():
    x = [7.0, 1.0, 10.0, 3.0, 2.0, 9.0, 4.0, 6.0, 5.0, 8.0]  # 1..10, shuffled
    assert plant_statistic(x, "mean") == pytest.approx(5.5)
    # p90: position 0.9 * (10 - 1) = 8.1 of the sorted values: 9 + 0.1 * (10 - 9)
    assert plant_statistic(x, "p90") == pytest.approx(9.1)
    # CVaR90: the mean of the worst ceil(0.1 * 10) = 1 value
    assert plant_statistic(x, "cvar90") == pytest.approx(10.0)
    y = [float(v) for v in range(1, 21)]
    assert plant_statistic(y, "p90") == pytest.approx(18.1)  # 0.9 * 19 = 17.1: 18 + 0.1
    assert plant_statistic(y, "cvar90") == pytest.approx(19.5)  # mean of 19 and 20
    z = [2.0, 4.0, 6.0, 8.0, 100.0, 1.0, 3.0, 5.0, 7.0, 9.0, 11.0]  # 11 values: ceil(1.1) = 2 worst
    assert plant_statistic(z, "cvar90") == pytest.approx((100.0 + 11.0) / 2)
    assert plant_statistic(z, "p90") == pytest.approx(11.0)  # position 9 exactly: the 10th smallest
    with pytest.raises(ValueError):
        plant_statistic(x, "median")


def test_judge_divergence_share_and_chatter_of_the_flying_plants():
    core = tuning_problem("cdrc", "hand", seeds=(1, 2))
    p = dataclasses.replace(plant_problem(core, NARROW, 10, objective="mean"), max_divergence=0.0)
    values = p.values({"CDRC_K1": 3.0, "CDRC_K2": 40.0, "CDRC_ZETA": 12.0})
    fl = [figs(float(i + 1), chatter=0.1 * (i + 1)) for i in range(9)] + [figs(2.0, math.inf, diverged=True)]
    t = p.judge(values, fl)
    assert t.divergence_share == pytest.approx(0.1)
    assert t.objective_deg == pytest.approx((45.0 + DIVERGED_RUN_ERROR_DEG) / 10)
    assert t.chatter_rad_s2 == pytest.approx(0.5)  # mean of 0.1..0.9: the diverged plant left out
    assert not t.feasible and t.constraints[1] == pytest.approx(0.1)
    assert dataclasses.replace(p, max_divergence=0.1).judge(values, fl).feasible


# ---- the plants --------------------------------------------------------------------------------------


def test_held_out_plants_are_disjoint_and_repeat_with_the_seed():
    core = tuning_problem("cdrc", "paper-2")
    p = plant_problem(core, DEFAULT_RANGES, 16, plant_seed=7)
    held = holdout_plants(p, 16)
    tuning = {tuple(sorted(x.items())) for x in p.plants}
    assert len(held) == 16 and len(tuning) == 16
    # a continuous coordinate of each held-out point differs from every tuning point's
    taus = {x["SIM_MOTOR_TAU"] for x in p.plants}
    assert not taus & {x["SIM_MOTOR_TAU"] for x in held}
    assert not tuning & {tuple(sorted(x.items())) for x in held}
    again = plant_problem(core, DEFAULT_RANGES, 16, plant_seed=7)
    assert [dict(x) for x in again.plants] == [dict(x) for x in p.plants]
    assert sample_plants(DEFAULT_RANGES, 16, 8) != [dict(x) for x in p.plants]
    for x in [*p.plants, *held]:
        for r in DEFAULT_RANGES:
            assert r.lo <= x[r.name] <= r.hi
        assert x["SIM_GYRO_LAT"] in (0.0, 1.0, 2.0)  # whole ticks
    assert {x["SIM_GYRO_LAT"] for x in p.plants} == {0.0, 1.0, 2.0}


def test_parse_vary():
    assert parse_vary("SIM_MOTOR_TAU=0.02:0.045") == PlantRange("SIM_MOTOR_TAU", 0.02, 0.045)
    for bad in ("SIM_MOTOR_TAU", "SIM_MOTOR_TAU=0.05:0.02", "SIM_NOPE=1:2", "CDRC_K1=1:2", "SIM_SEED=1:5",
                "SIM_MOTOR_TAU=a:b", "SIM_J_SCALE=0.1:1.0"):
        with pytest.raises(ParamError):
            parse_vary(bad)


# ---- real flights -------------------------------------------------------------------------------------


def test_the_delay_constraint_excludes_gains_that_diverge_with_latency(short: Path):
    """The committed tuned CDRC gains track the nominal plants ten times better than the paper's
    (1.4 against 14.5 deg on this scenario) but diverge with 6 ms more gyro and attitude latency;
    the paper's fly it. With the delay constraint the tuner never picks the tuned ones."""
    core = tuning_problem("cdrc", "tune-short", seeds=(1,))
    p = plant_problem(core, NARROW, 2, objective="p90", delay_ms=6)
    p = dataclasses.replace(p, chatter_budget_rad_s2=1e3)  # only the delay decides here
    tuned = {k: v for k, v in load_preset_file(REPO / "presets/tuned-cdrc.toml").values.items() if k != "CDRC_D"}
    paper = known_points(core)[0]
    runner = ChunkRunner(load_scenario(str(short)))
    out = tune(p, runner, 2, 0, start_points=[tuned, paper])
    bad, good = out.trials
    assert bad.values["CDRC_K2"] == tuned["CDRC_K2"]
    assert bad.objective_deg < good.objective_deg / 5  # the better tracking ...
    assert not bad.feasible  # ... refused: it diverges with the delay
    names = dict(zip(bad.constraint_names, bad.constraints))
    assert names["delay error"] > 0.0 and names["divergence rate"] <= 0.0
    assert good.feasible
    assert out.best is good
    assert runner.runs == 2 * 3


def test_same_seed_same_trials_and_the_files_beside_the_preset(short: Path, tmp_path: Path, capsys):
    args = ["tune", "--controller", "cdrc", "--scenario", str(short), "--trials", "3", "--seeds", "1",
            "--plants", "2", "--vary", "SIM_MOTOR_TAU=0.025:0.032", "--vary", "SIM_J_SCALE=1.0:1.2",
            "--objective", "cvar90", "--holdout", "2", "--holdout-scenario", str(short), "--tune-seed", "3"]
    texts = []
    for name in ("a", "b"):
        out = tmp_path / f"{name}.toml"
        assert main([*args, "--out", str(out)]) == 0
        texts.append(([ln for ln in out.read_text().splitlines() if not ln.startswith("# date:")],
                      (tmp_path / f"{name}.convergence.csv").read_text()))
        assert (tmp_path / f"{name}.convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (a_lines, a_csv), (b_lines, b_csv) = texts
    assert a_csv == b_csv
    assert [ln.replace("b.toml", "a.toml") for ln in b_lines] == a_lines
    made_by = next(ln for ln in a_lines if ln.startswith("# made by: "))
    assert "--plants 2" in made_by and "--objective cvar90" in made_by and "--tune-seed 3" in made_by
    rows = list(csv.DictReader(a_csv.splitlines()))
    assert [int(r["trial"]) for r in rows] == [1, 2, 3]
    best = [float(r["best_so_far"]) for r in rows if r["best_so_far"]]
    assert best == sorted(best, reverse=True)
    doc = json.loads((tmp_path / "a.holdout.json").read_text())
    assert doc["objective"] == "cvar90"
    tuned_plants = [s["plant"] for s in doc["tuning"]["samples"]]
    held = [s["plant"] for s in doc["holdout"]["samples"]]
    assert len(tuned_plants) == 2 and len(held) == 2 and not [h for h in held if h in tuned_plants]
    assert doc["holdout"]["value_deg"] == pytest.approx(max(s["worst_error_deg"] for s in doc["holdout"]["samples"]))
    assert len(doc["holdout_scenario"]["nominal_plant"]["samples"]) == 1
    capsys.readouterr()


# ---- bad input ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("extra", [
    ["--plants", "1"],
    ["--plants", "4", "--objective", "p50"],
    ["--plants", "4", "--max-divergence", "1.5"],
    ["--plants", "4", "--min-delay-margin-ms", "2.5"],
    ["--plants", "4", "--min-delay-margin-ms", "-1"],
    ["--plants", "4", "--vary", "SIM_NOPE=1:2"],
    ["--plants", "4", "--vary", "SIM_MOTOR_TAU=0.05:0.02"],
    ["--plants", "4", "--vary", "CDRC_K1=1:2"],
    ["--plants", "4", "--vary", "SIM_J_SCALE=1:1.2", "--vary", "SIM_J_SCALE=1:1.3"],
    ["--plants", "4", "--holdout", "-1"],
    ["--objective", "p90"],
    ["--vary", "SIM_MOTOR_TAU=0.02:0.04"],
])
def test_bad_plant_options_one_line_exit_2(extra, short: Path, tmp_path: Path, capsys):
    out = tmp_path / "x.toml"
    rc = main(["tune", "--controller", "cdrc", "--scenario", str(short), "--trials", "1", "--out", str(out), *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err and err.startswith("sitl")
    assert not out.exists()


# ---- the committed robust presets -------------------------------------------------------------------------

ROBUST = [REPO / f"presets/tuned-robust-{c}.toml" for c in ("pid", "cdrc", "rdcdrc")]


@pytest.mark.skipif(not all(p.exists() for p in ROBUST), reason="the robust presets are not committed")
def test_robust_presets_carry_their_command_and_their_union_is_tuned_robust():
    union: dict[str, float] = {}
    for path in ROBUST:
        text = path.read_text(encoding="utf-8")
        made_by = next(ln for ln in text.splitlines() if ln.startswith("# made by: "))
        assert "sitl tune --controller" in made_by and "--plants" in made_by
        assert f"--out presets/{path.name}" in made_by
        union.update(load_preset_file(path).values)
        for suffix in ("convergence.csv", "convergence.png", "holdout.json"):
            assert path.with_name(path.name[:-5] + "." + suffix).exists()
    assert dict(load_preset_file(REPO / "presets/tuned-robust.toml").values) == union
