"""Benchmark of the TUI: does rendering the plots delay the 200 Hz setpoint stream?

    .venv/bin/python benchmarks/bench_tui.py [--seconds 30] [--size 160x48] [--json OUT]
        [--repeat N] [--variants child,child-nonice,headless-busy,...] [--child-only]
        [--child-switch-ms MS|session] [--plot-fps HZ]

One real-time SITL (`python -m sitl`, its own process) and, between it and the GCS, a
relay process that takes the kernel's receive timestamp (SO_TIMESTAMPNS) of every
SET_ATTITUDE_TARGET: the setpoint inter-arrival times are measured at the SITL's side
of the link, unaffected by the GCS's own scheduling. Each phase flies the same scenario
(roll steps of +-5 deg every 2 s, `--seconds` long) in real time:

- headless: `python -m gcs --connect ... fly --scenario F` (the headless command, recording on);
- a TUI variant (`--variants`, comma-separated): the TUI (App.run_test, headless Textual,
  `--size`, plots at `--plot-fps`) in this process, the scenario started from the TUI:
  - `child`: what `gcs` runs: the engine (gcs.engine.session: link, streamer, recorder) in a child
    process (gcs.engine.process.ProcessEngine) at nice -10 and, once it streams, every
    thread of it SCHED_FIFO 5 (runtime.priority; where refused, this process's threads
    go +10 nicer instead), the session's GIL switch interval (0.1 ms) unless
    `--child-switch-ms`;
  - `child-nofifo`: the same at nice -10 only (ProcessEngine(engine_fifo=None));
    `child-nonice`: the priorities left alone (engine_nice=None, ui_nice=0, engine_fifo=None:
    before issue 13); `child-uinice`: the engine's left alone, the UI's niced +10 (what `gcs`
    does where the engine's may not be raised, without the FIFO);
  - `headless-busy`: a diagnosis: `gcs fly` beside a plain CPU load like the TUI's own
    (`--burn-duty` of a core, nice 0, in its own process: no GIL, no messages);
  - `inproc`: the engine on threads of the TUI's process (gcs.engine.local.LocalEngine),
    GIL switch interval 0.5 ms; `inproc5`: the same with Python's default 5 ms.

Figures: setpoint rate, inter-arrival p50/p99/p99.9/max and p99 of |gap - 5 ms| (the
jitter), the TUI's plot frames per second (the slowest plot's renders per second) and
build cost per frame, the CPU share of the GCS process (the TUI's, or `gcs fly`) and of the
engine child (`eng`), the 1-minute load average at the phase's start. Targets: the TUI's
jitter p99 no worse than 1.2x the headless figure; plots >= 10 frames per second.

The jitter p99 of one 15-30 s run varies 2-3x from run to run on the 2-core VM (the
headless figure alone from ~0.2 to ~2.6 ms, other work on the machine decides):
`--repeat N` runs N rounds, each round every phase once, in turn, the order reversed
every other round (headless, A, B | B, A, headless | ...), so a drift in the machine's
load falls on both sides. Each TUI phase's ratio is taken against the headless run of its
own round; the summary gives, per variant, the median of those ratios and their spread
(min-max), and the ratio of the medians. `--child-only` = `--variants child`. The TUI
phases end at the flight's last setpoint (`flight_end_ns`), not at the manual stream's
restart.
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


def _proc_cpu_s(pid: int | None) -> float | None:
    """User + system CPU seconds of process `pid` (Linux /proc), None if unknown."""
    if pid is None:
        return None
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_burner(duty: float, period_s: float = 1 / 12) -> int:
    """A CPU load like the UI's: busy `duty` of every `period_s` (pure Python), until SIGTERM."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    x = 0
    while not stop.is_set():
        t_end = time.perf_counter() + duty * period_s
        while time.perf_counter() < t_end:
            x = (x * 31 + 7) % 1_000_003
        stop.wait(max(0.0, (1 - duty) * period_s))
    return 0


def phase_headless_busy(sitl_port: int, scenario: Path, seconds: float, log_dir: Path, duty: float) -> dict:
    """The headless phase with a CPU load like the TUI's (`duty` of a core, nice 0) beside it."""
    burner = subprocess.Popen([sys.executable, __file__, "--burn", str(duty)])
    try:
        row = phase_headless(sitl_port, scenario, seconds, log_dir)
    finally:
        burner.send_signal(signal.SIGTERM)
        burner.wait(10)
    row["label"] = f"headless + {duty:.0%} CPU load"
    return row


#: phase_tui's switch_s for the session's default switch interval
SESSION_DEFAULT = object()


def phase_tui(sitl_port: int, scenario: Path, seconds: float, size: tuple[int, int], switch_s,
              label: str, child: bool = False, plot_fps: float = 12.0, priority: dict | None = None) -> dict:
    from gcs.engine.local import LocalEngine
    from gcs.engine.process import ProcessEngine
    from gcs.tui.app import GroundStationApp

    relay = Relay(sitl_port)
    from runtime.priority import ENGINE_THREAD_FIFO
    from runtime.realtime_policy import ENGINE_STREAMER_FIFO, RealtimePolicy

    # switch_s: the engine's GIL switch interval (None: Python's 5 ms); SESSION_DEFAULT: the
    # ground station's policy (RealtimePolicy.ground_station, 0.1 ms), what `gcs` and `gcs fly` run with
    kw: dict = dict(connection=f"udpout:127.0.0.1:{relay.port}", lockstep=False)
    if switch_s is not SESSION_DEFAULT:  # the child's threads as ProcessEngine's engine_fifo says, never the UI's
        fifo = (priority or {}).get("engine_fifo", ENGINE_THREAD_FIFO) if child else None
        kw["session_config"] = {"realtime": RealtimePolicy(switch_interval_s=switch_s, thread_fifo_priority=fifo,
                                                           streamer_fifo_priority=ENGINE_STREAMER_FIFO)}
    elif not child:  # what `gcs` runs with its engine in-process (the child has its own)
        kw["realtime"] = RealtimePolicy.ground_station(None)
    if child:
        eng = ProcessEngine(**(priority or {}), **kw)
    else:
        eng = LocalEngine(**kw)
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
            eng_cpu0 = _proc_cpu_s(getattr(eng, "pid", None))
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
            eng_cpu1 = _proc_cpu_s(getattr(eng, "pid", None))
            wall = (t1 - t0) / 1e9
            renders = [p.renders - r for p, r in zip(plots.plots(), r0)]
            result.update(t0=t0, t1=t1, cpu_share=(cpu1 - cpu0) / wall, plots=len(renders),
                          engine_cpu_share=(eng_cpu1 - eng_cpu0) / wall if eng_cpu0 is not None
                          and eng_cpu1 is not None else None,
                          fps_mean=min(renders) / (time.monotonic() - m0),
                          fps_p10=float(np.percentile(fps_samples, 10)) if fps_samples else None,
                          frame_build_ms=float(np.mean(cost_samples)) if cost_samples else None,
                          layout=plots.layout_mode, ok=app.results[-1].ok,
                          engine_nice=(eng.priority.nice if isinstance(eng, ProcessEngine) and eng.priority
                                       and eng.priority.applied else None),
                          ui_nice=eng.renice.asked if isinstance(eng, ProcessEngine) and eng.renice.applied else 0)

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
             f"{'jit rms':>9}{'>6ms':>6}{'fps':>7}{'build ms':>10}{'cpu':>6}{'eng':>6}{'load':>6}"]
    for r in rows:
        lines.append(f"{r['label']:<30}{_fmt(r.get('rate_hz'), '.1f'):>9}{_fmt(r.get('gap_p50_ms')):>9}"
                     f"{_fmt(r.get('gap_p99_ms')):>8}{_fmt(r.get('gap_p999_ms')):>8}"
                     f"{_fmt(r.get('gap_max_ms'), '.2f'):>8}"
                     f"{_fmt(r.get('jitter_p99_ms')):>9}{_fmt(r.get('jitter_rms_ms')):>9}{r.get('late_1ms', 0):>6}"
                     f"{_fmt(r.get('fps_mean'), '.1f'):>7}{_fmt(r.get('frame_build_ms'), '.1f'):>10}"
                     f"{_fmt(r.get('cpu_share'), '.0%'):>6}{_fmt(r.get('engine_cpu_share'), '.0%'):>6}"
                     f"{_fmt(r.get('load_1min'), '.2f'):>6}")
    return "\n".join(lines)


def _variant(label: str) -> str:
    return label.rsplit(" #", 1)[0]


def pair_ratios(rows: list[dict]) -> dict[str, list[float]]:
    """Each TUI phase's jitter p99 over the headless figure of its own round (rows carry `round`)."""
    base = {r["round"]: r.get("jitter_p99_ms") for r in rows if r.get("variant") == "headless"}
    out: dict[str, list[float]] = {}
    for r in rows:
        if r.get("variant") == "headless":
            continue
        b, j = base.get(r["round"]), r.get("jitter_p99_ms")
        if b and j is not None:
            out.setdefault(_variant(r["label"]), []).append(j / b)
    return out


def median_report(rows: list[dict]) -> str:
    """Per phase over the rounds: medians and spread, and per TUI variant the median of its ratios
    to the headless run of the same round, their spread, and the ratio of the medians."""
    phases: dict[str, list[dict]] = {}
    for r in rows:
        phases.setdefault(_variant(r["label"]), []).append(r)

    def med(rs, key):
        v = [r[key] for r in rs if r.get(key) is not None]
        return float(np.median(v)) if v else None

    lines = [f"{'median over rounds':<30}{'runs':>5}{'jit p99':>9}{'(min-max)':>16}{'gap p99':>9}{'fps':>7}"
             f"{'(min)':>7}{'build ms':>10}{'cpu':>6}{'load':>6}"]
    for label, rs in phases.items():
        j = [r.get("jitter_p99_ms") for r in rs if r.get("jitter_p99_ms") is not None]
        fps = [r["fps_mean"] for r in rs if r.get("fps_mean") is not None]
        lines.append(f"{label:<30}{len(rs):>5}{_fmt(med(rs, 'jitter_p99_ms')):>9}"
                     f"{(f'({min(j):.3f}-{max(j):.3f})' if j else ''):>16}{_fmt(med(rs, 'gap_p99_ms')):>9}"
                     f"{_fmt(med(rs, 'fps_mean'), '.1f'):>7}{(f'({min(fps):.1f})' if fps else ''):>7}"
                     f"{_fmt(med(rs, 'frame_build_ms'), '.1f'):>10}"
                     f"{_fmt(med(rs, 'cpu_share'), '.0%'):>6}{_fmt(med(rs, 'load_1min'), '.2f'):>6}")
    base = med(phases.get("headless gcs fly", []), "jitter_p99_ms")
    for label, ratios in pair_ratios(rows).items():
        rs = phases[label]
        fps_ok = all((r.get("fps_mean") or 0) >= 10 for r in rs)
        m = float(np.median(ratios))
        of_medians = med(rs, "jitter_p99_ms") / base if base else None
        fps_text = ("" if label.startswith("headless") else
                    f"; frames/s {'>= 10 in every round' if fps_ok else 'BELOW 10 in a round'}")
        lines.append(f"  {label}: jitter p99 / headless of its round: median {m:.2f}x "
                     f"(rounds {min(ratios):.2f}-{max(ratios):.2f}x, n={len(ratios)}; ratio of the medians "
                     f"{_fmt(of_medians, '.2f')}x): {'OK' if m <= 1.2 else 'ABOVE'} the 1.2x target{fps_text}")
    return "\n".join(lines)


#: --variants: label, engine in a child process, GIL switch interval (None: 5 ms; "child": --child-switch-ms),
#: ProcessEngine's priority arguments (runtime.priority; None: its defaults, what `gcs` runs)
VARIANTS: dict[str, tuple[str, bool, object, dict | None]] = {
    "child": ("tui, engine child process", True, "child", None),
    "child-nofifo": ("tui, child, nice -10 only", True, "child", {"engine_fifo": None}),
    "child-nonice": ("tui, child, no priorities", True, "child", {"engine_nice": None, "ui_nice": 0,
                                                                 "engine_fifo": None}),
    "child-uinice": ("tui, child, UI niced +10", True, "child", {"engine_nice": None, "engine_fifo": None}),
    "inproc": ("tui, engine in-proc 0.5ms", False, 0.0005, None),
    "inproc5": ("tui, engine in-proc 5ms", False, None, None),
}


def _load_1min() -> float | None:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=30.0, help="length of each phase's flight (default 30)")
    p.add_argument("--size", default="160x48", help="the TUI's terminal size (default 160x48: six plots)")
    p.add_argument("--variants", default="child,inproc,inproc5",
                   help=f"TUI phases of each round, comma-separated, of {', '.join(VARIANTS)}, or headless-busy "
                        "(`gcs fly` beside a CPU load like the TUI's, --burn-duty; a diagnosis) (default "
                        "child,inproc,inproc5)")
    p.add_argument("--child-only", action="store_true", help="the headless and the `child` phases only")
    p.add_argument("--repeat", type=int, default=1,
                   help="rounds (each phase once per round, the order reversed every other round); the summary "
                        "gives the median ratio and its spread (one run's jitter varies 2-3x on this VM)")
    p.add_argument("--child-switch-ms", default="session",
                   help="the engine child's GIL switch interval, ms, or 'session' for the session's own (0.1 ms: "
                        "what `gcs` and the headless phase run with; the default)")
    p.add_argument("--plot-fps", type=float, default=12.0, help="the TUI's plot redraw rate (default 12)")
    p.add_argument("--json", default=None, help="write the figures to this file")
    p.add_argument("--burn-duty", type=float, default=0.3,
                   help="the `headless-busy` phase's CPU load beside `gcs fly`, a share of one core (default 0.3, "
                        "about the TUI's own)")
    p.add_argument("--burn", type=float, default=None, help=argparse.SUPPRESS)
    p.add_argument("--relay-to", default=None, help=argparse.SUPPRESS)
    p.add_argument("--relay-out", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.relay_to:
        return run_relay(args.relay_to, args.relay_out)
    if args.burn is not None:
        return run_burner(args.burn)
    w, h = (int(x) for x in args.size.lower().split("x"))
    variants = ["child"] if args.child_only else [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS and v != "headless-busy"]
    if unknown:
        p.error(f"unknown variant(s) {', '.join(unknown)}; known: {', '.join(VARIANTS)}")
    child_switch = SESSION_DEFAULT if args.child_switch_ms == "session" else float(args.child_switch_ms) / 1e3
    from gcs.tui.testing import start_sitl

    work = Path(tempfile.mkdtemp(prefix="bench-tui-"))
    scenario = work / "bench-tui.toml"
    scenario.write_text(bench_scenario(args.seconds))
    sitl = start_sitl(lockstep=False)
    rows: list[dict] = []
    try:
        print(f"SITL real time on port {sitl.address[1]}; {args.seconds:g} s per phase; TUI {w}x{h}; "
              f"{args.repeat} round(s) of headless + {', '.join(variants)}", flush=True)
        first = True
        for rnd in range(args.repeat):
            tag = f" #{rnd + 1}" if args.repeat > 1 else ""
            order = ["headless", *variants]
            if rnd % 2:
                order.reverse()
            for name in order:
                if not first:
                    time.sleep(6.0)  # the previous GCS peer's heartbeat failsafe and peer timeout
                first = False
                load = _load_1min()
                if name == "headless":
                    row = phase_headless(sitl.address[1], scenario, args.seconds, work)
                    row["label"] += tag
                elif name == "headless-busy":
                    row = phase_headless_busy(sitl.address[1], scenario, args.seconds, work, args.burn_duty)
                    row["label"] += tag
                else:
                    label, child, switch, priority = VARIANTS[name]
                    switch_s = child_switch if switch == "child" else switch
                    row = phase_tui(sitl.address[1], scenario, args.seconds, (w, h), switch_s, label + tag,
                                    child=child, plot_fps=args.plot_fps, priority=priority)
                row.update(round=rnd, variant=name, load_1min=load)
                rows.append(row)
                print(report(rows[-1:]).splitlines()[-1], flush=True)
    finally:
        sitl.stop()
    print("\n" + report(rows) + "\n\n" + median_report(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
