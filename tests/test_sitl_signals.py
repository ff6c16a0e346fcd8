"""The SITL stops on SIGINT/SIGTERM however many arrive and however close together.

A stop request set from a signal handler must never wait on a lock (runtime.stop_flag):
threading.Event.set() in the handler deadlocked a SITL that got a second signal while the
handler of the first was inside set() (seen as orphaned SITLs after a test's parent was
killed: PR_SET_PDEATHSIG's SIGTERM, then another).
"""

from __future__ import annotations

import signal
import subprocess

import pytest
from mavclient import SitlProcess

from runtime.stop_flag import StopFlag


def test_stop_flag_set_inside_a_handler_that_interrupts_set():
    flag = StopFlag()
    calls = []

    def handler(signum, frame):
        flag.set()  # never blocks, even nested in the main thread's own set()
        calls.append(signum)

    old = signal.signal(signal.SIGUSR1, handler)
    try:
        flag.set()
        signal.raise_signal(signal.SIGUSR1)
        signal.raise_signal(signal.SIGUSR1)
    finally:
        signal.signal(signal.SIGUSR1, old)
    assert flag.is_set() and calls == [signal.SIGUSR1, signal.SIGUSR1]


@pytest.mark.parametrize("mode", [[], ["--lockstep"]])
def test_a_burst_of_stop_signals_ends_the_sitl(tmp_path, mode):
    s = SitlProcess("--listen", "127.0.0.1:0", "--no-log", *mode, stderr_path=tmp_path / "err.txt")
    try:
        for sig in (signal.SIGTERM, signal.SIGTERM, signal.SIGINT, signal.SIGTERM) * 5:
            s.proc.send_signal(sig)
        rc = s.proc.wait(60.0)  # fails only on a hang
    except subprocess.TimeoutExpired:
        s.kill()
        raise AssertionError(f"the SITL did not exit after a burst of signals:\n{s.stderr()}") from None
    assert rc == 0, s.stderr()
    assert "Traceback" not in s.stderr()
