"""`gcs replay LOG.mcap --foxglove PORT`: the pure player (fake clock), the recording's
vehicle-time reads, and the served replay through a real WebSocket client speaking
foxglove.sdk.v1 (tests/foxglove_replay_client.py) against a real lockstep recording."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from foxglove_replay_client import JsonOp, MessageData, PlaybackStateMsg, ReplayClient, TimeUpdate
from gcs_procs import REPO, env, run_gcs
from mcap.reader import make_reader

from gcs.engine.replay import VehicleClock
from gcs.foxglove.replay import (
    Command,
    MessageCursor,
    ParameterTimeline,
    RecordingSource,
    ReplayMessage,
    ReplayPlayer,
    ReplayServer,
    ServeError,
    Status,
    TimeRule,
    metadata_params,
)
from gcs.foxglove.server import parse_address
from logio.reader import open_log

SCENARIO = """
name = "short-fox"
title = "Foxglove replay test: a roll step and a load, 3 s"
duration_s = 3.0
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 0.5
end_s = 2.5
value_deg = 10.0
[[event]]
at_s = 1.0
kind = "load"
mass_kg = 0.1
x_m = 0.0
y_m = 0.1
duration_s = 1.0
"""
ATTITUDE = "/mavlink/rx/ATTITUDE"
SETPOINT = "/mavlink/tx/SET_ATTITUDE_TARGET"
S = 1_000_000_000


# --- a real recording -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("foxreplay")
    (d / "short.toml").write_text(SCENARIO)
    out = d / "rec.mcap"
    res = run_gcs("fly", "--lockstep", "--scenario", str(d / "short.toml"), "--record", str(out),
                  "--no-progress", "--log-dir", str(d), cwd=REPO)
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="module")
def onboard_log(recording: Path) -> Path:
    """The embedded SITL's onboard log of the same flight."""
    found = sorted(recording.parent.glob("sitl-*.mcap"))
    assert len(found) == 1
    return found[0]


def recorded(path: Path) -> list[tuple[str, int, int, bytes, str, str, bytes]]:
    """(topic, log_time, publish_time, data, schema name, schema encoding, schema data) of every
    JSON message, read with mcap's own reader (not ours), in file order."""
    out = []
    with open(path, "rb") as f:
        for schema, ch, m in make_reader(f).iter_messages(log_time_order=False):
            if ch.message_encoding == "json" and schema is not None:
                out.append((ch.topic, m.log_time, m.publish_time, bytes(m.data), schema.name, schema.encoding,
                            bytes(schema.data)))
    return out


# --- the time rule (hand-computed) ----------------------------------------------------------


def test_time_rule_carried_mapped_and_restart() -> None:
    # ATTITUDE pairs: log 10 s <-> vehicle 1 s, log 11 s <-> vehicle 6 s (lockstep: 5x the wall)
    clock = VehicleClock(np.array([10 * S, 11 * S]), np.array([1 * S, 6 * S]), start_ns=9 * S)
    rule = TimeRule(clock.vehicle_at, tolerance_ns=S)
    log = 10 * S + S // 2  # halfway: maps to vehicle 3.5 s
    assert rule.mapped(log) == 3_500_000_000
    # a received frame carrying 3.2 s (within 1 s of 3.5 s): its own time
    assert rule.vehicle_ns("/mavlink/rx/ATTITUDE", log, 3_200_000_000) == 3_200_000_000
    # a sent setpoint: its time_boot_ms is the GCS's clock, so the mapped time
    assert rule.vehicle_ns("/mavlink/tx/SET_ATTITUDE_TARGET", log, 3_200_000_000) == 3_500_000_000
    # a frame without a time (publish == log) and an event: mapped
    assert rule.vehicle_ns("/mavlink/rx/COMMAND_ACK", log, log) == 3_500_000_000
    assert rule.vehicle_ns("/gcs/events", log, log) == 3_500_000_000
    # a restarted vehicle (carried 0.1 s, 3.4 s off): not trusted, mapped
    assert rule.vehicle_ns("/mavlink/rx/ATTITUDE", log, 100_000_000) == 3_500_000_000
    # before the first pair the map runs at the wall's rate; before the boot it is held at 0
    assert rule.vehicle_ns("/gcs/events", 10 * S - 400_000_000, 0) == 600_000_000
    assert rule.vehicle_ns("/gcs/events", 8 * S, 8 * S) == 0
    # an onboard log: log time is vehicle time
    assert TimeRule(None).vehicle_ns("/fc/control", 1234, 1234) == 1234


# --- the pure player over an in-memory source, on a fake clock -------------------------------


def synthetic(n: int = 100, step_ns: int = 100_000_000) -> list[ReplayMessage]:
    """n messages 0.1 s apart from vehicle 1.0 s, alternating topics."""
    return [ReplayMessage(S + i * step_ns, 10 * S + i, S + i * step_ns, "/a" if i % 2 else "/b", b"%d" % i)
            for i in range(n)]


def memory_read(msgs: list[ReplayMessage], calls: list[tuple[int | None, int | None]]):
    def read(v0: int | None, v1: int | None) -> list[ReplayMessage]:
        calls.append((v0, v1))
        return [m for m in msgs if (v0 is None or m.vehicle_ns >= v0) and (v1 is None or m.vehicle_ns < v1)]
    return read


def make_player(msgs: list[ReplayMessage]) -> tuple[ReplayPlayer, list[tuple[int | None, int | None]]]:
    calls: list[tuple[int | None, int | None]] = []
    cursor = MessageCursor(memory_read(msgs, calls), msgs[0].vehicle_ns, msgs[-1].vehicle_ns, block_ns=S)
    return ReplayPlayer(cursor, now_s=100.0, max_step_s=10.0), calls


def test_player_plays_in_vehicle_time_at_speed_and_pauses() -> None:
    msgs = synthetic()  # vehicle 1.0 .. 10.9 s
    p, calls = make_player(msgs)
    assert p.status is Status.PAUSED and p.current_ns == S
    assert p.advance(101.0).messages == []  # paused: a second of the clock plays nothing
    snap = p.control(Command.PLAY, 1.0, None, now_s=101.0)
    assert snap.status is Status.PLAYING and snap.current_ns == S and not snap.did_seek
    step = p.advance(101.25)  # 0.25 s at 1x: vehicle [1.0, 1.25): messages 0, 1, 2
    assert [m.data for m in step.messages] == [b"0", b"1", b"2"] and step.time_ns == 1_250_000_000
    p.control(Command.PLAY, 2.0, None, now_s=101.25)
    step = p.advance(101.5)  # 0.25 s at 2x = 0.5 s of vehicle time: [1.25, 1.75): 3..7
    assert [m.data for m in step.messages] == [b"3", b"4", b"5", b"6", b"7"]
    assert step.time_ns == 1_750_000_000
    # the broadcast vehicle time moves twice as fast as the clock at 2x
    times = [p.advance(101.5 + 0.1 * k).time_ns for k in range(1, 6)]
    assert times == [1_950_000_000, 2_150_000_000, 2_350_000_000, 2_550_000_000, 2_750_000_000]
    snap = p.control(Command.PAUSE, 2.0, None, now_s=102.0)
    assert snap.status is Status.PAUSED and snap.current_ns == 2_750_000_000
    assert p.advance(105.0).messages == []  # paused: nothing, and the time stands
    p.control(Command.PLAY, 1.0, None, now_s=105.0)  # the pause's 3 s do not count
    assert [m.data for m in p.advance(105.1).messages] == [b"18"]  # [2.75, 2.85)
    assert all(c[1] is None or c[1] - (c[0] or 0) >= 0 for c in calls)


def test_player_seek_lands_on_the_vehicle_time() -> None:
    msgs = synthetic()
    p, _ = make_player(msgs)
    snap = p.control(Command.PAUSE, 1.0, 5_050_000_000, now_s=100.0)  # seek while paused
    assert snap.did_seek and snap.current_ns == 5_050_000_000 and snap.status is Status.PAUSED
    step = p.advance(100.5)
    assert step.seeked_to == 5_050_000_000 and step.time_ns == 5_050_000_000 and step.messages == []
    p.control(Command.PLAY, 1.0, None, now_s=100.5)
    got = p.advance(100.7).messages  # [5.05, 5.25): 5.1 and 5.2 s, not 5.0
    assert [m.vehicle_ns for m in got] == [5_100_000_000, 5_200_000_000]
    # seek back while playing: the next messages start at the new time
    p.control(Command.PLAY, 1.0, 2_000_000_000, now_s=100.7)
    step = p.advance(100.8)
    assert step.seeked_to == 2_000_000_000
    assert [m.vehicle_ns for m in step.messages] == [2_000_000_000]  # [2.0, 2.1)
    # a seek outside the recording is clamped to it
    assert p.control(Command.PAUSE, 1.0, 0, now_s=101.0).current_ns == S
    assert p.control(Command.PAUSE, 1.0, 99 * S, now_s=101.0).current_ns == msgs[-1].vehicle_ns


def test_player_ends_once_and_plays_again_from_the_start() -> None:
    msgs = synthetic(10)  # 1.0 .. 1.9 s
    p, _ = make_player(msgs)
    p.control(Command.PLAY, 4.0, None, now_s=0.0)
    step = p.advance(1.0)  # 4 s of vehicle time: past the end
    assert len(step.messages) == 10 and step.state is not None and step.state.status is Status.ENDED
    assert p.current_ns == msgs[-1].vehicle_ns
    again = p.advance(2.0)
    assert again.messages == [] and again.state is None  # ended once
    snap = p.control(Command.PLAY, 4.0, None, now_s=2.0)
    assert snap.did_seek and snap.current_ns == S and snap.status is Status.PLAYING
    assert len(p.advance(3.0).messages) == 10
    # a bad speed keeps the previous one; a huge one is clamped
    assert p.control(Command.PAUSE, float("nan"), None, now_s=3.0).speed == 4.0
    assert p.control(Command.PAUSE, -1.0, None, now_s=3.0).speed == 4.0
    assert p.control(Command.PAUSE, 1e6, None, now_s=3.0).speed == 64.0


def test_a_late_step_slows_playback_instead_of_bursting() -> None:
    msgs = synthetic()
    cursor = MessageCursor(memory_read(msgs, []), msgs[0].vehicle_ns, msgs[-1].vehicle_ns, block_ns=S)
    p = ReplayPlayer(cursor, now_s=0.0, max_step_s=0.1)
    p.control(Command.PLAY, 2.0, None, now_s=0.0)
    step = p.advance(3.0)  # the stepping thread was held up for 3 s: only 0.1 s of it counts
    assert step.time_ns == S + 200_000_000 and [m.data for m in step.messages] == [b"0", b"1"]


def test_parameter_timeline_at_a_vehicle_time() -> None:
    t = ParameterTimeline({"A": 0.1, "B": 2.0},
                          [(5 * S, "A", 0.5), (1 * S, "A", float(np.float32(0.1))), (3 * S, "C", 7.0),
                           (5 * S, "A", 0.25)])
    assert t.at(0) == {"A": 0.1, "B": 2.0}  # before any PARAM_VALUE: the metadata's table
    assert t.at(1 * S) == {"A": 0.1, "B": 2.0}  # 0.1 as a float32 shows the metadata's 0.1
    assert t.at(4 * S) == {"A": 0.1, "B": 2.0, "C": 7.0}
    assert t.at(5 * S)["A"] == 0.25  # two at the same time: the later one in the recording wins
    assert [t.index_at(v) for v in (0, S, 2 * S, 3 * S, 5 * S, 9 * S)] == [0, 1, 1, 2, 4, 4]
    assert metadata_params({"params": '{"A": 1, "B": 0.5, "C": "x", "D": true}'}) == {"A": 1.0, "B": 0.5}
    assert metadata_params({"params": "not json"}) == {} and metadata_params({}) == {}


def test_cursor_gives_each_message_once_in_blocks() -> None:
    msgs = synthetic(100)
    calls: list[tuple[int | None, int | None]] = []
    cur = MessageCursor(memory_read(msgs, calls), S, msgs[-1].vehicle_ns, block_ns=S)
    got: list[ReplayMessage] = []
    for k in range(1, 42):  # the last take reaches past the end (10.9 s)
        got += cur.take(S + k * 250_000_000)
    assert got == msgs  # every one, once, in order
    assert len(calls) <= 12  # about one read per second of vehicle time, not one per take
    assert calls[0][0] is None and calls[-1][1] is None  # the first read from the start, the last to the end


# --- the recording's reads ------------------------------------------------------------------


def test_source_reads_every_message_once_with_its_bytes(recording: Path) -> None:
    rec = recorded(recording)
    src = RecordingSource(recording)
    try:
        topics = sorted({r[0] for r in rec})
        assert sorted(src.topics) == topics
        assert {c.topic: (c.schema_name, c.schema_encoding, c.schema_data) for c in src.channels} == \
            {r[0]: (r[4], r[5], r[6]) for r in rec}
        whole = src.read(None, None)
        assert len(whole) == len(rec)
        assert sorted((m.topic, m.log_ns, m.data) for m in whole) == sorted((r[0], r[1], r[3]) for r in rec)
        vt = [m.vehicle_ns for m in whole]
        assert vt == sorted(vt) and vt[0] == src.start_ns and vt[-1] == src.end_ns
        # the array rule gives the scalar rule's numbers, message for message
        assert [m.vehicle_ns for m in whole] == [src.rule.vehicle_ns(m.topic, m.log_ns, m.publish_ns) for m in whole]
        # received frames play at their own vehicle time (publish time)
        for m in whole:
            if m.topic == ATTITUDE:
                assert m.vehicle_ns == m.publish_ns
        # windows of 0.3 s give the same messages, in the same order
        cur = src.cursor(block_ns=300_000_000)
        blocks: list[ReplayMessage] = []
        t = src.start_ns
        while t <= src.end_ns:
            t += 170_000_000
            blocks += cur.take(t)
        assert [(m.topic, m.log_ns, m.vehicle_ns) for m in blocks] == [(m.topic, m.log_ns, m.vehicle_ns)
                                                                       for m in whole]
        assert cur.reads > 5
    finally:
        src.close()


def test_source_plays_an_onboard_log_on_its_own_clock(onboard_log: Path) -> None:
    src = RecordingSource(onboard_log)
    try:
        assert src.onboard and "/fc/control" in src.topics
        whole = src.read(None, None)
        assert whole and all(m.vehicle_ns == m.log_ns for m in whole)  # log time is vehicle time there
        assert src.start_ns == whole[0].log_ns and src.end_ns == whole[-1].log_ns
        with open(onboard_log, "rb") as f:
            n = sum(1 for _s, ch, _m in make_reader(f).iter_messages() if ch.message_encoding == "json")
        assert len(whole) == n
    finally:
        src.close()


# --- served, through a real WebSocket client -------------------------------------------------


@pytest.fixture()
def served(recording: Path) -> Iterator[tuple[ReplayServer, ReplayClient]]:
    src = RecordingSource(recording)
    server = ReplayServer(src, parse_address("127.0.0.1:0")).start()
    client = ReplayClient(server.url)
    try:
        yield server, client
    finally:
        client.close()
        server.stop()
        src.close()


def test_served_channels_are_the_recordings(served: tuple[ReplayServer, ReplayClient], recording: Path) -> None:
    server, client = served
    rec = recorded(recording)
    want = {r[0]: (r[4], r[5], r[6].decode()) for r in rec}
    assert {t: (c["schemaName"], c["schemaEncoding"], c["schema"]) for t, c in client.channels.items()} == want
    assert {c["encoding"] for c in client.channels.values()} == {"json"}
    assert "playbackControl" in client.server_info["capabilities"]
    start, end = client.server_info["dataStartTime"], client.server_info["dataEndTime"]
    assert start["sec"] * S + start["nsec"] == server.source.start_ns
    assert end["sec"] * S + end["nsec"] == server.source.end_ns


def test_play_delivers_the_recordings_bytes_and_pause_stops(served: tuple[ReplayServer, ReplayClient],
                                                            recording: Path) -> None:
    server, client = served
    rec = [r for r in recorded(recording) if r[0] in (ATTITUDE, SETPOINT)]
    client.subscribe(ATTITUDE, SETPOINT)
    st = client.request("play", 8.0)
    assert st.status == "playing" and st.speed == pytest.approx(8.0)
    # to the end of the recording (its "ended" state), then what was still on its way: a quiet half
    # second alone once ended a loaded run before the first frame had come
    client.wait_for(lambda m: isinstance(m, PlaybackStateMsg) and m.status == "ended", 120.0)
    client.drain_quiet(0.5)
    got = [m for m in client.log if isinstance(m, MessageData)]
    by_topic: dict[str, list[MessageData]] = {}
    for m in got:
        by_topic.setdefault(client.topic_of(m), []).append(m)
    att = [r for r in rec if r[0] == ATTITUDE]
    # every ATTITUDE, bytes as recorded, in order, stamped with its vehicle time (publish time)
    assert [m.data for m in by_topic[ATTITUDE]] == [r[3] for r in att]
    assert [m.log_ns for m in by_topic[ATTITUDE]] == [r[2] for r in att]
    assert [m.data for m in by_topic[SETPOINT]] == [r[3] for r in rec if r[0] == SETPOINT]
    ended = [m for m in client.log if isinstance(m, PlaybackStateMsg) and m.status == "ended"]
    assert len(ended) == 1 and ended[0].current_ns == server.source.end_ns
    # play again (from the start), then pause: nothing after the paused position, then silence
    client.log.clear()
    client.request("play", 1.0)
    client.wait_for(lambda m: isinstance(m, MessageData), 60.0)  # playing: a frame has come
    client.collect(0.2)
    paused = client.request("pause", 1.0)
    assert paused.status == "paused" and 0 < paused.current_ns < server.source.end_ns
    client.drain_quiet(0.3)
    after = [m for m in client.log if isinstance(m, MessageData)]
    assert after and max(m.log_ns for m in after) < paused.current_ns
    assert [m for m in client.collect(0.5) if isinstance(m, MessageData)] == []


def test_seek_lands_on_the_vehicle_time(served: tuple[ReplayServer, ReplayClient], recording: Path) -> None:
    server, client = served
    att = [r for r in recorded(recording) if r[0] == ATTITUDE]
    client.subscribe(ATTITUDE)
    t = (att[10][2] + att[11][2]) // 2 + 1  # between two ATTITUDE frames' vehicle times
    st = client.request("pause", 1.0, seek_ns=t)
    assert st.did_seek and st.current_ns == t and st.status == "paused"
    client.wait_for(lambda m: isinstance(m, TimeUpdate) and m.ns == t, 5.0)
    client.log.clear()
    client.request("play", 2.0)
    first = client.wait_for(lambda m: isinstance(m, MessageData), 10.0)
    assert isinstance(first, MessageData)
    assert first.log_ns >= t and first.data == att[11][3] and first.log_ns == att[11][2]
    times = [m.ns for m in client.log if isinstance(m, TimeUpdate)]
    assert times and min(times) >= t


def test_parameters_are_the_recordings_and_read_only(served: tuple[ReplayServer, ReplayClient],
                                                    recording: Path) -> None:
    server, client = served
    assert "parameters" in client.server_info["capabilities"]
    with open_log(recording) as log:
        flown = json.loads(log.metadata["params"])
    client.ws.send(json.dumps({"op": "getParameters", "parameterNames": [], "id": "all"}))
    got = client.wait_for(lambda m: isinstance(m, JsonOp) and m.body.get("id") == "all", 10.0)
    assert isinstance(got, JsonOp) and got.op == "parameterValues"
    assert {p["name"]: p["value"] for p in got.body["parameters"]} == pytest.approx(flown)
    client.ws.send(json.dumps({"op": "setParameters", "id": "set",
                               "parameters": [{"name": "CTRL_TYPE", "value": 0.0, "type": "float64"}]}))
    got = client.wait_for(lambda m: isinstance(m, JsonOp) and m.body.get("id") == "set", 10.0)
    assert isinstance(got, JsonOp)
    assert got.body["parameters"] == [{"name": "CTRL_TYPE", "type": "float64", "value": flown["CTRL_TYPE"]}]
    assert flown["CTRL_TYPE"] == 2.0  # rdcdrc flown; the set to 0 changed nothing


def test_speed_through_the_socket_on_an_injected_clock(recording: Path) -> None:
    """The server stepped by hand on a fake clock: at 2x, each 0.1 s of the clock broadcasts
    0.2 s more vehicle time, and the ATTITUDE frames published are those it passed."""
    now = [1000.0]
    src = RecordingSource(recording)
    server = ReplayServer(src, parse_address("127.0.0.1:0"), clock=lambda: now[0])  # not started: no thread
    try:
        with ReplayClient(server.url) as client:
            client.subscribe(ATTITUDE)
            st = client.request("play", 2.0)
            assert st.status == "playing" and st.speed == pytest.approx(2.0)
            for _ in range(5):
                now[0] += 0.1
                server.step()
            want = [src.start_ns + k * 200_000_000 for k in range(1, 6)]
            client.wait_for(lambda m: isinstance(m, TimeUpdate) and m.ns == want[-1], 10.0)
            client.drain_quiet(0.2)
            times = [m.ns for m in client.log if isinstance(m, TimeUpdate) and m.ns > src.start_ns]
            assert times == want
            got = [m.log_ns for m in client.log if isinstance(m, MessageData)]
            att = [r[2] for r in recorded(recording) if r[0] == ATTITUDE]
            assert got == [t for t in att if t < want[-1]]
    finally:
        server.stop()
        src.close()


# --- the command line -----------------------------------------------------------------------


def popen_replay(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "gcs", "replay", *args], cwd=REPO, env=env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_cli_serves_until_ctrl_c(recording: Path) -> None:
    proc = popen_replay(str(recording), "--foxglove", "127.0.0.1:0")
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert line.startswith("foxglove: ws://127.0.0.1:") and "Open connection > Foxglove WebSocket" in line
        url = line.split()[1]
        client = ReplayClient(url)
        client.subscribe(ATTITUDE)
        assert client.request("play", 16.0).status == "playing"
        first = client.wait_for(lambda m: isinstance(m, MessageData), 10.0)
        assert isinstance(first, MessageData) and first.data.startswith(b'{"time_boot_ms":')
        client.close()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_cli_bad_files_and_taken_port(recording: Path, tmp_path: Path) -> None:
    missing = run_gcs("replay", str(tmp_path / "nope.mcap"), "--foxglove", "0", cwd=REPO)
    assert missing.returncode == 1 and missing.stderr.strip().count("\n") == 0
    assert "no such log file" in missing.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    bad = run_gcs("replay", str(junk), "--foxglove", "0", cwd=REPO)
    assert bad.returncode == 1 and "not an MCAP file" in bad.stderr and "Traceback" not in bad.stderr
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(recording.read_bytes()[:20000])
    res = run_gcs("replay", str(cut), "--foxglove", "0", cwd=REPO)
    assert res.returncode == 1 and "gcs recover" in res.stderr and "Traceback" not in res.stderr
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = run_gcs("replay", str(recording), "--foxglove", str(s.getsockname()[1]), cwd=REPO)
    assert taken.returncode == 2 and taken.stderr.startswith("gcs: error: --foxglove ")
    assert "port in use" in taken.stderr and taken.stderr.strip().count("\n") == 0
    addr = run_gcs("replay", str(recording), "--foxglove", "nowhere:port", cwd=REPO)
    assert addr.returncode == 2 and "expected [HOST:]PORT" in addr.stderr


def test_server_on_a_taken_port_raises(recording: Path) -> None:
    src = RecordingSource(recording)
    try:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            s.listen()
            with pytest.raises(ServeError, match="cannot serve: .*in use"):
                ReplayServer(src, parse_address(f"127.0.0.1:{s.getsockname()[1]}"))
    finally:
        src.close()
