"""A small pymavlink test client and SITL process helpers for the sitl integration tests.

It holds no tests; the test_sitl_*.py files import it (`from mavclient import ...`). The client
is a plain UDP socket with `pymavlink.dialects.v20.common.MAVLink` for packing and parsing; a
receiver thread files every decoded message so tests wait on messages with timeouts.
"""

from __future__ import annotations

import itertools
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from protocol.link import GCS_COMPID, GCS_SYSID, SETPOINT_TYPE_MASK
from protocol.mapping import euler_to_quat
from protocol.telemetry import join_statustext

REPO = Path(__file__).resolve().parents[1]
SIGNING_EPOCH_UNIX_S = 1_420_070_400


class MavClient:
    """A GCS-like MAVLink 2 peer on 127.0.0.1 (sysid 255, compid 190 by default)."""

    def __init__(self, addr: tuple[str, int], key: bytes | None = None, sysid: int = GCS_SYSID,
                 compid: int = GCS_COMPID, link_id: int = 0) -> None:
        self.addr = addr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        self.sock.settimeout(0.2)
        self.mav = mav.MAVLink(None, sysid, compid)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)
        self._parser = mav.MAVLink(None, 0, 0)
        self._parser.robust_parsing = True
        self.messages: list[mav.MAVLink_message] = []
        self.last_system_time_ms = -1
        self._chunks: dict[int, list[mav.MAVLink_statustext_message]] = {}
        self.raw: list[bytes] = []
        self._cond = threading.Condition()
        self._closed = False
        self._sync = itertools.count(1)
        self._thread = threading.Thread(target=self._rx, daemon=True)
        self._thread.start()

    # --- plumbing ---------------------------------------------------------------------------

    def _rx(self) -> None:
        while not self._closed:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                if self._closed:
                    return
                continue
            self._parser.buf = bytearray()
            self._parser.buf_index = 0
            self._parser.expected_length = 8
            msgs = self._parser.parse_buffer(data) or []
            with self._cond:
                self.raw.append(data)
                now = time.monotonic()
                for m in msgs:
                    if not isinstance(m, mav.MAVLink_bad_data):
                        if m.get_type() == "STATUSTEXT" and not self._reassemble(m):
                            continue
                        m._rx_time = now
                        self.messages.append(m)
                        if m.get_type() == "SYSTEM_TIME":
                            self.last_system_time_ms = m.time_boot_ms
                self._cond.notify_all()

    def _reassemble(self, m: mav.MAVLink_statustext_message) -> bool:
        """Chunked STATUSTEXT (id != 0): keep only the last chunk, its text the whole message."""
        if m.id == 0:
            return True
        parts = self._chunks.setdefault(m.id, [])
        parts.append(m)
        if len(m.text) >= 50:
            return False
        m.text = join_statustext(self._chunks.pop(m.id))
        return True

    def close(self) -> None:
        self._closed = True
        self.sock.close()
        self._thread.join(timeout=1.0)

    def __enter__(self) -> MavClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def encode(self, msg: mav.MAVLink_message) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def send(self, msg: mav.MAVLink_message) -> bytes:
        buf = self.encode(msg)
        self.sock.sendto(buf, self.addr)
        return buf

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    # --- waiting ----------------------------------------------------------------------------

    def mark(self) -> int:
        with self._cond:
            return len(self.messages)

    def wait_for(self, mtype: str, pred: Callable[[mav.MAVLink_message], bool] | None = None,
                 timeout: float = 5.0, since: int = 0) -> mav.MAVLink_message:
        """The first message of type mtype (after index `since`) satisfying pred; AssertionError on timeout."""
        deadline = time.monotonic() + timeout
        i = since
        with self._cond:
            while True:
                while i < len(self.messages):
                    m = self.messages[i]
                    i += 1
                    if m.get_type() == mtype and (pred is None or pred(m)):
                        return m
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no {mtype} within {timeout} s")
                self._cond.wait(left)

    def collect(self, since: int, until: int | None = None, mtype: str | None = None) -> list[mav.MAVLink_message]:
        with self._cond:
            msgs = self.messages[since:until]
        return [m for m in msgs if mtype is None or m.get_type() == mtype]

    def statustexts(self, since: int = 0) -> list[str]:
        return [m.text for m in self.collect(since, mtype="STATUSTEXT")]

    def wait_statustext(self, contains: str, timeout: float = 5.0, since: int = 0) -> str:
        return self.wait_for("STATUSTEXT", lambda m: contains in m.text, timeout, since).text

    # --- GCS actions ------------------------------------------------------------------------

    def heartbeat(self) -> None:
        self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def setpoint_msg(self, t_ms: int, euler_rad=(0.0, 0.0, 0.0), thrust: float = 0.291,
                     q: Iterable[float] | None = None, type_mask: int = SETPOINT_TYPE_MASK
                     ) -> mav.MAVLink_set_attitude_target_message:
        qq = list(q) if q is not None else list(euler_to_quat(*euler_rad))
        return mav.MAVLink_set_attitude_target_message(int(t_ms) & 0xFFFFFFFF, 1, 1, type_mask, qq, 0.0, 0.0, 0.0,
                                                       thrust)

    def setpoint(self, t_ms: int, euler_rad=(0.0, 0.0, 0.0), thrust: float = 0.291, **kw) -> bytes:
        return self.send(self.setpoint_msg(t_ms, euler_rad, thrust, **kw))

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mav.MAVLink_command_long_message(1, 1, command, 0, *p))

    def command_ack(self, command: int, *params: float, timeout: float = 5.0) -> int:
        since = self.mark()
        self.command(command, *params)
        return self.wait_for("COMMAND_ACK", lambda m: m.command == command, timeout, since).result

    def offboard(self, timeout: float = 5.0) -> int:
        """MAV_CMD_DO_SET_MODE OFFBOARD (PX4's layout): the MAV_RESULT. Flying setpoints needs it
        before arming (docs/link.md, "Flight modes")."""
        return self.command_ack(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, timeout=timeout)

    def param_set(self, name: str, value: float, ptype: int = mav.MAV_PARAM_TYPE_REAL32) -> None:
        self.send(mav.MAVLink_param_set_message(1, 1, name.encode(), value, ptype))

    def param_read(self, name: str = "", index: int = -1) -> None:
        self.send(mav.MAVLink_param_request_read_message(1, 1, name.encode(), index))

    def param_list(self) -> None:
        self.send(mav.MAVLink_param_request_list_message(1, 1))

    def wait_ack_ms(self, t_ms: int, timeout: float = 10.0) -> None:
        """Wait until a lockstep SYSTEM_TIME acknowledgement reaches t_ms."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.last_system_time_ms < t_ms:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no SYSTEM_TIME >= {t_ms} ms within {timeout} s")
                self._cond.wait(left)

    def sys_status(self, timeout: float = 5.0) -> mav.MAVLink_sys_status_message:
        """A fresh SYS_STATUS (MAV_CMD_REQUEST_MESSAGE), sent after everything before was handled."""
        since = self.mark()
        self.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_SYS_STATUS)
        self.wait_for("COMMAND_ACK", lambda m: m.command == mav.MAV_CMD_REQUEST_MESSAGE, timeout, since)
        with self._cond:
            acks = [i for i in range(since, len(self.messages)) if self.messages[i].get_type() == "COMMAND_ACK"
                    and self.messages[i].command == mav.MAV_CMD_REQUEST_MESSAGE]
        return self.wait_for("SYS_STATUS", None, timeout, acks[0] + 1)

    def barrier(self, timeout: float = 5.0) -> None:
        """Wait until the SITL has handled everything sent before (TIMESYNC round trip)."""
        token = next(self._sync) * 1000 + 7
        since = self.mark()
        self.send(mav.MAVLink_timesync_message(0, token))
        self.wait_for("TIMESYNC", lambda m: m.ts1 == token, timeout, since)


class SitlProcess:
    """`python -m sitl ...` as a child process; address read from its 'listening on' line."""

    def __init__(self, *args: str, cwd: Path | None = None, stderr_path: Path | None = None,
                 timeout: float = 20.0) -> None:
        self.stderr_path = stderr_path
        self._err = open(stderr_path, "w") if stderr_path is not None else subprocess.DEVNULL
        env = dict(os.environ)
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
        self.proc = subprocess.Popen([sys.executable, "-m", "sitl", *args], cwd=cwd or REPO,
                                     stdout=subprocess.PIPE, stderr=self._err, text=True, env=env)
        line = self._readline(timeout)
        if not line.startswith("listening on "):
            self.kill()
            raise AssertionError(f"sitl did not start: {line!r} {self.stderr()}")
        host, _, port = line.split()[-1].rpartition(":")
        self.addr = (host, int(port))

    def _readline(self, timeout: float) -> str:
        result: list[str] = []
        t = threading.Thread(target=lambda: result.append(self.proc.stdout.readline()), daemon=True)
        t.start()
        t.join(timeout)
        return result[0].strip() if result else ""

    def stderr(self) -> str:
        if self.stderr_path is None:
            return ""
        if hasattr(self._err, "flush") and not self._err.closed:
            self._err.flush()
        return self.stderr_path.read_text()

    def stop(self, timeout: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        if hasattr(self._err, "close") and not self._err.closed:
            self._err.close()
        return rc

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def __enter__(self) -> SitlProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def is_finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def fly_lockstep(c: MavClient, scenario, thrust_norm: float, window: int = 20, arm_at_ms: int = 0) -> int:
    """Fly `scenario` in lockstep as the ground station does; returns the vehicle time of arming (ms).

    Setpoints stamped arm_at_ms + 5 k carry reference(5 k ms); each scenario event is sent
    right after the setpoint of its tick (a setpoint holding the reference is inserted
    when an event falls between two setpoints), so the SITL applies it before that
    tick, as the offline runner does. At most `window` setpoints are unacknowledged.
    """
    from protocol.scenario import event_tick, tick_time_s

    c.heartbeat()
    for t in range(0, arm_at_ms + 1, 5):
        c.setpoint(t, scenario.reference_rad(0.0), thrust_norm)
    c.wait_ack_ms(arm_at_ms)
    if c.offboard() != mav.MAV_RESULT_ACCEPTED:
        raise AssertionError("OFFBOARD refused")
    if c.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) != mav.MAV_RESULT_ACCEPTED:
        raise AssertionError("arming refused")
    n_ticks = int(round(scenario.duration_s * 1000))
    events = sorted(scenario.events, key=event_tick)
    ei = 0

    def send_events(tick: int) -> None:
        nonlocal ei
        while ei < len(events) and event_tick(events[ei]) <= tick and tick < n_ticks:
            e = events[ei]
            ei += 1
            command, params = e.command()  # what the event means, defined once (protocol.scenario)
            c.command(command, *params)

    send_events(0)
    last_hb = time.monotonic()
    held = scenario.reference_rad(0.0)
    k = 0
    for tick in range(1, n_ticks + 1):
        on_grid = tick % 5 == 0
        has_event = ei < len(events) and event_tick(events[ei]) <= tick < n_ticks
        if not (on_grid or has_event):
            continue
        if on_grid:
            held = scenario.reference_rad(tick_time_s(tick))  # the offline runner's time grid, bit for bit
        c.setpoint(arm_at_ms + tick, held, thrust_norm)
        k += 1
        send_events(tick)
        if k >= window:
            c.wait_ack_ms(arm_at_ms + tick - 5 * window)
        if time.monotonic() - last_hb > 0.5:
            c.heartbeat()
            last_hb = time.monotonic()
    c.wait_ack_ms(arm_at_ms + n_ticks)
    return arm_at_ms
