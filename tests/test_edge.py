"""`sitl edge`: where a parameter's stable range ends (sitl.studies.edge; docs/margins.md, "Edges").

The bisection against a known edge, then the real thing: the edge `sitl edge` finds on a short
scenario is checked by a grid campaign (`sitl campaign`, the same runs' divergence rule) over the
same parameter, the bracket's two ends among the grid's values.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.studies.edge import BRACKET_SHARE, Probe, bisect_edge


def _probe_with_edge(edge: float, calls: list[float]):
    def probe(x: float) -> Probe:
        calls.append(x)
        return Probe(x, x > edge, (1,) if x > edge else ())
    return probe


def test_bisection_brackets_a_known_edge_to_a_thousandth_of_the_range():
    calls: list[float] = []
    last, first, probes, note = bisect_edge(_probe_with_edge(0.4217, calls), 0.0, 1.0)
    assert last is not None and first is not None
    assert last <= 0.4217 < first and first - last <= 1.0 * BRACKET_SHARE
    assert len(probes) == len(calls) == 2 + 10  # both ends, then ten halvings of the range
    assert calls[:2] == [0.0, 1.0] and "bracket" in note


def test_bisection_walks_downwards_when_from_is_above_to():
    # a gain that must stay above 2.5: from 10 (flies) down to 0 (diverges)
    last, first, _, _ = bisect_edge(lambda x: Probe(x, x < 2.5), 10.0, 0.0)
    assert last is not None and first is not None
    assert first < 2.5 <= last and last - first <= 10.0 * BRACKET_SHARE


def test_bisection_says_when_the_range_has_no_edge():
    assert bisect_edge(lambda x: Probe(x, False), 1.0, 2.0)[:2] == (2.0, None)
    last, first, probes, note = bisect_edge(lambda x: Probe(x, True), 1.0, 2.0)
    assert (last, first, len(probes)) == (None, 1.0, 1) and "--from" in note


def test_bisection_of_an_integer_parameter_stops_at_neighbours():
    last, first, probes, _ = bisect_edge(lambda x: Probe(x, x >= 37), 0.0, 200.0, integer=True)
    assert (last, first) == (36.0, 37.0)
    assert all(p.value == int(p.value) for p in probes)


def _sitl(*args: str, timeout: float = 600.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sitl", *args], capture_output=True, text=True, timeout=timeout)


SHORT = """name = "short-step"
title = "a 5 deg roll step, 4 s"
duration_s = 4.0

[[setpoint]]
axis = "roll"
kind = "step"
start_s = 0.5
end_s = 4.0
value_deg = 5.0
"""


def test_edge_agrees_with_a_grid_campaign_over_the_same_parameter(tmp_path: Path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT, encoding="utf-8")
    r = _sitl("edge", "--controller", "rdcdrc", "--param", "SIM_MOTOR_TAU", "--from", "0.02", "--to", "0.3",
              "--scenario", str(scenario), "--seeds", "2", "--json")
    assert r.returncode == 0, r.stderr
    edge = json.loads(r.stdout)["edge"]
    assert edge["param"] == "SIM_MOTOR_TAU"
    last, first = edge["last_flying"], edge["first_diverging"]
    assert last is not None and first is not None and 0.02 <= last < first <= 0.3
    assert first - last <= (0.3 - 0.02) / 1000 + 1e-12
    assert edge["runs"] == 2 * len(edge["probes"])

    grid = [0.02, 0.05, last, first, 0.15, 0.3]
    spec = tmp_path / "grid.toml"
    spec.write_text(f'scenario = "{scenario.as_posix()}"\ncontrollers = ["rdcdrc"]\npresets = ["paper"]\n'
                    f"seeds = [1, 2]\n[vary]\nSIM_MOTOR_TAU = [{', '.join(repr(x) for x in grid)}]\n",
                    encoding="utf-8")
    out = tmp_path / "out"
    c = _sitl("campaign", str(spec), "--out", str(out), "--workers", "1")
    assert c.returncode == 0, c.stderr
    with (out / "runs.csv").open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    diverged: dict[float, bool] = {}
    for row in rows:
        x = float(row["SIM_MOTOR_TAU"])
        diverged[x] = diverged.get(x, False) or row["diverged"] == "1"
    assert len(rows) == 2 * len(grid)
    # the grid's verdict at the bracket's ends is the edge's, and the grid sees one edge, inside it
    assert diverged[last] is False and diverged[first] is True
    flying = [x for x in grid if not diverged[x]]
    diverging = [x for x in grid if diverged[x]]
    assert max(flying) == last and min(diverging) == first


@pytest.mark.parametrize("args, words", [
    (("--controller", "cdrc", "--from", "0.03", "--to", "0.05"), "exactly one --param NAME"),
    (("--controller", "cdrc", "--param", "SIM_MOTOR_TAU", "--from", "0.03", "--to", "7"), "SIM_MOTOR_TAU"),
    (("--controller", "cdrc", "--param", "SIM_SEED", "--from", "1", "--to", "5"), "cannot be walked"),
    (("--controller", "cdrc", "--param", "SIM_MOTOR_TAU", "--from", "0.03", "--to", "0.05", "--seed", "3"),
     "--seeds"),
    (("--controller", "cdrc", "--param", "SIM_MOTOR_TAU", "--from", "0.03", "--to", "0.05", "--scenario",
      "nowhere.toml"), "nowhere"),
])
def test_sitl_edge_bad_input_is_one_line(args, words):
    r = _sitl("edge", *args, timeout=60)
    assert r.returncode == 2
    assert words in r.stderr and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
