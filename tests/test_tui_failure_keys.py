"""The fly screen's failure and link keys against a real SITL child (lockstep), through the real
engine (gcs.engine.session): `f` injects motor 1 WRONG (PARAM_SET SYS_FAILURE_EN = 1, then
MAV_CMD_INJECT_FAILURE), `F` clears the motor failures, `k` sets the next link profile's LINK_*
values; the vehicle's answers and STATUSTEXTs reach the log pane. The help screen lists the keys."""

from __future__ import annotations

from pathlib import Path

from gcs.engine.local import LocalEngine
from gcs.tui.app import GroundStationApp
from gcs.tui.screens.help import keymap_text
from gcs.tui.testing import async_test, start_sitl, wait_for
from protocol.link_profiles import link_profile
from protocol.params import PARAM_SPECS


def _texts(app: GroundStationApp) -> list[str]:
    return [str(e[2]) for e in app.log_history]


def test_the_help_screen_lists_the_failure_and_link_keys():
    text = keymap_text()
    assert "motor 1 at half thrust" in text and "clear the motor failures" in text
    assert "next link profile: perfect, wifi, sik-57k" in text


@async_test
async def test_failure_and_link_keys_reach_the_vehicle(tmp_path: Path):
    s = start_sitl(lockstep=True)
    try:
        eng = LocalEngine(connection=s.connection_string, lockstep=True, log_dir=tmp_path, vehicle_timeout_s=10.0)
        app = GroundStationApp(eng, log_dir=tmp_path, auto_compare=False)
        async with app.run_test(size=(100, 30)) as pilot:
            await wait_for(pilot, lambda: eng.wait_ready(0) and app.status.link == "ok", timeout_s=30.0,
                           what="link ok")
            await wait_for(pilot, lambda: sum(r.value is not None for r in app.param_rows.values())
                           >= len(PARAM_SPECS), timeout_s=20.0, what="the parameter table")
            assert app.param_rows["SYS_FAILURE_EN"].value == 0  # the vehicle's default: injection denied
            await pilot.press("f")
            await wait_for(pilot, lambda: any(t == "failure injected: motor 1 WRONG (half thrust)"
                                              for t in _texts(app)), timeout_s=10.0, what="the vehicle's text")
            await wait_for(pilot, lambda: any(t.startswith("motor 1 at half thrust") and "accepted" in t
                                              for t in _texts(app)), timeout_s=10.0, what="the COMMAND_ACK")
            await pilot.press("F")
            await wait_for(pilot, lambda: "failure cleared: motors 1-4" in _texts(app), timeout_s=10.0,
                           what="the motors cleared")
            await pilot.press("k")  # perfect -> wifi
            wifi = link_profile("wifi")
            await wait_for(pilot, lambda: any(t.startswith("link profile wifi") for t in _texts(app)),
                           timeout_s=10.0, what="the link profile's answer")
            assert any(t.startswith("link profile wifi") and "accepted" in t for t in _texts(app)), _texts(app)[-5:]
            # the vehicle's table says so (read back over the link)
            eng.fetch_params()
            await wait_for(pilot, lambda: app.param_rows["LINK_LAT_MS"].value == wifi["LINK_LAT_MS"]
                           and app.param_rows["LINK_LOSS_PCT"].value == wifi["LINK_LOSS_PCT"]
                           and app.param_rows["SYS_FAILURE_EN"].value == 1, timeout_s=20.0,
                           what="the vehicle's LINK_* values")
    finally:
        s.stop()
