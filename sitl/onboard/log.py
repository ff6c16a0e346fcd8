"""The onboard log ``logs/sitl-<UTC time>.mcap`` (docs/architecture.md, "The logs").

Channels: ``/fc/control`` and ``/fc/truth`` once per 1 ms tick, ``/fc/loop`` once a
second, JSON messages with the jsonschema schemas of protocol/logschema.py; log_time =
publish_time = vehicle time t_ns (ns since boot). ``/fc/truth`` carries ``saturated``
(the mixer clipped a rotor command on that tick). ``/fc/events`` (registered at its first
message, so a flight without failures has only the three channels): one message per failure
injected or cleared (sitl/vehicle/failures.py), at the first tick it acts on, with ``t_ns``, ``text``
(the STATUSTEXT's), ``motor_thrust_scale`` (4 floats, 1.0 = OK) and ``gyro`` (OK, STUCK,
GARBAGE, DELAYED): the faults active after it (docs/failures.md). A metadata record "rdcdrc" holds the
vehicle's identity (``sysid``, ``compid``: the report pairs a recording's flight with its
onboard log by them) and the caller's dict (values as strings).

``log_rate_hz`` (``--log-rate``, as PX4's logging profiles): a rate dividing 1000 keeps the
first tick and every (1000 / rate)th after it on /fc/control and /fc/truth; /fc/loop and
/fc/events keep every message (an event on a tick not kept is still logged, in order). A
decimated log's metadata says ``log_rate_hz``; a lossless one (the default, 1000) has no such
key, so its bytes are those of a log before the option.

Written through logio.writer (the one MCAP writing path): chunks of one whole second of
vehicle time ([k s, k+1 s)) or 8 MiB. Every mode packs a tick into the same fixed-size
record (sitl/onboard/log_process.py, ``SLOT``: one ``struct.pack_into``) and encodes it with the same
``TickEncoder``, so the same records give the same bytes whichever mode wrote them.

Modes:
- ``background=True`` (live SITL): a writer process of its own (sitl/onboard/log_process.py,
  started with "spawn") encodes and writes. ``append`` copies the tick into a ring of
  records in shared memory (a few microseconds, no lock, never blocks: a full ring counts
  the tick as dropped); /fc/loop and /fc/events go through a small queue. The loop's process
  does no JSON and no compression, so its GIL is free for the 1 kHz thread
  (docs/architecture.md, "Timing and threads"). A killed SITL loses nothing the ring held:
  the writer process sees its parent gone, writes what it has and finishes the file; if
  both are killed, the file keeps its whole chunks (at most about 1 s lost).
- ``background=True`` with an ``opener`` (tests: a stream that is not a path): logio's
  BackgroundWriter thread in this process instead (an opener cannot cross processes).
- ``background=False`` (offline runner, lockstep): ``append`` encodes in the caller; a
  sealed chunk is compressed and written by the writer's sealer thread (zstd releases the
  GIL, so that runs on the other core), write errors surfacing at the next chunk or close.
- ``background=False, deferred=True`` (lockstep): ``append`` packs the tick and keeps it;
  ``encode_pending`` encodes what was kept, in order, and the lockstep loop calls it after each
  pass, the pass's answers already sent: the encoding leaves the round trip (it runs while the
  ground station works on those answers). The encoder sees the same calls in the same order, so the
  bytes are those of the in-line mode. ``append`` encodes in line once ``MAX_PENDING`` items
  wait; ``append_loop``, ``stats`` and ``close`` encode what waits first.

Write errors (OSError: full disk, unwritable folder) are caught, counted, reported
through ``error``/``on_error`` (one line; in the process mode from the caller's thread, at
most about a second after the writer process met it), and never raised into the caller;
the file is then cut back to its last whole chunk and closed with a summary when the disk
allows it (else it stays recoverable with ``gcs recover``). A writer process that dies is
reported the same way, and the vehicle keeps flying without the log.
"""

from __future__ import annotations

import logging
import mmap
import os
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

from logio.writer import BackgroundWriter, chunk_header_bytes, default_log_path, message_index_bytes
from protocol.link import VEHICLE_COMPID, VEHICLE_SYSID
from protocol.logschema import LOG_RATE_KEY, ONBOARD_TICK_HZ, log_rate_error, metadata_strings
from sitl.numerics.layout import O_DIST, O_ETA, O_GAIN, O_R1, O_ROT, O_SAT, O_SIGMA, O_TE, O_TS, TICK_NS
from sitl.onboard import log_process as lp
from sitl.onboard.log_process import EVENTS_SCHEMA, LIBRARY, SLOT, SLOT_BYTES, TOPIC_EVENTS, TickEncoder
from sitl.vehicle.compiled import run_records
from sitl.vehicle.records import TickRecord, TickRun

__all__ = ["EVENTS_SCHEMA", "LIBRARY", "TOPIC_EVENTS", "OnboardLog", "chunk_header_bytes", "default_log_path",
           "message_index_bytes"]

logger = logging.getLogger(__name__)

RING_SLOTS = 16_384  #: the process mode's ring: 16 s of ticks (7.3 MB of shared memory)
SLICE = 16  #: thread mode: items encoded per slice, then a pause
MAX_QUEUE = 120_000  #: thread mode: queued items (2 min of ticks) before append counts drops
CHECK_EVERY = 1024  #: process mode: ticks between two looks at the writer process's state
START_TIMEOUT_S = 60.0  #: the writer process's start-up (imports) on a loaded machine
CLOSE_TIMEOUT_S = 120.0  #: close(): waiting for the writer process to write what it has
SHM_FOLDER = "/dev/shm"  #: where the shared block's file is made (unlinked once the process has it)
BATCH_TICKS = 64  #: deferred mode: ticks encoded in one call at most (more do not cost less)
MAX_PENDING = 4096  #: deferred mode: items kept before append encodes them in line (about 4 s of ticks)

_pack_into = SLOT.pack_into
_unpack_from = SLOT.unpack_from


def _open_unbuffered(path: Path) -> BinaryIO:
    return open(path, "wb", buffering=0)


def _pack(buf: Any, offset: int, rec: TickRecord, side_before: int) -> None:
    """One tick into a SLOT record (the 1 kHz path: one C call)."""
    c = rec.control
    _pack_into(buf, offset, rec.t_ns, rec.ctrl, side_before, *rec.eta, *rec.sigma, *rec.eta_ref,
               *c.eta_r1, *c.eta_r2, *c.xi, *c.sigma_r, *c.u_I, *c.u_D, *c.f_c, *c.fv_hat, *c.sigma_hat, *c.gain,
               *rec.truth_eta, *rec.truth_sigma, *rec.omega_rad_s, *rec.dist_torque_Nm, rec.saturated)


def _events(rec: TickRecord) -> list[tuple[int, dict[str, Any]]]:
    return [(rec.t_ns, ev.fields(rec.t_ns)) for ev in rec.events]


class OnboardLog:
    """The 1 kHz onboard log (see the module docstring).

    path: the .mcap file to create (its folder must exist). metadata: written as the
    "rdcdrc" metadata record after the vehicle's sysid and compid (which it may override),
    values converted to strings. background: True for the live loop (writer process),
    False for the offline runner (synchronous). on_error: called with the error text on
    the first write failure (in the process mode from the thread that calls append or
    append_loop, or close). opener: how the file is opened (tests; implies the writer thread
    when background); default ``open(path, "wb", buffering=0)``. fsize_limit_bytes: the
    writer process's file size limit (tests: a disk that fills up). log_rate_hz: ticks
    per second kept (a divisor of 1000; ValueError otherwise; see the module docstring).
    seal_in_thread (background=False): compress sealed chunks on the writer's sealer thread
    (offline: the other core is idle) or, False, in the caller (lockstep: a stop-and-wait
    GCS has the other core, and a sealer thread taking the GIL back delays round trips).
    deferred (background=False): keep the ticks for encode_pending instead of encoding them in
    append (lockstep; see the module docstring).

    Attributes: path, error (str or None), error_count, dropped (ticks not logged
    because the ring or queue was full or logging had stopped), start_s (the writer
    process's start-up, s).
    """

    def __init__(
        self,
        path: str | Path,
        metadata: dict[str, Any],
        *,
        background: bool = True,
        on_error: Callable[[str], None] | None = None,
        opener: Callable[[Path], BinaryIO] | None = None,
        fsize_limit_bytes: int = 0,
        log_rate_hz: int = ONBOARD_TICK_HZ,
        seal_in_thread: bool = True,
        deferred: bool = False,
    ):
        why = log_rate_error(log_rate_hz)
        if why is not None:
            raise ValueError(why)
        self.path = Path(path)
        self.log_rate_hz = log_rate_hz
        self._every = ONBOARD_TICK_HZ // log_rate_hz  #: keep one tick in this many
        self._seen = 0  #: ticks offered to append (kept or not)
        self.error: str | None = None
        self.error_count = 0
        self.background = background
        self.start_s = 0.0
        self._dropped = 0
        self._on_error = on_error
        self._failed = False
        self._closed = False
        self._enc: TickEncoder | None = None
        self._stream: BinaryIO | None = None
        self._bg: BackgroundWriter[Any] | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._block: mmap.mmap | None = None  #: the shared header and ring
        self._shm_path: Path | None = None
        self._hdr: memoryview | None = None
        self._ring: memoryview | None = None
        self._pipe_fd = -1
        self._side_dropped = 0  #: /fc/loop or /fc/events messages the pipe had no room for
        self._written = 0
        self._side = 0
        self._final: dict[str, int] = {}
        self._one = bytearray(SLOT_BYTES)
        #: deferred mode: unpacked SLOT tuples (ticks) and event lists, in the order append saw them
        self._pending: deque[Any] | None = deque() if deferred and not background else None
        rate = {LOG_RATE_KEY: log_rate_hz} if log_rate_hz != ONBOARD_TICK_HZ else {}
        meta = metadata_strings({"sysid": VEHICLE_SYSID, "compid": VEHICLE_COMPID, **metadata, **rate})
        if background and opener is None and self._start_process(meta, fsize_limit_bytes):
            return
        try:
            self._stream = (opener or _open_unbuffered)(self.path)
            # encoding in the caller's thread: chunks are compressed and written on the other core
            self._enc = TickEncoder(self._stream, meta, seal_in_thread=seal_in_thread and not background)
        except OSError as exc:
            self._fail(exc)
            return
        if background:
            self._bg = BackgroundWriter("onboard-log", self._encode_item, on_finish=self._enc.writer.finish,
                                        on_error=self._fail, max_queue=MAX_QUEUE, slice_len=SLICE)

    # -- the writer process ---------------------------------------------------------------
    def _start_process(self, meta: dict[str, str], fsize_limit_bytes: int) -> bool:
        """Start the writer process; False: no shared memory here (the caller falls back to
        the writer thread)."""
        try:
            open(self.path, "wb").close()  # an unwritable folder is reported now, not from the process
        except OSError as exc:
            self._fail(exc)
            return True
        t0 = time.perf_counter()
        size = lp.HEADER_BYTES + RING_SLOTS * SLOT_BYTES
        shm_path = Path(SHM_FOLDER) / f"rdcdrc-onboard-{os.getpid()}-{id(self):x}"
        try:
            fd = os.open(shm_path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
            self._shm_path = shm_path
            try:
                os.ftruncate(fd, size)
                self._block = mmap.mmap(fd, size)
            finally:
                os.close(fd)
        except OSError as exc:
            logger.warning("onboard log: no shared memory in %s (%s); writing from a thread instead",
                           SHM_FOLDER, exc.strerror or exc)
            self._unlink_block()
            return False
        view = memoryview(self._block)
        view[:] = bytes(size)  # touch every page now, not in the loop's first seconds
        self._hdr = view[:lp.HEADER_BYTES].cast("q")
        self._ring = view[lp.HEADER_BYTES:]
        view.release()
        env = dict(os.environ)
        root = str(Path(lp.__file__).resolve().parents[1])  # the folder holding sitl/ (a source checkout)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
        args = [sys.executable, "-m", "sitl.onboard.log_process", str(shm_path), str(RING_SLOTS), str(self.path)]
        if fsize_limit_bytes > 0:
            args.append(str(fsize_limit_bytes))
        try:
            self._proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, env=env,
                                          start_new_session=False)
        except OSError as exc:
            self._fail(exc)
            self._release_block()
            return True
        assert self._proc.stdin is not None
        self._pipe_fd = self._proc.stdin.fileno()
        try:
            self._proc.stdin.write(lp.frame(meta))  # the first frame, any length: a blocking write
            self._proc.stdin.flush()
        except OSError:
            pass  # the process is gone: reported below
        os.set_blocking(self._pipe_fd, False)
        hdr = self._hdr
        deadline = t0 + START_TIMEOUT_S
        while hdr[lp.H_STATE] == lp.STARTING and self._proc.poll() is None and time.perf_counter() < deadline:
            time.sleep(0.002)
        self.start_s = time.perf_counter() - t0
        self._unlink_block()  # the process has it mapped (or is gone): no name left behind
        self._check_process()
        return True

    def _write_frame(self, data: bytes) -> bool:
        """One side message to the writer process, whole or not at all (never blocks)."""
        if len(data) > lp.MAX_FRAME:
            logger.warning("onboard log: a %d-byte message is too long for the writer process; not logged",
                           len(data))
            return False
        try:
            return os.write(self._pipe_fd, data) == len(data)
        except (BlockingIOError, BrokenPipeError):
            return False
        except OSError:
            return False

    def _check_process(self) -> None:
        """The writer process's first error, or its death, becomes this log's error."""
        hdr, proc = self._hdr, self._proc
        if hdr is None or proc is None or self._failed:
            return
        if hdr[lp.H_STATE] == lp.FAILED:
            self._fail_text(lp.read_error(self._block), int(hdr[lp.H_ERROR_COUNT]))
        elif proc.poll() is not None and not (self._closed and proc.returncode == 0):
            self._fail_text(f"onboard log {self.path}: the writer process ended (exit code {proc.returncode})")
        elif hdr[lp.H_STATE] == lp.STARTING:
            self._fail_text(f"onboard log {self.path}: the writer process did not start in "
                            f"{START_TIMEOUT_S:g} s")

    def _send(self, kind: str, payload: Any) -> None:
        if self._write_frame(lp.frame((kind, self._written, payload))):
            self._side += 1
        else:
            self._side_dropped += 1

    # -- the caller's side ----------------------------------------------------
    def append(self, record: TickRecord) -> None:
        """Log one tick (both /fc/control and /fc/truth; at a log_rate_hz below 1000 only one
        tick in 1000 / log_rate_hz, its events always). Never raises on write errors."""
        if self._every > 1:
            k = self._seen
            self._seen = k + 1
            if k % self._every:
                if record.events:
                    self._append_events(record)
                return
        hdr = self._hdr
        if hdr is not None:  # the writer process
            n = self._written
            if self._failed or self._closed or n - hdr[1] >= RING_SLOTS:  # hdr[1]: lp.H_READ
                self._dropped += 1
                return
            _pack(self._ring, (n % RING_SLOTS) * SLOT_BYTES, record, self._side)
            self._written = n + 1
            hdr[0] = n + 1  # lp.H_WRITTEN, after the slot is whole
            if record.events:
                self._send("events", _events(record))
            if not n % CHECK_EVERY:
                self._check_process()
            return
        one = self._one
        _pack(one, 0, record, 0)
        bg = self._bg
        if bg is not None:
            bg.put(bytes(one))
            if record.events:
                bg.put(("events", 0, _events(record)))
        elif self._failed or self._closed or self._enc is None:
            self._dropped += 1
        else:
            pending = self._pending
            if pending is not None:
                pending.append(_unpack_from(one))
                if record.events:
                    pending.append(_events(record))
                if len(pending) >= MAX_PENDING:
                    self.encode_pending()
                return
            try:
                self._enc.tick(_unpack_from(one))
                if record.events:
                    self._enc.events(_events(record))
            except OSError as exc:
                self._fail(exc)

    def append_run(self, run: TickRun) -> None:
        """Log a run of ticks (sitl.vehicle.records.TickRun) as append logs each of its ticks'
        records: the same SLOT values, so the same bytes. Never raises on write errors."""
        pending = self._pending
        enc = self._enc
        if self._hdr is not None or self._bg is not None or enc is None:  # not a mode a run comes to
            for rec in run_records(run):
                self.append(rec)
            return
        t0, ctrl, ref = run.t0_ns, run.ctrl, run.eta_ref
        every = self._every
        kept: list[tuple[Any, ...]] = []
        for j, o in enumerate(run.rows()):
            if every > 1:
                k = self._seen
                self._seen = k + 1
                if k % every:
                    continue
            # the SLOT's values (_pack's order): eta, sigma, eta_ref, the law's output, the truth,
            # the rotors, the disturbances' torque, saturated
            kept.append((t0 + j * TICK_NS, ctrl, 0, *o[O_ETA:O_SIGMA + 3], *ref, *o[O_R1:O_GAIN + 3],
                         *o[O_TE:O_TS + 3], *o[O_ROT:O_ROT + 4], *o[O_DIST:O_DIST + 3], o[O_SAT + 2]))
        if self._failed or self._closed:
            self._dropped += len(kept)
        elif pending is not None:
            pending.extend(kept)
            if len(pending) >= MAX_PENDING:
                self.encode_pending()
        else:
            try:
                enc.tick_batch(kept)
            except OSError as exc:
                self._fail(exc)

    @property
    def deferred(self) -> bool:
        """True when append keeps ticks for encode_pending (see the module docstring)."""
        return self._pending is not None

    def encode_pending(self) -> None:
        """Deferred mode: encode the kept ticks and events, in order. A write error stops the log
        (as in append) and counts the ticks still kept as dropped."""
        pending = self._pending
        if not pending:
            return
        enc = self._enc
        assert enc is not None  # nothing is kept without an encoder
        popleft = pending.popleft
        batch: list[tuple[Any, ...]] = []  # consecutive ticks, encoded in one call (TickEncoder.tick_batch)
        try:
            while pending:
                item = popleft()
                if type(item) is tuple:
                    batch.append(item)
                    if len(batch) >= BATCH_TICKS:
                        enc.tick_batch(batch)
                        batch = []
                else:
                    enc.tick_batch(batch)
                    batch = []
                    enc.events(item)
            enc.tick_batch(batch)
            batch = []
        except OSError as exc:
            self._dropped += len(batch)
            self._dropped += sum(1 for item in pending if type(item) is tuple)
            pending.clear()
            self._fail(exc)

    def _append_events(self, record: TickRecord) -> None:
        """The events of a tick not kept (after the ticks kept before it)."""
        if self._hdr is not None:
            if not (self._failed or self._closed):
                self._send("events", _events(record))
        elif self._bg is not None:
            self._bg.put(("events", 0, _events(record)))
        elif self._pending is not None:
            if not (self._failed or self._closed):
                self._pending.append(_events(record))
        elif not (self._failed or self._closed) and self._enc is not None:
            try:
                self._enc.events(_events(record))
            except OSError as exc:
                self._fail(exc)

    def append_loop(self, stats: dict[str, Any]) -> None:
        """Log the loop's timing statistics (/fc/loop, LOOP_SCHEMA fields; t_ns = vehicle
        time in ns, else the last tick's time). Call once a second."""
        item = dict(stats)
        if self._hdr is not None:
            self._check_process()
            if not (self._failed or self._closed):
                self._send("loop", item)
        elif self._bg is not None:
            self._bg.put(("loop", 0, item))
        elif not (self._failed or self._closed) and self._enc is not None:
            self.encode_pending()  # the ticks before it first (its t_ns defaults to the last tick's)
            try:
                self._enc.loop(item)
            except OSError as exc:
                self._fail(exc)

    @property
    def dropped(self) -> int:
        return self._dropped + (self._bg.dropped if self._bg is not None else 0)

    @property
    def ticks(self) -> int:
        """Ticks encoded so far."""
        if self._hdr is not None:
            return int(self._hdr[lp.H_TICKS])
        if self._final:
            return self._final["ticks"]
        return self._enc.ticks if self._enc is not None else 0

    @property
    def writer_pid(self) -> int | None:
        """The writer process's pid (None: no process)."""
        return self._proc.pid if self._proc is not None else None

    def close(self) -> None:
        """Write everything still queued, the summary and the footer; close the file (the
        process mode waits for the writer process)."""
        if self._closed:
            return
        self._closed = True
        if self._proc is not None:
            self._close_process()
        elif self._bg is not None:
            self._bg.close()
        elif not self._failed and self._enc is not None:
            self.encode_pending()
            try:
                self._enc.writer.finish()
            except OSError as exc:
                self._fail(exc)
        self._close_stream()

    def _close_process(self) -> None:
        proc, hdr = self._proc, self._hdr
        if proc is None:  # pragma: no cover - called with a process only
            return
        if proc.poll() is None:
            os.set_blocking(self._pipe_fd, True)
            try:
                os.write(self._pipe_fd, lp.frame(("close", self._written, self._side)))
            except OSError:
                pass  # the process is gone: reported below
        try:
            proc.wait(CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        self._check_process()
        if hdr is not None:
            self._final = {"ticks": int(hdr[lp.H_TICKS]), "messages": int(hdr[lp.H_MESSAGES]),
                           "chunks": int(hdr[lp.H_CHUNKS]), "bytes": int(hdr[lp.H_BYTES])}
        if proc.stdin is not None:
            try:
                proc.stdin.close()
            except OSError:
                pass  # a broken pipe: the process has ended
        self._release_block()

    def _unlink_block(self) -> None:
        if self._shm_path is not None:
            try:
                os.unlink(self._shm_path)
            except FileNotFoundError:
                pass
            self._shm_path = None

    def _release_block(self) -> None:
        for view in (self._ring, self._hdr):
            if view is not None:
                view.release()
        self._ring = self._hdr = None
        if self._block is not None:
            self._block.close()
            self._block = None
        self._unlink_block()

    def stats(self) -> dict[str, Any]:
        """ticks logged, messages and chunks written, bytes in the file, dropped ticks,
        queued items, error count and text, the writer process's start-up (s; 0: none),
        /fc/loop and /fc/events messages its pipe had no room for."""
        self.encode_pending()
        hdr = self._hdr
        if hdr is not None:
            self._check_process()
            counts = {"messages": int(hdr[lp.H_MESSAGES]), "chunks": int(hdr[lp.H_CHUNKS]),
                      "bytes": int(hdr[lp.H_BYTES])}
            queued = self._written - int(hdr[lp.H_READ])
        elif self._final:
            counts, queued = {k: v for k, v in self._final.items() if k != "ticks"}, 0
        else:
            w = self._enc.writer if self._enc is not None else None
            counts = {"messages": w.message_count if w else 0, "chunks": w.chunk_count if w else 0,
                      "bytes": w.pos if w else 0}
            queued = self._bg.queued if self._bg is not None else 0
        return {"ticks": self.ticks, **counts, "dropped": self.dropped, "queued": queued,
                "error_count": self.error_count, "error": self.error, "writer_start_s": round(self.start_s, 3),
                "side_dropped": self._side_dropped}

    def __enter__(self) -> OnboardLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the writer thread (thread mode) ---------------------------------------------------
    def _encode_item(self, item: Any) -> None:
        enc = self._enc
        if enc is None:  # pragma: no cover - nothing is queued without a file
            return
        if type(item) is bytes:
            enc.tick(_unpack_from(item))
        else:
            enc.side(item)

    def _fail(self, exc: OSError) -> None:
        first = not self._failed
        self._fail_text(f"onboard log {self.path}: {exc.strerror or exc}", 1)
        if first and self._enc is not None:
            self._enc.writer.salvage()

    def _fail_text(self, text: str, count: int = 1) -> None:
        first = not self._failed
        self.error_count += count
        if not first:
            return
        self._failed = True
        self.error = text
        logger.error("%s; logging stopped", text)
        if self._on_error is not None:
            self._on_error(text)

    def _close_stream(self) -> None:
        if self._stream is not None:
            try:
                self._stream.close()
            except OSError as exc:
                self._fail(exc)
            self._stream = None
