"""What happened to a flight marks its result (docs/architecture.md, "Faults of a flight").

Through the real processes: `python -m gcs fly` with its embedded `python -m sitl` child (and
the SITL's onboard-log writer process), a SITL killed, stopped for 3 s, its log writer killed;
a scenario event the vehicle refuses flown through a GcsSession on a real SITL. Each checks the
run's `complete` / `faults` and that no process is left. Pure parts (the gap finder, the
events' faults) are checked on their own below.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.events import CommandFailed, LinkLost, LinkRegained, StatusText, VehicleLost
from gcs.flights import event_faults, flight_result, gap_faults, telemetry_gaps
from gcs.logread import open_log, read_columns
from protocol.logschema import mavlink_topic
from protocol.results import (
    FAULT_EVENT_REFUSED,
    FAULT_LINK_LOST,
    FAULT_ONBOARD_LOG_STOPPED,
    FAULT_STALL,
    FAULT_TELEMETRY_GAP,
    FAULT_VEHICLE_LOST,
)
from protocol.vehicle_state import HEALTH_ONBOARD_LOG
from tests.gcs_procs import child_pids, pid_alive, popen_gcs, start_sitl, wait_until

#: 8 s of steps: long enough to act on the vehicle mid-flight, short enough for a loaded machine
SCENARIO = """
name = "faults-8"
title = "8 s of steps"
duration_s = 8.0
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 1.0
end_s = 5.0
value_deg = 10.0
[[setpoint]]
axis = "pitch"
kind = "step"
start_s = 2.0
end_s = 6.0
value_deg = 10.0
"""

ARMED_LINE = "statustext: armed"  #: -vv: the vehicle's STATUSTEXT on arming
STATS_LINE = "link_stats:"  #: -vv: once a second of flight


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


class Fly:
    """`gcs fly --json -vv` on the test's scenario, its stderr read line by line as it comes."""

    def __init__(self, tmp_path: Path, *extra: str) -> None:
        scenario = tmp_path / "faults.toml"
        scenario.write_text(SCENARIO)
        self.log_dir = tmp_path / "logs"
        self.proc = popen_gcs("fly", "--scenario", str(scenario), "--no-progress", "-vv", "--json",
                              "--log-dir", str(self.log_dir), *extra, cwd=tmp_path)
        self.lines: list[str] = []
        self._cv = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            with self._cv:
                self.lines.append(line.rstrip("\n"))
                self._cv.notify_all()

    def wait_line(self, text: str, after: int = 0, timeout_s: float = 90.0) -> int:
        """The index of the first stderr line from `after` on that holds `text` (fails after timeout_s)."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                for i in range(after, len(self.lines)):
                    if text in self.lines[i]:
                        return i
                left = deadline - time.monotonic()
                assert left > 0 and self.proc.poll() is None, \
                    f"no {text!r} on stderr; it said:\n" + "\n".join(self.lines[-30:])
                self._cv.wait(min(left, 0.5))

    def mid_flight(self) -> None:
        """Once the vehicle armed and a second or more of the flight went by (two link_stats lines)."""
        first = self.wait_line(STATS_LINE, after=self.wait_line(ARMED_LINE))
        self.wait_line(STATS_LINE, after=first + 1)

    def sitl_pid(self) -> int:
        found: list[int] = []
        assert wait_until(lambda: found.extend(p for p in child_pids(self.proc.pid) if " -m sitl " in
                                               _cmdline(p) + " ") or found, 30.0)
        return found[0]

    def writer_pid(self, sitl_pid: int) -> int:
        found: list[int] = []
        assert wait_until(lambda: found.extend(p for p in child_pids(sitl_pid) if "sitl.onboard.log_process" in
                                               _cmdline(p)) or found, 30.0)
        return found[0]

    def finish(self, timeout_s: float = 120.0) -> tuple[int, dict, str]:
        """(exit code, the --json document, stderr)."""
        assert self.proc.stdout is not None
        out = self.proc.stdout.read()
        rc = self.proc.wait(timeout_s)
        self._reader.join(10.0)
        err = "\n".join(self.lines)
        assert out.strip(), f"no JSON on stdout (exit {rc}); stderr:\n{err}"
        return rc, json.loads(out), err

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10.0)


@pytest.fixture
def fly(tmp_path: Path):
    flights: list[Fly] = []

    def start(*extra: str) -> Fly:
        f = Fly(tmp_path, *extra)
        flights.append(f)
        return f

    yield start
    for f in flights:
        f.close()


def _kinds(run: dict) -> list[str]:
    return [f["kind"] for f in run["faults"]]


def _gone(*pids: int) -> bool:
    return all(not pid_alive(p) for p in pids)


# --- through the real processes ----------------------------------------------------------------

@pytest.mark.parametrize("lockstep", [False, True], ids=["realtime", "lockstep"])
def test_sitl_killed_mid_flight_is_a_flight_cut_short(fly, lockstep: bool) -> None:
    f = fly(*(["--lockstep"] if lockstep else []))
    if lockstep:  # as fast as it can go: killed at arming (a lockstep stream waits for acknowledgements)
        f.wait_line(ARMED_LINE)
    else:
        f.mid_flight()
    sitl = f.sitl_pid()
    writer = None if lockstep else f.writer_pid(sitl)  # lockstep writes its log in the loop's thread
    os.kill(sitl, signal.SIGKILL)
    rc, doc, err = f.finish()
    assert rc == 1, err
    (run,) = doc["runs"]
    assert run["complete"] is False
    lost = [x for x in run["faults"] if x["kind"] == FAULT_VEHICLE_LOST]
    assert len(lost) == 1 and "killed by signal 9" in lost[0]["text"], run["faults"]
    assert lost[0]["time_s"] is not None and 0.0 <= lost[0]["time_s"] < 8.0
    last = [line for line in err.splitlines() if line.startswith("gcs:")]
    assert last and "the vehicle stopped answering" in last[-1] and "ARMED" not in last[-1], err
    assert "[vehicle_lost]" in err  # beside the table
    assert wait_until(lambda: _gone(sitl, *([writer] if writer else [])), 30.0)


def test_vehicle_silent_for_the_vehicle_timeout_is_lost(fly) -> None:
    f = fly("--vehicle-timeout", "4")
    f.mid_flight()
    sitl = f.sitl_pid()
    os.kill(sitl, signal.SIGSTOP)  # silent, not gone: the timeout decides
    try:
        f.wait_line("[vehicle_lost]", timeout_s=60.0)  # said when it happens
    finally:
        os.kill(sitl, signal.SIGCONT)
    rc, doc, err = f.finish()
    assert rc == 1, err
    (run,) = doc["runs"]
    assert run["complete"] is False
    lost = [x for x in run["faults"] if x["kind"] == FAULT_VEHICLE_LOST]
    assert len(lost) == 1 and lost[0]["text"].startswith("no frame from the vehicle for"), run["faults"]
    assert wait_until(lambda: _gone(sitl), 30.0)


def test_sitl_stalled_for_3_s_is_flagged_and_its_window_noted(fly) -> None:
    f = fly()
    f.mid_flight()
    sitl = f.sitl_pid()
    os.kill(sitl, signal.SIGSTOP)
    try:
        time.sleep(3.0)  # sleep-ok: the stall itself (what is tested is how the flight reports it)
    finally:
        os.kill(sitl, signal.SIGCONT)
    rc, doc, err = f.finish()
    assert rc == 0, err
    (run,) = doc["runs"]
    stalls = [x for x in run["faults"] if x["kind"] == FAULT_STALL]
    assert len(stalls) == 1, run["faults"]
    assert stalls[0]["duration_s"] >= 2.5 and "clock stopped" in stalls[0]["text"]
    assert FAULT_LINK_LOST in _kinds(run)  # 3 s without a frame: lost, then regained
    assert any(n.startswith("telemetry gap") and "exclude" in n for n in run["notes"]), run["notes"]
    assert "[stall]" in err
    assert wait_until(lambda: _gone(sitl), 30.0)
    # the setpoints placed on each side of the stall: the telemetry's figures agree with the onboard
    # log's (the vehicle's own 1 kHz record of what it held); one median offset made them 2-3 times larger
    from gcs.report.runs import collect_runs

    recording = next(line.split(": ", 1)[1] for line in err.splitlines() if line.startswith("recording: "))
    onboard = next(line.split(": ", 1)[1] for line in err.splitlines() if line.startswith("onboard log: "))
    (both,) = collect_runs([Path(recording)], [Path(onboard)]).runs
    tel = both.results["telemetry"].metrics.get("rms_error_deg")
    onb = both.results["onboard"].metrics.get("rms_error_deg")
    assert tel is not None and onb is not None
    for t, o in list(zip(tel.as_tuple(), onb.as_tuple()))[:2]:  # roll and pitch: the steps
        assert t is not None and o is not None and abs(t - o) <= 0.3 * o + 0.1, (tel, onb)


def test_onboard_log_writer_killed_tells_the_gcs(fly) -> None:
    f = fly()
    f.mid_flight()
    sitl = f.sitl_pid()
    writer = f.writer_pid(sitl)
    os.kill(writer, signal.SIGKILL)
    rc, doc, err = f.finish()
    assert rc == 0, err
    (run,) = doc["runs"]
    assert FAULT_ONBOARD_LOG_STOPPED in _kinds(run), run["faults"]
    assert "[statustext] onboard log stopped: the writer process ended" in err  # the vehicle's STATUSTEXT
    onboard = [line for line in err.splitlines() if line.startswith("onboard log:")]
    assert onboard and all("incomplete" in line for line in onboard), onboard
    recording = Path(next(line.split(": ", 1)[1] for line in err.splitlines() if line.startswith("recording: ")))
    topic = mavlink_topic("rx", "SYS_STATUS")
    with open_log(recording) as log:
        cols = read_columns(log, {topic: ("onboard_control_sensors_present", "onboard_control_sensors_health")})
    present = np.asarray(cols[topic]["onboard_control_sensors_present"], dtype=np.int64)
    health = np.asarray(cols[topic]["onboard_control_sensors_health"], dtype=np.int64)
    assert (present & HEALTH_ONBOARD_LOG).all()
    assert (health & HEALTH_ONBOARD_LOG).any() and not (health[-1] & HEALTH_ONBOARD_LOG)
    assert wait_until(lambda: _gone(sitl, writer), 30.0)


def test_refused_scenario_event_in_flight_marks_the_run(tmp_path: Path) -> None:
    from gcs.engine.session import GcsSession, SessionConfig
    from gcs.report.recording import flights_from_recording
    from protocol.scenario import LoadEvent, parse_scenario

    # the scenario file check refuses such a load before a flight: built here, as a script could
    scenario = dataclasses.replace(parse_scenario(SCENARIO), events=(LoadEvent(2.0, mass_kg=20.0),))
    recording = tmp_path / "gcs-refused.mcap"
    sitl = start_sitl(0, "--no-log")
    try:
        with GcsSession(SessionConfig(connection=sitl.connection_string)) as session:
            assert session.wait_vehicle(30.0)
            session.start_recording(recording, {"scenario": scenario.name})
            session.fetch_params(30.0)
            session.fly(scenario)
            progress = session.wait_flight(120.0)
            session.stop_recording()
        assert progress is not None and progress.error is None
    finally:
        sitl.stop()
    assert sitl.proc is not None and not pid_alive(sitl.proc.pid)
    (flight,) = flights_from_recording(recording)
    run = flight_result(flight).to_json()
    refused = [x for x in run["faults"] if x["kind"] == FAULT_EVENT_REFUSED]
    assert len(refused) == 1, run["faults"]
    assert "mass 20 kg" in refused[0]["text"] and refused[0]["time_s"] == 2.0
    assert run["complete"] is True  # it flew to its end; the fault says what it lacked


# --- the pure parts --------------------------------------------------------------------------

def test_telemetry_gaps_tell_a_stall_from_lost_frames() -> None:
    period = 66_000_000
    v = np.arange(0, 80) * period
    w = 10**18 + v.copy()
    w[20:] += 3_000_000_000  # the wall clock moved 3 s with the vehicle's stopped
    gaps = telemetry_gaps(v, w, lockstep=False)
    assert len(gaps) == 1 and gaps[0].stalled and abs(gaps[0].wall_s - 3.066) < 1e-6
    faults, notes = gap_faults(gaps, arm_ns=0)
    assert [f.kind for f in faults] == [FAULT_STALL] and "exclude" in notes[0]
    assert telemetry_gaps(v, w, lockstep=True) == []  # lockstep's clock waits by design
    lost = np.delete(v, range(10, 20))  # 10 bundles lost, the clock moving
    (gap,) = telemetry_gaps(lost, 10**18 + lost, lockstep=False)
    assert not gap.stalled
    assert [f.kind for f in gap_faults([gap], 0)[0]] == [FAULT_TELEMETRY_GAP]
    assert telemetry_gaps(v, 10**18 + v, lockstep=False) == []
    paused = 10**18 + v.copy()  # the ground station paused 2 s: the frames it missed came at once after
    paused[15:40] = np.maximum(paused[15:40], paused[15] + 2_000_000_000)
    assert telemetry_gaps(v, paused, lockstep=False) == []


def test_event_faults() -> None:
    s = 1_000_000_000
    events = [(1 * s, LinkLost("no frame", silence_s=1.0)), (3 * s, LinkRegained("regained", lost_count=1)),
              (4 * s, CommandFailed("load at 4 s: refused", command=31010, result=2, event="load", at_s=4.0)),
              (5 * s, StatusText("onboard log stopped: the writer process ended (exit code -9)", severity=3)),
              (5 * s, StatusText("onboard log stopped? a warning only", severity=4)),
              (6 * s, VehicleLost("the vehicle stopped answering", reason="no frame for 15 s"))]
    faults = event_faults(events, lambda w: w / s)
    assert [f.kind for f in faults] == [FAULT_LINK_LOST, FAULT_EVENT_REFUSED, FAULT_ONBOARD_LOG_STOPPED,
                                       FAULT_VEHICLE_LOST]
    assert faults[0].time_s == 0.0 and faults[0].duration_s == 3.0
    assert faults[1].time_s == 4.0



def test_setpoints_are_placed_on_each_side_of_a_stall() -> None:
    """A real-time vehicle stopped 3 s (its clock with it): the setpoints sent before, during and
    after it take effect at the vehicle times they arrived at, not at one median offset."""
    from gcs.report.recording import T_ATTITUDE, T_SETPOINT, ClockMap, _Edge, _Recording, _stalls, held_setpoints
    from protocol.mapping import euler_to_quat

    ms = 1_000_000
    w0 = 10**18
    stop_w, resume_w = 2_000 * ms, 5_000 * ms  # wall ns since w0

    def vehicle_ns(w: np.ndarray) -> np.ndarray:  # 0.5 s ahead of the GCS's clock, frozen during the stall
        return np.where(w < stop_w, w, np.where(w < resume_w, stop_w, w - (resume_w - stop_w))) + 500 * ms

    v_att = np.arange(500 * ms, 500 * ms + 6_000 * ms, 66 * ms)
    w_att = np.where(v_att < stop_w + 500 * ms, v_att - 500 * ms, v_att - 500 * ms + (resume_w - stop_w))
    w_sp = np.arange(0, 9_000 * ms, 5 * ms)
    q = np.array([euler_to_quat(0.1 * (i % 7), 0.0, 0.0) for i in range(len(w_sp))], dtype=float)
    cols = {T_ATTITUDE: {"log_time_ns": w0 + w_att, "publish_time_ns": v_att},
            T_SETPOINT: {"log_time_ns": w0 + w_sp, "time_boot_ms": w_sp // ms, "q": q}}
    rec = _Recording(Path("synthetic.mcap"), {}, {}, [], 0, cols)
    clock = ClockMap(cols[T_ATTITUDE]["log_time_ns"], v_att)
    arm = _Edge(600 * ms, w0 + 100 * ms, "test")
    stalls = _stalls(cols[T_ATTITUDE], lockstep=False)
    assert len(stalls) == 1
    held = held_setpoints(rec, clock, arm, stalls)
    assert held is not None
    placed = np.sort(held.vehicle_ns)
    want = np.sort(vehicle_ns(w_sp))
    assert np.abs(placed - want).max() <= 66 * ms  # within a bundle period everywhere
    one_offset = held_setpoints(rec, clock, arm)  # one median offset: seconds off on one side
    assert one_offset is not None and np.abs(np.sort(one_offset.vehicle_ns) - want).max() >= 1_000 * ms


def test_the_tuis_last_flight_shows_its_faults() -> None:
    from gcs.engine.messages import ScenarioResult
    from gcs.tui.screens.compare import result_table
    from protocol.results import Fault

    fault = Fault(FAULT_STALL, "the vehicle's clock stopped: 0.07 s of vehicle time over 3.07 s", 20.0, None, 3.07)
    r = ScenarioResult("paper-1", "Scenario 1", "rdcdrc", "paper", True, None, faults=(fault,))
    assert "[stall] at 20.0 s: the vehicle's clock stopped" in result_table(r)
    assert "[stall]" not in result_table(dataclasses.replace(r, faults=()))
