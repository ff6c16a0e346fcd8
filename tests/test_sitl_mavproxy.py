"""MAVProxy flies against the SITL: --master=udpout:HOST:PORT sees the vehicle, lists the parameters
and sets one (skipped when MAVProxy is not installed)."""

from __future__ import annotations

import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mavclient import MavClient, SitlProcess
from waits import wait_until

from protocol import telemetry as tm
from protocol.params import PARAM_SPECS

pytest.importorskip("MAVProxy")


def mavproxy_exe() -> str | None:
    local = Path(sys.executable).with_name("mavproxy.py")
    return str(local) if local.exists() else shutil.which("mavproxy.py")


class Lines:
    def __init__(self, stream) -> None:
        self.q: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in stream:
            self.q.put(line.rstrip("\n"))

    def wait(self, pattern: str, timeout: float = 60.0) -> str:  # MAVProxy starts slowly on a loaded machine
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"MAVProxy never printed /{pattern}/; output:\n" + "\n".join(self.seen))
            try:
                line = self.q.get(timeout=left)
            except queue.Empty:
                continue
            self.seen.append(line)
            if rx.search(line):
                return line


@pytest.mark.skipif(mavproxy_exe() is None, reason="mavproxy.py not on PATH")
def test_mavproxy_sees_the_vehicle_lists_and_sets_parameters(tmp_path):
    with SitlProcess("--listen", "127.0.0.1:0", "--no-log", stderr_path=tmp_path / "sitl.err") as s:
        host, port = s.addr
        proc = subprocess.Popen([mavproxy_exe(), f"--master=udpout:{host}:{port}", "--nowait"],
                                cwd=tmp_path, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, bufsize=1)
        out = Lines(proc.stdout)
        try:
            out.wait(r"Detected vehicle 1:1")
            out.wait(rf"Received {len(PARAM_SPECS)} parameters")
            proc.stdin.write("param show RD_K1\n")
            proc.stdin.flush()
            out.wait(r"RD_K1\s+3(\.0+)?\b")
            proc.stdin.write("param set RD_K2 3.5\n")
            proc.stdin.flush()

            def shows_3_5() -> bool:  # MAVProxy's cache takes the value when the PARAM_VALUE echo arrives
                proc.stdin.write("param show RD_K2\n")
                proc.stdin.flush()
                return re.search(r"RD_K2\s+3\.5", out.wait(r"RD_K2\s+\d")) is not None

            if not wait_until(shows_3_5, 30.0, poll_s=0.1):
                raise AssertionError("MAVProxy never showed RD_K2 3.5:\n" + "\n".join(out.seen))
            proc.stdin.write("param set RD_K2 1e6\n")
            proc.stdin.flush()
            out.wait(r"PARAM_SET refused: RD_K2")
            # an integer: MAVProxy sends it C-cast with the INT32 type the PARAM_VALUE gave; the vehicle
            # (bytewise, as PX4) reads a whole-number float of an integer type as that number
            proc.stdin.write("param set SIM_SEED 7\n")
            proc.stdin.flush()
            # read back by a second client while MAVProxy still runs: told to exit at once, MAVProxy
            # could leave before its set went out (the vehicle counted two PARAM_SETs, not three)
            with MavClient(s.addr) as c:
                c.heartbeat()
                since = c.mark()
                c.param_read("RD_K2")
                assert c.wait_for("PARAM_VALUE", lambda m: m.param_id == "RD_K2", since=since).param_value == 3.5

                def seed_is_7() -> bool:  # MAVProxy's set may still be on its way: asked again until it came
                    since = c.mark()
                    c.param_read("SIM_SEED")
                    pv = c.wait_for("PARAM_VALUE", lambda m: m.param_id == "SIM_SEED", since=since)
                    return tm.param_from_wire(pv.param_value, pv.param_type) == 7

                # bounded by time, not by a count of reads (40 fast round trips can all come before the set)
                if not wait_until(seed_is_7, 30.0, poll_s=0.05):
                    raise AssertionError("SIM_SEED never became 7 through MAVProxy's param set")
            proc.stdin.write("exit\n")
            proc.stdin.close()
        finally:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:  # MAVProxy's own shutdown is not under test
                proc.kill()
                proc.wait()


@pytest.mark.skipif(mavproxy_exe() is None, reason="mavproxy.py not on PATH")
def test_mavproxy_arms_and_switches_modes(tmp_path):
    """MAVProxy's `arm throttle`, `mode 6` / `mode 7` (a generic autopilot has no mode names in
    MAVProxy: the main mode's number goes out as MAV_CMD_DO_SET_MODE) and `disarm`: the vehicle's
    HEARTBEAT says what happened (docs/link.md, "Flight modes")."""
    from protocol.vehicle_state import MODE_OFFBOARD, MODE_STABILIZED, main_mode_of

    with SitlProcess("--listen", "127.0.0.1:0", "--no-log", stderr_path=tmp_path / "sitl.err") as s:
        host, port = s.addr
        proc = subprocess.Popen([mavproxy_exe(), f"--master=udpout:{host}:{port}", "--nowait"],
                                cwd=tmp_path, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, bufsize=1)
        out = Lines(proc.stdout)
        try:
            out.wait(r"Detected vehicle 1:1")
            with MavClient(s.addr) as c:
                c.heartbeat()

                def heartbeat_where(pred, what: str):
                    for _ in range(40):
                        c.heartbeat()  # the vehicle serves the peers whose HEARTBEAT it hears
                        since = c.mark()
                        hb = c.wait_for("HEARTBEAT", lambda m: m.get_srcSystem() == 1, since=since)
                        if pred(hb):
                            return hb
                    raise AssertionError(f"the vehicle's HEARTBEAT never showed {what}:\n" + "\n".join(out.seen))

                proc.stdin.write("arm throttle\n")
                proc.stdin.flush()
                hb = heartbeat_where(lambda m: m.base_mode & 128, "armed")  # MAV_MODE_FLAG_SAFETY_ARMED
                assert main_mode_of(hb.custom_mode) == MODE_STABILIZED  # armed with no stream: STABILIZED
                # OFFBOARD needs a setpoint stream: refused without one, the mode unchanged
                proc.stdin.write(f"mode {MODE_OFFBOARD}\n")
                proc.stdin.flush()
                out.wait(r"OFFBOARD|offboard|setpoint", timeout=20.0)
                hb = heartbeat_where(lambda m: m.base_mode & 128, "still armed")
                assert main_mode_of(hb.custom_mode) == MODE_STABILIZED
                proc.stdin.write("disarm\n")
                proc.stdin.flush()
                heartbeat_where(lambda m: not m.base_mode & 128, "disarmed")
            proc.stdin.write("exit\n")
            proc.stdin.close()
        finally:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
