"""Snapshots (pytest-textual-snapshot) of the fly, parameter and replay screens at 80x24 and 160x48.

Deterministic: fixed demo data (an offline flight of paper-2), no clock in the log pane,
no link, the replay paused at a fixed position. `--snapshot-update` regenerates them.
"""

from __future__ import annotations

import asyncio
import time

import pytest

from gcs.tui.app import GroundStationApp
from gcs.tui.demo import StaticEngine, demo_samples, write_demo_recording
from gcs.tui.messages import ParamOutcome, ParamSetDone

SIZES = [(80, 24), (160, 48)]


@pytest.fixture(scope="module")
def samples():
    return demo_samples(30.0)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return write_demo_recording(tmp_path_factory.mktemp("snap") / "gcs-demo.mcap", seconds=30.0)


async def _until(pilot, pred, timeout_s=10.0):
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout_s
        await pilot.pause(0.05)


def _fly_app(samples):
    return GroundStationApp(StaticEngine(samples), log_clock=False, auto_compare=False)


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_fly_screen(snap_compare, samples, size):
    app = _fly_app(samples)

    async def ready(pilot):
        await _until(pilot, lambda: app.live_store.revision > 0 and all(p.renders for p in app.screen.plots.plots()))
        await pilot.pause()

    assert snap_compare(app, terminal_size=size, run_before=ready)


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_params_screen(snap_compare, samples, size):
    app = _fly_app(samples)

    async def ready(pilot):
        await _until(pilot, lambda: len(app.param_rows) > 50)
        app.post_message(ParamSetDone(ParamOutcome("CTRL_TYPE", 0.0, 2.0, False,
                                                   "PARAM_SET refused: CTRL_TYPE: cannot change the controller "
                                                   "or its preset while armed (disarm first)")))
        app.post_message(ParamSetDone(ParamOutcome("RD_K3", 2.5, 2.5, True)))
        await pilot.pause()
        await pilot.press("f3")
        await pilot.pause()
        app.clear_notifications()
        await pilot.pause()

    assert snap_compare(app, terminal_size=size, run_before=ready)


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_replay_screen(snap_compare, recording, size):
    app = GroundStationApp(replay=str(recording), start="replay", log_clock=False, replay_playing=False)

    async def ready(pilot):
        scr = app.screen
        await _until(pilot, lambda: scr.player is not None and scr.position is not None)
        scr.player.seek(scr.player.source.start_ns + 18_000_000_000)
        await _until(pilot, lambda: scr.position.position_s > 17.9 and scr.store.t_last is not None
                     and scr.store.t_last > 17.0)
        await asyncio.sleep(0.3)
        await _until(pilot, lambda: all(p.renders for p in scr.plots.plots()))
        await pilot.pause()

    assert snap_compare(app, terminal_size=size, run_before=ready)
