"""The batch stepper beside a peer: crazyflow's vehicle-steps per second on this machine, and
ours in the same run (docs/benchmarks.md, "The batch stepper").

crazyflow (JAX, and MuJoCo's MJX for its scene) is never a dependency of this project: install
it in a virtual environment of its own and run this script with that environment's Python,
naming ours with --rdcdrc-python, so both figures come from one run, alternating:

    python3 -m venv ../cf-venv && ../cf-venv/bin/pip install crazyflow
    ../cf-venv/bin/python benchmarks/bench_peer_crazyflow.py --rdcdrc-python .venv/bin/python \
        [--sizes 1,1000,10000] [--steps 1000] [--rounds 2]

A crazyflow vehicle-step is one 1 kHz physics step of one drone (`Sim(freq=1000)`, its default
first-principles dynamics, explicit Euler) under its attitude controller at 500 Hz, a constant
attitude command, on the CPU; the first two calls (JAX compiles on both) are left out and the data are waited
for (`jax.block_until_ready`) before the clock stops. Ours is `benchmarks/bench_batch.py` at the
same N and number of ticks (one 1 kHz tick: sensors, the law, the mixer, the motors, the rig and
RK4), run as a subprocess. The two are not the same model: the figure compares what each
stepper does per simulated millisecond of one vehicle, not their physics.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def crazyflow_steps_per_s(n: int, steps: int) -> float:
    import jax
    import numpy as np
    from crazyflow.control import Control
    from crazyflow.sim import Sim

    sim = Sim(n_worlds=n, n_drones=1, control=Control.attitude, freq=1000, attitude_freq=500, device="cpu")
    cmd = np.zeros((n, 1, 4))
    cmd[..., 3] = 0.3  # collective thrust (N), about a Crazyflie's hover
    sim.attitude_control(cmd)
    for _ in range(2):  # JAX compiles on the first call and again on the second (the data's flags change)
        sim.step(steps)
        jax.block_until_ready(sim.data)
    t0 = time.perf_counter()
    sim.step(steps)
    jax.block_until_ready(sim.data)
    return n * steps / (time.perf_counter() - t0)


def ours_steps_per_s(python: str, n: int, steps: int) -> float:
    out = subprocess.run([python, str(REPO / "benchmarks" / "bench_batch.py"), "--sizes", str(n), "--ticks",
                          str(steps), "--sample", "1"], cwd=REPO, check=True, capture_output=True, text=True).stdout
    found = re.search(r"^\d+ vehicles, (\d+) vehicle-steps/s", out, re.M)
    if found is None:
        raise SystemExit(f"error: bench_batch.py printed no figure:\n{out}")
    return float(found.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rdcdrc-python", required=True, help="the Python of this project's environment")
    ap.add_argument("--sizes", default="1,1000,10000")
    ap.add_argument("--steps", type=int, default=1000, help="steps (ms of vehicle time) timed per size")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    os.chdir(tempfile.mkdtemp(prefix="bench-peer-"))  # MuJoCo writes MUJOCO_LOG.TXT where it runs
    with open("/proc/loadavg") as f:
        load = f.read().split()[0]
    print(f"# {args.steps} steps each, {args.rounds} rounds alternating, load average {load} at start")
    for n in sizes:
        peer, ours = [], []
        for _ in range(args.rounds):
            peer.append(crazyflow_steps_per_s(n, args.steps))
            ours.append(ours_steps_per_s(args.rdcdrc_python, n, args.steps))
        p, o = statistics.median(peer), statistics.median(ours)
        print(f"N = {n}: crazyflow {p / 1e6:.3f} M vehicle-steps/s ({min(peer) / 1e6:.3f}-{max(peer) / 1e6:.3f}), "
              f"rdcdrc batch {o / 1e6:.3f} M ({min(ours) / 1e6:.3f}-{max(ours) / 1e6:.3f}): ours / theirs {o / p:.2f}")


if __name__ == "__main__":
    main()
