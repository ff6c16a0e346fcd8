"""`sitl campaign` against faults of its own processes, through the real command line: a pool
worker killed mid-campaign, SIGTERM, Ctrl-C once and twice (to the process group, as a
terminal sends it), Ctrl-C at the start, --resume giving the bytes of one uninterrupted run,
a finished --out refused without --force, a --out that cannot be written (a file-size limit:
these tests run as root, for whom a read-only mode bit stops nothing), and the workers never
left behind (docs/campaigns.md, "Running")."""

from __future__ import annotations

import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from waits import wait_until

# a gust (which the batch stepper does not model) keeps every run on the one-run-at-a-time path, so
# runs are in the air when a signal comes (docs/batch.md, "What it models, what falls back")
SHORT = ('name = "short"\nduration_s = 2.0\n[[setpoint]]\naxis = "roll"\nkind = "step"\nstart_s = 0.5\n'
         'value_deg = 10.0\n[[event]]\nat_s = 1.0\nkind = "gust"\npeak1_N = 0.6\npeak2_N = 0.4\ndecay_s = 0.5\n')
N_RUNS = 16
CAMPAIGN = f'scenario = "short.toml"\ncontrollers = ["pid", "rdcdrc"]\nseeds = {{first = 1, count = {N_RUNS // 2}}}\n'
ROOT = Path(__file__).resolve().parent.parent
WAIT_S = 120.0  # only a hang fails a test: the machine is shared and loaded


def _setup(d: Path) -> Path:
    (d / "short.toml").write_text(SHORT)
    (d / "c.toml").write_text(CAMPAIGN)
    return d


def _start(d: Path, out: str, *extra: str, preexec: Callable[[], None] | None = None) -> subprocess.Popen[bytes]:
    """The campaign in a session of its own (so a Ctrl-C can go to its process group, as a
    terminal's does), stderr to a file the test reads as it goes."""
    err = open(d / f"{out}.err", "wb")
    try:
        return subprocess.Popen([sys.executable, "-m", "sitl", "campaign", "c.toml", "--out", out, "--workers", "2",
                                 *extra], cwd=d, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True,
                                preexec_fn=preexec, env={**os.environ, "PYTHONPATH": str(ROOT)})
    finally:
        err.close()


def _stderr(d: Path, out: str) -> str:
    return (d / f"{out}.err").read_text(errors="replace")


def _rows_in(path: Path) -> int:
    try:
        return max(0, path.read_text().count("\n") - 1)
    except FileNotFoundError:
        return 0


def _wait_for(cond: Callable[[], bool], what: str) -> None:
    if not wait_until(cond, WAIT_S, poll_s=0.05):
        raise AssertionError(f"timed out waiting for {what}")


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry.name))
    return out


def _alive_with(marker: str) -> list[int]:
    """Processes (not zombies) whose command line holds marker: a worker left behind has its
    parent's command line, the campaign's unique --out folder in it."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if marker in cmd and state != "Z":
            found.append(int(entry.name))
    return found


def _no_worker_left(marker: str) -> None:
    _wait_for(lambda: not _alive_with(marker), f"the workers of {marker} to be gone")


def _finish(proc: subprocess.Popen[bytes]) -> int:
    return proc.wait(timeout=WAIT_S)


def _body_rows(path: Path) -> list[str]:
    return path.read_text().splitlines()[1:]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One uninterrupted campaign: the runs.csv every faulted one is compared with."""
    d = _setup(tmp_path_factory.mktemp("ref"))
    proc = _start(d, "out")
    assert _finish(proc) == 0, _stderr(d, "out")
    assert _rows_in(d / "out" / "runs.csv") == N_RUNS
    return d / "out" / "runs.csv"


def test_a_killed_worker_is_replaced_and_its_runs_flown_again(tmp_path: Path, reference: Path) -> None:
    d = _setup(tmp_path)
    proc = _start(d, "killed")
    csv_path = d / "killed" / "runs.csv"
    _wait_for(lambda: _rows_in(csv_path) >= 1 and len(_children(proc.pid)) == 2, "the first row and two workers")
    victim = _children(proc.pid)[0]
    os.kill(victim, signal.SIGKILL)
    code = _finish(proc)
    err = _stderr(d, "killed")
    assert code == 0, err
    assert "a worker process died (killed by SIGKILL)" in err and "a new worker took its place" in err, err
    assert "Traceback" not in err
    # every run is there, the killed one's flown again: the same bytes as the uninterrupted campaign
    assert csv_path.read_bytes() == reference.read_bytes()
    summary = (d / "killed" / "summary.md").read_text()
    assert "Partial" not in summary and "failed: 0" in summary
    _no_worker_left(str(d / "killed"))


def test_sigterm_keeps_the_finished_rows_says_partial_and_leaves_no_worker(tmp_path: Path, reference: Path) -> None:
    d = _setup(tmp_path)
    proc = _start(d, "term")
    csv_path = d / "term" / "runs.csv"
    _wait_for(lambda: _rows_in(csv_path) >= 2 and len(_children(proc.pid)) == 2, "two rows")
    workers = _children(proc.pid)
    os.kill(proc.pid, signal.SIGTERM)
    code = _finish(proc)
    err = _stderr(d, "term")
    assert code == 143, err  # 128 + SIGTERM, as a shell reports a process it ended
    assert "Traceback" not in err
    assert [line for line in err.splitlines() if "SIGTERM: stopping now" in line] != []
    assert len([line for line in err.splitlines() if "SIGTERM" in line and "stopping" in line]) == 1, err
    rows = _body_rows(csv_path)
    assert 2 <= len(rows) < N_RUNS
    assert set(rows) <= set(_body_rows(reference))  # the rows kept are whole, finished rows
    summary = (d / "term" / "summary.md").read_text()
    assert f"**Partial: {len(rows)} of {N_RUNS} runs finished (SIGTERM).**" in summary
    for pid in workers:  # the workers it had are gone (not orphans of PID 1)
        _wait_for(lambda pid=pid: not Path(f"/proc/{pid}").exists()
                  or (Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"), "a worker's end")
    _no_worker_left(str(d / "term"))


def test_ctrl_c_once_lets_the_runs_in_the_air_land_then_resume_gives_the_full_bytes(tmp_path: Path,
                                                                                   reference: Path) -> None:
    d = _setup(tmp_path)
    proc = _start(d, "int1")
    csv_path = d / "int1" / "runs.csv"
    _wait_for(lambda: _rows_in(csv_path) >= 2, "two rows")
    os.killpg(proc.pid, signal.SIGINT)  # the whole group, as a terminal does: the workers ignore it
    _wait_for(lambda: "Ctrl-C: stopping once" in _stderr(d, "int1") or proc.poll() is not None, "the acknowledgement")
    code = _finish(proc)
    err = _stderr(d, "int1")
    assert code == 130, err
    assert "Traceback" not in err
    assert len([line for line in err.splitlines() if "Ctrl-C" in line]) == 1, err
    rows = _body_rows(csv_path)
    assert 2 <= len(rows) < N_RUNS and set(rows) <= set(_body_rows(reference))
    summary = (d / "int1" / "summary.md").read_text()
    assert f"**Partial: {len(rows)} of {N_RUNS} runs finished (interrupted).**" in summary
    _no_worker_left(str(d / "int1"))
    # a second run into it is refused; --resume flies only the rest and gives the full bytes
    again = subprocess.run([sys.executable, "-m", "sitl", "campaign", "c.toml", "--out", "int1"], cwd=d,
                           capture_output=True, text=True, timeout=WAIT_S)
    assert again.returncode == 2 and len(again.stderr.strip().splitlines()) == 1
    assert "--resume to continue it, --force" in again.stderr
    proc = _start(d, "int1", "--resume")
    code = _finish(proc)
    err = _stderr(d, "int1")
    assert code == 0, err
    assert f"{len(rows)} already in" in err and f"{N_RUNS - len(rows)} to fly" in err
    assert csv_path.read_bytes() == reference.read_bytes()
    assert "Partial" not in (d / "int1" / "summary.md").read_text()


def test_ctrl_c_twice_stops_at_once_without_a_traceback_or_a_worker_left(tmp_path: Path, reference: Path) -> None:
    d = _setup(tmp_path)
    proc = _start(d, "int2")
    csv_path = d / "int2" / "runs.csv"
    _wait_for(lambda: _rows_in(csv_path) >= 1, "a row")
    os.killpg(proc.pid, signal.SIGINT)
    _wait_for(lambda: "Ctrl-C: stopping once" in _stderr(d, "int2") or proc.poll() is not None, "the first answer")
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    code = _finish(proc)
    err = _stderr(d, "int2")
    assert code == 130, err
    assert "Traceback" not in err
    rows = _body_rows(csv_path)
    assert set(rows) <= set(_body_rows(reference))
    assert "Partial" in (d / "int2" / "summary.md").read_text() or len(rows) == N_RUNS
    _no_worker_left(str(d / "int2"))


@pytest.mark.parametrize("after_s", [0.3, 0.6, 1.0])  # from the first line of the program on
def test_ctrl_c_at_the_start_is_one_line_without_a_traceback(tmp_path: Path, after_s: float) -> None:
    d = _setup(tmp_path)
    proc = _start(d, "early")
    time.sleep(after_s)  # sleep-ok: when the signal comes is the parameter; nothing asserted on time
    os.killpg(proc.pid, signal.SIGINT)
    code = _finish(proc)
    err = _stderr(d, "early")
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert code in (130, -signal.SIGINT), err  # -2: before Python had set up its handler
    _no_worker_left(str(d / "early"))


def test_force_flies_a_finished_out_again(tmp_path: Path, reference: Path) -> None:
    d = _setup(tmp_path)
    shutil.copytree(reference.parent, d / "done")
    before = (d / "done" / "runs.csv").read_bytes()
    refused = subprocess.run([sys.executable, "-m", "sitl", "campaign", "c.toml", "--out", "done"], cwd=d,
                             capture_output=True, text=True, timeout=WAIT_S)
    assert refused.returncode == 2
    assert refused.stderr.strip().splitlines() == [
        "sitl: error: --out done: holds a finished campaign already (runs.csv, summary.md, campaign.key, "
        "max_error_true.png, chatter.png, effort.png); --resume to continue it, --force to fly it again from "
        "the start"]
    assert (d / "done" / "runs.csv").read_bytes() == before
    # another campaign's folder is not resumed
    (d / "c.toml").write_text(CAMPAIGN.replace('"pid", ', ""))
    other = subprocess.run([sys.executable, "-m", "sitl", "campaign", "c.toml", "--out", "done", "--resume"], cwd=d,
                           capture_output=True, text=True, timeout=WAIT_S)
    assert other.returncode == 2 and "was flown from another campaign" in other.stderr, other.stderr
    (d / "c.toml").write_text(CAMPAIGN)
    proc = _start(d, "done", "--force")
    assert _finish(proc) == 0, _stderr(d, "done")
    assert (d / "done" / "runs.csv").read_bytes() == reference.read_bytes()


def _run_limited(d: Path, out: str, n_bytes: int, *extra: str) -> subprocess.CompletedProcess[str]:
    """The campaign with no file allowed past n_bytes (its stderr a pipe, which the limit spares)."""
    return subprocess.run([sys.executable, "-m", "sitl", "campaign", "c.toml", "--out", out, "--workers", "2",
                           *extra], cwd=d, capture_output=True, text=True, timeout=WAIT_S,
                          preexec_fn=_file_limit(n_bytes), env={**os.environ, "PYTHONPATH": str(ROOT)})


def _file_limit(n_bytes: int) -> Callable[[], None]:
    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails (EFBIG), not the process
        resource.setrlimit(resource.RLIMIT_FSIZE, (n_bytes, n_bytes))
    return limit


def test_a_disk_that_fills_mid_campaign_is_one_line_and_keeps_the_rows(tmp_path: Path, reference: Path) -> None:
    d = _setup(tmp_path)
    header, *rows = reference.read_text().splitlines(keepends=True)
    room = len(header) + sum(len(r) for r in rows[:3]) + 10  # the header and about three rows
    done = _run_limited(d, "full", room)
    err = done.stderr
    assert done.returncode == 1, err
    lines = [line for line in err.splitlines() if "error" in line]
    assert len(lines) == 1 and "File too large" in lines[0] and "finished rows kept in" in lines[0], err
    assert "Traceback" not in err
    kept = [r for r in (d / "full" / "runs.csv").read_text().splitlines(keepends=True)[1:] if r.endswith("\n")]
    assert len(kept) >= 2 and set(kept) <= set(rows)
    _no_worker_left(str(d / "full"))
    # once there is room again, --resume flies the rest (a row cut short by the full disk is flown again)
    proc = _start(d, "full", "--resume")
    assert _finish(proc) == 0, _stderr(d, "full")
    assert (d / "full" / "runs.csv").read_bytes() == reference.read_bytes()


def test_an_out_that_cannot_be_written_is_one_line_and_keeps_the_rows_it_holds(tmp_path: Path,
                                                                                reference: Path) -> None:
    d = _setup(tmp_path)
    shutil.copytree(reference.parent, d / "ro")
    lines = (d / "ro" / "runs.csv").read_text().splitlines(keepends=True)
    (d / "ro" / "runs.csv").write_text("".join(lines[:5]))  # a campaign stopped after four rows
    (d / "ro" / "summary.md").unlink()
    done = _run_limited(d, "ro", 0, "--resume")  # not one byte can be written
    err = done.stderr
    assert done.returncode == 1, err
    assert err.strip().splitlines() == ["sitl campaign: error: cannot write ro/campaign.key: File too large; "
                                        "nothing flown"], err
    assert (d / "ro" / "runs.csv").read_text() == "".join(lines[:5])  # the rows it held, untouched
    assert (d / "ro" / "campaign.key").read_text().strip() != ""


# --- the pool's bookkeeping, with a task function that kills its own worker on one run ----------

POISON = 5


def _fly_or_die(scenario: object, base: object, batch: object, runs: list) -> object:
    """Rows without flights; the worker holding run POISON kills itself (SIGKILL) instead."""
    from sitl.studies.campaign.runner import RunRow

    for r in runs:
        if r.run == POISON:
            os.kill(os.getpid(), signal.SIGKILL)
        yield RunRow(r, None, False)


def test_a_run_that_kills_its_worker_twice_is_a_failed_row_and_the_others_all_land() -> None:
    from protocol.scenario import parse_scenario
    from sitl.studies.campaign.execute import run_local
    from sitl.studies.campaign.spec import RunSpec

    runs = [RunSpec(k, "pid", "paper", k + 1) for k in range(12)]
    got: dict[int, object] = {}
    said: list[str] = []
    outcome = run_local(runs, parse_scenario(SHORT), {}, 2, lambda rows: got.update({r.run.run: r for r in rows}),
                        batch=False, say=said.append, fly=_fly_or_die)
    assert (outcome.done, outcome.interrupted) == (12, False)
    assert sorted(got) == list(range(12))
    poisoned = got[POISON]
    assert poisoned.failed == "its worker process died 2 times (killed by SIGKILL)"  # type: ignore[attr-defined]
    assert all(not got[k].failed for k in got if k != POISON)  # type: ignore[attr-defined]
    assert len(said) == 2 and all("killed by SIGKILL" in s for s in said), said
    assert said[-1].endswith(f"run {POISON}: a failed row; a new worker took its place")


def test_a_ctrl_c_while_the_summary_is_written_waits_for_it(capfd: pytest.CaptureFixture[str]) -> None:
    """Once the flying is over (a second Ctrl-C that comes as the last runs land, say), SIGINT and
    SIGTERM no longer interrupt: summary.md is still written. Each is a stop request, said in one
    line; the old handlers come back after."""
    from runtime.stop_flag import TwoStageStop
    from sitl.studies.campaign.cli import _hold_signals_while_writing

    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    stop = TwoStageStop()
    restore = _hold_signals_while_writing(stop)
    try:
        os.kill(os.getpid(), signal.SIGINT)  # delivered before kill returns, to this (the main) thread
        os.kill(os.getpid(), signal.SIGTERM)
    finally:
        restore()
    assert stop.now and stop.reason == "interrupted"
    assert capfd.readouterr().err.count("campaign: writing the summary of the rows kept, then stopping") == 2
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
