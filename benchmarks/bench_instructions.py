"""Issue 20's offline-flight ratios in instructions, which a busy machine does not move.

    python benchmarks/bench_instructions.py --reference TREE [--tree DIR ...] [--jobs 2]

On this VM the CPU time of the same 60 s `sitl sim` spreads by a fifth from run to run (the
machine's other work, its caches), more than most changes to the flight. Valgrind's callgrind
counts the instructions a process executes, the same to a few in a million from run to run,
so trees compare exactly: each `sitl sim --scenario paper-2 --controller rdcdrc` (with its
onboard log, and with `--no-log`) of this tree (or of each `--tree`), and of the reference checked out
at TREE (issue 20's plain-Python reference), each the whole command, start to exit, under
`valgrind --tool=callgrind`, `--jobs` at a time. Prints the instructions of each and the
ratios, beside issue 20's targets (which are in CPU time: instructions are its proxy, not its
equal: a cache miss or a system call costs time and no instructions).

Needs valgrind; each flight takes 1-3 minutes under it.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

_COLLECTED = re.compile(r"Collected : (\d+)")


def instructions(tree: Path, log: bool, work: Path) -> int:
    """Instructions of one `sitl sim` of `tree` under callgrind (its onboard log on or off)."""
    out = work / f"cg.{os.getpid()}.{tree.name}.{log}"
    cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable, "-m", "sitl", "sim",
           "--scenario", "paper-2", "--controller", "rdcdrc"]
    cmd += ["--log-dir", str(work / f"logs-{tree.name}")] if log else ["--no-log"]
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tree, check=False)
    if done.returncode != 0:
        raise SystemExit(f"bench_instructions: sitl sim of {tree} failed: {done.stderr.strip().splitlines()[-1:]}")
    found = _COLLECTED.search(done.stderr)
    if found is None:
        raise SystemExit("bench_instructions: callgrind printed no instruction count")
    return int(found.group(1))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", required=True, metavar="TREE", help="a checkout of the reference")
    ap.add_argument("--tree", nargs="+", default=[str(Path(__file__).resolve().parents[1])],
                    help="the trees measured (default: this one)")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    if shutil.which("valgrind") is None:
        print("bench_instructions: valgrind is not installed", file=sys.stderr)
        return 2
    ref = Path(args.reference).resolve()
    trees = [Path(t).resolve() for t in args.tree]
    with tempfile.TemporaryDirectory() as d:
        work = Path(d)
        for tree in (ref, *trees):  # each tree's bytecode compiled outside the counts
            subprocess.run([sys.executable, "-m", "sitl", "sim", "--help"], cwd=tree, capture_output=True,
                           check=False, env=dict(os.environ, PYTHONPATH=str(tree)))
        cases = [(tree, log) for log in (True, False) for tree in (ref, *trees)]
        with ThreadPoolExecutor(args.jobs) as pool:
            counts = dict(zip(cases, pool.map(lambda c: instructions(c[0], c[1], work), cases), strict=True))
    print(f"sitl sim --scenario paper-2 --controller rdcdrc, the whole command, instructions (callgrind), "
          f"against the reference {ref}")
    for log, what, target in ((True, "log on", 0.5), (False, "--no-log", 0.3)):
        r = counts[(ref, log)]
        print(f"  {what:<9} reference {r / 1e9:6.3f} G (issue 20's target, in CPU time: <= {target}x)")
        for tree in trees:
            n = counts[(tree, log)]
            print(f"            {tree}  {n / 1e9:6.3f} G  {n / r:.3f}x the reference")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
