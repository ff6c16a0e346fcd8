"""gcs.script and its pytest plugin, through a real embedded lockstep SITL on 127.0.0.1.

Each test starts its own SITL child (gcs.embedded) through `script.vehicle`, so what is
checked is what a user's script gets: parameters set and refused with the vehicle's reason,
a step tracked, a weight that rolls the vehicle the way its lever says, the offline
runner's numbers for a shipped scenario, and no child process left behind.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from offline_runs import scenario_text

from gcs import script
from protocol.scenario import builtin_scenario_names, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parent.parent


def pid_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def test_fly_paper_2_cut_gives_the_offline_runners_max_errors(tmp_path):
    """paper-2 cut to its first 20 s (the first load and gust), flown from its .toml path."""
    cut = tmp_path / "paper-2-cut.toml"
    cut.write_text(scenario_text("paper-2", 20.0))
    with script.vehicle(controller="rdcdrc", preset="paper", seed=1, log_dir=tmp_path) as v:
        flight = v.fly(cut)
    assert flight.complete and flight.source == "onboard"
    assert flight.samples().samples == 20_000
    assert flight.recording.exists() and flight.onboard_log is not None and flight.onboard_log.exists()
    assert set(flight.results) == {"onboard", "telemetry"}
    out = subprocess.run([sys.executable, "-m", "sitl", "sim", "--scenario", str(cut), "--seed", "1", "--json",
                          "--no-log"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    (offline,) = json.loads(out.stdout)["runs"]
    ours = flight.result.to_json()
    assert ours["metrics"]["max_abs_error_deg"] == offline["metrics"]["max_abs_error_deg"]  # bit for bit
    assert ours["metrics"]["rms_error_deg"] == offline["metrics"]["rms_error_deg"]
    assert ours["samples"] == offline["samples"]
    # the telemetry source is what `gcs fly --json` prints: 66 ms samples of the same flight
    tel = flight.results["telemetry"]
    assert 280 < tel.metrics.samples < 330
    assert tel.metrics.get("max_abs_error_deg").roll == pytest.approx(ours["metrics"]["max_abs_error_deg"]["roll"],
                                                                     abs=1.0)


def test_a_step_is_tracked_and_the_arrays_follow_it(tmp_path):
    step = math.radians(8.0)
    with script.vehicle(seed=2, log_dir=tmp_path) as v:
        v.arm()
        armed_at = v.vehicle_time_ms()
        v.hold(0.3)
        assert v.vehicle_time_ms() == armed_at + 300  # lockstep: the clock moves only with the script
        v.fly_setpoints(lambda t_s: (step, 0.0, 0.0), duration_s=1.2)
        tel = v.telemetry()  # while armed: received so far
        assert tel.t_s[0] >= 0 and tel.t_s[-1] == pytest.approx(1.5, abs=0.07)
        late = tel.t_s > 1.0
        assert np.all(tel.eta_ref_rad[late, 0] == step)
        assert np.all(np.abs(tel.eta_rad[late, 0] - step) < math.radians(1.0))
        assert np.all(tel.eta_ref_rad[tel.t_s < 0.3, 0] == 0.0)
        live = v.onboard()  # the onboard log so far: whole seconds only
        assert 0 < live.samples <= 1500
        flight = v.disarm()
        assert not v.armed
    assert flight.flight.scenario == "manual" and flight.complete
    s = flight.samples("onboard")
    assert s.samples == pytest.approx(1500, abs=2) and s.per_tick
    assert np.array_equal(live.eta_rad, s.eta_rad[:live.samples])  # the same ticks, read twice
    after = s.t_s >= 0.3 + 0.8
    assert np.degrees(np.abs(s.eta_rad[after, 0] - step)).max() < 1.0
    assert flight.metrics.samples == s.samples


def test_setpoints_from_a_generator_and_a_failing_function(tmp_path):
    def samples():
        yield 0.0, 0.0, 0.0, 0.0
        yield 0.2, 0.0, math.radians(5.0), 0.0
        yield 0.6, 0.0, 0.0, 0.0

    def broken(t_s):
        if t_s > 0.1:
            raise ZeroDivisionError("the user's bug")
        return 0.0, 0.0, 0.0

    with script.vehicle(log_dir=tmp_path) as v:
        v.arm()
        v.fly_setpoints(samples(), duration_s=1.0)
        tel = v.telemetry()
        held = tel.eta_ref_rad[:, 1]
        assert held.max() == pytest.approx(math.radians(5.0)) and held[-1] == 0.0
        with pytest.raises(ZeroDivisionError, match="the user's bug"):
            v.fly_setpoints(broken, duration_s=1.0)
        v.hold(0.2)  # still flying
        assert v.disarm().complete


def test_parameters_are_set_and_refusals_name_the_reason(tmp_path):
    with script.vehicle(controller="pid", preset="tuned", seed=4, params={"SIM_MASS": 1.1}, log_dir=tmp_path) as v:
        assert (v.controller, v.preset, v.seed) == ("pid", "tuned", 4)
        assert v.param("SIM_MASS") == pytest.approx(1.1)
        assert v.set_param("CTRL_TYPE", 2) == 2 and v.controller == "rdcdrc"
        with pytest.raises(script.ParamRefusedError) as info:
            v.set_param("NO_SUCH_PARAM", 1.0)
        assert info.value.name == "NO_SUCH_PARAM" and "unknown parameter" in info.value.reason
        before = v.param("SIM_MASS")
        with pytest.raises(script.ParamRefusedError) as info:
            v.set_param("SIM_MASS", -5.0)
        assert info.value.name == "SIM_MASS" and info.value.reason
        assert info.value.value == pytest.approx(before) and v.param("SIM_MASS") == pytest.approx(before)
        with pytest.raises(script.ScriptError, match="arm"):
            v.hold(0.1)  # not armed


def test_a_weight_on_the_right_rolls_the_vehicle_right_until_the_controller_takes_it(tmp_path):
    with script.vehicle(seed=1, log_dir=tmp_path) as v:
        v.arm()
        v.hold(1.0)
        t_load_ms = v.vehicle_time_ms()
        v.load(mass_kg=0.1, y_m=0.1)  # +y_m: a positive roll torque m g y_m
        v.hold(2.0)
        t_pitch_ms = v.vehicle_time_ms()
        v.clear()
        v.load(mass_kg=0.1, x_m=0.1)  # +x_m: a negative pitch torque
        v.hold(1.0)
        flight = v.disarm()
    s = flight.samples("onboard")
    arm_ms = flight.flight.arm_ns / 1e6
    t_ms = s.t_s * 1000 + arm_ms
    true = s.eta_true_rad
    before = (t_ms > t_load_ms - 300) & (t_ms <= t_load_ms)
    first = (t_ms > t_load_ms) & (t_ms <= t_load_ms + 150)
    late = (t_ms > t_pitch_ms - 300) & (t_ms <= t_pitch_ms)
    quiet = np.abs(true[before, 0]).max()
    peak = true[first, 0].max()
    assert true[first, 0].min() > -quiet - 1e-4  # it does not go the other way first
    assert peak > 5 * quiet and peak > math.radians(0.5)
    assert np.abs(true[late, 0]).max() < 0.5 * peak  # the controller takes it back
    pitch_first = (t_ms > t_pitch_ms) & (t_ms <= t_pitch_ms + 150)
    assert true[pitch_first, 1].min() < -math.radians(0.5)


def test_the_block_leaves_no_child_process_even_on_an_exception(tmp_path):
    with script.vehicle(log_dir=tmp_path) as v:
        pid = v.sitl_pid
        assert pid is not None and pid_exists(pid)
    assert not pid_exists(pid)
    with pytest.raises(RuntimeError, match="the script's own fault"):
        with script.vehicle(log_dir=tmp_path) as v:
            pid = v.sitl_pid
            v.arm()
            raise RuntimeError("the script's own fault")
    assert pid is not None and not pid_exists(pid)
    with pytest.raises(script.ParamRefusedError):
        with script.vehicle(params={"NO_SUCH_PARAM": 1.0}, log_dir=tmp_path):
            pass
    with pytest.raises(script.ScriptError, match="block has ended"):
        v.arm()


SHAPES = """
name = "shapes"
title = "every segment and event kind"
duration_s = 4.0
[[setpoint]]
axis = "roll"
kind = "ramp"
start_s = 0.5
end_s = 1.5
from_deg = 0.0
to_deg = 7.5
[[setpoint]]
axis = "pitch"
kind = "sine"
start_s = 1.0
end_s = 3.0
amplitude_deg = 3.0
freq_hz = 0.5
phase_deg = 30.0
[[setpoint]]
axis = "yaw"
kind = "csv"
data = "t_s,value_deg\\n0.0,0.0\\n1.0,4.0\\n2.0,-1.5"
[[event]]
at_s = 1.0
kind = "load"
mass_kg = 0.05
x_m = -0.1
torque_Nm = [0.0, 0.01, 0.0]
[[event]]
at_s = 2.0
kind = "gust"
peak1_N = 0.5
peak2_N = 0.25
[[event]]
at_s = 3.0
kind = "clear"
[[event]]
at_s = 3.5
kind = "reset"
"""


@pytest.mark.parametrize("name", [*builtin_scenario_names(), "shapes"])
def test_a_scenario_written_as_toml_reads_back_the_same(name):
    scen = parse_scenario(SHAPES) if name == "shapes" else load_scenario(name)
    back = parse_scenario(script.scenario_toml(scen))
    assert (back.name, back.title, back.duration_s, back.events) == (scen.name, scen.title, scen.duration_s,
                                                                     scen.events)
    assert back.paper_max_error_deg == scen.paper_max_error_deg and len(back.segments) == len(scen.segments)
    for t in np.linspace(0.0, scen.duration_s, 997):
        assert back.reference_rad(float(t)) == pytest.approx(scen.reference_rad(float(t)), abs=1e-12)


def test_the_plugins_vehicle_fixture_runs_the_users_example(tmp_path):
    """The example as a user runs it: pytest with the plugin (entry point, or the example's conftest)."""
    example = ROOT / "examples" / "test_my_controller.py"
    out = subprocess.run([sys.executable, "-m", "pytest", str(example), "-q", "-k", "step", "-p", "no:cacheprovider",
                          "-n", "0", "--strict-markers", "--basetemp", str(tmp_path / "t")],
                         capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "1 passed" in out.stdout


def test_every_example_in_the_scenario_docs_parses():
    text = (ROOT / "docs" / "scenarios.md").read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```toml\n")[1:]]
    assert len(blocks) >= 9
    kinds = set()
    for block in blocks:
        doc = block if block.lstrip().startswith("name") else 'name = "doc"\nduration_s = 60.0\n' + block
        scen = parse_scenario(doc, source="docs/scenarios.md")
        kinds |= {s.kind for s in scen.segments} | {e.kind for e in scen.events}
    assert kinds == {"step", "ramp", "sine", "csv", "load", "gust", "clear", "reset", "failure", "link"}
