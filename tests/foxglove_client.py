"""A small Foxglove WebSocket client for the tests (no tests here): the `foxglove.sdk.v1`
subprotocol spoken over a real socket with the `websockets` package (its sync client).

    with FoxgloveClient(url) as c:
        c.wait_topics({"/gcs/events"})
        c.subscribe_all()
        msgs = c.messages_on("/mavlink/rx/ATTITUDE")
        c.get_parameters(["TD_H0"]); c.set_parameters({"TD_H0": 0.02})
        c.call_service("arm", {})

What it keeps (thread-safe, read any time): `server_info`, `channels` (id -> the advertise
entry: topic, encoding, schemaName, schemaEncoding, schema), `services` (name -> entry),
`messages` (every binary message-data frame: subscription id, log time, payload, decoded
to its channel), `times` (server time frames), `statuses` (status ops), `json_ops` (every
JSON op received, in order), `other_binary` (binary frames of other opcodes, e.g. playback
state: (opcode, bytes)). Generic `send_json(op)` / `send_binary(data)` for what it does
not wrap.

read=False: a client that never reads after the handshake (its receive queue is one
message long, so the socket's buffers fill and the server sees a stalled client);
`serverInfo` and the first advertise ops are still read during `__init__` (up to 1 s), so
the client knows the channels and services there were when it connected.
"""

from __future__ import annotations

import itertools
import json
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"

# server -> client binary opcodes
OP_MESSAGE_DATA = 1
OP_TIME = 2
OP_SERVICE_RESPONSE = 3
# client -> server binary opcodes
OP_CLIENT_MESSAGE = 1
OP_SERVICE_REQUEST = 2


@dataclass(frozen=True, slots=True)
class Received:
    """One message-data frame: its subscription, channel, topic, log time (ns) and payload."""

    subscription_id: int
    channel_id: int
    topic: str
    log_time_ns: int
    payload: bytes

    def json(self) -> Any:
        return json.loads(self.payload)


@dataclass(frozen=True, slots=True)
class ServiceResult:
    """A service call's outcome: ok with the response payload, or the failure's message."""

    ok: bool
    payload: bytes = b""
    message: str = ""
    encoding: str = ""

    def json(self) -> Any:
        return json.loads(self.payload)


class ClientTimeout(AssertionError):
    """What the client waited for did not come."""


class FoxgloveClient:
    def __init__(self, url: str, *, read: bool = True, open_timeout_s: float = 5.0,
                 rcvbuf_bytes: int | None = None) -> None:
        self.url = url
        self._lock = threading.Condition()
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, dict[str, Any]] = {}
        self.services: dict[str, dict[str, Any]] = {}
        self.messages: list[Received] = []
        self.times: list[int] = []
        self.statuses: list[dict[str, Any]] = []
        self.json_ops: list[dict[str, Any]] = []
        self.other_binary: list[tuple[int, bytes]] = []
        self.closed = False
        self._subs: dict[int, int] = {}  # subscription id -> channel id
        self._sub_ids = itertools.count(1)
        self._call_ids = itertools.count(1)
        self._req_ids = itertools.count(1)
        self._service_results: dict[int, ServiceResult] = {}
        self._param_replies: dict[str, list[dict[str, Any]]] = {}
        self.parameter_updates: list[dict[str, Any]] = []  #: parameterValues without an id (subscriptions)
        sock = None
        if rcvbuf_bytes is not None:  # a small receive buffer: a stalled client's socket fills at once
            host, _, port = urlsplit(url).netloc.rpartition(":")
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
            sock.settimeout(open_timeout_s)
            sock.connect((host, int(port)))
            sock.settimeout(None)
        self.ws: ClientConnection = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=open_timeout_s,
                                            max_queue=None if read else 1, compression=None, sock=sock,
                                            legacy=True)
        self._handle(self.ws.recv(timeout=open_timeout_s))  # serverInfo
        self._reader: threading.Thread | None = None
        if not read:  # the handshake's advertise ops (channels, services), then never again
            deadline = time.monotonic() + 1.0
            while (not self.channels or not self.services) and time.monotonic() < deadline:
                try:
                    self._handle(self.ws.recv(timeout=max(0.0, deadline - time.monotonic())))
                except TimeoutError:
                    break
        if read:
            self._reader = threading.Thread(target=self._read, name="foxglove-test-client", daemon=True)
            self._reader.start()

    # --- life cycle -----------------------------------------------------------------------------
    def start_reading(self) -> None:
        """A client made with read=False starts reading now (what the server kept for it arrives)."""
        if self._reader is None:
            self._reader = threading.Thread(target=self._read, name="foxglove-test-client", daemon=True)
            self._reader.start()

    def close(self) -> None:
        try:
            self.ws.close()
        finally:
            if self._reader is not None:
                self._reader.join(5.0)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- receiving --------------------------------------------------------------------------------
    def _read(self) -> None:
        try:
            for frame in self.ws:
                self._handle(frame)
        except ConnectionClosed:
            pass
        finally:
            with self._lock:
                self.closed = True
                self._lock.notify_all()

    def _handle(self, frame: str | bytes) -> None:
        with self._lock:
            if isinstance(frame, str):
                self._handle_json(json.loads(frame))
            else:
                self._handle_binary(bytes(frame))
            self._lock.notify_all()

    def _handle_json(self, op: dict[str, Any]) -> None:
        self.json_ops.append(op)
        kind = op.get("op")
        if kind == "serverInfo":
            self.server_info = op
        elif kind == "advertise":
            for ch in op["channels"]:
                self.channels[int(ch["id"])] = ch
        elif kind == "unadvertise":
            for cid in op["channelIds"]:
                self.channels.pop(int(cid), None)
        elif kind == "advertiseServices":
            for svc in op["services"]:
                self.services[svc["name"]] = svc
        elif kind == "status":
            self.statuses.append(op)
        elif kind == "parameterValues":
            rid = op.get("id")
            if rid:
                self._param_replies[rid] = op["parameters"]
            else:
                self.parameter_updates.extend(op["parameters"])
        elif kind == "serviceCallFailure":
            self._service_results[int(op["callId"])] = ServiceResult(False, message=op.get("message", ""))

    def _handle_binary(self, data: bytes) -> None:
        opcode = data[0]
        if opcode == OP_MESSAGE_DATA:
            sub_id, log_time = struct.unpack_from("<IQ", data, 1)
            cid = self._subs.get(sub_id, -1)
            topic = self.channels.get(cid, {}).get("topic", "")
            self.messages.append(Received(sub_id, cid, topic, log_time, data[13:]))
        elif opcode == OP_TIME:
            self.times.append(struct.unpack_from("<Q", data, 1)[0])
        elif opcode == OP_SERVICE_RESPONSE:
            _sid, call_id, enc_len = struct.unpack_from("<III", data, 1)
            enc = data[13:13 + enc_len].decode()
            self._service_results[call_id] = ServiceResult(True, data[13 + enc_len:], encoding=enc)
        else:
            self.other_binary.append((opcode, data))

    def wait_for(self, predicate: Callable[[], Any], timeout_s: float = 10.0, what: str = "") -> Any:
        """Block until predicate() is truthy (evaluated under the client's lock); its value."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while True:
                value = predicate()
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0 or (self.closed and not value):
                    raise ClientTimeout(f"foxglove client: no {what or 'answer'} within {timeout_s:g} s"
                                        f"{' (connection closed)' if self.closed else ''}")
                self._lock.wait(min(left, 0.1))

    # --- channels -----------------------------------------------------------------------------------
    def topics(self) -> dict[str, dict[str, Any]]:
        with self._lock:
            return {ch["topic"]: ch for ch in self.channels.values()}

    def wait_topics(self, topics: Iterable[str], timeout_s: float = 10.0) -> dict[str, dict[str, Any]]:
        want = set(topics)
        self.wait_for(lambda: want <= {ch["topic"] for ch in self.channels.values()}, timeout_s,
                      f"advertise of {sorted(want)}")
        return self.topics()

    def subscribe(self, channel_ids: Iterable[int]) -> dict[int, int]:
        """Subscribe to channels; returns channel id -> subscription id."""
        out: dict[int, int] = {}
        subs = []
        with self._lock:
            for cid in channel_ids:
                sid = next(self._sub_ids)
                self._subs[sid] = cid
                out[cid] = sid
                subs.append({"id": sid, "channelId": cid})
        if subs:
            self.send_json({"op": "subscribe", "subscriptions": subs})
        return out

    def subscribe_all(self) -> dict[int, int]:
        """Subscribe to every channel advertised so far (not yet subscribed)."""
        with self._lock:
            done = set(self._subs.values())
            ids = [cid for cid in self.channels if cid not in done]
        return self.subscribe(ids)

    def messages_on(self, topic: str) -> list[Received]:
        with self._lock:
            return [m for m in self.messages if m.topic == topic]

    # --- parameters ----------------------------------------------------------------------------------
    def get_parameters(self, names: Iterable[str] = (), timeout_s: float = 10.0) -> list[dict[str, Any]]:
        rid = f"get-{next(self._req_ids)}"
        self.send_json({"op": "getParameters", "parameterNames": list(names), "id": rid})
        return self.wait_for(lambda: self._param_replies.get(rid) is not None and [self._param_replies[rid]],
                             timeout_s, "parameterValues")[0]

    def set_parameters(self, values: dict[str, Any], timeout_s: float = 10.0) -> list[dict[str, Any]]:
        rid = f"set-{next(self._req_ids)}"
        self.send_json({"op": "setParameters", "id": rid,
                        "parameters": [{"name": n, "value": v} for n, v in values.items()]})
        return self.wait_for(lambda: self._param_replies.get(rid) is not None and [self._param_replies[rid]],
                             timeout_s, "parameterValues")[0]

    def subscribe_parameters(self, names: Iterable[str]) -> None:
        self.send_json({"op": "subscribeParameterUpdates", "parameterNames": list(names)})

    # --- services ------------------------------------------------------------------------------------
    def call_service(self, name: str, request: Any = None, timeout_s: float = 15.0,
                     encoding: str = "json") -> ServiceResult:
        svc = self.wait_for(lambda: self.services.get(name), 5.0, f"service {name}")
        call_id = next(self._call_ids)
        payload = b"" if request is None else json.dumps(request).encode()
        enc = encoding.encode()
        self.send_binary(struct.pack("<BIII", OP_SERVICE_REQUEST, int(svc["id"]), call_id, len(enc)) + enc + payload)
        return self.wait_for(lambda: self._service_results.get(call_id), timeout_s, f"answer of {name}")

    # --- sending ---------------------------------------------------------------------------------------
    def send_json(self, op: dict[str, Any]) -> None:
        self.ws.send(json.dumps(op))

    def send_binary(self, data: bytes) -> None:
        self.ws.send(data)
