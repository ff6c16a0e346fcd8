"""Cost of one closed-loop tick (controller + observer + mixer + plant) and of a 60 s offline run,
the compiled tick against the Python one, side by side in one run.

    python benchmarks/bench_step.py [--ticks 20000] [--rounds 3]
    python benchmarks/bench_step.py --reference TREE [--rounds 5]   # issue 20's ratios only

Prints median and p99 microseconds per tick for each controller on scenario 2's loads and a
gust, on either tick (`Vehicle(compiled=...)`), then `sitl sim --scenario paper-2` per
controller, `--tick python` and `--tick compiled` alternating, with and without the onboard
log: the command's wall time and its CPU time (user + system of the child). Target (issue 20):
the 60 s flight with its log <= 0.5x the plain-Python reference, without it <= 0.3x.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

from protocol.controllers import controllers
from protocol.params import ParamStore
from sitl.vehicle import compiled as compiled_tick
from sitl.vehicle.tick import Vehicle


def tick_costs_us(ctrl_type: int, ticks: int, compiled: bool) -> np.ndarray:
    v = Vehicle(ParamStore({"CTRL_TYPE": ctrl_type}), compiled=compiled)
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


def child_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def sim(name: str, tick: str | None, log_dir: str | None, tree: str | None = None) -> tuple[float, float]:
    """(wall s, CPU s) of one `sitl sim --scenario paper-2` process (tick None: the tree's default;
    tree: a checkout of another version, run with this interpreter and libraries)."""
    cmd = [sys.executable, "-m", "sitl", "sim", "--scenario", "paper-2", "--controller", name]
    cmd += ["--tick", tick] if tick is not None else []
    cmd += ["--log-dir", log_dir] if log_dir is not None else ["--no-log"]
    env = dict(os.environ, PYTHONPATH=tree) if tree is not None else None
    c0 = child_cpu_s()
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, env=env, cwd=tree)
    return time.perf_counter() - t0, child_cpu_s() - c0


def against_reference(tree: str, rounds: int) -> None:
    """Issue 20's ratios: RDCDRC's 60 s flight with and without its log, this tree against the
    plain-Python reference checked out at `tree`, alternating (CPU s; medians and ranges)."""
    print(f"60 s sitl sim --scenario paper-2 --controller rdcdrc, this tree vs {tree}, {rounds} rounds: CPU s")
    with tempfile.TemporaryDirectory() as d:
        for log_dir, what, target in ((d, "log on", 0.5), (None, "--no-log", 0.3)):
            got: dict[str, list[float]] = {"reference": [], "now": []}
            for _ in range(rounds):
                got["reference"].append(sim("rdcdrc", None, log_dir, tree)[1])
                got["now"].append(sim("rdcdrc", None, log_dir)[1])
            med = {k: float(np.median(v)) for k, v in got.items()}
            spans = {k: f"{med[k]:.2f} ({min(v):.2f}-{max(v):.2f})" for k, v in got.items()}
            print(f"  {what:<9} reference {spans['reference']}  now {spans['now']}  "
                  f"now / reference {med['now'] / med['reference']:.2f}x (target <= {target}x)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=3, help="sitl sim runs per tick and log setting (alternating)")
    ap.add_argument("--reference", metavar="TREE",
                    help="only the ratios to the plain-Python reference checked out at TREE (issue 20's targets)")
    args = ap.parse_args()
    if args.reference:
        against_reference(args.reference, args.rounds)
        return 0
    compiled_tick.warm_up()
    print(f"closed-loop tick (controller + observer + mixer + plant), {args.ticks} ticks, loads and gust on")
    specs = controllers()
    for spec in specs:
        name = spec.name
        for compiled in (False, True):
            c = tick_costs_us(spec.ctrl_type, args.ticks, compiled)
            print(f"  {name:<7} {'compiled' if compiled else 'python':<8} median {np.median(c):6.1f} us   "
                  f"p99 {np.percentile(c, 99):6.1f} us")
    print(f"60 s sitl sim --scenario paper-2, whole command, {args.rounds} rounds alternating: wall / CPU s")
    with tempfile.TemporaryDirectory() as d:
        for name in ("rdcdrc", "pid"):
            for log_dir, what in ((d, "log on"), (None, "--no-log")):
                got: dict[str, list[tuple[float, float]]] = {"python": [], "compiled": []}
                for _ in range(args.rounds):
                    for tick in ("python", "compiled"):
                        got[tick].append(sim(name, tick, log_dir))
                py_cpu = sorted(c for _, c in got["python"])
                co_cpu = sorted(c for _, c in got["compiled"])
                for tick in ("python", "compiled"):
                    runs = ", ".join(f"{w:.2f}/{c:.2f}" for w, c in got[tick])
                    print(f"  {name:<7} {what:<9} --tick {tick:<8} {runs}")
                ratio = co_cpu[len(co_cpu) // 2] / py_cpu[len(py_cpu) // 2]
                print(f"  {name:<7} {what:<9} compiled / python CPU, medians: {ratio:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
