"""`sitl tune` (docs/tuning.md): the problem's judgement on hand-made figures, a tiny real
tune whose preset file `sitl sim --preset-file` flies to the figures the tuner measured,
an infeasible tune that writes nothing, and the built-in `tuned` preset equal to the
committed presets/tuned-*.toml (so the preset cannot drift from the command's output)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from protocol.params import ParamError, param_specs, spec
from protocol.presets import load_preset_file
from sitl.cli import main
from sitl.studies.tuning.optimise import best_trial, known_points, round_gain
from sitl.studies.tuning.problem import (
    CHATTER_BUDGET_RAD_S2,
    DIVERGED_ERROR_DEG,
    DIVERGED_RUN_ERROR_DEG,
    RunFigures,
    tuning_problem,
)

REPO = Path(__file__).resolve().parent.parent

#: 3 s: hover, a 0.2 kg load on the front arm from 1 s to 2 s (pitch), hover
SHORT_SCENARIO = """\
name = "tune-short"
title = "3 s: a pitch load from 1 s to 2 s"
duration_s = 3.0

[[event]]
at_s = 1.0
kind = "load"
mass_kg = 0.2
x_m = 0.1
y_m = 0.0
duration_s = 1.0
"""


def figs(err: tuple[float, float, float], chatter: tuple[float, float, float], diverged: bool = False) -> RunFigures:
    return RunFigures(err, chatter, (1.0, 1.0, 1.0), diverged)


# ---- the problem, on hand-made figures ---------------------------------------------------------------


def test_one_budget_and_limit():
    assert CHATTER_BUDGET_RAD_S2 == 1.0
    assert DIVERGED_ERROR_DEG == 30.0


def test_requests_fly_each_seed_then_the_robustness_corners():
    p = tuning_problem("cdrc", "paper-2", seeds=(4, 7))
    values = p.values({"CDRC_K1": 3.0, "CDRC_K2": 40.0, "CDRC_ZETA": 12.0})
    assert values == {"CDRC_K1": 3.0, "CDRC_K2": 40.0, "CDRC_ZETA": 12.0, "CDRC_D": -0.1}
    reqs = p.requests(values)
    assert [(r.seed, r.case) for r in reqs] == [(4, "nominal"), (7, "nominal"),
                                                 (4, p.cases[0].name), (4, p.cases[1].name)]
    assert reqs[1].overrides == {**values, "SIM_SEED": 7}
    # +3 ms of attitude latency with the true inertia at 0.8 and 1.2 of the default plant's 1.10
    assert reqs[2].overrides["SIM_ATT_LAT"] == 3 and reqs[2].overrides["SIM_J_SCALE"] == pytest.approx(0.88)
    assert reqs[3].overrides["SIM_ATT_LAT"] == 3 and reqs[3].overrides["SIM_J_SCALE"] == pytest.approx(1.32)


def test_the_cases_follow_the_base_plant():
    p = tuning_problem("cdrc", "paper-2", seeds=(1,), base={"SIM_J_SCALE": 1.5, "SIM_ATT_LAT": 2})
    assert [c.overrides["SIM_J_SCALE"] for c in p.cases] == [pytest.approx(1.2), pytest.approx(1.8)]
    assert [c.overrides["SIM_ATT_LAT"] for c in p.cases] == [5, 5]
    assert p.requests(p.values({"CDRC_K1": 1, "CDRC_K2": 1, "CDRC_ZETA": 5}))[0].overrides["SIM_J_SCALE"] == 1.5


def test_pid_roll_and_pitch_share_their_gains():
    p = tuning_problem("pid", "paper-2")
    v = p.values({"RP_P": 9.0, "RP_RATE_P": 30.0, "RP_RATE_I": 50.0, "RP_RATE_D": 0.3,
                  "YAW_P": 5.0, "YAW_RATE_P": 20.0, "YAW_RATE_I": 15.0})
    assert v["MC_ROLL_P"] == v["MC_PITCH_P"] == 9.0
    assert v["MC_ROLLRATE_D"] == v["MC_PITCHRATE_D"] == 0.3
    assert v["MC_YAWRATE_D"] == 0.0
    assert set(v) == {s.name for s in param_specs() if s.group == "pid"} - {"MC_RATE_INT_LIM", "MC_DTERM_CUTOFF"}


def test_values_refuse_a_missing_or_out_of_range_gain():
    p = tuning_problem("cdrc", "paper-2")
    with pytest.raises(ParamError, match="CDRC_ZETA"):
        p.values({"CDRC_K1": 3.0, "CDRC_K2": 40.0})
    with pytest.raises(ParamError, match="outside its search range"):
        p.values({"CDRC_K1": 3.0, "CDRC_K2": 40.0, "CDRC_ZETA": 1000.0})


def test_every_search_range_lies_inside_the_rows_valid_range():
    for c in ("pid", "cdrc", "rdcdrc"):
        for g in tuning_problem(c, "paper-2").gains:
            for r in g.rows:
                s = spec(r)
                assert s.group == c
                assert s.minimum <= g.lo < g.hi <= s.maximum


def test_the_tuner_refuses_a_base_that_sets_a_tuned_row():
    with pytest.raises(ParamError, match="CDRC_K2: set by the tuner"):
        tuning_problem("cdrc", "paper-2", base={"CDRC_K2": 5.0})


def test_a_feasible_trial_and_its_margins():
    p = tuning_problem("cdrc", "paper-2", seeds=(1, 2))
    v = p.values({"CDRC_K1": 3.0, "CDRC_K2": 40.0, "CDRC_ZETA": 12.0})
    t = p.judge(v, [figs((2.0, 5.0, 0.1), (0.5, 0.9, 0.1)), figs((3.0, 4.0, 0.2), (0.2, 0.3, 0.4)),
                    figs((10.0, 12.0, 1.0), (3.0, 3.0, 3.0)), figs((20.0, 6.0, 1.0), (5.0, 5.0, 5.0))])
    assert t.objective_deg == pytest.approx(4.5)  # mean of the worst axes 5.0 and 4.0
    assert t.chatter_rad_s2 == 0.9  # the robustness runs' chatter does not count
    assert t.chatter_margin_rad_s2 == pytest.approx(0.1)
    assert t.robust_error_deg == (12.0, 20.0)
    assert t.robust_margins_deg == (18.0, 10.0)
    assert t.constraints == pytest.approx((-0.1, 12 / 30 - 1, 20 / 30 - 1, -1.0))
    assert t.feasible


def test_over_the_chatter_budget_is_infeasible():
    p = tuning_problem("cdrc", "paper-2", seeds=(1, 2))
    v = p.values({"CDRC_K1": 3.0, "CDRC_K2": 40.0, "CDRC_ZETA": 12.0})
    t = p.judge(v, [figs((2.0, 5.0, 0.1), (0.5, 0.9, 0.1)), figs((3.0, 4.0, 0.2), (0.2, 0.3, 1.2)),
                    figs((10.0, 12.0, 1.0), (0.1, 0.1, 0.1)), figs((10.0, 6.0, 1.0), (0.1, 0.1, 0.1))])
    assert t.chatter_rad_s2 == 1.2 and t.chatter_margin_rad_s2 == pytest.approx(-0.2)
    assert t.constraints[0] == pytest.approx(0.2)
    assert not t.feasible


def test_a_diverged_or_too_large_robustness_run_is_infeasible():
    p = tuning_problem("cdrc", "paper-2", seeds=(1,))
    v = p.values({"CDRC_K1": 3.0, "CDRC_K2": 40.0, "CDRC_ZETA": 12.0})
    ok = figs((2.0, 5.0, 0.1), (0.5, 0.5, 0.5))
    diverged = p.judge(v, [ok, figs((1.0, 1.0, 1.0), (0.1, 0.1, 0.1), diverged=True), ok])
    assert diverged.robust_error_deg == (DIVERGED_RUN_ERROR_DEG, 5.0)
    assert diverged.robust_margins_deg == (30.0 - 180.0, 25.0)
    assert not diverged.feasible
    big = p.judge(v, [ok, figs((30.5, 1.0, 1.0), (0.1, 0.1, 0.1)), ok])
    assert big.robust_margins_deg[0] == pytest.approx(-0.5) and not big.feasible
    at_limit = p.judge(v, [ok, figs((30.0, 1.0, 1.0), (0.1, 0.1, 0.1)), ok])
    assert at_limit.feasible


def test_a_nominal_run_that_diverged_is_infeasible_even_with_no_chatter():
    p = tuning_problem("cdrc", "paper-2", seeds=(1,))
    v = p.values({"CDRC_K1": 3.0, "CDRC_K2": 40.0, "CDRC_ZETA": 12.0})
    nan3 = (math.nan, math.nan, math.nan)
    t = p.judge(v, [figs(nan3, nan3, diverged=True), figs((1.0, 1.0, 1.0), (0.1, 0.1, 0.1)),
                    figs((1.0, 1.0, 1.0), (0.1, 0.1, 0.1))])
    assert t.objective_deg == DIVERGED_RUN_ERROR_DEG
    assert t.chatter_rad_s2 == math.inf
    assert t.constraints[0] == 1e9 and t.constraints[-1] == 1.0
    assert not t.feasible


def test_best_trial_is_the_feasible_one_of_lowest_objective():
    p = tuning_problem("cdrc", "paper-2", seeds=(1,))
    v = p.values({"CDRC_K1": 3.0, "CDRC_K2": 40.0, "CDRC_ZETA": 12.0})
    calm = figs((1.0, 1.0, 1.0), (0.1, 0.1, 0.1))
    a = p.judge(v, [figs((1.0, 2.0, 0.0), (2.0, 0.1, 0.1)), calm, calm])  # 2 deg but chatters
    b = p.judge(v, [figs((1.0, 3.0, 0.0), (0.5, 0.1, 0.1)), calm, calm])
    c = p.judge(v, [figs((1.0, 4.0, 0.0), (0.5, 0.1, 0.1)), calm, calm])
    assert best_trial([a, c, b]) is b
    assert best_trial([a]) is None


def test_known_points_start_from_the_paper_preset():
    # only the paper's: the tuned preset is the command's own output
    assert known_points(tuning_problem("cdrc", "paper-2")) == [{"CDRC_K1": 3.0, "CDRC_K2": 2.5, "CDRC_ZETA": 50.0}]
    pid = known_points(tuning_problem("pid", "paper-2"))
    assert pid == [{"RP_P": 6.5, "RP_RATE_P": 20.0, "RP_RATE_I": 40.0, "RP_RATE_D": 0.5,
                    "YAW_P": 4.0, "YAW_RATE_P": 12.0, "YAW_RATE_I": 10.0}]
    assert round_gain(12.345678) == 12.35 and round_gain(0.00123456) == 0.001235


# ---- real tunes through the command line -----------------------------------------------------------


@pytest.fixture()
def short_scenario(tmp_path: Path) -> Path:
    path = tmp_path / "tune-short.toml"
    path.write_text(SHORT_SCENARIO)
    return path


def _tune(capsys, scenario: Path, out: Path, *extra: str) -> tuple[int, str, str]:
    rc = main(["tune", "--controller", "cdrc", "--scenario", str(scenario), "--trials", "3", "--seeds", "1,2",
               "--out", str(out), *extra])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_a_tiny_tune_writes_a_preset_file_that_sim_flies(capsys, short_scenario, tmp_path):
    out = tmp_path / "tuned-cdrc.toml"
    rc, stdout, stderr = _tune(capsys, short_scenario, out)
    assert rc == 0, stderr
    assert "trial   3/3" in stderr and f"wrote {out}" in stdout
    preset = load_preset_file(out)
    assert set(preset.values) == {"CDRC_K1", "CDRC_K2", "CDRC_ZETA", "CDRC_D"}
    assert preset.header.startswith("Tuned gains of cdrc on tune-short")
    assert f"made by: sitl tune --controller cdrc --scenario {short_scenario} --trials 3 --seeds 1,2 " \
           f"--tune-seed 0 --out {out}" in preset.header
    assert "chatter" in preset.header and "+3 ms attitude latency, inertia x0.8" in preset.header
    # the same command gives the same file but for its date line
    again = tmp_path / "again.toml"
    assert _tune(capsys, short_scenario, again)[0] == 0
    strip = re.compile(r"(?m)^# date:.*$|--out \S+")
    assert strip.sub("", again.read_text()) == strip.sub("", out.read_text())

    # the file's gains, flown by sitl sim at seed 1, give the figure the tuner measured for seed 1
    rc = main(["sim", "--scenario", str(short_scenario), "--controller", "cdrc", "--preset-file", str(out),
               "--seed", "1", "--no-log", "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    run = json.loads(captured.out)["runs"][0]
    worst = max(run["metrics"]["max_abs_error_true_deg"].values())
    per_seed = re.search(r"per seed: ([0-9.]+), ([0-9.]+)\)", preset.header)
    assert per_seed is not None
    assert worst == pytest.approx(float(per_seed.group(1)), abs=5e-4)
    chatter = max(run["metrics"]["chatter_rms_rad_s2"].values())
    assert chatter <= CHATTER_BUDGET_RAD_S2


def test_no_feasible_trial_exits_1_and_writes_nothing(capsys, short_scenario, tmp_path):
    out = tmp_path / "never.toml"
    # 200 times the gyro noise: u_D chatters far over the budget whatever the gains
    rc, stdout, stderr = _tune(capsys, short_scenario, out, "--param", "SIM_GYRO_NOISE=1.0")
    assert rc == 1
    assert "no trial of 3 met the constraints" in stderr and "nothing written" in stderr
    assert not out.exists() and not list(tmp_path.glob("never*"))


@pytest.mark.parametrize(("extra", "message"), [
    (["--seed", "3"], "--seed does not apply to sitl tune"),
    (["--param", "CDRC_K2=5"], "CDRC_K2: set by the tuner"),
    (["--seeds", "1,x"], "--seeds '1,x'"),
    (["--trials", "0"], "--trials 0"),
    (["--duration-s", "10"], "--duration-s 10: give a time in (0, 3] s"),
])
def test_bad_input_is_one_line_and_exit_2(capsys, short_scenario, tmp_path, extra, message):
    out = tmp_path / "x.toml"
    args = ["tune", "--controller", "cdrc", "--scenario", str(short_scenario), "--out", str(out), *extra]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_an_unknown_controller_or_missing_folder_is_refused(capsys, short_scenario, tmp_path):
    assert main(["tune", "--controller", "lqr", "--scenario", str(short_scenario), "--out",
                 str(tmp_path / "x.toml")]) == 2
    assert "unknown controller 'lqr'" in capsys.readouterr().err
    assert main(["tune", "--controller", "cdrc", "--scenario", str(short_scenario), "--out",
                 str(tmp_path / "nope" / "x.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err


# ---- the committed presets ---------------------------------------------------------------------------


@pytest.mark.parametrize("controller", ["pid", "cdrc"])
def test_the_builtin_tuned_preset_equals_the_committed_file(controller):
    preset = load_preset_file(REPO / "presets" / f"tuned-{controller}.toml")
    assert preset.header.startswith(f"Tuned gains of {controller} on paper-2")
    assert "made by: sitl tune" in preset.header
    rows = {s.name for s in param_specs() if s.group == controller and s.preset("tuned") is not None}
    assert rows == set(preset.values)
    for name, value in preset.values.items():
        assert spec(name).preset("tuned") == value, name


def test_the_rdcdrc_file_sets_only_rdcdrc_rows():
    preset = load_preset_file(REPO / "presets" / "tuned-rdcdrc.toml")
    assert "made by: sitl tune --controller rdcdrc --scenario paper-2" in preset.header
    assert {spec(n).group for n in preset.values} == {"rdcdrc"}


@pytest.mark.parametrize("controller", ["pid", "cdrc", "rdcdrc"])
def test_the_hard_plant_files_were_tuned_on_the_hard_plant(controller):
    preset = load_preset_file(REPO / "presets" / f"tuned-hard-{controller}.toml")
    hard = load_preset_file(REPO / "presets" / "hard-plant.toml").values
    assert f"--preset-file presets/hard-plant.toml --out presets/tuned-hard-{controller}.toml" in preset.header
    base = next(line for line in preset.header.splitlines() if line.startswith("base overrides"))
    for name, value in hard.items():
        if value != spec(name).default:
            assert f"{name}={value:g}" in base, name
    assert {spec(n).group for n in preset.values} == {controller}


def test_the_fair_tuned_preset_is_the_union_of_the_three_tuned_files():
    """presets/tuned-fair.toml (the studies' second preset) cannot drift from `sitl tune`'s outputs."""
    from protocol.presets import load_preset_file

    repo = Path(__file__).resolve().parents[1] / "presets"
    union: dict[str, float] = {}
    for c in ("pid", "cdrc", "rdcdrc"):
        union.update(load_preset_file(repo / f"tuned-{c}.toml").values)
    assert load_preset_file(repo / "tuned-fair.toml").values == union
