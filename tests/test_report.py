"""`gcs report`: tables and figures from real GCS recordings and onboard logs.

The inputs are built the way the system builds them: the offline runner flies a short
scenario, its ticks go into a real onboard log (sitl.onboard.log.OnboardLog) and, as
pymavlink messages encoded at the link's periods (the 66 ms bundle of
protocol.telemetry, SET_ATTITUDE_TARGET every 5 ms, HEARTBEAT 1 Hz, an arm event),
into a real GCS recording written by gcs.recorder.Recorder.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from gcs.events import Armed, Disarmed, ScenarioEnded, ScenarioStarted
from gcs.recorder import Recorder
from logio.errors import LogError
from protocol.link import SETPOINT_TYPE_MASK
from protocol.mapping import euler_to_quat
from protocol.metrics import error_stats
from protocol.results import MAX_ABS_ERROR_DEG, RMS_ERROR_DEG, step_responses
from protocol.scenario import Scenario, parse_scenario
from protocol.telemetry import heartbeat, telemetry_bundle
from sitl.control.base import ControlOutput
from sitl.onboard.log import OnboardLog
from sitl.runners.offline import run_offline
from sitl.vehicle import compiled as compiled_tick
from sitl.vehicle.records import TickRecord

V_ARM_MS = 12_345  #: vehicle time (ms since the SITL's boot) at arming
G_ARM_MS = 4_321  #: the GCS's own time_boot_ms at arming
PRE_ARM_MS = 500  #: disarmed telemetry and setpoints before arming
LATENCY_NS = 400_000  #: vehicle -> GCS
TELEMETRY_MS = 66
THRUST_NORM = 0.291

STEP_SCENARIO = """
name = "short-steps"
title = "short steps and a load"
duration_s = 3.0
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 0.5
end_s = 3.0
value_deg = 8.0
[[setpoint]]
axis = "yaw"
kind = "step"
start_s = 1.5
end_s = 3.0
value_deg = -5.0
[[event]]
at_s = 1.0
kind = "load"
mass_kg = 0.1
y_m = 0.1
duration_s = 1.0
"""

LOAD_SCENARIO = """
name = "short-load"
title = "a load, zero reference"
duration_s = 2.5
paper_table = "Table 1"
[paper_max_error_deg]
pid = [12.34, 20.56, 1.34]
cdrc = [6.21, 18.11, 0.21]
rdcdrc = [3.67, 8.11, 0.07]
[[event]]
at_s = 0.5
kind = "load"
mass_kg = 0.2
x_m = 0.1
duration_s = 1.0
"""

_ZERO = (0.0, 0.0, 0.0)
_IDLE = ControlOutput(_ZERO, _ZERO, _ZERO, _ZERO, _ZERO, _ZERO, _ZERO, _ZERO, _ZERO, _ZERO)


def fly(scenario: Scenario, controller: str, onboard_path: Path | None = None, shift_ms: int = V_ARM_MS):
    """Offline run; returns (RunResult, ticks with t_ns shifted to the vehicle's boot clock).

    With onboard_path, the shifted ticks also go into an onboard log (as the live SITL
    writes it: vehicle time since boot, arming some seconds after boot)."""
    ticks: list[TickRecord] = []
    shift = shift_ms * 1_000_000

    def on_tick(rec: TickRecord) -> None:
        ticks.append(dataclasses.replace(rec, t_ns=rec.t_ns + shift))

    compiled_tick.warm_up()
    res = run_offline(scenario, controller, on_tick=on_tick, compiled=True)
    if onboard_path is not None:
        log = OnboardLog(onboard_path, {"scenario": scenario.name, "controller": controller, "mode": "test"},
                         background=False)
        for rec in ticks:
            log.append(rec)
        log.close()
        assert log.error is None
    return res, ticks


def bundle_ticks(ticks: list[TickRecord]) -> list[TickRecord]:
    """The ticks whose telemetry bundle goes out: every 66 ms of vehicle time."""
    return [r for r in ticks if (r.t_ns // 1_000_000) % TELEMETRY_MS == 0]


def write_gcs_recording(path: Path, ticks: list[TickRecord], scenario: Scenario | str, controller: str,
                        *, arm_event: bool = True, telemetry: bool = True, lockstep: bool = False,
                        lockstep_in_event: bool = True, nan_every: int = 0) -> Path:
    """A GCS recording as the ground station makes it (see the module docstring).

    scenario: the Scenario flown, or the path of its file. The metadata and the events are
    those of gcs.cli / gcs.engine.player: scenario name, argument and TOML text, controller, then
    a second record with the parameters; the typed events Armed (the vehicle's
    time_boot_ms, the GCS's own, the lockstep flag: False with lockstep_in_event=False, as
    a GCS that does not say it), ScenarioStarted, ScenarioEnded, Disarmed. Without
    arm_event, only Disarmed. nan_every: every nan_every-th armed ATTITUDE carries NaN
    roll and pitch (a faulty vehicle).

    Real time: wall clock W0 at arming, the vehicle's clock runs with it; frames from the
    vehicle arrive LATENCY_NS after their vehicle time; the setpoint for scenario time t
    goes out 0.3 ms before the vehicle's tick t, stamped with the GCS's own clock.
    Lockstep: the vehicle runs 10x faster than the wall clock; the setpoint for scenario
    time t carries the vehicle time to advance to (V_ARM_MS + t) and goes out before the
    telemetry of the 5 ms it advances over; SYSTEM_TIME acknowledges each one.
    """
    scenario_arg, toml = str(scenario), ""
    if not isinstance(scenario, Scenario):
        toml = Path(scenario).read_text()
        scenario = parse_scenario(toml)
    else:
        scenario_arg = scenario.name
    w0 = time.time_ns()
    v_arm_ns = V_ARM_MS * 1_000_000
    vmav = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    gmav = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    items: list[tuple[int, int, str, object]] = []  # (wall ns, order, direction/kind, message or event)

    def wall(v_ns: int) -> int:
        return w0 + ((v_ns - v_arm_ns) // 10 if lockstep else v_ns - v_arm_ns)

    armed_attitudes = [0]

    def rx(msg, v_ns: int) -> None:
        if nan_every and msg.get_type() == "ATTITUDE" and v_ns >= v_arm_ns:
            armed_attitudes[0] += 1
            if armed_attitudes[0] % nan_every == 0:
                msg.roll = msg.pitch = math.nan
        decoded = parser.decode(bytearray(msg.pack(vmav)))
        items.append((wall(v_ns) + LATENCY_NS, len(items), "rx", decoded))

    def tx(msg, w_ns: int) -> None:
        msg.pack(gmav)
        items.append((w_ns, len(items), "tx", msg))

    first_ms = ticks[0].t_ns // 1_000_000
    last_ms = ticks[-1].t_ns // 1_000_000
    if telemetry:
        idle = [TickRecord(t * 1_000_000, ticks[0].ctrl, _ZERO, _ZERO, _ZERO, _IDLE, _ZERO, _ZERO,
                           (150.0,) * 4, _ZERO)
                for t in range(first_ms - PRE_ARM_MS, first_ms) if t % TELEMETRY_MS == 0]
        for rec in idle + bundle_ticks(ticks):
            for msg in telemetry_bundle(rec, THRUST_NORM):
                rx(msg, rec.t_ns)
    for t in range(first_ms - PRE_ARM_MS, last_ms + 1):
        if t % 1000 == 0:
            rx(heartbeat(t >= first_ms), t * 1_000_000)
    for t_ms in range(-PRE_ARM_MS, last_ms - first_ms + 1, 5):
        ref = scenario.reference_rad(max(t_ms, 0) / 1000)
        stamp = (V_ARM_MS if lockstep else G_ARM_MS) + t_ms
        sp = mav.MAVLink_set_attitude_target_message(stamp, 1, 1, SETPOINT_TYPE_MASK,
                                                     list(euler_to_quat(*ref)), 0.0, 0.0, 0.0, THRUST_NORM)
        if lockstep:
            tx(sp, wall(v_arm_ns + (t_ms - 5) * 1_000_000) + 10_000)
            rx(mav.MAVLink_system_time_message(0, stamp), v_arm_ns + t_ms * 1_000_000)
        else:
            tx(sp, w0 + t_ms * 1_000_000 - 300_000)
    tx(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
       wall(v_arm_ns - 1_000_000))
    events: list[tuple[int, object]] = []
    n_ticks = int(round(scenario.duration_s * 1000))
    if arm_event:
        events.append((w0, Armed(f"armed at vehicle time {V_ARM_MS} ms", time_boot_ms=V_ARM_MS,
                                 gcs_time_boot_ms=V_ARM_MS if lockstep else G_ARM_MS,
                                 lockstep=lockstep and lockstep_in_event,
                                 prearm_setpoints=PRE_ARM_MS // 5, vehicle_time_estimated=not lockstep)))
        events.append((w0, ScenarioStarted(f"scenario {scenario.name} started", scenario=scenario.name,
                                           title=scenario.title, duration_s=scenario.duration_s, n_ticks=n_ticks,
                                           arm_time_boot_ms=V_ARM_MS, lockstep=lockstep, thrust_norm=THRUST_NORM,
                                           controller=controller, preset="paper", scenario_toml=toml)))
    v_end = (last_ms + 1) * 1_000_000
    if arm_event:
        events.append((wall(v_end), ScenarioEnded(f"scenario {scenario.name} ended", scenario=scenario.name, ok=True,
                                                  time_boot_ms=v_end // 1_000_000, arm_time_boot_ms=V_ARM_MS,
                                                  scenario_time_s=n_ticks / 1000)))
    events.append((wall(v_end), Disarmed("disarmed", time_boot_ms=v_end // 1_000_000,
                                         gcs_time_boot_ms=v_end // 1_000_000)))
    meta = {"scenario": scenario.name, "scenario_arg": scenario_arg, "scenario_toml": toml,
            "controller": controller, "baselines": "paper", "command": "fly (test stand-in)"}
    with Recorder(path, meta) as rec:
        rec.update_metadata({"params": {"CTRL_TYPE": ["pid", "cdrc", "rdcdrc"].index(controller)},
                             "thrust_norm": THRUST_NORM})
        for w, _, direction, msg in sorted(items, key=lambda x: (x[0], x[1])):
            rec.record(direction, msg, log_time_ns=w)
        for w, ev in events:
            rec.record_event(ev, log_time_ns=w)
    assert rec.error is None
    return path


def expected_telemetry_stats(ticks: list[TickRecord]):
    """error_stats on the samples the 66 ms telemetry carries (eta as float32, the tick's reference)."""
    b = bundle_ticks(ticks)
    eta = np.array([r.eta for r in b], dtype=np.float32).astype(float)
    ref = np.array([r.eta_ref for r in b])
    return error_stats(eta, ref), np.array([(r.t_ns / 1e9) - V_ARM_MS / 1e3 for r in b]), eta, ref


# --- reading the report back ----------------------------------------------------------------

def section(md: str, heading: str) -> str:
    """The text of a '## heading' section (up to the next '## ')."""
    start = md.index(f"## {heading}\n")
    end = md.find("\n## ", start + 3)
    return md[start:] if end < 0 else md[start:end]


def axis_rows(text: str, first_header: str) -> dict[str, list[str]]:
    """Cells of the Roll/Pitch/Yaw rows of the first table whose header starts with first_header."""
    lines = text.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith(f"| {first_header}"))
    rows = {}
    for line in lines[i + 2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = cells[1:]
    return rows


def first_number(cell: str) -> float:
    return float(re.match(r"\s*(-?[\d.]+)", cell).group(1))


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    assert data[12:16] == b"IHDR"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


# --- fixtures ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Real inputs: the step scenario flown with RDCDRC (onboard log + GCS recording) and the
    load scenario flown with the three controllers (GCS recordings)."""
    d = tmp_path_factory.mktemp("logs")
    steps_toml, load_toml = d / "short-steps.toml", d / "short-load.toml"
    steps_toml.write_text(STEP_SCENARIO)
    load_toml.write_text(LOAD_SCENARIO)
    steps, load = parse_scenario(STEP_SCENARIO), parse_scenario(LOAD_SCENARIO)
    out = {"dir": d, "steps": steps, "load": load}
    res, ticks = fly(steps, "rdcdrc", d / "sitl-steps-rdcdrc.mcap")
    out["steps_run"] = (res, ticks)
    out["steps_gcs"] = write_gcs_recording(d / "gcs-steps-rdcdrc.mcap", ticks, steps_toml, "rdcdrc")
    out["steps_onboard"] = d / "sitl-steps-rdcdrc.mcap"
    out["load_runs"] = {}
    for ctrl in ("pid", "cdrc", "rdcdrc"):
        res, ticks = fly(load, ctrl)
        out["load_runs"][ctrl] = (res, ticks, write_gcs_recording(d / f"gcs-load-{ctrl}.mcap", ticks, load_toml, ctrl))
    return out


@pytest.fixture(scope="module")
def paired_report(logs, tmp_path_factory):
    """GCS recording of the step scenario with its onboard log given through --onboard."""
    from gcs.report import build_report

    out = tmp_path_factory.mktemp("paired")
    return build_report([logs["steps_gcs"]], out, onboard=[logs["steps_onboard"]])


@pytest.fixture(scope="module")
def comparison_report(logs, tmp_path_factory):
    from gcs.report import build_report

    out = tmp_path_factory.mktemp("compare")
    paths = [logs["load_runs"][c][2] for c in ("rdcdrc", "pid", "cdrc")]  # order of the arguments does not matter
    return build_report(paths, out)


# --- tests ------------------------------------------------------------------------------------

def figures_of(run, source: str):
    """(max |e| per axis, RMS per axis, samples) of one run's source, from its RunResult."""
    m = run.results[source].metrics
    return m.get(MAX_ABS_ERROR_DEG).as_tuple(), m.get(RMS_ERROR_DEG).as_tuple(), m.samples


def test_table_equals_error_stats_on_the_telemetry_samples(logs, tmp_path):
    from gcs.report import build_report

    result = build_report([logs["steps_gcs"]], tmp_path / "out", figures=False)  # the tables only
    _, ticks = logs["steps_run"]
    want, _, _, _ = expected_telemetry_stats(ticks)
    (run,) = result.runs
    assert run.scenario == "short-steps" and run.controller == "rdcdrc" and run.label == "short-steps-rdcdrc"
    assert run.complete and run.preset == "paper"
    assert run.armed_at_s == pytest.approx(V_ARM_MS / 1e3) and "arm event" in run.armed_from
    mx, rms, n = figures_of(run, "telemetry")
    assert n == want.samples == len(bundle_ticks(ticks))  # the disarmed bundles before arming left out
    np.testing.assert_allclose(mx, want.max_deg, atol=1e-4)
    np.testing.assert_allclose(rms, want.rms_deg, atol=1e-4)
    md = result.report.read_text()
    rows = axis_rows(section(md, f"Run {run.label}"), "Axis")
    for ax, axis in enumerate(("Roll", "Pitch", "Yaw")):
        assert abs(first_number(rows[axis][0]) - want.max_deg[ax]) <= 0.01, axis
        assert abs(first_number(rows[axis][1]) - want.rms_deg[ax]) <= 0.01, axis
    assert want.max_deg[0] > 7.0  # the 8 deg roll step is in the figures: the reference was aligned, not zero


def test_onboard_log_gives_the_offline_runners_figures(logs, paired_report):
    res, _ = logs["steps_run"]
    (run,) = paired_report.runs
    assert run.onboard == logs["steps_onboard"] and run.recording == logs["steps_gcs"]
    mx, rms, n = figures_of(run, "onboard")
    assert n == res.stats.samples == 3000
    np.testing.assert_allclose(mx, res.stats.max_deg, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rms, res.stats.rms_deg, rtol=0, atol=1e-9)
    # the 1 kHz source has what the telemetry cannot give: the true attitude, chatter, saturation
    onboard = run.results["onboard"].metrics.to_json()
    for metric in ("max_abs_error_true_deg", "chatter_rms_rad_s2", "saturation_pct", "settling_s"):
        assert metric in onboard, metric
    assert "max_abs_error_true_deg" not in run.results["telemetry"].metrics.to_json()
    # the steps of the reference (the scenario-1 table) from the 1 kHz data
    want = step_responses(res.t_s, res.eta_rad, res.eta_ref_rad)
    got = run.steps["onboard"]
    assert len(got) == len(want) == 2
    for (ax, t, s, o), (wax, wt, ws, wo) in zip(got, want):
        assert ax == wax and t == pytest.approx(wt) and (s == ws or s == pytest.approx(ws)) and o == pytest.approx(wo)
    md = paired_report.report.read_text()
    rows = axis_rows(section(md, f"Run {run.label}"), "Axis")
    for ax, axis in enumerate(("Roll", "Pitch", "Yaw")):  # columns: 66 ms max, RMS, then 1 kHz max, RMS
        assert abs(first_number(rows[axis][2]) - res.stats.max_deg[ax]) <= 0.01
        assert abs(first_number(rows[axis][3]) - res.stats.rms_deg[ax]) <= 0.01
    assert "Settling times" in md and "Roll +0.0 → +8.0 deg at 0.5" in md


def test_figures_are_real_pngs(paired_report):
    (run,) = paired_report.runs
    names = {p.name for p in paired_report.figures}
    assert names == {f"{run.label}-{k}.png" for k in ("attitude", "rates", "control", "disturbance", "rotors")}
    md = paired_report.report.read_text()
    for p in paired_report.figures:
        assert p.parent == paired_report.out_dir and p.exists()
        w, h = png_size(p)
        assert w >= 600 and h >= 300
        assert p.stat().st_size > 20_000, p  # lines drawn, not an empty canvas
        assert f"]({p.name})" in md


def test_comparison_table_has_the_three_controllers_beside_the_papers(logs, comparison_report):
    load = logs["load"]
    assert comparison_report.compared == ("short-load",)
    md = comparison_report.report.read_text()
    comp = section(md, f"Comparison: {load.title} (short-load)")
    assert "Table 1" in comp
    header = next(line for line in comp.splitlines() if line.startswith("| Angles (deg)"))
    assert [c.strip() for c in header.strip("|").split("|")] == ["Angles (deg)", "PID", "CDRC", "RDCDRC"]
    rows = axis_rows(comp, "Angles (deg)")
    for col, ctrl in enumerate(("pid", "cdrc", "rdcdrc")):
        want, _, _, _ = expected_telemetry_stats(logs["load_runs"][ctrl][1])
        for ax, axis in enumerate(("Roll", "Pitch", "Yaw")):
            cell = rows[axis][col]
            assert abs(first_number(cell) - want.max_deg[ax]) <= 0.01, (ctrl, axis, cell)
            assert f"({load.paper_max_error_deg[ctrl][ax]:.2f})" in cell
    assert (comparison_report.out_dir / "compare-short-load-attitude.png").exists()
    assert png_size(comparison_report.out_dir / "compare-short-load-attitude.png")[0] >= 600
    assert "RDCDRC" in comparison_report.text and "(in parentheses: the paper's figure)" in comparison_report.text
    assert len(comparison_report.figures) == 3 * 5 + 1


def test_standalone_onboard_log_as_a_positional_path(logs, tmp_path):
    from gcs.report import build_report

    res, _ = logs["steps_run"]
    result = build_report([logs["steps_onboard"]], tmp_path / "out")
    (run,) = result.runs
    assert run.recording is None and run.controller == "rdcdrc" and run.scenario == "short-steps"
    assert run.armed_at_s == pytest.approx(V_ARM_MS / 1e3)
    mx, _, n = figures_of(run, "onboard")
    assert n == 3000
    np.testing.assert_allclose(mx, res.stats.max_deg, atol=1e-9)
    assert len(result.figures) == 5


def test_arming_from_the_arm_command_without_an_arm_event(logs, tmp_path):
    from gcs.report import build_report

    _, ticks = logs["steps_run"]
    path = write_gcs_recording(tmp_path / "gcs-noevent.mcap", ticks, logs["steps"], "rdcdrc", arm_event=False)
    result = build_report([path], tmp_path / "out", figures=False)
    (run,) = result.runs
    assert "COMMAND_LONG" in run.armed_from
    assert abs(run.armed_at_s - V_ARM_MS / 1e3) < 0.005
    want, _, _, _ = expected_telemetry_stats(ticks)
    np.testing.assert_allclose(figures_of(run, "telemetry")[0], want.max_deg, atol=1e-4)


@pytest.mark.parametrize("flag_in_event", [True, False], ids=["arm-event-says", "system-time-acks"])
def test_lockstep_recording_places_setpoints_at_their_vehicle_time(logs, tmp_path, flag_in_event):
    from gcs.report import build_report

    _, ticks = logs["steps_run"]
    path = write_gcs_recording(tmp_path / "gcs-lockstep.mcap", ticks, logs["steps"], "rdcdrc", lockstep=True,
                               lockstep_in_event=flag_in_event)
    result = build_report([path], tmp_path / "out", figures=False)
    (run,) = result.runs
    why = "the arm event says so" if flag_in_event else "SYSTEM_TIME acknowledges"
    assert any(n.startswith(f"lockstep ({why}") for n in run.notes), run.notes
    want, _, _, _ = expected_telemetry_stats(ticks)
    mx, rms, n = figures_of(run, "telemetry")
    assert n == want.samples
    np.testing.assert_allclose(mx, want.max_deg, atol=1e-4)
    np.testing.assert_allclose(rms, want.rms_deg, atol=1e-4)


def test_recording_without_telemetry_gives_a_report_saying_so(logs, tmp_path):
    from gcs.report import build_report

    _, ticks = logs["steps_run"]
    path = write_gcs_recording(tmp_path / "gcs-quiet.mcap", ticks, logs["steps"], "rdcdrc", telemetry=False)
    result = build_report([path], tmp_path / "out")
    (run,) = result.runs
    assert result.figures == ()
    assert run.results["telemetry"].metrics.samples == 0
    md = result.report.read_text()
    assert "no telemetry" in md.lower() and "/mavlink/rx/ATTITUDE" in md
    assert "no telemetry" in result.text


def test_bad_inputs_are_refused_clearly(logs, tmp_path):
    from mcap.writer import Writer

    from gcs.report import ReportError, UnknownLogError, build_report
    from logio.errors import LogNotFoundError, NotMcapError

    text = tmp_path / "notes.mcap"
    text.write_text("this is not a log\n")
    out = tmp_path / "out"
    with pytest.raises(NotMcapError, match="not an MCAP file") as exc:
        build_report([logs["steps_gcs"], text], out)
    assert isinstance(exc.value, LogError) and str(text) in str(exc.value)
    assert not out.exists()  # every input is checked before anything is written
    with pytest.raises(LogNotFoundError, match="no such log file"):
        build_report([tmp_path / "missing.mcap"], out)
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/something/else", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    with pytest.raises(UnknownLogError, match="neither a GCS recording"):
        build_report([other], out)
    with pytest.raises(ReportError, match="no logs given"):
        build_report([], out)
    assert issubclass(ReportError, LogError)


def test_the_readers_columns_are_what_read_series_gives(logs):
    from gcs.logread import open_log, read_columns, read_series
    from gcs.report.onboard import CONTROL_FIELDS, TRUTH_FIELDS
    from gcs.report.recording import RECORDING_TOPICS

    wanted = {"/fc/control": CONTROL_FIELDS, "/fc/truth": TRUTH_FIELDS}
    for path, topics in ((logs["steps_onboard"], wanted), (logs["steps_gcs"], RECORDING_TOPICS)):
        with open_log(path) as log:
            fast = read_columns(log, topics)
            for topic, fields in topics.items():
                slow = read_series(log, topic, fields)
                assert set(fast[topic]) == set(slow)
                for key, col in slow.items():
                    assert fast[topic][key].dtype == col.dtype, (topic, key)
                    np.testing.assert_array_equal(fast[topic][key], col, err_msg=f"{topic} {key}")


def test_recording_metrics_are_flight_metrics_on_its_samples(logs):
    """flight_result's metrics are flight_metrics on exactly the samples the flight holds,
    and the --json of the report equals the one gcs fly prints from the same recording."""
    from gcs.flights import flight_result
    from gcs.report import report_runs
    from gcs.report.recording import flights_from_recording
    from protocol.results import FlightSeries, flight_metrics, results_document

    (fl,) = flights_from_recording(logs["steps_gcs"])
    tel = fl.telemetry
    assert tel is not None and tel.samples > 40
    series = FlightSeries(tel.t_s.copy(), tel.eta_rad.copy(), tel.eta_ref_rad.copy(), u_D_rad_s2=tel.u_D_rad_s2,
                          step_reference=True)
    assert flight_result(fl).metrics == flight_metrics(series)
    runs = report_runs([logs["steps_gcs"]])
    assert results_document(runs) == results_document([flight_result(fl)])
    assert [r.name for r in runs] == ["short-steps-rdcdrc"] and runs[0].source == "telemetry"


def test_nan_telemetry_still_reports(logs, tmp_path):
    from gcs.report import build_report, report_runs

    _, ticks = logs["steps_run"]
    spoiled_path = write_gcs_recording(tmp_path / "gcs-nan.mcap", ticks, logs["steps"], "rdcdrc", nan_every=7)
    armed_bundles = len(bundle_ticks(ticks))
    spoiled = sum(1 for k in range(armed_bundles) if k % 7 == 6)  # the vehicle's NaN rows after arming
    assert spoiled > 3
    (res,) = report_runs([spoiled_path])
    assert res.metrics.skipped_nonfinite == spoiled
    mx = res.metrics.get(MAX_ABS_ERROR_DEG).as_tuple()
    assert all(v is not None and math.isfinite(v) for v in mx)
    result = build_report([spoiled_path], tmp_path / "out")
    md = result.report.read_text()
    assert f"{spoiled} with non-finite values left out" in md
    assert len(result.figures) == 5


def test_a_recovered_copy_beside_its_original_counts_once(logs, tmp_path):
    import shutil

    from gcs.report import build_report

    orig = tmp_path / "gcs-x.mcap"
    shutil.copy(logs["steps_gcs"], orig)
    twin = tmp_path / "gcs-x.recovered.mcap"
    shutil.copy(logs["steps_gcs"], twin)
    result = build_report([orig, twin], tmp_path / "out", figures=False)
    (run,) = result.runs
    assert run.recording == orig
    assert "counted once" in result.report.read_text()
    # the original cut short (no footer): its recovered copy is read instead, even when only the original is named
    data = orig.read_bytes()
    orig.write_bytes(data[: len(data) // 2])
    for given in ([orig, twin], [orig]):
        result = build_report(given, tmp_path / "out2", figures=False)
        (run,) = result.runs
        assert run.recording == twin, given


def test_a_recording_that_never_armed_is_left_out(logs, tmp_path):
    from gcs.report import build_report

    quiet = tmp_path / "gcs-idle.mcap"
    with Recorder(quiet, {"scenario": "short-steps"}) as rec:
        vmav = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        parser = mav.MAVLink(None)
        for k in range(3):
            rec.record("rx", parser.decode(bytearray(heartbeat(False).pack(vmav))), log_time_ns=10**18 + k * 10**9)
    result = build_report([quiet, logs["steps_gcs"]], tmp_path / "out", figures=False)
    assert [r.label for r in result.runs] == ["short-steps-rdcdrc"]
    assert len(result.left_out) == 1 and "gcs-idle.mcap" in result.left_out[0]
    assert "Left out" in result.report.read_text()


def test_repeated_runs_get_their_own_names_and_colours(logs, tmp_path):
    import shutil

    from gcs.report import build_report
    from gcs.report.controllers import controller_info, run_colors

    again = tmp_path / "gcs-steps-again.mcap"
    shutil.copy(logs["steps_gcs"], again)  # another file holding the same kind of flight
    result = build_report([logs["steps_gcs"], again], tmp_path / "out", figures=False)
    assert [r.label for r in result.runs] == ["short-steps-rdcdrc", "short-steps-rdcdrc-2"]
    assert result.compared == ("short-steps",)
    comp = section(result.report.read_text(), "Comparison: short steps and a load (short-steps)")
    header = next(line for line in comp.splitlines() if line.startswith("| Angles (deg)"))
    assert [c.strip() for c in header.strip("|").split("|")] == ["Angles (deg)", "RDCDRC", "RDCDRC (2)"]
    colors = run_colors([("a", "rdcdrc"), ("b", "rdcdrc"), ("c", "pid"), ("d", "some_new_law")])
    assert len(set(colors.values())) == 4
    assert colors["a"] == controller_info("rdcdrc").color and colors["c"] == controller_info("pid").color


def test_no_figures_gives_the_same_tables_and_says_so(logs, paired_report, tmp_path):
    """`figures=False` (`gcs report --no-figures`): no PNG, the same report.md but for the figure
    lines, and a line saying they were not drawn."""
    from gcs.report import build_report

    result = build_report([logs["steps_gcs"]], tmp_path / "out", onboard=[logs["steps_onboard"]], figures=False)
    assert result.figures == () and list((tmp_path / "out").glob("*.png")) == []
    drawn = paired_report.report.read_text().splitlines()
    with_figures = [line for line in drawn if line and not line.startswith("![")]
    without = result.report.read_text().splitlines()
    assert "Figures not drawn (`--no-figures`)." in without
    assert [line for line in without if line and line != "Figures not drawn (`--no-figures`)."] == with_figures
    assert not any(line.startswith("![") for line in without)
