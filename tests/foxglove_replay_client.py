"""A real Foxglove WebSocket client for the replay tests (no tests here): `websockets`' sync
client speaking subprotocol foxglove.sdk.v1, with the playback-control messages.

Wire format (foxglove-sdk's protocol v1): JSON text messages with an "op"; binary messages
start with an opcode byte. Server -> client binary: 1 message data (u32 subscription id,
u64 log time ns, payload), 2 time (u64 ns), 5 playback state (u8 status, u64 current time,
f32 speed, u8 did_seek, u32 length + request id). Client -> server binary: 3 playback
control request (u8 command 0 play / 1 pause, f32 speed, u8 had_seek, u64 seek time,
u32 length + request id). Little-endian throughout.
"""

from __future__ import annotations

import itertools
import json
import struct
import time
from dataclasses import dataclass
from typing import Any

from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
STATUS = {0: "playing", 1: "paused", 2: "buffering", 3: "ended"}


@dataclass(frozen=True)
class MessageData:
    subscription_id: int
    log_ns: int
    data: bytes


@dataclass(frozen=True)
class TimeUpdate:
    ns: int


@dataclass(frozen=True)
class PlaybackStateMsg:
    status: str
    current_ns: int
    speed: float
    did_seek: bool
    request_id: str


@dataclass(frozen=True)
class JsonOp:
    op: str
    body: dict[str, Any]


Received = MessageData | TimeUpdate | PlaybackStateMsg | JsonOp


def parse_frame(frame: str | bytes) -> Received:
    if isinstance(frame, str):
        body = json.loads(frame)
        return JsonOp(str(body.get("op")), body)
    op = frame[0]
    if op == 1:
        sub, log_ns = struct.unpack_from("<IQ", frame, 1)
        return MessageData(sub, log_ns, bytes(frame[13:]))
    if op == 2:
        return TimeUpdate(struct.unpack_from("<Q", frame, 1)[0])
    if op == 5:
        status, current, speed, did_seek, n = struct.unpack_from("<BQfBI", frame, 1)
        rid = frame[1 + 18:1 + 18 + n].decode()
        return PlaybackStateMsg(STATUS.get(status, str(status)), current, speed, bool(did_seek), rid)
    raise AssertionError(f"unexpected binary opcode {op}")


def playback_request(command: str, speed: float, seek_ns: int | None, request_id: str) -> bytes:
    rid = request_id.encode()
    return struct.pack("<BBfBQI", 3, 0 if command == "play" else 1, speed, 0 if seek_ns is None else 1,
                       seek_ns or 0, len(rid)) + rid


class ReplayClient:
    """Connects, reads the server info and the advertised channels, then subscribes and
    sends playback requests. Every received frame is kept in `log` in arrival order."""

    def __init__(self, url: str, timeout_s: float = 10.0) -> None:
        ws = connect(url, subprotocols=[SUBPROTOCOL], max_size=None,  # type: ignore[list-item]
                     open_timeout=timeout_s)
        self.ws: ClientConnection = ws.__enter__()  # closed by close(); the context form without a with block
        self.log: list[Received] = []
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}  # topic -> advertised channel
        self._ids = itertools.count(1)
        self._subs: dict[int, str] = {}
        deadline = time.monotonic() + timeout_s
        while not self.server_info or not self.channels:
            got = self.recv(max(0.01, deadline - time.monotonic()))
            if got is None:
                raise AssertionError("no serverInfo and advertise within the timeout")

    def recv(self, timeout_s: float) -> Received | None:
        try:
            frame = self.ws.recv(timeout=timeout_s)
        except TimeoutError:
            return None
        got = parse_frame(frame)
        self.log.append(got)
        if isinstance(got, JsonOp):
            if got.op == "serverInfo":
                self.server_info = got.body
            elif got.op == "advertise":
                for ch in got.body["channels"]:
                    self.channels[ch["topic"]] = ch
        return got

    def subscribe(self, *topics: str) -> dict[int, str]:
        subs = []
        for t in topics:
            sid = next(self._ids)
            self._subs[sid] = t
            subs.append({"id": sid, "channelId": self.channels[t]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        return dict(self._subs)

    def topic_of(self, msg: MessageData) -> str:
        return self._subs[msg.subscription_id]

    def request(self, command: str, speed: float = 1.0, seek_ns: int | None = None,
                timeout_s: float = 10.0) -> PlaybackStateMsg:
        """Send a playback request and wait for the state that answers it (by request id)."""
        rid = f"req-{next(self._ids)}"
        self.ws.send(playback_request(command, speed, seek_ns, rid))
        got = self.wait_for(lambda m: isinstance(m, PlaybackStateMsg) and m.request_id == rid, timeout_s)
        assert isinstance(got, PlaybackStateMsg)
        return got

    def wait_for(self, pred: Any, timeout_s: float) -> Received:
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            got = self.recv(max(0.0, left)) if left > 0 else None
            if got is None:
                raise AssertionError("timed out waiting for a frame")
            if pred(got):
                return got

    def collect(self, seconds: float) -> list[Received]:
        """Every frame received within the next `seconds` (a wait for traffic, not a measurement)."""
        out: list[Received] = []
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            got = self.recv(left)
            if got is not None:
                out.append(got)
        return out

    def drain_quiet(self, quiet_s: float = 0.3, limit_s: float = 10.0) -> list[Received]:
        """Frames until none arrives for quiet_s (at most limit_s)."""
        out: list[Received] = []
        deadline = time.monotonic() + limit_s
        while time.monotonic() < deadline:
            got = self.recv(quiet_s)
            if got is None:
                return out
            out.append(got)
        return out

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> ReplayClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
