"""`sitl campaign`: the file's parsing and refusals, the expansion into runs, rows equal to
single `sitl sim --json` runs, divergence recorded, the same runs.csv on 1 and 2 workers,
Ctrl-C keeping the finished rows, and summary figures against hand-computed ones."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from waits import wait_until

from protocol.results import AxisValues, FlightMetrics
from sitl.studies.campaign.spec import CampaignSpecError, RunSpec, expand_runs, parse_spec, sampled_points

SHORT = ('name = "short"\nduration_s = 2.0\n[[setpoint]]\naxis = "roll"\nkind = "step"\nstart_s = 0.5\n'
         'value_deg = 10.0\n')
CTRLS = ("pid", "cdrc", "rdcdrc")


def run_sitl(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sitl", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def parse(text: str, source: str = "campaign.toml"):
    return parse_spec(text, source, controller_names=CTRLS, base_dir=Path("/nowhere"))


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --- the file and its expansion -------------------------------------------------------------

GRID = '''scenario = "paper-2"
controllers = ["pid", "rdcdrc"]
presets = ["paper", "tuned"]
seeds = {first = 3, count = 4}
[vary]
SIM_J_SCALE = [1.0, 1.1, 1.2]
SIM_MOTOR_TAU = {min = 0.02, max = 0.06}
SIM_GYRO_NOISE = [0.003, 0.008]
[sample]
method = "sobol"
n = 5
seed = 7
'''


def test_grid_crossing_count_order_and_seed_range():
    spec = parse(GRID)
    assert spec.seeds == (3, 4, 5, 6)
    assert spec.varied_names == ("SIM_J_SCALE", "SIM_MOTOR_TAU", "SIM_GYRO_NOISE")
    assert spec.n_points == 3 * 2 * 5
    runs = expand_runs(spec)
    assert len(runs) == spec.n_runs == 2 * 2 * 4 * 3 * 2 * 5 == 480
    assert [r.run for r in runs] == list(range(480))
    # controller outermost, then preset, seed, grid (first list outermost), sampled points
    assert (runs[0].controller, runs[0].preset, runs[0].seed) == ("pid", "paper", 3)
    assert runs[240].controller == "rdcdrc" and runs[120].preset == "tuned" and runs[30].seed == 4
    assert [dict(r.varied)["SIM_J_SCALE"] for r in runs[:30:10]] == [1.0, 1.1, 1.2]
    assert [dict(r.varied)["SIM_GYRO_NOISE"] for r in runs[:10:5]] == [0.003, 0.008]
    taus = [dict(r.varied)["SIM_MOTOR_TAU"] for r in runs[:5]]
    assert len(set(taus)) == 5 and all(0.02 <= t <= 0.06 for t in taus)
    assert [dict(r.varied)["SIM_MOTOR_TAU"] for r in runs[5:10]] == taus  # the same points in every cell
    assert [n for n, _ in runs[0].varied] == list(spec.varied_names)
    # two controllers' runs of one case share preset, seed and varied values
    assert runs[7].pairing_key == runs[247].pairing_key and runs[7].controller != runs[247].controller


def test_sobol_points_repeat_from_the_sample_seed_and_change_with_it():
    a = sampled_points(parse(GRID))
    b = sampled_points(parse(GRID))
    c = sampled_points(parse(GRID.replace("seed = 7", "seed = 8")))
    assert a == b
    assert a != c
    assert len(a) == 5 and all(len(p) == 1 for p in a)


def test_grid_and_random_sampling_by_hand():
    text = '''scenario = "paper-2"
controllers = ["pid"]
seeds = [1]
[vary]
SIM_MOTOR_TAU = {min = 0.02, max = 0.06}
SIM_ATT_LAT = {min = 0, max = 4}
[sample]
method = "grid"
n = 3
'''
    pts = sampled_points(parse(text))
    assert pts == [(0.02, 0.0), (0.02, 2.0), (0.02, 4.0), (0.04, 0.0), (0.04, 2.0), (0.04, 4.0),
                   (0.06, 0.0), (0.06, 2.0), (0.06, 4.0)]
    rnd = sampled_points(parse(text.replace('"grid"', '"random"').replace("n = 3", "n = 4\nseed = 11")))
    u = np.random.default_rng(11).random((4, 2))
    assert [p[0] for p in rnd] == [0.02 + x * 0.04 for x in u[:, 0]]
    assert [p[1] for p in rnd] == [float(round(x * 4)) for x in u[:, 1]]  # an integer parameter: rounded


@pytest.mark.parametrize("text, message", [
    (GRID.replace("SIM_J_SCALE = [1.0, 1.1, 1.2]", "SIM_J_SCALE = [1.0, 3.0]"),
     "campaign.toml:6: [vary] SIM_J_SCALE: 3 is out of range; valid range [0.5, 2]"),
    (GRID.replace("controllers =", "controlers ="),
     "campaign.toml:2: controlers: unknown key of a campaign file; did you mean 'controllers'?"),
    (GRID.replace("SIM_GYRO_NOISE =", "SIM_GYRO_NOIZE ="),
     "campaign.toml:8: [vary] SIM_GYRO_NOIZE: unknown parameter; did you mean 'SIM_GYRO_NOISE'?"),
    (GRID.replace('"rdcdrc"]', '"lqr"]'), "campaign.toml:2: controllers: unknown controller 'lqr'"),
    (GRID.replace("count = 4", "count = 0"), "campaign.toml:4: seeds.count: count 0 must be at least 1"),
    (GRID.replace("first = 3", "frist = 3"), "campaign.toml:4: seeds: unknown field 'frist'; did you mean 'first'?"),
    (GRID.replace("{min = 0.02, max = 0.06}", "{min = 0.06, max = 0.02}"),
     "campaign.toml:7: [vary] SIM_MOTOR_TAU: min (0.06) must be below max (0.02)"),
    (GRID.replace("{min = 0.02, max = 0.06}", "{min = 0.02, mx = 0.06}"),
     "campaign.toml:7: [vary] SIM_MOTOR_TAU: unknown field 'mx' of a range; did you mean 'max'?"),
    (GRID.replace('method = "sobol"', 'method = "halton"'),
     "campaign.toml:10: [sample] method: 'halton'; valid: grid, random, sobol"),
    (GRID.replace("n = 5", "points = 5"), "campaign.toml:11: [sample] points: unknown field of [sample]"),
    (GRID.split("[sample]")[0], "campaign.toml:5: [vary]: has ranges {min, max}: add [sample]"),
    (GRID.replace("SIM_GYRO_NOISE", "SIM_SEED"), "campaign.toml:8: [vary] SIM_SEED: set by the campaign itself"),
    (GRID.replace('presets = ["paper", "tuned"]', 'presets = ["fast"]'),
     "campaign.toml:3: presets: unknown preset 'fast'"),
    ("scenario = 2\ncontrollers = [\"pid\"]\nseeds = [1]\n", "campaign.toml:1: scenario: 2 is not a scenario"),
    ('scenario = "paper-2"\nseeds = [1]\n', "campaign.toml: controllers: missing"),
    (GRID.replace("n = 5", "n = 100000"), "campaign.toml:11: [sample] n: 9600000 runs is more than 1000000"),
    (GRID.replace("count = 4", "count = 100000"), "campaign.toml:4: seeds: 12000000 runs is more than 1000000"),
    ("scenario = [", "campaign.toml: not valid TOML"),
])
def test_malformed_files_are_refused_with_file_line_and_field(text, message):
    with pytest.raises(CampaignSpecError) as exc:
        parse(text)
    assert str(exc.value).startswith(message), str(exc.value)


def test_refusals_on_the_command_line_exit_2_in_one_line(tmp_path):
    (tmp_path / "campaign.toml").write_text(GRID.replace("[1.0, 1.1, 1.2]", "[1.0, 3.0]"))
    (tmp_path / "ok.toml").write_text('scenario = "paper-2"\ncontrollers = ["pid"]\nseeds = [1]\n')
    (tmp_path / "bad-scen.toml").write_text('scenario = "nope.toml"\ncontrollers = ["pid"]\nseeds = [1]\n')
    (tmp_path / "bad-preset.toml").write_text('scenario = "paper-2"\ncontrollers = ["pid"]\nseeds = [1]\n'
                                              'presets = ["missing.toml"]\n')
    cases = [
        (("campaign", "campaign.toml", "--out", "o"),
         "sitl: error: campaign.toml:6: [vary] SIM_J_SCALE: 3 is out of range; valid range [0.5, 2]"),
        (("campaign", "ok.toml", "--out", "o", "--seed", "3"), "--seed does not apply to a campaign"),
        (("campaign", "ok.toml", "--out", "o", "--baselines", "tuned"), "--baselines does not apply"),
        (("campaign", "ok.toml", "--out", "o", "--param", "SIM_SEED=3"), "--param SIM_SEED: set by the campaign"),
        (("campaign", "bad-scen.toml", "--out", "o"), "sitl: error: bad-scen.toml:1: scenario: nope.toml"),
        (("campaign", "bad-preset.toml", "--out", "o"), "sitl: error: bad-preset.toml:4: presets: "),
        (("campaign", "nofile.toml", "--out", "o"), "sitl: error: nofile.toml: no such campaign file"),
    ]
    for args, message in cases:
        proc = run_sitl(*args, cwd=tmp_path)
        assert proc.returncode == 2, (args, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (args, proc.stderr)
        assert "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()


# --- flying ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """A small campaign flown by the real command line: 2 controllers x (tuned, a preset file) x
    2 seeds x 2 SIM_J_SCALE values, a fixed [params] value and a --param under every run."""
    d = tmp_path_factory.mktemp("campaign")
    (d / "short.toml").write_text(SHORT)
    (d / "gains.toml").write_text("# made by hand for a test\nMC_ROLLRATE_P = 30.0\nRD_K2 = 4.0\n")
    (d / "c.toml").write_text('scenario = "short.toml"\ncontrollers = ["pid", "rdcdrc"]\n'
                              'presets = ["tuned", "gains.toml"]\nseeds = [1, 2]\n'
                              '[params]\nSIM_ATT_LAT = 2\n[vary]\nSIM_J_SCALE = [0.9, 1.3]\n')
    proc = run_sitl("campaign", "c.toml", "--out", "out", "--workers", "2", "--param", "SIM_GYRO_NOISE=0.004",
                    cwd=d)
    return d, proc


def test_campaign_writes_rows_in_run_order_with_the_contract_columns(flown):
    d, proc = flown
    assert proc.returncode == 0, proc.stderr
    rows = read_csv(d / "out" / "runs.csv")
    assert len(rows) == 2 * 2 * 2 * 2
    header = list(rows[0])
    assert header[:5] == ["run", "controller", "preset", "seed", "SIM_J_SCALE"]
    assert header[5:8] == ["max_abs_error_deg_roll", "max_abs_error_deg_pitch", "max_abs_error_deg_yaw"]
    assert "max_abs_error_true_deg_pitch" in header and header[-2:] == ["diverged", "failed"]
    assert [r["run"] for r in rows] == [str(i) for i in range(16)]
    assert [r["preset"] for r in rows[:8]] == ["tuned"] * 4 + ["gains.toml"] * 4
    assert {r["diverged"] for r in rows} == {"0"} and {r["failed"] for r in rows} == {""}
    assert rows[0]["settling_s_roll"] != "" and rows[0]["settling_s_pitch"] == ""  # no step on pitch
    summary = (d / "out" / "summary.md").read_text()
    assert "Partial" not in summary and "| pid | tuned | 4 | 0 | 0.0 % |" in summary
    for png in ("max_error_true.png", "chatter.png", "effort.png"):
        assert (d / "out" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rows_equal_single_sitl_sim_runs(flown):
    """Any row re-run alone with `sitl sim --json` and its parameters gives the same metrics (1e-9)."""
    from sitl.studies.campaign.cli import load_campaign, sim_command

    d, _ = flown
    rows = read_csv(d / "out" / "runs.csv")
    old = Path.cwd()
    os.chdir(d)
    try:
        campaign = load_campaign("c.toml", param=["SIM_GYRO_NOISE=0.004"])
    finally:
        os.chdir(old)
    for k in (3, 13):  # pid / tuned / seed 2 / J 1.3, and rdcdrc / the preset file / seed 1 / J 0.9
        cmd = sim_command(campaign, campaign.runs[k])
        assert cmd[:2] == ["sitl", "sim"] and "SIM_ATT_LAT=2.0" in " ".join(cmd)
        proc = run_sitl(*cmd[1:], cwd=d)
        assert proc.returncode == 0, proc.stderr
        run = json.loads(proc.stdout)["runs"][0]
        assert (run["controller"], run["seed"]) == (rows[k]["controller"], int(rows[k]["seed"]))
        compared = 0
        for metric, axes in run["metrics"].items():
            for axis, value in axes.items():
                cell = rows[k][f"{metric}_{axis}"]
                if value is None:
                    assert cell in ("", "nan")
                    continue
                assert abs(float(cell) - value) <= 1e-9, (k, metric, axis)
                compared += 1
        assert compared == 7 * 3 + 2  # seven metrics on three axes, settling and overshoot on roll
        # the varied value mattered: the row beside it (other SIM_J_SCALE) has other figures
        other = k - 1 if k % 2 else k + 1
        assert rows[other]["max_abs_error_true_deg_roll"] != rows[k]["max_abs_error_true_deg_roll"]


def test_a_diverging_configuration_is_a_row_with_diverged_1(tmp_path):
    (tmp_path / "short.toml").write_text(SHORT)
    (tmp_path / "c.toml").write_text('scenario = "short.toml"\ncontrollers = ["rdcdrc"]\nseeds = [1]\n'
                                     '[vary]\nRD_K3 = [2.0, 100.0]\n')
    proc = run_sitl("campaign", "c.toml", "--out", "out", "--workers", "1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = read_csv(tmp_path / "out" / "runs.csv")
    assert [(r["RD_K3"], r["diverged"]) for r in rows] == [("2.0", "0"), ("100.0", "1")]
    assert float(rows[1]["max_abs_error_true_deg_roll"]) > 60.0  # the metrics it has are kept
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "| rdcdrc | paper | 2 | 1 | 50.0 % |" in summary


def test_diverged_by_hand():
    from sitl.studies.campaign.runner import diverged

    level = np.zeros((5, 3))
    assert not diverged(level, level)
    tilt = level.copy()
    tilt[3, 1] = math.radians(59.9)
    assert not diverged(tilt)
    tilt[3, 1] = math.radians(60.1)
    assert diverged(tilt)
    assert diverged(level, np.array([[0.0, math.nan, 0.0]]))
    assert diverged(np.array([[0.0, math.inf, 0.0]]))


def test_one_and_two_workers_give_the_same_bytes():
    from protocol.scenario import parse_scenario
    from sitl.studies.campaign.execute import RowSink, run_local

    scenario = parse_scenario(SHORT, source="short.toml")
    spec = parse('scenario = "x"\ncontrollers = ["pid", "cdrc"]\nseeds = [4, 5]\n[vary]\n'
                 'SIM_J_SCALE = {min = 0.9, max = 1.3}\n[sample]\nmethod = "random"\nn = 2\nseed = 3\n')
    runs = expand_runs(spec)
    out = []
    for workers in (1, 2):
        buf = io.StringIO()
        sink = RowSink(buf, spec.varied_names, runs)
        outcome = run_local(runs, scenario, {"SIM_ATT_LAT": 1.0}, workers, sink.add)
        sink.close()
        assert (outcome.done, outcome.interrupted) == (8, False)
        out.append(buf.getvalue())
    assert out[0] == out[1]
    assert out[0].count("\n") == 9


def _row(run: int, ctrl: str, err: float | None, seed: int = 1, div: bool = False):
    from sitl.studies.campaign.runner import RunRow

    spec = RunSpec(run, ctrl, "paper", seed, (("SIM_J_SCALE", 1.0),))
    if err is None:
        return RunRow(spec, None, True, False)
    m = FlightMetrics({"max_abs_error_true_deg": AxisValues(err, err / 2, 0.1),
                       "chatter_rms_rad_s2": AxisValues(1.0, 2.0, 3.0)}, 10)
    return RunRow(spec, m, div)


def test_row_sink_writes_in_run_order_whatever_order_rows_come():
    from sitl.studies.campaign.execute import RowSink

    rows = [_row(i, "pid", float(i), seed=i) for i in range(4)]
    buf = io.StringIO()
    sink = RowSink(buf, ["SIM_J_SCALE"], [r.run for r in rows])
    sink.add([rows[2]])
    sink.add([rows[3]])
    assert buf.getvalue().count("\n") == 1  # only the header: row 0 not in yet
    sink.add([rows[0]])
    assert [line.split(",")[0] for line in buf.getvalue().splitlines()] == ["run", "0"]
    sink.close()  # interrupted: row 1 never came; the rows beyond the gap are kept, in order
    assert [line.split(",")[0] for line in buf.getvalue().splitlines()] == ["run", "0", "2", "3"]


def test_summary_figures_by_hand():
    from sitl.studies.campaign.summary import ordering_share, pair_shares, stats, summary_markdown

    # three cases (seeds 1-3): errors (pid, cdrc, rdcdrc)
    errs = {1: (5.0, 3.0, 1.0), 2: (2.0, 3.0, 4.0), 3: (6.0, None, 1.0)}
    rows = []
    for seed, es in errs.items():
        for ctrl, e in zip(("pid", "cdrc", "rdcdrc"), es):
            rows.append(_row(len(rows), ctrl, e, seed=seed))
    shares = {(s.a, s.b): s for s in pair_shares(rows, ["pid", "cdrc", "rdcdrc"])}
    pc = shares[("pid", "cdrc")]
    assert (pc.pairs, pc.a_better, pc.b_better) == (3, 2, 1)  # cdrc not flown in case 3: it loses
    pr = shares[("pid", "rdcdrc")]
    assert (pr.pairs, pr.a_better, pr.b_better, pr.ties) == (3, 1, 2, 0)
    assert ordering_share(rows, None) == {"paper": (1, 3)}
    assert ordering_share(rows, "pitch") == {"paper": (1, 3)}
    s = stats([1.0, 2.0, 3.0, 4.0, math.nan])
    assert (s.n, s.median, s.worst) == (4, 2.5, 4.0) and abs(s.p90 - 3.7) < 1e-12
    text = summary_markdown(rows, title="t", total_runs=12, interrupted=True, controllers=["pid", "cdrc", "rdcdrc"],
                            facts={}, figures=[])
    assert "**Partial: 9 of 12 runs finished (interrupted).**" in text
    assert "| paper | pid | cdrc | 3 | 66.7 % | 33.3 % | 0.0 % |" in text
    # chatter, worst axis = 3.0 in every flown run
    assert "| pid | paper | 3 | 3 | 3 | 3 |" in text


def test_progress_says_a_line_every_10_percent_off_a_terminal():
    from sitl.studies.campaign.execute import Progress

    t = [100.0]
    buf = io.StringIO()
    with Progress(20, stream=buf, clock=lambda: t[0], tty=False) as p:
        for _ in range(20):
            t[0] += 3.0
            p.add([_row(0, "pid", 1.0)])
    lines = buf.getvalue().splitlines()
    assert len(lines) == 10
    assert lines[0] == "campaign: 2/20 runs (10 %), 0 diverged, 0:00:06 elapsed, ETA 0:00:54"
    assert lines[-1] == "campaign: 20/20 runs (100 %), 0 diverged, 0:01:00 elapsed, ETA 0:00:00"


def test_ctrl_c_keeps_the_finished_rows_and_says_partial(tmp_path):
    (tmp_path / "short.toml").write_text(SHORT)
    (tmp_path / "c.toml").write_text('scenario = "short.toml"\ncontrollers = ["pid"]\n'
                                     'seeds = {first = 1, count = 200}\n')
    proc = subprocess.Popen([sys.executable, "-m", "sitl", "campaign", "c.toml", "--out", "out", "--workers", "1"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    csv_path = tmp_path / "out" / "runs.csv"
    # only a hang fails this (were the rows late, the partial count below would say so)
    wait_until(lambda: csv_path.exists() and csv_path.read_text().count("\n") >= 3, 90, poll_s=0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 130, err
    rows = read_csv(csv_path)
    assert 2 <= len(rows) < 200
    assert [int(r["run"]) for r in rows] == list(range(len(rows)))  # one worker: no gap
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert f"**Partial: {len(rows)} of 200 runs finished (interrupted).**" in summary
    assert "INTERRUPTED" in err and "Traceback" not in err


def test_the_shipped_studies_have_256_runs_per_controller():
    from sitl.studies.campaign.cli import load_campaign

    root = Path(__file__).resolve().parent.parent
    default = load_campaign(str(root / "campaigns" / "study-default.toml"))
    hard = load_campaign(str(root / "campaigns" / "study-hard.toml"))
    fair = "../presets/tuned-fair.toml"
    for c in (default, hard):
        assert len(c.runs) == 768
        per = {(r.controller, r.preset) for r in c.runs}
        assert per == {(k, p) for k in ("pid", "cdrc", "rdcdrc") for p in ("paper", fair)}
        assert sum(1 for r in c.runs if (r.controller, r.preset) == ("cdrc", fair)) == 128
        assert sum(1 for r in c.runs if r.controller == "rdcdrc") == 256
    assert [r.varied for r in default.runs] == [r.varied for r in hard.runs]
    assert dict(default.base_params) == {}
    # the hard study = the default one with the hard-plant preset file under every run
    from protocol.presets import load_preset_file

    hard_values = load_preset_file(root / "presets" / "hard-plant.toml").values
    assert dict(hard.base_params) == hard_values
    again = load_campaign(str(root / "campaigns" / "study-default.toml"),
                          preset_file=str(root / "presets" / "hard-plant.toml"))
    assert dict(again.base_params) == hard_values


def test_progress_bar_on_a_terminal_runs_to_the_end():
    from sitl.studies.campaign.execute import Progress

    buf = io.StringIO()
    with Progress(3, stream=buf, tty=True) as p:
        for _ in range(3):
            p.add([_row(0, "pid", 1.0)])
    assert "3/3" in buf.getvalue()


# --- refused events: failed rows, never normal ones ----------------------------------------------

def test_a_scenario_event_beyond_the_vehicles_limits_is_refused_before_anything_flies(tmp_path):
    (tmp_path / "s.toml").write_text(SHORT + '[[event]]\nat_s = 1.0\nkind = "load"\nmass_kg = 20.0\n')
    (tmp_path / "c.toml").write_text('scenario = "s.toml"\ncontrollers = ["pid"]\nseeds = [1]\n')
    proc = run_sitl("campaign", "c.toml", "--out", "out", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "sitl: error: c.toml:1: scenario: s.toml:11: field 'mass_kg': 20 is out of range; the vehicle takes [0, 10]"]
    assert not (tmp_path / "out").exists()


def test_a_run_whose_event_the_vehicle_refused_is_a_failed_row_and_summary_says_so():
    """A scenario built in code skips the file check: the vehicle refuses its 20 kg load in flight,
    and the row is failed (the reason in runs.csv's last column), not a normal one."""
    from protocol.scenario import LoadEvent, Scenario, StepSegment
    from sitl.studies.campaign.runner import csv_header, run_one
    from sitl.studies.campaign.summary import summary_markdown

    scenario = Scenario("heavy", "", 1.0, (StepSegment(1, 0.2, 1.0, math.radians(5.0)),),
                        (LoadEvent(0.5, mass_kg=20.0, x_m=0.1),))
    row = run_one(RunSpec(0, "pid", "paper", 1), scenario, {})
    assert row.metrics is not None  # it flew: only the load is missing
    assert row.failed.startswith("the vehicle refused an event: load refused: mass 20 kg must be in [0, 10]")
    assert row.cells()[-1] == row.failed and len(row.cells()) == len(csv_header(()))
    ok = run_one(RunSpec(1, "pid", "paper", 1), Scenario("light", "", 1.0, scenario.segments,
                                                         (LoadEvent(0.5, mass_kg=0.2, x_m=0.1),)), {})
    assert ok.failed == "" and ok.cells()[-1] == ""
    text = summary_markdown([row, ok], title="t", total_runs=2, interrupted=False, controllers=["pid"],
                            facts={}, figures=[])
    assert "**1 of 2 runs failed**" in text and "failed: 1" in text
    assert "| 0 | pid | paper | 1 | the vehicle refused an event: load refused: mass 20 kg" in text


def test_a_row_reads_back_bit_for_bit():
    from sitl.studies.campaign.runner import row_from_cells

    for row in (_row(3, "pid", 1.0 / 3.0), _row(4, "pid", None)):
        again = row_from_cells(row.run, row.cells())
        assert again.cells() == row.cells()
    with pytest.raises(ValueError):
        row_from_cells(RunSpec(3, "cdrc", "paper", 1, (("SIM_J_SCALE", 1.0),)), _row(3, "pid", 1.0).cells())


def test_progress_after_a_resume_counts_from_the_rows_kept():
    from sitl.studies.campaign.execute import Progress

    t = [0.0]
    buf = io.StringIO()
    with Progress(10, stream=buf, clock=lambda: t[0], tty=False, already=4) as p:
        t[0] = 2.0
        p.add([_row(4, "pid", 1.0)])
        t[0] = 4.0
        p.add([_row(5, "pid", 1.0)])
    lines = buf.getvalue().splitlines()
    assert lines == ["campaign: 5/10 runs (50 %), 0 diverged, 0:00:02 elapsed, ETA 0:00:10",
                     "campaign: 6/10 runs (60 %), 0 diverged, 0:00:04 elapsed, ETA 0:00:08"]
