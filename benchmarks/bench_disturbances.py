"""Cost per step of the disturbance set after many gusts and loads (docs/plant.md, "Cost per step").

A flight's pattern from issue 20: a load (until cleared) and a turbulent gust (until cleared)
added again and again, the vehicle's way (one generator shared by the gusts). After 0, 10, 60
and 200 of each (0.1 s apart), every gust at its jet floor, it times DisturbanceSet.affine_Nm per 1 ms step,
for the set as it is (planned, floor gusts together with numpy from BANK_MIN of them) and, when
given --old FILE (an earlier sitl/plant/disturbances.py, e.g. from `git show`), for that
module's set side by side; it also checks that both give the same bits.

    git show HEAD:sitl/plant/disturbances.py > old_disturbances.py
    python benchmarks/bench_disturbances.py [--old old_disturbances.py] [--chunks 5]
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import time
from pathlib import Path
from types import ModuleType

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.plant import disturbances as current  # noqa: E402

DT_S = 0.001
COUNTS = (0, 10, 60, 200)
CHUNK = 1024


def _load(path: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location("old_disturbances", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"error: cannot import {path}; give a copy of sitl/plant/disturbances.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _flight(mod: ModuleType, n: int) -> tuple[object, float]:
    """A set with n loads and n gusts added 0.1 s apart, run to 1 s past the last (all at the floor)."""
    rng = np.random.default_rng(20)
    s = mod.DisturbanceSet()
    t_s = 0.0
    for k in range(n):
        s.add(mod.HangingLoad(0.05 + 0.001 * k, 0.1, -0.05, t_s))
        s.add(mod.Gust(2.0, 1.6, 0.01, t_s, rng))
        t_s += 0.1
    end = t_s + 1.0
    i = 0
    while i * DT_S < end:
        s.affine_Nm(i * DT_S)
        i += 1
    return s, i * DT_S


def _chunk(s: object, t0_s: float, out: list[object]) -> float:
    """Mean cost of CHUNK steps from t0_s, us (each gust draws one noise block in it)."""
    step = s.affine_Nm  # type: ignore[attr-defined]
    start = time.perf_counter()
    for i in range(CHUNK):
        out.append(step(t0_s + i * DT_S))
    return (time.perf_counter() - start) / CHUNK * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", help="an earlier sitl/plant/disturbances.py to time side by side")
    ap.add_argument("--chunks", type=int, default=5, help=f"chunks of {CHUNK} steps timed per count (default 5)")
    args = ap.parse_args(argv)
    if args.chunks <= 0:
        print(f"error: --chunks {args.chunks} must be positive", file=sys.stderr)
        return 2
    old = None
    if args.old is not None:
        if not Path(args.old).is_file():
            print(f"error: {args.old} is not a file; give a copy of sitl/plant/disturbances.py", file=sys.stderr)
            return 2
        old = _load(args.old)
    print(f"affine_Nm per 1 ms step, us: median of {args.chunks} chunks' means ({CHUNK} steps each, noise draws"
          " included; every gust at its floor; old and new chunks alternate)")
    print(f"{'loads+gusts':>12} {'now':>8}" + (f" {'old':>8} {'same bits':>9}" if old else ""))
    for n in COUNTS:
        s_new, t0 = _flight(current, n)
        s_old = _flight(old, n)[0] if old is not None else None
        us_new: list[float] = []
        us_old: list[float] = []
        out_new: list[object] = []
        out_old: list[object] = []
        for c in range(args.chunks):
            t_c = t0 + c * CHUNK * DT_S
            us_new.append(_chunk(s_new, t_c, out_new))
            if s_old is not None:
                us_old.append(_chunk(s_old, t_c, out_old))
        line = f"{n:>5}+{n:<6} {statistics.median(us_new):8.2f}"
        if s_old is not None:
            line += f" {statistics.median(us_old):8.2f} {'yes' if out_old == out_new else 'NO':>9}"
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
