"""The onboard log (sitl/onboard/log.py, on logio.writer) read back with mcap's own reader
and with logio's; killed and full-disk writers."""

from __future__ import annotations

import datetime as dt
import errno
import math
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from waits import wait_until

from logio.columns import read_columns_detailed, read_series
from logio.reader import iter_messages
from logio.recover import recover
from logio.schema import schema_errors
from protocol.link import VEHICLE_COMPID, VEHICLE_SYSID
from protocol.logschema import TOPIC_CONTROL, TOPIC_LOOP, TOPIC_TRUTH
from sitl.control.base import ControlOutput
from sitl.onboard.log import OnboardLog, chunk_header_bytes, default_log_path, message_index_bytes
from sitl.vehicle.records import TickRecord

DOCUMENTED_CONTROL_FIELDS = ("t_ns", "ctrl", "eta", "sigma", "eta_ref", "eta_r1", "eta_r2", "xi", "sigma_r",
                         "u_I", "u_D", "f_c", "fv_hat", "sigma_hat", "gain")
DOCUMENTED_TRUTH_FIELDS = ("t_ns", "eta", "sigma", "omega_rad_s", "dist_torque_Nm", "saturated")


def _vec(k: int, i: int) -> tuple[float, float, float]:
    return (math.sin(0.001 * i + k), math.cos(0.002 * i + k) * 0.1, 1e-3 * k * i)


def make_records(n: int, start_ns: int = 0) -> list[TickRecord]:
    """n deterministic 1 ms ticks."""
    out = []
    for i in range(n):
        ctrl = ControlOutput(*[_vec(k, i) for k in range(10)])
        out.append(TickRecord(start_ns + i * 1_000_000, 2, _vec(11, i), _vec(12, i), _vec(13, i), ctrl,
                              _vec(14, i), _vec(15, i), (1000.0 + i, 1001.0, 1002.0, 1003.5), _vec(16, i),
                              saturated=i % 7 == 0))
    return out


def write_log(path, records, background=False, loop_every=1000, **kw) -> OnboardLog:
    log = OnboardLog(path, {"scenario": "step", "params": {"K1": 3.0}, "seed": 7}, background=background, **kw)
    for i, rec in enumerate(records):
        log.append(rec)
        if i % loop_every == loop_every - 1:
            log.append_loop({"t_ns": rec.t_ns, "ticks": loop_every, "late_ticks": 0, "period_err_p99_us": 12.5})
    log.close()
    return log


def check_schema_shape(schema: dict) -> None:
    assert schema["type"] == "object"
    assert isinstance(schema["properties"], dict) and schema["properties"]
    for name, prop in schema["properties"].items():
        assert prop.get("type") in ("integer", "number", "string", "array", "object", "boolean"), name
    assert set(schema["required"]) <= set(schema["properties"])


def test_default_log_path_names_and_counter(tmp_path):
    now = dt.datetime(2026, 3, 4, 5, 6, 7, tzinfo=dt.UTC)
    p = default_log_path(tmp_path, "sitl", now)
    assert p == tmp_path / "sitl-20260304T050607Z.mcap"
    p.write_bytes(b"")
    p2 = default_log_path(tmp_path, "sitl", now)
    assert p2 == tmp_path / "sitl-20260304T050607Z-1.mcap"
    # an aware time in another zone is converted to UTC
    cet = dt.timezone(dt.timedelta(hours=1))
    assert default_log_path(tmp_path, "gcs", now.astimezone(cet)).name == "gcs-20260304T050607Z.mcap"


def test_log_reads_back_with_schemas_fields_and_metadata(tmp_path):
    records = make_records(2500)
    log = write_log(tmp_path / "sitl.mcap", records)
    assert log.error is None and log.stats()["ticks"] == 2500
    with open(log.path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {TOPIC_CONTROL, TOPIC_TRUTH, TOPIC_LOOP}
        schemas = {}
        for ch in topics.values():
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema" and ch.message_encoding == "json"
            schemas[ch.topic] = orjson.loads(schema.data)
            check_schema_shape(schemas[ch.topic])
        counts = {topics_by_id.topic: 0 for topics_by_id in summary.channels.values()}
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            decoded = orjson.loads(message.data)
            assert schema_errors(schemas[channel.topic], decoded) == []
            assert message.log_time == message.publish_time == decoded["t_ns"]
            if channel.topic == TOPIC_CONTROL:
                assert tuple(decoded) == DOCUMENTED_CONTROL_FIELDS
            elif channel.topic == TOPIC_TRUTH:
                assert tuple(decoded) == DOCUMENTED_TRUTH_FIELDS
        assert counts == {TOPIC_CONTROL: 2500, TOPIC_TRUTH: 2500, TOPIC_LOOP: 2}
        meta = list(reader.iter_metadata())
        assert [m.name for m in meta] == ["rdcdrc"]
        # the vehicle's identity first (the report pairs flights by it), then the caller's keys
        assert meta[0].metadata == {"sysid": str(VEHICLE_SYSID), "compid": str(VEHICLE_COMPID),
                                    "scenario": "step", "params": '{"K1":3.0}', "seed": "7"}
    # values survive exactly (floats round-trip through JSON)
    first = next(iter_messages(log.path, TOPIC_CONTROL))
    assert first[3]["u_D"] == list(records[0].control.u_D)
    series = read_series(log.path, TOPIC_TRUTH, ["t_ns", "omega_rad_s", "saturated"])
    assert series["omega_rad_s"].shape == (2500, 4)
    # the tick's mixer clipping, as the report reads it (gcs.report.onboard)
    assert [bool(x) for x in series["saturated"]] == [r.saturated for r in records]
    assert sum(r.saturated for r in records) == 358
    assert series["t_ns"][-1] == 2499 * 1_000_000


def test_chunks_are_whole_seconds_of_vehicle_time(tmp_path):
    log = write_log(tmp_path / "sitl.mcap", make_records(3500, start_ns=250_000_000))
    with open(log.path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) == 4  # [0.25, 1), [1, 2), [2, 3), [3, 3.749]
    for ci in chunks:
        assert ci.message_start_time // 10**9 == ci.message_end_time // 10**9
        assert ci.message_end_time - ci.message_start_time < 10**9


def test_same_records_same_bytes_in_both_modes(tmp_path):
    records = make_records(2200)
    a = write_log(tmp_path / "a.mcap", records, background=False)
    b = write_log(tmp_path / "b.mcap", records, background=True)
    c = write_log(tmp_path / "c.mcap", records, background=False)
    assert a.path.read_bytes() == b.path.read_bytes() == c.path.read_bytes()


def test_deferred_encoding_gives_the_in_line_bytes(tmp_path):
    """Lockstep's deferred mode (append keeps, encode_pending encodes later): the in-line mode's
    bytes whatever the encoding's timing, /fc/loop after the ticks before it, the rest at close,
    and never more than MAX_PENDING ticks kept."""
    from sitl.onboard.log import MAX_PENDING

    records = make_records(2200)
    line = write_log(tmp_path / "line.mcap", records, background=False)
    at_close = write_log(tmp_path / "close.mcap", records, background=False, deferred=True)
    assert at_close.deferred and not line.deferred

    log = OnboardLog(tmp_path / "steps.mcap", {"scenario": "step", "params": {"K1": 3.0}, "seed": 7},
                     background=False, deferred=True)
    for i, rec in enumerate(records):
        log.append(rec)
        if i % 7 == 6:  # at uneven points: most ticks wait a while
            log.encode_pending()
        if i % 1000 == 999:
            log.append_loop({"t_ns": rec.t_ns, "ticks": 1000, "late_ticks": 0, "period_err_p99_us": 12.5})
            assert not log._pending  # the loop message took every tick before it
    log.close()
    assert line.path.read_bytes() == at_close.path.read_bytes() == log.path.read_bytes()
    assert log.ticks == line.ticks == 2200 and log.dropped == 0

    bound = OnboardLog(tmp_path / "bound.mcap", {}, background=False, deferred=True)
    for rec in make_records(MAX_PENDING + 10):
        bound.append(rec)
        assert len(bound._pending) < MAX_PENDING  # append encodes in line once MAX_PENDING wait
    bound.close()
    assert bound.ticks == MAX_PENDING + 10


def test_fast_column_path_gives_what_the_slow_decode_gives(tmp_path):
    log = write_log(tmp_path / "sitl.mcap", make_records(2500))
    wanted = {TOPIC_CONTROL: ("ctrl", "eta", "u_D", "gain"),
              TOPIC_TRUTH: ("omega_rad_s", "dist_torque_Nm", "saturated"),
              TOPIC_LOOP: ("ticks", "late_ticks"), "/fc/absent": ("x",)}
    got = read_columns_detailed(log.path, wanted)
    assert got.fast_topics == {TOPIC_CONTROL, TOPIC_TRUTH, TOPIC_LOOP}  # the fast path ran for these
    for topic, fields in wanted.items():
        slow = read_series(log.path, topic, fields)
        cols = got.columns[topic]
        assert set(cols) == set(slow) == {"log_time_ns", "publish_time_ns", *fields}
        for k, v in slow.items():
            assert cols[k].dtype == v.dtype and cols[k].shape == v.shape, (topic, k)
            assert np.array_equal(cols[k], v), (topic, k)
    assert got.columns[TOPIC_CONTROL]["eta"].shape == (2500, 3) and len(got.columns["/fc/absent"]["x"]) == 0


def test_hand_packed_records_match_mcap():
    entries = [(5, 0), (6, 100), (7, 260)]
    builder = RecordBuilder()
    MessageIndex(channel_id=3, records=entries).write(builder)
    assert message_index_bytes(3, [x for e in entries for x in e]) == builder.end()
    data = b"compressed bytes"
    Chunk(compression="zstd", data=data, message_start_time=10, message_end_time=20, uncompressed_crc=99,
          uncompressed_size=1234).write(builder)
    assert chunk_header_bytes(10, 20, 1234, 99, "zstd", len(data)) + data == builder.end()


def test_unwritable_folder_is_reported_not_raised(tmp_path):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x")
    seen = []
    log = OnboardLog(blocker / "sitl.mcap", {}, background=True, on_error=seen.append)
    for rec in make_records(10):
        log.append(rec)
    log.close()
    assert log.error is not None and "not_a_folder" in log.error
    assert seen == [log.error] and log.error_count >= 1


class _SmallDisk:
    """A real file that fails with ENOSPC past `budget` bytes (partial write first), like a
    full disk; truncate frees space again."""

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


@pytest.mark.parametrize(("background", "deferred"), [(False, False), (True, False), (False, True)])
def test_full_disk_keeps_what_was_written_readable(tmp_path, background, deferred):
    records = make_records(4000)
    path = tmp_path / "full.mcap"
    seen = []
    log = OnboardLog(path, {}, background=background, on_error=seen.append,
                     opener=lambda p: _SmallDisk(p, budget=1_500_000), deferred=deferred)
    for i, rec in enumerate(records):
        log.append(rec)  # never raises
        if deferred and i % 5 == 4:
            log.encode_pending()  # nor does this: the error stops the log
    log.close()
    if deferred:  # every tick was encoded or counted as dropped, none left kept
        assert log.ticks + log.dropped == len(records) and not log._pending
    assert log.error is not None and "No space" in log.error and len(seen) == 1
    # Cut back to its last whole chunk and closed with a summary: a normal indexed file.
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and len(summary.chunk_indexes) >= 1
        times = [m.log_time for _, ch, m in reader.iter_messages(topics=[TOPIC_CONTROL])]
        total = sum(1 for _ in reader.iter_messages())
        assert summary.statistics.message_count == total
    assert times == [r.t_ns for r in records[: len(times)]]
    assert len(times) % 1000 == 0 and 0 < len(times) < 4000  # whole seconds kept


def test_dev_full_reports_error(tmp_path):
    log = OnboardLog("/dev/full", {}, background=False)
    for rec in make_records(5):
        log.append(rec)
    log.close()
    assert log.error is not None and log.error_count >= 1


def test_killed_onboard_log_recovers_whole_seconds(tmp_path):
    log = write_log(tmp_path / "sitl.mcap", make_records(4500))
    data = log.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    result = recover(cut)
    assert result.truncated and result.metadata == 1
    ticks = [t for _, t, _, _ in iter_messages(result.output, TOPIC_CONTROL)]
    assert ticks == [i * 1_000_000 for i in range(len(ticks))] and len(ticks) in (2000, 3000)


REPO = Path(__file__).resolve().parents[1]
_CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[2])
from test_onboard_log import make_records
from sitl.onboard.log import OnboardLog
log = OnboardLog(sys.argv[1], {"scenario": "kill"}, background=True)
print(log.writer_pid, flush=True)
records = make_records(60_000)
for i, rec in enumerate(records):
    log.append(rec)
    if i and i % 1000 == 0:  # the first tick of a new second: it seals the previous second's chunk
        while log.stats()["chunks"] < i // 1000:  # the writer process has sealed and written it
            time.sleep(0.002)  # sleep-ok: the child program's poll (it has no test helpers)
        print(rec.t_ns, log.stats()["chunks"], flush=True)
time.sleep(60)  # sleep-ok: the child program waits to be killed
"""


def _pid_gone(pid: int, timeout_s: float = 30.0) -> bool:
    """Wait for a process that is not our child (an orphan) to end."""

    def gone() -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        return False

    return wait_until(gone, timeout_s)


@pytest.mark.parametrize("kill_writer_too", [False, True])
def test_sigkilled_background_log_loses_at_most_a_second(tmp_path, kill_writer_too):
    """A SIGKILLed SITL: its writer process writes every tick it was given and finishes the
    file; both killed: the whole chunks stay, recoverable (at most about 1 s lost)."""
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(path), str(REPO / "tests")], stdout=subprocess.PIPE,
                             env=env, cwd=REPO, text=True)
    sealed_before = None
    writer_pid = None
    try:
        writer_pid = int(child.stdout.readline())
        for line in child.stdout:  # the child's own report, not a timer
            t_ns, chunks = map(int, line.split())
            if chunks >= 3:
                sealed_before = t_ns
                break
    finally:
        if kill_writer_too and writer_pid:
            os.kill(writer_pid, signal.SIGKILL)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
        assert writer_pid is not None and _pid_gone(writer_pid)
    assert sealed_before is not None
    if kill_writer_too:
        result = recover(path)
        assert result.truncated and result.metadata == 1
        kept = result.output
    else:
        with open(path, "rb") as f:  # finished by the writer process: summary, footer, every tick it had
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics.message_count >= 2 * sealed_before // 1_000_000
        kept = path
    ticks = [t for _, t, _, _ in iter_messages(kept, TOPIC_CONTROL)]
    # every tick before the last sealed second is there, in order, none missing
    assert ticks == [i * 1_000_000 for i in range(len(ticks))] and ticks[-1] >= sealed_before - 1_000_000
    if not kill_writer_too:
        assert ticks[-1] >= sealed_before


def _can_mount_tmpfs() -> bool:
    return hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("mount") is not None


@pytest.fixture
def tiny_disk(tmp_path):
    """A real 512 KiB tmpfs (root only), unmounted afterwards."""
    if not _can_mount_tmpfs():
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mnt)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode(errors='replace').strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_a_really_full_disk_is_reported_and_the_log_stays_readable(tiny_disk):
    path = tiny_disk / "sitl.mcap"
    seen = []
    records = make_records(4000)
    log = write_log(path, records, background=True, on_error=seen.append)
    assert log.error is not None and "No space" in log.error and seen == [log.error]
    if path.stat().st_size and recover_needed(path):
        kept = recover(path, tiny_disk.parent / "kept.mcap").output
    else:
        kept = path
    times = [t for _, t, _, _ in iter_messages(kept, TOPIC_CONTROL)]
    assert times == [r.t_ns for r in records[: len(times)]] and len(times) % 1000 == 0


def recover_needed(path) -> bool:
    from logio.reader import check_mcap_file

    return not check_mcap_file(path)[1]


def test_ticks_encoded_in_one_call_are_the_bytes_of_one_call_each(tmp_path: Path) -> None:
    """TickEncoder.tick_batch (a run of ticks serialised as one JSON array, cut between its objects)
    writes the bytes tick() writes tick by tick, with the values that format differently: NaN and
    infinities (null), -0.0, the smallest and largest doubles, a saturated flag; and a batch that
    crosses a chunk's second."""
    import io

    from sitl.onboard.log_process import SLOT, TickEncoder

    odd = [math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.7976931348623157e308, 1e-5, 1e16, 0.1, -2.5]
    slots = [(999_000_000 + k * 1_000_000, 2, 0, *[odd[(k + i) % len(odd)] for i in range(52)], float(k % 3 == 0))
             for k in range(40)]
    assert len(slots[0]) == len(SLOT.unpack_from(bytes(SLOT.size)))
    out = []
    for batched in (False, True):
        stream = io.BytesIO()
        enc = TickEncoder(stream, {"k": "v"})
        if batched:
            enc.tick_batch(slots[:7])
            enc.tick_batch([])
            enc.tick_batch(slots[7:])
        else:
            for v in slots:
                enc.tick(v)
        enc.writer.finish()
        out.append((stream.getvalue(), enc.ticks, enc.last_t))
    assert out[0] == out[1]
    assert out[0][1:] == (40, slots[-1][0])
    path = tmp_path / "batched.mcap"
    path.write_bytes(out[1][0])
    with path.open("rb") as f:
        msgs = [orjson.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/fc/truth"])]
    assert [m["t_ns"] for m in msgs] == [v[0] for v in slots]
    assert any(x is None for m in msgs for x in m["eta"])
    assert msgs[0]["saturated"] is True and msgs[1]["saturated"] is False
