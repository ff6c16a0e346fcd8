"""Figures for the logs (docs/architecture.md, "The logs" and "Timing and threads").

GCS recording: a synthetic recording of the real traffic mix (200 Hz SET_ATTITUDE_TARGET
tx; every 66 ms ATTITUDE, ATTITUDE_TARGET, 5 DEBUG_VECT, ACTUATOR_OUTPUT_STATUS rx;
1 Hz HEARTBEAT both ways and SYS_STATUS; raw channels too) on a fake clock, by default
one hour. Prints the file size, the writer thread's rate per CPU second, the caller's
cost per record() call, and the time to open the file and read the 10 s around random
instants (target <= 0.5 s).

Onboard log: a 60 s offline run (60 000 ticks, synchronous mode), reading it back
(logio.columns.read_columns, the fast column path, against read_series), the background
mode's append() cost, and the lateness of a 1 kHz timing thread with and without the
background writer running. --sim: wall time of ``sitl sim --scenario paper-2
--controller rdcdrc`` with and without its onboard log (budget: <= 1.9 s with it).

--onboard-hours 1: a 1-hour onboard log (60 offline paper-2 flights back to back, one seed
each), its size per hour and the 10 s window read (target <= 0.5 s).

    .venv/bin/python benchmarks/bench_log.py [--hours 1] [--keep DIR] [--no-onboard] [--read MCAP] [--sim]
                                             [--onboard-hours 1]
"""

from __future__ import annotations

import argparse
import math
import os
import random
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pymavlink.dialects.v20 import common  # noqa: E402

from gcs.recorder import Recorder  # noqa: E402
from logio.columns import read_columns_detailed, read_series  # noqa: E402
from logio.reader import channel_counts, iter_messages, open_log  # noqa: E402

T0 = 1_700_000_000_000_000_000  # fake wall clock (ns since the epoch)
DEBUG_NAMES = (b"FC", b"FV", b"GAIN", b"UD", b"DIST")


class FakeClock:
    def __init__(self, t: int):
        self.t = t

    def __call__(self) -> int:
        return self.t


def _thread_cpu_s(thread: threading.Thread) -> float:
    return time.clock_gettime(time.pthread_getcpuclockid(thread.ident))


def record_gcs(path: Path, hours: float, rng: random.Random) -> dict:
    """Write the synthetic recording; returns counts and costs."""
    clock = FakeClock(T0)
    rec = Recorder(path, {"scenario": "bench", "controller": "rdcdrc", "version": "bench"}, clock=clock)
    gcs = common.MAVLink(None, srcSystem=255, srcComponent=190)
    fc = common.MAVLink(None, srcSystem=1, srcComponent=1)
    steps = int(hours * 3600 * 200)
    record_s = 0.0
    frames = 0
    wall0 = time.perf_counter()
    for step in range(steps):
        clock.t += 5_000_000
        ms = step * 5
        s = ms / 1000.0
        roll, pitch = 0.17 * math.sin(0.2 * s), 0.17 * math.cos(0.15 * s)
        out = [("tx", gcs.set_attitude_target_encode(ms, 1, 1, 7, [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0],
                                                      0, 0, 0, 0.291))]
        if step == 0 or ms // 66 != (ms - 5) // 66:  # a 66 ms boundary crossed in this 5 ms step
            noise = [rng.gauss(0.0, 0.003) for _ in range(8)]
            out.append(("rx", fc.attitude_encode(ms, roll + noise[0], pitch + noise[1], noise[2], noise[3],
                                                 noise[4], noise[5])))
            out.append(("rx", fc.attitude_target_encode(ms, 7, [1.0, roll / 2, pitch / 2, 0.0], noise[6],
                                                        noise[7], 0.0, 0.291)))
            for k, name in enumerate(DEBUG_NAMES):
                out.append(("rx", fc.debug_vect_encode(name, ms * 1000, noise[k], noise[k + 1], noise[k + 2])))
            out.append(("rx", fc.actuator_output_status_encode(
                ms * 1000, 15, [1025.0 + 40 * noise[0], 1025.0 - 40 * noise[1], 1025.0 + 40 * noise[2],
                                1025.0 - 40 * noise[3]] + [0.0] * 28)))
        if ms % 1000 == 0:
            out.append(("tx", gcs.heartbeat_encode(6, 8, 0, 0, 4, 3)))
            out.append(("rx", fc.heartbeat_encode(2, 8, 128, 0, 4, 3)))
            out.append(("rx", fc.sys_status_encode(0, 0, 0, 250, 0, -1, -1, 0, 0, 0, 0, 0, 0)))
        for direction, msg in out:
            msg.pack(gcs if direction == "tx" else fc)
            t = time.perf_counter()
            rec.record(direction, msg)
            record_s += time.perf_counter() - t
        frames += len(out)
        if step % 2000 == 0:
            while rec.stats()["queued"] > 20_000:  # a real link cannot outrun the writer either
                time.sleep(0.01)
    while rec.stats()["queued"]:
        time.sleep(0.01)
    writer_cpu = _thread_cpu_s(rec.writer_thread)
    t = time.process_time()
    rec.close()
    close_s = time.process_time() - t
    st = rec.stats()
    return {"frames": frames, "stats": st, "writer_cpu_s": writer_cpu + close_s, "record_s": record_s,
            "wall_s": time.perf_counter() - wall0}


def read_figures(path: Path, hours: float, rng: random.Random, instants: int) -> list[tuple]:
    rows = []
    span = int(hours * 3600e9)
    for _ in range(instants):
        at = T0 + rng.randrange(5_000_000_000, max(span - 5_000_000_000, 5_000_000_001))
        t0 = time.perf_counter()
        with open_log(path) as log:
            t1 = time.perf_counter()
            n = sum(1 for _ in iter_messages(log, None, at - 5_000_000_000, at + 5_000_000_000))
            t2 = time.perf_counter()
            m = sum(1 for _ in iter_messages(log, "/mavlink/rx/ATTITUDE", at - 5_000_000_000, at + 5_000_000_000))
            t3 = time.perf_counter()
        rows.append(((at - T0) / 1e9, t1 - t0, t2 - t1, n, t3 - t2, m))
    return rows


def bench_gcs(hours: float, folder: Path, instants: int, existing: Path | None = None) -> None:
    rng = random.Random(2)
    if existing is not None:
        path = existing
        with open_log(path) as log:
            hours = (log.end_ns - log.start_ns) / 3600e9
        print(f"GCS recording: reading {path} ({hours:.2f} h)")
    else:
        path = folder / "gcs-bench.mcap"
        print(f"GCS recording: {hours:g} h synthetic traffic -> {path}")
        r = record_gcs(path, hours, rng)
        st = r["stats"]
        size = path.stat().st_size
        print(f"  frames {r['frames']}, MCAP messages {st['messages']}, dropped {st['dropped']}, error {st['error']}")
        print(f"  file {size / 1e6:.1f} MB ({size / r['frames']:.1f} B/frame, "
              f"{size / (hours * 3600) / 1e3:.1f} kB/s of log)")
        cpu = r["writer_cpu_s"]
        print(f"  writer thread CPU {cpu:.1f} s for {hours * 3600:.0f} s of log ({cpu / (hours * 36):.2f} % of a "
              f"core): {st['messages'] / cpu:,.0f} messages/s, {size / 1e6 / cpu:.2f} MB/s (file) per CPU second")
        print(f"  caller: record() {r['record_s'] / r['frames'] * 1e6:.2f} us per call (mean); "
              f"benchmark wall time {r['wall_s']:.0f} s (mostly building frames)")
    t = time.perf_counter()
    with open_log(path) as log:
        t_open = time.perf_counter() - t
        chunks = len(log.summary.chunk_indexes)
        spans = [c.message_end_time - c.message_start_time for c in log.summary.chunk_indexes]
    t = time.perf_counter()
    channel_counts(path)
    t_counts = time.perf_counter() - t
    print(f"  {chunks} chunks, longest {max(spans) / 1e9:.3f} s of log time; open {t_open * 1e3:.0f} ms, "
          f"channel_counts {t_counts * 1e3:.0f} ms")
    print("  10 s window around an instant (open + read, all topics decoded; one topic):")
    worst = 0.0
    for at_s, t_open, t_all, n, t_one, m in read_figures(path, hours, rng, instants):
        worst = max(worst, t_open + t_all)
        print(f"    t = {at_s:7.1f} s: open {t_open * 1e3:5.0f} ms + read {n} msgs {t_all * 1e3:5.0f} ms "
              f"= {(t_open + t_all) * 1e3:5.0f} ms;  ATTITUDE only {m} msgs {t_one * 1e3:4.0f} ms")
    print(f"  worst open+seek+read: {worst:.3f} s (target <= 0.5 s)")


def _make_ticks(n: int):
    from sitl.control.base import ControlOutput
    from sitl.vehicle.records import TickRecord

    rng = random.Random(1)

    def v():
        return (rng.gauss(0, 0.1), rng.gauss(0, 0.1), rng.gauss(0, 0.1))

    return [TickRecord(i * 1_000_000, 2, v(), v(), v(), ControlOutput(*[v() for _ in range(10)]), v(), v(),
                       (1025.0 + rng.gauss(0, 5), 1025.0, 1025.0, 1025.0), v()) for i in range(n)]


def _timing_loop(seconds: float, on_tick) -> list[float]:
    """1 kHz loop (sleep to ~200 us before each deadline, spin the rest); lateness in us."""
    late = []
    period = 1_000_000
    next_t = time.perf_counter_ns() + period
    end = next_t + int(seconds * 1e9)
    i = 0
    while next_t < end:
        remaining = next_t - time.perf_counter_ns()
        if remaining > 200_000:
            time.sleep((remaining - 200_000) / 1e9)
        while time.perf_counter_ns() < next_t:
            pass
        late.append((time.perf_counter_ns() - next_t) / 1e3)
        on_tick(i)
        i += 1
        next_t += period
    return late


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def bench_onboard(folder: Path) -> None:
    from sitl.onboard.log import OnboardLog

    ticks = _make_ticks(60_000)
    print("Onboard log: 60 s offline run (60 000 ticks x /fc/control + /fc/truth, synchronous)")
    runs = []
    for k in range(3):
        path = folder / f"sitl-bench-{k}.mcap"
        t0 = time.perf_counter()
        log = OnboardLog(path, {"scenario": "bench"}, background=False)
        for i, rec in enumerate(ticks):
            log.append(rec)
            if i % 1000 == 999:
                log.append_loop({"t_ns": rec.t_ns, "ticks": 1000})
        log.close()
        runs.append(time.perf_counter() - t0)
    size = (folder / "sitl-bench-0.mcap").stat().st_size
    print(f"  encode + write: {min(runs):.3f} s best of 3 ({statistics.mean(runs):.3f} s mean), "
          f"file {size / 1e6:.1f} MB, {120_000 / min(runs):,.0f} messages/s")

    wanted = {"/fc/control": ("ctrl", "eta", "sigma", "eta_ref", "eta_r1", "sigma_r", "u_I", "u_D", "f_c", "fv_hat",
                              "gain"), "/fc/truth": ("dist_torque_Nm", "omega_rad_s")}
    t0 = time.perf_counter()
    got = read_columns_detailed(folder / "sitl-bench-0.mcap", wanted)
    t_fast = time.perf_counter() - t0
    t0 = time.perf_counter()
    for topic, fields in wanted.items():
        read_series(folder / "sitl-bench-0.mcap", topic, fields)
    t_slow = time.perf_counter() - t0
    print(f"  read back (the report's columns): read_columns {t_fast:.2f} s (fast path for "
          f"{len(got.fast_topics)}/{len(wanted)} topics), read_series {t_slow:.2f} s")

    log = OnboardLog(folder / "sitl-bench-bg.mcap", {}, background=True)
    t0 = time.perf_counter()
    for rec in ticks[:10_000]:  # within the ring: append never waits
        log.append(rec)
    per = (time.perf_counter() - t0) / 10_000
    log.close()
    print(f"  background append() (into the writer process's ring): {per * 1e6:.2f} us per call; "
          f"the writer process started in {log.start_s:.2f} s")

    seconds = 5.0
    print(f"  1 kHz loop lateness (us), {seconds:g} s per run, alternating (this VM's own pauses set p99.9); "
          "the log in its writer process (now) and in a writer thread of the loop's process (before):")

    def thread_opener(p: Path):
        return open(p, "wb", buffering=0)  # an opener: the writer thread in this process

    for _ in range(3):
        rows = [("loop alone          ", _timing_loop(seconds, lambda i: None))]
        for name, kw in (("with writer process ", {}), ("with writer thread  ", {"opener": thread_opener})):
            log = OnboardLog(folder / "sitl-bench-jitter.mcap", {}, background=True, **kw)
            rows.append((name, _timing_loop(seconds, lambda i, log=log: log.append(ticks[i % len(ticks)]))))
            log.close()
        for name, xs in rows:
            print(f"    {name} p50 {_pct(xs, 0.5):4.0f}  p99 {_pct(xs, 0.99):5.0f}  p99.9 {_pct(xs, 0.999):5.0f}  "
                  f"max {max(xs):5.0f}  late > 500 us {100 * sum(x > 500 for x in xs) / len(xs):.2f} %")
        print(f"    (load average {os.getloadavg()[0]:.2f})")


def _hour_of_flights(minutes: int):
    """`minutes` paper-2 flights of rdcdrc offline, SIM_SEED 1, 2, ... (other sensor noise and
    turbulence each minute), their ticks shifted to follow each other: one long onboard log."""
    import dataclasses

    from protocol.params import ParamStore
    from protocol.scenario import load_scenario
    from sitl.runners.offline import run_offline

    scenario = load_scenario("paper-2")
    span_ns = int(scenario.duration_s * 1e9) + 1_000_000_000  # the flight and a second of margin
    for k in range(minutes):
        ticks = []
        params = ParamStore()
        params.set("SIM_SEED", k + 1)
        run_offline(scenario, "rdcdrc", params, on_tick=ticks.append)
        shift = k * span_ns
        yield [dataclasses.replace(r, t_ns=r.t_ns + shift) for r in ticks], span_ns


def bench_onboard_hour(folder: Path, hours: float, instants: int, keep: bool) -> None:
    """A 1-hour onboard log (offline flights back to back, written as the SITL writes it):
    its size per hour and the 10-s window read at random instants."""
    from sitl.onboard.log import OnboardLog

    minutes = max(1, round(hours * 60))
    path = folder / "sitl-hour.mcap"
    print(f"Onboard log: {minutes} paper-2 flights of 61 s back to back (rdcdrc, a seed each) -> {path}")
    t0 = time.perf_counter()
    log = OnboardLog(path, {"scenario": "paper-2", "mode": "bench"}, background=False)
    span_total = 0
    for ticks, span_ns in _hour_of_flights(minutes):
        for i, rec in enumerate(ticks):
            log.append(rec)
            if i % 1000 == 999:
                log.append_loop({"t_ns": rec.t_ns, "ticks": 1000})
        span_total += span_ns
    log.close()
    wall = time.perf_counter() - t0
    st = log.stats()
    size = path.stat().st_size
    hours_logged = st["ticks"] / 3.6e6
    print(f"  {st['ticks']} ticks ({hours_logged:.3f} h of ticks), {st['chunks']} chunks, written in {wall:.0f} s "
          f"(flights and encoding); error {st['error']}")
    print(f"  file {size / 1e6:.1f} MB = {size / 1e6 / hours_logged:.0f} MB per hour of flight "
          f"({size / st['ticks']:.0f} B per tick, 2 messages)")
    rng = random.Random(3)
    worst = 0.0
    print("  10 s window around an instant (open + read, all topics decoded):")
    for _ in range(instants):
        at = rng.randrange(5_000_000_000, span_total - 5_000_000_000)
        t_a = time.perf_counter()
        with open_log(path) as rd:
            t_b = time.perf_counter()
            n = sum(1 for _ in iter_messages(rd, None, at - 5_000_000_000, at + 5_000_000_000))
        t_c = time.perf_counter()
        worst = max(worst, t_c - t_a)
        print(f"    t = {at / 1e9:7.1f} s: open {(t_b - t_a) * 1e3:5.0f} ms + read {n} msgs {(t_c - t_b) * 1e3:5.0f} ms"
              f" = {(t_c - t_a) * 1e3:5.0f} ms")
    print(f"  worst open+seek+read: {worst:.3f} s (target <= 0.5 s)")
    if not keep:
        path.unlink()


def bench_sim(folder: Path, repeats: int = 2) -> None:
    """Wall time of the real command, alternating with and without the onboard log."""
    repo = Path(__file__).resolve().parents[1]
    exe = Path(sys.executable).with_name("sitl")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "sitl"]
    cmd += ["sim", "--scenario", "paper-2", "--controller", "rdcdrc", "--log-dir", str(folder)]
    env = dict(os.environ, PYTHONPATH=str(repo))
    print("sitl sim --scenario paper-2 --controller rdcdrc (wall s, whole process):")
    times: dict[str, list[float]] = {"with the log": [], "--no-log": []}
    for _ in range(repeats):
        for name, extra in (("with the log", []), ("--no-log", ["--no-log"])):
            t0 = time.perf_counter()
            done = subprocess.run(cmd + extra, cwd=repo, env=env, capture_output=True, text=True)
            times[name].append(time.perf_counter() - t0)
            if done.returncode != 0:
                print(f"  failed: {done.stderr.strip().splitlines()[-1:]}")
                return
    for name, xs in times.items():
        runs = "  ".join(f"{x:.2f}" for x in xs)
        print(f"  {name:<13} {runs}   (best {min(xs):.2f}; budget 1.9 with the log)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hours", type=float, default=1.0, help="length of the synthetic GCS recording")
    parser.add_argument("--instants", type=int, default=5, help="random instants to seek to")
    parser.add_argument("--keep", metavar="DIR", help="write the files here and keep them")
    parser.add_argument("--no-onboard", action="store_true", help="skip the onboard log figures")
    parser.add_argument("--no-gcs", action="store_true", help="skip the GCS recording figures")
    parser.add_argument("--read", metavar="MCAP", type=Path, help="only time reading this (kept) recording")
    parser.add_argument("--sim", action="store_true", help="only time `sitl sim` with and without its log")
    parser.add_argument("--onboard-hours", type=float, default=0.0, metavar="H",
                        help="only write an H-hour onboard log (offline flights back to back), print its size "
                             "and time the 10 s window read (deleted afterwards unless --keep)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.keep) if args.keep else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        if args.sim:
            bench_sim(folder)
            return 0
        if args.onboard_hours > 0:
            bench_onboard_hour(folder, args.onboard_hours, args.instants, keep=bool(args.keep))
            return 0
        if not args.no_onboard and args.read is None:
            bench_onboard(folder)
        if not args.no_gcs:
            bench_gcs(args.hours, folder, args.instants, args.read)
    return 0


if __name__ == "__main__":
    sys.exit(main())
