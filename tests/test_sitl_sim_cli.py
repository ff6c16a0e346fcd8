"""`sitl sim`: the offline runner's command line, its onboard log and its refusals."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from offline_runs import scenario_text
from waits import wait_until

from protocol.logschema import CONTROL_SCHEMA, TRUTH_SCHEMA


def run_sitl(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sitl", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=120)


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    scen = d / "short.toml"
    scen.write_text('name = "short"\nduration_s = 3.0\n[[event]]\nat_s = 1.0\nkind = "load"\nmass_kg = 0.1\n'
                    'y_m = 0.1\nduration_s = 1.0\n[[setpoint]]\naxis = "yaw"\nkind = "step"\nstart_s = 0.5\n'
                    'end_s = 3.0\nvalue_deg = 5.0\n')
    proc = run_sitl("sim", "--scenario", str(scen), "--controller", "rdcdrc", "--log-dir", str(d / "logs"), cwd=d)
    return d, proc


def test_sim_prints_errors_and_writes_a_readable_onboard_log(sim_run):
    d, proc = sim_run
    assert proc.returncode == 0, proc.stderr
    assert "roll" in proc.stdout and "max |e|" in proc.stdout
    logs = sorted((d / "logs").glob("sitl-*.mcap"))
    assert len(logs) == 1
    import orjson

    counts = {"/fc/control": 0, "/fc/truth": 0}
    with open(logs[0], "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(topics=["/fc/control", "/fc/truth"]):
            rec = orjson.loads(message.data)
            want = CONTROL_SCHEMA if channel.topic == "/fc/control" else TRUTH_SCHEMA
            assert set(want["required"]) <= set(rec), channel.topic
            assert message.log_time == rec["t_ns"] == message.publish_time
            counts[channel.topic] += 1
    assert counts == {"/fc/control": 3000, "/fc/truth": 3000}


def test_same_seed_gives_identical_onboard_logs_one_at_a_time_or_side_by_side(tmp_path):
    """paper-3 cut to 20 s, the three controllers flown one after another (--workers 1) and side
    by side (--workers 3): the same JSON document and each controller's onboard log the same bytes
    (the metadata holds no wall-clock time), each log under its own name."""
    scen = tmp_path / "paper-3-cut.toml"
    scen.write_text(scenario_text("paper-3", 20.0))
    docs, logs = [], []
    for k, workers in enumerate(("1", "3")):
        proc = run_sitl("sim", "--scenario", str(scen), "--compare", "--workers", workers, "--seed", "5", "--json",
                        "--param", "SIM_GYRO_NOISE=0.01", "--log-dir", str(tmp_path / f"l{k}"), cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        docs.append(proc.stdout)
        named = re.findall(r"^paper-3 / (\w+): .*\n(?:  .*\n)*?  onboard log: (\S+)$", proc.stderr, re.M)
        assert [c for c, _ in named] == ["pid", "cdrc", "rdcdrc"], proc.stderr
        assert len({p for _, p in named}) == 3 and set(Path(p).name for _, p in named) == \
            {p.name for p in (tmp_path / f"l{k}").glob("*.mcap")}
        logs.append([Path(p).read_bytes() for _, p in named])
    assert docs[0] == docs[1]
    assert logs[0] == logs[1]
    assert len(set(logs[0])) == 3  # three different flights


def test_workers_below_one_is_refused_in_one_line(tmp_path):
    proc = run_sitl("sim", "--scenario", "paper-2", "--compare", "--workers", "0", "--no-log", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stderr.strip() == "sitl sim: error: --workers 0: give at least 1"


@pytest.mark.parametrize("workers", ["1", "2"])
def test_ctrl_c_ends_a_compare_in_one_line_with_the_logs_closed(tmp_path, workers):
    import signal

    from logio.reader import read_metadata

    # paper-2 as shipped (60 s): its first chunk is out a second of vehicle time into a flight of sixty,
    # so Ctrl-C comes with most of the compare still to fly (about 6 s of wall time here) even when this
    # test is held off the CPU for a while; the flights in the air then land first (runtime.workers).
    # Cut to 20 s, the compare once ended before a loaded machine let this test send the signal.
    proc = subprocess.Popen([sys.executable, "-m", "sitl", "sim", "--scenario", "paper-2", "--compare",
                             "--workers", workers, "--log-dir", str(tmp_path / "logs")], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    logs = tmp_path / "logs"
    assert wait_until(lambda: list(logs.glob("*.mcap")), 60)
    sizes = {p: p.stat().st_size for p in logs.glob("*.mcap")}
    # in the air: a log has grown past what it held when it appeared (a chunk of flight is out)
    assert wait_until(lambda: any(p.stat().st_size > n for p, n in sizes.items()), 60)
    assert proc.poll() is None, "the compare ended before Ctrl-C: nothing left to interrupt"
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    last = err.strip().splitlines()[-1]
    assert last == "sitl sim: interrupted; the onboard logs written so far are closed and readable"
    assert "Traceback" not in err
    for log in (tmp_path / "logs").glob("*.mcap"):
        assert read_metadata(log)["controller"] in ("pid", "cdrc", "rdcdrc")  # closed: summary and footer written


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--scenario", "paper-9"], "unknown scenario 'paper-9'"),
        (["--scenario", "paper-2", "--controller", "lqr"], "unknown controller 'lqr'"),
        (["--scenario", "paper-2", "--param", "RD_K1=nan"], "RD_K1: nan is not finite; valid range (0, 100]"),
        (["--scenario", "paper-2", "--param", "RD_K2=inf"], "RD_K2: inf is not finite"),
        (["--scenario", "paper-2", "--param", "RD_ZETA=0"], "RD_ZETA: 0 is out of range; valid range (0, 1000]"),
        (["--scenario", "paper-2", "--param", "RD_DELTA=-0.3"], "RD_DELTA: -0.3 is out of range; valid range (0, 10]"),
        (["--scenario", "paper-2", "--param", "RD_D=0.5"], "RD_D: 0.5 is out of range; valid range [-1, 0]"),
        (["--scenario", "paper-2", "--param", "RD_D=-1.5"], "RD_D: -1.5 is out of range; valid range [-1, 0]"),
        (["--scenario", "paper-2", "--param", "NOPE=1"], "unknown parameter 'NOPE'"),
    ],
)
def test_bad_input_is_refused_with_exit_code_2(tmp_path, args, needle):
    proc = run_sitl("sim", "--no-log", *args, cwd=tmp_path)
    assert proc.returncode == 2
    assert needle in proc.stderr
    assert "Traceback" not in proc.stderr


# --- options anywhere, --json, the simulated duration ------------------------------------------

SHORT_STEP = ('name = "short-step"\nduration_s = 1.5\n[[setpoint]]\naxis = "roll"\nkind = "step"\nstart_s = 0.2\n'
              'end_s = 1.5\nvalue_deg = 5.0\n')


def _json_runs(proc: subprocess.CompletedProcess) -> list[dict]:
    import json

    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)["runs"]  # stdout is exactly one JSON document


def test_json_document_on_stdout_and_human_text_on_stderr(tmp_path):
    scen = tmp_path / "short-step.toml"
    scen.write_text(SHORT_STEP)
    proc = run_sitl("sim", "--scenario", str(scen), "--controller", "rdcdrc", "--no-log", "--json", cwd=tmp_path)
    (run,) = _json_runs(proc)
    assert (run["name"], run["scenario"], run["controller"], run["preset"], run["seed"], run["source"]) == \
        ("short-step-rdcdrc", "short-step", "rdcdrc", "paper", 1, "offline")
    assert run["armed_s"] == 1.5 and run["complete"] is True
    m = run["metrics"]
    for name in ("max_abs_error_deg", "rms_error_deg", "max_abs_error_true_deg", "rms_error_true_deg",
                 "effort_rms_rad_s2", "chatter_rms_rad_s2", "saturation_pct", "settling_s", "overshoot_pct"):
        assert set(m[name]) == {"roll", "pitch", "yaw"}, name
    assert m["max_abs_error_deg"]["roll"] >= 5.0 - 1e-9  # the step itself is an error of 5 deg at first
    assert m["settling_s"]["roll"] is not None and m["settling_s"]["pitch"] is None  # no step on pitch
    assert "1.5 s simulated" in proc.stderr and "max |e|" in proc.stderr


def test_the_simulated_duration_is_the_scenarios(sim_run):
    _, proc = sim_run
    assert "short / rdcdrc: 3 s simulated in " in proc.stdout


def test_options_mean_the_same_before_and_after_the_sub_command(tmp_path):
    scen = tmp_path / "short-step.toml"
    scen.write_text(SHORT_STEP)
    common = ["--scenario", str(scen), "--controller", "pid", "--json"]
    before = run_sitl("--seed", "7", "--param", "SIM_GYRO_NOISE=0.02", "--no-log", "sim", *common, cwd=tmp_path)
    after = run_sitl("sim", *common, "--no-log", "--seed", "7", "--param", "SIM_GYRO_NOISE=0.02", cwd=tmp_path)
    other = run_sitl("sim", *common, "--no-log", "--seed", "8", "--param", "SIM_GYRO_NOISE=0.02", cwd=tmp_path)
    (a,), (b,), (c,) = _json_runs(before), _json_runs(after), _json_runs(other)
    assert a["seed"] == b["seed"] == 7 and a["metrics"] == b["metrics"]
    assert c["metrics"] != a["metrics"]  # the seed was applied, not ignored
    tuned = run_sitl("--baselines", "tuned", "sim", *common, "--no-log", cwd=tmp_path)
    (t,) = _json_runs(tuned)
    assert t["preset"] == "tuned" and t["metrics"] != a["metrics"]


@pytest.mark.parametrize("args, needle", [
    (["sim", "--scenario", "paper-2", "--lockstep"], "--lockstep does not apply to 'sitl sim'"),
    (["--listen", "127.0.0.1:0", "sim", "--scenario", "paper-2"], "--listen does not apply to 'sitl sim'"),
    (["--scenario", "paper-2"], "--scenario does not apply to 'sitl'"),
    (["--json"], "--json does not apply to 'sitl'"),
    (["--workers", "2", "--lockstep"],
     "--workers does not apply to 'sitl'; it is an option of sitl sim and sitl campaign"),
])
def test_an_option_that_does_not_apply_is_refused_in_one_line(tmp_path, args, needle):
    proc = run_sitl(*args, cwd=tmp_path)
    assert proc.returncode == 2
    assert needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr


def test_a_misspelt_scenario_key_is_refused_with_file_line_and_field(tmp_path):
    scen = tmp_path / "typo.toml"
    scen.write_text('name = "typo"\nduration_s = 3.0\n[[event]]\nat_s = 1.0\nkind = "load"\nmass_kg = 0.1\n'
                    'duraton_s = 1.0\n')
    proc = run_sitl("sim", "--scenario", str(scen), "--no-log", cwd=tmp_path)
    assert proc.returncode == 2
    assert f"{scen}:7: field 'duraton_s': unknown field of a load event" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_an_event_beyond_the_vehicles_limits_is_refused_before_the_flight(tmp_path):
    """The vehicle would refuse a 50 kg load in flight (and fly on without it): the file check,
    reading the vehicle's own limit, refuses it first (docs/scenarios.md)."""
    scen = tmp_path / "heavy.toml"
    scen.write_text('name = "heavy"\nduration_s = 0.5\n[[event]]\nat_s = 0.1\nkind = "load"\nmass_kg = 50.0\n'
                    'y_m = 0.1\n')
    proc = run_sitl("sim", "--scenario", str(scen), "--no-log", "--json", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"sitl: error: {scen}:6: field 'mass_kg': 50 is out of range; the vehicle takes [0, 10]"]


def test_a_broken_plug_in_is_refused_in_one_line_not_a_traceback(tmp_path):
    """An installed entry point in rdcdrc.controllers whose module does not import: the registry is
    read inside the command's error handling (even for --help), so one line and exit 2."""
    dist = tmp_path / "site" / "broken_law-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-law\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[rdcdrc.controllers]\nbroken = no_such_module_here:SPEC\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path / "site"), os.environ.get("PYTHONPATH", "")]))
    for args in (["sim", "--scenario", "paper-2", "--no-log"], ["sim", "--help"]):
        proc = subprocess.run([sys.executable, "-m", "sitl", *args], cwd=tmp_path, capture_output=True, text=True,
                              timeout=120, env=env)
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "broken" in lines[0] and "no_such_module_here" in lines[0], proc.stderr
