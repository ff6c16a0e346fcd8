"""The fast paths of a lockstep flight through the GCS (docs/architecture.md, "Lockstep through the GCS").

- the lockstep streamer's window: setpoints go out ahead of their acknowledgements, never
  more than `window` of them, the scenario's commands still right after the setpoint of
  their tick, and a stream that ends waits for every acknowledgement;
- a real flight: `gcs fly --lockstep` of a short scenario with events, its onboard log
  the offline runner's bit for bit;
- the recorder's path from frame bytes (protocol.mavfast) writes what the pymavlink path
  writes, record for record, into a real MCAP file read back;
- logio's index-driven message reading gives what the record scan gives;
- the held setpoints' Euler angles, each distinct quaternion turned once, bit for bit;
- the embedded SITL spawned early, then waited for.
"""

from __future__ import annotations

import io
import json
import math
import random
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from gcs.engine.player import FlightState, ScenarioPlayer
from gcs.engine.streamer import FunctionSource, LockstepStreamer
from protocol.scenario import parse_scenario

ROOT = Path(__file__).resolve().parent.parent


class LazyVehicle:
    """A lockstep vehicle whose acknowledgements arrive only when the streamer waits for one
    (as over a link, later than the send): it records the frames in the order they came."""

    def __init__(self) -> None:
        self.t_ms = 0
        self.log: list[tuple[str, int]] = []
        self.queue: list[int] = []  # stamps sent, not yet seen by the vehicle
        self.max_unacked = 0
        self.waits = 0

    def send(self, msg) -> None:
        self.queue.append(int(msg.time_boot_ms))
        self.log.append(("sp", int(msg.time_boot_ms)))
        self.max_unacked = max(self.max_unacked, len(self.queue))

    def _deliver(self) -> None:
        for t in self.queue:
            self.t_ms = max(self.t_ms, t)
        self.queue.clear()

    def wait_ack(self, t_ms: int, timeout_s: float) -> int | None:
        self.waits += 1
        self._deliver()
        return self.t_ms if self.t_ms >= t_ms else None


def _done_future(cmd: int = 0):
    from concurrent.futures import Future

    from gcs.commands import CommandResult

    f: Future = Future()
    f.set_result(CommandResult(cmd, mav.MAV_RESULT_ACCEPTED, 1))
    return f


SHORT = """
name = "short"
duration_s = 0.5
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 0.1
end_s = 0.4
value_deg = 5.0
[[event]]
at_s = 0.2
kind = "load"
mass_kg = 0.1
y_m = 0.1
duration_s = 0.1
[[event]]
at_s = 0.303
kind = "gust"
peak1_N = 0.6
peak2_N = 0.4
"""


def test_the_window_keeps_commands_at_their_tick_and_ends_acknowledged():
    v = LazyVehicle()

    def arm(on: bool):
        v._deliver()  # the vehicle handles what came before the command first
        v.log.append(("arm" if on else "disarm", v.t_ms))
        return _done_future()

    def command(cmd: int, params):
        v._deliver()
        v.log.append((f"cmd{cmd}", v.t_ms))
        return _done_future(cmd)

    player = ScenarioPlayer(parse_scenario(SHORT), thrust_norm=0.3, lockstep=True, arm=arm, command=command)
    s = LockstepStreamer(v.send, v.wait_ack, player, window=8)
    s.run()
    assert player.state is FlightState.DONE
    assert v.max_unacked <= 8 and v.queue == []  # the end waited for every acknowledgement
    sp = [t for k, t in v.log if k == "sp"]
    assert sp == sorted(sp) and len(set(sp)) == len(sp)
    t_arm = next(t for k, t in v.log if k == "arm")
    # each command handled at the stamp of the setpoint just before it, none later
    for k, t in v.log:
        if k.startswith("cmd"):
            i = v.log.index((k, t))
            assert v.log[i - 1][0] == "sp" and v.log[i - 1][1] == t
    load, gust = (t for k, t in v.log if k.startswith("cmd"))
    assert (load - t_arm, gust - t_arm) == (200, 303)
    assert v.waits < len(sp) / 2  # pipelined: far fewer waits than setpoints


def test_a_late_acknowledgement_resends_the_newest_setpoint():
    sent: list[int] = []
    acked = [0]
    calls = [0]
    faults = []

    def send(msg) -> None:
        sent.append(int(msg.time_boot_ms))

    def wait_ack(t_ms: int, timeout_s: float) -> int | None:
        calls[0] += 1
        if calls[0] in (3, 4):  # two acknowledgements late, inside the window
            return None
        acked[0] = max(acked[0], sent[-1])
        return acked[0] if acked[0] >= t_ms else None

    src = FunctionSource(lambda t: (0.0, 0.0, 0.0), 0.3, duration_s=0.1)
    s = LockstepStreamer(send, wait_ack, src, window=4, ack_timeout_s=0.0, on_fault=faults.append)
    s.run()
    assert sent[0] == 5 and sent[1] == 10  # the first step waited for its own acknowledgement
    assert len(faults) == 2 and not faults[0].recovered and faults[1].recovered and faults[1].resends == 2
    assert faults[0].time_boot_ms in sent
    assert sent.count(sent[-1]) == 1 and len(sent) == len(set(sent)) + 2  # the newest sent twice more
    assert sent[-1] == 105 and acked[0] == 105


def test_window_one_is_stop_and_wait():
    v = LazyVehicle()
    src = FunctionSource(lambda t: (0.0, 0.0, 0.0), 0.3, duration_s=0.05)
    LockstepStreamer(v.send, v.wait_ack, src, window=1).run()
    assert v.max_unacked == 1
    with pytest.raises(ValueError):
        LockstepStreamer(v.send, v.wait_ack, src, window=0)


def test_gcs_fly_lockstep_onboard_log_is_the_offline_runs(tmp_path):
    scen = tmp_path / "events.toml"
    scen.write_text("""
name = "events"
duration_s = 3.0
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 0.5
end_s = 2.5
value_deg = 8.0
[[event]]
at_s = 1.0
kind = "load"
mass_kg = 0.2
y_m = 0.1
duration_s = 1.0
[[event]]
at_s = 1.503
kind = "gust"
peak1_N = 0.8
peak2_N = 0.5
""")
    logs = tmp_path / "logs"
    fly = subprocess.run([sys.executable, "-m", "gcs", "fly", "--scenario", str(scen), "--lockstep", "--log-dir",
                          str(logs), "--no-progress"], capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert fly.returncode == 0, fly.stderr
    sim = subprocess.run([sys.executable, "-m", "sitl", "sim", "--scenario", str(scen), "--json", "--no-log"],
                         capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert sim.returncode == 0, sim.stderr
    from gcs.flights import SOURCE_ONBOARD, flight_result
    from gcs.report.onboard import flights_from_onboard

    (onboard,) = sorted(logs.glob("sitl-*.mcap"))
    (fl,) = flights_from_onboard(onboard)
    ours = flight_result(fl, SOURCE_ONBOARD).to_json()
    (offline,) = json.loads(sim.stdout)["runs"]
    assert ours["metrics"]["max_abs_error_deg"] == offline["metrics"]["max_abs_error_deg"]  # bit for bit
    assert ours["metrics"]["rms_error_deg"] == offline["metrics"]["rms_error_deg"]
    assert len(list(logs.glob("gcs-*.mcap"))) == 1


def _frames() -> list[tuple[str, mav.MAVLink_message]]:
    """(direction, message) with its frame: sent ones packed, received ones decoded from bytes."""
    rng = random.Random(5)
    vehicle = mav.MAVLink(None, 1, 1)
    gcs = mav.MAVLink(None, 255, 190)
    signer = mav.MAVLink(None, 1, 1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    dec = mav.MAVLink(None)
    out: list[tuple[str, mav.MAVLink_message]] = []
    for i in range(300):
        t = i * 5
        kind = i % 6
        if kind == 0:
            m = mav.MAVLink_set_attitude_target_message(t, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                                        rng.random())
            m.pack(gcs)
            out.append(("tx", m))
            continue
        if kind == 1:
            m = mav.MAVLink_attitude_message(t, rng.uniform(-1, 1), math.nan if i % 12 == 1 else 0.2, math.inf,
                                             0.0, 0.1, -0.1)
        elif kind == 2:
            m = mav.MAVLink_debug_vect_message(b"SPRX", t * 1000, 1.0, -2.5, 0.0)
        elif kind == 3:
            m = mav.MAVLink_statustext_message(4, b"text \xe9 with odd bytes", i, 0)
        elif kind == 4:
            m = mav.MAVLink_system_time_message(1_700_000_000_000_000 + i, t)
        else:
            m = mav.MAVLink_param_value_message(b"SIM_MASS", rng.random(), 9, 100, i)
        buf = (m.pack(signer) if i % 5 == 0 else m.pack(vehicle))
        out.append(("rx", dec.decode(bytearray(buf))))
    return out


def test_the_recorders_bytes_path_writes_what_the_message_path_writes(tmp_path):
    from gcs.recorder import MavlinkLogWriter, Recorder, WireDecoder
    from logio.reader import iter_messages

    frames = _frames()
    clock = iter(range(1_700_000_000_000_000_000, 1_700_000_000_000_000_000 + 10**12, 1_000_000))
    times = [next(clock) for _ in frames]
    # the pymavlink path, written synchronously
    ref_buf = io.BytesIO()
    core = MavlinkLogWriter(ref_buf, {"k": "v"})
    wd = WireDecoder()
    for (direction, msg), t in zip(frames, times):
        frame, decoded = wd.decode(msg)
        core.write_frame(direction, frame, decoded, t)
    core.finish()
    ref = tmp_path / "ref.mcap"
    ref.write_bytes(ref_buf.getvalue())
    # the live recorder (bytes path), a real file
    path = tmp_path / "live.mcap"
    rec = Recorder(path, {"k": "v"})
    for (direction, msg), t in zip(frames, times):
        rec.record(direction, msg, log_time_ns=t)
    rec.close()
    assert rec.error is None and rec.dropped == 0
    a, b = list(iter_messages(ref)), list(iter_messages(path))
    assert len(a) == len(b) == 2 * len(frames)

    def key(m):  # NaN == NaN for the comparison
        return json.dumps(m, sort_keys=True, default=str) if isinstance(m, dict) else m

    assert [(t, lt, pt, key(p)) for t, lt, pt, p in a] == [(t, lt, pt, key(p)) for t, lt, pt, p in b]


def test_index_reading_gives_what_the_scan_gives(tmp_path):
    import logio.reader as reader
    import logio.records as records
    from gcs.events import LinkFault
    from gcs.recorder import Recorder

    path = tmp_path / "r.mcap"
    rec = Recorder(path, {})
    t0 = 1_700_000_000_000_000_000
    frames = _frames()
    for i, (direction, msg) in enumerate(frames * 3):
        t = t0 + i * 7_000_000  # ~6 s: several chunks
        rec.record(direction, msg, log_time_ns=t)
        if i % 50 == 0:
            rec.record_event(LinkFault(f"event {i}"), log_time_ns=t + 1)
    rec.close()
    with reader.open_log(path) as log:
        assert len(log.summary.chunk_indexes) >= 5
        for topics, lo, hi in ((["/gcs/events"], None, None), (["/mavlink/rx/ATTITUDE", "/gcs/events"], None, None),
                               (None, t0 + 1_000_000_000, t0 + 3_500_000_000), (["/mavlink/raw/tx"], t0, None)):
            wanted = topics
            fast = [(c.topic, m.log_time, m.data) for c, m in
                    reader._messages_in_time_order(log, wanted, lo, hi, records.chunk_messages_indexed)]
            slow = [(c.topic, m.log_time, m.data) for c, m in
                    reader._messages_in_time_order(log, wanted, lo, hi, records.chunk_messages_parsed)]
            assert fast == slow and fast


def test_held_setpoints_turn_each_distinct_quaternion_once_bit_for_bit():
    from gcs.flights import setpoint_euler_rad
    from protocol.mapping import QuaternionError, checked_quat_to_euler

    rng = np.random.default_rng(3)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[::4] = q[1]
    q[7] = [1.0, -0.0, 0.0, 0.0]
    q[8] = [1.0, 0.0, 0.0, 0.0]
    q[9] = [np.nan, 0.0, 0.0, 0.0]
    q[10] = [3.0, 0.0, 0.0, 0.0]  # not a unit quaternion: refused
    want = np.full((len(q), 3), np.nan)
    for i, row in enumerate(q):
        try:
            want[i] = checked_quat_to_euler([float(c) for c in row])
        except QuaternionError:
            pass
    got = setpoint_euler_rad(q)
    assert np.array_equal(got.view(np.uint64), want.view(np.uint64))
    assert setpoint_euler_rad(np.zeros((0, 4))).shape == (0, 3)


def test_the_embedded_sitl_spawned_early_is_waited_for_later():
    from gcs.embedded import EmbeddedSitl

    sitl = EmbeddedSitl(lockstep=True, log_dir=None)
    try:
        sitl.spawn()
        assert sitl.alive()
        done = threading.Event()
        threading.Thread(target=lambda: (sitl.wait_ready(), done.set()), daemon=True).start()
        assert done.wait(60.0)
        assert sitl.connection_string.startswith("udpout:127.0.0.1:")
        sitl.terminate()
    finally:
        code = sitl.stop()
    assert code is not None and not sitl.alive()
