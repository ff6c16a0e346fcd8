"""Benchmark: the real-time SITL's 1 kHz loop with a client streaming 200 Hz setpoints.

    python benchmarks/bench_loop.py [--seconds 30] [--variants default,log-off,...] [--repeat 1]

For each variant the SITL runs as a child process (`python -m sitl --listen 127.0.0.1:0
--stats-json F ...`) and a client runs as another process on its own absolute-deadline
loop (runtime.realtime.DeadlineScheduler): HEARTBEAT at 1 Hz, SET_ATTITUDE_TARGET at 200 Hz
(a 0.5 Hz, 5 degree roll sine), arming after 0.25 s. With --repeat the variants alternate
(a, b, a, b), each row ending with the load average after it. When the client ends the SITL gets
SIGINT and writes its loop statistics; the table gives the period error (|start - previous
start - 1 ms|) percentiles, ticks that started more than 0.5 ms after their deadline
("late", i.e. more than 1.5 ms after the previous deadline), periods longer than 1.5 ms,
the mean period, and the SITL process's CPU use (spin included). Targets on this 2-core
machine: p99 <= 100 us, late <= 0.2 %, mean period 1.0000 ms.

Variants: default (the SITL's defaults: SCHED_FIFO and one CPU where permitted, onboard log
on in its writer process, timer slack 1 ns, 200 us spin, 100 us switch interval; = realtime)
and rt-log-off (the same, log off); default-cpu0 and rt-log-off-cpu0 (the same two pinned
to CPU 0, for a machine where other SCHED_FIFO SITLs already hold the last CPU); plain
(--no-realtime, log on), log-off (plain, log off),
slack-off (kernel timer slack 50 us), gil-5ms (Python's default 5 ms switch interval, log
on), spin-0 (sleep only), spin-500, realtime (SCHED_FIFO and
one CPU, where permitted; nice -10 otherwise) and its rt-* variants; link-wifi (log-off with
the emulated link on, profile wifi: what the link costs when it works); python-tick and
rt-log-off-python-tick (the default and rt-log-off with `--tick python`: the readable classes'
tick instead of the compiled one, docs/batch.md); jit-tick (the default with `RDCDRC_AOT=0`: the
compiled tick from numba's JIT instead of the ahead-of-time module).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

VARIANTS: dict[str, list[str]] = {
    "default": [],  # the SITL as it starts by default: SCHED_FIFO + one CPU where permitted, onboard log on
    "plain": ["--no-realtime"],
    "log-off": ["--no-realtime", "--no-log"],
    "link-wifi": ["--no-realtime", "--no-log", "--link", "wifi"],  # the emulated link on (docs/link.md)
    "slack-off": ["--no-realtime", "--no-timer-slack"],
    "gil-5ms": ["--no-realtime", "--switch-interval-us", "5000"],
    "spin-0": ["--no-realtime", "--spin-us", "0"],
    "spin-500": ["--no-realtime", "--spin-us", "500"],
    "realtime": [],  # the SITL's default
    "python-tick": ["--tick", "python"],  # the default with the readable classes' tick (docs/batch.md)
    "rt-log-off-python-tick": ["--realtime", "--no-log", "--tick", "python"],
    "rt-log-off": ["--realtime", "--no-log"],
    # the same two pinned to CPU 0: when other real-time SITLs already hold the last CPU (the default pin)
    "default-cpu0": ["--cpu", "0"],
    "rt-log-off-cpu0": ["--realtime", "--no-log", "--cpu", "0"],
    "rt-gil-5ms": ["--realtime", "--switch-interval-us", "5000"],
    "rt-gil-20us": ["--realtime", "--switch-interval-us", "20"],
    "rt-slack-off": ["--realtime", "--no-timer-slack"],
    "jit-tick": [],  # the default with the compiled tick from numba's JIT, not the ahead-of-time module
}
#: environment a variant sets for the SITL (the entry point reads it)
VARIANT_ENV: dict[str, dict[str, str]] = {"jit-tick": {"RDCDRC_AOT": "0"}}
DEFAULT_VARIANTS = "plain,log-off,slack-off,gil-5ms,realtime,rt-log-off,rt-slack-off,rt-gil-5ms"


def client_main(addr: tuple[str, int], seconds: float) -> int:
    """The setpoint streamer: its own process, its own absolute-deadline loop."""
    from pymavlink.dialects.v20 import common as mav

    from protocol.mapping import euler_to_quat
    from protocol.mavfast import pack_next
    from runtime.realtime import DeadlineScheduler, set_timer_slack_ns

    set_timer_slack_ns(1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    tx = mav.MAVLink(None, 255, 190)

    def send(msg) -> None:
        sock.sendto(pack_next(msg, tx), addr)

    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    sched = DeadlineScheduler(5_000_000, spin_ns=200_000)
    t0 = sched.start()
    n = int(seconds * 200)
    for k in range(n):
        sched.wait()
        t_s = k * 0.005
        if k % 200 == 0:
            send(hb)
        roll = math.radians(5.0) * math.sin(2 * math.pi * 0.5 * t_s)
        send(mav.MAVLink_set_attitude_target_message(int(t_s * 1000), 1, 1, 7, list(euler_to_quat(roll, 0.0, 0.0)),
                                                     0, 0, 0, 0.291))
        if k == 50:
            send(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        try:
            while sock.recv(65535):
                pass
        except BlockingIOError:
            pass
    send(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
    late = sched.skipped_ticks
    wall_s = (time.perf_counter_ns() - t0) / 1e9
    sys.stdout.write(json.dumps({"setpoints": n, "wall_s": wall_s, "skipped": late}) + "\n")
    return 0


def run_variant(name: str, extra: list[str], seconds: float, workdir: Path) -> dict:
    stats = workdir / f"{name}.json"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    sitl_env = dict(env, **VARIANT_ENV.get(name, {}))
    sitl_cmd = [sys.executable, "-m", "sitl", "--listen", "127.0.0.1:0", "--stats-json", str(stats),
                "--log-dir", str(workdir / f"logs-{name}"), *extra]
    sitl = subprocess.Popen(sitl_cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=sitl_env)
    try:
        line = sitl.stdout.readline().split()
        addr = line[-1]
        client = subprocess.run([sys.executable, __file__, "--client", addr, "--seconds", str(seconds)], cwd=REPO,
                                capture_output=True, text=True, env=env, timeout=seconds + 60)
        if client.returncode != 0:
            raise RuntimeError(f"client failed: {client.stderr}")
    finally:
        sitl.send_signal(signal.SIGINT)
        sitl.wait(60)
    out = json.loads(stats.read_text())
    out["client"] = json.loads(client.stdout.strip().splitlines()[-1])
    return out


def format_row(name: str, s: dict) -> str:
    lp = s["loop"]
    log = s.get("onboard_log")
    log_text = (f"{log['ticks']} ticks logged, {log['dropped']} dropped, writer start "
                f"{log.get('writer_start_s', 0):.2f} s" if log else "no log")
    return (f"{name:<10} {lp['ticks']:>6} {lp['period_err_p50_us']:>6.1f} {lp['period_err_p99_us']:>7.1f} "
            f"{lp['period_err_p999_us']:>8.1f} {lp['period_err_max_us']:>8.0f} "
            f"{lp['late_ticks']:>5} {100 * lp['late_fraction']:>6.3f} {lp['long_periods']:>5} "
            f"{lp['mean_period_ms']:>8.5f} {lp['tick_cost_p50_us']:>6.1f} {lp['tick_cost_p99_us']:>6.1f} "
            f"{lp['cpu_process_pct']:>5.1f}  {log_text}")


HEADER = (f"{'variant':<10} {'ticks':>6} {'p50':>6} {'p99':>7} {'p99.9':>8} {'max':>8} {'late':>5} {'late%':>6} "
          f"{'>1.5':>5} {'period':>8} {'cost50':>6} {'cost99':>6} {'CPU%':>5}\n"
          f"{'':<10} {'':>6} {'-- period error, us ---------':>32} {'':>12} {'':>5} {'ms':>8} "
          f"{'tick cost us':>13} {'':>5}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0, help="client streaming time per variant (default 30)")
    ap.add_argument("--variants", default=DEFAULT_VARIANTS, help=f"comma list of {', '.join(VARIANTS)}")
    ap.add_argument("--repeat", type=int, default=1, help="runs per variant")
    ap.add_argument("--client", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.client:
        host, _, port = args.client.rpartition(":")
        return client_main((host, int(port)), args.seconds)
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant(s) {', '.join(unknown)}")
    print(f"SITL 1 kHz loop, {args.seconds:.0f} s per run, client streaming 200 Hz setpoints from another process; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start")
    print(HEADER, flush=True)
    with tempfile.TemporaryDirectory() as d:
        for _ in range(args.repeat):  # alternating: the machine's load drifts between runs
            for name in names:
                s = run_variant(name, VARIANTS[name], args.seconds, Path(d))
                print(format_row(name, s), f"(load {os.getloadavg()[0]:.2f})", flush=True)
    print(f"load average {os.getloadavg()[0]:.2f} at the end; targets: p99 <= 100 us, late <= 0.2 % (issue 13, "
          "default with the log on over 60 s: p99 <= 25 us, late <= 0.05 %), "
          "mean period 1.0000 ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
