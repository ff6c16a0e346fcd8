"""What a SITL process costs before it flies: the compiled tick's warm-up and a short `sitl sim`,
side by side in one run (docs/benchmarks.md, "Starting a SITL").

    python benchmarks/bench_start.py [--rounds 5]

Each figure is the CPU time (user + system) of a fresh process, the variants alternating round
by round: importing numba and loading the compiled tick from its cache with numba's linear
algebra registered (`warm_up()`, what a library caller gets) and without it (`warm_up(blas=False)`,
what the `sitl` entry points do); then `sitl sim` of a 0.2 s scenario with `--tick python` and
`--tick compiled`, the whole command.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

WARM = "from sitl.vehicle import compiled; compiled.warm_up(blas={blas})"


def child_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_cpu_s(cmd: list[str], cwd: Path) -> float:
    c0 = child_cpu_s()
    subprocess.run(cmd, cwd=cwd, check=True, capture_output=True)
    return child_cpu_s() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    repo = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        short = Path(tmp) / "short.toml"
        short.write_text('name = "short"\nduration_s = 0.2\n')
        variants = {
            "warm_up() (numba's linear algebra too)": [sys.executable, "-c", WARM.format(blas=True)],
            "warm_up(blas=False) (the entry points)": [sys.executable, "-c", WARM.format(blas=False)],
            "sitl sim 0.2 s --tick python": [sys.executable, "-m", "sitl", "sim", "--scenario", str(short),
                                             "--controller", "rdcdrc", "--no-log", "--tick", "python"],
            "sitl sim 0.2 s --tick compiled": [sys.executable, "-m", "sitl", "sim", "--scenario", str(short),
                                               "--controller", "rdcdrc", "--no-log", "--tick", "compiled"],
        }
        run_cpu_s(variants["sitl sim 0.2 s --tick compiled"], repo)  # the cache filled before the first round
        cpu: dict[str, list[float]] = {name: [] for name in variants}
        for _ in range(args.rounds):
            for name, cmd in variants.items():
                cpu[name].append(run_cpu_s(cmd, repo))
    print(f"# {args.rounds} rounds, variants alternating; CPU seconds of the whole process")
    for name, xs in cpu.items():
        print(f"{name:42s} median {statistics.median(xs):.3f} s  range {min(xs):.3f}-{max(xs):.3f}")


if __name__ == "__main__":
    main()
