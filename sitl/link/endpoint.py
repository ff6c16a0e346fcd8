"""The vehicle's MAVLink 2 endpoints: pymavlink's generated codec, peers, signing, and a transport.

`MavEndpoint` is the codec and the bookkeeping; `UdpEndpoint` carries it over one UDP
socket (the SITL server), `MemoryEndpoint` through in-process queues (the offline
runner), so both feed the link handler through the same parse path.

- Parsing uses `pymavlink.dialects.v20.common.MAVLink` with robust_parsing, one
  datagram at a time (a truncated frame never swallows the next datagram). Garbage
  runs, bad CRCs, bad lengths and truncated tails are counted in `counters`.
- Peers: every address that sends a HEARTBEAT receives everything the vehicle sends
  (MAVProxy's `--master=udpout:HOST:PORT` works so); a peer silent for
  `peer_timeout_s` is dropped.
- Signing (MAVLink 2, `--signing-key FILE`): every outgoing frame is signed. Incoming
  frames with a bad signature or an old timestamp (a replay) are refused and
  counted; unsigned *control* frames (setpoints, commands, parameter sets) are
  refused and counted, other unsigned frames are accepted but marked
  unauthenticated (their heartbeats make a peer, they do not feed the failsafe).
  The signature check is done here rather than by pymavlink's, so that a frame with
  a bad signature never moves a stream's timestamp.

The key file is read by `runtime.signing_key.load_signing_key` (shared with the GCS).

Nothing here knows the vehicle; the link handler decides what a message means. The emulated
radio link (docs/link.md) sits above this codec, in sitl.link.service: it takes the accepted
`Received` messages, and frames packed early with `pack` (sequence numbers in the order they
were queued), which it hands back to `send_frames` when they are due.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields

from pymavlink.dialects.v20 import common as mav

from protocol.framing import parse_bytes
from protocol.link import VEHICLE_COMPID, VEHICLE_SYSID
from protocol.mavfast import FastMAVLink, pack_next

# one signature checker on both sides (protocol.signing)
from protocol.signing import SignatureChecker, signing_timestamp_now

log = logging.getLogger("sitl.link.endpoint")

Address = tuple[str, int]

#: Messages that change the vehicle: with signing on, only signed ones are accepted.
CONTROL_MSG_IDS = frozenset({
    mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    mav.MAVLINK_MSG_ID_COMMAND_LONG,
    mav.MAVLINK_MSG_ID_COMMAND_INT,
    mav.MAVLINK_MSG_ID_PARAM_SET,
    mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    mav.MAVLINK_MSG_ID_MANUAL_CONTROL,
    mav.MAVLINK_MSG_ID_SETUP_SIGNING,
})

DEFAULT_RCVBUF_BYTES = 4 * 1024 * 1024
DEFAULT_PEER_TIMEOUT_S = 10.0
#: Peers served at most; heartbeats from further addresses are accepted but get no telemetry.
MAX_PEERS = 16
#: Largest datagram send_batch builds: fits a 1500-byte Ethernet MTU (IPv4 + UDP headers).
MAX_BATCH_BYTES = 1472
_MAX_DATAGRAM = 65535
_HEADER_LEN_V1 = 6


class EndpointError(OSError):
    """The endpoint cannot start (address in use, bad address); the message says why."""


def parse_host_port(text: str) -> Address:
    """'HOST:PORT' to (host, port); ValueError with the reason."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"--listen {text!r}: expected HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"--listen {text!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"--listen {text!r}: port {port} is out of range 0-65535")
    return host.strip("[]"), port


@dataclass(slots=True)
class EndpointCounters:
    """What the endpoint saw. `rejected` is the part of SYS_STATUS errors_comm counted here."""

    datagrams: int = 0
    frames: int = 0
    bad_frames: int = 0
    truncated: int = 0
    bad_signature: int = 0
    replayed: int = 0
    unsigned_refused: int = 0
    ignored: int = 0
    sent_frames: int = 0
    send_errors: int = 0

    @property
    def rejected(self) -> int:
        return self.bad_frames + self.truncated + self.bad_signature + self.replayed + self.unsigned_refused

    def as_dict(self) -> dict[str, int]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["rejected"] = self.rejected
        return d


@dataclass(slots=True)
class OutFrame:
    """One packed outgoing frame (the emulated link holds these): the message, its bytes, and an
    extra address (a requester that is not a peer yet) or None."""

    msg: mav.MAVLink_message
    buf: bytes
    also: Address | None


@dataclass(frozen=True, slots=True)
class Refusal:
    """A frame signing refused: its kind ("unsigned", SignatureChecker.BAD or .REPLAY) and a line for
    the operator. The kind keys the STATUSTEXT rate limit, so a flood of one kind (unsigned frames
    from a second station) cannot hide another (a replay)."""

    kind: str
    text: str


@dataclass(slots=True)
class Received:
    """One accepted message, who sent it, and whether it carried a valid signature."""

    msg: mav.MAVLink_message
    addr: Address
    authenticated: bool


class MavEndpoint:
    """The MAVLink codec of the vehicle's link without a transport: parsing, signing, peers, counters.

    Subclasses move the bytes: `UdpEndpoint` over a socket, `MemoryEndpoint` through
    in-process queues (the offline runner). Both parse every datagram with
    `_parse_datagram` and pack every frame with `encode`, so a message reaches the link
    handler the same way whichever transport carried it.
    """

    def __init__(self, signing_key: bytes | None = None, *, peer_timeout_s: float = DEFAULT_PEER_TIMEOUT_S,
                 mono_ns: Callable[[], int] = time.monotonic_ns, unix_s: Callable[[], float] = time.time) -> None:
        self._mono = mono_ns
        self._unix = unix_s
        self.peer_timeout_ns = int(peer_timeout_s * 1e9)
        self._tx = mav.MAVLink(None, VEHICLE_SYSID, VEHICLE_COMPID)
        self._rx = FastMAVLink(None, 0, 0)  # pymavlink's decode with less Python per frame
        self._rx.robust_parsing = True
        self.signing_key = signing_key
        self._checker = SignatureChecker(signing_key) if signing_key is not None else None
        if signing_key is not None:
            self._tx.signing.secret_key = signing_key
            self._tx.signing.sign_outgoing = True
            self._tx.signing.link_id = 0
            self._tx.signing.timestamp = signing_timestamp_now(self._unix())
        self.counters = EndpointCounters()
        self.peers: dict[Address, int] = {}
        self._peer_limit_warned = False
        self.last_refusal: Refusal | None = None

    # --- transport (subclasses) ---------------------------------------------------------------

    def close(self) -> None:
        """Release the transport."""

    def wait_readable(self, timeout_s: float) -> bool:
        """Block until a datagram is waiting or timeout_s passes."""
        raise NotImplementedError

    def receive(self, max_datagrams: int, budget_ns: int | None = None) -> list[Received]:
        """Drain up to max_datagrams waiting datagrams (and at most budget_ns of work); the accepted messages."""
        raise NotImplementedError

    def _sendto(self, buf: bytes, addr: Address) -> None:
        raise NotImplementedError

    # --- receive ----------------------------------------------------------------------------

    def parse(self, data: bytes, addr: Address) -> list[Received]:
        """Parse one datagram as if received from addr (also used by tests)."""
        out: list[Received] = []
        self.counters.datagrams += 1
        self._parse_datagram(data, addr, out)
        return out

    def _parse_datagram(self, data: bytes, addr: Address, out: list[Received]) -> None:
        # one datagram, one parse (protocol.framing): nothing of this datagram changes how
        # the next is read, and a good frame behind a corrupt one is kept
        parsed = parse_bytes(data, self._rx)
        c = self.counters
        c.bad_frames += parsed.bad
        c.truncated += parsed.truncated
        for frame in parsed.frames:
            m = frame.msg
            c.frames += 1
            if not frame.known:
                c.ignored += 1
                continue
            hdr = m.get_header()
            if frame.sysid == VEHICLE_SYSID and frame.compid == VEHICLE_COMPID:
                c.ignored += 1  # our own traffic looped back
                continue
            authenticated = self._authenticate(m, hdr)
            if authenticated is None:
                continue
            if m.get_msgId() == mav.MAVLINK_MSG_ID_HEARTBEAT:
                self._add_peer(addr)
            out.append(Received(m, addr, authenticated))

    def _add_peer(self, addr: Address) -> None:
        if addr in self.peers or len(self.peers) < MAX_PEERS:
            self.peers[addr] = self._mono()
        elif not self._peer_limit_warned:
            self._peer_limit_warned = True
            log.warning("more than %d peers: %s:%d gets no telemetry", MAX_PEERS, *addr)

    def _authenticate(self, m: mav.MAVLink_message, hdr) -> bool | None:
        """True: valid signature; False: accepted unsigned (or no key); None: refused and counted."""
        checker = self._checker
        signed = bool(hdr.incompat_flags & mav.MAVLINK_IFLAG_SIGNED)
        if checker is None:
            return False
        if not signed:
            if m.get_msgId() in CONTROL_MSG_IDS:
                self.counters.unsigned_refused += 1
                self.last_refusal = Refusal("unsigned", f"unsigned {m.get_type()} refused")
                return None
            return False
        verdict, ts = checker.check(m.get_msgbuf(), hdr.srcSystem, hdr.srcComponent, self._tx.signing.timestamp)
        if verdict == SignatureChecker.OK:
            sg = self._tx.signing
            sg.timestamp = max(sg.timestamp, ts)
            return True
        if verdict == SignatureChecker.BAD:
            self.counters.bad_signature += 1
        else:
            self.counters.replayed += 1
        self.last_refusal = Refusal(verdict, f"{m.get_type()} refused: {verdict}")
        return None

    # --- send -------------------------------------------------------------------------------

    def encode(self, msg: mav.MAVLink_message) -> bytes:
        """Pack one frame (next sequence number; signed when a key is set)."""
        tx = self._tx
        if tx.signing.sign_outgoing:
            tx.signing.timestamp = max(tx.signing.timestamp, signing_timestamp_now(self._unix()))
        return pack_next(msg, tx)  # pymavlink's pack and sequence number, less Python per frame (protocol.mavfast)

    def send(self, msg: mav.MAVLink_message, also: Address | None = None) -> None:
        """Send to every peer, and to `also` (a requester that is not a peer yet)."""
        buf = self.encode(msg)
        for addr in self.peers:
            self._sendto(buf, addr)
        if also is not None and also not in self.peers:
            self._sendto(buf, also)

    def send_batch(self, items: Iterable[tuple[mav.MAVLink_message, Address | None]]) -> None:
        """Send several messages, in order, packing consecutive frames for one address into one
        datagram of at most MAX_BATCH_BYTES (MAVLink over UDP allows several frames per datagram;
        pymavlink, MAVProxy and QGroundControl parse them). Fewer syscalls per tick."""
        encode = self.encode
        self.send_frames(OutFrame(msg, encode(msg), also) for msg, also in items)

    def send_to(self, msg: mav.MAVLink_message, addr: Address) -> None:
        self._sendto(self.encode(msg), addr)

    def pack(self, msg: mav.MAVLink_message, also: Address | None = None) -> OutFrame:
        """Pack one frame now (its sequence number taken) to send later with send_frames."""
        return OutFrame(msg, self.encode(msg), also)

    def send_frames(self, frames: Iterable[OutFrame]) -> None:
        """Send frames packed earlier (the emulated link's deliveries), in order, batched per
        address as send_batch does."""
        peers = list(self.peers)
        if len(peers) == 1:
            frames = frames if isinstance(frames, list) else list(frames)
            peer = peers[0]
            if all(f.also is None or f.also == peer for f in frames):
                self._send_frames_to_one(frames, peer)
                return
        pending: dict[Address, list[bytes]] = {}
        sizes: dict[Address, int] = {}
        for f in frames:
            buf, also = f.buf, f.also
            targets = peers if also is None or also in self.peers else peers + [also]
            for addr in targets:
                size = sizes.get(addr, 0)
                if size + len(buf) > MAX_BATCH_BYTES and size:
                    self._sendto(b"".join(pending[addr]), addr)
                    pending[addr] = []
                    size = 0
                pending.setdefault(addr, []).append(buf)
                sizes[addr] = size + len(buf)
        for addr, bufs in pending.items():
            if bufs:
                self._sendto(b"".join(bufs), addr)

    def _send_frames_to_one(self, frames: list[OutFrame], peer: Address) -> None:
        """send_frames when every frame goes to the one peer (a GCS: the usual case, and every
        lockstep pass): the same datagrams, without the per-address bookkeeping."""
        bufs: list[bytes] = []
        size = 0
        for f in frames:
            buf = f.buf
            if size + len(buf) > MAX_BATCH_BYTES and size:
                self._sendto(b"".join(bufs), peer)
                bufs, size = [], 0
            bufs.append(buf)
            size += len(buf)
        if bufs:
            self._sendto(bufs[0] if len(bufs) == 1 else b"".join(bufs), peer)

    def send_many(self, msgs: Iterable[mav.MAVLink_message], also: Address | None = None) -> None:
        for m in msgs:
            self.send(m, also)

    def prune_peers(self) -> list[Address]:
        """Drop peers silent for longer than the peer timeout; returns the dropped addresses."""
        now = self._mono()
        gone = [a for a, t in self.peers.items() if now - t > self.peer_timeout_ns]
        for a in gone:
            del self.peers[a]
        return gone


class UdpEndpoint(MavEndpoint):
    """The vehicle's UDP socket (non-blocking) with the MAVLink codec; see the module docstring."""

    def __init__(self, host: str, port: int, signing_key: bytes | None = None, *,
                 rcvbuf_bytes: int = DEFAULT_RCVBUF_BYTES, peer_timeout_s: float = DEFAULT_PEER_TIMEOUT_S,
                 mono_ns: Callable[[], int] = time.monotonic_ns, unix_s: Callable[[], float] = time.time) -> None:
        super().__init__(signing_key, peer_timeout_s=peer_timeout_s, mono_ns=mono_ns, unix_s=unix_s)
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise EndpointError(f"cannot resolve {host}: {exc.strerror}") from None
        family, _, _, _, sockaddr = infos[0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.bind(sockaddr)
        except OSError as exc:
            sock.close()
            raise EndpointError(f"cannot bind {host}:{port}: {exc.strerror or exc}") from None
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        except OSError as exc:
            log.debug("SO_RCVBUF %d refused: %s", rcvbuf_bytes, exc)
        sock.setblocking(False)
        self._sock = sock
        self._poller = select.poll()  # registered once: lockstep waits on it at every pass
        self._poller.register(sock, select.POLLIN)
        self.address: Address = sock.getsockname()[:2]

    # --- life cycle -------------------------------------------------------------------------

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> UdpEndpoint:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def fileno(self) -> int:
        return self._sock.fileno()

    def wait_readable(self, timeout_s: float) -> bool:
        """Block until a datagram is waiting or timeout_s passes (lockstep's idle wait)."""
        return bool(self._poller.poll(max(0.0, timeout_s) * 1000.0))  # ms, rounded up

    # --- transport -------------------------------------------------------------------------

    def receive(self, max_datagrams: int, budget_ns: int | None = None) -> list[Received]:
        """Drain up to max_datagrams waiting datagrams (and at most budget_ns of work); the accepted messages."""
        out: list[Received] = []
        t0 = self._mono() if budget_ns is not None else 0
        ready = self._poller.poll
        for _ in range(max_datagrams):
            # asked first (poll, no wait): most of the 1 kHz loop's ticks find nothing, and an empty
            # socket answers a poll in about half the time a recvfrom takes to raise BlockingIOError
            if not ready(0):
                break
            try:
                data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue  # an ICMP port-unreachable from an earlier send to a vanished peer
            except OSError as exc:
                log.debug("recvfrom failed: %s", exc)
                break
            self.counters.datagrams += 1
            self._parse_datagram(data, addr[:2], out)
            if budget_ns is not None and self._mono() - t0 > budget_ns:
                break
        return out

    def _sendto(self, buf: bytes, addr: Address) -> None:
        try:
            self._sock.sendto(buf, addr)
            self.counters.sent_frames += 1
        except (BlockingIOError, ConnectionRefusedError, InterruptedError):
            self.counters.send_errors += 1
        except OSError as exc:
            self.counters.send_errors += 1
            log.debug("sendto %s failed: %s", addr, exc)


#: The address the offline runner's in-process ground station sends from.
MEMORY_PEER: Address = ("memory", 1)


class MemoryEndpoint(MavEndpoint):
    """The link without a socket: datagrams in through `deliver`, frames out into `sent`.

    The offline runner's transport. What comes in is parsed and authenticated exactly as
    a UDP datagram is (`_parse_datagram`). What the vehicle sends goes to `sent` as
    (frame bytes, address), or, with encode_outgoing=False, as (message, address) without
    packing: nothing on the vehicle's side depends on its outgoing bytes, and the reader
    in the same process needs only the acknowledgements.
    """

    def __init__(self, signing_key: bytes | None = None, *, encode_outgoing: bool = True,
                 address: Address = ("memory", 0), peer_timeout_s: float = DEFAULT_PEER_TIMEOUT_S,
                 mono_ns: Callable[[], int] = time.monotonic_ns, unix_s: Callable[[], float] = time.time) -> None:
        super().__init__(signing_key, peer_timeout_s=peer_timeout_s, mono_ns=mono_ns, unix_s=unix_s)
        self.address = address
        self.encode_outgoing = encode_outgoing
        self._inbox: deque[tuple[bytes, Address]] = deque()
        #: what the vehicle sent: (bytes, address) with encode_outgoing, else (message, address)
        self.sent: deque[tuple[bytes | mav.MAVLink_message, Address]] = deque()

    def deliver(self, data: bytes, addr: Address = MEMORY_PEER) -> None:
        """One datagram for the vehicle, as if received from addr."""
        self._inbox.append((bytes(data), addr))

    def wait_readable(self, timeout_s: float) -> bool:
        return bool(self._inbox)

    def receive(self, max_datagrams: int, budget_ns: int | None = None) -> list[Received]:
        out: list[Received] = []
        inbox = self._inbox
        for _ in range(max_datagrams):
            if not inbox:
                break
            data, addr = inbox.popleft()
            self.counters.datagrams += 1
            self._parse_datagram(data, addr, out)
        return out

    def _targets(self, also: Address | None) -> list[Address]:
        peers = list(self.peers)
        return peers if also is None or also in self.peers else peers + [also]

    def send(self, msg: mav.MAVLink_message, also: Address | None = None) -> None:
        if self.encode_outgoing:
            super().send(msg, also)
            return
        for addr in self._targets(also):
            self.sent.append((msg, addr))
            self.counters.sent_frames += 1

    def send_batch(self, items: Iterable[tuple[mav.MAVLink_message, Address | None]]) -> None:
        for msg, also in items:
            self.send(msg, also)

    def send_frames(self, frames: Iterable[OutFrame]) -> None:
        if self.encode_outgoing:
            super().send_frames(frames)
            return
        for f in frames:
            for addr in self._targets(f.also):
                self.sent.append((f.msg, addr))
                self.counters.sent_frames += 1

    def send_to(self, msg: mav.MAVLink_message, addr: Address) -> None:
        if self.encode_outgoing:
            super().send_to(msg, addr)
            return
        self.sent.append((msg, addr))
        self.counters.sent_frames += 1

    def _sendto(self, buf: bytes, addr: Address) -> None:
        self.sent.append((buf, addr))
        self.counters.sent_frames += 1
