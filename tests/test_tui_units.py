"""The TUI's pure parts: telemetry decoding, ring buffers, decimation, replay reading, status text."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from gcs.tui.demo import demo_bundles, write_demo_recording
from gcs.tui.replay import ReplayPlayer, ReplaySource, read_events
from gcs.tui.telemetry import PlotStore, Ring, Sample, decimate, decode_message
from gcs.tui.widgets.status import status_lines
from gcs.tui.demo import demo_status


def test_decode_live_object_and_recorded_dict_agree():
    msgs = demo_bundles("paper-2", 2.0)[5][1]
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
    lost = status_lines(demo_status(link="lost", failsafe="setpoint lost", armed=False)).plain
    assert "LINK LOST" in lost and "FAILSAFE setpoint lost" in lost and "disarmed" in lost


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
