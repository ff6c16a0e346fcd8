"""The TUI's pure parts: telemetry decoding, ring buffers, decimation, replay reading, status text."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from gcs.tui.demo import demo_bundles, demo_samples, demo_status, write_demo_recording
from gcs.tui.replay import ReplayPlayer, ReplaySource, read_events
from gcs.tui.telemetry import PlotStore, Ring, Sample, decimate, decode_message
from gcs.tui.widgets.status import status_lines


def _write_demo_flight() -> None:
    """Fly the shipped demo flight again with the offline simulator and write it (RDCDRC_WRITE_DEMO=1)."""
    import gzip
    import struct
    from dataclasses import replace

    from gcs.tui.demo import (
        DEMO_CONTROLLER,
        DEMO_SCENARIO,
        DEMO_SECONDS,
        DEMO_WALL0_NS,
        TELEMETRY_EVERY_TICKS,
        demo_bundles,
        demo_file,
    )
    from protocol.mapping import max_total_thrust_n
    from protocol.params import ParamStore
    from protocol.scenario import load_scenario
    from protocol.telemetry import telemetry_bundle
    from sitl.offline import run_offline

    scen = load_scenario(DEMO_SCENARIO)
    scen = replace(scen, duration_s=DEMO_SECONDS, events=tuple(e for e in scen.events if e.at_s <= DEMO_SECONDS))
    params = ParamStore()
    thrust = params["SIM_MASS"] * params["SIM_THRUST_ACC"] / max_total_thrust_n(params["SIM_KF"],
                                                                                 params["SIM_OMEGA_MAX"])
    enc = mav.MAVLink(None, 1, 1)
    out = bytearray()

    def on_tick(rec) -> None:
        if rec.t_ns % (TELEMETRY_EVERY_TICKS * 1_000_000) == 0:
            for m in telemetry_bundle(rec, thrust):
                frame = m.pack(enc)
                enc.seq = (enc.seq + 1) % 256
                out.extend(struct.pack(">Q", (DEMO_WALL0_NS + rec.t_ns) // 1000) + frame)

    run_offline(scen, DEMO_CONTROLLER, params, on_tick=on_tick)
    demo_file().write_bytes(gzip.compress(bytes(out), 9, mtime=0))
    demo_bundles.cache_clear()


def test_demo_flight_file():
    """The shipped demo flight (gcs/tui/data) is 30 s of paper-2's telemetry: every bundle, both weights."""
    import os

    if os.environ.get("RDCDRC_WRITE_DEMO"):
        _write_demo_flight()  # then: pytest tests/test_tui_snapshots.py --snapshot-update
    bundles = demo_bundles()
    assert len(bundles) == 455 and all(len(msgs) == 8 for _, msgs in bundles)
    assert [t for t, _ in bundles] == [k * 66_000_000 for k in range(455)]
    dist = {round(s.t_s, 3): s.values for s in demo_samples() if s.source == "DIST"}
    assert dist[4.95] == (0.0, 0.0, 0.0)
    assert dist[12.012][0] == pytest.approx(0.1, abs=1e-3) and dist[12.012][1] == pytest.approx(0.0, abs=1e-3)
    assert dist[19.998][:2] == pytest.approx((0.1, -0.2), abs=1e-3)


def test_decode_live_object_and_recorded_dict_agree():
    msgs = demo_bundles(2.0)[5][1]
    from gcs.recorder import mavlink_fields

    for m in msgs:
        live = decode_message(m.get_type(), m)
        rec = decode_message(m.get_type(), mavlink_fields(m))
        assert live == rec and live is not None
    names = {decode_message(m.get_type(), m).source for m in msgs}
    assert names == {"ATTITUDE", "ATTITUDE_TARGET", "FC", "FV", "GAIN", "UD", "DIST", "ROTORS"}


def test_attitude_target_quaternion_to_euler():
    from protocol.mapping import euler_to_quat

    q = euler_to_quat(0.1, -0.2, 0.3)
    m = mav.MAVLink_attitude_target_message(1500, 0, list(q), 0.01, 0.02, 0.03, 0.29)
    s = decode_message("ATTITUDE_TARGET", m)
    assert s.t_s == 1.5
    assert s.values[:3] == pytest.approx((0.1, -0.2, 0.3), abs=1e-6)
    assert s.values[3:6] == pytest.approx((0.01, 0.02, 0.03), abs=1e-7)
    assert decode_message("HEARTBEAT", {}) is None
    assert decode_message("DEBUG_VECT", {"name": "XX", "time_usec": 1, "x": 0, "y": 0, "z": 0}) is None


def test_ring_wraps_and_windows():
    r = Ring(5, 1)
    for i in range(8):
        r.append(float(i), [i * 10.0])
    t, v = r.arrays()
    assert t.tolist() == [3.0, 4.0, 5.0, 6.0, 7.0] and v[:, 0].tolist() == [30, 40, 50, 60, 70]
    t, v = r.window(4.5, 6.0)
    assert t.tolist() == [5.0, 6.0]
    assert r.latest()[0] == 7.0


def test_store_drops_out_of_order_and_restarts_on_time_jump():
    st = PlotStore(capacity=16)
    st.add(Sample("ATTITUDE", 10.0, (0,) * 6))
    st.add(Sample("ATTITUDE", 9.9, (0,) * 6))  # late: dropped
    st.add(Sample("ATTITUDE", 10.1, (0,) * 6))
    assert st.series("ATTITUDE")[0].tolist() == [10.0, 10.1]
    epoch = st.epoch
    st.add(Sample("ATTITUDE", 0.5, (0,) * 6))  # the vehicle restarted
    assert st.epoch == epoch + 1 and st.series("ATTITUDE")[0].tolist() == [0.5]


def test_decimate_keeps_extremes_in_order():
    t = np.linspace(0, 10, 5000)
    y = np.sin(t * 3)
    y[1234] = 7.0
    y[4321] = -9.0
    tt, yy = decimate(t, y, 60)
    assert len(tt) <= 120 and np.all(np.diff(tt) >= 0)
    assert yy.max() == 7.0 and yy.min() == -9.0
    y[10] = math.nan
    tt, yy = decimate(t[:50], y[:50], 60)
    assert len(tt) == 49 and np.isfinite(yy).all()


def test_status_text_fits_80_columns_on_its_first_line():
    lines = status_lines(demo_status(), "win 20s").plain.split("\n")
    assert len(lines) == 2
    assert len(lines[0]) <= 80, lines[0]
    assert "LINK OK" in lines[0] and "ARMED" in lines[0] and "RDCDRC/paper" in lines[0]
    assert "rtt 0.4ms" in lines[0] and "loss 0.0%" in lines[0]
    assert "gcs-20260101T120000Z.mcap 1.2 MB 00:42" in lines[1]
    lost = status_lines(demo_status(link="lost", failsafe_causes=("setpoint_timeout",), armed=False)).plain
    assert "LINK LOST" in lost and "FAILSAFE setpoint lost" in lost and "disarmed" in lost
    both = status_lines(demo_status(failsafe_causes=("setpoint_timeout", "gcs_heartbeat_timeout"))).plain
    assert "FAILSAFE setpoint lost, heartbeat lost" in both
    assert "fs ok" in status_lines(demo_status()).plain


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return write_demo_recording(tmp_path_factory.mktemp("rec") / "demo.mcap", seconds=30.0)


def test_replay_reads_windows_not_the_whole_file(recording):
    src = ReplaySource(recording)
    got: list = []
    p = ReplayPlayer(src, lambda kind, *a: got.append((kind, a)), window_s=5.0, speed=1.0)
    p.advance(0.0)  # the initial seek
    assert any(k == "samples" and a[1] for k, a in got)  # a reset batch
    got.clear()
    for _ in range(10):
        p.advance(0.1)
    n = sum(len(a[0]) for k, a in got if k == "samples")
    assert 8 * 10 <= n <= 8 * 20  # ~1 s of 15 Hz bundles of 8 messages
    assert max(p.read_spans_ns) <= 2e9  # never the whole 30 s
    # seek +5 s, speed x4
    p.seek_relative(5.0)
    p.set_speed(4.0)
    got.clear()
    p.advance(0.0)
    pos = p.position()
    assert abs(pos.position_s - 6.0) < 0.05
    samples = [s for k, a in got if k == "samples" for s in a[0]]
    ts = [s.t_s for s in samples if s.source == "ATTITUDE"]
    assert ts and max(ts) <= 6.0 + 0.001 and min(ts) >= 1.0 - 0.07  # the window before the cursor
    p.advance(0.5)
    assert abs(p.position().position_s - 8.0) < 0.05
    # step one frame while paused
    p.step(1)
    before = p.cursor_ns
    p.advance(0.3)
    assert not p.playing and 0 < p.cursor_ns - before <= 70_000_000
    src.close()


def test_replay_events(recording):
    ev = read_events(recording)
    kinds = [e.kind for e in ev]
    assert "scenario_start" in kinds and "scenario_end" in kinds and "statustext" in kinds
    assert any("0.2 kg" in e.text for e in ev)


def test_bad_files_give_clear_errors(tmp_path):
    from gcs.logerrors import LogNotFoundError, NotMcapError, TruncatedLogError
    from gcs.tui.replay import describe_open_error

    with pytest.raises(LogNotFoundError):
        ReplaySource(tmp_path / "nope.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, this is not mcap at all" * 10)
    with pytest.raises(NotMcapError) as e:
        ReplaySource(junk)
    assert describe_open_error(e.value)[1] is False
    cut = write_demo_recording(tmp_path / "cut.mcap", seconds=3.0, truncate=True)
    with pytest.raises(TruncatedLogError) as e:
        ReplaySource(cut)
    text, recoverable = describe_open_error(e.value)
    assert recoverable and "recover" in text


# --- the engine's parts ---------------------------------------------------------------------------


def test_slot_clock_places_work_just_after_a_setpoint():
    from gcs.tui.engine.slots import Grid, SlotClock

    grid: list[Grid | None] = [Grid(boot_ns=1_000, period_ns=5_000_000)]
    clock = SlotClock(lambda: grid[0], after_ns=400_000, latest_ns=2_500_000)
    assert clock.slot_after(1_000) == 401_000  # the first deadline's slot
    assert clock.slot_after(401_001) == 5_401_000  # past it: the next period's
    assert clock.in_slot(1_000 + 5_000_000 * 7 + 2_000_000)
    assert not clock.in_slot(1_000 + 5_000_000 * 7 + 3_000_000)  # too close to the next setpoint
    grid[0] = None  # no real-time stream (lockstep): any time is a slot
    assert clock.slot_after(123) == 123 and clock.in_slot(3_000_000)


def test_collector_slots_run_only_what_is_due():
    import gc

    from gcs.tui.engine.slots import CollectorSlots

    c = CollectorSlots()
    assert c.step() is None  # not taken: nothing to do
    was = gc.isenabled()
    try:
        c.take()
        assert not gc.isenabled()
        junk = [[i] for i in range(gc.get_threshold()[0] + 10)]  # enough allocations for a gen-0 run
        assert c.step() is not None
        del junk
    finally:
        c.release()
        gc.unfreeze()
        if was:
            gc.enable()
    assert gc.isenabled() == was


def test_process_requests_are_typed_and_reach_the_engine():
    import pickle

    from gcs.tui.demo import StaticEngine
    from gcs.tui.engine import process as p

    eng = StaticEngine(samples=[])
    for req in (p.Arm(True), p.RunScenario("paper-2"), p.StopScenario(), p.SetReference(5.0, -2.0, 0.0),
                p.Disturb("gust"), p.SetParam("RD_K3", 2.5), p.FetchParams(), p.SetController("pid"),
                p.SetPreset("tuned"), p.ToggleRecording()):
        p.dispatch(eng, pickle.loads(pickle.dumps(req)))  # as it crosses the pipe
    assert eng.calls == [("arm", True), ("scenario", "paper-2"), ("stop",), ("ref", 5.0, -2.0, 0.0),
                         ("disturbance", "gust"), ("param", "RD_K3", 2.5), ("fetch",), ("controller", "pid"),
                         ("preset", "tuned"), ("record",)]
    with pytest.raises(TypeError):
        p.dispatch(eng, ("call", "arm", (True,)))  # the old untyped form is refused


def test_flight_metrics_against_the_held_reference():
    from gcs.tui.engine.flight_table import FlightSamples, FlightWindow, flight_metrics_of
    from protocol.scenario import parse_scenario

    scen = parse_scenario('name = "t"\ntitle = "t"\nduration_s = 2.0\n[[setpoint]]\naxis = "roll"\nkind = "step"\n'
                          'start_s = 0.5\nend_s = 1.5\nvalue_deg = 10.0\n')
    arm_ms = 5000
    fs = FlightSamples()
    fs.add_attitude(arm_ms, 0.0, 0.0, 0.0)  # before begin(): not kept
    fs.begin(FlightWindow(arm_ms, 2000))
    for ms in range(0, 2000, 66):  # the attitude 1 deg off the held reference on roll
        ref = math.radians(10.0) if 500 < ms <= 1500 else 0.0
        fs.add_attitude(arm_ms + ms, ref + math.radians(1.0), 0.0, 0.0)
    fs.add_attitude(arm_ms + 2500, 1.0, 1.0, 1.0)  # after the scenario's end: left out
    window, attitude, u_D = fs.take()
    assert not fs.active and len(attitude) == 32
    m = flight_metrics_of(scen, window, attitude, u_D)
    mx = m.get("max_abs_error_deg")
    assert m.samples == 31
    assert mx.roll == pytest.approx(1.0, abs=1e-3) and mx.pitch == pytest.approx(0.0, abs=1e-6)
    assert m.get("settling_s") is not None  # a step scenario
    assert m.get("max_abs_error_true_deg") is None  # telemetry has no true attitude
    assert flight_metrics_of(scen, FlightWindow(arm_ms, 2000), [(1, 0.0, 0.0, 0.0)]) is None


def test_link_shown_lost_after_the_stale_silence():
    from gcs.tui.engine.stats import STALE_S, link_state

    assert link_state(False, False, None) == "connecting"
    assert link_state(True, False, STALE_S - 0.1) == "ok"
    assert link_state(True, False, STALE_S + 0.1) == "lost"  # before the link's own 1 s timeout
    assert link_state(True, True, 0.0) == "lost"
    assert link_state(True, False, None) == "lost"
