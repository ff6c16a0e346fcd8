"""tlog export/import (gcs/tlog.py), recovery of cut recordings (logio/recover.py) and the
reader's errors, time windows and fast column path (logio/reader.py and logio/columns.py, through gcs/logread.py)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common
from recorder_helpers import T0, FakeClock, links, packed, traffic

from gcs.events import ScenarioEventSent
from gcs.logread import channel_counts, iter_messages, open_log, read_columns, read_columns_detailed, read_series
from gcs.recorder import Recorder
from gcs.recover import recover, recovered_path
from gcs.tlog import export_tlog, import_tlog
from logio.errors import LogError, LogNotFoundError, NotMcapError, TlogFormatError, TruncatedLogError


def signed_link(srcSystem, srcComponent):
    mav = common.MAVLink(None, srcSystem=srcSystem, srcComponent=srcComponent)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.link_id = 1
    mav.signing.timestamp = 123_456
    mav.signing.sign_outgoing = True
    return mav


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 6 s recording with the real traffic mix, plus signed and MAVLink 1 frames and an event."""
    path = tmp_path_factory.mktemp("rec") / "gcs.mcap"
    gcs, fc = links()
    clock = FakeClock()
    rec = Recorder(path, {"scenario": "s1", "controller": "pid"}, clock=clock)
    traffic(rec, clock, 3.0, gcs, fc)
    sgcs = signed_link(255, 190)
    for _ in range(5):
        clock.t += 1_000_000
        rec.record("tx", packed(sgcs, sgcs.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
    v1 = fc.heartbeat_encode(2, 8, 128, 0, 4, 3)
    v1.pack(fc, force_mavlink1=True)
    rec.record("rx", v1)
    rec.record_event(ScenarioEventSent(text="halfway", event="halfway", at_s=3.0))
    traffic(rec, clock, 3.0, gcs, fc)
    rec.update_metadata({"done": "yes"})
    rec.close()
    assert rec.stats()["error"] is None
    return path


def _decoded(path):
    return [(t, lt, pt, v) for t, lt, pt, v in iter_messages(path) if t.startswith("/mavlink/") and "/raw/" not in t]


def test_tlog_round_trip_is_byte_identical(recording, tmp_path):
    t1, t2 = tmp_path / "a.tlog", tmp_path / "b.tlog"
    n = export_tlog(recording, t1)
    raw = list(iter_messages(recording, ["/mavlink/raw/rx", "/mavlink/raw/tx"]))
    assert n == len(raw)
    # MAVProxy's format: big-endian us timestamp, then the frame
    data = t1.read_bytes()
    first_ts, = struct.unpack(">Q", data[:8])
    assert first_ts == raw[0][1] // 1000 and data[8:8 + len(raw[0][3])] == raw[0][3]
    assert len(data) == sum(8 + len(r[3]) for r in raw)

    result = import_tlog(t1, tmp_path / "b.mcap")
    assert result.frames == n and result.undecoded == 0 and not result.truncated
    assert export_tlog(tmp_path / "b.mcap", t2) == n
    assert t2.read_bytes() == data
    # directions by source system, and the same decoded channels as the live recording
    counts = channel_counts(tmp_path / "b.mcap")
    original = channel_counts(recording)
    assert counts["/mavlink/raw/tx"] == original["/mavlink/raw/tx"]
    assert counts["/mavlink/tx/COMMAND_LONG"] == 5
    assert _decoded(tmp_path / "b.mcap") == _decoded(recording)


def test_import_keeps_undecodable_frames_and_reports_a_cut_tail(tmp_path):
    _, fc = links()
    good = packed(fc, fc.attitude_encode(10, 0.1, 0, 0, 0, 0, 0)).get_msgbuf()
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = (60000).to_bytes(3, "little")  # a message id not in common
    frames = [bytes(good), bytes(bad_crc), bytes(unknown), bytes(good)]
    tlog = tmp_path / "in.tlog"
    tlog.write_bytes(b"".join(struct.pack(">Q", 1_700_000_000_000_000 + i) + f for i, f in enumerate(frames)))
    result = import_tlog(tlog, tmp_path / "in.mcap")
    assert (result.frames, result.decoded, result.undecoded, result.truncated) == (4, 2, 2, False)
    export_tlog(tmp_path / "in.mcap", tmp_path / "out.tlog")
    assert (tmp_path / "out.tlog").read_bytes() == tlog.read_bytes()

    cut = tmp_path / "cut.tlog"
    cut.write_bytes(tlog.read_bytes()[:-5])
    assert import_tlog(cut, tmp_path / "cut.mcap").truncated


def test_import_rejects_what_is_not_a_tlog(tmp_path, recording):
    with pytest.raises(TlogFormatError):
        import_tlog(recording, tmp_path / "x.mcap")  # an MCAP file is not a tlog
    with pytest.raises(LogNotFoundError):
        import_tlog(tmp_path / "missing.tlog", tmp_path / "y.mcap")
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "x.mcap.part").exists()


def _whole_chunk_messages(path, cut):
    """Messages in the chunks that lie entirely before byte offset `cut`."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        chunks = [c for c in reader.get_summary().chunk_indexes if c.chunk_start_offset + c.chunk_length <= cut]
        if not chunks:
            return []
        last = max(c.message_end_time for c in chunks)
        return [(ch.topic, m.log_time, m.data) for _, ch, m in reader.iter_messages(ending_at=last)]


@pytest.mark.parametrize("fraction", [0.05, 0.3, 0.5, 0.77, 0.93, 0.999])
def test_cut_recording_recovers_to_a_valid_indexed_file(recording, tmp_path, fraction):
    data = recording.read_bytes()
    cut = int(len(data) * fraction)
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[:cut])
    with pytest.raises(TruncatedLogError):
        open_log(path)
    result = recover(path)
    assert result.output == tmp_path / "cut.recovered.mcap" and result.truncated
    expected = _whole_chunk_messages(recording, cut)
    with open(result.output, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == len(expected) == result.messages
        assert len(summary.chunk_indexes) == result.chunks
        got = [(ch.topic, m.log_time, m.data) for _, ch, m in reader.iter_messages()]
        assert got == expected
        assert list(reader.iter_metadata())[0].metadata == {"scenario": "s1", "controller": "pid"}
    if expected:  # all but (at most) the last second before the cut
        with open(recording, "rb") as f:
            reader = make_reader(f)
            cut_chunks = [c for c in reader.get_summary().chunk_indexes if c.chunk_start_offset < cut]
        assert result.last_log_time_ns >= max(c.message_start_time for c in cut_chunks) - 1_000_000_000


def test_chunk_items_are_mcaps_records_with_the_messages_as_tuples(recording):
    """Recovery's struct scan of a chunk gives what mcap's parser gives, record for record."""
    from mcap.records import Chunk, Message

    from logio.records import DAMAGE_ERRORS, chunk_items, chunk_records, parse_record, scan_records

    with open(recording, "rb") as f:
        f.seek(8)
        chunks = [rec for rec in map(parse_record, scan_records(f, recording.stat().st_size)) if isinstance(rec, Chunk)]
    assert len(chunks) > 2
    for chunk in chunks:
        items, records = chunk_items(chunk), chunk_records(chunk)
        assert len(items) == len(records)
        for item, rec in zip(items, records, strict=True):
            if isinstance(rec, Message):
                assert item == (rec.channel_id, rec.sequence, rec.log_time, rec.publish_time, bytes(rec.data))
            else:
                assert item == rec  # a schema or a channel, as mcap parsed it
    damaged = Chunk(**{**chunks[1].__dict__, "uncompressed_crc": chunks[1].uncompressed_crc ^ 1})
    with pytest.raises(DAMAGE_ERRORS, match="(?i)crc"):  # recovery stops before a damaged chunk
        chunk_items(damaged)


@pytest.mark.parametrize("fraction", [0.3, 0.77, 1.0])
def test_chunks_end_ns_is_the_last_whole_chunks_end(recording, tmp_path, fraction):
    """What a reader polling a log being written sees: the end time of the last whole chunk."""
    from logio.records import chunks_end_ns

    data = recording.read_bytes()
    cut = int(len(data) * fraction)
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[:cut])
    with open(recording, "rb") as f:
        whole = [c for c in make_reader(f).get_summary().chunk_indexes if c.chunk_start_offset + c.chunk_length <= cut]
    assert chunks_end_ns(path) == (max(c.message_end_time for c in whole) if whole else None)
    assert chunks_end_ns(tmp_path / "missing.mcap") is None


def test_recover_of_a_complete_file_writes_nothing_and_says_so(recording, tmp_path):
    result = recover(recording, tmp_path / "copy.mcap")
    assert result.intact and result.output is None and not (tmp_path / "copy.mcap").exists()
    assert not result.truncated and result.bytes_discarded == 0 and result.metadata == 2
    assert result.messages == sum(channel_counts(recording).values())
    assert "nothing to recover" in result.describe()
    assert recovered_path("logs/gcs-x.mcap").name == "gcs-x.recovered.mcap"


def test_recover_of_a_file_with_a_lost_footer_keeps_every_chunk(recording, tmp_path):
    data = recording.read_bytes()
    cut = tmp_path / "nofooter.mcap"
    cut.write_bytes(data[:-40])  # the footer and closing magic lost, the summary torn
    result = recover(cut)
    assert result.truncated and not result.intact and result.output.exists()
    assert list(iter_messages(result.output)) == list(iter_messages(recording))
    assert "messages in" in result.describe()


_GCS_FIELDS = {"/mavlink/rx/ATTITUDE": ("time_boot_ms", "roll", "pitch", "yaw"),
               "/mavlink/rx/DEBUG_VECT": ("name", "x", "y", "z"),
               "/mavlink/rx/ACTUATOR_OUTPUT_STATUS": ("actuator",),
               "/mavlink/tx/SET_ATTITUDE_TARGET": ("q", "thrust"),
               "/mavlink/rx/NOT_THERE": ("x",)}


def test_read_columns_fast_path_equals_the_slow_decode(recording):
    got = read_columns_detailed(recording, _GCS_FIELDS)
    assert got.fast_topics == set(_GCS_FIELDS) - {"/mavlink/rx/NOT_THERE"}  # the fast path ran
    assert read_columns(recording, _GCS_FIELDS).keys() == got.columns.keys()
    for topic, fields in _GCS_FIELDS.items():
        slow = read_series(recording, topic, fields)
        cols = got.columns[topic]
        assert set(cols) == set(slow)
        for k, v in slow.items():
            assert cols[k].dtype == v.dtype and cols[k].shape == v.shape, (topic, k)
            assert np.array_equal(cols[k], v) if v.dtype == object else np.array_equal(cols[k], v, equal_nan=True)
    assert got.columns["/mavlink/rx/ACTUATOR_OUTPUT_STATUS"]["actuator"].shape[1] == 32


def test_read_columns_falls_back_where_the_fast_path_cannot(tmp_path):
    """A field missing in some messages (an older recording's JSON): read_series's answer."""
    gcs, fc = links()
    clock = FakeClock()
    rec = Recorder(tmp_path / "mixed.mcap", {}, clock=clock)
    for k in range(5):
        clock.t += 1_000_000
        rec.record("rx", packed(fc, fc.attitude_encode(k, 0.1 * k, 0, 0, 0, 0, 0)))
    rec.close()
    wanted = {"/mavlink/rx/ATTITUDE": ("roll", "no_such_field")}
    got = read_columns_detailed(rec.path, wanted)
    assert got.fast_topics == set()
    cols = got.columns["/mavlink/rx/ATTITUDE"]
    assert np.isnan(cols["no_such_field"]).all() and cols["roll"].tolist() == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])


def test_clear_errors_for_missing_non_mcap_and_empty_files(tmp_path):
    with pytest.raises(LogNotFoundError):
        open_log(tmp_path / "nope.mcap")
    with pytest.raises(FileNotFoundError):  # also an OSError for callers that catch that
        recover(tmp_path / "nope.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("these are not the frames you are looking for")
    for fn in (open_log, recover):
        with pytest.raises(NotMcapError):
            fn(text)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(TruncatedLogError):
        open_log(empty)
    magic_only = tmp_path / "magic.mcap"
    magic_only.write_bytes(b"\x89MCAP0\r\n\x01\x00")
    with pytest.raises(TruncatedLogError):
        recover(magic_only)
    assert issubclass(NotMcapError, LogError) and issubclass(TruncatedLogError, LogError)


def test_time_windows_use_the_index(recording):
    everything = list(iter_messages(recording, "/mavlink/rx/ATTITUDE"))
    lo, hi = T0 + 2_000_000_000, T0 + 3_500_000_000
    with open_log(recording) as log:
        window = list(iter_messages(log, "/mavlink/rx/ATTITUDE", lo, hi))
        overlapping = [c for c in log.summary.chunk_indexes if c.message_end_time >= lo and c.message_start_time < hi]
        assert log.chunks_read == len(overlapping) < len(log.summary.chunk_indexes)  # only those were decompressed
    assert window == [m for m in everything if lo <= m[1] < hi] and window
    series = read_series(recording, "/mavlink/rx/ATTITUDE", ["time_boot_ms", "roll"], lo, hi)
    assert series["time_boot_ms"].dtype.kind == "i" and len(series["roll"]) == len(window)
    assert series["log_time_ns"][0] >= lo


def test_log_time_order_matches_mcaps_reader(recording, tmp_path):
    def by_mcap(path, **kw):
        with open(path, "rb") as f:
            return [(ch.topic, m.log_time, m.publish_time, bytes(m.data))
                    for _, ch, m in make_reader(f).iter_messages(log_time_order=True, **kw)]

    def ours(path, *args):
        return [(t, lt, pt, v if isinstance(v, bytes) else None) for t, lt, pt, v in iter_messages(path, None, *args)]

    def strip(rows):
        return [(t, lt, pt, d if t.startswith("/mavlink/raw/") else None) for t, lt, pt, d in rows]

    assert ours(recording) == strip(by_mcap(recording))
    lo, hi = T0 + 1_234_000_000, T0 + 4_321_000_000
    assert ours(recording, lo, hi) == strip(by_mcap(recording, starting_at=lo, ending_before=hi))
    # messages stamped out of order across a chunk boundary: chunks overlap, mcap's reader orders them
    gcs, _ = links()
    clock = FakeClock()
    rec = Recorder(tmp_path / "jumbled.mcap", {}, clock=clock)
    for k, dt_ms in enumerate([0, 400, 800, 1200, 700, 1300, 800, 2500, 2400, 1300]):
        rec.record("tx", packed(gcs, gcs.heartbeat_encode(6, 8, 0, k, 4, 3)), log_time_ns=T0 + dt_ms * 1_000_000)
    rec.close()
    with open_log(rec.path) as log:
        spans = sorted((c.message_start_time, c.message_end_time) for c in log.summary.chunk_indexes)
    assert any(b[0] < a[1] for a, b in zip(spans, spans[1:]))  # the chunks do overlap in time
    times = [lt for _, lt, _, _ in iter_messages(rec.path, "/mavlink/raw/tx")]
    assert times == sorted(times) and len(times) == 10
    assert ours(rec.path) == strip(by_mcap(rec.path))  # ties (two at 800 ms, two at 1300 ms) in mcap's order
    lo, hi = T0 + 700_000_000, T0 + 2_400_000_000
    assert ours(rec.path, lo, hi) == strip(by_mcap(rec.path, starting_at=lo, ending_before=hi))
