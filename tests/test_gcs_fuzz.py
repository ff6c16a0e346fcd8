"""The ground station under hostile traffic: a real lockstep SITL, a relay that forwards everything
and adds 20,000 hostile datagrams of many kinds toward the GCS, and the real `gcs fly` command.

The same flight through a clean relay is the reference: with the hostile traffic the flight
still completes, its table and its metrics are the same, every hostile datagram is counted
by the GCS (recorded in the recording's `link_counters`), nothing non-finite reaches a
metric, and nothing in the output is a traceback or an escape sequence.
"""

from __future__ import annotations

import json
import math
import time

import pytest
from gcs_procs import SHORT_PAPER_1, run_gcs, start_sitl
from hostile_relay import HostileSource, Relay

from gcs.logread import read_metadata

HOSTILE_DATAGRAMS = 20_000
SEED = 20261215


def _fly(tmp_path, name: str, source: HostileSource | None, *, budget: int = 0):
    scenario = tmp_path / "short-1.toml"
    scenario.write_text(SHORT_PAPER_1)
    rec = tmp_path / f"{name}.mcap"
    with start_sitl(0, "--no-log", lockstep=True, cwd=tmp_path) as sitl:
        sitl_port = int(sitl.connection_string.rsplit(":", 1)[1])
        with Relay(sitl_port, source, budget=budget) as relay:
            t0 = time.monotonic()
            out = run_gcs("fly", "--scenario", str(scenario), "--controller", "rdcdrc", "--lockstep", "--connect",
                          relay.connection, "--record", str(rec), "--no-progress", "--json", cwd=tmp_path,
                          timeout_s=150)
            wall_s = time.monotonic() - t0
    return out, rec, relay, wall_s


def _table(stderr: str) -> list[str]:
    """The human table (on stderr with --json): its title, axis rows and sample line."""
    lines = stderr.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("Axis"))
    return lines[start - 1:start + 5]


def _finite(doc) -> bool:
    for run in doc["runs"]:
        for axes in run["metrics"].values():
            for v in axes.values():
                if v is not None and not math.isfinite(v):
                    return False
    return True


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    clean = _fly(tmp_path_factory.mktemp("clean"), "clean", None)
    source = HostileSource(SEED)
    # the budget is spread over the first 6 s of the vehicle's 8-s flight, whatever the number of
    # datagrams the vehicle batches its answers into (150 to 500, by the machine's load)
    hostile = _fly(tmp_path_factory.mktemp("hostile"), "hostile", source, budget=HOSTILE_DATAGRAMS)
    return clean, hostile


def test_the_flight_completes_with_the_same_table(flights):
    (clean, _, _, clean_s), (hostile, _, relay, hostile_s) = flights
    assert clean.returncode == 0, clean.stderr[-3000:]
    assert hostile.returncode == 0, hostile.stderr[-3000:]
    assert relay.hostile_sent == HOSTILE_DATAGRAMS, relay.sent
    assert _table(hostile.stderr) == _table(clean.stderr)
    a, b = json.loads(clean.stdout), json.loads(hostile.stdout)
    assert a["runs"][0]["metrics"] == b["runs"][0]["metrics"]
    assert a["runs"][0]["complete"] and b["runs"][0]["complete"]
    print(f"\nwall time of the flight: clean {clean_s:.1f} s, with {relay.hostile_sent} hostile datagrams "
          f"{hostile_s:.1f} s; sent by kind {dict(sorted(relay.sent.items()))}")


def test_every_hostile_datagram_is_counted(flights):
    _, (hostile, rec, relay, _) = flights
    counters = json.loads(read_metadata(rec)["link_counters"])
    print(f"\nGCS counters: {counters}\nrelay expected: {dict(relay.expected)}")
    texts = relay.sent["text"]
    # every hostile datagram but the (well-formed) texts is flagged, and no real one is
    assert counters["flagged_datagrams"] == relay.hostile_sent - texts
    assert counters["bad_frames"] + counters["truncated"] >= relay.expected["bad"]
    assert counters["foreign_frames"] >= relay.expected["foreign"]
    assert counters["unknown_frames"] >= relay.expected["unknown"]
    assert counters["nonfinite_frames"] == relay.expected["nonfinite"]
    assert counters["escaped_texts"] == texts
    assert counters["signing_rejected"] == 0 and counters["signed_unverified"] == 0


def test_nothing_nonfinite_reaches_a_metric(flights):
    _, (hostile, _, relay, _) = flights
    doc = json.loads(hostile.stdout)
    assert relay.expected["nonfinite"] > 0
    assert _finite(doc)
    assert doc["runs"][0]["skipped_nonfinite"] > 0  # the forged NaN samples were seen, and left out


def test_no_traceback_and_no_escape_sequence_in_the_output(flights):
    (clean, _, _, _), (hostile, _, relay, _) = flights
    for out in (clean, hostile):
        assert "Traceback" not in out.stderr and "Traceback" not in out.stdout
        assert "\x1b" not in out.stderr and "\x1b" not in out.stdout
    assert "\\x1b]0;owned\\x07" in hostile.stderr  # the vehicle's text, shown escaped
    assert "other systems on the link: sysid 2 (PX4), sysid 3 (ArduPilot)" in hostile.stderr


def test_the_report_of_the_hostile_recording(flights, tmp_path):
    """`gcs report` reads the recording full of NaN telemetry and foreign frames without a fault, and
    gives the same figures as `gcs fly --json` did."""
    _, (hostile, rec, _, _) = flights
    out = run_gcs("report", str(rec), "--json", "--out", str(tmp_path / "report"), cwd=tmp_path, timeout_s=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Traceback" not in out.stderr and "\x1b" not in out.stdout
    doc = json.loads(out.stdout)
    assert _finite(doc)
    assert doc["runs"][0]["metrics"] == json.loads(hostile.stdout)["runs"][0]["metrics"]
