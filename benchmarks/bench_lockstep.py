"""Benchmark: lockstep through the GCS against the offline runner, side by side.

    python benchmarks/bench_lockstep.py [--rounds 3] [--parts fly,compare,stopwait] [--scenario paper-2]

Three ratios, each measured in one run, the two sides alternating within a round (a, b;
then b, a in the next round), repeated `--rounds` times; each line ends with the load
average after it, and the summary gives the median ratio and its spread:

- fly: `gcs fly --scenario S --lockstep` (recording on, the embedded SITL's onboard log
  on, the progress bar drawn to a pipe, as the README runs it) against
  `sitl sim --scenario S` (onboard log on), process start to exit. The onboard log of
  the GCS's flight gives the same max errors as `sitl sim --json`, bit for bit, or the
  line says DIFFERENT.
- compare: `gcs compare --scenario S --lockstep` (three controllers) against
  `sitl sim --scenario S --compare --workers 1` (one flight after another, as `gcs compare`
  flies them), process start to exit; and against `sitl sim --compare` as it runs by
  default (the three flights side by side, one process per core).
- stopwait: a stop-and-wait client (one SET_ATTITUDE_TARGET, then block until its
  SYSTEM_TIME, then the next; one thread, headers parsed only; the offline runner's own
  frames, `sitl.runners.offline.flight_plan`, so the same flight by construction) flying S against
  `python -m sitl --lockstep`, from the first setpoint to the last acknowledgement,
  against the offline runner's own wall time of the flight (`sitl sim`'s "simulated
  in X s wall"); both with `--no-log`, then both with the onboard log on. The
  stop-and-wait flight's onboard log gives the offline max errors bit for bit.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

BIN = Path(sys.executable).parent
ENV = dict(os.environ, PYTHONPATH=str(REPO))
_WALL_RE = re.compile(r"simulated in ([0-9.]+) s wall")


def loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().split(" ", 3)[:3].__str__().replace("'", "")
    except OSError:
        return "?"


def timed(cmd: list[str], cwd: Path) -> tuple[float, subprocess.CompletedProcess[str]]:
    """Run a command to its end; (wall s from start to exit, the finished process)."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()[-800:]}")
    return wall, proc


def max_errors_from_json(text: str) -> dict[str, tuple[float, ...]]:
    doc = json.loads(text)
    return {r["controller"]: tuple(r["metrics"]["max_abs_error_deg"][a] for a in ("roll", "pitch", "yaw"))
            for r in doc["runs"]}


def onboard_max_errors(folder: Path) -> dict[str, tuple[float, ...]]:
    """controller -> max |e| (deg) of each flight in the onboard logs in folder (gcs.flights)."""
    from gcs.flights import SOURCE_ONBOARD, flight_result
    from gcs.report.onboard import flights_from_onboard

    out: dict[str, tuple[float, ...]] = {}
    for log in sorted(folder.glob("sitl-*.mcap")):
        for fl in flights_from_onboard(log):
            res = flight_result(fl, SOURCE_ONBOARD)
            mx = res.metrics.get("max_abs_error_deg")
            if mx is not None:
                out[fl.controller or "?"] = tuple(float(x) for x in mx.as_tuple())  # type: ignore[arg-type]
    return out


def _same(a: dict[str, tuple[float, ...]], b: dict[str, tuple[float, ...]]) -> str:
    return "bit-identical to offline" if a == b else f"DIFFERENT from offline: {a} vs {b}"


# --- the parts -----------------------------------------------------------------------------------


def run_offline_cmd(scenario: str, work: Path, compare: bool, log: bool = True,
                    side_by_side: bool = False) -> tuple[float, str, float]:
    """(process wall s, --json text, the runner's own flight wall s of the last run). With
    compare: one flight after another (`--workers 1`, as `gcs compare` flies them) or, with
    side_by_side, sitl sim's default (one process per core)."""
    d = work / ("sim-logs" if log else "sim-nolog")
    d.mkdir(exist_ok=True)
    cmd = [str(BIN / "sitl"), "sim", "--scenario", scenario, "--json"]
    cmd += (["--compare"] if side_by_side else ["--compare", "--workers", "1"]) if compare else []
    cmd += ["--log-dir", str(d)] if log else ["--no-log"]
    wall, proc = timed(cmd, work)
    walls = [float(x) for x in _WALL_RE.findall(proc.stderr)]
    return wall, proc.stdout, (walls[-1] if walls else float("nan"))


def run_gcs_cmd(scenario: str, work: Path, compare: bool) -> tuple[float, Path]:
    """(process wall s, the folder of its recordings and onboard logs)."""
    d = Path(tempfile.mkdtemp(prefix="gcs-", dir=work))
    cmd = [str(BIN / "gcs"), "compare" if compare else "fly", "--scenario", scenario, "--lockstep",
           "--log-dir", str(d)]
    wall, _ = timed(cmd, work)
    return wall, d


# --- the stop-and-wait client ----------------------------------------------------------------------


def stop_and_wait(addr: tuple[str, int], scenario_name: str) -> float:
    """Fly the scenario one frame at a time, the offline runner's own frames
    (sitl.runners.offline.flight_plan: the same bytes, so the same flight), each sent only once
    the one before it is answered; the flight's wall s (the first frame after ARM to the last
    answer)."""
    from pymavlink.dialects.v20 import common as mav

    from protocol.mapping import nominal_thrust_norm
    from protocol.params import ParamStore
    from protocol.scenario import load_scenario
    from sitl.runners import offline as off

    frames, disarm = off.flight_plan(load_scenario(scenario_name), nominal_thrust_norm(ParamStore().as_dict()))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.connect(addr)
    sock.settimeout(5.0)
    system_time_id = mav.MAVLINK_MSG_ID_SYSTEM_TIME
    ack_id = mav.MAVLINK_MSG_ID_COMMAND_ACK
    param_id = mav.MAVLINK_MSG_ID_PARAM_VALUE

    def wait(pred: Callable[[int, bytes], bool]) -> None:
        """Receive until a frame (headers parsed only, one thread) satisfies pred(msgid, payload)."""
        while True:
            data = sock.recv(65535)
            i = 0
            while i + 12 <= len(data) and data[i] == 0xFD:
                plen = data[i + 1]
                msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
                if pred(msgid, data[i + 10:i + 10 + plen]):
                    return
                i += 12 + plen + (13 if data[i + 2] & 1 else 0)

    def answered(frame: off.PlannedFrame) -> Callable[[int, bytes], bool] | None:
        want = frame.answer
        if frame.kind == off.SETPOINT:
            return lambda mid, pl: mid == system_time_id and struct.unpack_from("<I", pl.ljust(12, b"\0"), 8)[0] >= want
        if frame.kind == off.COMMAND:
            return lambda mid, pl: mid == ack_id and struct.unpack_from("<H", pl.ljust(3, b"\0"))[0] == want
        if frame.kind == off.PARAM:
            return lambda mid, pl: mid == param_id and struct.unpack_from("<H", pl.ljust(8, b"\0"), 6)[0] == want
        return None  # a HEARTBEAT: nothing answers it

    def send(frame: off.PlannedFrame) -> None:
        sock.send(frame.data)
        pred = answered(frame)
        if pred is not None:
            wait(pred)

    start = [i for i, f in enumerate(frames) if f.kind == off.COMMAND][off.START_COMMANDS - 1] + 1
    for frame in frames[:start]:  # HEARTBEAT, the setpoint stamped 0, OFFBOARD, ARM
        send(frame)
    t0 = time.perf_counter()
    for frame in frames[start:]:
        send(frame)
    wall = time.perf_counter() - t0
    send(disarm)
    sock.close()
    return wall


def run_stopwait(scenario: str, work: Path, log: bool) -> tuple[float, Path | None]:
    d = Path(tempfile.mkdtemp(prefix="sw-", dir=work))
    cmd = [sys.executable, "-m", "sitl", "--listen", "127.0.0.1:0", "--lockstep"]
    cmd += ["--log-dir", str(d)] if log else ["--no-log"]
    proc = subprocess.Popen(cmd, cwd=work, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        host, _, port = proc.stdout.readline().split()[-1].rpartition(":")
        wall = stop_and_wait((host, int(port)), scenario)
    finally:
        proc.send_signal(2)
        proc.wait(60)
    return wall, d if log else None


# --- main ----------------------------------------------------------------------------------------


def _summary(name: str, ratios: list[float], target: float) -> str:
    med = statistics.median(ratios)
    return (f"  {name}: ratio median {med:.2f}x, spread {min(ratios):.2f}-{max(ratios):.2f}x over {len(ratios)} "
            f"round(s) (target <= {target:g}x: {'met' if med <= target else 'missed'}); load {loadavg()}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="paper-2")
    ap.add_argument("--rounds", type=int, default=3, help="rounds per part (the sides alternate)")
    ap.add_argument("--parts", default="fly,compare,stopwait", help="comma-separated: fly, compare, stopwait")
    args = ap.parse_args(argv)
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    print(f"bench_lockstep: {args.scenario}, {args.rounds} round(s), load at start {loadavg()}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-") as tmp:
        work = Path(tmp)
        for part in parts:
            if part in ("fly", "compare"):
                compare = part == "compare"
                ratios = []
                label = "gcs compare --lockstep vs sitl sim --compare" if compare else \
                    "gcs fly --lockstep vs sitl sim"
                print(f"{part}: {label} (process start to exit, recording and onboard logs on)", flush=True)
                par_ratios = []
                for r in range(args.rounds):
                    order = ("offline", "gcs") if r % 2 == 0 else ("gcs", "offline")
                    if compare:  # also sitl sim's default: the three flights side by side
                        order = ("par", *order) if r % 2 == 0 else (*order, "par")
                    res: dict[str, tuple[float, object]] = {}
                    for side in order:
                        if side in ("offline", "par"):
                            wall, text, _ = run_offline_cmd(args.scenario, work, compare, side_by_side=side == "par")
                            res[side] = (wall, text)
                        else:
                            wall, folder = run_gcs_cmd(args.scenario, work, compare)
                            res[side] = (wall, folder)
                    (w_off, text), (w_gcs, folder) = res["offline"], res["gcs"]
                    same = _same(onboard_max_errors(folder), max_errors_from_json(str(text)))  # type: ignore[arg-type]
                    ratios.append(w_gcs / w_off)
                    par = ""
                    if "par" in res:
                        w_par = res["par"][0]
                        par_ratios.append(w_gcs / w_par)
                        par = f"; side by side {w_par:.2f} s, ratio {w_gcs / w_par:.2f}x"
                    print(f"  round {r + 1}: gcs {w_gcs:.2f} s, offline {w_off:.2f} s, ratio {w_gcs / w_off:.2f}x"
                          f"{par}; onboard log {same}; load {loadavg()}", flush=True)
                print(_summary(part, ratios, 1.5), flush=True)
                if par_ratios:
                    print(_summary(f"{part} vs sitl sim --compare side by side", par_ratios, 1.5), flush=True)
            elif part == "stopwait":
                print("stopwait: one setpoint, then its SYSTEM_TIME (flight wall) vs the offline runner's "
                      "flight wall", flush=True)
                for log in (False, True):
                    ratios = []
                    name = "logs on" if log else "--no-log"
                    for r in range(args.rounds):
                        order = ("offline", "sw") if r % 2 == 0 else ("sw", "offline")
                        got: dict[str, tuple[float, object]] = {}
                        for side in order:
                            if side == "offline":
                                _, text, run_wall = run_offline_cmd(args.scenario, work, False, log)
                                got[side] = (run_wall, text)
                            else:
                                got[side] = run_stopwait(args.scenario, work, log)
                        (w_off, text), (w_sw, folder) = got["offline"], got["sw"]
                        note = ""
                        if folder is not None:
                            note = "; onboard log " + _same(onboard_max_errors(folder),  # type: ignore[arg-type]
                                                            max_errors_from_json(str(text)))
                        ratios.append(w_sw / w_off)
                        print(f"  {name} round {r + 1}: stop-and-wait {w_sw:.2f} s, offline {w_off:.2f} s, ratio "
                              f"{w_sw / w_off:.2f}x{note}; load {loadavg()}", flush=True)
                    print(_summary(f"stopwait {name}", ratios, 2.0), flush=True)
            else:
                print(f"unknown part {part!r}", file=sys.stderr)
                return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
