"""Cost of one closed-loop tick (controller + observer + mixer + plant) and of a 60 s offline run.

    python benchmarks/bench_step.py [--ticks 20000]

Prints median and p99 microseconds per tick for each controller on scenario 2's
loads, then the wall time of `sitl sim --scenario paper-2` per controller (the
onboard log written as well). Target: <= 20 us median per tick, a 60 s scenario in <= 2 s.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time

import numpy as np

from protocol.controllers import controllers
from protocol.params import ParamStore
from sitl.vehicle.tick import Vehicle


def tick_costs_us(ctrl_type: int, ticks: int) -> np.ndarray:
    v = Vehicle(ParamStore({"CTRL_TYPE": ctrl_type}))
    v.set_reference((0.05, -0.05, 0.1))
    v.arm()
    v.add_load(0.1, 0.0, 0.1, 0.0)
    v.add_load(0.2, 0.1, 0.0, 0.0)
    v.add_gust(0.6, 0.4, 2.0)
    for _ in range(1000):  # warm up
        v.tick()
    out = np.empty(ticks)
    clock = time.perf_counter_ns
    tick = v.tick
    for i in range(ticks):
        t0 = clock()
        tick()
        out[i] = clock() - t0
    return out / 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20000)
    args = ap.parse_args()
    print(f"closed-loop tick (controller + observer + mixer + plant), {args.ticks} ticks, loads and gust on")
    specs = controllers()
    for spec in specs:
        name = spec.name
        c = tick_costs_us(spec.ctrl_type, args.ticks)
        print(f"  {name:<7} median {np.median(c):6.1f} us   p99 {np.percentile(c, 99):6.1f} us")
    print("60 s sitl sim --scenario paper-2 (with onboard log), wall time of the whole command:")
    with tempfile.TemporaryDirectory() as d:
        for name in (spec.name for spec in specs):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "sitl", "sim", "--scenario", "paper-2", "--controller", name,
                            "--log-dir", d], check=True, capture_output=True)
            wall = time.perf_counter() - t0
            print(f"  {name:<7} {wall:5.2f} s  ({60 / wall:4.0f}x real time)")
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "sitl", "sim", "--scenario", "paper-2", "--controller", name,
                            "--no-log"], check=True, capture_output=True)
            wall = time.perf_counter() - t0
            print(f"  {name:<7} {wall:5.2f} s  without the log")
    return 0


if __name__ == "__main__":
    sys.exit(main())
