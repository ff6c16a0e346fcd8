"""The onboard log's encoder, and the writer process that runs it for the live SITL
(docs/architecture.md, "The logs").

One tick is one fixed-size record, ``SLOT`` (``t_ns``, ``ctrl``, ``side_before``, then 53
float64 values), packed by the caller with one ``struct.pack_into`` (sitl/onboard/log.py).
Every mode decodes that same record to the same JSON with ``TickEncoder``, so the same
ticks give the same bytes whichever mode wrote them.

The writer process is ``python -m sitl.onboard.log_process`` (a fresh interpreter, as the "spawn"
start method makes, but without multiprocessing's re-import of the caller's main module).
It maps a shared block (a file under /dev/shm the caller made and unlinks once this
process has it): a header of int64 counters, then a ring of ``slots`` records. The SITL's
loop thread fills the next slot and then advances the header's ``written`` count; this
process encodes the slots up to it with orjson, writes through logio's McapWriter and
advances ``read``. Rare messages (the metadata first, then /fc/loop once a second and
/fc/events) come on its stdin as short pickled frames, each with its position (the ticks
appended before it); a slot's ``side_before`` says how many of them were sent before that
tick, so they are written in the order the caller gave them. The process publishes what
it wrote (ticks, messages, chunks, bytes) and its first write error in the header.

It ignores SIGINT (a Ctrl-C reaches the whole process group: the SITL closes the log
itself). On SIGTERM, a ``close`` message, the end of its stdin or when its parent has gone
(killed), it encodes every whole slot it has, finishes the file (summary and footer) and
exits.
"""

from __future__ import annotations

import io
import mmap
import operator
import os
import pickle
import resource
import select
import signal
import struct
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any, BinaryIO

import orjson

from logio.writer import JSON_OPTIONS, McapWriter, json_default
from protocol.logschema import (
    CONTROL_SCHEMA,
    LOOP_SCHEMA,
    MESSAGE_ENCODING,
    METADATA_NAME,
    SCHEMA_ENCODING,
    TOPIC_CONTROL,
    TOPIC_LOOP,
    TOPIC_TRUTH,
    TRUTH_SCHEMA,
)

LIBRARY = "rdcdrc-onboard-log/3 (logio)"

#: one tick: t_ns, ctrl, side_before (int64), then eta, sigma, eta_ref (3 each), the ten
#: 3-vectors of the law's output, truth eta and sigma (3 each), omega_rad_s (4),
#: dist_torque_Nm (3), saturated (0.0 / 1.0): 53 float64
SLOT = struct.Struct("<qqq53d")
SLOT_BYTES = SLOT.size  #: 448

# -- the shared block's header: int64 fields, then the error text ------------------------------
HEADER_BYTES = 1024
H_WRITTEN = 0  #: ticks the caller has put in the ring (caller writes)
H_READ = 1  #: ticks this process has taken from the ring (process writes)
H_STATE = 2  #: STARTING, RUNNING, FAILED, FINISHED
H_TICKS = 3  #: ticks encoded
H_MESSAGES = 4  #: messages in sealed chunks
H_CHUNKS = 5
H_BYTES = 6  #: bytes written to the file
H_ERROR_COUNT = 7
H_ERROR_LEN = 8  #: length of the UTF-8 error text at ERROR_AT
ERROR_AT = 128
ERROR_MAX = HEADER_BYTES - ERROR_AT
STARTING, RUNNING, FAILED, FINISHED = 0, 1, 2, 3

BATCH = 256  #: ticks encoded between two updates of the header
POLL_S = 0.02  #: idle wait for a queued message (s)

CH_CONTROL, CH_TRUTH, CH_LOOP = 1, 2, 3
_CHANNELS = (
    (CH_CONTROL, TOPIC_CONTROL, CONTROL_SCHEMA),
    (CH_TRUTH, TOPIC_TRUTH, TRUTH_SCHEMA),
    (CH_LOOP, TOPIC_LOOP, LOOP_SCHEMA),
)

#: failures injected or cleared (registered on first use)
TOPIC_EVENTS = "/fc/events"
EVENTS_SCHEMA: dict[str, Any] = {
    "title": "fc.FaultEvent",
    "type": "object",
    "properties": {
        "t_ns": {"type": "integer"},
        "text": {"type": "string"},
        "motor_thrust_scale": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
        "gyro": {"type": "string", "enum": ["OK", "STUCK", "GARBAGE", "DELAYED"]},
    },
    "required": ["t_ns", "text", "motor_thrust_scale", "gyro"],
}

#: a rare message: ("loop", position, stats dict) or ("events", position, [(t_ns, fields dict)]);
#: ("close", ticks, side messages) ends the stream
SideMessage = tuple[str, int, Any]


def _messages(v: tuple[Any, ...]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The /fc/control and /fc/truth messages of one unpacked SLOT (field names: CONTROL_SCHEMA, TRUTH_SCHEMA)."""
    t = v[0]
    return ({
        "t_ns": t, "ctrl": v[1], "eta": v[3:6], "sigma": v[6:9], "eta_ref": v[9:12],
        "eta_r1": v[12:15], "eta_r2": v[15:18], "xi": v[18:21], "sigma_r": v[21:24], "u_I": v[24:27],
        "u_D": v[27:30], "f_c": v[30:33], "fv_hat": v[33:36], "sigma_hat": v[36:39], "gain": v[39:42],
    }, {
        "t_ns": t, "eta": v[42:45], "sigma": v[45:48], "omega_rad_s": v[48:52], "dist_torque_Nm": v[52:55],
        "saturated": v[55] != 0.0,
    })


class TickEncoder:
    """The onboard log's messages on one McapWriter: the schemas, channels and metadata at
    construction, then /fc/control and /fc/truth from each unpacked SLOT, /fc/loop and
    /fc/events. Raises OSError from the stream (the caller salvages)."""

    def __init__(self, stream: BinaryIO, metadata: dict[str, str], *, seal_in_thread: bool = False) -> None:
        w = McapWriter(stream, library=LIBRARY, seal_in_thread=seal_in_thread)
        self.writer = w
        self.ticks = 0
        self.last_t = 0
        self._add = w.add
        self._add_pair = w.add_pair
        self._dumps = orjson.dumps
        sids = [w.register_schema(str(schema.get("title", topic)), SCHEMA_ENCODING, orjson.dumps(schema))
                for _, topic, schema in _CHANNELS]
        for (cid, topic, _), sid in zip(_CHANNELS, sids):
            if w.register_channel(topic, MESSAGE_ENCODING, sid) != cid:
                raise RuntimeError("onboard log: channel ids out of order")  # pragma: no cover - a bug
        w.add_metadata(METADATA_NAME, metadata)

    def tick(self, v: tuple[Any, ...]) -> None:
        """/fc/control and /fc/truth of one unpacked SLOT (the 1 kHz path: kept short)."""
        t = v[0]
        dumps = self._dumps
        control, truth = _messages(v)
        self._add_pair(CH_CONTROL, dumps(control, option=JSON_OPTIONS), CH_TRUTH, dumps(truth, option=JSON_OPTIONS), t)
        self.last_t = t
        self.ticks += 1

    def tick_batch(self, vs: Sequence[tuple[Any, ...]]) -> None:
        """tick() of each unpacked SLOT of vs, in order, the same bytes: their messages serialised in
        one call (a JSON array of the flat objects, cut at its "},{" between them: no value of these
        messages holds an object or a string), which costs about a third less than a call each."""
        if not vs:
            return
        msgs: list[dict[str, Any]] = []
        ext = msgs.extend
        for v in vs:
            ext(_messages(v))
        parts = self._dumps(msgs, option=JSON_OPTIONS)[2:-2].split(b"},{")
        if len(parts) != len(msgs):  # pragma: no cover - a value that is not a number, array or bool
            for v in vs:
                self.tick(v)
            return
        add_pair = self._add_pair
        k = 0
        for v in vs:
            add_pair(CH_CONTROL, b"{" + parts[k] + b"}", CH_TRUTH, b"{" + parts[k + 1] + b"}", v[0])
            k += 2
        self.last_t = vs[-1][0]
        self.ticks += len(vs)

    def loop(self, item: dict[str, Any]) -> None:
        """/fc/loop: the loop's statistics; t_ns = the item's, else the last tick's time."""
        try:
            t = operator.index(item.get("t_ns", -1))  # int or numpy integer
        except TypeError:
            t = -1
        if t < 0:
            t = self.last_t
        item["t_ns"] = t
        self._add(CH_LOOP, t, t, self._dumps(item, default=json_default, option=JSON_OPTIONS))

    def events(self, events: list[tuple[int, dict[str, Any]]]) -> None:
        """/fc/events: (t_ns, fields) of the failures injected or cleared on one tick."""
        w = self.writer
        cid = w.json_channel(TOPIC_EVENTS, EVENTS_SCHEMA)
        for t, fields in events:
            self._add(cid, t, t, self._dumps(fields, option=JSON_OPTIONS))

    def side(self, msg: SideMessage) -> None:
        kind, _, payload = msg
        if kind == "loop":
            self.loop(payload)
        elif kind == "events":
            self.events(payload)


class _SyncedFile(io.FileIO):
    """The log file for McapWriter: its flush() (once per sealed chunk, about once a second)
    is also an fdatasync, so the page cache is written back here, on this process's CPU and
    time, not later by the kernel's flusher threads on whichever CPU (the 1 kHz loop's too);
    a crash of the machine then loses at most the chunk in progress as well."""

    def flush(self) -> None:
        super().flush()
        if not self.closed:
            os.fdatasync(self.fileno())


class _Stop:
    """Set by SIGTERM: finish what is in the ring, then exit."""

    def __init__(self) -> None:
        self.set = False

    def __call__(self, signum: int, frame: object) -> None:
        self.set = True


#: a side message on the pipe: its length (4 bytes, little-endian), then its pickle
FRAME_HEAD = struct.Struct("<I")
MAX_FRAME = select.PIPE_BUF  #: a frame this short is written whole or not at all (O_NONBLOCK)


def frame(msg: object) -> bytes:
    """One side message as it goes on the pipe."""
    data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
    return FRAME_HEAD.pack(len(data)) + data


class _PipeReader:
    """Side messages from the caller's pipe (stdin): get(timeout) returns one or None;
    eof once the caller has closed it (or died)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buf = bytearray()
        self.eof = False
        self.ready: deque[Any] = deque()

    def get(self, timeout_s: float) -> Any:
        if not self.ready and not self.eof:
            if select.select([self.fd], [], [], timeout_s)[0]:
                chunk = os.read(self.fd, 1 << 16)
                if not chunk:
                    self.eof = True
                self.buf += chunk
                self._split()
        return self.ready.popleft() if self.ready else None

    def _split(self) -> None:
        buf = self.buf
        while len(buf) >= FRAME_HEAD.size:
            (n,) = FRAME_HEAD.unpack_from(buf)
            if len(buf) < FRAME_HEAD.size + n:
                break
            self.ready.append(pickle.loads(bytes(buf[FRAME_HEAD.size:FRAME_HEAD.size + n])))
            del buf[:FRAME_HEAD.size + n]


WRITER_NICE = 5  #: the writer process's niceness above its parent's


def _step_aside() -> None:
    """Never preempt the 1 kHz loop on waking (SCHED_BATCH) and yield to it under load
    (nice): the writer has seconds of ring to catch up in."""
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (OSError, AttributeError):
        pass  # not Linux, or not permitted: the default policy
    try:
        os.nice(WRITER_NICE)
    except OSError:
        pass  # not permitted: the parent's niceness


def run_writer(shm_path: str, slots: int, path: str, fsize_limit_bytes: int = 0) -> int:
    """The writer process's body (see the module docstring): the shared block is the file
    shm_path (under /dev/shm, created by the caller), side messages come on stdin, the
    first one being the metadata dict. fsize_limit_bytes > 0: a file size limit
    (RLIMIT_FSIZE, SIGXFSZ ignored) so writing past it fails like a full disk (tests)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _step_aside()
    stop = _Stop()
    signal.signal(signal.SIGTERM, stop)
    if fsize_limit_bytes > 0:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (fsize_limit_bytes, fsize_limit_bytes))
    parent = os.getppid()
    fd = os.open(shm_path, os.O_RDWR)
    try:
        block = mmap.mmap(fd, HEADER_BYTES + slots * SLOT_BYTES)
    finally:
        os.close(fd)
    # map every page of the block now (the caller has touched them all): this process's RSS is then
    # flat from the start, not growing for minutes while a decimated log (--log-rate) first walks the ring
    for off in range(0, len(block), mmap.PAGESIZE):
        _ = block[off]
    pipe = _PipeReader(sys.stdin.fileno())
    metadata = None
    while metadata is None and not pipe.eof:
        metadata = pipe.get(1.0)
    buf = memoryview(block)
    hdr = buf[:HEADER_BYTES].cast("q")
    err = buf[ERROR_AT:HEADER_BYTES]
    ring = buf[HEADER_BYTES:HEADER_BYTES + slots * SLOT_BYTES]
    try:
        _WriterLoop(hdr, err, ring, slots, path, dict(metadata or {}), pipe,
                    lambda: stop.set or pipe.eof or os.getppid() != parent).run()
    finally:
        for view in (ring, err, hdr, buf):
            view.release()
        block.close()
    return 0


class _OffParentCpus:
    """Keep off the CPUs the parent's main thread (the SITL's 1 kHz loop) is pinned to:
    a write() into the page cache can hold a CPU in the kernel for long enough to delay the
    loop's wake-up even under SCHED_FIFO. Looked at about once a second."""

    def __init__(self, parent: int) -> None:
        self.parent = parent
        self.next_s = 0.0
        try:
            self.base: set[int] = set(os.sched_getaffinity(0))
        except (OSError, AttributeError):
            self.base = set()
        self.mine = set(self.base)

    def follow(self) -> None:
        now = time.monotonic()
        if not self.base or now < self.next_s:
            return
        self.next_s = now + 1.0
        try:
            theirs = set(os.sched_getaffinity(self.parent))
            want = (self.base - theirs) or self.base
            if want != self.mine:
                os.sched_setaffinity(0, want)
                self.mine = want
        except OSError:
            self.base = set()  # the parent is gone or affinity is refused: stop looking


class _WriterLoop:
    def __init__(self, hdr: memoryview, err: memoryview, ring: memoryview, slots: int, path: str,
                 metadata: dict[str, str], pipe: _PipeReader, orphaned: Callable[[], bool]) -> None:
        self.hdr = hdr
        self.err = err
        self.ring = ring
        self.slots = slots
        self.path = path
        self.pipe = pipe
        self.orphaned = orphaned
        self.read = 0
        self.side_received = 0
        self.pending: deque[SideMessage] = deque()
        self.close_at: tuple[int, int] | None = None  # (ticks, side messages) the caller sent in all
        self.enc: TickEncoder | None = None
        self.stream: _SyncedFile | None = None
        self.cpus = _OffParentCpus(os.getppid())
        try:
            self.stream = _SyncedFile(path, "wb")
            self.enc = TickEncoder(self.stream, metadata)
        except OSError as exc:
            self.fail(exc)

    # -- the loop ---------------------------------------------------------------------
    def run(self) -> None:
        hdr = self.hdr
        if hdr[H_STATE] == STARTING:
            hdr[H_STATE] = RUNNING
        while True:
            written = hdr[H_WRITTEN]
            if self.read < written:
                self.encode_slots(min(written, self.read + BATCH))
                continue
            if self.close_at is not None and self.read >= self.close_at[0]:
                self.receive_side(self.close_at[1], block=True)
                break
            if self.orphaned():  # killed parent or SIGTERM: keep what is whole, then finish
                self.encode_slots(hdr[H_WRITTEN])
                self.receive_side(1 << 62, block=False)
                break
            self.receive_one(POLL_S)
            self.cpus.follow()
        self.write_pending(1 << 62)
        self.finish()

    def encode_slots(self, end: int) -> None:
        unpack = SLOT.unpack_from
        ring, slots = self.ring, self.slots
        enc = self.enc if self.hdr[H_STATE] != FAILED else None
        for s in range(self.read, end):
            v = unpack(ring, (s % slots) * SLOT_BYTES)
            if enc is None:
                continue  # failed: the ring is emptied so the caller never waits on it
            if v[2] > self.side_received:
                self.receive_side(v[2], block=True)
            if self.pending and self.pending[0][1] <= s:
                self.write_pending(s)
            try:
                enc.tick(v)
            except OSError as exc:
                self.fail(exc)
                enc = None
        self.read = end
        self.publish()

    def receive_one(self, timeout_s: float) -> None:
        msg = self.pipe.get(timeout_s)
        if msg is None:
            return
        if msg[0] == "close":
            self.close_at = (msg[1], msg[2])
        else:
            self.pending.append(msg)
            self.side_received += 1

    def receive_side(self, count: int, *, block: bool) -> None:
        """Take queued messages until `count` have come (block: waiting for them, unless the
        caller has gone; else only what is there now)."""
        while self.side_received < count:
            before = self.side_received
            if block:
                self.receive_one(POLL_S)
            else:
                self.receive_one(0.0)
            if self.side_received == before and (not block or self.orphaned()):
                break

    def write_pending(self, upto: int) -> None:
        """Encode the queued messages whose position is at most `upto` (ticks before them)."""
        pending, enc = self.pending, self.enc
        while pending and pending[0][1] <= upto:
            msg = pending.popleft()
            if enc is not None and self.hdr[H_STATE] != FAILED:
                try:
                    enc.side(msg)
                except OSError as exc:
                    self.fail(exc)

    # -- state ----------------------------------------------------------------------------
    def publish(self) -> None:
        hdr, enc = self.hdr, self.enc
        if enc is None:
            return
        w = enc.writer
        hdr[H_TICKS] = enc.ticks
        hdr[H_MESSAGES] = w.message_count
        hdr[H_CHUNKS] = w.chunk_count
        hdr[H_BYTES] = w.pos
        hdr[H_READ] = self.read

    def finish(self) -> None:
        hdr = self.hdr
        if self.enc is not None and hdr[H_STATE] != FAILED:
            try:
                self.enc.writer.finish()
            except OSError as exc:
                self.fail(exc)
        self.publish()
        hdr[H_READ] = self.read
        if self.stream is not None:
            try:
                self.stream.close()
            except OSError as exc:
                self.fail(exc)
        if hdr[H_STATE] != FAILED:
            hdr[H_STATE] = FINISHED

    def fail(self, exc: OSError) -> None:
        hdr = self.hdr
        hdr[H_ERROR_COUNT] += 1
        if hdr[H_STATE] == FAILED:
            return
        text = f"onboard log {self.path}: {exc.strerror or exc}".encode()[:ERROR_MAX]
        self.err[:len(text)] = text
        hdr[H_ERROR_LEN] = len(text)
        hdr[H_STATE] = FAILED
        if self.enc is not None:
            self.enc.writer.salvage()


def read_error(block: Any) -> str:
    """The error text the writer process left in the header (block: the whole shared block)."""
    (n,) = struct.unpack_from("<q", block, H_ERROR_LEN * 8)
    return bytes(block[ERROR_AT:ERROR_AT + max(0, min(n, ERROR_MAX))]).decode(errors="replace")


def main(argv: list[str]) -> int:
    """``python -m sitl.onboard.log_process SHM_PATH SLOTS LOG_PATH [FSIZE_LIMIT]`` (started by
    sitl/onboard/log.py, not by hand)."""
    if len(argv) not in (3, 4):
        sys.stderr.write("usage: python -m sitl.onboard.log_process SHM_PATH SLOTS LOG_PATH [FSIZE_LIMIT_BYTES]\n")
        return 2
    return run_writer(argv[0], int(argv[1]), argv[2], int(argv[3]) if len(argv) == 4 else 0)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
