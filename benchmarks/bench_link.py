"""Benchmark of the live link: the GCS engine against the real-time SITL, everything running.

    .venv/bin/python benchmarks/bench_link.py [--seconds 30] [--baseline-seconds 10] [--json OUT]

Processes: the SITL (real time, its onboard log on), a relay between the GCS and the SITL,
and this process (the GCS engine: link, 200 Hz streamer, recorder). The relay forwards
every datagram both ways and takes the kernel's receive timestamp (SO_TIMESTAMPNS) of
each SET_ATTITUDE_TARGET, so setpoint rate and inter-arrival jitter are measured at the
SITL's side of the link, unaffected by any process's scheduling. The vehicle is armed
and flies a level reference while the figures are taken.

Figures: setpoint rate and inter-arrival p50/p99/p99.9/max (relay), the streamer's own
send periods, the telemetry (ATTITUDE) period at the GCS, the TIMESYNC round trip
p50/p99 (GCS -> relay -> SITL and back; the SITL answers at its next 1 ms tick), and the
recorder's overhead: its writer thread's CPU share and cost per message, the cost of a
record() call on the link's threads, and the stream's jitter without the recorder
(a second, shorter phase). Targets: 200 Hz +- 0.5 %, inter-arrival p99 within 0.5 ms of
5 ms, telemetry p99 within 2 ms of 66 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
SCM_TIMESTAMPNS = SO_TIMESTAMPNS
MSG_ID_SET_ATTITUDE_TARGET = 82
_TIMESPEC = struct.Struct("@qq")


# --- the relay (a child process) ---------------------------------------------------------


def _msg_id(frame: bytes) -> int | None:
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    if len(frame) >= 6 and frame[0] == 0xFE:
        return frame[5]
    return None


def run_relay(target: str, out_path: str) -> int:
    """Forward datagrams between the first client and `target`; log SET_ATTITUDE_TARGET arrival times."""
    host, port = target.rsplit(":", 1)
    dest = (host, int(port))
    front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    front.bind(("127.0.0.1", 0))
    front.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    back.connect(dest)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    sys.stdout.write(f"relay on {front.getsockname()[1]}\n")
    sys.stdout.flush()
    client = None
    arrivals: list[int] = []
    forwarded = [0, 0]
    while not stop.is_set():
        try:
            ready, _, _ = select.select([front, back], [], [], 0.1)
        except InterruptedError:
            continue
        for s in ready:
            if s is front:
                data, anc, _flags, addr = front.recvmsg(4096, socket.CMSG_SPACE(_TIMESPEC.size))
                client = addr
                for level, kind, payload in anc:
                    if level == socket.SOL_SOCKET and kind == SCM_TIMESTAMPNS and _msg_id(data) == \
                            MSG_ID_SET_ATTITUDE_TARGET:
                        sec, nsec = _TIMESPEC.unpack(payload[:_TIMESPEC.size])
                        arrivals.append(sec * 1_000_000_000 + nsec)
                try:
                    back.send(data)
                    forwarded[0] += 1
                except OSError:
                    pass
            else:
                try:
                    data = back.recv(4096)
                except OSError:
                    continue
                if client is not None:
                    front.sendto(data, client)
                    forwarded[1] += 1
    Path(out_path).write_text(json.dumps({"arrivals_ns": arrivals, "to_sitl": forwarded[0],
                                          "to_gcs": forwarded[1]}))
    return 0


# --- the benchmark ------------------------------------------------------------------------


def _pct(values, qs=(50, 99, 99.9)) -> list[float]:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return [float("nan")] * len(qs)
    return [float(x) for x in np.percentile(a, qs)]


class TimedRecorder:
    """Wraps the recorder to time the callers' record() (what the link's threads pay)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.costs_ns: list[int] = []

    def record(self, direction, msg, log_time_ns=None):
        t0 = time.perf_counter_ns()
        self.inner.record(direction, msg, log_time_ns)
        self.costs_ns.append(time.perf_counter_ns() - t0)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def _cpu_times() -> tuple[int, int] | None:
    """(busy, total) jiffies of all CPUs (Linux /proc/stat), to tell how loaded the machine was."""
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return sum(fields) - idle, sum(fields)


def _thread_cpu_s(thread: threading.Thread | None) -> float | None:
    if thread is None or thread.ident is None or not hasattr(time, "pthread_getcpuclockid"):
        return None
    try:
        return time.clock_gettime(time.pthread_getcpuclockid(thread.ident))
    except OSError:
        return None


def _phase(sitl_addr: tuple[str, int], seconds: float, record_dir: Path | None, label: str,
           switch_interval_s: float | None, fifo: int | None) -> dict:
    from gcs.engine.session import GcsSession, SessionConfig

    relay_out = Path(tempfile.mkstemp(prefix="relay-", suffix=".json")[1])
    relay = subprocess.Popen([sys.executable, __file__, "--relay-to", f"{sitl_addr[0]}:{sitl_addr[1]}",
                              "--relay-out", str(relay_out)], stdout=subprocess.PIPE, text=True)
    line = relay.stdout.readline()
    port = int(line.split()[-1])
    from runtime.realtime_policy import RealtimePolicy

    cfg = SessionConfig(connection=f"udpout:127.0.0.1:{port}", timesync_period_s=0.1,
                        realtime=RealtimePolicy(switch_interval_s=switch_interval_s, streamer_fifo_priority=fifo))
    session = GcsSession(cfg)
    att_ns: list[int] = []
    session.link.add_message_listener(
        lambda msg, wall: att_ns.append(time.monotonic_ns()) if msg.get_type() == "ATTITUDE" else None)
    session.start()
    timed = None
    rec_thread = None
    try:
        if record_dir is not None:
            rec = session.start_recording(record_dir / f"bench-{label}.mcap", {"scenario": "bench"})
            timed = TimedRecorder(rec)
            session.link.set_recorder(timed)
            rec_thread = getattr(rec, "_thread", None)
        if not session.wait_vehicle(10.0):
            raise RuntimeError("no vehicle")
        session.fetch_params()
        session.start_manual(0.0, 0.0, 0.0)
        time.sleep(0.2)
        res = session.arm(True).result(5.0)
        if not res.accepted:
            raise RuntimeError(f"arming: {res.describe()}")
        att_ns.clear()
        cpu0 = _thread_cpu_s(rec_thread)
        proc0 = time.process_time()
        sys0 = _cpu_times()
        n_rec0 = session.recorder.stats()["messages"] if session.recorder is not None else 0
        sent0 = session.streamer.stats().sent
        t0 = time.monotonic()
        time.sleep(seconds)
        elapsed = time.monotonic() - t0
        cpu1 = _thread_cpu_s(rec_thread)
        proc1 = time.process_time()
        sys1 = _cpu_times()
        sent1 = session.streamer.stats().sent
        st = session.streamer.stats()
        periods = session.streamer._periods_ms()  # the last 2000 send intervals
        rtts = session.link.rtt_samples_ms()
        health = session.link.health()
        session.arm(False).result(5.0)
        session.stop_streaming()
        rec_stats = session.stop_recording()
    finally:
        session.close()
        relay.send_signal(signal.SIGTERM)
        relay.wait(10)
    data = json.loads(relay_out.read_text())
    relay_out.unlink()
    arr = np.asarray(data["arrivals_ns"], dtype=np.int64)
    # keep the arrivals of the measured window only (the last `seconds` of the stream)
    n_window = sent1 - sent0
    arr = arr[-(n_window + 1):] if n_window + 1 <= len(arr) else arr
    inter_ms = np.diff(arr) / 1e6
    att_ms = np.diff(np.asarray(att_ns, dtype=np.int64)) / 1e6
    out = {
        "label": label,
        "seconds": elapsed,
        "setpoints_arrived": int(len(arr)),
        "setpoint_rate_hz": float((len(arr) - 1) / ((arr[-1] - arr[0]) / 1e9)) if len(arr) > 1 else float("nan"),
        "inter_arrival_ms": dict(zip(("p50", "p99", "p99.9"), _pct(inter_ms))) | {
            "max": float(inter_ms.max()) if inter_ms.size else float("nan"),
            "min": float(inter_ms.min()) if inter_ms.size else float("nan")},
        "send_period_ms": dict(zip(("p50", "p99", "p99.9"), _pct(periods))) | {
            "max": float(max(periods)) if periods else float("nan")},
        "streamer_skipped": st.skipped,
        "timer_slack_1ns": st.timer_slack_set,
        "streamer_fifo": st.fifo,
        "telemetry_period_ms": dict(zip(("p50", "p99", "p99.9"), _pct(att_ms))) | {
            "max": float(att_ms.max()) if att_ms.size else float("nan"), "samples": int(att_ms.size)},
        "timesync_rtt_ms": dict(zip(("p50", "p99"), _pct(rtts, (50, 99)))) | {"samples": len(rtts)},
        "rx_loss_pct": health.rx_loss_pct,
        "gcs_process_cpu_pct": 100.0 * (proc1 - proc0) / elapsed,
        "machine_busy_pct": (100.0 * (sys1[0] - sys0[0]) / max(1, sys1[1] - sys0[1])
                             if sys0 is not None and sys1 is not None else None),
        "cpus": os.cpu_count(),
    }
    if timed is not None:
        msgs = (rec_stats or {}).get("messages", 0) - n_rec0
        costs = np.asarray(timed.costs_ns, dtype=float) / 1e3
        out["recorder"] = {
            "messages_per_s": msgs / elapsed,
            "writer_cpu_pct": None if cpu0 is None or cpu1 is None else 100.0 * (cpu1 - cpu0) / elapsed,
            "writer_us_per_message": None if cpu0 is None or not msgs else 1e6 * (cpu1 - cpu0) / msgs,
            "record_call_us": dict(zip(("p50", "p99", "p99.9"), _pct(costs))),
            "dropped": (rec_stats or {}).get("dropped"),
            "bytes_per_s": (rec_stats or {}).get("bytes", 0) / elapsed,
        }
    return out


def _check(name: str, ok: bool, text: str) -> str:
    return f"  [{'PASS' if ok else 'FAIL'}] {name}: {text}"


def report(main: dict, base: dict | None, sitl_stats: dict | None) -> str:
    ia, tp, rtt, sp = main["inter_arrival_ms"], main["telemetry_period_ms"], main["timesync_rtt_ms"], \
        main["send_period_ms"]
    realtime = " (--realtime)" if main.get("sitl_realtime") else ""
    lines = [f"bench_link: {main['seconds']:.1f} s real time, SITL armed{realtime}, recorder on; "
             "processes: SITL, relay, GCS",
             f"  setpoints at the SITL side: {main['setpoints_arrived']} arrived, {main['setpoint_rate_hz']:.3f} Hz",
             f"  inter-arrival: p50 {ia['p50']:.3f} ms, p99 {ia['p99']:.3f} ms, p99.9 {ia['p99.9']:.3f} ms, "
             f"min {ia['min']:.3f}, max {ia['max']:.3f} ms",
             f"  streamer send period: p50 {sp['p50']:.3f} ms, p99 {sp['p99']:.3f} ms, max {sp['max']:.3f} ms; "
             f"skipped deadlines {main['streamer_skipped']}; timer slack 1 ns: {main['timer_slack_1ns']}; "
             f"SCHED_FIFO: {main['streamer_fifo']}; GIL switch interval {main.get('switch_interval_us')} us",
             f"  telemetry (ATTITUDE) period at the GCS: p50 {tp['p50']:.3f} ms, p99 {tp['p99']:.3f} ms, "
             f"max {tp['max']:.3f} ms ({tp['samples']} intervals)",
             f"  TIMESYNC round trip (via the relay): p50 {rtt['p50']:.3f} ms, p99 {rtt['p99']:.3f} ms "
             f"({rtt['samples']} samples)",
             f"  GCS process CPU: {main['gcs_process_cpu_pct']:.1f} % of one core; "
             f"rx loss {main['rx_loss_pct']:.3f} %; "
             f"machine busy {main['machine_busy_pct']:.0f} % of {main['cpus']} CPUs (all processes)"]
    rec = main.get("recorder")
    if rec:
        w = rec["writer_cpu_pct"]
        lines.append(f"  recorder: {rec['messages_per_s']:.0f} messages/s, {rec['bytes_per_s'] / 1e3:.1f} kB/s; "
                     f"writer thread {w:.2f} % CPU, {rec['writer_us_per_message']:.1f} us/message; record() call "
                     f"p50 {rec['record_call_us']['p50']:.2f} us, p99 {rec['record_call_us']['p99']:.2f} us; "
                     f"dropped {rec['dropped']}")
    if base:
        bia = base["inter_arrival_ms"]
        lines.append(f"  without the recorder ({base['seconds']:.1f} s): {base['setpoint_rate_hz']:.3f} Hz, "
                     f"inter-arrival p99 {bia['p99']:.3f} ms, p99.9 {bia['p99.9']:.3f} ms, max {bia['max']:.3f} ms; "
                     f"GCS CPU {base['gcs_process_cpu_pct']:.1f} %; machine busy {base['machine_busy_pct']:.0f} %")
    if sitl_stats and "loop" in sitl_stats:
        loop = sitl_stats["loop"]
        keys = [k for k in ("period_err_p50_us", "period_err_p99_us", "period_err_p999_us", "period_err_max_us",
                            "late_ticks", "ticks") if k in loop]
        lines.append("  SITL loop: " + ", ".join(f"{k} {loop[k]:.1f}" if isinstance(loop[k], float) else
                                                 f"{k} {loop[k]}" for k in keys))
    lines.append("targets:")
    lines.append(_check("setpoint rate 200 Hz +- 0.5 %", abs(main["setpoint_rate_hz"] - 200.0) <= 1.0,
                        f"{main['setpoint_rate_hz']:.3f} Hz"))
    lines.append(_check("inter-arrival p99 within 0.5 ms of 5 ms", abs(ia["p99"] - 5.0) <= 0.5,
                        f"{ia['p99']:.3f} ms"))
    lines.append(_check("telemetry p99 within 2 ms of 66 ms", abs(tp["p99"] - 66.0) <= 2.0, f"{tp['p99']:.3f} ms"))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=30.0, help="measured time with the recorder on (default 30)")
    p.add_argument("--baseline-seconds", type=float, default=None,
                   help="measured time without the recorder (default a third of --seconds; 0 = skip)")
    p.add_argument("--json", default=None, help="write the figures to this file as JSON")
    p.add_argument("--switch-interval-us", type=float, default=None,
                   help="the GCS's GIL switch interval (default: the session's, 100 us)")
    p.add_argument("--fifo", type=int, default=None, metavar="PRIO",
                   help="SCHED_FIFO priority of the streamer's thread (default: the session's, 10; 0 = off)")
    p.add_argument("--sitl-realtime", action="store_true",
                   help="run the SITL with --realtime (SCHED_FIFO and pinning for its 1 kHz loop)")
    p.add_argument("--relay-to", default=None, help=argparse.SUPPRESS)
    p.add_argument("--relay-out", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.relay_to:
        return run_relay(args.relay_to, args.relay_out)

    from gcs.embedded import EmbeddedSitl

    base_s = args.seconds / 3 if args.baseline_seconds is None else args.baseline_seconds
    with tempfile.TemporaryDirectory(prefix="bench-link-") as tmp:
        tmpd = Path(tmp)
        stats_json = tmpd / "sitl-stats.json"
        extra = ["--stats-json", str(stats_json)] + (["--realtime"] if args.sitl_realtime else [])
        sitl = EmbeddedSitl(log_dir=tmpd, extra_args=extra)
        with sitl:
            from runtime.realtime_policy import RealtimePolicy

            gcs_policy = RealtimePolicy.ground_station()  # what `gcs fly` runs with
            sw = gcs_policy.switch_interval_s if args.switch_interval_us is None \
                else args.switch_interval_us * 1e-6
            fifo = gcs_policy.streamer_fifo_priority if args.fifo is None else (args.fifo or None)
            main_fig = _phase(sitl.address, args.seconds, tmpd, "recorder", sw, fifo)
            base_fig = _phase(sitl.address, base_s, None, "no-recorder", sw, fifo) if base_s > 0 else None
            main_fig["switch_interval_us"] = round(sw * 1e6, 3) if sw else None
            main_fig["fifo"] = fifo
            main_fig["sitl_realtime"] = args.sitl_realtime
        sitl_stats = json.loads(stats_json.read_text()) if stats_json.exists() else None
    text = report(main_fig, base_fig, sitl_stats)
    sys.stdout.write(text + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps({"recorder": main_fig, "no_recorder": base_fig, "sitl": sitl_stats},
                                              indent=2, default=str))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
