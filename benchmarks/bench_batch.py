"""Batch stepper throughput and its agreement with the scalar tick (docs/batch.md).

    python benchmarks/bench_batch.py [--sizes 1,100,1000,10000] [--ticks 2000] [--threads 2] [--sample 3]

For each N: N vehicles with random parameter draws (controller, gains, inertia scale, rotor
lag, noise, seeds, a load each), flown together by sitl.studies.batch.BatchStepper for --ticks ticks
of a step reference, timed (noise drawing included, the first, compiling call excluded); then
--sample of them flown again by the scalar sitl.vehicle.tick.Vehicle over the same ticks, and the
largest difference of the true attitude at any tick reported. Prints one line per N:

    N vehicles, X vehicle-steps/s, max deviation from the scalar tick Y rad

and under it a `#` line with both paths' vehicle-steps per CPU second (process time, all
threads; the scalar figure from the sample's flights), which the machine's load moves less.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.studies.batch.draws import random_fleet, scalar_truth, step_reference  # noqa: E402
from sitl.studies.batch.stepper import BatchStepper  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="1,100,1000,10000")
    ap.add_argument("--ticks", type=int, default=2000, help="ticks flown per size (default 2000: 2 s)")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--sample", type=int, default=3, help="vehicles checked against the scalar tick per size")
    ap.add_argument("--seed", type=int, default=13)
    args = ap.parse_args()
    ref = step_reference(args.ticks)
    warm = random_fleet(2, np.random.default_rng(0), args.ticks)
    BatchStepper(warm.constants, warm.loads).run(ref[:10])  # compile (or load the cache) outside the timing
    print(f"# {args.ticks} ticks each, {args.threads} threads, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f} at start", flush=True)
    rng = np.random.default_rng(args.seed)
    for n in (int(s) for s in args.sizes.split(",")):
        fleet = random_fleet(n, rng, args.ticks)
        sample = sorted({int(i) for i in rng.choice(n, size=min(n, args.sample), replace=False)})
        stepper = BatchStepper(fleet.constants, fleet.loads, record=sample, record_ticks=args.ticks,
                               threads=args.threads)
        t0 = time.perf_counter()
        c0 = time.process_time()
        stepper.run(ref)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        dev = 0.0
        s0 = time.process_time()
        for i, v in enumerate(sample):
            truth = scalar_truth(fleet.params[v], fleet.constants[v].row, fleet.loads[v], ref)
            dev = max(dev, float(np.max(np.abs(stepper.records[i, :, 6:9] - truth))))
        scalar_cpu = (time.process_time() - s0) / (len(sample) * args.ticks)
        print(f"{n} vehicles, {n * args.ticks / wall:.0f} vehicle-steps/s, "
              f"max deviation from the scalar tick {dev:.3g} rad", flush=True)
        print(f"#   per CPU second: batch {n * args.ticks / cpu:.0f}, scalar Vehicle.tick {1.0 / scalar_cpu:.0f} "
              f"vehicle-steps ({scalar_cpu * n * args.ticks / cpu:.0f}x); load average {os.getloadavg()[0]:.2f}",
              flush=True)
    print(f"# load average {os.getloadavg()[0]:.2f} at end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
