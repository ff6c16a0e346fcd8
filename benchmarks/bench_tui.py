"""Benchmark of the TUI: does rendering the plots delay the 200 Hz setpoint stream?

    .venv/bin/python benchmarks/bench_tui.py [--seconds 30] [--size 160x48] [--json OUT]
        [--child-only] [--repeat N] [--child-switch-ms MS|session] [--plot-fps HZ]

One real-time SITL (`python -m sitl`, its own process) and, between it and the GCS, a
relay process that takes the kernel's receive timestamp (SO_TIMESTAMPNS) of every
SET_ATTITUDE_TARGET: the setpoint inter-arrival times are measured at the SITL's side
of the link, unaffected by the GCS's own scheduling. Each phase flies the same scenario
(roll steps of +-5 deg every 2 s, `--seconds` long) in real time:

1. headless: `python -m gcs --connect ... fly --scenario F` (the headless command);
2. tui, engine child process: the TUI (App.run_test, headless Textual, `--size`, plots at
   12 Hz) in this process, the engine (gcs.session: link, streamer, recorder) in a child
   process (gcs.tui.engine.process.ProcessEngine, what `gcs` runs), the scenario started
   from the TUI, the engine's GIL switch interval 0.5 ms (`--child-switch-ms session`: the
   session's own 0.1 ms, what `gcs` and the headless phase run with);
3. tui, engine in-proc 0.5ms: the engine on threads of the TUI's process
   (gcs.tui.engine.local.LocalEngine), with the engine's GIL switch interval (0.5 ms);
4. tui, engine in-proc 5ms: the same with Python's default 5 ms switch interval.

Figures: setpoint rate, inter-arrival p50/p99/p99.9/max and p99 of |gap - 5 ms| (the
jitter), the TUI's plot frames per second (each plot's renders per second, the slowest
plot's) and build cost per frame, and the GCS process's CPU share. Targets: the TUI's
jitter p99 no worse than 1.2x the headless figure; plots >= 10 frames per second.

The jitter p99 of one 15-30 s run varies 2-3x from run to run on the 2-core VM (the
headless figure alone from ~0.1 to ~0.5 ms): `--repeat N` runs the phases N times, in
turn, and reports the medians; `--child-only` skips the in-process phases. The TUI phases
end at the flight's last setpoint (`flight_end_ns`), not at the manual stream's restart.
"""

from __future__ import annotations

import argparse
import asyncio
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
MSG_ID_SET_ATTITUDE_TARGET = 82
_TIMESPEC = struct.Struct("@qq")
PERIOD_MS = 5.0


# --- the relay (a child process) ---------------------------------------------------------------


def _msg_id(frame: bytes) -> int | None:
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | (frame[8] << 8) | (frame[9] << 16)
    return None


def run_relay(target: str, out_path: str) -> int:
    """Forward datagrams between the first client and `target`; log setpoint arrival times (ns, CLOCK_REALTIME)."""
    host, port = target.rsplit(":", 1)
    front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    front.bind(("127.0.0.1", 0))
    front.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    back.connect((host, int(port)))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    sys.stdout.write(f"relay on {front.getsockname()[1]}\n")
    sys.stdout.flush()
    client = None
    arrivals: list[int] = []
    while not stop.is_set():
        try:
            ready, _, _ = select.select([front, back], [], [], 0.1)
        except InterruptedError:
            continue
        for s in ready:
            if s is front:
                data, anc, _f, addr = front.recvmsg(4096, socket.CMSG_SPACE(_TIMESPEC.size))
                client = addr
                if _msg_id(data) == MSG_ID_SET_ATTITUDE_TARGET:
                    for level, kind, payload in anc:
                        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                            sec, nsec = _TIMESPEC.unpack(payload[:_TIMESPEC.size])
                            arrivals.append(sec * 1_000_000_000 + nsec)
                try:
                    back.send(data)
                except OSError:
                    pass
            else:
                try:
                    data = back.recv(4096)
                except OSError:
                    continue
                if client is not None:
                    front.sendto(data, client)
    Path(out_path).write_text(json.dumps({"arrivals_ns": arrivals}))
    return 0


class Relay:
    def __init__(self, sitl_port: int) -> None:
        self.out = Path(tempfile.mkstemp(prefix="relay-", suffix=".json")[1])
        self.proc = subprocess.Popen([sys.executable, __file__, "--relay-to", f"127.0.0.1:{sitl_port}",
                                      "--relay-out", str(self.out)], stdout=subprocess.PIPE, text=True)
        self.port = int(self.proc.stdout.readline().split()[-1])

    def finish(self) -> np.ndarray:
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(10)
        self.proc.stdout.close()
        data = json.loads(self.out.read_text())
        self.out.unlink()
        return np.asarray(data["arrivals_ns"], dtype=np.int64)


# --- figures -------------------------------------------------------------------------------------


def gap_figures(arrivals_ns: np.ndarray, t0_ns: int, t1_ns: int) -> dict:
    """Inter-arrival figures of the setpoints that arrived in [t0, t1] (ms)."""
    a = np.sort(arrivals_ns[(arrivals_ns >= t0_ns) & (arrivals_ns <= t1_ns)])
    if len(a) < 10:
        return {"setpoints": int(len(a))}
    gaps = np.diff(a) / 1e6
    dev = np.abs(gaps - PERIOD_MS)
    span = (a[-1] - a[0]) / 1e9
    p50, p99, p999 = np.percentile(gaps, (50, 99, 99.9))
    return {"setpoints": int(len(a)), "rate_hz": float((len(a) - 1) / span), "gap_p50_ms": float(p50),
            "gap_p99_ms": float(p99), "gap_p999_ms": float(p999), "gap_max_ms": float(gaps.max()),
            "jitter_p99_ms": float(np.percentile(dev, 99)), "jitter_p999_ms": float(np.percentile(dev, 99.9)),
            "jitter_rms_ms": float(np.sqrt(np.mean((gaps - PERIOD_MS) ** 2))),
            "late_1ms": int(np.sum(gaps > PERIOD_MS + 1.0)),
            "slow_gaps": [(round(float((a[i + 1] - a[0]) / 1e9), 3), round(float(g), 3))
                          for i, g in enumerate(gaps) if abs(g - PERIOD_MS) > 0.5]}


def bench_scenario(seconds: float) -> str:
    segs = []
    t, sign = 0.5, 1
    while t < seconds - 0.5:
        segs.append(f'[[setpoint]]\naxis = "roll"\nkind = "step"\nstart_s = {t:g}\nend_s = {min(t + 2.0, seconds):g}\n'
                    f"value_deg = {5.0 * sign:g}\n")
        t += 2.0
        sign = -sign
    return f'name = "bench-tui"\ntitle = "TUI benchmark: roll steps"\nduration_s = {seconds:g}\n' + "\n".join(segs)


# --- phases ---------------------------------------------------------------------------------------


def phase_headless(sitl_port: int, scenario: Path, seconds: float, log_dir: Path) -> dict:
    relay = Relay(sitl_port)
    cmd = [sys.executable, "-m", "gcs", "--connect", f"udpout:127.0.0.1:{relay.port}", "fly", "--scenario",
           str(scenario), "--no-progress", "--log-dir", str(log_dir)]
    cpu0 = os.times()
    t0 = time.time_ns()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=seconds + 60,
                          env=dict(os.environ, PYTHONPATH=str(REPO)))
    t1 = time.time_ns()
    cpu1 = os.times()
    arrivals = relay.finish()
    if proc.returncode != 0:
        raise RuntimeError(f"gcs fly failed ({proc.returncode}): {proc.stderr[-2000:]}")
    child_cpu = (cpu1.children_user + cpu1.children_system) - (cpu0.children_user + cpu0.children_system)
    # the flight: from the first setpoint to the last (the scenario plus a 0.1 s pre-arm stream)
    out = gap_figures(arrivals, t0, t1)
    out["cpu_share"] = child_cpu / ((t1 - t0) / 1e9)
    out["label"] = "headless gcs fly"
    return out


#: phase_tui's switch_s for the session's default switch interval
SESSION_DEFAULT = object()


def phase_tui(sitl_port: int, scenario: Path, seconds: float, size: tuple[int, int], switch_s,
              label: str, child: bool = False, plot_fps: float = 12.0) -> dict:
    from gcs.tui.app import GroundStationApp
    from gcs.tui.engine.local import LocalEngine
    from gcs.tui.engine.process import ProcessEngine

    relay = Relay(sitl_port)
    # switch_s: the engine's GIL switch interval (None: Python's 5 ms); SESSION_DEFAULT: the
    # session's own (SessionConfig, 0.1 ms), what `gcs` and `gcs fly` run with
    kw = dict(connection=f"udpout:127.0.0.1:{relay.port}", lockstep=False,
              session_config={} if switch_s is SESSION_DEFAULT else {"gil_switch_interval_s": switch_s})
    eng = ProcessEngine(**kw) if child else LocalEngine(**kw)
    app = GroundStationApp(eng, auto_compare=False, log_clock=True, plot_fps=plot_fps)
    result: dict = {"label": label}

    async def run() -> None:
        async with app.run_test(size=size) as pilot:
            t_wait = time.monotonic()
            while not (eng.wait_ready(0) and app.status.link == "ok"):
                if time.monotonic() - t_wait > 20:
                    raise RuntimeError("the TUI found no vehicle")
                await pilot.pause(0.1)
            if switch_s is None and not child:
                sys.setswitchinterval(0.005)  # Python's default, whatever the engine set
            await pilot.pause(0.5)
            plots = app.screen.plots
            n_before = len(app.results)
            cpu0 = time.process_time()
            t0 = time.time_ns()
            eng.run_scenario(str(scenario))
            fps_samples: list[float] = []
            cost_samples: list[float] = []
            r0 = [p.renders for p in plots.plots()]
            m0 = time.monotonic()
            last_probe = 0.0
            while len(app.results) == n_before:
                await pilot.pause(0.02)
                if time.monotonic() - last_probe < 0.5:
                    continue
                last_probe = time.monotonic()
                if time.monotonic() - m0 > 3.0:
                    fps_samples.append(plots.fps_measured(2.0))
                    cost_samples.append(plots.render_cost_ms())
                if time.monotonic() - m0 > seconds + 30:
                    raise RuntimeError("the scenario did not end")
            # the flight's stream ends at disarm, before the result arrives; then the manual stream
            # restarts: stop the window 30 ms before the result so that restart is not counted
            t1 = time.time_ns() - 30_000_000
            cpu1 = time.process_time()
            wall = (t1 - t0) / 1e9
            renders = [p.renders - r for p, r in zip(plots.plots(), r0)]
            result.update(t0=t0, t1=t1, cpu_share=(cpu1 - cpu0) / wall, plots=len(renders),
                          fps_mean=min(renders) / (time.monotonic() - m0),
                          fps_p10=float(np.percentile(fps_samples, 10)) if fps_samples else None,
                          frame_build_ms=float(np.mean(cost_samples)) if cost_samples else None,
                          layout=plots.layout_mode, ok=app.results[-1].ok)

    try:
        asyncio.run(run())
    finally:
        sys.setswitchinterval(0.005)
    arrivals = relay.finish()
    t0, t1 = result.get("t0", 0), result.get("t1", 2**62)
    result["t1"] = t1 = flight_end_ns(arrivals, t0, t1)
    result.update(gap_figures(arrivals, t0, t1))
    return result


def flight_end_ns(arrivals_ns: np.ndarray, t0_ns: int, t1_ns: int, tail_s: float = 1.0) -> int:
    """The end of the flight's stream within [t0, t1]: the last setpoint before the hand-over
    gap to the manual stream (the player's stream ends at disarm, the manual one restarts
    25-50 ms later, before the result reaches the UI), if there is such a gap (> 3 periods) in
    the window's last `tail_s`; else t1. The headless phase ends with its process: no hand-over."""
    a = np.sort(arrivals_ns[(arrivals_ns >= t0_ns) & (arrivals_ns <= t1_ns)])
    if len(a) < 10:
        return t1_ns
    gaps = np.diff(a)
    late = np.nonzero((gaps > 3 * PERIOD_MS * 1e6) & (a[1:] >= a[-1] - tail_s * 1e9))[0]
    return int(a[late[-1]]) if len(late) else t1_ns


# --- main ----------------------------------------------------------------------------------------


def _fmt(v, f=".3f") -> str:
    return "n/a" if v is None else format(v, f)


def report(rows: list[dict]) -> str:
    lines = [f"{'phase':<30}{'rate Hz':>9}{'gap p50':>9}{'p99':>8}{'p99.9':>8}{'max':>8}{'jit p99':>9}"
             f"{'jit rms':>9}{'>6ms':>6}{'fps':>7}{'build ms':>10}{'cpu':>6}"]
    for r in rows:
        lines.append(f"{r['label']:<30}{_fmt(r.get('rate_hz'), '.1f'):>9}{_fmt(r.get('gap_p50_ms')):>9}"
                     f"{_fmt(r.get('gap_p99_ms')):>8}{_fmt(r.get('gap_p999_ms')):>8}"
                     f"{_fmt(r.get('gap_max_ms'), '.2f'):>8}"
                     f"{_fmt(r.get('jitter_p99_ms')):>9}{_fmt(r.get('jitter_rms_ms')):>9}{r.get('late_1ms', 0):>6}"
                     f"{_fmt(r.get('fps_mean'), '.1f'):>7}{_fmt(r.get('frame_build_ms'), '.1f'):>10}"
                     f"{_fmt(r.get('cpu_share'), '.0%'):>6}")
    base = None
    for r in rows:
        if r["label"].startswith("headless"):
            base = r.get("jitter_p99_ms")  # each TUI phase against the headless run before it
            continue
        j = r.get("jitter_p99_ms")
        if base and j is not None:
            ratio = j / base
            lines.append(f"{r['label']}: jitter p99 {ratio:.2f}x the headless figure "
                         f"({'OK' if ratio <= 1.2 else 'ABOVE'} the 1.2x target); plots "
                         f"{_fmt(r.get('fps_mean'), '.1f')} frames/s "
                         f"({'OK' if (r.get('fps_mean') or 0) >= 10 else 'BELOW'}"
                         f" the 10/s target), {r.get('plots')} plots in the {r.get('layout')} layout")
    return "\n".join(lines)


def median_report(rows: list[dict]) -> str:
    """Medians per phase over the repeated runs (labels without their ' #i')."""
    phases: dict[str, list[dict]] = {}
    for r in rows:
        phases.setdefault(r["label"].rsplit(" #", 1)[0], []).append(r)

    def med(rs, key):
        v = [r[key] for r in rs if r.get(key) is not None]
        return float(np.median(v)) if v else None

    lines = [f"{'median over runs':<30}{'runs':>5}{'jit p99':>9}{'(min-max)':>16}{'gap p99':>9}{'fps':>7}"
             f"{'build ms':>10}{'cpu':>6}"]
    base = None
    for label, rs in phases.items():
        j = [r.get("jitter_p99_ms") for r in rs if r.get("jitter_p99_ms") is not None]
        lines.append(f"{label:<30}{len(rs):>5}{_fmt(med(rs, 'jitter_p99_ms')):>9}"
                     f"{(f'({min(j):.3f}-{max(j):.3f})' if j else ''):>16}{_fmt(med(rs, 'gap_p99_ms')):>9}"
                     f"{_fmt(med(rs, 'fps_mean'), '.1f'):>7}{_fmt(med(rs, 'frame_build_ms'), '.1f'):>10}"
                     f"{_fmt(med(rs, 'cpu_share'), '.0%'):>6}")
        if base is None:
            base = med(rs, "jitter_p99_ms")
        elif base:
            lines.append(f"  {label}: median jitter p99 {med(rs, 'jitter_p99_ms') / base:.2f}x the headless median")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=30.0, help="length of each phase's flight (default 30)")
    p.add_argument("--size", default="160x48", help="the TUI's terminal size (default 160x48: six plots)")
    p.add_argument("--skip-gil5ms", action="store_true", help="skip the phase with the 5 ms switch interval")
    p.add_argument("--child-only", action="store_true",
                   help="only the headless and the engine-child phases (what `gcs` runs); skip the in-proc ones")
    p.add_argument("--repeat", type=int, default=1,
                   help="run the phases this many times (alternating) and report the medians too (the jitter of one "
                        "run varies by 2-3x from run to run on this VM)")
    p.add_argument("--child-switch-ms", default="0.5",
                   help="the engine child's GIL switch interval, ms, or 'session' for the session's own (0.1 ms: "
                        "what `gcs` and the headless phase run with); default 0.5")
    p.add_argument("--plot-fps", type=float, default=12.0, help="the TUI's plot redraw rate (default 12)")
    p.add_argument("--json", default=None, help="write the figures to this file")
    p.add_argument("--relay-to", default=None, help=argparse.SUPPRESS)
    p.add_argument("--relay-out", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.relay_to:
        return run_relay(args.relay_to, args.relay_out)
    w, h = (int(x) for x in args.size.lower().split("x"))
    from gcs.tui.testing import start_sitl

    work = Path(tempfile.mkdtemp(prefix="bench-tui-"))
    scenario = work / "bench-tui.toml"
    scenario.write_text(bench_scenario(args.seconds))
    sitl = start_sitl(lockstep=False)
    rows = []
    try:
        print(f"SITL real time on port {sitl.address[1]}; {args.seconds:g} s per phase; TUI {w}x{h}", flush=True)
        for rep in range(args.repeat):
            tag = f" #{rep + 1}" if args.repeat > 1 else ""
            if rep:
                time.sleep(6.0)
            base = phase_headless(sitl.address[1], scenario, args.seconds, work)
            base["label"] += tag
            rows.append(base)
            print(report(rows), flush=True)
            time.sleep(6.0)  # the previous GCS peer's heartbeat failsafe and peer timeout
            child_switch = (SESSION_DEFAULT if args.child_switch_ms == "session"
                            else float(args.child_switch_ms) / 1e3)
            rows.append(phase_tui(sitl.address[1], scenario, args.seconds, (w, h), child_switch,
                                  "tui, engine child process" + tag, child=True, plot_fps=args.plot_fps))
            print(report(rows), flush=True)
            if not args.child_only:
                time.sleep(6.0)
                rows.append(phase_tui(sitl.address[1], scenario, args.seconds, (w, h), 0.0005,
                                      "tui, engine in-proc 0.5ms" + tag, plot_fps=args.plot_fps))
                print(report(rows), flush=True)
            if not args.skip_gil5ms and not args.child_only:
                time.sleep(6.0)
                rows.append(phase_tui(sitl.address[1], scenario, args.seconds, (w, h), None,
                                      "tui, engine in-proc 5ms" + tag, plot_fps=args.plot_fps))
    finally:
        sitl.stop()
    text = report(rows) if args.repeat == 1 else report(rows) + "\n\n" + median_report(rows)
    print("\n" + text)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
