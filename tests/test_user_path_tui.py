"""The TUI's points of the user-path issue, one test (or a few) per point, named after it.

Real things where they run: `gcs` in a subprocess or in tmux (its own embedded SITL),
real SITL children, real recordings written by `gcs fly --lockstep`, real UDP on
127.0.0.1. Deadlines bound a hang; nothing here measures speed.
"""

from __future__ import annotations

import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from waits import wait_until

from gcs.tui.app import GroundStationApp, engine_kwargs
from gcs.tui.demo import StaticEngine, demo_status, write_demo_recording
from gcs.tui.messages import PlotOrigin, ScenarioFinished, ScenarioResult
from gcs.tui.testing import async_test, start_sitl, wait_for
from protocol.results import flight_metrics

ROOT = Path(__file__).resolve().parent.parent

SHORT_TOML = """
name = "short"
title = "user-path test: roll step"
duration_s = 4.0
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 0.5
end_s = 3.0
value_deg = 8.0
"""


def _gcs(*args: str, timeout_s: float = 120.0, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "gcs", *args], capture_output=True, text=True, timeout=timeout_s,
                          env=env, cwd=str(cwd or ROOT))


@pytest.fixture(scope="module")
def lockstep_recording(tmp_path_factory) -> Path:
    """A real lockstep recording: `gcs fly --lockstep` of a 4 s scenario."""
    d = tmp_path_factory.mktemp("lockstep")
    scen = d / "short.toml"
    scen.write_text(SHORT_TOML)
    res = _gcs("fly", "--scenario", str(scen), "--lockstep", "--log-dir", str(d), "--no-sitl-log", "--no-progress")
    assert res.returncode == 0, res.stderr
    (path,) = d.glob("gcs-*.mcap")
    return path


# --- `gcs replay` of a bad file: one line, exit 1 ---------------------------------------------


@pytest.mark.parametrize("kind", ["missing", "not-mcap", "cut"])
def test_replay_missing_file_one_line_exit_1(tmp_path, kind):
    if kind == "missing":
        path = tmp_path / "missing.mcap"
    elif kind == "not-mcap":
        path = tmp_path / "notes.mcap"
        path.write_text("not a recording\n")
    else:
        path = write_demo_recording(tmp_path / "killed.mcap", seconds=3.0, truncate=True)
    res = _gcs("replay", str(path), timeout_s=60.0)
    assert res.returncode == 1
    assert res.stdout == ""  # no TUI was drawn
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gcs: ") and str(path) in lines[0], res.stderr
    assert "Traceback" not in res.stderr
    if kind == "cut":
        assert "gcs recover" in lines[0]  # what to do


# --- F4 on the recording being written -----------------------------------------------------------


class _RecordingEngine(StaticEngine):
    """The demo engine, recording to `path` (the file a running recorder has on disk)."""

    def __init__(self, path: Path) -> None:
        super().__init__(status=demo_status(armed=False, scenario=""))
        self.path = path

    @property
    def recording(self) -> str:
        return str(self.path)


@async_test
async def test_live_recording_shown_as_live_never_offered_for_recovery(tmp_path):
    from textual.widgets import OptionList

    from gcs.tui.screens.dialogs import LogPicker
    from gcs.tui.screens.replay import ReplayBar

    logs = tmp_path / "logs"
    logs.mkdir()
    # on disk a recording being written is whole chunks and no footer, as a killed writer's
    live = write_demo_recording(logs / "gcs-20990101T000000Z.mcap", seconds=6.0, truncate=True)
    app = GroundStationApp(_RecordingEngine(live), log_clock=False, auto_compare=False, log_dir=logs)
    async with app.run_test(size=(120, 36)) as pilot:
        await pilot.press("f4")
        await wait_for(pilot, lambda: isinstance(app.screen, LogPicker)
                       and app.screen.query_one(OptionList).option_count == 1, what="the picker's list")
        label = str(app.screen.query_one(OptionList).get_option_at_index(0).prompt)
        assert "recording now" in label and "recover" not in label
        await pilot.press("enter")
        scr = app.get_screen("replay")
        await wait_for(pilot, lambda: scr.player is not None and scr.live, what="the live recording playing")
        assert not scr.has_class("failed")  # no error box, no recovery offered
        assert "RECORDING" in scr.query_one(ReplayBar).render().plain
        await wait_for(pilot, lambda: scr.store.t_last is not None, what="its telemetry")
        tmp = scr._tmp
    assert sorted(p.name for p in logs.iterdir()) == [live.name]  # nothing written beside it
    assert tmp is not None and not Path(tmp).exists()  # its readable copy went with the screen


@async_test
async def test_cut_recording_not_live_still_offers_recovery(tmp_path):
    from textual.widgets import OptionList

    logs = tmp_path / "logs"
    logs.mkdir()
    cut = write_demo_recording(logs / "gcs-killed.mcap", seconds=3.0, truncate=True)
    app = GroundStationApp(StaticEngine(), log_clock=False, auto_compare=False, log_dir=logs)
    async with app.run_test(size=(120, 36)) as pilot:
        await pilot.press("f4")
        await wait_for(pilot, lambda: app.screen.query(OptionList)
                       and app.screen.query_one(OptionList).option_count == 1, what="the picker's list")
        assert "no footer" in str(app.screen.query_one(OptionList).get_option_at_index(0).prompt)
        await pilot.press("enter")
        scr = app.get_screen("replay")
        await wait_for(pilot, lambda: scr.has_class("failed"), what="the error panel")
        assert scr.recoverable and not scr.live and scr.path == str(cut)


# --- a lockstep recording replays on the vehicle's clock, x axis since arming -------------------------


def test_vehicle_clock_maps_a_faster_vehicle():
    from gcs.engine.replay import VehicleClock

    log = np.arange(0, 1_000_000_001, 100_000_000, dtype=np.int64) + 5_000_000_000
    veh = (log - 5_000_000_000) * 5  # the vehicle runs five times the wall's rate
    c = VehicleClock(log, veh, 5_000_000_000)
    assert c.vehicle_at(5_500_000_000) == 2_500_000_000
    assert c.log_at(2_500_000_000) == 5_500_000_000
    assert c.log_at(c.vehicle_at(5_123_456_789)) == pytest.approx(5_123_456_789, abs=2)


def test_lockstep_replay_runs_on_the_vehicle_clock(lockstep_recording):
    from gcs.engine.replay import ReplayPlayer, ReplaySource
    from gcs.logread import read_columns

    att = read_columns(lockstep_recording, {"/mavlink/rx/ATTITUDE": ["time_boot_ms"]})["/mavlink/rx/ATTITUDE"]
    vehicle_span_s = (att["time_boot_ms"][-1] - att["time_boot_ms"][0]) / 1e3
    src = ReplaySource(lockstep_recording)
    try:
        assert src.armings_s and 0.0 < src.armings_s[0] < 2.0  # the Armed event's vehicle time
        got = []
        p = ReplayPlayer(src, lambda kind, *a: got.append((kind, a)), playing=True)
        p.advance(0.0)
        pos0 = p.position()
        # the recording's length is the vehicle's flight (4 s and the time before arming), whatever
        # the wall took; before the first ATTITUDE and after the last the player's clock runs at the
        # wall's rate (VehicleClock), so those stretches (connecting, arming; disarming) add their wall
        # time, which a loaded machine stretches: taken from the recording, not bounded here
        att_log_ns = att["log_time_ns"]
        outside_s = ((int(att_log_ns[0]) - pos0.start_ns) + (pos0.end_ns - int(att_log_ns[-1]))) / 1e9
        assert outside_s >= 0.0
        assert pos0.duration_s == pytest.approx(vehicle_span_s + outside_s, abs=1e-6)
        assert pos0.duration_s >= 4.0
        for _ in range(20):
            p.advance(0.1)  # 2 s of the player's clock at x1
        pos = p.position()
        assert pos.position_s == pytest.approx(2.0, abs=1e-6)  # 2 s of vehicle time, not of log time
        shown = [s.t_s for kind, a in got if kind == "samples" for s in a[0] if s.source == "ATTITUDE"]
        assert shown and max(shown) <= pos.vehicle_ns / 1e9 + 1e-9
        assert max(shown) > pos.vehicle_ns / 1e9 - 0.2  # everything up to the cursor on the vehicle clock
        assert pos.armed and pos.origin_s == src.armings_s[0]
        assert pos.since_origin_s == pytest.approx(pos.vehicle_ns / 1e9 - src.armings_s[0])
    finally:
        src.close()


def _x_labels(plot) -> str:
    return plot.render_line(plot.size.height - 1).text


@async_test
async def test_plot_x_axis_counts_from_arming():
    from gcs.tui.demo import demo_samples

    app = GroundStationApp(StaticEngine(demo_samples(30.0)), log_clock=False, auto_compare=False, plot_fps=0)
    async with app.run_test(size=(100, 30)) as pilot:
        plots = app.screen.plots
        await wait_for(pilot, lambda: app.live_store.t_last is not None and app.live_store.t_last > 29.0,
                       what="the telemetry")
        plots.tick(force=True)
        await pilot.pause()
        before = [float(x) for x in _x_labels(plots.plots()[0]).split()]
        assert max(before) >= 20.0  # vehicle time since boot: the window ends near 30 s
        app.post_message(PlotOrigin(10.0))  # the vehicle armed at 10 s
        await wait_for(pilot, lambda: app.live_store.origin_s == 10.0, what="the origin")
        plots.tick(force=True)
        await pilot.pause()
        after = [float(x) for x in _x_labels(plots.plots()[0]).split()]
        assert after == [x - 10.0 for x in before], (before, after)  # seconds since arming


@async_test
async def test_replay_screen_bar_shows_vehicle_clock(lockstep_recording):
    from gcs.tui.screens.replay import ReplayBar

    app = GroundStationApp(replay=str(lockstep_recording), start="replay", log_clock=False, replay_playing=False)
    async with app.run_test(size=(100, 30)) as pilot:
        scr = app.screen
        await wait_for(pilot, lambda: scr.player is not None and scr.position is not None, what="the player")
        scr.player.seek(scr.player.source.clock.log_at(int(3.0e9)))
        await wait_for(pilot, lambda: scr.position.vehicle_ns >= 2.9e9, what="the seek")
        bar = scr.query_one(ReplayBar).render().plain
        assert "vehicle clock" in bar and "armed +" in bar
        assert scr.store.origin_s == scr.player.source.armings_s[0]


# --- pickers filter as you type and open what is highlighted ----------------------------------


@async_test
async def test_scenario_picker_filters_as_you_type_and_enter_runs_highlighted():
    eng = StaticEngine(status=demo_status(armed=False, scenario=""))
    app = GroundStationApp(eng, log_clock=False, auto_compare=False)
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.press("o")
        await pilot.pause()
        await pilot.press("3")  # no Tab first: the typing filters the list
        await pilot.pause()
        await pilot.press("enter")
        await wait_for(pilot, lambda: eng.calls, what="the scenario call")
        assert eng.calls == [("scenario", "paper-3")]


@async_test
async def test_scenario_picker_arrows_move_the_highlight():
    eng = StaticEngine(status=demo_status(armed=False, scenario=""))
    app = GroundStationApp(eng, log_clock=False, auto_compare=False)
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.press("o")
        await pilot.pause()
        await pilot.press(*"paper", "down", "enter")
        await wait_for(pilot, lambda: eng.calls, what="the scenario call")
        assert eng.calls == [("scenario", "paper-2")]


@async_test
async def test_log_picker_first_enter_opens_highlighted(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    a = write_demo_recording(logs / "gcs-20990101T000000Z.mcap", seconds=2.0)
    b = write_demo_recording(logs / "gcs-20990102T000000Z.mcap", seconds=2.0)
    os.utime(a, (time.time() - 60, time.time() - 60))  # b is the newest
    app = GroundStationApp(StaticEngine(), log_clock=False, auto_compare=False, log_dir=logs)
    async with app.run_test(size=(120, 36)) as pilot:
        await pilot.press("f4")
        await wait_for(pilot, lambda: "recording(s)" in str(app.screen.query_one("#hint").render())
                       or app.screen.query("#choices") and app.screen.query_one("#choices").option_count == 2,
                       what="the list")
        await pilot.press("enter")  # the first Enter opens the highlighted (newest) one
        await wait_for(pilot, lambda: app.screen.id == "replay" and app.screen.path == str(b), what="b open")
        await pilot.press("o")
        await wait_for(pilot, lambda: app.screen.query("#choices")
                       and app.screen.query_one("#choices").option_count == 2, what="the list again")
        await pilot.press(*"0101")  # filters down to a
        await pilot.pause()
        assert app.screen.query_one("#choices").option_count == 1
        await pilot.press("enter")
        await wait_for(pilot, lambda: app.screen.id == "replay" and app.screen.path == str(a), what="a open")


# --- nothing the TUI started outlives it -------------------------------------------------------------


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out.append(int(d))
    return out


def _descendants(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        for c in _children(todo.pop()):
            found.append(c)
            todo.append(c)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def test_kill_9_of_the_tui_leaves_no_engine_or_sitl(tmp_path):
    test_tmux = pytest.importorskip("test_tui_tmux")
    if test_tmux.TMUX is None:
        pytest.skip("tmux is not installed")
    cmd = (f"unset COLUMNS LINES; cd {shlex.quote(str(ROOT))} && exec env PYTHONPATH=. "
           f"{shlex.quote(sys.executable)} -m gcs --lockstep --log-dir {shlex.quote(str(tmp_path / 'logs'))}")
    pane = test_tmux.Pane(cmd, 100, 30, tmp_path / "exit-status")
    try:
        pane.wait("LINK OK", 90.0)
        tui = int(pane._tmux("display-message", "-p", "-t", pane.name, "#{pane_pid}").strip())
        assert "-m gcs" in _cmdline(tui)
        started = _descendants(tui)
        names = " | ".join(_cmdline(p) for p in started)
        assert any("spawn_main" in _cmdline(p) for p in started), names  # the engine child
        assert any("-m sitl" in _cmdline(p) for p in started), names  # its SITL grandchild
        os.kill(tui, signal.SIGKILL)
        wait_until(lambda: not any(_alive(p) for p in started), 15.0, poll_s=0.1)
        left = [f"{p}: {_cmdline(p)}" for p in started if _alive(p)]
        assert not left, f"still running 15 s after kill -9 of the TUI: {left}"
    finally:
        pane.close()


# --- no vehicle: keep trying, say so in words, show it ----------------------------------------------


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@async_test
async def test_no_vehicle_keeps_trying_and_says_so_in_words(tmp_path):
    from gcs.embedded import EmbeddedSitl
    from gcs.engine.local import LocalEngine
    from gcs.tui.widgets.status import StatusBar, status_lines

    port = _free_udp_port()
    conn = f"udpout:127.0.0.1:{port}"
    eng = LocalEngine(connection=conn, lockstep=True, log_dir=tmp_path, vehicle_timeout_s=1.0)
    app = GroundStationApp(eng, log_dir=tmp_path, auto_compare=False, log_clock=False)
    sitl = None
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            await wait_for(pilot, lambda: any("no vehicle yet" in e[2] for e in app.log_history), timeout_s=20.0,
                           what="the words for no vehicle")
            said = next(e[2] for e in app.log_history if "no vehicle yet" in e[2])
            assert conn in said and "still trying" in said and "python -m sitl" in said
            assert not any(e[2].startswith(("gcs.", "logio.", "protocol.")) for e in app.log_history)
            await wait_for(pilot, lambda: "waiting for a vehicle" in app.status.link_text, timeout_s=5.0,
                           what="the status bar's words")
            assert app.status.link == "connecting" and not eng.start_error  # not given up
            first = status_lines(app.status).plain.split("\n")[0]
            assert first.startswith(" LINK WAITING  waiting for a vehicle on " + conn) and len(first) <= 100
            bar = app.screen.query_one(StatusBar)  # what the 100-column screen shows, the words whole
            await wait_for(pilot, lambda: "LINK WAITING  waiting for a vehicle on " + conn + " (no HEARTBEAT"
                           in bar.render().plain.split("\n")[0], timeout_s=5.0, what="the bar's words")
            assert bar.size.width >= 100
            # the vehicle comes up later on that port: the link, still trying, finds it
            sitl = EmbeddedSitl(lockstep=True, log_dir=None, port=port).start()
            await wait_for(pilot, lambda: app.status.link == "ok", timeout_s=30.0, what="LINK OK")
            assert any("vehicle found" in e[2] for e in app.log_history)
    finally:
        if sitl is not None:
            sitl.stop()


# --- q while armed asks; the end-of-flight table where it can be read; flights side by side --------


@async_test
async def test_quit_while_armed_asks_first():
    from gcs.tui.screens.dialogs import ConfirmQuit

    app = GroundStationApp(StaticEngine(status=demo_status(armed=True)), log_clock=False, auto_compare=False)
    async with app.run_test(size=(100, 30)) as pilot:
        await wait_for(pilot, lambda: app.status.armed is True, what="armed")
        await pilot.press("q")
        await wait_for(pilot, lambda: isinstance(app.screen, ConfirmQuit), what="the question")
        assert "paper-2" in str(app.screen.query_one("Label").render())
        await pilot.press("n")
        await wait_for(pilot, lambda: not isinstance(app.screen, ConfirmQuit), what="the question gone")
        assert app.is_running
        await pilot.press("q")
        await wait_for(pilot, lambda: isinstance(app.screen, ConfirmQuit), what="the question again")
        await pilot.press("y")
        await wait_for(pilot, lambda: not app.is_running, what="the exit")


@async_test
async def test_quit_while_disarmed_quits_at_once():
    app = GroundStationApp(StaticEngine(status=demo_status(armed=False, scenario="")), log_clock=False,
                           auto_compare=False)
    async with app.run_test(size=(100, 30)) as pilot:
        await wait_for(pilot, lambda: app.status.armed is False, what="disarmed")
        await pilot.press("q")
        await wait_for(pilot, lambda: not app.is_running, what="the exit")


def _result(controller: str, ok: bool = True, manual: tuple[str, ...] = (), error: str = "") -> ScenarioResult:
    from protocol.results import FlightSeries

    t = np.arange(0, 2.0, 0.066)
    eta = np.stack([np.sin(t) * 0.01, t * 0.0, t * 0.0], axis=1)
    metrics = flight_metrics(FlightSeries(t_s=t, eta_rad=eta, eta_ref_rad=np.zeros_like(eta)))
    return ScenarioResult(scenario="paper-2", title="weights", controller=controller, preset="paper", ok=ok,
                          metrics=metrics, error=error, manual=manual)


@async_test
async def test_end_of_flight_table_shown_on_the_comparison_screen_even_when_it_failed():
    app = GroundStationApp(StaticEngine(status=demo_status(armed=False, scenario="")), log_clock=False,
                           auto_compare=True)
    async with app.run_test(size=(120, 40)) as pilot:
        app.post_message(ScenarioFinished(_result("rdcdrc", ok=False, error="link lost at 12.0 s")))
        await wait_for(pilot, lambda: app.screen.id == "compare", what="the comparison screen")
        text = str(app.screen.query_one("#tables").render())
        assert "link lost at 12.0 s" in text and "max |e| (deg)" in text
        pane_lines = [e[2] for e in app.log_history if "scenario paper-2" in e[2] or "Axis" in e[2]]
        assert len(pane_lines) == 1 and "F5" in pane_lines[0]  # one line there, the table here


def test_flights_side_by_side_marks_flights_changed_by_hand():
    from gcs.tui.screens.compare import BY_HAND_MARK, comparison_tables, flights_side_by_side

    results = [_result("pid"), _result("cdrc"), _result("rdcdrc", manual=("gust (by hand): accepted",))]
    text = flights_side_by_side(results)
    head = text.splitlines()[0]
    assert head.index("PID") < head.index("CDRC") < head.index("RDCDRC")  # one column per flight, one line
    assert f"RDCDRC{BY_HAND_MARK}" in head and f"PID{BY_HAND_MARK}" not in head
    assert "max |e| deg roll" in text and "RMS u_D yaw" not in text.splitlines()[0]
    (table,) = comparison_tables(results)  # the paper's layout leaves the hand-changed flight out
    assert "RDCDRC" not in table and "PID" in table and "CDRC" in table


@async_test
async def test_flight_with_a_gust_by_hand_is_marked(tmp_path):
    """A real flight (SITL, lockstep): a gust fired by hand during the scenario marks its result."""
    from gcs.engine.local import LocalEngine
    from gcs.engine.player import FlightState
    from gcs.tui.screens.compare import BY_HAND_MARK

    scen = tmp_path / "short.toml"
    scen.write_text(SHORT_TOML)
    s = start_sitl(lockstep=True)
    try:
        # the 4 s flight paced at real time: flown as fast as lockstep goes it is over in a few hundred
        # milliseconds, and a busy machine's key press came after its end (seen once in a full run)
        eng = LocalEngine(connection=s.connection_string, lockstep=True, log_dir=tmp_path, vehicle_timeout_s=10.0,
                          scenario_dirs=(str(tmp_path),),  # where its scenario file is (gcs --scenario-dir)
                          session_config={"flight_real_time_factor": 1.0})
        app = GroundStationApp(eng, log_dir=tmp_path, auto_compare=True, log_clock=False)
        async with app.run_test(size=(120, 40)) as pilot:
            await wait_for(pilot, lambda: eng.wait_ready(0) and app.status.link == "ok", timeout_s=30.0,
                           what="link ok")
            eng.run_scenario(str(scen))
            # armed and playing: a gust pressed while the flight still arms (PREARM) is refused
            await wait_for(pilot, lambda: eng.session is not None and eng.session.player is not None
                           and eng.session.player.state is FlightState.PLAYING, timeout_s=10.0,
                           what="the scenario playing")
            await pilot.press("g")
            await wait_for(pilot, lambda: app.results, timeout_s=40.0, what="the scenario's end")
            r = app.results[-1]
            assert r.ok and r.by_hand and any("gust" in m for m in r.manual), (r.manual, app.log_history)
            # the screen's tables are filled after it is shown: wait for them, not for the screen alone
            def tables() -> str:  # "" until the comparison screen is shown and composed
                from textual.css.query import NoMatches

                try:
                    return str(app.screen.query_one("#tables").render()) if app.screen.id == "compare" else ""
                except NoMatches:
                    return ""

            await wait_for(pilot, lambda: bool(tables()), what="the comparison screen's tables")
            assert BY_HAND_MARK in tables()
    finally:
        s.stop()


# --- the help screen agrees with what the keys do; the TUI's SITL logs like `gcs fly`'s --------------


def test_help_says_scenarios_start_disarmed():
    from gcs.tui.screens.help import keymap_rows

    rows = {what for screen, key, what in keymap_rows() if screen == "fly" and key in ("1", "2", "3")}
    assert len(rows) == 3 and all("from disarmed" in w and "arms the vehicle itself" in w for w in rows)
    arm = next(w for screen, key, what in keymap_rows() for w in [what] if screen == "fly" and key == "a")
    assert "not needed for a scenario" in arm


def test_tui_embedded_sitl_writes_its_onboard_log_like_gcs_fly(tmp_path):
    from gcs.cli import parse_args

    kw = engine_kwargs(parse_args(["--log-dir", str(tmp_path)]))
    assert kw["sitl_log_dir"] == str(tmp_path)
    assert engine_kwargs(parse_args(["--sitl-log-dir", "elsewhere"]))["sitl_log_dir"] == "elsewhere"
    assert engine_kwargs(parse_args(["--no-sitl-log"]))["sitl_log_dir"] is None
