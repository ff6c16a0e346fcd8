"""Helpers of the hostile-vehicle tests (no tests here): a UDP relay between a real SITL and the
ground station that adds hostile datagrams toward the ground station, the hostile datagrams
themselves (seeded), and a scripted vehicle that misbehaves on purpose.

The relay forwards every datagram both ways untouched. Hostile datagrams go toward the
GCS only, before a forwarded vehicle datagram and when the link is idle (one every
`idle_period_s`), until `budget` have gone. The budget is spread over the vehicle's time,
not over the count of its datagrams (which depends on how the vehicle batches its frames,
and so on the machine's load): by `spread_ms` of vehicle time after its first datagram the
whole budget has gone, and before each forwarded datagram the share due by the vehicle time
it carries is sent. Every hostile datagram sent is counted by kind in `sent`, with what the
GCS must count for it in `expected`.
"""

from __future__ import annotations

import random
import select
import socket
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from protocol.framing import parse_bytes

NAN, INF = float("nan"), float("inf")
ESCAPES = "\x1b]0;owned\x07\x1b[2J\x1b[31m[bold]red[/bold]\r\x08\u202e"


@dataclass(frozen=True, slots=True)
class Hostile:
    """One hostile datagram and what the GCS must count for it (gcs.link.LinkCounters names)."""

    kind: str
    data: bytes
    counts: tuple[str, ...]  #: the counters that must move (flagged_datagrams is implied unless "text")


def _packer(sysid: int, compid: int = 1) -> mav.MAVLink:
    return mav.MAVLink(None, sysid, compid)


class HostileSource:
    """Hostile datagrams of many kinds from a seed: the i-th datagram's kind and random bytes come
    from its own generator (seed, i), so the sequence of kinds is the same on every run whatever the
    timing; the real frames it corrupts (`recent`) and the vehicle's latest time (`vehicle_time_ms`)
    are fed by the relay."""

    KINDS = ("random", "stx_garbage", "bit_flip", "truncated", "length_lie", "empty", "bad_flags",
             "bad_then_foreign", "foreign_px4", "foreign_ardupilot", "foreign_attitude", "foreign_signed",
             "unknown_id", "nonfinite_attitude", "nonfinite_debug", "nonfinite_actuators", "text")

    def __init__(self, seed: int, kinds: tuple[str, ...] | None = None) -> None:
        self.seed = seed
        self.made = 0
        self.rng = random.Random(seed)  # the relay's own choices (which real frames to keep)
        self._r = random.Random()
        self.kinds = kinds or self.KINDS
        self.recent: list[bytes] = []
        self.vehicle_time_ms = 0
        self._v1 = _packer(1, 1)  # forged frames "from the vehicle"
        self._seq = 0

    def _real_frame(self) -> bytes:
        if self.recent:
            return self._r.choice(self.recent)
        return mav.MAVLink_heartbeat_message(2, 0, 0, 0, 3, 3).pack(_packer(1, 1))

    def _forged(self, msg, sysid: int = 1, compid: int = 1) -> bytes:
        p = self._v1 if (sysid, compid) == (1, 1) else _packer(sysid, compid)
        p.seq = self._r.randrange(256)
        return msg.pack(p)

    def make(self) -> Hostile:
        r = self._r
        r.seed(f"{self.seed}:{self.made}")
        self.made += 1
        kind = r.choice(self.kinds)
        # forged telemetry carries a plausible time that is never a real sample's (those are 66 ms apart):
        # two samples at one vehicle time cannot both be kept by a reader, and this test is not about that
        t_ms = self.vehicle_time_ms + 1
        if t_ms % 66 == 0:
            t_ms += 1
        if kind == "random":
            return Hostile(kind, bytes(r.randrange(256) for _ in range(r.randrange(1, 300))), ("bad",))
        if kind == "stx_garbage":  # looks like a frame's start, then nothing that fits
            return Hostile(kind, bytes([0xFD, r.randrange(40, 256)]) + bytes(r.randrange(256) for _ in range(20)),
                           ("bad",))
        if kind == "bit_flip":
            frame = bytearray(self._real_frame())
            i = r.randrange(10, len(frame) - 2)  # a payload byte: the CRC no longer matches
            frame[i] ^= 1 << r.randrange(8)
            return Hostile(kind, bytes(frame), ("bad",))
        if kind == "truncated":  # the datagram ends inside a frame: the old parser swallowed the next one
            frame = self._real_frame()
            return Hostile(kind, frame[: r.randrange(1, len(frame) - 1)], ("bad",))
        if kind == "length_lie":
            frame = bytearray(self._real_frame())
            frame[1] = (frame[1] + r.randrange(1, 40)) % 256
            return Hostile(kind, bytes(frame), ("bad",))
        if kind == "empty":
            return Hostile(kind, b"", ("bad",))
        if kind == "bad_flags":
            frame = bytearray(self._real_frame())
            frame[2] |= 0x80  # an incompatibility flag nobody knows
            return Hostile(kind, bytes(frame), ("bad",))
        if kind == "bad_then_foreign":  # a corrupt frame, then a good foreign one in the same datagram
            frame = bytearray(self._real_frame())
            frame[-1] ^= 0xFF
            hb = self._forged(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, 3,
                                                            3), sysid=2)
            return Hostile(kind, bytes(frame) + hb, ("bad", "foreign"))
        if kind == "foreign_px4":
            return Hostile(kind, self._forged(mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 128, 0, 4, 3), sysid=2), ("foreign",))
        if kind == "foreign_ardupilot":
            return Hostile(kind, self._forged(mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3, 3), sysid=3), ("foreign",))
        if kind == "foreign_attitude":
            return Hostile(kind, self._forged(mav.MAVLink_attitude_message(
                r.randrange(2**32), 1e30, -1e30, NAN, INF, 0.0, 0.0), sysid=4), ("foreign",))
        if kind == "foreign_signed":
            p = _packer(6, 1)
            p.signing.secret_key = bytes(r.randrange(256) for _ in range(32))
            p.signing.sign_outgoing = True
            p.signing.timestamp = r.randrange(2**40)
            return Hostile(kind, mav.MAVLink_attitude_message(t_ms, 0, 0, 0, 0, 0, 0).pack(p), ("foreign",))
        if kind == "unknown_id":  # a MAVLink 2 frame of a message id the dialect does not know
            payload = bytes(r.randrange(256) for _ in range(8))
            msgid = 0xFFFFF0 + r.randrange(15)
            hdr = struct.pack("<BBBBBBB", 0xFD, len(payload), 0, 0, r.randrange(256), 1, 1) + msgid.to_bytes(3,
                                                                                                            "little")
            return Hostile(kind, hdr + payload + b"\0\0", ("unknown",))
        bad = r.choice((NAN, INF, -INF))
        if kind == "nonfinite_attitude":
            return Hostile(kind, self._forged(mav.MAVLink_attitude_message(t_ms, bad, 0.0, bad, 0.0, bad, 0.0)),
                           ("nonfinite",))
        if kind == "nonfinite_debug":
            return Hostile(kind, self._forged(mav.MAVLink_debug_vect_message(b"FC", t_ms * 1000, bad, 0.0, bad)),
                           ("nonfinite",))
        if kind == "nonfinite_actuators":
            return Hostile(kind, self._forged(mav.MAVLink_actuator_output_status_message(
                t_ms * 1000, 4, [bad, 500.0, 500.0, 500.0] + [0.0] * 28)), ("nonfinite",))
        if kind == "text":  # a whole STATUSTEXT (id 0) full of control characters, severity ERROR
            text = (ESCAPES + f" {r.randrange(10**6)}").encode("utf-8")[:50]
            return Hostile(kind, self._forged(mav.MAVLink_statustext_message(mav.MAV_SEVERITY_ERROR, text, 0, 0)),
                           ("text",))
        raise AssertionError(kind)


class Relay:
    """GCS <-> SITL on 127.0.0.1 with hostile datagrams toward the GCS (see the module docstring)."""

    def __init__(self, sitl_port: int, source: HostileSource | None = None, *, budget: int = 0,
                 spread_ms: int = 6000, idle_period_s: float = 0.005,
                 extra: Callable[[Relay], None] | None = None) -> None:
        self.sitl_addr = ("127.0.0.1", sitl_port)
        self.gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_side.bind(("127.0.0.1", 0))
        self.gcs_side.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sitl_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sitl_side.bind(("127.0.0.1", 0))
        self.sitl_side.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.port = self.gcs_side.getsockname()[1]
        self.source = source
        self.budget = budget
        self.spread_ms = spread_ms
        self._first_vehicle_ms: int | None = None
        self.idle_period_s = idle_period_s
        self.gcs_addr: tuple[str, int] | None = None
        self.sent: Counter[str] = Counter()
        self.expected: Counter[str] = Counter()
        self.forwarded = {"to_gcs": 0, "to_sitl": 0}
        self._decoder = mav.MAVLink(None)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hostile-relay", daemon=True)

    @property
    def connection(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    @property
    def hostile_sent(self) -> int:
        return sum(self.sent.values())

    def __enter__(self) -> Relay:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.gcs_side.close()
        self.sitl_side.close()

    def _hostile(self, n: int) -> None:
        if self.source is None or self.gcs_addr is None or not self.forwarded["to_gcs"]:
            return  # from the vehicle's first datagram on: before it, the GCS has no vehicle to take texts from
        for _ in range(n):
            if self.hostile_sent >= self.budget:
                return
            h = self.source.make()
            self.gcs_side.sendto(h.data, self.gcs_addr)
            self.sent[h.kind] += 1
            for c in h.counts:
                self.expected[c] += 1

    def _due_before_forward(self) -> int:
        """How many hostile datagrams are due by the vehicle's latest time, less those sent."""
        if self.source is None:
            return 0
        now_ms = self.source.vehicle_time_ms
        if self._first_vehicle_ms is None:
            self._first_vehicle_ms = now_ms
        share = min(1.0, (now_ms - self._first_vehicle_ms) / max(1, self.spread_ms))
        return max(0, round(self.budget * share) - self.hostile_sent)

    def _learn(self, data: bytes) -> None:
        """Keep real frames to corrupt, and the vehicle's time for forged telemetry."""
        src = self.source
        if src is None:
            return
        for fr in parse_bytes(data, self._decoder).frames:
            raw = bytes(fr.msg.get_msgbuf())
            if len(src.recent) < 64:
                src.recent.append(raw)
            else:
                src.recent[src.rng.randrange(64)] = raw
            t = getattr(fr.msg, "time_boot_ms", None)
            if isinstance(t, int) and t > src.vehicle_time_ms:
                src.vehicle_time_ms = t

    def _run(self) -> None:
        next_idle = time.monotonic() + self.idle_period_s
        while not self._stop.is_set():
            timeout = max(0.0, next_idle - time.monotonic())
            ready, _, _ = select.select([self.gcs_side, self.sitl_side], [], [], timeout)
            if self.gcs_side in ready:
                data, addr = self.gcs_side.recvfrom(65535)
                self.gcs_addr = addr
                self.sitl_side.sendto(data, self.sitl_addr)
                self.forwarded["to_sitl"] += 1
            if self.sitl_side in ready:
                data, _ = self.sitl_side.recvfrom(65535)
                if self.gcs_addr is not None:
                    self._learn(data)
                    self._hostile(self._due_before_forward())  # before the real one: a cut frame must not swallow it
                    self.gcs_side.sendto(data, self.gcs_addr)
                    self.forwarded["to_gcs"] += 1
            if time.monotonic() >= next_idle:
                next_idle = time.monotonic() + self.idle_period_s
                self._hostile(1)


class ScriptedVehicle:
    """A vehicle on 127.0.0.1 that sends HEARTBEATs (autopilot of choice, sysid of choice) and
    answers only what it is told to: `answer_params` (PARAM_REQUEST_LIST, PARAM_SET with the
    values of `params`), `answer_commands` (COMMAND_ACK ACCEPTED)."""

    def __init__(self, *, autopilot: int = mav.MAV_AUTOPILOT_GENERIC, sysid: int = 1, answer_params: bool = False,
                 answer_commands: bool = False, params: dict[str, float] | None = None, port: int = 0) -> None:
        self.autopilot = autopilot
        self.sysid = sysid
        self.answer_params = answer_params
        self.answer_commands = answer_commands
        self.params = dict(params or {})
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self.mav = mav.MAVLink(None, sysid, 1)
        self.peer: tuple[str, int] | None = None
        self.received: Counter[str] = Counter()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def connection(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def __enter__(self) -> ScriptedVehicle:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _send(self, msg) -> None:
        if self.peer is not None:
            self.sock.sendto(msg.pack(self.mav), self.peer)
            self.mav.seq = (self.mav.seq + 1) % 256

    def _param(self, name: str) -> mav.MAVLink_param_value_message:
        names = list(self.params)
        return mav.MAVLink_param_value_message(name.encode(), self.params[name], mav.MAV_PARAM_TYPE_REAL32,
                                               len(names), names.index(name))

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 0.1
                self._send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, self.autopilot, 0, 0,
                                                         mav.MAV_STATE_STANDBY, 3))
            try:
                data, addr = self.sock.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            self.peer = addr
            for fr in parse_bytes(data, self.mav).frames:
                t = fr.msg.get_type()
                self.received[t] += 1
                if t == "PARAM_REQUEST_LIST" and self.answer_params:
                    for name in self.params:
                        self._send(self._param(name))
                elif t == "PARAM_SET" and self.answer_params:
                    name = fr.msg.param_id.rstrip("\0")
                    if name in self.params:
                        self.params[name] = fr.msg.param_value
                        self._send(self._param(name))
                elif t == "COMMAND_LONG" and self.answer_commands:
                    self._send(mav.MAVLink_command_ack_message(fr.msg.command, mav.MAV_RESULT_ACCEPTED, 0, 0, 255,
                                                               190))
