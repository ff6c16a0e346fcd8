"""What a SITL process costs before it flies: the compiled tick's warm-up and a short `sitl sim`,
side by side in one run (docs/benchmarks.md, "Starting a SITL").

    python benchmarks/bench_start.py [--rounds 5] [--long]

Each figure is the CPU time (user + system) of a fresh process, the variants alternating round
by round: loading the compiled tick as the ahead-of-time module (`warm_up()`, the default), and
from numba's JIT cache (`RDCDRC_AOT=0`'s path) with numba's linear algebra registered
(`warm_up(aot=False)`) and without it (`warm_up(blas=False, aot=False)`); then `sitl sim` of a
0.2 s scenario with `--tick python`, `--tick compiled` and `--tick compiled` with
`RDCDRC_AOT=0`, the whole command; and the batch kernel's load with one two-tick run, from the
ahead-of-time module and from numba's JIT cache. `--long` adds a 60 s `sitl sim --scenario paper-2` (onboard
log on) on either compiled tick.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

WARM = "from sitl.vehicle import compiled; compiled.warm_up({args})"
#: the batch kernel's load in a fresh process (sitl.studies.batch.kernel.chunk_kernel), then one short run
BATCH = ("from sitl.studies.batch.stepper import BatchStepper, LoadSpec; "
         "from sitl.vehicle.rows import vehicle_constants; from protocol.params import ParamStore; import numpy as np; "
         "BatchStepper([vehicle_constants(ParamStore().as_dict())], [[LoadSpec(0.1, 0.0, 0.1, 0)]], "
         "aot={aot}).run(np.zeros((2, 3)))")


def child_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_cpu_s(cmd: list[str], cwd: Path, env: dict[str, str] | None = None) -> float:
    c0 = child_cpu_s()
    subprocess.run(cmd, cwd=cwd, check=True, capture_output=True, env=env)
    return child_cpu_s() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--long", action="store_true", help="also a 60 s paper-2 flight on either compiled tick")
    args = ap.parse_args()
    repo = Path(__file__).resolve().parents[1]
    env = {k: v for k, v in os.environ.items() if k not in ("RDCDRC_TICK", "RDCDRC_AOT")}
    jit_env = dict(env, RDCDRC_AOT="0")
    with tempfile.TemporaryDirectory() as tmp:
        short = Path(tmp) / "short.toml"
        short.write_text('name = "short"\nduration_s = 0.2\n')
        sim = [sys.executable, "-m", "sitl", "sim", "--controller", "rdcdrc"]
        variants: dict[str, tuple[list[str], dict[str, str]]] = {
            "warm_up() (the ahead-of-time module)": ([sys.executable, "-c", WARM.format(args="")], env),
            "batch kernel, one thread (the ahead-of-time module)":
                ([sys.executable, "-c", BATCH.format(aot=True)], env),
            "batch kernel, aot=False (numba's JIT cache)": ([sys.executable, "-c", BATCH.format(aot=False)], env),
            "warm_up(aot=False) (numba's JIT, linear algebra too)":
                ([sys.executable, "-c", WARM.format(args="aot=False")], env),
            "warm_up(blas=False, aot=False) (the JIT as the entry points load it)":
                ([sys.executable, "-c", WARM.format(args="blas=False, aot=False")], env),
            "sitl sim 0.2 s --tick python": ([*sim, "--scenario", str(short), "--no-log", "--tick", "python"], env),
            "sitl sim 0.2 s --tick compiled": ([*sim, "--scenario", str(short), "--no-log", "--tick", "compiled"], env),
            "sitl sim 0.2 s --tick compiled, RDCDRC_AOT=0":
                ([*sim, "--scenario", str(short), "--no-log", "--tick", "compiled"], jit_env),
        }
        if args.long:
            logs = ["--log-dir", str(Path(tmp) / "logs")]
            variants["sitl sim paper-2 60 s, log on, --tick compiled"] = ([*sim, "--scenario", "paper-2", *logs], env)
            variants["sitl sim paper-2 60 s, log on, --tick compiled, RDCDRC_AOT=0"] = (
                [*sim, "--scenario", "paper-2", *logs], jit_env)
        for first in ("sitl sim 0.2 s --tick compiled", "sitl sim 0.2 s --tick compiled, RDCDRC_AOT=0"):
            cmd, e = variants[first]
            run_cpu_s(cmd, repo, e)  # the module built and numba's cache filled before the first round
        cpu: dict[str, list[float]] = {name: [] for name in variants}
        for _ in range(args.rounds):
            for name, (cmd, e) in variants.items():
                cpu[name].append(run_cpu_s(cmd, repo, e))
    print(f"# {args.rounds} rounds, variants alternating; CPU seconds of the whole process")
    for name, xs in cpu.items():
        print(f"{name:66s} median {statistics.median(xs):.3f} s  range {min(xs):.3f}-{max(xs):.3f}")


if __name__ == "__main__":
    main()
