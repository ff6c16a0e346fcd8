"""runtime/: the shared deadline waits and the signing key file."""

from __future__ import annotations

import hashlib

import pytest

from runtime.realtime import DeadlineScheduler, try_realtime_scheduling, wait_until_ns
from runtime.signing_key import SigningKeyFileError, load_signing_key


class FakeClock:
    """A clock whose sleep wakes `late_ns` after the asked time (the kernel's slack)."""

    def __init__(self, t: int = 0, late_ns: int = 60_000) -> None:
        self.t = t
        self.late_ns = late_ns
        self.sleeps: list[float] = []
        self.reads = 0

    def now(self) -> int:
        self.reads += 1
        self.t += 100  # each read costs 100 ns
        return self.t

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += int(s * 1e9) + self.late_ns


def test_wait_until_sleeps_to_the_spin_margin_then_spins_to_the_deadline():
    c = FakeClock(0)
    now = wait_until_ns(1_000_000, 200_000, c.now, c.sleep)
    assert now >= 1_000_000 and now - 1_000_000 <= 100
    assert len(c.sleeps) == 1 and c.sleeps[0] == pytest.approx(0.0008, abs=1e-6)
    assert c.reads > 2  # the rest was spun


def test_wait_until_returns_at_once_when_late():
    c = FakeClock(5_000_000)
    assert wait_until_ns(1_000_000, 200_000, c.now, c.sleep) > 1_000_000
    assert c.sleeps == []


def test_scheduler_below_one_period_skips_instead_of_catching_up():
    c = FakeClock(0)
    s = DeadlineScheduler(5_000_000, max_catch_up_ns=4_999_999, now_ns=c.now, sleep=c.sleep)
    s.start(0)
    s.wait()
    c.t += 12_000_000  # 12 ms stall: the deadline at 5 ms is gone, the one at 10 ms is the latest passed
    d, _ = s.wait()
    assert d == 10_000_000 and s.skipped_ticks == 1 and s.resyncs == 1
    d2, _ = s.wait()
    assert d2 == 15_000_000


def test_realtime_scheduling_falls_back_quietly():
    import os

    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    try:
        r = try_realtime_scheduling(1, pin=False)
        assert r.cpus == ()
        assert r.fifo_priority in (0, 1)
        assert (r.fifo_priority == 1) or r.message != "ok" or r.nice is not None
    finally:  # this thread is pytest's: the processes every later test starts would inherit SCHED_FIFO
        os.sched_setscheduler(0, policy, param)
        try:
            os.setpriority(os.PRIO_PROCESS, 0, nice)
        except OSError:
            pass  # a lowered nice value cannot be raised back without the privilege


def test_key_file_of_32_raw_bytes_is_the_key(tmp_path):
    p = tmp_path / "k.bin"
    p.write_bytes(bytes(range(32)))
    assert load_signing_key(p) == bytes(range(32))


def test_key_file_with_a_passphrase_is_hashed_without_surrounding_whitespace(tmp_path):
    p = tmp_path / "k.txt"
    p.write_text("  correct horse\n")
    assert load_signing_key(p) == hashlib.sha256(b"correct horse").digest()


@pytest.mark.parametrize("content", [None, b"", b"\xff\xfe\x00"])
def test_unusable_key_files_name_the_file_and_the_reason(tmp_path, content):
    p = tmp_path / "key"
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(SigningKeyFileError) as ei:
        load_signing_key(p)
    assert str(p) in str(ei.value) and ei.value.reason
    assert isinstance(ei.value, ValueError)
