"""The live Foxglove front end: `FoxgloveBridge` (docs/foxglove.md).

One foxglove-sdk WebSocket server (subprotocol ``foxglove.sdk.v1``) on its own
`foxglove.Context`, serving the recording's decoded channels live: ``/mavlink/rx/<NAME>``,
``/mavlink/tx/<NAME>`` and ``/gcs/events``, with the recording's schemas and JSON
(gcs.recorder.decoded_record and event_json_bytes, the recorder's own code path; the
channels are made by gcs.foxglove.channels), plus the parameters capability
(gcs.foxglove.params) and the services (gcs.foxglove.services).

Threads: the link's receive thread, the streamer's thread (a send listener) and the
session's dispatcher only append the frame or event to a deque (`put`, ~1 us, never
blocks); one "gcs-foxglove" thread decodes each sent frame from its bytes, encodes its
JSON and logs it on its channel, a C call that copies the bytes into each subscribed
client's queue. That thread works in the slot right after a setpoint went out (woken by
every `WAKE_EVERY`-th SET_ATTITUDE_TARGET sent, for at most `SLOT_BUDGET_S`), so it never
holds the GIL when the streamer's next deadline comes (the TUI's engine does the same:
gcs.engine.slots); with no stream it works every `POLL_S`. A frame whose channel no
client subscribes to is not encoded at all (the channel is still created, so a client
connecting mid-flight is advertised it at once).
Each client has its own queue of `backlog` messages in the SDK; a client that stops
reading loses its oldest messages (the SDK drops them) and costs the others and the
streamer nothing; one whose control queue fills is disconnected by the SDK.
A client's invalid messages (the SDK logs each as an ERROR) are counted per client
(`BridgeCounters.bad_messages`, `bad_messages_by_client`): the first of each client is
logged as a warning, the rest at DEBUG, and closing the bridge says the totals in one line.
"""

from __future__ import annotations

import errno
import logging
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import foxglove
from foxglove.websocket import Capability, ServerListener, WebSocketServer
from pymavlink.dialects.v20.common import MAVLINK_MSG_ID_SET_ATTITUDE_TARGET as MSG_ID_SET_ATTITUDE_TARGET

from gcs.events import GcsEventBase
from gcs.foxglove.channels import ChannelSet, ChannelSpec, events_spec, spec_for_record
from gcs.recorder import WireDecoder, decoded_record, event_json_bytes

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
#: messages the SDK queues per client before it drops the oldest (its default, said here)
BACKLOG = 1024
MAX_QUEUE = 100_000  #: frames waiting for the bridge's thread before put() counts drops
WAKE_EVERY = 2  #: the bridge's thread works after every 2nd setpoint sent (10 ms at 200 Hz)
SLOT_BUDGET_S = 0.002  #: at most this long per slot (a setpoint period is 5 ms); the rest waits for the next
POLL_S = 0.1  #: no setpoint for this long: no stream to keep clear of, work anyway
#: on close, with a client subscribed: time for the SDK to send the last messages (the flight's
#: scenario_end event comes last) before the server stops; the SDK has no flush
CLOSE_GRACE_S = 0.2

_Item = tuple[Any, ...]


class FoxgloveAddressError(ValueError):
    """A bad --foxglove value or a port that cannot be served; str() is the one line to show."""


@dataclass(frozen=True, slots=True)
class FoxgloveAddress:
    """Where the WebSocket server listens."""

    host: str
    port: int

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"


def parse_address(text: str) -> FoxgloveAddress:
    """`[HOST:]PORT` (default host 127.0.0.1; PORT 0 = any free port); FoxgloveAddressError if bad."""
    host, sep, port_text = str(text).strip().rpartition(":")
    host = host if sep else DEFAULT_HOST
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise FoxgloveAddressError(f"--foxglove {text}: expected [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765") from None
    if not 0 <= port <= 65535:
        raise FoxgloveAddressError(f"--foxglove {text}: a port is 0-65535")
    return FoxgloveAddress(host, port)


@dataclass(slots=True)
class BridgeCounters:
    """What the bridge's thread did (read any time; written by that thread only)."""

    frames: int = 0  #: frames handed to the thread
    published: int = 0  #: messages logged on a channel with a subscriber
    unsubscribed: int = 0  #: frames not encoded: nobody subscribes to their channel
    events: int = 0  #: /gcs/events messages logged
    failures: int = 0  #: frames or events that could not be published (logged once)
    bad_messages: int = 0  #: invalid messages clients sent (the SDK's "Invalid message from ..."), counted
    #: the same by client address ("127.0.0.1:58450")
    bad_messages_by_client: dict[str, int] = field(default_factory=dict)


#: the SDK's logger of what a client sends, and its words for a message it cannot take
SDK_CLIENT_LOGGER = "foxglove.websocket.connected_client"
_INVALID = re.compile(r"^Invalid message from (\S+?):? ")


class BadMessageFilter(logging.Filter):
    """Counts the SDK's "Invalid message from CLIENT: why" records (one ERROR line each) into
    `counters`: the first of each client goes on as a WARNING saying that further ones are
    counted, the others at DEBUG (shown with -vv). Other records pass unchanged. Installed on
    the SDK's logger by a bridge while it serves (several bridges in one process each count
    what any of them is sent: the SDK's words do not say which server)."""

    def __init__(self, counters: BridgeCounters) -> None:
        super().__init__()
        self.counters = counters
        self._lock = threading.Lock()

    def filter(self, record: logging.LogRecord) -> bool:
        m = _INVALID.match(record.getMessage())
        if m is None:
            return True
        client = m.group(1)
        with self._lock:
            self.counters.bad_messages += 1
            n = self.counters.bad_messages_by_client.get(client, 0) + 1
            self.counters.bad_messages_by_client[client] = n
        if n == 1:
            record.msg = f"foxglove: {record.getMessage()} (further invalid messages from {client} are counted)"
            record.args = ()
            record.levelno, record.levelname = logging.WARNING, "WARNING"
            return True
        if record.levelno > logging.DEBUG:
            record.levelno, record.levelname = logging.DEBUG, "DEBUG"
        return logging.getLogger(SDK_CLIENT_LOGGER).isEnabledFor(logging.DEBUG) or log.isEnabledFor(logging.DEBUG)


class FoxgloveBridge:
    """The WebSocket server and its channels (see the module docstring).

    address: where to listen (port 0: a free one; `port` says which). listener: the
    ServerListener (parameters: gcs.foxglove.params.ParamsListener) or None. services:
    foxglove.Service list (gcs.foxglove.services.build_services) or None. wall_clock_ns:
    the clock of events given no time. FoxgloveAddressError when the port cannot be bound.
    """

    def __init__(self, address: FoxgloveAddress, *, listener: ServerListener | None = None,
                 services: list[foxglove.Service] | None = None, name: str = "rdcdrc gcs",
                 backlog: int = BACKLOG, wall_clock_ns: Callable[[], int] = time.time_ns,
                 max_queue: int = MAX_QUEUE) -> None:
        self.context = foxglove.Context()
        self.channels = ChannelSet(self.context)
        self.counters = BridgeCounters()
        self._wall = wall_clock_ns
        self._decoder = WireDecoder()  # the bridge's thread only
        self._events_spec = events_spec()
        self._specs: dict[tuple[str, type], ChannelSpec] = {}
        self._frame_hooks: list[Callable[[str, Any], None]] = []
        self._failed_once = False
        self._closed = False
        self._bad_filter = BadMessageFilter(self.counters)
        logging.getLogger(SDK_CLIENT_LOGGER).addFilter(self._bad_filter)
        caps = [Capability.Parameters] if listener is not None else []
        if services:
            caps.append(Capability.Services)
        try:
            self.server: WebSocketServer = foxglove.start_server(
                name=name, host=address.host, port=address.port, capabilities=caps, server_listener=listener,
                supported_encodings=["json"], services=services or None, context=self.context,
                message_backlog_size=backlog)
        except RuntimeError as exc:
            logging.getLogger(SDK_CLIENT_LOGGER).removeFilter(self._bad_filter)
            text = str(exc)
            if "in use" in text:
                raise FoxgloveAddressError(f"--foxglove {address.port}: port in use (choose another)") from None
            raise FoxgloveAddressError(f"--foxglove {address.host}:{address.port}: cannot serve: "
                                       f"{text.removeprefix('FoxgloveError: ')}") from None
        self.address = FoxgloveAddress(address.host, self.server.port)
        self._bg = SlotWorker("gcs-foxglove", self._handle, max_queue=max_queue)
        self.channels.channel(self._events_spec)  # advertised from the start

    @property
    def url(self) -> str:
        return self.address.url

    @property
    def port(self) -> int:
        return self.address.port

    # --- the callers' side (any thread, never blocks) ----------------------------------------

    def frame(self, direction: str, msg: Any, log_time_ns: int) -> None:
        """One frame sent ('tx') or received ('rx'), as the recorder gets it (link listener)."""
        self._bg.put(("f", direction, msg, log_time_ns),
                     slot=direction == "tx" and msg.get_msgId() == MSG_ID_SET_ATTITUDE_TARGET)

    def event(self, event: GcsEventBase, log_time_ns: int | None = None) -> None:
        """One typed event for /gcs/events (log time: now unless given)."""
        self._bg.put(("e", event, self._wall() if log_time_ns is None else log_time_ns))

    def attach_link(self, link: Any) -> None:
        """Serve every frame the link records: its received frames (message listener) and sent ones
        (send listener: on the sender's thread, here only a deque append)."""
        link.add_message_listener(lambda msg, wall_ns: self.frame("rx", msg, wall_ns))
        link.add_send_listener(lambda msg, wall_ns: self.frame("tx", msg, wall_ns))

    def attach_session(self, session: Any) -> Callable[[], None]:
        """The session's link and its typed events (gcs.engine.session.GcsSession); returns the events'
        unsubscribe function."""
        self.attach_link(session.link)
        unsubscribe: Callable[[], None] = session.subscribe(self.event)
        return unsubscribe

    def on_frame(self, hook: Callable[[str, Any], None]) -> None:
        """hook(direction, message) on the bridge's thread for every frame (parameters)."""
        self._frame_hooks.append(hook)

    @property
    def queued(self) -> int:
        """Frames and events waiting for the bridge's thread."""
        return self._bg.queued

    @property
    def dropped(self) -> int:
        """Frames and events not handed over (queue full or closed)."""
        return self._bg.dropped

    def publish_status(self, text: str, level: foxglove.StatusLevel, status_id: str | None = None) -> None:
        self.server.publish_status(text, level, status_id)

    def close(self) -> None:
        """Hand over what is queued, stop the thread and the server. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._bg.close()
        if any(self.channels.subscribed(t) for t in self.channels.topics()):
            time.sleep(CLOSE_GRACE_S)  # the SDK's threads send what its client queues still hold
        self.server.stop()
        self.channels.close()
        logging.getLogger(SDK_CLIENT_LOGGER).removeFilter(self._bad_filter)
        bad = self.counters.bad_messages
        if bad:
            clients = len(self.counters.bad_messages_by_client)
            log.warning("foxglove: %d invalid message(s) from %d client(s) were counted and ignored", bad, clients)

    def __enter__(self) -> FoxgloveBridge:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the bridge's thread ------------------------------------------------------------------

    def _spec(self, direction: str, msg: Any) -> ChannelSpec | None:
        """The channel of a message type and direction (cached; None for undecodable frames)."""
        key = (direction, type(msg))
        spec = self._specs.get(key)
        if spec is None:
            rec = decoded_record(direction, msg, 0)
            if rec is None:
                return None
            spec = self._specs[key] = spec_for_record(rec)
            self.channels.channel(spec)  # advertised now, subscribed or not
        return spec

    def _handle(self, item: _Item) -> None:
        try:
            if item[0] == "f":
                self._handle_frame(item[1], item[2], item[3])
            else:
                self.channels.log(self._events_spec, event_json_bytes(item[1]), item[2])
                self.counters.events += 1
        except Exception:  # a fault of one message must not stop the bridge
            self.counters.failures += 1
            if not self._failed_once:
                self._failed_once = True
                log.exception("foxglove: a message could not be published (further ones counted)")

    def _handle_frame(self, direction: str, msg: Any, log_time_ns: int) -> None:
        self.counters.frames += 1
        for hook in self._frame_hooks:
            hook(direction, msg)
        spec = self._specs.get((direction, type(msg)))
        if spec is None:
            spec = self._spec(direction, msg)
            if spec is None:
                return
        if not self.channels.subscribed(spec.topic):
            self.counters.unsubscribed += 1
            return
        if direction == "tx":  # as the recorder writes it: the fields the sent bytes hold (float32)
            _, msg = self._decoder.decode(msg)  # (a received message was decoded from its bytes already)
        rec = decoded_record(direction, msg, log_time_ns)
        if rec is not None:
            self.channels.log(spec, rec.data, log_time_ns)
            self.counters.published += 1



class SlotWorker:
    """A deque any thread appends to, handled by one thread in the slots after setpoints went out.

    put(item, slot): never blocks; past max_queue items it counts a drop. slot=True (a setpoint
    was just sent): every `wake_every`-th one wakes the thread, which handles what is queued for
    at most `budget_s`. If no slot comes for `poll_s` it handles everything. close(): hands
    over what is queued, then stops the thread."""

    def __init__(self, name: str, handle: Callable[[_Item], None], *, max_queue: int = MAX_QUEUE,
                 wake_every: int = WAKE_EVERY, budget_s: float = SLOT_BUDGET_S, poll_s: float = POLL_S,
                 clock_s: Callable[[], float] = time.monotonic) -> None:
        self._handle = handle
        self._max_queue = max_queue
        self._wake_every = max(1, int(wake_every))
        self._budget_s = budget_s
        self._poll_s = poll_s
        self._clock = clock_s
        self._queue: deque[_Item] = deque()
        self._wake = threading.Event()
        self._drop_lock = threading.Lock()
        self._slots = 0
        self._closing = False
        self.dropped = 0  #: items not queued (queue full or closed)
        self.slots = 0  #: slots worked
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def queued(self) -> int:
        return len(self._queue)

    def put(self, item: _Item, slot: bool = False) -> bool:
        if self._closing or len(self._queue) >= self._max_queue:
            with self._drop_lock:
                self.dropped += 1
            return False
        self._queue.append(item)
        if slot:
            self._slots += 1
            if self._slots >= self._wake_every:
                self._slots = 0
                self._wake.set()
        return True

    def close(self) -> None:
        self._closing = True
        self._wake.set()
        self._thread.join(10.0)

    def _run(self) -> None:
        q = self._queue
        while True:
            in_slot = self._wake.wait(self._poll_s)
            self._wake.clear()
            closing = self._closing
            if in_slot and not closing:
                self.slots += 1
            end = self._clock() + self._budget_s
            for _ in range(len(q)):
                self._handle(q.popleft())
                if in_slot and not closing and self._clock() > end:
                    break  # the rest in the next slot, clear of the streamer's next deadline
            if closing and not q:
                return



def check_port(address: FoxgloveAddress) -> None:
    """FoxgloveAddressError ("--foxglove 8765: port in use (choose another)") when the port cannot
    be bound now: checked before anything starts (the bridge binds it again when it starts)."""
    import socket

    if address.port == 0:
        return
    try:
        infos = socket.getaddrinfo(address.host, address.port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise FoxgloveAddressError(f"--foxglove {address.host}:{address.port}: cannot serve: {exc.strerror}") from None
    family, kind, proto, _, sockaddr = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(sockaddr)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise FoxgloveAddressError(f"--foxglove {address.port}: port in use (choose another)") from None
            raise FoxgloveAddressError(f"--foxglove {address.host}:{address.port}: cannot serve: "
                                       f"{exc.strerror}") from None
