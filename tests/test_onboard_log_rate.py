"""`--log-rate HZ`: the onboard log keeping one tick in 1000 / HZ (sitl/onboard/log.py), the same
bytes in every mode, its rate in the metadata, the report's onboard flights saying it
(gcs/report/onboard.py), and a rate that is no divisor of 1000 refused on both commands."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_onboard_log import make_records, write_log

from gcs.report.onboard import flights_from_onboard
from logio.reader import iter_messages, open_log
from protocol.logschema import LOG_RATE_KEY, LOG_RATES_HZ, TOPIC_CONTROL, TOPIC_LOOP, TOPIC_TRUTH, log_rate_error
from protocol.results import CHATTER_RMS, EFFORT_RMS, MAX_ABS_ERROR_DEG, SATURATION_PCT, flight_metrics
from sitl.onboard.log import TOPIC_EVENTS, OnboardLog
from sitl.vehicle.failures import FaultEvent, FaultState, GyroMode

REPO = Path(__file__).resolve().parents[1]


def _records_with_events(n: int):
    records = make_records(n)
    hit = FaultEvent("motor 2 off", FaultState((1.0, 0.0, 1.0, 1.0), GyroMode.OK))
    records[1234].events = (hit,)  # a tick the 100 Hz log does not keep
    records[1500].events = (hit,)  # one it keeps
    return records


def test_the_valid_rates_are_the_divisors_of_1000():
    assert LOG_RATES_HZ[:6] == (1000, 500, 250, 200, 125, 100) and LOG_RATES_HZ[-1] == 1
    assert all(1000 % hz == 0 for hz in LOG_RATES_HZ) and log_rate_error(100) is None
    for bad in (300, 0, -10, 2000, "fast", 100.0):
        why = log_rate_error(bad)
        assert why is not None and "1000, 500, 250, 200, 125, 100, 50" in why and "\n" not in why
    with pytest.raises(ValueError, match="must divide 1000"):
        OnboardLog(Path("never-written.mcap"), {}, background=False, log_rate_hz=300)


def test_a_100_hz_log_keeps_every_tenth_tick_its_events_and_loop_messages(tmp_path):
    records = _records_with_events(2500)
    log = write_log(tmp_path / "r.mcap", records, background=False, log_rate_hz=100)
    assert log.error is None and log.stats()["ticks"] == 250
    for topic in (TOPIC_CONTROL, TOPIC_TRUTH):
        times = [t for _, t, _, _ in iter_messages(log.path, topic)]
        assert times == [r.t_ns for r in records[::10]]
    assert len(list(iter_messages(log.path, TOPIC_LOOP))) == 2
    order = [(topic, t) for topic, t, _, _ in iter_messages(log.path, None) if topic != TOPIC_TRUTH]
    # the event of a tick not kept comes after the last kept tick before it, in its own time
    at = order.index((TOPIC_EVENTS, 1234 * 1_000_000))
    assert order[at - 1] == (TOPIC_CONTROL, 1230 * 1_000_000) and order[at + 1] == (TOPIC_CONTROL, 1240 * 1_000_000)
    at = order.index((TOPIC_EVENTS, 1500 * 1_000_000))
    assert order[at - 1] == (TOPIC_CONTROL, 1500 * 1_000_000)
    with open_log(log.path) as rd:
        assert rd.metadata[LOG_RATE_KEY] == "100"
    full = write_log(tmp_path / "full.mcap", records, background=False)
    with open_log(full.path) as rd:
        assert LOG_RATE_KEY not in rd.metadata  # a lossless log: the bytes of a log before --log-rate
    assert log.path.stat().st_size * 5 < full.path.stat().st_size


def test_a_decimated_log_has_the_same_bytes_in_every_mode(tmp_path):
    records = _records_with_events(3100)

    def thread_opener(p: Path):
        return open(p, "wb", buffering=0)

    inline = write_log(tmp_path / "inline.mcap", records, background=False, loop_every=500, log_rate_hz=250)
    proc = write_log(tmp_path / "proc.mcap", records, background=True, loop_every=500, log_rate_hz=250)
    thread = write_log(tmp_path / "thread.mcap", records, background=True, loop_every=500, log_rate_hz=250,
                       opener=thread_opener)
    assert proc.writer_pid is not None and proc.error is None and proc.dropped == 0
    assert inline.path.read_bytes() == proc.path.read_bytes() == thread.path.read_bytes()
    assert proc.stats()["ticks"] == 775


def test_the_report_says_a_flight_comes_from_a_decimated_log_and_omits_what_needs_every_tick(tmp_path):
    records = make_records(3000)
    full = write_log(tmp_path / "full.mcap", records, background=False)
    low = write_log(tmp_path / "low.mcap", records, background=False, log_rate_hz=50)
    [f_full] = flights_from_onboard(full.path)
    [f_low] = flights_from_onboard(low.path)  # one flight: 20 ms between its ticks is no disarmed gap
    assert not any("Hz" in n for n in f_full.notes)
    assert any("onboard log at 50 Hz" in n and "chatter" in n for n in f_low.notes)
    assert f_low.onboard is not None and f_low.onboard.samples == 150
    assert f_low.end_ns == f_full.end_ns == 3000 * 1_000_000
    m_full, m_low = flight_metrics(f_full.series()), flight_metrics(f_low.series())
    assert CHATTER_RMS in m_full.values and SATURATION_PCT in m_full.values
    assert CHATTER_RMS not in m_low.values and SATURATION_PCT not in m_low.values
    assert MAX_ABS_ERROR_DEG in m_low.values and EFFORT_RMS in m_low.values


def _sitl(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "sitl", *args], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("argv", [("sim", "--scenario", "paper-2", "--log-rate", "300"),
                                  ("--log-rate", "fast", "--duration", "1")])
def test_a_rate_that_does_not_divide_1000_is_refused_with_one_line(argv, tmp_path):
    done = _sitl(*argv, "--log-dir", str(tmp_path))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--log-rate" in lines[0] and "valid: 1000, 500, 250, 200, 125, 100" in lines[0]
    assert "Traceback" not in done.stderr and not list(tmp_path.iterdir())
