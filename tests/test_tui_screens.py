"""The TUI's screens on fixed data (no vehicle): keys, layout, replay, bad files."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.tui.app import GroundStationApp
from gcs.tui.demo import StaticEngine, demo_samples, demo_status, write_demo_recording
from gcs.tui.testing import async_test, wait_for
from gcs.tui.widgets.plots import SignalPlot


@pytest.fixture(scope="module")
def samples():
    return demo_samples(30.0)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return write_demo_recording(tmp_path_factory.mktemp("rec") / "gcs-demo.mcap", seconds=30.0)


def _app(samples, **kw):
    eng = StaticEngine(samples, status=kw.pop("status", demo_status(armed=False)))
    return GroundStationApp(eng, log_clock=False, auto_compare=False, **kw), eng


@async_test
async def test_fly_keys_reach_the_engine(samples):
    app, eng = _app(samples)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_for(pilot, lambda: app.live_store.revision > 0, what="demo data")
        await pilot.press("a", "1", "2", "3", "s", "r", "p", "g", "c", "R")
        await pilot.press("right", "up", "right_square_bracket", "plus", "left")
        await pilot.pause()
        assert ("arm", True) in eng.calls
        assert [c[1] for c in eng.calls if c[0] == "scenario"] == ["paper-1", "paper-2", "paper-3"]
        assert [c[1] for c in eng.calls if c[0] == "disturbance"] == ["roll_weight", "pitch_weight", "gust", "clear"]
        assert ("stop",) in eng.calls and ("record",) in eng.calls
        refs = [c[1:] for c in eng.calls if c[0] == "ref"]
        assert refs[:3] == [(5.0, 0.0, 0.0), (5.0, 5.0, 0.0), (5.0, 5.0, 5.0)]
        assert refs[-1] == (-5.0, 5.0, 5.0)  # step 10 deg after '+'
        await pilot.press("l")
        assert eng.calls[-1] == ("ref", 0.0, 0.0, 0.0)
        # controller dialog: choose PID
        await pilot.press("t")
        await pilot.pause()
        await pilot.press("enter")
        await pilot.pause()
        assert ("controller", "pid") in eng.calls


@async_test
async def test_plot_window_and_views(samples):
    app, _ = _app(samples)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_for(pilot, lambda: app.live_store.revision > 0, what="demo data")
        fly = app.screen
        plots = fly.plots
        assert plots.layout_mode == "single" and len(plots.plots()) == 1
        assert plots.window_s == 20.0
        await pilot.press("comma")
        assert plots.window_s == 10.0
        await pilot.press("full_stop", "full_stop")
        assert plots.window_s == 30.0
        await pilot.press("v")
        await pilot.pause()
        assert plots.plots()[0].group == "rates"
        await pilot.press("v", "v")
        await pilot.pause()
        assert plots.plots()[0].group == "disturbance"
        await pilot.press("x")
        await pilot.pause()
        assert plots.plots()[0].axes == (0,)
        # the plot draws the store's newest window
        p = plots.plots()[0]
        await wait_for(pilot, lambda: p.renders > 0, what="a render")
        assert p.t_end == pytest.approx(app.live_store.t_last)


@async_test
async def test_plot_shows_nan_and_inf_samples_as_gaps():
    """NaN frames (a stretch) and an inf roll and -inf pitch sample: the line breaks there, the y
    axis keeps the finite samples' range, nothing raises."""
    import math

    from gcs.engine.telemetry import Sample

    rows = []
    for k in range(301):  # 20 s of ATTITUDE at 15 Hz, +-5 deg
        t = k / 15.0
        r, p, y = math.radians(5.0 * math.sin(t)), math.radians(-4.0), math.radians(3.0)
        if 8.0 <= t < 10.0:
            r = p = y = math.nan
        if k == 210:
            r = math.inf
        if k == 225:
            p = -math.inf
        rows.append(Sample("ATTITUDE", t, (r, p, y, 0.0, 0.0, 0.0)))
    app, _ = _app(rows)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_for(pilot, lambda: app.live_store.revision > 0, what="the samples")
        plot = app.screen.plots.plots()[0]
        assert plot.group == "attitude"
        await wait_for(pilot, lambda: plot.t_end == app.live_store.t_last == 20.0, what="the samples in the plot")
        await pilot.pause()
        lines = [plot.render_line(i).text for i in range(plot.size.height)]
        body = lines[:-2]  # the plot rows, without the x axis and its labels
        edge = body[0].index("\u2524") if "\u2524" in body[0] else body[0].index("\u2502")
        labels = [float(ln[:edge]) for ln in body if ln[:edge].strip()]
        assert labels and max(abs(v) for v in labels) <= 6.0  # the inf samples did not stretch the axis
        cols = len(body[0]) - edge - 1
        t0, t1 = plot.t_end - plot.window_s, plot.t_end

        def col(t: float) -> int:
            return int(round((t - t0) / (t1 - t0) * (2 * cols - 1))) // 2

        gap = [ln[edge + 1 + c] for ln in body for c in range(col(8.1) + 1, col(9.9))]
        assert gap and all(ch == " " for ch in gap)  # nothing drawn across the NaN stretch
        drawn = [ln[edge + 1 + c] for ln in body for c in range(col(2.0), col(7.0))]
        assert any(ch != " " for ch in drawn)  # the finite samples are drawn


@async_test
async def test_param_rows_go_sent_then_refused_or_accepted(samples):
    from textual.widgets import DataTable

    from gcs.tui.messages import ParamOutcome, ParamSetDone
    from gcs.tui.model import ParamState

    app, eng = _app(samples)
    async with app.run_test(size=(120, 34)) as pilot:
        await wait_for(pilot, lambda: len(app.param_rows) > 50, what="the parameter table")
        await pilot.press("f3")
        await pilot.pause()
        table = app.screen.query_one(DataTable)
        assert app.param_rows["RD_K3"].state is ParamState.NONE

        def answer(name: str) -> str:
            return str(table.get_cell(name, "answer"))

        for name, value, outcome in (("RD_K3", "1e6", ParamOutcome("RD_K3", 1e6, 2.0, False, "out of range")),
                                     ("RD_K1", "3", ParamOutcome("RD_K1", 3.0, 3.0, True))):
            table.move_cursor(row=table.get_row_index(name))
            await pilot.press("enter")
            await pilot.pause()
            inp = app.screen.query_one("#value")
            inp.value = ""
            await pilot.press(*value, "enter")
            asked = ("param", name, float(value))
            await wait_for(pilot, lambda a=asked: bool(eng.calls) and eng.calls[-1] == a, what="PARAM_SET asked")
            assert app.param_rows[name].state is ParamState.SENT and answer(name).startswith("sent ")
            eng.post(ParamSetDone(outcome))
            want = ParamState.ACCEPTED if outcome.accepted else ParamState.REFUSED
            await wait_for(pilot, lambda n=name, w=want: app.param_rows[n].state is w, what=f"{name} {want.value}")
        assert answer("RD_K3") == "REFUSED 1000000" and app.param_rows["RD_K3"].reason == "out of range"
        assert table.get_cell("RD_K3", "value").style == "bold red" and str(table.get_cell("RD_K3", "value")) == "2"
        assert answer("RD_K1") == "accepted" and app.param_rows["RD_K1"].value == 3.0


@pytest.mark.parametrize("size,mode,count", [((80, 24), "single", 1), ((120, 34), "quad", 4), ((160, 48), "grid", 6)])
@async_test
async def test_responsive_layout(samples, size, mode, count):
    app, _ = _app(samples)
    async with app.run_test(size=size) as pilot:
        await wait_for(pilot, lambda: app.live_store.revision > 0, what="demo data")
        await pilot.pause()
        plots = app.screen.plots
        assert plots.layout_mode == mode
        assert len(app.screen.query(SignalPlot)) == count


@async_test
async def test_help_lists_every_key(samples):
    from gcs.tui.screens.help import keymap_text

    text = keymap_text()
    for needle in ("arm / disarm", "paper scenario 2", "a scenario file", "hang the roll weight", "fire the gust",
                   "choose the controller", "start / stop recording", "play / pause", "forward 5 s",
                   "jump to the next event", "edit the parameter", "longer plot window", "faster (0.25x-16x)"):
        assert needle in text
    app, _ = _app(samples)
    async with app.run_test(size=(100, 40)) as pilot:
        await pilot.press("question_mark")
        await pilot.pause()
        assert type(app.screen).__name__ == "HelpScreen"
        await pilot.press("escape")
        await pilot.pause()
        assert app.screen.id == "fly"


@async_test
async def test_replay_seek_speed_pause_step(recording):
    app = GroundStationApp(replay=str(recording), start="replay", log_clock=False)
    async with app.run_test(size=(100, 30)) as pilot:
        scr = app.screen
        await wait_for(pilot, lambda: scr.player is not None and scr.position is not None, what="replay open")
        await wait_for(pilot, lambda: scr.store.t_last is not None and scr.store.t_last > 0.5, what="playback")
        # speed x4 (how far the cursor moves per second of the clock: tests/test_tui_units.py, on an injected clock)
        await pilot.press("plus", "plus")
        assert scr.player.speed == 4.0
        await wait_for(pilot, lambda: scr.store.t_last > 6.0, what="playback at x4 past 6 s")
        # pause, seek +5 s
        await pilot.press("space")
        await wait_for(pilot, lambda: not scr.position.playing, what="pause")
        before = scr.position.position_s
        await pilot.press("right")
        await wait_for(pilot, lambda: abs(scr.position.position_s - (before + 5.0)) < 0.1, what="seek +5 s")
        assert scr.store.t_last == pytest.approx(before + 5.0, abs=0.1)
        # the plots hold the window before the new position (read through the index)
        t, _ = scr.store.series("ATTITUDE")
        assert t[0] >= scr.store.t_last - scr.plots.window_s - 0.1
        await pilot.press("left", "left")
        await wait_for(pilot, lambda: abs(scr.position.position_s - (before - 5.0)) < 0.1, what="seek -10 s")
        # step one frame
        pos = scr.position.cursor_ns
        await pilot.press("full_stop")
        await wait_for(pilot, lambda: scr.position.cursor_ns != pos, what="step")
        assert 0 < scr.position.cursor_ns - pos <= 70_000_000
        # jump to the next event (the 0.2 kg load at 15 s)
        await pilot.press("n")
        await wait_for(pilot, lambda: scr.position.position_s > before - 5.0 + 0.1, what="event jump")
        assert max(r for r in scr.player.read_spans_ns) < 25e9  # windows, never the whole file


@async_test
async def test_replay_feeds_the_same_path_as_live(recording, samples):
    """The replayed plot data are the recorded telemetry, sample for sample."""
    app = GroundStationApp(replay=str(recording), start="replay", log_clock=False, replay_speed=16.0)
    async with app.run_test(size=(80, 24)) as pilot:
        scr = app.screen
        await wait_for(pilot, lambda: scr.position is not None and not scr.position.playing
                       and scr.position.position_s > 29.0, timeout_s=8.0, what="replay to the end")
        t, v = scr.store.series("ATTITUDE")
        want = [s for s in samples if s.source == "ATTITUDE"]
        assert len(t) == len(want)
        assert np.allclose(t, [s.t_s for s in want])
        assert np.allclose(v, [s.values for s in want], atol=1e-6)  # float32 on the wire
        assert app.live_store.revision == 0  # replay never touches the live plots


@pytest.mark.parametrize("kind", ["missing", "not-mcap", "truncated"])
@async_test
async def test_bad_replay_files(tmp_path, kind):
    if kind == "missing":
        path = tmp_path / "gone.mcap"
    elif kind == "not-mcap":
        path = tmp_path / "notes.mcap"
        path.write_text("these are my notes, not a recording\n" * 5)
    else:
        path = write_demo_recording(tmp_path / "killed.mcap", seconds=4.0, truncate=True)
    app = GroundStationApp(replay=str(path), start="replay", log_clock=False)
    async with app.run_test(size=(80, 24)) as pilot:
        scr = app.screen
        await wait_for(pilot, lambda: scr.has_class("failed"), timeout_s=30.0, what="the error panel")
        text = scr.error_text
        recover = scr.query_one("#recover")
        if kind == "missing":
            assert "no such log file" in text and not recover.display
        elif kind == "not-mcap":
            assert "not an MCAP file" in text and not recover.display
        else:
            assert "gcs recover" in text and recover.display
            await pilot.pause()  # the panel laid out: a click before lands where the button is not yet
            await pilot.click("#recover")
            await wait_for(pilot, lambda: not scr.has_class("failed") and scr.store.t_last is not None,
                           timeout_s=30.0, what="the recovered file playing")
            assert scr.path.endswith("killed.recovered.mcap")


@async_test
async def test_log_records_reach_the_log_pane_not_the_terminal(samples):
    import logging

    from gcs.tui.app import logs_into

    root_handlers = logging.getLogger().handlers[:]
    gcs_log = logging.getLogger("gcs")
    app, _ = _app(samples)
    async with app.run_test(size=(80, 24)) as pilot:
        with logs_into(app):
            assert gcs_log.propagate is False  # not up to the terminal's handlers
            logging.getLogger("gcs.link").warning("socket trouble %d", 7)
            await wait_for(pilot, lambda: any("socket trouble 7" == e[2] for e in app.log_history),
                           what="the warning in the log pane, in words, without the module's name")
        assert gcs_log.propagate is True and not gcs_log.handlers
    assert logging.getLogger().handlers == root_handlers  # the root logger untouched
