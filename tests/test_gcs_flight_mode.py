"""The ground station reads the vehicle's flight mode and failsafe causes from MAVLink fields
(docs/link.md, "Flight modes"): a real SITL's HEARTBEAT custom_mode and SYS_STATUS health bits,
through gcs.link.LinkClient into LinkHealth, the status snapshot and the TUI's status bar."""

from __future__ import annotations

import time

from mavclient import SitlProcess
from pymavlink.dialects.v20 import common as mav
from waits import wait_until

from gcs.engine.session import SET_MODE_OFFBOARD, offboard_then_arm
from gcs.link import LinkClient
from gcs.tui.demo import demo_status
from gcs.tui.widgets.status import status_lines
from protocol import telemetry as tm


def _wait(cond, timeout_s: float = 15.0) -> bool:
    return wait_until(cond, timeout_s)


def test_the_status_bar_shows_the_mode_or_the_failsafe_in_its_place():
    # line 1 shows the mode short (OFFB, STAB) so it fits 80 columns beside the link's figures
    assert " OFFB sp " in status_lines(demo_status(flight_mode="OFFBOARD")).plain.split("\n")[0]
    assert " STAB sp " in status_lines(demo_status(flight_mode="STABILIZED")).plain.split("\n")[0]
    line = status_lines(demo_status(flight_mode="STABILIZED", failsafe_causes=("setpoint_timeout",))).plain
    assert "FAILSAFE setpoint lost" in line and "STAB" not in line.split("\n")[0]
    assert all(len(x) <= 80 for x in status_lines(demo_status(flight_mode="STABILIZED")).plain.split("\n")[:1])


def test_link_reads_the_mode_and_the_setpoint_failsafe_from_a_real_sitl(tmp_path):
    with SitlProcess("--listen", "127.0.0.1:0", "--no-log", stderr_path=tmp_path / "sitl.err") as s, \
            LinkClient(f"udpout:{s.addr[0]}:{s.addr[1]}") as link:
        assert link.wait_vehicle(15.0)
        assert _wait(lambda: link.health().flight_mode == "STABILIZED")
        refused = link.command(mav.MAV_CMD_DO_SET_MODE, SET_MODE_OFFBOARD, 1.0, 3).result(10.0)
        assert refused.result == mav.MAV_RESULT_DENIED  # no setpoint stream yet
        t_ms = 0

        def stream(n: int) -> None:
            nonlocal t_ms
            for _ in range(n):
                link.send(tm.setpoint_message(t_ms, (0.0, 0.0, 0.0), 0.291))
                t_ms += 5
                time.sleep(0.005)  # sleep-ok: the 200 Hz setpoint stream's pace

        stream(20)
        assert offboard_then_arm(link, 1.0, 3).result(10.0).accepted
        assert _wait(lambda: (stream(10) or link.health().flight_mode == "OFFBOARD") and link.health().armed)
        assert link.health().failsafe_causes == ()
        # the stream stops: the vehicle falls back to STABILIZED, CRITICAL, the stream's health bit clear
        assert _wait(lambda: link.health().failsafe_causes == ("setpoint_timeout",))
        assert link.health().flight_mode == "STABILIZED" and link.health().system_status == mav.MAV_STATE_CRITICAL
        # it comes back: OFFBOARD again, no failsafe
        assert _wait(lambda: stream(10) or link.health().failsafe_causes == ())
        assert _wait(lambda: stream(10) or link.health().flight_mode == "OFFBOARD")
        assert link.arm(False, 1.0, 3).result(10.0).accepted
