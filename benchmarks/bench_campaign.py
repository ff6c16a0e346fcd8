"""Campaign throughput: runs per minute with 1 worker and with 2 workers, side by side.

    python benchmarks/bench_campaign.py [--scenario paper-2] [--seeds 4] [--repeat 1] [--preset-file F]

Flies the same campaign (pid, cdrc, rdcdrc x the seeds, paper preset, no varied values:
3 x 4 = 12 runs of paper-2 by default) through the campaign's own executor
(sitl.studies.campaign.execute.run_local, as `sitl campaign` does) with 1 and then 2 processes,
alternating when repeated, prints runs per minute, seconds per run, the speed-up and the
workers' CPU seconds per run, and checks that both gave the same runs.csv bytes. The
machine's load decides the wall figures: say what else ran. --preset-file F puts F's
values under every run (presets/hard-plant.toml: the hard plant's cost).
"""

from __future__ import annotations

import argparse
import io
import os
import resource
import statistics
import time

from protocol.presets import load_preset_file
from protocol.scenario import load_scenario
from sitl.studies.campaign.execute import RowSink, run_local
from sitl.studies.campaign.spec import expand_runs, parse_spec


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper-2")
    ap.add_argument("--seeds", type=int, default=4, help="seeds per controller (default 4: 12 runs)")
    ap.add_argument("--repeat", type=int, default=1, help="measure each worker count this many times")
    ap.add_argument("--workers", default="1,2", help="worker counts to compare (default 1,2)")
    ap.add_argument("--preset-file", default=None, help="a preset file's values under every run")
    ap.add_argument("--paths", default="batch", help="scalar, batch (the batch stepper where it applies, "
                    "docs/batch.md) or both, comma-separated, alternated in one run (default batch)")
    args = ap.parse_args()
    base = dict(load_preset_file(args.preset_file).values) if args.preset_file else {}
    text = (f'scenario = "{args.scenario}"\ncontrollers = ["pid", "cdrc", "rdcdrc"]\n'
            f"seeds = {{first = 1, count = {args.seeds}}}\n")
    spec = parse_spec(text, "<bench>")
    runs = expand_runs(spec)
    scenario = load_scenario(args.scenario)
    counts = [(path, int(w)) for path in args.paths.split(",") for w in args.workers.split(",")]
    walls: dict[tuple[str, int], list[float]] = {w: [] for w in counts}
    cpus: dict[tuple[str, int], list[float]] = {w: [] for w in counts}
    outputs: dict[tuple[str, int], str] = {}
    under = f"under {args.preset_file}, " if args.preset_file else ""
    print(f"campaign throughput: {len(runs)} runs of {scenario.name} ({scenario.duration_s:g} s each), {under}"
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start")
    for _ in range(args.repeat):
        for w in counts:
            buf = io.StringIO()
            sink = RowSink(buf, spec.varied_names, runs)
            t0 = time.perf_counter()
            cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            run_local(runs, scenario, base, w[1], sink.add, batch=w[0] == "batch")  # the workers are reaped
            walls[w].append(time.perf_counter() - t0)
            cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus[w].append((cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime))
            sink.close()
            outputs[w] = buf.getvalue()
    first = statistics.median(walls[counts[0]])
    print(f"{'path':>6} {'workers':>8} {'wall s':>14} {'runs/min':>10} {'s/run':>7} {'speed-up':>9} {'CPU s/run':>10}")
    for w in counts:
        med = statistics.median(walls[w])
        spread = f"{min(walls[w]):.1f}-{max(walls[w]):.1f}" if len(walls[w]) > 1 else f"{med:.1f}"
        cpu = statistics.median(cpus[w]) / len(runs)
        print(f"{w[0]:>6} {w[1]:>8} {spread:>14} {len(runs) / med * 60:>10.1f} {med / len(runs):>7.2f} "
              f"{first / med:>8.2f}x {cpu:>10.2f}")
    print("CPU s/run: the worker processes' user + system time per run (the load of other programs "
          "does not count in it)")
    same = len(set(outputs.values())) == 1
    print(f"runs.csv identical across paths and worker counts: {'yes' if same else 'NO'}; "
          f"load average {os.getloadavg()[0]:.2f} at end")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
