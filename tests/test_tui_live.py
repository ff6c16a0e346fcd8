"""The TUI against a real SITL child process (lockstep), through the real engine (gcs.engine.session).

Arming, a parameter edit accepted and one refused, the controller change refused while
armed, a short scenario flown to the end while recording (its plot data checked against
the recording), and a lost link shown. Deadlines are generous: they bound a hang, they
do not measure speed (benchmarks/ does).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.engine.interface import UiEngine
from gcs.engine.local import LocalEngine
from gcs.engine.process import ProcessEngine
from gcs.tui.app import GroundStationApp
from gcs.tui.model import ParamState
from gcs.tui.testing import async_test, start_sitl, wait_for
from protocol.params import PARAM_SPECS

SHORT_SCENARIO = """
name = "tui-short"
title = "TUI test: roll step and a load"
duration_s = 2.0
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 0.3
end_s = 1.5
value_deg = 8.0
[[event]]
at_s = 0.8
kind = "load"
mass_kg = 0.1
x_m = 0.0
y_m = 0.1
duration_s = 0.6
"""


@pytest.fixture()
def sitl():
    # A fresh SITL per test: a lockstep vehicle whose clock already ran ahead makes the engine's
    # real-time-paced manual stream sleep for that long after its first acknowledgement.
    s = start_sitl(lockstep=True)
    yield s
    s.stop()


def _app(connection: str, tmp_path: Path, child: bool = False) -> tuple[GroundStationApp, UiEngine]:
    # the scenario files these tests write are under tmp_path: a scenario folder (gcs --scenario-dir)
    kw = dict(connection=connection, lockstep=True, log_dir=tmp_path, vehicle_timeout_s=10.0,
              scenario_dirs=(str(tmp_path),))
    eng: UiEngine = ProcessEngine(**kw) if child else LocalEngine(**kw)
    return GroundStationApp(eng, log_dir=tmp_path, auto_compare=True), eng


async def _connected(pilot, app, eng):
    await wait_for(pilot, lambda: eng.wait_ready(0) and app.status.link == "ok", timeout_s=30.0,
                   what="link ok")
    await wait_for(pilot, lambda: sum(r.value is not None for r in app.param_rows.values()) >= len(PARAM_SPECS),
                   timeout_s=20.0, what="the parameter table")


def _nice_values(pid: int) -> set[int]:
    import os

    out = set()
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out.add(os.getpriority(os.PRIO_PROCESS, int(tid)))
        except ProcessLookupError:  # a thread that just ended
            continue
    return out


def _assert_engine_above_the_ui(eng: ProcessEngine) -> None:
    """runtime.priority: every thread of the engine child at ENGINE_NICE where permitted
    (the UI's left alone), else the UI's threads niced below the engine's."""
    import os

    from runtime.priority import ENGINE_NICE

    assert eng.priority is not None and eng.pid is not None
    engine, ui = _nice_values(eng.pid), _nice_values(os.getpid())
    if eng.priority.applied:
        assert engine == {ENGINE_NICE} and not eng.renice.applied
    else:
        assert eng.renice.applied and min(ui) > max(engine)


async def _set_param_via_screen(pilot, app, name: str, value: str):
    from textual.widgets import DataTable

    await pilot.press("f3")
    await pilot.pause()
    table = app.screen.query_one(DataTable)
    table.move_cursor(row=table.get_row_index(name))
    await pilot.press("enter")
    await pilot.pause()
    inp = app.screen.query_one("#value")
    inp.value = ""
    await pilot.press(*value, "enter")
    await wait_for(pilot, lambda: app.param_rows[name].state in (ParamState.ACCEPTED, ParamState.REFUSED),
                   timeout_s=10.0, what=f"the answer to {name}")
    return app.param_rows[name]


@async_test
async def test_arm_params_and_controller_refused_while_armed(sitl, tmp_path):
    app, eng = _app(sitl.connection_string, tmp_path, child=True)
    async with app.run_test(size=(100, 30)) as pilot:
        await _connected(pilot, app, eng)
        assert isinstance(eng, ProcessEngine)
        _assert_engine_above_the_ui(eng)
        assert app.status.armed is False and app.status.controller == "rdcdrc"
        # a parameter edit accepted ...
        row = await _set_param_via_screen(pilot, app, "RD_K3", "2.5")
        assert row.state is ParamState.ACCEPTED and row.value == 2.5
        # ... and one refused, with the vehicle's reason
        row = await _set_param_via_screen(pilot, app, "RD_K3", "1e6")
        assert row.state is ParamState.REFUSED and row.value == 2.5
        assert "out of range" in row.reason  # the vehicle's reason, from its fixed-form refusal
        assert any(str(e[2]).startswith("RD_K3 = 1000000 refused: ") and "out of range" in str(e[2])
                   for e in app.log_history)
        # arm
        await pilot.press("f2")
        await pilot.press("a")
        await wait_for(pilot, lambda: app.status.armed is True, timeout_s=5.0, what="armed")
        # the controller change is refused while armed, and the reason shown
        await pilot.press("t")
        await pilot.pause()
        assert "refuses" in str(app.screen.query_one(".warn").render())
        await pilot.press("enter")  # controller PID
        await wait_for(pilot, lambda: app.param_rows["CTRL_TYPE"].state is ParamState.REFUSED, timeout_s=5.0,
                       what="CTRL_TYPE refused")
        reason = app.param_rows["CTRL_TYPE"].reason
        assert "armed" in reason
        assert any("armed" in str(e[2]) and "CTRL_TYPE" in str(e[2]) for e in app.log_history)
        assert app.status.controller == "rdcdrc"
        await pilot.press("a")
        await wait_for(pilot, lambda: app.status.armed is False, timeout_s=5.0, what="disarmed")
        # disarmed, the change is accepted (and put back)
        eng.set_controller("pid")
        await wait_for(pilot, lambda: app.status.controller == "pid", timeout_s=5.0, what="PID")
        eng.set_controller("rdcdrc")
        await wait_for(pilot, lambda: app.status.controller == "rdcdrc", timeout_s=5.0, what="RDCDRC")


@async_test
async def test_scenario_to_the_end_and_plots_match_the_recording(sitl, tmp_path):
    from gcs.flights import flight_result
    from gcs.logread import read_series
    from gcs.report.recording import flights_from_recording

    scen = tmp_path / "tui-short.toml"
    scen.write_text(SHORT_SCENARIO)
    app, eng = _app(sitl.connection_string, tmp_path, child=True)  # the engine in its own process, as `gcs` runs it
    async with app.run_test(size=(100, 30)) as pilot:
        await _connected(pilot, app, eng)
        await pilot.press("R")  # start recording
        await wait_for(pilot, lambda: app.status.recording.startswith("gcs-"), timeout_s=5.0, what="recording")
        path = Path(eng.recording)
        await pilot.press("o")  # a scenario file
        await pilot.pause()
        app.screen.query_one("#filter").value = str(scen)  # matches no listed scenario: the typed path
        await pilot.pause()
        await pilot.press("enter")
        await wait_for(pilot, lambda: app.results, timeout_s=30.0, what="the scenario's end")
        r = app.results[-1]
        assert r.ok and r.scenario == "tui-short" and r.metrics is not None
        assert 6.0 < r.metrics.get("max_abs_error_deg").roll < 9.0  # the 8 deg roll step, from zero
        assert r.metrics.get("settling_s") is not None  # a step scenario
        await wait_for(pilot, lambda: app.screen.id == "compare", what="the comparison view")
        await pilot.press("f2", "R")  # stop recording
        await wait_for(pilot, lambda: not app.status.recording, timeout_s=5.0, what="recording closed")
        await wait_for(pilot, lambda: _closed(path), timeout_s=5.0, what="the file's footer")
        rec = read_series(path, "/mavlink/rx/ATTITUDE", ["time_boot_ms", "roll", "pitch", "yaw", "rollspeed"])
        t, v = app.live_store.series("ATTITUDE")
        rt = rec["time_boot_ms"] / 1e3
        common = np.intersect1d(np.round(t, 3), np.round(rt, 3))
        assert len(common) > 25  # the flight's 2 s at 15 Hz, and more
        i = np.searchsorted(np.round(t, 3), common)
        j = np.searchsorted(np.round(rt, 3), common)
        assert np.array_equal(v[i, 0], rec["roll"][j])
        assert np.array_equal(v[i, 1], rec["pitch"][j])
        assert np.array_equal(v[i, 3], rec["rollspeed"][j])
        # the end-of-flight table is the recording's answer, exactly: the same reference the vehicle
        # flew (the setpoints sent, held from their arrival), the same samples, the same metrics
        flight = flights_from_recording(path)[-1]
        want = flight_result(flight, "telemetry").metrics
        assert flight.scenario == "tui-short" and flight.complete and want.samples > 25
        assert (r.metrics.samples, r.metrics.skipped_nonfinite) == (want.samples, want.skipped_nonfinite)
        assert r.metrics.to_json() == want.to_json()


def _closed(path: Path) -> bool:
    from gcs.logread import check_mcap_file

    try:
        return check_mcap_file(path)[1]
    except Exception:
        return False


@async_test
async def test_lost_link_shown(tmp_path):
    """A vehicle that vanishes is shown lost (after STALE_S of silence: test_tui_units.py)."""
    s = start_sitl(lockstep=True)
    try:
        app, eng = _app(s.connection_string, tmp_path, child=True)
        async with app.run_test(size=(80, 24)) as pilot:
            await _connected(pilot, app, eng)
            assert app.status.link == "ok"
            s.kill()
            await wait_for(pilot, lambda: app.status.link == "lost", timeout_s=20.0, what="LINK LOST")
            from gcs.tui.widgets.status import StatusBar

            assert "LINK LOST" in app.screen.query_one(StatusBar).render().plain
    finally:
        s.stop()


@async_test
async def test_failsafe_shown_from_the_heartbeat(tmp_path):
    """The setpoint stream stops: the vehicle's HEARTBEAT says why (custom_mode bits), the status bar
    shows it, and it clears when the stream comes back; no STATUSTEXT words are read for it."""
    from gcs.tui.widgets.status import StatusBar

    s = start_sitl(lockstep=False)
    try:
        eng = LocalEngine(connection=s.connection_string, lockstep=False, log_dir=tmp_path, vehicle_timeout_s=10.0)
        app = GroundStationApp(eng, log_dir=tmp_path, auto_compare=False)
        async with app.run_test(size=(100, 30)) as pilot:
            await _connected(pilot, app, eng)
            await pilot.press("a")
            await wait_for(pilot, lambda: app.status.armed is True, timeout_s=10.0, what="armed")
            assert app.status.failsafe_causes == ()
            eng.session.stop_streaming()
            await wait_for(pilot, lambda: "setpoint_timeout" in app.status.failsafe_causes, timeout_s=20.0,
                           what="the setpoint failsafe")
            assert "FAILSAFE setpoint lost" in app.screen.query_one(StatusBar).render().plain
            eng.session.start_manual(0.0, 0.0, 0.0)
            await wait_for(pilot, lambda: app.status.failsafe_causes == (), timeout_s=20.0, what="failsafe cleared")
    finally:
        s.stop()
