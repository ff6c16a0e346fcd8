"""runtime/: the shared deadline waits and the signing key file."""

from __future__ import annotations

import hashlib

import pytest

from runtime.realtime import DeadlineScheduler, wait_until_ns
from runtime.signing_key import SigningKeyFileError, load_signing_key


class FakeClock:
    """A clock whose sleep wakes `late_ns` after the asked time (the kernel's slack)."""

    def __init__(self, t: int = 0, late_ns: int = 60_000) -> None:
        self.t = t
        self.late_ns = late_ns
        self.sleeps: list[float] = []
        self.reads = 0

    def now(self) -> int:
        self.reads += 1
        self.t += 100  # each read costs 100 ns
        return self.t

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += int(s * 1e9) + self.late_ns


def test_wait_until_sleeps_to_the_spin_margin_then_spins_to_the_deadline():
    c = FakeClock(0)
    now = wait_until_ns(1_000_000, 200_000, c.now, c.sleep)
    assert now >= 1_000_000 and now - 1_000_000 <= 100
    assert len(c.sleeps) == 1 and c.sleeps[0] == pytest.approx(0.0008, abs=1e-6)
    assert c.reads > 2  # the rest was spun


def test_wait_until_returns_at_once_when_late():
    c = FakeClock(5_000_000)
    assert wait_until_ns(1_000_000, 200_000, c.now, c.sleep) > 1_000_000
    assert c.sleeps == []


def test_scheduler_below_one_period_skips_instead_of_catching_up():
    c = FakeClock(0)
    s = DeadlineScheduler(5_000_000, max_catch_up_ns=4_999_999, now_ns=c.now, sleep=c.sleep)
    s.start(0)
    s.wait()
    c.t += 12_000_000  # 12 ms stall: the deadline at 5 ms is gone, the one at 10 ms is the latest passed
    d, _ = s.wait()
    assert d == 10_000_000 and s.skipped_ticks == 1 and s.resyncs == 1
    d2, _ = s.wait()
    assert d2 == 15_000_000


_SCHEDULING_PROBE = """
import json, os, resource, sys
from runtime.realtime import try_realtime_scheduling  # imported before the privileges go: the files stay readable
import ctypes.util  # what try_realtime_scheduling may import later
if sys.argv[1] == "unprivileged" and os.geteuid() == 0:
    os.setgid(65534)
    os.setuid(65534)  # nobody: no CAP_SYS_NICE
r = try_realtime_scheduling(1, pin=False)
print(json.dumps({"fifo": r.fifo_priority, "nice": r.nice, "cpus": list(r.cpus), "message": r.message,
                  "policy_fifo": os.sched_getscheduler(0) == os.SCHED_FIFO,
                  "prio": os.sched_getparam(0).sched_priority, "os_nice": os.getpriority(os.PRIO_PROCESS, 0),
                  "rtprio_limit": resource.getrlimit(resource.RLIMIT_RTPRIO)[0]}))
"""


def _scheduling(mode: str) -> dict:
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = str(Path(__file__).resolve().parents[1])
    proc = subprocess.run([sys.executable, "-c", _SCHEDULING_PROBE, mode], capture_output=True, text=True,
                          timeout=60, cwd="/", env={**os.environ, "PYTHONPATH": repo})
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_realtime_scheduling_says_what_took_effect():
    """In a fresh process (pytest's own threads are never made real-time): the result is what the
    kernel then reports for the thread, whichever way it went here."""
    import os

    if not hasattr(os, "sched_setscheduler"):
        pytest.skip("SCHED_FIFO is Linux only")
    out = _scheduling("as-is")
    assert out["cpus"] == []  # pin=False
    if out["fifo"] == 1:
        assert out["policy_fifo"] and out["prio"] == 1 and out["message"] == "ok" and out["nice"] is None
    else:
        assert out["fifo"] == 0 and not out["policy_fifo"] and "SCHED_FIFO refused" in out["message"]
        if out["nice"] is not None:
            assert out["nice"] == out["os_nice"] == -10
        else:
            assert "nice -10 refused" in out["message"]


def test_realtime_scheduling_falls_back_quietly_without_the_privilege():
    """Without CAP_SYS_NICE (a root run drops to nobody first): SCHED_FIFO and nice -10 are both
    refused, nothing changes, and the message names both; no exception."""
    import os

    if not hasattr(os, "sched_setscheduler"):
        pytest.skip("SCHED_FIFO is Linux only")
    out = _scheduling("unprivileged")
    if out["rtprio_limit"] != 0:
        pytest.skip("RLIMIT_RTPRIO lets an unprivileged process ask for SCHED_FIFO here")
    assert (out["fifo"], out["nice"], out["policy_fifo"], out["prio"]) == (0, None, False, 0)
    assert "SCHED_FIFO refused" in out["message"] and "nice -10 refused" in out["message"]
    assert out["os_nice"] == os.getpriority(os.PRIO_PROCESS, 0)  # nothing changed: the nice it inherited


def test_key_file_of_32_raw_bytes_is_the_key(tmp_path):
    p = tmp_path / "k.bin"
    p.write_bytes(bytes(range(32)))
    assert load_signing_key(p) == bytes(range(32))


def test_key_file_with_a_passphrase_is_hashed_without_surrounding_whitespace(tmp_path):
    p = tmp_path / "k.txt"
    p.write_text("  correct horse\n")
    assert load_signing_key(p) == hashlib.sha256(b"correct horse").digest()


@pytest.mark.parametrize("content", [None, b"", b"\xff\xfe\x00"])
def test_unusable_key_files_name_the_file_and_the_reason(tmp_path, content):
    p = tmp_path / "key"
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(SigningKeyFileError) as ei:
        load_signing_key(p)
    assert str(p) in str(ei.value) and ei.value.reason
    assert isinstance(ei.value, ValueError)


# --- the spin an entry point reads from its environment ($RDCDRC_SPIN_US) --------------------------

def test_spin_from_the_environment_is_in_microseconds_and_none_when_unset():
    from runtime.realtime import SPIN_ENV, spin_ns_from_env

    assert spin_ns_from_env({}) is None
    assert spin_ns_from_env({SPIN_ENV: " "}) is None
    assert spin_ns_from_env({SPIN_ENV: "0"}) == 0
    assert spin_ns_from_env({SPIN_ENV: "150"}) == 150_000
    assert spin_ns_from_env({SPIN_ENV: "2.5"}) == 2_500


@pytest.mark.parametrize("text", ["abc", "-1", "nan", "inf"])
def test_a_bad_spin_in_the_environment_says_what_to_set(text):
    from runtime.realtime import SPIN_ENV, spin_ns_from_env

    with pytest.raises(ValueError, match=r"RDCDRC_SPIN_US=.* is not a number of microseconds >= 0"):
        spin_ns_from_env({SPIN_ENV: text})


@pytest.mark.parametrize(("env", "argv", "spin_ns", "lockstep_spin_ns"), [
    (None, [], 200_000, 200_000),                      # the defaults
    ("0", [], 0, 200_000),                             # the environment: the real-time loop sleeps
    ("0", ["--spin-us", "120"], 120_000, 200_000),     # the option wins
    ("50", ["--lockstep"], 50_000, 200_000),           # the lockstep wait keeps its own (it saves CPU)
])
def test_the_sitl_takes_its_spin_from_the_option_then_the_environment(monkeypatch, env, argv, spin_ns,
                                                                      lockstep_spin_ns):
    from runtime.realtime import SPIN_ENV
    from sitl.cli import parse_args
    from sitl.runners.server import config_from_args

    if env is None:
        monkeypatch.delenv(SPIN_ENV, raising=False)
    else:
        monkeypatch.setenv(SPIN_ENV, env)
    _, args = parse_args(["--listen", "127.0.0.1:0", "--no-log", *argv])
    cfg = config_from_args(args)
    assert (cfg.spin_ns, cfg.lockstep_spin_ns) == (spin_ns, lockstep_spin_ns)


def test_the_sitl_refuses_a_bad_spin_in_its_environment_in_one_line(tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "RDCDRC_SPIN_US": "fast"}
    proc = subprocess.run([sys.executable, "-m", "sitl", "--listen", "127.0.0.1:0", "--no-log", "--duration", "5"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].endswith(
        "RDCDRC_SPIN_US='fast' is not a number of microseconds >= 0 (unset it, or set e.g. 0 or 200)")
    assert "Traceback" not in proc.stderr


# --- one OpenBLAS thread for the programs (runtime/blas.py) ----------------------------------------

def test_one_blas_thread_is_set_before_numpy_and_never_over_the_users_value():
    import types

    from runtime.blas import BLAS_THREADS_ENV, one_blas_thread

    env: dict[str, str] = {}
    assert one_blas_thread(env, {}) is True and env == {BLAS_THREADS_ENV: "1"}
    env = {BLAS_THREADS_ENV: "4"}
    assert one_blas_thread(env, {}) is False and env == {BLAS_THREADS_ENV: "4"}  # the user's own
    env = {}
    assert one_blas_thread(env, {"numpy": types.ModuleType("numpy")}) is False and env == {}  # too late: left


def test_a_sitl_started_without_the_variable_loads_numpy_with_one_blas_thread(tmp_path):
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    code = ("import os, sys; from sitl.cli import main; sys.argv = ['sitl', '--help']\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "print('ENV', os.environ.get('OPENBLAS_NUM_THREADS'))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=60)
    assert proc.stdout.strip().splitlines()[-1] == "ENV 1", proc.stdout + proc.stderr
