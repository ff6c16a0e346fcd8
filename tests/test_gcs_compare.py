"""`gcs compare --lockstep` flies its flights side by side, one embedded SITL each (gcs.cli.side_by_side),
and the one did-you-mean scan of `gcs` and `sitl` command lines (protocol.suggest.unknown_option).

The flights run as real processes (`python -m gcs`, its SITL children, real UDP and MCAP files)."""

from __future__ import annotations

import json
import re
import signal

import pytest
from gcs_procs import SHORT_PAPER_1, popen_gcs, run_gcs, wait_until

from protocol.suggest import unknown_option

CONTROLLERS = ["pid", "cdrc", "rdcdrc"]


def test_compare_flies_one_sitl_a_flight_and_each_flight_finds_its_onboard_log(tmp_path):
    (tmp_path / "short.toml").write_text(SHORT_PAPER_1)
    out = run_gcs("compare", "--scenario", "short.toml", "--lockstep", "--no-progress", "--json",
                  cwd=tmp_path, timeout_s=300)
    assert out.returncode == 0, out.stderr
    doc = json.loads(out.stdout)
    assert [r["controller"] for r in doc["runs"]] == CONTROLLERS
    assert all(r["complete"] and r["source"] == "telemetry" for r in doc["runs"])
    named = re.findall(r"^recording (\w+): (\S+\.mcap)$", out.stderr, re.M)
    assert [c for c, _ in named] == CONTROLLERS
    assert len({p for _, p in named}) == 3 and all((tmp_path / p).exists() for _, p in named)

    onboard = sorted((tmp_path / "logs").glob("sitl-*.mcap"))
    assert len(onboard) == 3  # one SITL child a flight, each with its own onboard log
    said = re.findall(r"^onboard log: (\S+\.mcap)$", out.stderr, re.M)
    assert sorted(said) == [str(p) for p in onboard], out.stderr  # each child names its own log, once

    report = run_gcs("report", *(p for _, p in named), "--onboard", *map(str, onboard), "--out", "report",
                     "--no-figures", cwd=tmp_path, timeout_s=300)
    assert report.returncode == 0, report.stderr
    md = (tmp_path / "report" / "report.md").read_text()
    sections = dict(re.findall(r"^## Run ([\w.-]+)\n(?:.*\n)*?- Onboard log: `([^`]+)`", md, re.M))
    assert sorted(sections) == sorted(f"short-1-{c}" for c in CONTROLLERS), md[:3000]
    assert len(set(sections.values())) == 3, md[:3000]  # paired each with its own SITL's log


def test_ctrl_c_stops_every_side_by_side_flight(tmp_path):
    proc = popen_gcs("compare", "--scenario", "paper-2", "--lockstep", "--no-progress", cwd=tmp_path)
    try:
        assert wait_until(lambda: len(list((tmp_path / "logs").glob("gcs-*.mcap"))) == 3 or proc.poll() is not None,
                          120.0)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    assert stderr.rstrip().endswith("gcs: interrupted") and "Traceback" not in stderr, stderr
    assert "Table 1" not in stdout  # interrupted: no table


# --- the scan of unknown options -------------------------------------------------------------------------

TAKES = {"--scenario": True, "--lockstep": False, "--param": True, "--help": False}


@pytest.mark.parametrize(("words", "found"), [
    (["fly", "--scenario", "--lockstp"], None),                # a value, whatever it looks like
    (["fly", "--scenario=x", "--lockstp"], ("--lockstp", "did you mean --lockstep?")),
    (["fly", "--lockstep", "--", "--lockstp"], None),          # nothing after `--` is an option
    (["fly", "--scenaro", "x"], ("--scenaro", "did you mean --scenario?")),
    (["fly", "--zzzz"], ("--zzzz", "")),                       # nothing close: no hint
    (["fly", "-x", "--param", "A=1", "--lockstep"], None),     # short flags are argparse's to judge
])
def test_unknown_option_scan(words, found):
    assert unknown_option(words, TAKES, (TAKES,)) == found


def test_the_hint_comes_from_the_first_list_that_has_one():
    takes = {"--seed": True, "--seeds": True}
    assert unknown_option(["--seedz"], takes, (["--seeds"], takes)) == ("--seedz", "did you mean --seeds?")
    assert unknown_option(["--seedz"], takes, (["--other"], ["--seed"])) == ("--seedz", "did you mean --seed?")
    assert unknown_option(["--help", "--seed", "1"], takes, (takes,), skip=("--help",)) is None


def test_gcs_and_sitl_say_it_in_their_own_words():
    from gcs.cli import UsageError, parse_args
    from sitl.cli import UsageError as SitlUsageError
    from sitl.cli import parse_args as sitl_parse_args

    with pytest.raises(UsageError, match=r"^unknown option --lockstp: did you mean --lockstep\?$"):
        parse_args(["fly", "--scenario", "paper-1", "--lockstp"])
    with pytest.raises(SitlUsageError, match=r"^sitl sim: error: unknown option --scenaro: did you mean --scenario\?$"):
        sitl_parse_args(["--seed", "3", "sim", "--scenaro", "paper-1"])
    with pytest.raises(UsageError, match=r"^unknown option --zzzz \(see `gcs --help`\)$"):
        parse_args(["--zzzz", "fly"])


# --- one onboard log name a SITL, however many start in the same second ------------------------------------

def test_claimed_log_paths_are_distinct_and_created(tmp_path):
    import datetime as dt
    import subprocess
    import sys

    from logio.writer import claim_log_path

    now = dt.datetime(2026, 3, 4, 5, 6, 7, tzinfo=dt.UTC)
    first, second = claim_log_path(tmp_path, "sitl", now), claim_log_path(tmp_path, "sitl", now)
    assert first.name == "sitl-20260304T050607Z.mcap" and second.name == "sitl-20260304T050607Z-1.mcap"
    assert first.exists() and second.exists()
    code = ("import datetime as dt, sys; from logio.writer import claim_log_path; "
            "print(claim_log_path(sys.argv[1], 'sitl', dt.datetime(2026, 3, 4, 5, 6, 7, tzinfo=dt.UTC)).name)")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True)
             for _ in range(4)]
    names = [p.communicate(timeout=120)[0].strip() for p in procs]
    assert len(set(names)) == 4 and not {first.name, second.name} & set(names)
    missing = tmp_path / "no-such-folder"
    assert claim_log_path(missing, "sitl", now) == missing / "sitl-20260304T050607Z.mcap"  # the log's open says why
