"""The library leaves its process as it found it (docs/architecture.md, "Timing and threads").

Flying through gcs.script (lockstep and real time), through the pytest plugin's `vehicle`
fixture, and reading the logs back change none of: the environment, the GIL switch interval,
the garbage collector's state, the calling thread's scheduling (policy, priority, nice). Each
runs in a fresh interpreter, so "before" is a process nothing has touched yet. The real-time
policy an entry point applies is undone exactly, threads it was not given are left alone, and
the flight pool forks only from a process without other threads.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

_STATE = """
import gc, json, os, sys
from runtime.realtime_policy import thread_scheduling
def state():
    return {"environ": dict(os.environ), "switch_s": sys.getswitchinterval(), "gc": gc.isenabled(),
            "gc_frozen": gc.get_freeze_count(), "sched": list(thread_scheduling())}
"""


def _run(source: str, tmp_path: Path, timeout_s: float = 240.0) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("MAVLINK20", "MAVLINK_DIALECT")}
    env["PYTHONPATH"] = str(REPO)
    proc = subprocess.run([sys.executable, "-c", _STATE + textwrap.dedent(source)], capture_output=True, text=True,
                          timeout=timeout_s, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _assert_unchanged(out: dict) -> None:
    before, after = out["before"], out["after"]
    for state in (before, after):  # pytest's own: the test being run
        state["environ"].pop("PYTEST_CURRENT_TEST", None)
    added = sorted(set(after["environ"]) - set(before["environ"]))
    changed = sorted(k for k in before["environ"] if after["environ"].get(k) != before["environ"][k])
    assert (added, changed) == ([], []), "environment variables set or changed"
    for key in ("switch_s", "gc", "gc_frozen", "sched"):
        assert after[key] == before[key], key


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime"])
def test_flying_through_gcs_script_and_reading_its_logs_changes_nothing(tmp_path, lockstep):
    out = _run(f"""
        before = state()
        from gcs import script
        from gcs.report.onboard import flights_from_onboard
        from gcs.report.recording import flights_from_recording
        from pathlib import Path
        during = None
        with script.vehicle(lockstep={lockstep}, log_dir="logs") as v:
            v.arm()
            v.fly_setpoints(lambda t_s: (0.05, 0.0, 0.0), duration_s=1.0)
            during = state()
            flight = v.disarm()
        recordings = sorted(Path("logs").glob("gcs-*.mcap"))
        onboard = sorted(Path("logs").glob("sitl-*.mcap"))
        n = len(flights_from_recording(recordings[-1])) + sum(len(flights_from_onboard(p)) for p in onboard)
        print(json.dumps({{"before": before, "during": during, "after": state(), "flights": n,
                          "complete": flight.complete}}))
    """, tmp_path)
    assert out["flights"] >= 1  # the logs were read back, not merely opened
    _assert_unchanged(out)
    # not even while it flies: the library asks nothing of the process (no entry point's policy)
    assert out["during"]["switch_s"] == out["before"]["switch_s"]
    assert out["during"]["sched"] == out["before"]["sched"]
    assert "MAVLINK20" not in out["during"]["environ"] and "MAVLINK_DIALECT" not in out["during"]["environ"]


def test_the_vehicle_fixture_changes_nothing(tmp_path):
    """A test session using the plugin's fixture: the state before the first test and after the last."""
    (tmp_path / "test_probe.py").write_text(_STATE + textwrap.dedent("""
        import json
        BEFORE = state()

        def test_fly(vehicle):
            vehicle.arm()
            vehicle.fly_setpoints(lambda t_s: (0.05, 0.0, 0.0), duration_s=0.5)
            vehicle.disarm()

        def test_zz_after():
            with open("state.json", "w") as f:
                json.dump({"before": BEFORE, "after": state()}, f)
    """))
    env = {k: v for k, v in os.environ.items() if k not in ("MAVLINK20", "MAVLINK_DIALECT")}
    env["PYTHONPATH"] = str(REPO)
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "test_probe.py"],
                          capture_output=True, text=True, timeout=240, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    _assert_unchanged(json.loads((tmp_path / "state.json").read_text()))


def test_the_realtime_policy_is_undone_exactly_and_touches_only_the_threads_named(tmp_path):
    if not hasattr(os, "sched_setscheduler") or not os.path.isdir("/proc/self/task"):
        pytest.skip("per-thread scheduling policies are Linux only")
    out = _run("""
        import threading
        from runtime.realtime_policy import RealtimePolicy
        ev, ready = threading.Event(), threading.Event()
        tids = {}
        def worker(name):
            tids[name] = threading.get_native_id()
            ready.set()
            ev.wait()
        ours = threading.Thread(target=worker, args=("ours",))
        ours.start(); ready.wait(); ready.clear()
        theirs = threading.Thread(target=worker, args=("theirs",))
        theirs.start(); ready.wait()
        def sched(tid):
            return [os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority]
        before = state()
        before_threads = {k: sched(t) for k, t in tids.items()}
        policy = RealtimePolicy(switch_interval_s=0.0007, thread_fifo_priority=3)
        with policy:
            raised = policy.raise_threads([tids["ours"]])
            during = {"switch_s": sys.getswitchinterval(), "ours": sched(tids["ours"]),
                      "theirs": sched(tids["theirs"]), "main": sched(threading.get_native_id()),
                      "applied": policy.applied}
        after_threads = {k: sched(t) for k, t in tids.items()}
        ev.set(); ours.join(); theirs.join()
        print(json.dumps({"before": before, "after": state(), "during": during, "raised": raised,
                          "ours_tid": tids["ours"], "before_threads": before_threads,
                          "after_threads": after_threads, "applied_after": policy.applied}))
    """, tmp_path, timeout_s=60)
    _assert_unchanged(out)
    during = out["during"]
    assert during["switch_s"] == pytest.approx(0.0007) and during["applied"]
    assert during["theirs"] == out["before_threads"]["theirs"]  # not named: left alone
    assert during["main"] == [os.SCHED_OTHER, 0]
    if out["raised"]:  # permitted (CAP_SYS_NICE / RLIMIT_RTPRIO)
        assert out["raised"] == [out["ours_tid"]] and during["ours"] == [os.SCHED_FIFO, 3]
    else:
        assert during["ours"] == out["before_threads"]["ours"]
    assert out["after_threads"] == out["before_threads"] and not out["applied_after"]


def test_a_session_with_no_policy_asks_nothing_and_one_with_a_policy_undoes_it():
    from gcs.engine.session import SessionConfig
    from runtime.realtime_policy import RealtimePolicy

    assert SessionConfig().realtime is None
    policy = RealtimePolicy.ground_station()
    assert (policy.switch_interval_s, policy.streamer_fifo_priority, policy.thread_fifo_priority) == (0.0001, 10, 5)
    old = sys.getswitchinterval()
    with policy:
        assert sys.getswitchinterval() == pytest.approx(0.0001)
        policy.apply()  # a second apply changes nothing more
    assert sys.getswitchinterval() == old and not policy.applied
    import pickle

    back = pickle.loads(pickle.dumps(policy))  # it crosses to the TUI's engine child
    assert repr(back) == repr(policy) and not back.applied
    with pytest.raises(ValueError, match="positive"):
        RealtimePolicy(switch_interval_s=0.0)


def test_the_flight_pool_forks_only_without_other_threads(tmp_path):
    out = _run("""
        import threading
        from runtime.workers import flight_pool, start_method
        alone = start_method()
        ev = threading.Event()
        t = threading.Thread(target=ev.wait)
        t.start()
        crowded = start_method()
        with flight_pool(2) as pool:  # workers from a clean server process: they still fly work
            squares = list(pool.map(abs, [-1, -2, -3]))
        ev.set(); t.join()
        print(json.dumps({"alone": alone, "crowded": crowded, "results": squares}))
    """, tmp_path, timeout_s=120)
    if not sys.platform.startswith("linux"):
        pytest.skip("fork is chosen on Linux only")
    assert (out["alone"], out["crowded"], out["results"]) == ("fork", "forkserver", [1, 2, 3])


def test_the_loop_threads_claim_is_undone(tmp_path):
    """What the `sitl` server's loop thread asks for (timer slack, SCHED_FIFO or nice, one CPU) is
    given back by undo(): policy, priority, nice value, CPU set and timer slack as before."""
    if not hasattr(os, "sched_setaffinity") or not os.path.isdir("/proc/self/task"):
        pytest.skip("per-thread scheduling and affinity are Linux only")
    out = _run("""
        from runtime.realtime import get_timer_slack_ns
        from runtime.realtime_policy import RealtimePolicy
        def thread_state():
            return [*thread_scheduling(), sorted(os.sched_getaffinity(0)), get_timer_slack_ns()]
        before = state()
        loop_before = thread_state()
        policy = RealtimePolicy(switch_interval_s=0.0002, loop_fifo_priority=2, loop_cpu=0, timer_slack_ns=1)
        policy.apply()
        slack_ok, rt = policy.claim_loop_thread()
        during = thread_state()
        policy.undo()
        print(json.dumps({"before": before, "after": state(), "loop_before": loop_before, "during": during,
                          "loop_after": thread_state(), "fifo": rt.fifo_priority, "cpus": list(rt.cpus),
                          "slack_ok": slack_ok}))
    """, tmp_path, timeout_s=60)
    _assert_unchanged(out)
    assert out["loop_after"] == out["loop_before"]
    if out["fifo"]:  # permitted here
        assert out["during"][:2] == [os.SCHED_FIFO, 2]
    if out["cpus"]:
        assert out["during"][3] == [0] and out["cpus"] == [0]
    if out["slack_ok"]:  # a real-time thread has no slack at all (newer kernels report 0)
        assert out["during"][4] in ((0, 1) if out["fifo"] else (1,))
    assert out["during"] != out["loop_before"] or not (out["fifo"] or out["cpus"] or out["slack_ok"])


def test_mavutil_is_imported_without_the_dialect_it_never_uses(tmp_path):
    """runtime.mavlink_env.mavutil() imports pymavlink.mavutil without the MAVLink 1 "all" dialect
    (imported by mavutil only for PyInstaller), leaves no mark in sys.modules, and the dialect
    still imports after; a process that had it keeps it."""
    out = _run("""
        import sys
        from runtime.mavlink_env import mavutil
        m = mavutil()
        left = "pymavlink.dialects.v10.all" in sys.modules
        import pymavlink.dialects.v10.all as later
        print(json.dumps({"dialect": m.mavlink.__name__, "left": left, "later": later.__name__}))
    """, tmp_path)
    assert out["dialect"] == "pymavlink.dialects.v20.common"
    assert out["left"] is False and out["later"] == "pymavlink.dialects.v10.all"
    had = _run("""
        import sys
        import pymavlink.dialects.v10.all as first
        from runtime.mavlink_env import mavutil
        mavutil()
        print(json.dumps({"same": sys.modules["pymavlink.dialects.v10.all"] is first}))
    """, tmp_path)
    assert had["same"] is True


def test_a_skipped_import_fails_inside_the_block_only_and_leaves_no_mark(tmp_path, monkeypatch):
    """runtime.imports.skipped_import: the module cannot be imported inside the block, even when the
    block ends in an error; after it, no mark is left and it imports; a module the process has stays."""
    import importlib
    import sys

    from runtime.imports import skipped_import

    (tmp_path / "rdcdrc_skip_probe.py").write_text("VALUE = 7\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ImportError), skipped_import("rdcdrc_skip_probe"):
        importlib.import_module("rdcdrc_skip_probe")
    assert "rdcdrc_skip_probe" not in sys.modules
    assert importlib.import_module("rdcdrc_skip_probe").VALUE == 7
    with skipped_import("rdcdrc_skip_probe"):  # the process has it now: left as it is
        assert importlib.import_module("rdcdrc_skip_probe").VALUE == 7
    sys.modules.pop("rdcdrc_skip_probe", None)


def test_the_figures_leave_matplotlib_as_they_found_it(tmp_path):
    """A campaign's box plots and by-parameter figure and a margins Bode figure are drawn on an Agg
    canvas of their own (runtime.figures): the caller's choice of backend (here "svg") is kept, and
    pyplot, with its global figures, is never imported."""
    out = _run(f"""
        import matplotlib
        matplotlib.use("svg")  # the caller's own set-up
        from pathlib import Path
        from sitl.cli import main
        rc1 = main(["campaign", {str(REPO / "campaigns" / "quick.toml")!r}, "--out", "q"])
        rc2 = main(["margins", "--controller", "pid", "--axis", "roll", "--figure", "bode.png"])
        pngs = sorted(p.name for p in Path("q").glob("*.png")) + sorted(p.name for p in Path(".").glob("*.png"))
        print(json.dumps({{"rc": [rc1, rc2], "pyplot": "matplotlib.pyplot" in sys.modules, "pngs": pngs,
                          "backend": matplotlib.get_backend(),
                          "png": all(p.read_bytes()[:4] == b"\\x89PNG" for p in Path(".").rglob("*.png"))}}))
    """, tmp_path)
    assert out["rc"] == [0, 0]
    assert out["pngs"] == ["by_param.png", "chatter.png", "effort.png", "max_error_true.png", "bode.png"]
    assert out["png"] is True
    assert out["backend"] == "svg"
    assert out["pyplot"] is False
