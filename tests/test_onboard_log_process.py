"""The onboard log's writer process (sitl/onboard/log_process.py, started by sitl/onboard/log.py):
the same bytes as the in-process writer, a disk that fills up, a writer process killed
under a flying SITL."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import orjson
from gcs_procs import wait_until
from mavclient import MavClient, SitlProcess
from mcap.reader import make_reader
from test_onboard_log import make_records, write_log

from logio.errors import LogError
from logio.reader import iter_messages
from logio.recover import recover
from protocol.logschema import TOPIC_CONTROL, TOPIC_LOOP
from sitl.onboard.log import CHECK_EVERY, TOPIC_EVENTS, OnboardLog
from sitl.vehicle.failures import FaultEvent, FaultState, GyroMode

REPO = Path(__file__).resolve().parents[1]


def _with_events(n: int):
    records = make_records(n)
    hit = FaultEvent("motor 2 off", FaultState((1.0, 0.0, 1.0, 1.0), GyroMode.OK))
    clear = FaultEvent("gyro stuck", FaultState((1.0, 1.0, 1.0, 1.0), GyroMode.STUCK))
    records[1234].events = (hit,)
    records[1999].events = (hit, clear)  # on the tick a /fc/loop message follows
    return records


def test_process_writes_the_same_bytes_as_the_in_process_writer(tmp_path):
    records = _with_events(3100)
    inline = write_log(tmp_path / "inline.mcap", records, background=False, loop_every=500)
    proc = write_log(tmp_path / "proc.mcap", records, background=True, loop_every=500)
    assert proc.writer_pid is not None and proc.error is None and proc.dropped == 0
    assert inline.path.read_bytes() == proc.path.read_bytes()
    st = proc.stats()
    assert st["ticks"] == 3100 and st["messages"] == 2 * 3100 + 6 + 3 and st["bytes"] == proc.path.stat().st_size
    # the events and loop messages sit where they were given: after their tick
    order = [(topic, t) for topic, t, _, _ in iter_messages(proc.path, None) if topic != "/fc/truth"]
    at = order.index((TOPIC_EVENTS, 1999 * 1_000_000))
    assert order[at - 1] == (TOPIC_CONTROL, 1999 * 1_000_000)
    assert order[at + 1] == (TOPIC_EVENTS, 1999 * 1_000_000) and order[at + 2] == (TOPIC_LOOP, 1999 * 1_000_000)


def test_a_disk_that_fills_up_is_reported_and_the_file_stays_readable(tmp_path):
    path = tmp_path / "full.mcap"
    seen: list[str] = []
    log = OnboardLog(path, {}, background=True, on_error=seen.append, fsize_limit_bytes=1_500_000)
    records = make_records(6000)
    for i, rec in enumerate(records):
        log.append(rec)  # never raises
        if i % 1000 == 999:
            log.append_loop({"t_ns": rec.t_ns, "ticks": 1000})
    log.close()
    assert log.error is not None and "File too large" in log.error and seen == [log.error]
    assert log.error.startswith(f"onboard log {path}: ")
    with open(path, "rb") as f:  # cut back to the last whole chunk and closed with a summary
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == sum(1 for _ in reader.iter_messages())
    times = [t for _, t, _, _ in iter_messages(path, TOPIC_CONTROL)]
    assert times == [r.t_ns for r in records[: len(times)]] and 0 < len(times) < 6000 and len(times) % 1000 == 0
    assert path.stat().st_size <= 1_500_000


def test_a_killed_writer_process_is_reported_and_appends_go_on(tmp_path):
    seen: list[str] = []
    log = OnboardLog(tmp_path / "k.mcap", {}, background=True, on_error=seen.append)
    records = make_records(5000)
    for rec in records[:1500]:
        log.append(rec)
    assert log.writer_pid is not None
    os.kill(log.writer_pid, signal.SIGKILL)
    log._proc.wait(10)  # the test's own wait for the kill to land, so the next check sees it
    for rec in records[1500:]:
        log.append(rec)  # never raises, never blocks
    log.append_loop({"ticks": 1000})
    log.close()
    assert log.error is not None and "writer process ended (exit code -9)" in log.error and seen == [log.error]
    assert log.dropped >= 5000 - 1500 - CHECK_EVERY  # checked every CHECK_EVERY ticks: later ones are counted


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(x) for x in text]
    return out


def _whole_ticks(log_file: Path, probe: Path) -> int:
    """The /fc/control ticks in the whole chunks of a copy of `log_file` as it is now."""
    probe.write_bytes(log_file.read_bytes())
    try:
        result = recover(probe)
    except LogError:  # not even a whole header yet
        return 0
    return sum(1 for _ in iter_messages(result.output or probe, TOPIC_CONTROL))


def test_sitl_keeps_flying_when_its_writer_process_is_killed(tmp_path):
    """The SITL serves until told to stop (no fixed --duration: under load its writer process may
    not have written a chunk before a short flight ends), its writer process is killed once a
    chunk is out, and the loop is seen going on afterwards (ATTITUDE's vehicle time moves on by
    half a second at least), then it is stopped."""
    stats = tmp_path / "stats.json"
    with SitlProcess("--listen", "127.0.0.1:0", "--no-realtime", "--log-dir", str(tmp_path / "logs"),
                     "--stats-json", str(stats), stderr_path=tmp_path / "sitl.err", timeout=60) as sitl:
        writers: list[int] = []

        def find_writer() -> bool:
            writers[:] = [p for p in _children(sitl.proc.pid)
                          if b"sitl.onboard.log_process" in Path(f"/proc/{p}/cmdline").read_bytes()]
            return bool(writers)

        assert wait_until(find_writer, 60) and len(writers) == 1
        assert wait_until(lambda: list((tmp_path / "logs").glob("*.mcap")), 60)
        (log_file,) = (tmp_path / "logs").glob("*.mcap")
        # a whole chunk of 1000 ticks is out (the loop runs). Not "the file passed 100 kB": the file
        # grows page by page while a chunk is written, and a SIGKILL stops the write() mid-chunk
        assert wait_until(lambda: _whole_ticks(log_file, tmp_path / "probe.mcap") >= 1000, 60, poll_s=0.2)
        os.kill(writers[0], signal.SIGKILL)
        assert wait_until(lambda: "writer process ended" in sitl.stderr(), 60), sitl.stderr()
        with MavClient(sitl.addr) as client:
            client.heartbeat()
            first = client.wait_for("ATTITUDE", timeout=30)
            since = client.mark()
            later = None
            while later is None:
                client.heartbeat()  # stay a peer (telemetry goes to peers that sent a HEARTBEAT)
                try:
                    later = client.wait_for("ATTITUDE", lambda m: m.time_boot_ms >= first.time_boot_ms + 500,
                                            timeout=2.0, since=since)
                except AssertionError:
                    assert sitl.proc.poll() is None, sitl.stderr()
        rc = sitl.stop(timeout=60)
        err = sitl.stderr()
    assert rc == 0, err
    lines = [ln for ln in err.splitlines() if "writer process ended" in ln]
    assert lines and "exit code -9); logging stopped" in lines[0], err  # said when it happened (and at exit)
    out = json.loads(stats.read_text())
    assert out["loop"]["ticks"] >= later.time_boot_ms  # the flight went on after the writer died
    assert out["onboard_log"]["error"] is not None and out["onboard_log"]["dropped"] > 0
    # what the writer process wrote before it died stays: whole chunks, recoverable
    result = recover(log_file)
    ticks = [t for _, t, _, _ in iter_messages(result.output, TOPIC_CONTROL)]
    assert len(ticks) >= 1000 and ticks == sorted(ticks) and len(set(ticks)) == len(ticks)


def test_metadata_longer_than_a_pipe_write_reaches_the_process(tmp_path):
    meta = {"scenario": "long", "params": {f"PARAM_{i:04d}": i * 0.5 for i in range(600)}}  # ~10 kB as text
    logs = []
    for name, background in (("inline", False), ("proc", True)):
        log = OnboardLog(tmp_path / f"{name}.mcap", meta, background=background)
        for rec in make_records(20):
            log.append(rec)
        log.close()
        assert log.error is None
        logs.append(log.path.read_bytes())
    assert logs[0] == logs[1] and len(orjson.dumps(meta)) > 8192


def test_without_shared_memory_the_live_log_falls_back_to_the_writer_thread(tmp_path, monkeypatch):
    import sitl.onboard.log as onboard_log

    monkeypatch.setattr(onboard_log, "SHM_FOLDER", str(tmp_path / "no-shm-here"))
    records = make_records(1500)
    a = write_log(tmp_path / "thread.mcap", records, background=True)
    b = write_log(tmp_path / "inline.mcap", records, background=False)
    assert a.writer_pid is None and a.error is None and a.path.read_bytes() == b.path.read_bytes()
