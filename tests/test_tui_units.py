"""The TUI's pure parts: telemetry decoding, ring buffers, decimation, replay reading, status text."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from gcs.engine.replay import ReplayPlayer, ReplaySource, read_events
from gcs.engine.telemetry import PlotStore, Ring, Sample, decimate, decode_message
from gcs.tui.demo import demo_bundles, demo_samples, demo_status, write_demo_recording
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
    from sitl.runners.offline import run_offline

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
    tt, yy = decimate(t[:50], y[:50], 60)  # not decimated: the 49 finite points and one gap where the NaN was
    assert len(tt) == 50 and np.isnan(yy[10]) and np.isnan(tt[10]) and np.isfinite(np.delete(yy, 10)).all()


def _straddles_a_gap(t_in, ok, tt, yy):
    """Whether two consecutive finite points of the output have a non-finite input sample between them."""
    pts = [(a, b) for a, b in zip(tt, yy)]
    for (t0, y0), (t1, y1) in zip(pts, pts[1:]):
        if np.isfinite(y0) and np.isfinite(y1) and (~ok[(t_in > t0) & (t_in < t1)]).any():
            return True
    return False


@pytest.mark.parametrize("n,buckets", [(200, 60), (5000, 60), (5000, 7)])
def test_decimate_keeps_nonfinite_samples_as_gaps(n, buckets):
    t = np.linspace(0.0, 10.0, n)
    y = np.cos(t)
    y[n // 5: n // 5 + n // 50] = math.nan  # a stretch of NaN frames
    y[n // 2] = math.inf  # one infinite sample, alone
    y[n // 2 + n // 10] = -math.inf
    y[-3:] = math.nan  # a gap at the end: nothing to break
    ok = np.isfinite(y)
    tt, yy = decimate(t, y, buckets)
    assert len(tt) == len(yy) and len(tt) <= 2 * -(-n // -(-n // buckets)) + 3
    assert not np.isinf(yy).any() and not np.isinf(tt).any()  # never a point of an inf
    assert np.isfinite(yy[0]) and np.isfinite(yy[-1])  # gaps only between points
    assert np.array_equal(np.isnan(tt), np.isnan(yy))
    assert 1 <= int(np.isnan(yy).sum()) <= 3  # the three gaps inside the series, each once at most
    assert not _straddles_a_gap(t, ok, tt, yy)
    fin = yy[np.isfinite(yy)]
    assert fin.max() <= 1.0 and fin.min() >= -1.0  # the values are the finite samples'
    assert np.all(np.diff(tt[np.isfinite(tt)]) >= 0)
    all_bad = decimate(t[:10], np.full(10, math.nan), buckets)
    assert len(all_bad[0]) == 0  # nothing to draw, no error


def test_draw_lines_breaks_at_a_gap_and_keeps_the_range():
    from gcs.tui.widgets.braille import BRAILLE_BASE, draw_lines, value_range

    t = np.arange(11, dtype=float)
    flat = np.zeros(11)
    holed = flat.copy()
    holed[5] = math.nan
    spiky = flat.copy()
    spiky[5] = math.inf
    rng = value_range([holed, spiky])
    assert rng == value_range([flat])  # NaN and inf never stretch the y range
    whole = draw_lines(11, 1, [(t, flat)], (0.0, 10.0), [rng])
    for y in (holed, spiky):
        cells = draw_lines(11, 1, [decimate(t, y, 60)], (0.0, 10.0), [rng])
        assert whole.codes[0, 5] != BRAILLE_BASE  # the line crosses cell 5 ...
        assert cells.codes[0, 5] == BRAILLE_BASE and cells.colour[0, 5] == -1  # ... not across the gap
        assert (cells.codes[0, :4] != BRAILLE_BASE).all() and (cells.codes[0, 7:] != BRAILLE_BASE).all()
    # straight to draw_lines (not decimated first): the same break
    assert draw_lines(11, 1, [(t, spiky)], (0.0, 10.0), [rng]).codes[0, 5] == BRAILLE_BASE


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


def test_status_bar_says_link_waiting_and_the_links_words_within_100_columns():
    from rich.style import Style

    from gcs.tui.messages import StatusSnapshot
    from gcs.tui.widgets.status import LINK_STYLES

    words = "waiting for a vehicle on udpout:127.0.0.1:14560 (no HEARTBEAT for 12 s)"
    text = status_lines(StatusSnapshot(link="connecting", link_text=words, mode="lockstep"), "win 20s")
    line1, line2 = text.plain.split("\n")
    assert line1.startswith(" LINK WAITING  " + words) and len(line1) <= 100, line1
    spans = [sp for sp in text.spans if text.plain[sp.start:sp.end] == " LINK WAITING "]
    assert spans and Style.parse(str(spans[0].style)) == Style.parse(LINK_STYLES["waiting"])
    assert LINK_STYLES["waiting"] != LINK_STYLES["connecting"]  # a style of its own
    assert words not in line2  # said once
    # long words: cut to fit; a hostile vehicle's escape and markup: shown literally
    longer = words + "; heard sysid 7 (PX4): --target-system N follows another; the vehicle signs its frames"
    line1 = status_lines(StatusSnapshot(link="connecting", link_text=longer)).plain.split("\n")[0]
    assert len(line1) <= 100 and line1.startswith(" LINK WAITING  " + words) and line1.endswith("...")
    hostile = "waiting for [bold red]PX4[/] on udp\x1b]0;pwned\x07"
    shown = status_lines(StatusSnapshot(link="connecting", link_text=hostile))
    assert "waiting for [bold red]PX4[/] on udp\\x1b]0;pwned\\x07" in shown.plain and "\x1b" not in shown.plain
    assert not any("red" in str(sp.style) for sp in shown.spans)  # never read as markup
    # no words yet, or a link that is not waiting: the usual first line
    assert status_lines(StatusSnapshot(link="connecting")).plain.startswith(" LINK CONNECTING  armed?")
    ok = status_lines(StatusSnapshot(link="ok", link_text="connected to vehicle 1")).plain
    assert "WAITING" not in ok and "connected to vehicle 1" not in ok
    lost = status_lines(StatusSnapshot(link="lost", link_text="no frame for 3 s", nonfinite_frames=4)).plain
    assert lost.startswith(" LINK LOST ") and "no frame for 3 s" in lost.split("\n")[1] and "nan 4" in lost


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
    from gcs.engine.replay import describe_open_error
    from logio.errors import LogNotFoundError, NotMcapError, TruncatedLogError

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
    from gcs.engine.slots import Grid, SlotClock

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

    from gcs.engine.slots import CollectorSlots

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


def _run_probe(source: str) -> dict:
    """Run `source` in a fresh Python (this process's priorities are never touched) and return the
    JSON it prints."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = str(Path(__file__).resolve().parents[1])
    proc = subprocess.run([sys.executable, "-c", source], capture_output=True, text=True, timeout=30,
                          cwd=repo, env={**os.environ, "PYTHONPATH": repo})
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


_PRIORITY_PROBE = """
import json, os, sys, threading
from runtime import priority as pr
ev = threading.Event()
early = threading.Thread(target=ev.wait)
early.start()
base = os.getpriority(os.PRIO_PROCESS, 0)
def nice_of_all():
    return [os.getpriority(os.PRIO_PROCESS, t) - base for t in pr.thread_ids()]
out = {"threads_before": len(pr.thread_ids())}
done = pr.shift_priority(3)
late = threading.Thread(target=ev.wait)  # started by a shifted thread: inherits the shift
late.start()
out.update(shifted=nice_of_all(), applied=done.applied, restored_ok=pr.restore(done), restored=nice_of_all())
up = pr.set_priority(base - 2)
out.update(raised_applied=up.applied, raised_error=up.error, raised=nice_of_all())
pr.restore(up)
ev.set()
print(json.dumps(out))
"""


def test_priority_shift_and_restore_every_thread():
    """runtime.priority in a fresh process (this one is never reniced): shift_priority makes every
    thread nicer, those started before and after; restore gives the old values back; set_priority
    below the current value is applied to every thread where permitted, else changes nothing."""
    import os

    if not os.path.isdir("/proc/self/task") or not hasattr(os, "setpriority"):
        pytest.skip("per-thread nice values are Linux only")
    out = _run_probe(_PRIORITY_PROBE)
    assert out["threads_before"] == 2 and out["applied"]
    assert out["shifted"] == [3, 3, 3]  # main, the early thread, the late one
    if out["restored_ok"]:  # lowering back needs CAP_SYS_NICE (root here)
        assert out["restored"] == [0, 0, 0]
    if out["raised_applied"]:
        assert out["raised"] == [-2, -2, -2]
    else:  # refused: nothing changed, and the error says why
        assert "refused" in out["raised_error"] and out["raised"] == out["restored"]


_FIFO_PROBE = """
import json, os, threading
from runtime import priority as pr
ev = threading.Event()
other = threading.Thread(target=ev.wait)
other.start()
known = frozenset(pr.thread_ids())
done = pr.fifo_threads(3, pr.thread_ids())  # the threads named: here every one, as an entry point may
late = threading.Thread(target=ev.wait)  # started by a FIFO thread: inherits it
late.start()
policies = [os.sched_getscheduler(t) == os.SCHED_FIFO for t in pr.thread_ids()]
prios = [os.sched_getparam(t).sched_priority for t in pr.thread_ids()]
undone = pr.restore_threads(done, 3, known)  # what the real-time policy does when undone
after = [os.sched_getscheduler(t) == os.SCHED_FIFO for t in pr.thread_ids()]
ev.set()
print(json.dumps({"done": len(done), "fifo": policies, "prios": prios, "undone": len(undone), "after": after}))
"""


def test_fifo_threads_for_every_thread_or_none():
    """runtime.priority.fifo_threads in a fresh process: every thread, those before and after, SCHED_FIFO
    at the priority asked for where permitted; refused, none changed; restore_threads undoes it all."""
    import os

    if not os.path.isdir("/proc/self/task") or not hasattr(os, "SCHED_FIFO"):
        pytest.skip("per-thread scheduling policies are Linux only")
    out = _run_probe(_FIFO_PROBE)
    if out["done"]:
        assert out["done"] == 2 and out["fifo"] == [True, True, True] and out["prios"] == [3, 3, 3]
        assert out["undone"] == 3  # the late thread too
    else:
        assert out["fifo"] == [False, False, False] and out["undone"] == 0
    assert out["after"] == [False, False, False]


def test_process_requests_are_typed_and_reach_the_engine():
    import pickle

    from gcs.engine import process as p
    from gcs.tui.demo import StaticEngine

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


def test_flight_metrics_against_the_setpoints_sent():
    from gcs.engine.flight_table import FlightCollector, FlightWindow, SentSetpoints, flight_metrics_of
    from gcs.engine.streamer import Setpoint, setpoint_message
    from protocol.scenario import parse_scenario

    scen = parse_scenario('name = "t"\ntitle = "t"\nduration_s = 2.0\n[[setpoint]]\naxis = "roll"\nkind = "step"\n'
                          'start_s = 0.5\nend_s = 1.5\nvalue_deg = 10.0\n')
    arm_ms = 5000
    sent = SentSetpoints()

    def send(ms: int, roll_deg: float) -> None:
        sent.on_sent(setpoint_message(ms, Setpoint((math.radians(roll_deg), 0.0, 0.0), 0.5), (1, 1)), ms * 10**6)

    send(arm_ms - 100, 30.0)  # before the flight's collection: only the last one is kept ...
    send(arm_ms - 50, 0.0)  # ... this one, in force at arming
    fs = FlightCollector()
    fs.add_attitude(0, arm_ms, 0.0, 0.0, 0.0)  # before begin(): not kept
    fs.begin()
    sent.collect(True)
    fs.set_window(FlightWindow(arm_ms, 2_000_000_000))
    for ms in range(0, 2000, 5):  # the reference the vehicle was sent: 10 deg roll from 0.5 s to 1.5 s
        send(arm_ms + ms, 10.0 if 500 <= ms < 1500 else 0.0)
    for ms in range(0, 2000, 66):  # the attitude 1 deg off the held reference on roll
        ref = math.radians(10.0) if 500 <= ms < 1500 else 0.0
        fs.add_attitude(ms * 10**6, arm_ms + ms, ref + math.radians(1.0), 0.0, 0.0)
    fs.add_attitude(0, arm_ms + 2500, 1.0, 1.0, 1.0)  # after the scenario's end: left out
    sent.on_sent(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), 0)  # not a setpoint: not kept
    data = fs.take()
    assert not fs.active and data is not None and len(data.attitude) == 32
    assert len(sent.sent()) == 401
    m = flight_metrics_of(scen, data, sent.sent(), lockstep=True, timeout_ns=500_000_000)
    mx = m.get("max_abs_error_deg")
    assert m.samples == 31
    assert mx.roll == pytest.approx(1.0, abs=1e-4) and mx.pitch == pytest.approx(0.0, abs=1e-6)
    assert m.get("settling_s") is not None  # a step scenario
    assert m.get("max_abs_error_true_deg") is None  # telemetry has no true attitude
    # a setpoint lost for longer than the timeout: the vehicle levels, and so does the reference
    late = [s for s in sent.sent() if not (arm_ms + 600 <= s.time_boot_ms < arm_ms + 1500)]
    m2 = flight_metrics_of(scen, data, late, lockstep=True, timeout_ns=200_000_000)
    assert m2.get("max_abs_error_deg").roll == pytest.approx(11.0, abs=1e-3)
    sent.collect(False)
    assert len(sent.sent()) == 1  # only the last again
    fs.begin()
    fs.set_window(FlightWindow(arm_ms, 2_000_000_000))
    fs.add_attitude(0, 1, 0.0, 0.0, 0.0)
    assert flight_metrics_of(scen, fs.take(), sent.sent(), lockstep=True, timeout_ns=500_000_000) is None


def test_real_time_setpoints_placed_by_the_clock_offset():
    from gcs.engine.flight_table import (
        FlightCollector,
        FlightWindow,
        SentSetpoints,
        clock_offset_ns,
        reference_flown,
    )
    from gcs.engine.streamer import Setpoint, setpoint_message

    wall0, lag_ms = 10**12, 3200  # the vehicle's clock is 3.2 s ahead of the GCS's time_boot_ms
    sent = SentSetpoints()
    sent.collect(True)
    for ms in range(0, 1000, 5):
        roll = math.radians(4.0 if ms >= 500 else 0.0)
        sent.on_sent(setpoint_message(ms, Setpoint((roll, 0.0, 0.0), 0.5), (1, 1)), wall0 + ms * 10**6)
    fs = FlightCollector()
    fs.begin()
    fs.set_window(FlightWindow(lag_ms, 1_000_000_000))
    for ms in range(0, 1000, 66):  # ATTITUDE arriving 1.5 ms after the vehicle's time
        fs.add_attitude(wall0 + ms * 10**6 + 1_500_000, lag_ms + ms, 0.0, 0.0, 0.0)
    data = fs.take()
    att = data.attitude
    sp = sent.sent()
    off = clock_offset_ns(np.array([x.wall_ns for x in sp]), np.array([x.time_boot_ms for x in sp]),
                          att[:, 0].astype(np.int64), att[:, 1].astype(np.int64))
    assert off == (lag_ms * 10**6) - 1_500_000  # the vehicle time at sending, from the ATTITUDE arrivals
    held = reference_flown(sp, data, lockstep=False)
    assert held.lockstep_reason is None and held.vehicle_ns[0] == off
    ref, has, _ = held.at(np.array([(lag_ms + 400) * 10**6, (lag_ms + 600) * 10**6]), 500_000_000)
    assert has.all() and ref[0, 0] == 0.0 and ref[1, 0] == pytest.approx(math.radians(4.0), abs=1e-6)
    assert reference_flown(sp, data, lockstep=True).vehicle_ns[0] == 0  # lockstep: at time_boot_ms


def test_link_shown_lost_after_the_stale_silence():
    from gcs.engine.stats import STALE_S, link_state

    assert link_state(False, False, None) == "connecting"
    assert link_state(True, False, STALE_S - 0.1) == "ok"
    assert link_state(True, False, STALE_S + 0.1) == "lost"  # before the link's own 1 s timeout
    assert link_state(True, True, 0.0) == "lost"
    assert link_state(True, False, None) == "lost"
