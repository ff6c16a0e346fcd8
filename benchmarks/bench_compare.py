"""Benchmark: `gcs compare --lockstep` against `sitl sim --compare`, side by side in one run.

    python benchmarks/bench_compare.py [--rounds 3] [--scenario paper-2] [--controllers pid,cdrc,rdcdrc]

Both with their default logs, as the README runs them: `gcs compare --scenario S --lockstep`
(three recordings, one embedded SITL a flight with its onboard log, flown side by side) and
`sitl sim --scenario S --compare` (three offline runs side by side, one process per core, each
with its onboard log), process start to exit, each in a fresh folder. The two alternate within
a round (a, b; then b, a), `--rounds` times; each line gives both wall times, their ratio, the
CPU seconds of each process tree (user + system, its children included) and the load average
after it; the summary gives the medians and the median ratio (the target: at most 1.5).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
ENV = dict(os.environ, PYTHONPATH=str(REPO))
TARGET_RATIO = 1.5


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(cmd: list[str]) -> tuple[float, float]:
    """(wall s, CPU s of the process tree) of one command run to its end in a fresh folder; exits on a failure."""
    with tempfile.TemporaryDirectory(prefix="bench-compare-") as tmp:
        cpu0 = _children_cpu_s()
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=tmp, env=ENV, capture_output=True, text=True, timeout=900,
                              stdin=subprocess.DEVNULL)
        wall_s = time.perf_counter() - t0
        cpu_s = _children_cpu_s() - cpu0
    if proc.returncode != 0:
        sys.stderr.write(f"bench_compare: `{' '.join(cmd)}` exited {proc.returncode}:\n{proc.stderr[-2000:]}\n")
        raise SystemExit(1)
    return wall_s, cpu_s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--scenario", default="paper-2")
    ap.add_argument("--controllers", default="pid,cdrc,rdcdrc")
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds: at least 1")
    gcs = [str(BIN / "gcs"), "compare", "--scenario", args.scenario, "--controllers", args.controllers,
           "--lockstep", "--no-progress"]
    sitl = [str(BIN / "sitl"), "sim", "--scenario", args.scenario, "--compare", "--controllers", args.controllers]
    print(f"gcs compare --lockstep vs sitl sim --compare, {args.scenario}, {args.controllers}, "
          f"{os.cpu_count()} CPUs, {args.rounds} rounds")
    print(f"{'round':>5}  {'gcs s':>7}  {'sitl s':>7}  {'ratio':>6}  {'gcs cpu s':>9}  {'sitl cpu s':>10}  load")
    rows = []
    for i in range(args.rounds):
        first_gcs = i % 2 == 0
        a = timed(gcs if first_gcs else sitl)
        b = timed(sitl if first_gcs else gcs)
        (g_wall, g_cpu), (s_wall, s_cpu) = (a, b) if first_gcs else (b, a)
        rows.append((g_wall, s_wall, g_cpu, s_cpu))
        print(f"{i + 1:>5}  {g_wall:7.2f}  {s_wall:7.2f}  {g_wall / s_wall:6.2f}  {g_cpu:9.2f}  {s_cpu:10.2f}  "
              f"{loadavg()}", flush=True)
    g = statistics.median(r[0] for r in rows)
    s = statistics.median(r[1] for r in rows)
    ratio = statistics.median(r[0] / r[1] for r in rows)
    print(f"median  {g:7.2f}  {s:7.2f}  {ratio:6.2f}  {statistics.median(r[2] for r in rows):9.2f}  "
          f"{statistics.median(r[3] for r in rows):10.2f}  (target: ratio <= {TARGET_RATIO:g}: "
          f"{'met' if ratio <= TARGET_RATIO else 'NOT met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
