"""`sitl sim`: the offline runner's command line, its onboard log and its refusals."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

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
        for schema, channel, message in reader.iter_messages(topics=["/fc/control", "/fc/truth"]):
            rec = orjson.loads(message.data)
            want = CONTROL_SCHEMA if channel.topic == "/fc/control" else TRUTH_SCHEMA
            assert set(want["required"]) <= set(rec), channel.topic
            assert message.log_time == rec["t_ns"] == message.publish_time
            counts[channel.topic] += 1
    assert counts == {"/fc/control": 3000, "/fc/truth": 3000}


def test_same_seed_gives_identical_onboard_logs(tmp_path):
    outs = []
    for k in range(2):
        proc = run_sitl("sim", "--scenario", "paper-3", "--controller", "pid", "--seed", "5",
                        "--param", "SIM_GYRO_NOISE=0.01", "--log-dir", str(tmp_path / f"l{k}"), cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        (log,) = (tmp_path / f"l{k}").glob("*.mcap")
        outs.append(log.read_bytes())
    # the metadata holds no wall-clock time, so the files are equal byte for byte
    assert outs[0] == outs[1]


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
