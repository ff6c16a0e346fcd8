"""The real-time SITL: the vehicle behind a MAVLink 2 UDP endpoint (`sitl` with no sub-command).

    sitl [--listen HOST:PORT] [--lockstep] [--signing-key FILE] [--log-dir DIR | --no-log] ...

One process. In real time the 1 kHz loop runs in the main thread on absolute
deadlines (runtime.realtime.DeadlineScheduler: sleep to `--spin-us` before the deadline,
spin the rest; thread timer slack 1 ns where permitted; `--realtime` adds SCHED_FIFO
and CPU pinning, falling back quietly). Each tick: drain the socket (bounded), act on
the messages, one vehicle tick, telemetry when due, the onboard log (queued; a writer
thread encodes), HEARTBEAT and SYS_STATUS once a second, /fc/loop once a second.

In lockstep (`--lockstep`) the vehicle clock moves only with setpoints
(sitl.link.handler); the process waits on the socket (after a pass that received frames it
encodes the onboard log's ticks of that pass, the answer already sent, then polls without
sleeping for LOCKSTEP_SPIN_NS), HEARTBEAT goes out on wall time.

The bound address is printed on stdout as `listening on HOST:PORT` (port 0 picks a free
one). A port in use exits with status 2 and a clear message. SIGINT/SIGTERM stop the
loop cleanly: the log is closed and the loop statistics are logged.
"""

from __future__ import annotations

import argparse
import datetime as dt
import gc
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mav

from protocol.link import DEFAULT_LISTEN_HOST, DEFAULT_LISTEN_PORT, HEARTBEAT_PERIOD_NS
from protocol.logschema import ONBOARD_TICK_HZ
from protocol.params import ParamError, ParamStore
from runtime.realtime import (
    DEFAULT_SPIN_NS,
    DeadlineScheduler,
    WallTimer,
    get_timer_slack_ns,
    spin_ns_from_env,
)
from runtime.realtime_policy import RealtimePolicy
from runtime.signing_key import load_signing_key
from runtime.stop_flag import StopFlag
from sitl.link.endpoint import EndpointError, UdpEndpoint, parse_host_port
from sitl.link.handler import LinkHandler
from sitl.link.service import VehicleService
from sitl.options import DEFAULT_SWITCH_INTERVAL_US, compiled_from_args, params_from_args
from sitl.runners.loopstats import LoopStats
from sitl.vehicle.tick import TICK_NS, Vehicle

log = logging.getLogger("sitl.runners.server")

EXIT_USAGE = 2
#: Datagrams drained per tick at most (the rest wait for the next tick).
MAX_DATAGRAMS_PER_TICK = 16
#: Work budget for draining the socket in one tick, ns.
RECEIVE_BUDGET_NS = 300_000
#: PARAM_VALUEs of a parameter list sent per tick.
BULK_PER_TICK = 4
#: Lockstep: longest idle wait before the loop looks at its timers and stop flag, s.
LOCKSTEP_IDLE_S = 0.05
#: Lockstep: after a pass that received frames, how long the loop polls the socket without
#: sleeping, ns: a stop-and-wait GCS answers within ~50 us, and a sleep and wake-up of the
#: SITL's process costs about as much again on this machine (docs/architecture.md,
#: "Lockstep through the GCS")
LOCKSTEP_SPIN_NS = 200_000


@dataclass(slots=True)
class ServerConfig:
    """Everything run_server needs, from the command line or a test."""

    host: str = DEFAULT_LISTEN_HOST
    port: int = DEFAULT_LISTEN_PORT
    lockstep: bool = False
    signing_key: bytes | None = None
    log_dir: Path | None = Path("logs")
    log_rate_hz: int = ONBOARD_TICK_HZ  #: ticks per second the onboard log keeps (--log-rate)
    duration_s: float = 0.0
    stats_json: Path | None = None
    spin_ns: int = DEFAULT_SPIN_NS
    timer_slack: bool = True
    realtime: bool = False
    rt_priority: int = 50
    cpu: int | None = None
    switch_interval_s: float = DEFAULT_SWITCH_INTERVAL_US * 1e-6
    params: ParamStore = field(default_factory=ParamStore)
    metadata: dict = field(default_factory=dict)
    #: fly the compiled tick (sitl.vehicle.compiled): Server() warms it up before its loop starts
    compiled: bool = False
    install_signals: bool = True
    gc_freeze: bool = True
    #: lockstep: polling without sleeping after a pass that received frames, ns (0: never)
    lockstep_spin_ns: int = LOCKSTEP_SPIN_NS


class Server:
    """The SITL process's body: endpoint, vehicle, link handler, log, and the loop.

    `run()` blocks until `stop()` (any thread), a signal, or duration_s; returns the
    exit status. `address` is the bound (host, port) once constructed; construction
    raises EndpointError when the address cannot be bound.
    """

    def __init__(self, cfg: ServerConfig, on_listening: Callable[[tuple[str, int]], None] | None = None) -> None:
        self.cfg = cfg
        #: what the server asks of its process while it runs (run() applies it and undoes it): the GIL
        #: switch interval, and in real time the loop thread's timer slack, SCHED_FIFO and CPU
        self._policy = RealtimePolicy(switch_interval_s=cfg.switch_interval_s,
                                      timer_slack_ns=1 if cfg.timer_slack else None,
                                      loop_fifo_priority=cfg.rt_priority if cfg.realtime else None,
                                      loop_cpu=cfg.cpu)
        self.endpoint = UdpEndpoint(cfg.host, cfg.port, cfg.signing_key)
        self.address = self.endpoint.address
        self._stop = StopFlag()  # set by SIGINT/SIGTERM: a lock-free flag (runtime.stop_flag)
        self._signals_installed = False
        if cfg.compiled:
            from sitl.vehicle import compiled as compiled_tick

            compiled_tick.warm_up()  # before the loop: nothing compiles in the middle of a flight
        self.vehicle = Vehicle(cfg.params, compiled=cfg.compiled)
        self.onboard: Any = None  # sitl.onboard.log.OnboardLog once opened
        self.summary: dict = {}
        self._wall0_ns = time.monotonic_ns()
        hb_clock = (lambda: time.monotonic_ns()) if cfg.lockstep else None
        self.handler = LinkHandler(self.vehicle, lockstep=cfg.lockstep, hb_clock_ns=hb_clock,
                                   require_auth_heartbeat=cfg.signing_key is not None)
        self.handler.message_providers[mav.MAVLINK_MSG_ID_SYS_STATUS] = self._sys_status
        self.service = VehicleService(self.endpoint, self.handler)
        self._load = 0.0
        self._cpu_mark = (time.monotonic_ns(), time.process_time_ns())
        if on_listening is not None:
            on_listening(self.address)

    # --- control ----------------------------------------------------------------------------

    def stop(self) -> None:
        self._stop.set()

    @property
    def errors_comm(self) -> int:
        return self.service.errors_comm

    def _sys_status(self) -> mav.MAVLink_sys_status_message:
        return self.service.sys_status(self._load * 1000.0)

    def _open_log(self) -> None:
        if self.cfg.log_dir is None:
            return
        from logio.writer import claim_log_path
        from sitl.onboard.log import OnboardLog

        folder = Path(self.cfg.log_dir)
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            log.error("onboard log: cannot create %s: %s; flying without a log", folder, exc.strerror or exc)
            return
        now = dt.datetime.now(dt.UTC)
        meta = dict(self.cfg.metadata)
        meta.update({"mode": "lockstep" if self.cfg.lockstep else "realtime",
                     "controller": self.vehicle.ctrl_name, "params": self.vehicle.params.as_dict()})
        if not self.cfg.lockstep:
            meta["started_utc"] = now.isoformat()  # lockstep logs hold vehicle time only (bit-identical runs)
        # Real time: a writer process encodes and compresses, so no tick waits for it. Lockstep has no
        # deadline: encoding in the loop's own thread is cheaper than sharing the GIL with a writer
        # (measured: 60 s of ticks 0.47 s in line, 1.2 s through the thread), and so is compressing the
        # sealed chunks (a stop-and-wait GCS holds the other core: its 60 s flight took a median 9.2 s
        # against 12.4 s with the sealer thread, benchmarks/bench_lockstep.py's client); the bytes are the same.
        # Lockstep also defers each tick's encoding to the end of its pass, once the pass's answers have
        # gone (sitl/onboard/log.py, deferred; _run_lockstep): the same bytes, off the round trip.
        self.onboard = OnboardLog(claim_log_path(folder, "sitl", now), meta, background=not self.cfg.lockstep,
                                  on_error=self._onboard_log_stopped, log_rate_hz=self.cfg.log_rate_hz,
                                  seal_in_thread=False, deferred=self.cfg.lockstep)
        self.handler.on_record = self.onboard.append
        self.handler.on_run = self.onboard.append_run  # lockstep's runs of ticks (LinkHandler.advance)
        log.info("onboard log %s", self.onboard.path)

    def _onboard_log_stopped(self, text: str) -> None:
        """The onboard log's on_error (the loop's thread): the GCS is told at once, a STATUSTEXT
        `onboard log stopped: <reason>` (ERROR), and by SYS_STATUS's LOGGING health bit, clear from now on."""
        reason = text
        if self.onboard is not None:
            reason = reason.replace(f"onboard log {self.onboard.path}: ", "")
        self.service.onboard_log_stopped = reason
        self.handler.notify("onboard_log", mav.MAV_SEVERITY_ERROR, f"onboard log stopped: {reason}", limit=False)

    def run(self) -> int:
        cfg = self.cfg
        old_handlers = self.install_signals() if cfg.install_signals else {}
        # what this entry point asks of its process, in one object, undone however the run ends
        # (runtime.realtime_policy): the switch interval here, the loop thread's in _run_realtime
        self._policy.apply()
        try:
            self._open_log()
            if cfg.gc_freeze:
                gc.collect()
                gc.freeze()
            if cfg.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            self._policy.undo()
            if self.onboard is not None:
                self.onboard.close()
                if self.onboard.error:
                    log.error("%s", self.onboard.error)
            self.endpoint.close()
        try:
            self._report()
        finally:
            # the handlers stay until the log is closed and the statistics are out, so a second
            # SIGTERM during the shutdown cannot cut it short
            for sig, h in old_handlers.items():
                signal.signal(sig, h)
        return 0

    def install_signals(self) -> dict:
        """SIGINT/SIGTERM set the stop flag from now on (main thread only; once: a second call
        returns {}). The previous handlers, for `run` to put back when it ends."""
        if threading.current_thread() is not threading.main_thread() or self._signals_installed:
            return {}
        self._signals_installed = True
        old = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda signum, frame: self._stop.set())
        return old

    # --- shared pieces ----------------------------------------------------------------------

    def _once_a_second(self) -> None:
        ep = self.endpoint
        self.service.send_now(self.service.status_messages(self._load * 1000.0, roll=True))
        gone = ep.prune_peers()
        for addr in gone:
            log.info("peer %s:%d silent, dropped", *addr)

    # --- real time --------------------------------------------------------------------------

    def _run_realtime(self) -> None:
        cfg = self.cfg
        slack_ok, rt = self._policy.claim_loop_thread()
        if slack_ok is not None:
            log.info("timer slack %s (%s ns)", "set to 1 ns" if slack_ok else "unchanged (not permitted)",
                     get_timer_slack_ns())
        if rt is not None:
            log.info("real-time scheduling: SCHED_FIFO %s, nice %s, CPUs %s (%s)",
                     rt.fifo_priority or "not set", "unchanged" if rt.nice is None else rt.nice,
                     rt.cpus or "all", rt.message)
        sched = DeadlineScheduler(TICK_NS, cfg.spin_ns)
        stats = LoopStats(TICK_NS)
        self.loop_stats = stats
        handler = self.handler
        onboard = self.onboard
        stop = self._stop
        now = time.perf_counter_ns
        timer = WallTimer(HEARTBEAT_PERIOD_NS, now())
        service = self.service
        receive_and_handle = service.receive_and_handle
        flush = service.flush
        duration_ns = int(cfg.duration_s * 1e9) if cfg.duration_s > 0 else None
        t_begin = sched.start()
        resyncs = 0
        while not stop.is_set():
            deadline, start = sched.wait()
            if sched.resyncs != resyncs:
                resyncs = sched.resyncs
                log.warning("loop stalled for %.1f ms: tick grid re-anchored, %d ticks skipped so far",
                            sched.last_stall_ns / 1e6, sched.skipped_ticks)
            receive_and_handle(MAX_DATAGRAMS_PER_TICK, RECEIVE_BUDGET_NS)
            handler.tick()
            handler.check_heartbeat()
            flush(BULK_PER_TICK)
            if timer.due(start):
                self._load = stats.current_load
                self._once_a_second()
            stats.record(deadline, start, now())
            if stats.window_ready:
                window = stats.take_window(self.vehicle.t_ns)
                if onboard is not None:
                    onboard.append_loop(window)
            if duration_ns is not None and start - t_begin >= duration_ns:
                break
        stats.skipped_ticks = sched.skipped_ticks

    # --- lockstep ---------------------------------------------------------------------------

    def _run_lockstep(self) -> None:
        ep = self.endpoint
        stop = self._stop
        mono = time.monotonic_ns
        timer = WallTimer(HEARTBEAT_PERIOD_NS, mono())
        wait = ep.wait_readable
        lockstep_pass = self.service.lockstep_pass
        bulk = self.handler.outbox.bulk  # the parameter list still to send: no idle wait
        d = self.cfg.duration_s
        end_ns = self._wall0_ns + int(d * 1e9) if d > 0 else None
        wall0 = time.perf_counter_ns()
        # one pass per wake-up: a stop-and-wait GCS makes one per setpoint, so the loop holds little
        # besides the pass (docs/architecture.md, "Lockstep through the GCS")
        spin_ns = self.cfg.lockstep_spin_ns
        onboard = self.onboard
        encode_pending = onboard.encode_pending if onboard is not None and onboard.deferred else None
        while not stop.is_set():
            wait(0.0 if bulk else min(LOCKSTEP_IDLE_S, max(0.0, (timer.next_ns - mono()) * 1e-9)))
            passed = lockstep_pass()
            if encode_pending is not None:
                encode_pending()  # the pass's ticks into the log, while the GCS answers what the pass sent
            if passed and spin_ns:
                until = mono() + spin_ns
                while not wait(0.0) and mono() < until:
                    pass
            now = mono()
            if timer.due(now):
                self._update_lockstep_load(now)
                self._once_a_second()
            if end_ns is not None and now >= end_ns:
                break
        self.lockstep_wall_s = (time.perf_counter_ns() - wall0) * 1e-9

    def _update_lockstep_load(self, now_ns: int) -> None:
        cpu = time.process_time_ns()
        t0, c0 = self._cpu_mark
        self._load = (cpu - c0) / max(1, now_ns - t0)
        self._cpu_mark = (now_ns, cpu)

    # --- exit -------------------------------------------------------------------------------

    def _report(self) -> None:
        out: dict = {
            "mode": "lockstep" if self.cfg.lockstep else "realtime",
            "vehicle_time_s": self.vehicle.t_ns * 1e-9,
            "errors_comm": self.errors_comm,
            "endpoint": self.endpoint.counters.as_dict(),
            "link": {**self.handler.counters.as_dict(), **self.service.link_summary()},
            "rejected_measurements": self.vehicle.rejected_measurements,
        }
        stats = getattr(self, "loop_stats", None)
        if stats is not None:
            summary = stats.summary()
            out["loop"] = summary.as_dict()
            log.info("loop: %s", summary.format())
        if self.cfg.lockstep:
            log.info("lockstep: %.3f s of vehicle time, %d ticks", self.vehicle.t_ns * 1e-9,
                     self.handler.counters.lockstep_ticks)
        if self.onboard is not None:
            out["onboard_log"] = {"path": str(self.onboard.path), **self.onboard.stats()}
        log.info("link: errors_comm %d; endpoint %s; handler %s", self.errors_comm,
                 self.endpoint.counters.as_dict(), self.handler.counters.as_dict())
        self.summary = out
        if self.cfg.stats_json is not None:
            try:
                Path(self.cfg.stats_json).write_text(json.dumps(out, indent=2))
            except OSError as exc:
                log.error("cannot write %s: %s", self.cfg.stats_json, exc.strerror)


def config_from_args(args: argparse.Namespace) -> ServerConfig:
    """ServerConfig from the parsed command line; ValueError/ParamError with the reason."""
    host, port = parse_host_port(args.listen)
    key = load_signing_key(args.signing_key) if args.signing_key else None
    params = params_from_args(args)
    compiled = compiled_from_args(args)
    env_spin_ns = spin_ns_from_env(os.environ)  # an entry point reads its own environment
    if args.spin_us is not None:
        spin_ns = int(max(0.0, args.spin_us) * 1000)
    else:
        spin_ns = DEFAULT_SPIN_NS if env_spin_ns is None else env_spin_ns
    return ServerConfig(
        host=host, port=port, lockstep=args.lockstep, signing_key=key,
        log_dir=None if args.no_log else Path(args.log_dir), log_rate_hz=args.log_rate,
        duration_s=max(0.0, args.duration), stats_json=Path(args.stats_json) if args.stats_json else None,
        spin_ns=spin_ns, timer_slack=not args.no_timer_slack,
        realtime=args.realtime, rt_priority=args.rt_priority, cpu=args.cpu,
        switch_interval_s=max(1e-6, args.switch_interval_us * 1e-6), params=params,
        metadata={"baselines": args.baselines, "signing": bool(key)}, compiled=compiled,
    )


def run_server(args: argparse.Namespace) -> int:
    """`sitl` with no sub-command: serve until SIGINT/SIGTERM (or --duration). Exit status."""
    try:
        cfg = config_from_args(args)
    except (ValueError, ParamError) as exc:
        log.error("%s", exc)
        return EXIT_USAGE
    try:
        server = Server(cfg)
    except EndpointError as exc:
        log.error("%s", exc)
        return EXIT_USAGE
    # the handlers go in before the address is told, so a stop asked as soon as it is known is
    # a clean stop; run() puts the previous ones back when it ends
    previous = server.install_signals() if cfg.install_signals else {}
    host, port = server.address
    sys.stdout.write(f"listening on {host}:{port}\n")
    sys.stdout.flush()
    log.info("vehicle %s, %s, serving MAVLink on udp %s:%d%s", server.vehicle.ctrl_name.upper(),
             "lockstep" if cfg.lockstep else "real time", host, port, ", signed" if cfg.signing_key else "")
    if server.service.link_on and server.service.link is not None:
        log.info("emulated radio link (docs/link.md): %s", server.service.link.cfg.describe())
    try:
        return server.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
