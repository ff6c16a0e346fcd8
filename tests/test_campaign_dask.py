"""`sitl campaign --scheduler`: a real Dask cluster (a `dask scheduler` and a `dask worker`,
separate processes on 127.0.0.1) gives the same runs.csv, byte for byte, as local processes."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from waits import wait_for

DASK = Path(sys.executable).parent / "dask"
SHORT = ('name = "short"\nduration_s = 2.0\n[[setpoint]]\naxis = "pitch"\nkind = "step"\nstart_s = 0.5\n'
         'value_deg = 5.0\n[[event]]\nat_s = 1.0\nkind = "load"\nmass_kg = 0.1\ny_m = 0.1\nduration_s = 0.5\n')
CAMPAIGN = '''scenario = "short.toml"
controllers = ["pid", "rdcdrc"]
presets = ["paper", "tuned"]
seeds = {first = 1, count = 2}
[params]
SIM_GYRO_LAT = 1
[vary]
SIM_MOTOR_TAU = {min = 0.02, max = 0.05}
[sample]
method = "sobol"
n = 2
seed = 5
'''


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=20)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory) -> Iterator[str]:
    """A scheduler and one single-threaded worker, started as the README says; its address."""
    d = tmp_path_factory.mktemp("dask")
    sched_file = d / "scheduler.json"
    procs: list[subprocess.Popen[bytes]] = []
    logs = [open(d / "scheduler.log", "wb"), open(d / "worker.log", "wb")]
    try:
        procs.append(subprocess.Popen(
            [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(sched_file)], cwd=d, stdout=subprocess.DEVNULL,
            stderr=logs[0]))
        def written() -> str | None:
            """The scheduler's address once its file reads as whole JSON (None before)."""
            assert procs[0].poll() is None, (d / "scheduler.log").read_text()
            try:
                return str(json.loads(sched_file.read_text())["address"])
            except (FileNotFoundError, ValueError, KeyError):
                return None

        address = wait_for("the scheduler file", written, 60, poll_s=0.2)  # only a hang fails this
        procs.append(subprocess.Popen(
            [str(DASK), "worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
             "--host", "127.0.0.1"], cwd=d, stdout=subprocess.DEVNULL, stderr=logs[1]))
        from distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(1, timeout=60)
        yield address
    finally:
        for p in reversed(procs):
            _stop(p)
        for f in logs:
            f.close()


def test_the_cluster_gives_the_same_runs_csv_as_local_processes(cluster, tmp_path):
    (tmp_path / "short.toml").write_text(SHORT)
    (tmp_path / "c.toml").write_text(CAMPAIGN)

    def campaign(*extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "sitl", "campaign", "c.toml", *extra], cwd=tmp_path,
                              capture_output=True, text=True, timeout=180)

    local = campaign("--out", "local", "--workers", "2")
    assert local.returncode == 0, local.stderr
    dask = campaign("--out", "dask", "--scheduler", cluster)
    assert dask.returncode == 0, dask.stderr
    assert f"on the Dask cluster at {cluster}" in dask.stderr
    a = (tmp_path / "local" / "runs.csv").read_bytes()
    b = (tmp_path / "dask" / "runs.csv").read_bytes()
    assert a.count(b"\n") == 1 + 2 * 2 * 2 * 2
    assert a == b
    assert (tmp_path / "dask" / "summary.md").read_text().count("| pid | paper | 4 |") >= 1


def test_workers_does_not_apply_with_a_scheduler(cluster, tmp_path):
    (tmp_path / "short.toml").write_text(SHORT)
    (tmp_path / "c.toml").write_text(CAMPAIGN)
    proc = subprocess.run([sys.executable, "-m", "sitl", "campaign", "c.toml", "--out", "o", "--workers", "2",
                           "--scheduler", cluster], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("sitl: error: --workers does not apply with --scheduler: "
                                   "the cluster's workers fly the runs")
