"""Benchmark: a scenario flown over UDP against `sitl --lockstep`, wall time (target <= 2.5 s for 60 s).

    python benchmarks/bench_lockstep.py [--scenario paper-2] [--seconds 60] [--window 50] [--no-log]

Starts the SITL as a child process, flies the scenario as the ground station does
(setpoints every 5 ms of vehicle time, stamped with vehicle time; the scenario's load
commands right after the setpoint of their tick; at most --window setpoints
unacknowledged), and prints the wall time of the flight, the real-time factor, and
the max errors from the onboard log next to the offline runner's (they must match).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pymavlink.dialects.v20 import common as mav  # noqa: E402

from protocol import telemetry as tm  # noqa: E402
from protocol.mapping import max_total_thrust_n, thrust_to_normalised  # noqa: E402
from protocol.params import ParamStore  # noqa: E402
from protocol.scenario import Scenario, load_scenario  # noqa: E402

SYSTEM_TIME_ID = mav.MAVLINK_MSG_ID_SYSTEM_TIME
COMMAND_ACK_ID = mav.MAVLINK_MSG_ID_COMMAND_ACK


class AckWatcher:
    """Reads the SITL's datagrams on a thread; tracks the latest SYSTEM_TIME and COMMAND_ACKs.

    Only the MAVLink 2 header is decoded for other messages, so the client stays cheap.
    """

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.last_ms = -1
        self.acks: list[tuple[int, int]] = []
        self.frames = 0
        self._cond = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            i = 0
            while i + 12 <= len(data) and data[i] == 0xFD:
                plen = data[i + 1]
                signed = data[i + 2] & 1
                msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
                payload = data[i + 10:i + 10 + plen]
                self.frames += 1
                if msgid == SYSTEM_TIME_ID:
                    p = payload.ljust(12, b"\0")
                    t_ms = struct.unpack_from("<I", p, 8)[0]
                    with self._cond:
                        self.last_ms = t_ms
                        self._cond.notify_all()
                elif msgid == COMMAND_ACK_ID:
                    p = payload.ljust(3, b"\0")
                    cmd, result = struct.unpack_from("<HB", p, 0)
                    with self._cond:
                        self.acks.append((cmd, result))
                        self._cond.notify_all()
                i += 10 + plen + 2 + (13 if signed else 0)

    def wait_ms(self, t_ms: int, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.last_ms < t_ms:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no SYSTEM_TIME >= {t_ms} ms")
                self._cond.wait(left)

    def wait_ack(self, cmd: int, timeout: float = 5.0) -> int:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for c, r in self.acks:
                    if c == cmd:
                        self.acks.remove((c, r))
                        return r
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no COMMAND_ACK for {cmd}")
                self._cond.wait(left)

    def stop(self) -> None:
        self._stop = True


def fly(addr: tuple[str, int], scenario: Scenario, window: int, thrust_norm: float) -> float:
    """Fly the scenario in lockstep; returns the flight's wall time in s (arming to the last ack)."""
    from protocol.scenario import event_tick, tick_time_s

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
    sock.settimeout(0.2)
    tx = mav.MAVLink(None, 255, 190)
    watcher = AckWatcher(sock)

    def send(msg) -> None:
        sock.sendto(msg.pack(tx), addr)
        tx.seq = (tx.seq + 1) % 256

    def setpoint(t_ms: int, ref) -> None:
        send(tm.setpoint_message(t_ms, ref, thrust_norm))

    def command(cmd: int, *p: float) -> None:
        q = list(p) + [0.0] * (7 - len(p))
        send(mav.MAVLink_command_long_message(1, 1, cmd, 0, *q))

    def heartbeat() -> None:
        send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    heartbeat()
    setpoint(0, scenario.reference_rad(0.0))
    watcher.wait_ms(0)
    command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    if watcher.wait_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM) != mav.MAV_RESULT_ACCEPTED:
        raise RuntimeError("arming refused")
    n_ticks = int(round(scenario.duration_s * 1000))
    events = sorted(scenario.events, key=event_tick)
    ei = 0
    held = scenario.reference_rad(0.0)
    k = 0
    t0 = time.perf_counter()
    last_hb = t0
    for tick in range(1, n_ticks + 1):
        on_grid = tick % 5 == 0
        due = ei < len(events) and event_tick(events[ei]) <= tick < n_ticks
        if not (on_grid or due):
            continue
        if on_grid:
            held = scenario.reference_rad(tick_time_s(tick))  # the offline runner's time grid
        setpoint(tick, held)
        k += 1
        while ei < len(events) and event_tick(events[ei]) <= tick < n_ticks:
            cmd, params = events[ei].command()  # what the event means, defined once (protocol.scenario)
            ei += 1
            command(cmd, *params)
        if k >= window:
            watcher.wait_ms(tick - 5 * window)
        now = time.perf_counter()
        if now - last_hb > 0.5:
            heartbeat()
            last_hb = now
    watcher.wait_ms(n_ticks)
    wall = time.perf_counter() - t0
    watcher.stop()
    sock.close()
    return wall


def read_max_errors_deg(log: Path) -> tuple[float, ...]:
    """max |eta - eta_ref| per axis (deg) over the log's /fc/control (protocol.results.flight_metrics)."""
    import numpy as np
    import orjson
    from mcap.reader import make_reader

    from protocol.results import MAX_ABS_ERROR_DEG, FlightSeries, flight_metrics

    eta, ref = [], []
    with open(log, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/fc/control"]):
            r = orjson.loads(msg.data)
            eta.append(r["eta"])
            ref.append(r["eta_ref"])
    m = flight_metrics(FlightSeries(np.arange(len(eta), dtype=float), np.array(eta), np.array(ref)))
    mx = m.get(MAX_ABS_ERROR_DEG)
    assert mx is not None
    return tuple(float(x) for x in mx.as_tuple())  # type: ignore[arg-type]


def run_once(scenario: Scenario, window: int, log: bool, workdir: Path) -> dict:
    p = ParamStore()
    thrust = thrust_to_normalised(p["SIM_MASS"] * p["SIM_THRUST_ACC"],
                                  max_total_thrust_n(p["SIM_KF"], p["SIM_OMEGA_MAX"]))
    stats = workdir / "stats.json"
    args = [sys.executable, "-m", "sitl", "--listen", "127.0.0.1:0", "--lockstep", "--stats-json", str(stats)]
    args += ["--log-dir", str(workdir / "logs")] if log else ["--no-log"]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        line = proc.stdout.readline().split()
        host, _, port = line[-1].rpartition(":")
        wall = fly((host, int(port)), scenario, window, thrust)
    finally:
        proc.send_signal(2)
        proc.wait(30)
    out = {"wall_s": wall, "summary": json.loads(stats.read_text())}
    if log:
        (path,) = (workdir / "logs").glob("sitl-*.mcap")
        out["log"] = path
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="paper-2")
    ap.add_argument("--seconds", type=float, default=None, help="fly only the first SECONDS of the scenario")
    ap.add_argument("--window", type=int, default=50, help="setpoints in flight before waiting for an ack")
    ap.add_argument("--no-log", action="store_true", help="run the SITL with --no-log only")
    ap.add_argument("--repeat", type=int, default=2, help="runs per variant (the best is reported too)")
    args = ap.parse_args(argv)
    scenario = load_scenario(args.scenario)
    if args.seconds is not None:
        from dataclasses import replace

        scenario = replace(scenario, duration_s=min(args.seconds, scenario.duration_s),
                           events=tuple(e for e in scenario.events if e.at_s < args.seconds))
    from sitl.offline import run_offline

    offline = run_offline(scenario, "rdcdrc")
    print(f"{scenario.name}, {scenario.duration_s:.0f} s of vehicle time over UDP in lockstep "
          f"(window {args.window}); offline runner: {offline.wall_s:.2f} s")
    variants = [("log off", False)] if args.no_log else [("onboard log on", True), ("log off", False)]
    for name, log in variants:
        walls = []
        for r in range(args.repeat):
            with tempfile.TemporaryDirectory() as d:
                res = run_once(scenario, args.window, log, Path(d))
                walls.append(res["wall_s"])
                line = (f"  {name:<15} run {r + 1}: {res['wall_s']:.2f} s wall, "
                        f"{scenario.duration_s / res['wall_s']:.1f}x real time")
                if log:
                    mx = read_max_errors_deg(res["log"])
                    same = mx == offline.max_error_deg
                    line += (f"; max |e| roll {mx[0]:.3f} pitch {mx[1]:.3f} yaw {mx[2]:.3f} deg "
                             f"({'bit-identical to' if same else 'DIFFERENT from'} offline)")
                print(line, flush=True)
        print(f"  {name:<15} best {min(walls):.2f} s (target <= {2.5 * scenario.duration_s / 60:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
