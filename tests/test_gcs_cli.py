"""`gcs`'s command line: options anywhere, refused where they do not apply, `--json` documents.

Parse-level checks call gcs.cli.parse_args; the rest run `python -m gcs` as a real process
(with a real embedded SITL in lockstep for the flights) and read real MCAP files.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from gcs_procs import run_gcs

from gcs.cli import OPTIONS, POSITIONALS, TUI, UsageError, parse_args

# --- parse level ---------------------------------------------------------------------------------

SAME = [
    (["--lockstep", "--no-record", "fly", "--scenario", "paper-1"],
     ["fly", "--scenario", "paper-1", "--lockstep", "--no-record"]),
    (["--scenario", "paper-2", "--controller", "pid", "--json", "fly"],
     ["fly", "--json", "--controller", "pid", "--scenario", "paper-2"]),
    (["--connect", "udpout:127.0.0.1:14560", "--vehicle-timeout", "3", "compare", "--scenario", "paper-3"],
     ["compare", "--scenario", "paper-3", "--vehicle-timeout", "3", "--connect", "udpout:127.0.0.1:14560"]),
    (["--json", "--out", "rep", "report", "a.mcap", "b.mcap"],
     ["report", "a.mcap", "b.mcap", "--out", "rep", "--json"]),
    (["--onboard", "s.mcap", "report", "a.mcap", "--out", "r"],
     ["report", "a.mcap", "--out", "r", "--onboard", "s.mcap"]),
    (["-o", "x.mcap", "recover", "k.mcap"], ["recover", "k.mcap", "-o", "x.mcap"]),
    (["--tlog", "o.tlog", "export", "l.mcap"], ["export", "l.mcap", "--tlog", "o.tlog"]),
    (["--mcap", "o.mcap", "import", "i.tlog"], ["import", "i.tlog", "--mcap", "o.mcap"]),
    (["--lockstep", "--no-record"], ["--no-record", "--lockstep"]),
]


@pytest.mark.parametrize("before,after", SAME, ids=[" ".join(a) for a, _ in SAME])
def test_an_option_means_the_same_before_or_after_the_sub_command(before, after):
    assert vars(parse_args(before)) == vars(parse_args(after))


def test_parsed_values_and_defaults():
    a = parse_args(["--lockstep", "fly", "--scenario", "paper-1"])
    assert (a.command, a.lockstep, a.scenario, a.controller, a.baselines, a.json) == \
        ("fly", True, "paper-1", "rdcdrc", "paper", False)
    assert a.record and not a.no_record and a.log_dir == "logs" and a.param == [] and a.vehicle_timeout == 15.0
    tui = parse_args([])
    assert tui.command is None and tui.record and tui.connect is None


def test_positionals_and_options_do_not_mix():
    a = parse_args(["import", "in.tlog", "--mcap", "out.mcap"])
    assert (a.tlog, a.mcap_out) == ("in.tlog", "out.mcap")
    e = parse_args(["--tlog", "out.tlog", "export", "in.mcap"])
    assert (e.log, e.tlog_out) == ("in.mcap", "out.tlog")


def test_repeatable_options_gather_from_both_places_in_order():
    a = parse_args(["--param", "RD_K1=2", "-v", "fly", "--scenario", "paper-1", "--param", "SIM_SEED=3", "-v"])
    assert a.param == ["RD_K1=2", "SIM_SEED=3"] and a.verbose == 2


@pytest.mark.parametrize("argv,flag", [
    (["report", "a.mcap", "--out", "d", "--lockstep"], "--lockstep"),
    (["--lockstep", "report", "a.mcap", "--out", "d"], "--lockstep"),
    (["--controller", "pid", "compare", "--scenario", "paper-1"], "--controller"),
    (["compare", "--scenario", "paper-1", "--record", "x.mcap"], "--record"),
    (["--json"], "--json"),
    (["recover", "k.mcap", "--scenario", "paper-1"], "--scenario"),
    (["--out", "d", "fly", "--scenario", "paper-1"], "--out"),
    (["fly", "--scenario", "paper-1", "--no-figures"], "--no-figures"),
])
def test_an_option_that_does_not_apply_is_refused(argv, flag):
    with pytest.raises(UsageError, match=f"^{flag} does not apply to `gcs"):
        parse_args(argv)


def test_every_option_applies_somewhere_and_has_one_dest():
    dests = [o.dest for o in OPTIONS]
    assert len(dests) == len(set(dests)) and not set(dests) & set(POSITIONALS)
    assert all(o.commands and o.commands <= {TUI, "fly", "compare", "recover", "export", "import", "report",
                                             "replay", "link-budget"} for o in OPTIONS)


# --- the real command ------------------------------------------------------------------------------


@pytest.mark.parametrize("argv", [
    ["report", "a.mcap", "--out", "d", "--lockstep"],
    ["--controller", "pid", "compare", "--scenario", "paper-1"],
    ["fly", "--scenario", "paper-1", "--no-such-option"],
    ["fly"],
    ["report", "a.mcap"],
    ["fly", "--scenario", "paper-1", "--baselines", "nonsense"],
])
def test_refused_in_one_line_exit_2_no_traceback(tmp_path, argv):
    out = run_gcs(*argv, cwd=tmp_path, timeout_s=30)
    assert out.returncode == 2, out.stderr
    assert out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0], out.stderr
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "logs").exists()


@pytest.fixture(scope="module")
def paper1_both_ways(tmp_path_factory):
    """paper-1 in lockstep, flown twice: the options before the sub-command, then after it."""
    d = tmp_path_factory.mktemp("paper1")
    a, b = d / "before.mcap", d / "after.mcap"
    before = run_gcs("--lockstep", "--json", "--no-sitl-log", "--baselines", "paper", "fly", "--scenario", "paper-1",
                     "--record", str(a), "--no-progress", cwd=d, timeout_s=300)
    assert before.returncode == 0, before.stderr
    after = run_gcs("fly", "--scenario", "paper-1", "--record", str(b), "--no-progress", "--lockstep", "--json",
                    "--no-sitl-log", "--baselines", "paper", cwd=d, timeout_s=300)
    assert after.returncode == 0, after.stderr
    return d, (a, before), (b, after)


def test_fly_json_is_one_document_the_same_both_ways(paper1_both_ways):
    _, (_, before), (_, after) = paper1_both_ways
    doc_before, doc_after = json.loads(before.stdout), json.loads(after.stdout)
    assert doc_before == doc_after
    (run,) = doc_before["runs"]
    assert (run["name"], run["scenario"], run["controller"], run["preset"], run["source"]) == \
        ("paper-1-rdcdrc", "paper-1", "rdcdrc", "paper", "telemetry")
    assert run["complete"] and run["armed_s"] == pytest.approx(60.0, abs=0.1)
    assert set(run["metrics"]["max_abs_error_deg"]) == {"roll", "pitch", "yaw"}
    assert "settling_s" in run["metrics"]  # paper-1 is made of steps
    assert "max_abs_error_true_deg" not in run["metrics"]  # a recording has no true attitude: absent, not zero
    # the human table went to stderr, stdout holds nothing but the document
    assert "tracking error from the recording" in before.stderr and "max |e|" in before.stderr


def test_fly_json_equals_report_json_on_the_same_recording(paper1_both_ways, tmp_path):
    d, (a, before), _ = paper1_both_ways
    rep = run_gcs("report", str(a), "--json", cwd=d, timeout_s=120)
    assert rep.returncode == 0, rep.stderr
    assert json.loads(rep.stdout) == json.loads(before.stdout)
    assert rep.stdout == before.stdout


def test_report_json_with_out_writes_the_report_and_the_same_document(paper1_both_ways, tmp_path):
    d, (a, before), _ = paper1_both_ways
    out_dir = tmp_path / "rep"
    rep = run_gcs("--json", "--out", str(out_dir), "report", str(a), "--no-figures", cwd=d, timeout_s=120)
    assert rep.returncode == 0, rep.stderr
    assert json.loads(rep.stdout) == json.loads(before.stdout)
    assert "Figures not drawn (`--no-figures`)." in (out_dir / "report.md").read_text()
    assert list(out_dir.glob("*.png")) == [] and "0 figure(s)" in rep.stderr


def test_no_record_keeps_no_recording(tmp_path):
    scen = tmp_path / "one.toml"
    scen.write_text('name = "one"\nduration_s = 0.5\n')
    out = run_gcs("--no-record", "--no-sitl-log", "fly", "--scenario", str(scen), "--lockstep", "--no-progress",
                  "--json", cwd=tmp_path, timeout_s=60)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["runs"][0]["scenario"] == "one"
    assert "recording: none (--no-record)" in out.stderr
    assert not list(Path(tmp_path).rglob("*.mcap"))


def test_onboard_takes_many_files_after_the_sub_command_and_one_per_flag_before():
    from gcs.cli import parse_args

    after = parse_args(["report", "a.mcap", "b.mcap", "--onboard", "x.mcap", "y.mcap", "--out", "r/"])
    assert after.logs == ["a.mcap", "b.mcap"] and after.onboard == ["x.mcap", "y.mcap"]
    both = parse_args(["--onboard", "z.mcap", "report", "a.mcap", "--onboard", "x.mcap", "y.mcap", "--out", "r/"])
    assert both.logs == ["a.mcap"] and both.onboard == ["z.mcap", "x.mcap", "y.mcap"]
