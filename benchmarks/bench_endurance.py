"""Benchmark: endurance of a long real-time flight, `gcs fly` against the real-time SITL.

    python benchmarks/bench_endurance.py [--minutes 20] [--block-minutes 5] [--log-rate HZ] [--keep DIR]

It writes a scenario (docs/scenarios.md) of `--minutes` minutes: a slow roll and yaw sine
all along and, every 20 s, a `clear`, a hanging weight (10 s on, alternating arms) and
then an air-jet gust (blowing until the next cycle's `clear`). `--pile-up` leaves the
clears out: a gust then blows until the end of the flight (its jet speed decays to a
floor of 7 m/s, not to zero), so every 20 s one more jet acts and the plant's work per
tick grows with it; that is the scenario's meaning, not a leak. The real-time SITL runs as
a child (`python -m sitl --listen 127.0.0.1:0 --stats-json F --log-dir D`, onboard log
on); `gcs fly --connect ... --scenario F` flies it (recording on). Every 10 s the benchmark reads VmRSS from
/proc/PID/status of the SITL, the GCS and every descendant of either. When the GCS has
finished, the SITL gets SIGINT and writes its statistics; the once-a-second /fc/loop
records of its onboard log give tick cost and late ticks per minute.

Printed: per block (5 minutes by default; a quarter of the flight for runs under 10
minutes): each process's RSS at the block's end, the median of the per-second tick-cost
p50, late ticks; then the three verdicts of issue 13 item 4:
- RSS of every process flat over the second half: growth <= 2 MB (last sample minus
  the sample at half time, and the second half's peak minus that sample);
- tick cost p50 of the last block <= 1.2 x the first block;
- late ticks <= 0.2 % over the flight.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

SAMPLE_PERIOD_S = 10.0
EVENT_PERIOD_S = 20.0
RSS_FLAT_MB = 2.0
COST_RATIO_MAX = 1.2
LATE_PCT_MAX = 0.2
#: a 0.5 s gust's jet is at its floor speed (exactly) this long after it fires: 0.04 s opening,
#: then about 40 decay times (sitl/plant/disturbances.py)
GUST_FLOOR_S = 0.04 + 0.5 * 40.0


def scenario_toml(minutes: float, pile_up: bool = False) -> str:
    """The endurance scenario: sines all along, a weight and a gust every 20 s; each 20 s cycle
    begins with a `clear` (a gust blows until cleared: docs/scenarios.md) unless pile_up."""
    duration_s = minutes * 60.0
    lines = [
        'name = "endurance"',
        f'title = "Endurance: {minutes:g} min, a weight and a gust every 20 s"',
        f"duration_s = {duration_s:.1f}",
        "",
        "[[setpoint]]", 'axis = "roll"', 'kind = "sine"', "amplitude_deg = 5.0", "freq_hz = 0.05", "",
        "[[setpoint]]", 'axis = "yaw"', 'kind = "sine"', "amplitude_deg = 10.0", "freq_hz = 0.02", "",
    ]
    k = 0
    t = 5.0
    while t < duration_s - 10.0:
        arm = 0.1 if k % 2 == 0 else -0.1
        if k and not pile_up:
            lines += ["[[event]]", f"at_s = {t:.1f}", 'kind = "clear"', ""]
        lines += ["[[event]]", f"at_s = {t:.1f}", 'kind = "load"', "mass_kg = 0.1", "x_m = 0.0",
                  f"y_m = {arm}", "duration_s = 10.0", ""]
        lines += ["[[event]]", f"at_s = {t + 10.0:.1f}", 'kind = "gust"', "peak1_N = 0.6", "peak2_N = 0.4",
                  "decay_s = 0.5", ""]
        t += EVENT_PERIOD_S
        k += 1
    return "\n".join(lines)


def rss_mb(pid: int) -> float | None:
    """VmRSS of a process in MB (None when it is gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def descendants(pid: int) -> list[int]:
    """Every descendant of pid (through /proc/PID/task/TID/children)."""
    out: list[int] = []
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            tids = os.listdir(f"/proc/{p}/task")
        except OSError:
            continue
        for tid in tids:
            try:
                with open(f"/proc/{p}/task/{tid}/children") as f:
                    kids = [int(x) for x in f.read().split()]
            except OSError:
                continue
            out += kids
            todo += kids
    return out


def process_name(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().split(b"\0")
    except OSError:
        return str(pid)
    words = [a.decode(errors="replace") for a in argv if a]
    if "-m" in words:
        i = words.index("-m")
        if i + 1 < len(words):
            return words[i + 1]
    return os.path.basename(words[0]) if words else str(pid)


@dataclass
class RssSampler:
    """Samples VmRSS of the roots and their descendants every period_s on a thread."""

    roots: dict[str, int]
    period_s: float = SAMPLE_PERIOD_S
    #: (seconds since start, {label: MB})
    samples: list[tuple[float, dict[str, float]]] = field(default_factory=list)
    #: (seconds since start, 1-minute load average)
    loads: list[tuple[float, float]] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    t0: float = 0.0  #: time.monotonic() of the first sample (samples' times count from it)

    def sample(self, t0: float) -> None:
        row: dict[str, float] = {}
        self.loads.append((time.monotonic() - t0, os.getloadavg()[0]))
        for label, pid in self.roots.items():
            mb = rss_mb(pid)
            if mb is not None:
                row[label] = mb
            for child in descendants(pid):
                mb = rss_mb(child)
                if mb is not None:
                    row[f"{label}>{process_name(child)}[{child}]"] = mb
        self.samples.append((time.monotonic() - t0, row))

    def start(self) -> None:
        t0 = self.t0 = time.monotonic()

        def loop() -> None:
            self.sample(t0)
            while not self._stop.wait(self.period_s):
                self.sample(t0)

        self._thread = threading.Thread(target=loop, name="rss-sampler", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()


def loop_records(log_path: Path) -> list[dict]:
    """The /fc/loop records of an onboard log, in time order."""
    from logio.reader import iter_messages
    from protocol.logschema import TOPIC_LOOP

    return [dict(p) for _, _, _, p in iter_messages(log_path, TOPIC_LOOP) if isinstance(p, dict)]


def arming_ns(log_path: Path, from_ns: int, within_s: float = 60.0) -> int | None:
    """Vehicle time of the first /fc/control tick with a control output (the flight's start),
    looking within_s from from_ns (the chunk index makes this a short read)."""
    from logio.reader import iter_messages
    from protocol.logschema import TOPIC_CONTROL

    for _, t, _, p in iter_messages(log_path, TOPIC_CONTROL, from_ns, from_ns + int(within_s * 1e9)):
        if isinstance(p, dict) and any(p.get("u_D") or ()):
            return int(t)
    return None


def rss_at(samples: list[tuple[float, dict[str, float]]], label: str, t_s: float) -> float | None:
    """The label's last sample at or before t_s (the first one if none)."""
    best = None
    for t, row in samples:
        if label in row and (t <= t_s or best is None):
            best = row[label]
        if t > t_s and best is not None:
            break
    return best


def _interrupt(proc: subprocess.Popen, timeout_s: float) -> None:
    """SIGINT (each program closes its logs on it), then SIGKILL after timeout_s."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def run(args: argparse.Namespace, workdir: Path) -> int:
    minutes = float(args.minutes)
    duration_s = minutes * 60.0
    scen = workdir / "endurance.toml"
    scen.write_text(scenario_toml(minutes, args.pile_up))
    logs = workdir / "logs"
    logs.mkdir(exist_ok=True)
    stats_path = workdir / "sitl-stats.json"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.update(dict(kv.split("=", 1) for kv in args.child_env))
    run_mod = [sys.executable, args.child_wrapper] if args.child_wrapper else [sys.executable, "-m"]
    sitl_cmd = [*run_mod, "sitl", "--listen", "127.0.0.1:0", "--stats-json", str(stats_path),
                "--log-dir", str(logs), "--log-rate", str(args.log_rate), *args.sitl_arg]
    sitl_err = open(workdir / "sitl.stderr", "w")
    sitl = subprocess.Popen(sitl_cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=sitl_err, text=True, env=env)
    gcs: subprocess.Popen[str] | None = None
    sampler: RssSampler | None = None
    try:
        assert sitl.stdout is not None
        line = sitl.stdout.readline().split()
        listening_s = time.monotonic()  # about the vehicle clock's 0 (the SITL starts it as it binds)
        if not line:
            sys.stderr.write(f"bench_endurance: the SITL did not start; see {workdir / 'sitl.stderr'}\n")
            return 1
        addr = line[-1]
        gcs_cmd = [*run_mod, "gcs", "fly", "--connect", f"udpout:{addr}", "--scenario", str(scen),
                   "--log-dir", str(logs), "--no-progress", "--json"]
        with open(workdir / "gcs.stdout", "w") as gout, open(workdir / "gcs.stderr", "w") as gerr:
            gcs = subprocess.Popen(gcs_cmd, cwd=REPO, stdout=gout, stderr=gerr, text=True, env=env)
            sampler = RssSampler({"sitl": sitl.pid, "gcs": gcs.pid}, period_s=args.sample_s)
            sampler.start()
            t0 = time.monotonic()
            try:
                rc = gcs.wait(timeout=duration_s + 120.0)
            except subprocess.TimeoutExpired:
                sys.stderr.write("bench_endurance: gcs fly did not finish in time\n")
                return 1
            wall_s = time.monotonic() - t0
        sampler.stop()
        if rc != 0:
            sys.stderr.write(f"bench_endurance: gcs fly exited with {rc}; see {workdir / 'gcs.stderr'}\n")
            return 1
    finally:
        if sampler is not None:
            sampler.stop()
        if gcs is not None:
            _interrupt(gcs, 30.0)
        _interrupt(sitl, 60.0)
        sitl_err.close()
    stats = json.loads(stats_path.read_text())
    onboard = Path(stats["onboard_log"]["path"])
    report(args, sampler, loop_records(onboard), stats, wall_s, onboard, sampler.t0 - listening_s)
    return 0


def report(args: argparse.Namespace, sampler: RssSampler, loops: list[dict], stats: dict, wall_s: float,
           onboard: Path, sampler_lag_s: float = 0.0) -> None:
    """sampler_lag_s: the samples' time 0 after the vehicle clock's 0 (s), to tell the samples taken
    in the flight from those after it (the GCS's own report work once it has landed)."""
    minutes = float(args.minutes)
    block_min = args.block_minutes or (5.0 if minutes >= 10 else minutes / 4.0)
    duration_s = minutes * 60.0
    samples = sampler.samples
    labels: list[str] = []
    for _, row in samples:
        labels += [k for k in row if k not in labels]
    # /fc/loop t_ns is vehicle time since boot; blocks count from arming (the scenario's clock)
    t_first = loops[0]["t_ns"] if loops else 0
    t_arm = arming_ns(onboard, t_first)
    if t_arm is not None:
        t_first = t_arm
    nblocks = max(1, int(round(duration_s / (block_min * 60.0))))
    print(f"endurance: {minutes:g} min real-time flight, a weight and a gust every {EVENT_PERIOD_S:.0f} s; "
          f"gcs fly {wall_s:.0f} s wall; {os.cpu_count()} CPUs; load average {os.getloadavg()[0]:.2f} at the end")
    size_mb = onboard.stat().st_size / 1e6
    span_h = (loops[-1]["t_ns"] - loops[0]["t_ns"]) / 3.6e12 if len(loops) > 1 else float("nan")
    print(f"onboard log {size_mb:.1f} MB at --log-rate {args.log_rate} Hz, {len(loops)} /fc/loop records: "
          f"{size_mb / span_h:.0f} MB per hour of real time (the target of issue 20: <= 150 MB/h)")
    head = f"{'block (min)':<12}" + "".join(f"{lab[:24]:>26}" for lab in labels)
    head += f"{'cost p50 us':>12}{'min p50':>8}{'late':>7}{'late %':>8}{'load':>6}"
    print("RSS in MB at the block's end; tick cost: median (and lowest) of the per-second p50s; "
          "load: mean 1-minute load average over the block")
    print(head)
    block_cost: list[float] = []
    block_low: list[float] = []
    total_late = 0
    total_ticks = 0
    for b in range(nblocks):
        lo_s = b * block_min * 60.0
        hi_s = min(duration_s, (b + 1) * block_min * 60.0)
        recs = [r for r in loops if lo_s <= (r["t_ns"] - t_first) / 1e9 < hi_s]
        p50 = statistics.median(r["tick_cost_p50_us"] for r in recs) if recs else float("nan")
        late = sum(int(r.get("late_ticks", 0)) for r in recs)
        ticks = sum(int(r.get("ticks", 0)) for r in recs)
        low = min(r["tick_cost_p50_us"] for r in recs) if recs else float("nan")
        block_low.append(low)
        loads = [la for t, la in sampler.loads if lo_s <= t < hi_s + 1.0]
        load = statistics.fmean(loads) if loads else float("nan")
        block_cost.append(p50)
        total_late += late
        total_ticks += ticks
        row = f"{lo_s / 60:>4.1f}-{hi_s / 60:<7.1f}"
        for lab in labels:
            mb = rss_at(samples, lab, hi_s)
            row += f"{'-' if mb is None else f'{mb:.1f}':>26}"
        row += f"{p50:>12.1f}{low:>8.1f}{late:>7}{100 * late / max(1, ticks):>8.3f}{load:>6.2f}"
        print(row)
    if args.per_minute:
        print(f"{'minute':<8}{'cost p50 us':>12}{'late':>7}")
        for m in range(int(minutes)):
            recs = [r for r in loops if m * 60 <= (r["t_ns"] - t_first) / 1e9 < (m + 1) * 60]
            if recs:
                print(f"{m:<8}{statistics.median(r['tick_cost_p50_us'] for r in recs):>12.1f}"
                      f"{sum(int(r.get('late_ticks', 0)) for r in recs):>7}")
    half = duration_s / 2.0
    # the RSS samples taken in the flight: from arming (vehicle time) to the scenario's end, in the
    # sampler's time; a sample after it sees the GCS building its results, not the flight
    arm_s = (t_first / 1e9 - sampler_lag_s) if t_arm is not None else 0.0
    in_flight = [(t - arm_s, row) for t, row in samples if t - arm_s <= duration_s + 1.0]
    after = [(t - arm_s, row) for t, row in samples if t - arm_s > duration_s + 1.0]
    if after:
        print(f"RSS after the flight's end ({len(after)} sample(s), not judged): "
              + ", ".join(f"{lab} {mb:.1f} MB" for lab, mb in after[-1][1].items() if ">" not in lab))
    samples = in_flight
    ok_all = True
    print("verdicts:")
    for lab in labels:
        if ">" in lab:
            alive = [row[lab] for t, row in samples if lab in row]
            if len(alive) < 3:
                continue  # a short-lived child
        at_half = rss_at(samples, lab, half)
        late_vals = [row[lab] for t, row in samples if t >= half and lab in row]
        if at_half is None or not late_vals:
            continue
        growth = late_vals[-1] - at_half
        peak = max(late_vals) - at_half
        ok = max(growth, peak) <= RSS_FLAT_MB
        ok_all &= ok
        print(f"  RSS {lab}: {at_half:.1f} MB at {half / 60:g} min -> {late_vals[-1]:.1f} MB at the end "
              f"(+{growth:.2f} MB, peak +{peak:.2f} MB): {'PASS' if ok else 'FAIL'} (<= {RSS_FLAT_MB:g} MB)")
    ratio = block_cost[-1] / block_cost[0] if block_cost and block_cost[0] > 0 else float("nan")
    ok = ratio <= COST_RATIO_MAX
    ok_all &= ok
    print(f"  tick cost p50: first block {block_cost[0]:.1f} us, last block {block_cost[-1]:.1f} us, "
          f"ratio {ratio:.2f}: {'PASS' if ok else 'FAIL'} (<= {COST_RATIO_MAX}); lowest per-second p50 "
          f"{block_low[0]:.1f} -> {block_low[-1]:.1f} us (ratio {block_low[-1] / block_low[0]:.2f}, the least "
          "loaded second of each block)")
    loop = stats.get("loop", {})
    late_pct = 100.0 * total_late / max(1, total_ticks)
    ok = late_pct <= LATE_PCT_MAX
    ok_all &= ok
    print(f"  late ticks: {total_late} of {total_ticks} ({late_pct:.3f} %; whole run incl. before arming "
          f"{100 * loop.get('late_fraction', 0.0):.3f} %, tick cost p50 {loop.get('tick_cost_p50_us', 0.0):.1f} us): "
          f"{'PASS' if ok else 'FAIL'} (<= {LATE_PCT_MAX} %)")
    ob = stats.get("onboard_log", {})
    print(f"  onboard log: {ob.get('ticks', 0)} ticks, {ob.get('chunks', 0)} chunks, {ob.get('dropped', 0)} dropped; "
          f"{'all PASS' if ok_all else 'some FAIL'}")


def jets_cost(repeat: int, ticks: int) -> int:
    """The vehicle tick's cost with 0, 15, 30 and 60 gusts blowing (what --pile-up accumulates
    over 5, 10 and 20 minutes), in one process, the variants alternating, `repeat` rounds. The
    gusts are measured at their floor, as --pile-up has them (each fired 20 s after the last: its
    jet is at the floor speed when the next one comes), so ticks run past the last one's floor."""
    from sitl.vehicle.tick import Vehicle

    counts = (0, 15, 30, 60)
    vehicles = {}
    for n in counts:
        v = Vehicle()
        v.arm()
        for _ in range(n):
            v.add_gust(0.6, 0.4, 0.5)
            for _ in range(50):
                v.tick()
        for _ in range(int(round(GUST_FLOOR_S * 1000)) + 2000):  # every jet at its floor
            v.tick()
        vehicles[n] = v
    per_tick: dict[int, list[float]] = {n: [] for n in counts}
    for _ in range(repeat):
        for n in counts:
            v = vehicles[n]
            t0 = time.perf_counter_ns()
            for _ in range(ticks):
                v.tick()
            per_tick[n].append((time.perf_counter_ns() - t0) / ticks / 1000.0)
    print(f"vehicle tick cost with gusts blowing ({repeat} rounds of {ticks} ticks, alternating; "
          f"load average {os.getloadavg()[0]:.2f})")
    base = statistics.median(per_tick[0])
    for n in counts:
        med = statistics.median(per_tick[n])
        print(f"  {n:>3} jets: median {med:6.1f} us/tick (spread {min(per_tick[n]):.1f}-{max(per_tick[n]):.1f}), "
              f"{med / base:.2f}x none")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=20.0, help="flight length in minutes (default 20)")
    ap.add_argument("--block-minutes", type=float, default=0.0,
                    help="table block length (default 5; a quarter of the flight under 10 minutes)")
    ap.add_argument("--sample-s", type=float, default=SAMPLE_PERIOD_S, help="RSS sampling period (default 10 s)")
    ap.add_argument("--per-minute", action="store_true", help="also print tick cost and late ticks per minute")
    ap.add_argument("--pile-up", action="store_true",
                    help="no `clear` between cycles: every gust keeps blowing, one more jet each 20 s")
    ap.add_argument("--log-rate", type=int, default=1000, metavar="HZ",
                    help="the SITL's --log-rate (default 1000: every tick)")
    ap.add_argument("--sitl-arg", action="append", default=[], help="extra argument for the SITL (repeatable)")
    ap.add_argument("--child-env", action="append", default=[], metavar="NAME=VALUE",
                    help="environment variable for both children (repeatable)")
    ap.add_argument("--child-wrapper", default=None, help=argparse.SUPPRESS)  # a script that runs `MODULE args`
    ap.add_argument("--keep", type=Path, default=None, help="keep the scenario, logs and outputs in DIR")
    ap.add_argument("--jets-cost", action="store_true",
                    help="only time the vehicle tick with 0/15/30/60 gusts blowing (in process), then exit")
    args = ap.parse_args(argv)
    if args.jets_cost:
        return jets_cost(repeat=5, ticks=3000)
    if args.minutes <= 0.5:
        ap.error("--minutes must be > 0.5")
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
        return run(args, args.keep)
    with tempfile.TemporaryDirectory() as d:
        return run(args, Path(d))


if __name__ == "__main__":
    sys.exit(main())
