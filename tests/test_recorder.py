"""The GCS recorder (gcs/recorder.py, on logio.writer): real MAVLink frames, files read back
with mcap's own reader and with logio's."""

from __future__ import annotations

import errno
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common
from recorder_helpers import T0, FakeClock, links, packed, traffic
from waits import wait_until

from gcs.events import FailsafeChanged, ParamRefused, events_json_schema, to_json
from gcs.logread import (
    channel_counts,
    check_mcap_file,
    iter_messages,
    open_log,
    read_columns_detailed,
    read_events,
    read_events_detailed,
    read_series,
    schema_errors,
)
from gcs.recorder import Recorder, mavlink_json_schema
from gcs.recover import recover
from logio.schema import non_finite_fields
from logio.writer import McapWriter
from protocol.logschema import EVENT_SCHEMA, EVENTS_TOPIC

REPO = Path(__file__).resolve().parents[1]


def test_channels_schemas_and_times(tmp_path):
    gcs, fc = links()
    clock = FakeClock()
    rec = Recorder(tmp_path / "gcs.mcap", {"scenario": "s2", "controller": "rdcdrc",
                                           "params": {"K1": 3.0}, "version": "0.1.0"}, clock=clock)
    att = packed(fc, fc.attitude_encode(1234, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    dbg = packed(fc, fc.debug_vect_encode(b"FV", 5_000_000, 1.0, 2.0, 3.0))
    hb = packed(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4, 3))
    txt = packed(fc, fc.statustext_encode(6, b"failsafe: level"))
    rtcm = packed(fc, fc.gps_rtcm_data_encode(0, 4, [1, 2, 3, 250] + [0] * 176))
    sp = packed(gcs, gcs.set_attitude_target_encode(99, 1, 1, 7, [1.0, 0.1, 0.0, 0.0], 0, 0, 0, 0.291))
    for direction, msg in (("rx", att), ("rx", dbg), ("tx", hb), ("rx", txt), ("rx", rtcm), ("tx", sp)):
        clock.t += 1_000_000
        rec.record(direction, msg)
    rec.record("rx", att, log_time_ns=T0 + 50_000_000)  # caller-given log time
    failsafe = FailsafeChanged(text="no setpoint for 0.5 s", active=True, causes=("setpoint_timeout",))
    rec.record_event(failsafe)
    refused = ParamRefused(text="PARAM_SET refused: K1: out of range", name="K1", requested=99.0, value=math.inf,
                           reason="out of range")
    rec.record_event(refused, T0 + 60_000_000)  # log time given positionally
    rec.update_metadata({"result": "max roll 3.5 deg"})
    rec.close()
    st = rec.stats()
    assert st["error"] is None and st["frames"] == 7 and st["dropped"] == 0

    with open(rec.path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {
            "/mavlink/raw/rx", "/mavlink/raw/tx", "/gcs/events", "/mavlink/rx/ATTITUDE", "/mavlink/rx/DEBUG_VECT",
            "/mavlink/tx/HEARTBEAT", "/mavlink/rx/STATUSTEXT", "/mavlink/rx/GPS_RTCM_DATA",
            "/mavlink/tx/SET_ATTITUDE_TARGET"}
        for topic in ("/mavlink/raw/rx", "/mavlink/raw/tx"):
            assert topics[topic].schema_id == 0 and topics[topic].message_encoding == "mavlink"
        schemas = {t: orjson.loads(summary.schemas[c.schema_id].data) for t, c in topics.items() if c.schema_id}
        assert schemas.pop("/gcs/events") == events_json_schema()
        for schema in schemas.values():
            assert schema["type"] == "object" and schema["properties"]
        schemas["/gcs/events"] = events_json_schema()
        decoded = {}
        raw = []
        for _, ch, m in reader.iter_messages():
            if ch.schema_id:
                value = orjson.loads(m.data)
                assert schema_errors(schemas[ch.topic], value) == [], ch.topic
                decoded.setdefault(ch.topic, []).append((m.log_time, m.publish_time, value))
            else:
                raw.append((ch.topic, m.log_time, m.publish_time, m.data))
        metas = [m.metadata for m in reader.iter_metadata()]
    assert metas[0] == {"scenario": "s2", "controller": "rdcdrc", "params": '{"K1":3.0}', "version": "0.1.0"}
    assert metas[1] == {"result": "max roll 3.5 deg"}

    # raw: every frame byte-exact, in order
    assert [r[3] for r in raw] == [bytes(m.get_msgbuf()) for m in (att, dbg, hb, txt, rtcm, sp, att)]
    assert [r[0] for r in raw][:3] == ["/mavlink/raw/rx", "/mavlink/raw/rx", "/mavlink/raw/tx"]
    # log time = the clock (or the caller's); publish time = the vehicle time the message carries
    lt, pt, a = decoded["/mavlink/rx/ATTITUDE"][0]
    assert lt == T0 + 1_000_000 and pt == 1234 * 1_000_000
    assert decoded["/mavlink/rx/ATTITUDE"][1][:2] == (T0 + 50_000_000, 1234 * 1_000_000)
    assert a["roll"] == pytest.approx(0.1, abs=1e-7) and list(a) == list(common.MAVLink_attitude_message.fieldnames)
    assert decoded["/mavlink/rx/DEBUG_VECT"][0][1] == 5_000_000 * 1000
    assert decoded["/mavlink/rx/DEBUG_VECT"][0][2]["name"] == "FV"
    lt, pt, _ = decoded["/mavlink/tx/HEARTBEAT"][0]
    assert pt == lt
    assert decoded["/mavlink/rx/STATUSTEXT"][0][2]["text"] == "failsafe: level"
    assert decoded["/mavlink/rx/GPS_RTCM_DATA"][0][2]["data"][:5] == [1, 2, 3, 250, 0]
    # tx decoded from the wire bytes: float32 values, as the vehicle sees them
    assert decoded["/mavlink/tx/SET_ATTITUDE_TARGET"][0][2]["thrust"] == pytest.approx(0.291, abs=1e-7)
    assert decoded["/mavlink/tx/SET_ATTITUDE_TARGET"][0][2]["q"][1] != 0.1
    events = read_events(rec.path)
    assert events[0] == (T0 + 6_000_000, failsafe)  # stamped by the clock at record_event
    assert events[1][0] == T0 + 60_000_000 and events[1][1].name == "K1" and events[1][1].value == math.inf
    assert open_log(rec.path).metadata["result"] == "max roll 3.5 deg"


def test_schemas_of_every_common_message_are_well_formed():
    for cls in set(common.mavlink_map.values()):
        schema = mavlink_json_schema(cls)
        assert schema["type"] == "object" and schema["required"] == list(cls.fieldnames)
        for name, prop in schema["properties"].items():
            # one type per field: Foxglove's JSON Schema parser takes nothing else
            assert prop["type"] in ("integer", "number", "string", "array"), (cls.msgname, name)
            if prop["type"] == "array":
                assert prop["items"]["type"] in ("integer", "number") and prop["minItems"] == prop["maxItems"] > 0
    s = mavlink_json_schema(common.MAVLink_gps_rtcm_data_message)["properties"]["data"]
    assert s["items"] == {"type": "integer", "minimum": 0, "maximum": 255} and s["maxItems"] == 180
    assert mavlink_json_schema(common.MAVLink_statustext_message)["properties"]["text"]["type"] == "string"
    assert mavlink_json_schema(common.MAVLink_heartbeat_message)["properties"]["base_mode"]["type"] == "integer"
    att = mavlink_json_schema(common.MAVLink_attitude_message)
    assert att["properties"]["roll"]["nonFinite"] == ["NaN", "Infinity", "-Infinity"]
    assert non_finite_fields(att) == {"roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"}
    assert non_finite_fields(mavlink_json_schema(common.MAVLink_attitude_target_message)) >= {"q", "thrust"}
    assert non_finite_fields(mavlink_json_schema(common.MAVLink_statustext_message)) == set()


def test_non_finite_floats_round_trip(tmp_path):
    _, fc = links()
    clock = FakeClock()
    rec = Recorder(tmp_path / "nan.mcap", {}, clock=clock)
    frames = [packed(fc, fc.debug_vect_encode(b"FC", 1, 1.0, math.nan, math.inf)),
              packed(fc, fc.debug_vect_encode(b"FV", 2, -math.inf, 2.0, 3.0)),
              packed(fc, fc.attitude_target_encode(3, 7, [1.0, math.nan, 0.0, 0.0], 0, 0, 0, 0.5)),
              packed(fc, fc.statustext_encode(6, b"NaN"))]  # a text that says NaN stays a text
    for m in frames:
        clock.t += 1_000_000
        rec.record("rx", m)
    rec.close()
    raw: dict = {}
    with open(rec.path, "rb") as f:  # on disk: the strings the schema allows
        for _, ch, m in make_reader(f).iter_messages():
            if ch.schema_id:
                raw.setdefault(ch.topic, []).append(orjson.loads(m.data))
    assert raw["/mavlink/rx/DEBUG_VECT"][0] | {"time_usec": 0} == {"name": "FC", "time_usec": 0, "x": 1.0,
                                                                    "y": "NaN", "z": "Infinity"}
    assert raw["/mavlink/rx/DEBUG_VECT"][1]["x"] == "-Infinity"
    assert raw["/mavlink/rx/ATTITUDE_TARGET"][0]["q"][1] == "NaN"
    # read back: floats again, in dicts and in columns (fast and slow path alike)
    dv = [v for _, _, _, v in iter_messages(rec.path, "/mavlink/rx/DEBUG_VECT")]
    assert dv[0]["x"] == 1.0 and math.isnan(dv[0]["y"]) and dv[0]["z"] == math.inf and dv[1]["x"] == -math.inf
    (_, _, _, text), = iter_messages(rec.path, "/mavlink/rx/STATUSTEXT")
    assert text["text"] == "NaN"
    got = read_columns_detailed(rec.path, {"/mavlink/rx/DEBUG_VECT": ("x", "y", "z"),
                                           "/mavlink/rx/ATTITUDE_TARGET": ("q",)})
    assert got.fast_topics == {"/mavlink/rx/DEBUG_VECT", "/mavlink/rx/ATTITUDE_TARGET"}
    cols = got.columns["/mavlink/rx/DEBUG_VECT"]
    slow = read_series(rec.path, "/mavlink/rx/DEBUG_VECT", ("x", "y", "z"))
    for k in ("x", "y", "z"):
        assert cols[k].dtype.kind == "f" and np.array_equal(cols[k], slow[k], equal_nan=True)
    assert cols["z"].tolist() == [math.inf, 3.0] and math.isnan(got.columns["/mavlink/rx/ATTITUDE_TARGET"]["q"][0, 1])
    # and the raw frames are kept byte for byte
    assert [v for _, _, _, v in iter_messages(rec.path, "/mavlink/raw/rx")] == [bytes(m.get_msgbuf()) for m in frames]


def _wait_until(pred, timeout_s: float = 60.0) -> bool:
    """pred() became true within timeout_s (generous: the machine may be loaded)."""
    return wait_until(pred, timeout_s, poll_s=0.005)


def test_chunks_hold_at_most_one_second_of_log_time(tmp_path):
    gcs, fc = links()
    clock = FakeClock()
    rec = Recorder(tmp_path / "gcs.mcap", {}, clock=clock)
    n = traffic(rec, clock, 5.0, gcs, fc)
    rec.close()
    with open(rec.path, "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = summary.chunk_indexes
    assert 5 <= len(chunks) <= 6
    for ci in chunks:
        assert ci.message_end_time - ci.message_start_time < 1_000_000_000
    assert summary.statistics.message_count == 2 * n
    counts = channel_counts(rec.path)
    assert counts["/mavlink/raw/tx"] == counts["/mavlink/tx/SET_ATTITUDE_TARGET"] + counts["/mavlink/tx/HEARTBEAT"]


def test_open_chunk_is_flushed_when_traffic_stops(tmp_path):
    _, fc = links()
    clock = FakeClock()
    rec = Recorder(tmp_path / "idle.mcap", {}, clock=clock)
    for i in range(10):
        rec.record("rx", packed(fc, fc.attitude_encode(i, 0, 0, 0, 0, 0, 0)))
    assert _wait_until(lambda: rec.stats()["last_log_time_ns"] == clock.t)  # the writer has the 10 frames
    size_before = rec.stats()["bytes"]
    clock.t += 1_500_000_000  # 1.5 s of silence on the link
    assert _wait_until(lambda: rec.stats()["bytes"] > size_before)  # the idle chunk is sealed, on its own
    # a copy of the still-open file (as a SIGKILL would leave it) recovers all 10 frames
    copy = tmp_path / "copy.mcap"
    shutil.copyfile(rec.path, copy)
    rec.close()
    assert recover(copy).messages == 20


def test_unwritable_folder_reported_and_caller_goes_on(tmp_path):
    blocker = tmp_path / "file_not_folder"
    blocker.write_text("x")
    seen = []
    _, fc = links()
    rec = Recorder(blocker / "gcs.mcap", {}, on_error=seen.append)
    rec.record("rx", packed(fc, fc.attitude_encode(1, 0, 0, 0, 0, 0, 0)))  # no exception
    rec.record_event(FailsafeChanged(text="cleared"))
    rec.close()
    st = rec.stats()
    assert st["error"] and "file_not_folder" in st["error"] and seen == [st["error"]]
    assert st["error_count"] == 1 and st["messages"] == 0


class _SmallDisk:
    """A real file that fails with ENOSPC past `budget` bytes (a partial write first), like
    a full disk; truncate frees space again."""

    def __init__(self, path, budget):
        self._f = open(path, "wb", buffering=0)
        self._budget = budget

    def write(self, data):
        room = self._budget - self._f.tell()
        if len(data) > room:
            if room > 0:
                self._f.write(bytes(data[:room]))
            raise OSError(errno.ENOSPC, "No space left on device")
        return self._f.write(data)

    def truncate(self, n):
        return self._f.truncate(n)

    def seek(self, n):
        return self._f.seek(n)

    def close(self):
        self._f.close()


def test_full_disk_stops_cleanly_and_the_file_recovers(tmp_path):
    gcs, fc = links()
    clock = FakeClock()
    seen = []
    path = tmp_path / "full.mcap"
    rec = Recorder(path, {"scenario": "s1"}, clock=clock, on_error=seen.append,
                   opener=lambda p: _SmallDisk(p, budget=60_000))
    for _ in range(8):
        traffic(rec, clock, 1.0, gcs, fc)  # the caller goes on, no exception
        # the writer takes that second before the next one comes (so the disk fills mid-recording)
        assert _wait_until(lambda: rec.stats()["queued"] == 0)
    rec.close()
    st = rec.stats()
    assert st["error"] and "No space" in st["error"] and len(seen) == 1
    assert st["dropped"] > 0
    assert os.path.getsize(path) <= 60_000
    # cut back to its last whole chunk; closed with a summary if that fitted, else recoverable
    _, complete = check_mcap_file(path)
    result = recover(path)
    if complete:
        assert result.intact and result.output is None and not (tmp_path / "full.recovered.mcap").exists()
    else:
        assert result.truncated and result.bytes_discarded == 0  # nothing but whole records on disk
    with open_log(path if complete else result.output) as log:
        assert log.metadata == {"scenario": "s1"} and log.summary.chunk_indexes
        times = [t for _, t, _, _ in iter_messages(log, "/mavlink/raw/tx")]
    assert times and times == sorted(times) and times[0] == T0 + 5_000_000


def test_drops_are_counted_when_the_queue_is_full(tmp_path):
    gcs, _ = links()
    rec = Recorder(tmp_path / "q.mcap", {}, clock=FakeClock(), max_queue=50)
    msg = packed(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4, 3))
    for _ in range(2000):
        rec.record("tx", msg)
    rec.close()
    st = rec.stats()
    assert st["dropped"] > 0 and st["frames"] + st["dropped"] == 2000


def test_record_is_thread_safe(tmp_path):
    gcs, _ = links()
    rec = Recorder(tmp_path / "mt.mcap", {})
    msgs = [packed(gcs, gcs.heartbeat_encode(6, 8, 0, i, 4, 3)) for i in range(500)]

    def worker():
        for m in msgs:
            rec.record("tx", m)

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    rec.close()
    assert rec.stats()["frames"] == 2000 and rec.stats()["dropped"] == 0
    # (the cost per record() call is a figure of benchmarks/bench_log.py, not a test)
    with pytest.raises(ValueError):
        rec.record("up", msgs[0])


_CHILD = r"""
import sys, time
from pymavlink.dialects.v20 import common
from gcs.recorder import Recorder
t = [int(sys.argv[2])]
rec = Recorder(sys.argv[1], {"scenario": "kill"}, clock=lambda: t[0])
gcs = common.MAVLink(None, srcSystem=255, srcComponent=190)
fc = common.MAVLink(None, srcSystem=1, srcComponent=1)
step = 0
while True:
    step += 1
    t[0] += 5_000_000
    m = gcs.set_attitude_target_encode(step * 5, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.291)
    m.pack(gcs)
    rec.record("tx", m)
    if step % 13 == 0:
        a = fc.attitude_encode(step * 5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
        a.pack(fc)
        rec.record("rx", a)
    if step % 200 == 0:  # one second of log time: wait for the writer, then say how far it got
        while rec.stats()["last_log_time_ns"] != t[0]:  # the writer has written this second's last frame
            time.sleep(0.002)  # sleep-ok: the child program's poll (it has no test helpers)
        print(rec.stats()["last_log_time_ns"], flush=True)
"""


def test_sigkilled_recorder_loses_at_most_a_second(tmp_path):
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(path), str(T0)], stdout=subprocess.PIPE,
                             env=env, cwd=REPO, text=True)
    written = None
    try:
        for line in child.stdout:  # wait on the child's own report, not on a timer
            written = int(line)
            if written - T0 >= 4_000_000_000:
                break
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    assert written is not None and written - T0 >= 4_000_000_000
    result = recover(path)
    assert result.truncated
    assert result.last_log_time_ns >= written - 1_000_000_000
    with open_log(result.output) as log:
        assert log.metadata == {"scenario": "kill"}
        times = [t for _, t, _, _ in iter_messages(log, "/mavlink/raw/tx")]
    assert times == sorted(times) and times[0] == T0 + 5_000_000
    assert len(times) == (times[-1] - T0) // 5_000_000  # nothing missing before the cut


def test_undecodable_events_are_skipped_and_counted_never_guessed(tmp_path):
    """An older recording's free-form /gcs/events records next to a typed one."""
    path = tmp_path / "old.mcap"
    failsafe = FailsafeChanged(text="failsafe: level", active=True, causes=("setpoint_timeout",))
    with open(path, "wb") as f:
        w = McapWriter(f, library="test")
        cid = w.json_channel(EVENTS_TOPIC, EVENT_SCHEMA)  # the schema the first recorder wrote
        for k, obj in enumerate([{"kind": "link", "text": "up", "data": {"port": 14550}}, to_json(failsafe),
                                 {"kind": "arm", "text": "armed", "time_boot_ms": "soon"},  # a field of the wrong type
                                 {"kind": "failsafe"}]):  # a known kind, its text missing
            w.add(cid, T0 + k, T0 + k, orjson.dumps(obj))
        w.finish()
    got = read_events_detailed(path)
    assert got.undecodable == 3 and got.events == [(T0 + 1, failsafe)]
    assert read_events(path) == got.events
    with pytest.raises(TypeError):
        Recorder(tmp_path / "x.mcap", {}).record_event("link")  # a kind string is not an event
