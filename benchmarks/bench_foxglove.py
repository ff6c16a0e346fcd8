"""What a Foxglove client costs the 200 Hz setpoint streamer (docs/foxglove.md, "What it costs").

    .venv/bin/python benchmarks/bench_foxglove.py [--pairs 3] [--seconds 20] [--json OUT]

Each run is the real `gcs fly --scenario S --foxglove PORT` in real time (S: paper-2
shortened to `--seconds`, its two hanging weights at a quarter and half of it), with its
embedded SITL and its recording. Runs come in pairs, side by side: one with no client, one
with a WebSocket client (foxglove.sdk.v1, tests/foxglove_client.py) in this process
subscribed to every channel from the start and reading everything; the order within a
pair alternates. Both runs serve Foxglove (the bridge runs; with no subscriber it encodes
nothing), so the pair differs only by the client.

Figures per run, from the run's own recording (the streamer's sends: the log times of
/mavlink/tx/SET_ATTITUDE_TARGET from arming to the scenario's end, the wall clock read
just after each send): setpoint jitter = |send period - 5 ms|, p50/p99/max; skipped
deadlines (periods over 7.5 ms); and for the client run, messages received. The target:
jitter p99 with the client <= 1.10 x without, pair by pair and over the pairs' medians.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
for p in (REPO, REPO / "tests"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

PERIOD_MS = 5.0
TARGET_RATIO = 1.10


def scenario_text(seconds: float) -> str:
    """paper-2 shortened: the two weights at a quarter and at half of the flight, each for a quarter."""
    q = seconds / 4.0
    return (f'name = "bench-2"\ntitle = "Scenario 2, {seconds:g} s"\nduration_s = {seconds:g}\n'
            f'[[event]]\nat_s = {q:g}\nkind = "load"\nmass_kg = 0.1\nx_m = 0.0\ny_m = 0.1\nduration_s = {q:g}\n'
            f'[[event]]\nat_s = {2 * q:g}\nkind = "load"\nmass_kg = 0.2\nx_m = 0.1\ny_m = 0.0\n'
            f'duration_s = {q:g}\n')


def _env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(REPO) + (os.pathsep + e["PYTHONPATH"] if e.get("PYTHONPATH") else "")
    e["PYTHONUNBUFFERED"] = "1"
    return e


def fly(scenario: Path, out_dir: Path, label: str, with_client: bool) -> dict:
    """One `gcs fly` run; the figures from its recording."""
    from foxglove_client import FoxgloveClient

    rec = out_dir / f"{label}.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "gcs", "fly", "--scenario", str(scenario), "--foxglove", "0",
                             "--record", str(rec), "--no-progress", "--no-sitl-log", "--log-dir", str(out_dir)],
                            cwd=out_dir, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    url = None
    assert proc.stderr is not None
    for line in proc.stderr:
        lines.append(line)
        m = re.search(r"^foxglove: (ws://\S+)$", line.strip())
        if m:
            url = m.group(1)
            break
    if url is None:
        proc.wait(30)
        raise RuntimeError(f"{label}: gcs fly did not serve Foxglove: {''.join(lines)}")
    drain = threading.Thread(target=lambda: lines.extend(proc.stderr or ()), daemon=True)
    drain.start()
    client = None
    try:
        if with_client:
            client = FoxgloveClient(url)
        while proc.poll() is None:
            if client is not None:
                client.subscribe_all()
            time.sleep(0.05)
    finally:
        rc = proc.wait(120)
        drain.join(10)
        if client is not None:
            client.close()
    if rc != 0:
        raise RuntimeError(f"{label}: gcs fly exited {rc}: {''.join(lines)[-2000:]}")
    out = figures(rec)
    out.update(label=label, client=with_client, received=len(client.messages) if client is not None else 0)
    return out


def figures(rec: Path) -> dict:
    """Setpoint send periods over the flight (arming to the scenario's end) from the recording."""
    from gcs.logread import iter_messages

    events = [(lt, p) for _, lt, _, p in iter_messages(rec, "/gcs/events")]
    armed = next(lt for lt, p in events if p["kind"] == "arm")
    ended = next(lt for lt, p in events if p["kind"] == "scenario_end")
    sends = np.asarray([lt for _, lt, _, _ in iter_messages(rec, "/mavlink/tx/SET_ATTITUDE_TARGET")
                        if armed <= lt <= ended], dtype=np.int64)
    periods_ms = np.diff(sends) / 1e6
    jitter = np.abs(periods_ms - PERIOD_MS)
    p50, p99 = np.percentile(jitter, (50, 99))
    return {"setpoints": int(sends.size), "jitter_p50_ms": float(p50), "jitter_p99_ms": float(p99),
            "jitter_max_ms": float(jitter.max()), "period_p99_ms": float(np.percentile(periods_ms, 99)),
            "skipped": int(np.sum(periods_ms > 1.5 * PERIOD_MS))}


def report(pairs: list[tuple[dict, dict]]) -> str:
    lines = ["Setpoint jitter |period - 5 ms| of `gcs fly` (real time), without and with a Foxglove client "
             "subscribed to every channel",
             f"{'pair':<6}{'p99 without':>13}{'p99 with':>10}{'ratio':>7}{'p50 w/o':>9}{'p50 with':>9}"
             f"{'max w/o':>9}{'max with':>9}{'skipped w/o':>13}{'with':>6}{'received':>10}"]
    ratios = []
    for i, (a, b) in enumerate(pairs, 1):
        r = b["jitter_p99_ms"] / a["jitter_p99_ms"] if a["jitter_p99_ms"] > 0 else float("inf")
        ratios.append(r)
        lines.append(f"{i:<6}{a['jitter_p99_ms']:>11.3f}ms{b['jitter_p99_ms']:>8.3f}ms{r:>7.2f}"
                     f"{a['jitter_p50_ms']:>7.3f}ms{b['jitter_p50_ms']:>7.3f}ms{a['jitter_max_ms']:>7.2f}ms"
                     f"{b['jitter_max_ms']:>7.2f}ms{a['skipped']:>13}{b['skipped']:>6}{b['received']:>10}")
    med_a = float(np.median([a["jitter_p99_ms"] for a, _ in pairs]))
    med_b = float(np.median([b["jitter_p99_ms"] for _, b in pairs]))
    med_r = med_b / med_a if med_a > 0 else float("inf")
    ok = med_r <= TARGET_RATIO
    lines.append(f"median p99: {med_a:.3f} ms without, {med_b:.3f} ms with: ratio {med_r:.2f} "
                 f"(pairs {min(ratios):.2f}-{max(ratios):.2f}); target <= {TARGET_RATIO:.2f}: "
                 f"{'met' if ok else 'NOT met'}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pairs", type=int, default=3, help="pairs of runs (default 3)")
    p.add_argument("--seconds", type=float, default=20.0, help="each flight's length (default 20)")
    p.add_argument("--json", default=None, metavar="OUT", help="also write the figures as JSON")
    args = p.parse_args(argv)
    pairs: list[tuple[dict, dict]] = []
    with tempfile.TemporaryDirectory(prefix="bench-foxglove-") as tmp:
        out = Path(tmp)
        scenario = out / "bench-2.toml"
        scenario.write_text(scenario_text(args.seconds))
        for i in range(args.pairs):
            order = (False, True) if i % 2 == 0 else (True, False)
            runs = {c: fly(scenario, out, f"pair{i + 1}-{'client' if c else 'none'}", c) for c in order}
            pairs.append((runs[False], runs[True]))
            sys.stderr.write(f"pair {i + 1}: p99 {runs[False]['jitter_p99_ms']:.3f} ms without, "
                             f"{runs[True]['jitter_p99_ms']:.3f} ms with\n")
    text = report(pairs)
    sys.stdout.write(text + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps({"pairs": [{"without": a, "with": b} for a, b in pairs]}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
