"""The ground station shows the link as it is (docs/link-gcs.md).

The vehicle's own setpoint counters (DEBUG_VECT SPRX, protocol.telemetry.SetpointRxWindow) by hand;
the GCS's view of them and of the telemetry cadence from real packed frames; a lockstep `gcs fly`
whose recorded SPRX figures equal, frame by frame, what the recorded setpoint stamps predict; a
short real-time `gcs fly` whose recording holds the `link_stats` events; the TUI's status bar
against a real lockstep SITL.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from gcs_procs import run_gcs
from pymavlink.dialects.v20 import common as mav

from gcs.events import LinkStats
from gcs.link import LinkClient, LinkViewTracker
from gcs.logread import read_events
from logio.reader import iter_messages, open_log
from protocol import telemetry as tm

MS = 1_000_000

SHORT = """
name = "link-view-short"
title = "a short roll step"
duration_s = 3.0
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 0.3
end_s = 2.5
value_deg = 5.0
"""


# --- the vehicle's counters ---------------------------------------------------------------------


def test_setpoint_window_counts_the_last_second_of_vehicle_time():
    w = tm.SetpointRxWindow()
    assert w.snapshot(0) == tm.SetpointRx(0.0, None, 0)
    for k in range(1, 301):  # a setpoint every 5 ms from 5 ms to 1.5 s
        w.on_setpoint(5 * k * MS, True)
    # at 1.5 s: arrivals in (0.5 s, 1.5 s] = 505 ... 1500 ms, 200 of them; the last one 0 ms old
    assert w.snapshot(1500 * MS) == tm.SetpointRx(200.0, 0.0, 0)
    # 3 ms later (503, 1503] still holds 505 ... 1500: 200; age 3 ms
    assert w.snapshot(1503 * MS) == tm.SetpointRx(200.0, 3.0, 0)
    w.on_setpoint(1505 * MS, False)  # refused: counted apart, the age stays the last accepted one's
    # (506, 1506]: 510 ... 1500 = 199
    assert w.snapshot(1506 * MS) == tm.SetpointRx(199.0, 6.0, 1)
    # the stream stops: the window empties on vehicle time alone
    assert w.snapshot(2600 * MS) == tm.SetpointRx(0.0, 1100.0, 1)


def test_sprx_is_a_real_debug_vect_and_never_nan():
    link = mav.MAVLink(None, 1, 1)
    for rx, y in ((tm.SetpointRx(200.0, 3.0, 2), 3.0), (tm.SetpointRx(0.0, None, 0), -1.0)):
        raw = tm.setpoint_rx_message(rx, 1_234_567 * 1000).pack(link)
        back = mav.MAVLink(None, 255, 190).decode(bytearray(raw))
        assert back.get_type() == "DEBUG_VECT" and back.name == tm.SETPOINT_RX_NAME
        assert (back.time_usec, back.x, back.y, back.z) == (1_234_567, rx.rate_hz, y, float(rx.refused))
        assert all(math.isfinite(v) for v in (back.x, back.y, back.z))


# --- the ground station's view ------------------------------------------------------------------


def test_tracker_counts_bundles_lost_from_the_66_ms_cadence():
    tr = LinkViewTracker()
    for k in range(100):
        if k not in (40, 41, 95):  # three bundles lost
            tr.on_bundle(66 * k)
    v = tr.view([])
    assert (v.telemetry_bundles, v.telemetry_lost) == (97, 3)
    assert v.telemetry_total_loss_pct == pytest.approx(3.0)
    # the recent window: bundles 70..99 (30 expected), 95 missing
    assert v.telemetry_loss_pct == pytest.approx(100 / 30)
    assert v.telemetry_rate_hz == pytest.approx(29 / (30 * 0.066))
    tr.on_bundle(66 * 95)  # late, out of order: no longer lost
    tr.on_bundle(66 * 95)  # and a duplicate counts once
    v = tr.view([0.8, 1.0, 1.2])
    assert (v.telemetry_bundles, v.telemetry_lost, v.telemetry_loss_pct) == (98, 2, 0.0)
    assert v.latency_ms == pytest.approx(0.5)  # the median round trip / 2
    # the vehicle restarts (its clock goes back): a new stretch, the old one's figures kept
    for k in range(10):
        tr.on_bundle(66 * k)
    v = tr.view([])
    assert (v.telemetry_bundles, v.telemetry_lost) == (108, 2)
    # another autopilot's cadence: no loss figure rather than a wrong one
    other = LinkViewTracker()
    other.on_bundle(50)
    assert other.view([]).telemetry_loss_pct is None


def test_tracker_streaming_figures_leave_out_the_ramp_and_the_tail():
    tr = LinkViewTracker()
    t_us = 0
    for i in range(40):  # bundles while setpoints stream: the first second's ramp, then 200/s
        t_us = 66_000 * i
        tr.on_setpoint_rx(t_us, min(200.0, t_us / 5000), 2.0 + i % 3, 0)
    for i in range(40, 45):  # the stream stopped: the age grows, the rate falls
        t_us = 66_000 * i
        tr.on_setpoint_rx(t_us, 180.0 - 10 * (i - 40), 66.0 * (i - 39) + 100, 0)
    v = tr.view([])
    kept = [i for i in range(40) if 66_000 * i >= 1_000_000]  # from 1 s after the first streaming SPRX
    assert v.streaming_samples == len(kept) == 24
    assert (v.streaming_sp_rate_hz, v.streaming_sp_rate_min_hz, v.streaming_sp_age_max_ms) == (200.0, 200.0, 4.0)
    assert v.vehicle_sp_rate_hz == 140.0 and v.vehicle_sp_age_ms == 430.0 and v.vehicle_sp_time_ms == 44 * 66


def test_link_client_decodes_sprx_from_real_frames():
    link = LinkClient("udpout:127.0.0.1:9", stats_period_s=0)  # not started: frames are handed in
    vehicle = mav.MAVLink(None, 1, 1)

    def send(msg: mav.MAVLink_message) -> None:
        link.receive_datagram(bytes(msg.pack(vehicle)))
        vehicle.seq = (vehicle.seq + 1) % 256  # as MAVLink.send numbers its frames

    send(tm.heartbeat(True))
    for k in range(20):
        if k == 7:
            continue  # one whole bundle lost on the way
        t_ns = 66 * k * MS
        send(mav.MAVLink_attitude_message(66 * k, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0))
        send(tm.setpoint_rx_message(tm.SetpointRx(200.0, 2.0, 1), t_ns))
    h = link.health()
    v = h.view
    assert (v.vehicle_sp_rate_hz, v.vehicle_sp_age_ms, v.vehicle_sp_refused, v.vehicle_sp_time_ms) == \
        (200.0, 2.0, 1, 66 * 19)
    assert (v.telemetry_bundles, v.telemetry_lost) == (19, 1)
    assert v.telemetry_loss_pct == pytest.approx(100 / 20)
    assert h.rx_lost == 0  # the sequence numbers of the frames sent have no gap: the cadence sees the loss
    ev = link.link_stats_event()
    assert isinstance(ev, LinkStats) and ev.vehicle_sp_rate_hz == 200.0 and ev.telemetry_lost == 1
    assert ev.text.startswith("link: vehicle rx 200 setpoints/s, last 2 ms old, 1 refused; telemetry")


# --- over real sockets --------------------------------------------------------------------------


def _recorded(path: Path, topic: str) -> list[tuple[int, dict]]:
    with open_log(path) as log:
        return [(lt, p) for _t, lt, _pt, p in iter_messages(log, [topic])]


def test_lockstep_flight_sprx_equals_what_the_setpoint_stamps_predict(tmp_path):
    (tmp_path / "short.toml").write_text(SHORT)
    out = run_gcs("fly", "--scenario", "short.toml", "--lockstep", "--log-dir", "logs", "--no-sitl-log",
                  "--no-progress", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    line = next(ln for ln in out.stderr.splitlines() if ln.startswith("link: "))
    assert line.startswith("link: the vehicle received setpoints at 200/s (median; lowest 200/s, oldest 4 ms"), line
    assert "0 refused" in line and " 0 lost (0.0 %) on the 66 ms cadence" in line
    rec = next((tmp_path / "logs").glob("gcs-*.mcap"))
    stamps = sorted(p["time_boot_ms"] for _lt, p in _recorded(rec, "/mavlink/tx/SET_ATTITUDE_TARGET"))
    sprx = [p for _lt, p in _recorded(rec, "/mavlink/rx/DEBUG_VECT") if p["name"] == "SPRX"]
    checked = 0
    for p in sprx:
        t = p["time_usec"] // 1000
        # lockstep: the setpoint stamped s is taken when the vehicle stands at s, and the bundle of the
        # tick that starts at t goes out while it advances to the next stamp: it has taken those <= t
        before = [s for s in stamps if s <= t]
        if not before or t - 1000 < stamps[0] - 5 or t > stamps[-1]:
            continue  # the window is not inside the stream
        assert p["x"] == sum(1 for s in before if s > t - 1000), p
        assert p["y"] == t - before[-1], p
        assert p["z"] == 0.0
        checked += 1
    assert checked >= 30  # ~2.5 s of a 3.5 s stream at 15 bundles/s
    rates = {p["x"] for p in sprx if p["y"] >= 0}
    assert 200.0 in rates and max(p["y"] for p in sprx if stamps[0] + 995 <= p["time_usec"] // 1000) < 10


def test_realtime_flight_records_link_stats_events(tmp_path):
    (tmp_path / "short.toml").write_text(SHORT)
    out = run_gcs("fly", "--scenario", "short.toml", "--log-dir", "logs", "--no-sitl-log", "--no-progress",
                  cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    rec = next((tmp_path / "logs").glob("gcs-*.mcap"))
    stats = [ev for _lt, ev in read_events(rec) if isinstance(ev, LinkStats)]
    assert len(stats) >= 2  # one a second of a ~4 s session
    last = stats[-1]
    assert last.latency_ms is not None and 0.0 < last.latency_ms < 50.0
    assert last.telemetry_bundles >= 30 and last.frame_loss_pct == 0.0
    streaming = [ev for ev in stats if ev.vehicle_sp_age_ms is not None and ev.vehicle_sp_age_ms < 20]
    assert streaming and all(150.0 <= (ev.vehicle_sp_rate_hz or 0.0) <= 210.0 for ev in streaming[1:])
    # the same figures as the recorded SPRX frame they came from
    sprx = {p["time_usec"] // 1000: p for _lt, p in _recorded(rec, "/mavlink/rx/DEBUG_VECT") if p["name"] == "SPRX"}
    # an event before the first SPRX frame arrived says so (nothing measured yet); every later one
    # carries the vehicle time of the SPRX it came from
    measured = [ev for ev in stats if ev.time_boot_ms is not None]
    assert measured and measured[-1] is last
    for ev in measured:
        p = sprx[ev.time_boot_ms]
        assert (ev.vehicle_sp_rate_hz, ev.vehicle_sp_refused) == (p["x"], int(p["z"]))
    assert "the vehicle received setpoints at" in out.stderr


@pytest.fixture()
def sitl():
    from gcs.tui.testing import start_sitl

    s = start_sitl(lockstep=True)
    yield s
    s.stop()


def test_status_bar_shows_what_the_vehicle_received(sitl, tmp_path):
    from gcs.engine.local import LocalEngine
    from gcs.tui.app import GroundStationApp
    from gcs.tui.testing import async_test, wait_for
    from gcs.tui.widgets.status import StatusBar

    @async_test
    async def body():
        eng = LocalEngine(connection=sitl.connection_string, lockstep=True, log_dir=tmp_path, vehicle_timeout_s=10.0)
        app = GroundStationApp(eng, log_dir=tmp_path, auto_compare=False)
        async with app.run_test(size=(100, 30)) as pilot:
            await wait_for(pilot, lambda: app.status.link == "ok", timeout_s=30.0, what="link ok")
            # the manual stream's setpoints, on the vehicle's clock, once its 1 s window is full
            await wait_for(pilot, lambda: (app.status.vehicle_sp_rate_hz or 0) >= 199.0, timeout_s=30.0,
                           what="the vehicle's setpoint rate")
            await wait_for(pilot, lambda: app.status.latency_ms is not None, timeout_s=10.0, what="the latency")
            st = app.status
            assert st.vehicle_sp_age_ms is not None and 0.0 <= st.vehicle_sp_age_ms < 10.0
            assert st.vehicle_tm_rate_hz == pytest.approx(1000 / 66) and st.tm_loss_pct == 0.0
            bar = app.screen.query_one(StatusBar)
            await wait_for(pilot, lambda: " rx 19" in bar.render().plain or " rx 200/s" in bar.render().plain,
                           timeout_s=5.0, what="the bar's rx")
            line1, line2 = bar.render().plain.split("\n")
            assert f" {st.vehicle_sp_age_ms:.0f}ms tm 15.2/s loss 0.0%" in line1 and len(line1) <= 80, line1
            assert " lat " in line2 and "ms" in line2.split(" lat ")[1]

    body()
