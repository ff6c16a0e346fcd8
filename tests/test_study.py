"""`sitl study SPEC.toml --out DIR`: the study file's checks (FILE:LINE refusals), the pure page
writer (escaping, embedded figures, a command on every row), and the real command line flying a
tiny study (one campaign, one margins entry, one edge entry) into one self-contained report.html.
docs/study.md, "sitl study"."""

from __future__ import annotations

import base64
import html
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.studies.report_html import Figure, Report, Section, Table, parse_summary_markdown, report_html
from sitl.studies.study import MarginsEntry, StudyError, margins_section, parse_study

SHORT = ('name = "short"\ntitle = "A <b>short</b> step & \\"more\\""\nduration_s = 2.0\n[[setpoint]]\n'
         'axis = "roll"\nkind = "step"\nstart_s = 0.5\nvalue_deg = 10.0\n')
CAMPAIGN = 'scenario = "short.toml"\ncontrollers = ["pid", "rdcdrc"]\nseeds = [1, 2]\n'
STUDY = '''# a tiny study
[[campaign]]
path = "c.toml"

[[margins]]
controller = "pid"
axis = "roll"
amplitude = [5.0]

[[edge]]
controller = "rdcdrc"
param = "SIM_MOTOR_TAU"
from = 0.02
to = 0.3
scenario = "short.toml"
seeds = 1
'''
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _sitl(*args: str, cwd: Path, timeout: float = 600.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sitl", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def _write(folder: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        (folder / name).write_text(text, encoding="utf-8")


def _assert_self_contained(page: str) -> list[bytes]:
    """No external URL anywhere; every image a PNG data: URI. Returns the images' bytes."""
    for bad in ("http://", "https://", 'src="/', "<script", "<link"):
        assert bad not in page, bad
    srcs = re.findall(r'src="([^"]*)"', page)
    images = []
    for s in srcs:
        assert s.startswith("data:image/png;base64,"), s[:40]
        data = base64.b64decode(s.split(",", 1)[1], validate=True)
        assert data.startswith(PNG_MAGIC)
        images.append(data)
    return images


def _rows_without_command(page: str) -> list[str]:
    """The body rows of every table that do not end with a command cell."""
    rows = re.findall(r"<tr>(.*?)</tr>", page, flags=re.S)
    return [r for r in rows if "<td" in r and not re.search(r'<td class="cmd"><code>sitl [^<]+</code></td>$', r)]


# --- the study file -------------------------------------------------------------------------------------


def test_a_study_file_parses_into_its_entries_with_paths_from_its_folder():
    s = parse_study(STUDY, "studies/s.toml")
    assert not s.is_campaign_file
    assert [(c.name, c.path, c.line) for c in s.campaigns] == [("c", "studies/c.toml", 2)]
    (m,) = s.margins
    assert (m.controller, m.axis, m.amplitudes, m.line) == ("pid", "roll", (5.0,), 5)
    assert m.command() == "sitl margins --controller pid --axis roll --amplitude 5 --json"
    (e,) = s.edges
    assert e.command() == ("sitl edge --controller rdcdrc --param SIM_MOTOR_TAU --from 0.02 --to 0.3 "
                           "--scenario studies/short.toml --seeds 1 --json")


def test_a_campaign_file_is_the_study_of_that_one_campaign():
    s = parse_study(CAMPAIGN, "here/quick.toml")
    assert s.is_campaign_file
    assert [(c.name, c.path) for c in s.campaigns] == [("quick", "here/quick.toml")]
    assert s.margins == () and s.edges == ()


@pytest.mark.parametrize("text, message", [
    (STUDY.replace("amplitude = [5.0]", "amplitdue = [5.0]"),
     "s.toml:8: [[margins]] 1 amplitdue: unknown key; did you mean 'amplitude'?"),
    (STUDY + "\n[[edge]]\ncontroller = \"pid\"\nparam = \"SIM_MOTOR_TAU\"\nform = 0.1\nto = 0.2\n",
     "s.toml:21: [[edge]] 2 form: unknown key; did you mean 'from'?"),
    (STUDY.replace("[[campaign]]\npath", "[[campain]]\npath"),
     "s.toml:2: campain: unknown key of a study file; did you mean 'campaign'?"),
    ('seeds = [1]\n' + STUDY, "s.toml:1: seeds: a campaign's key in a study file"),
    (STUDY.replace("seeds = 1", "seeds = 0"), "s.toml:16: [[edge]] 1 seeds: 0: give a whole number"),
    (STUDY.replace("amplitude = [5.0]", "amplitude = [900]"), "s.toml:8: [[margins]] 1 amplitude: 900"),
    (STUDY.replace('axis = "roll"', 'axis = "rol"'), "s.toml:7: [[margins]] 1 axis: 'rol'"),
    (STUDY.replace('path = "c.toml"', 'path = "c.txt"'), "s.toml:3: [[campaign]] 1 path: 'c.txt'"),
    (STUDY + '[[campaign]]\npath = "other/c.toml"\n', "s.toml:18: [[campaign]] 2 path: a second campaign named 'c'"),
])
def test_faults_of_a_study_file_are_refused_with_its_file_and_line(text, message):
    with pytest.raises(StudyError) as info:
        parse_study(text, "s.toml")
    assert str(info.value).startswith(message), str(info.value)
    assert "\n" not in str(info.value)


# --- the page, pure ------------------------------------------------------------------------------------


def test_the_page_escapes_every_text_embeds_figures_and_gives_each_row_its_command():
    png = PNG_MAGIC + b"not really a picture"
    evil = '<script>alert("x")</script> & <img src="https://example.org/x.png">'
    t = Table(evil, ("a<b", "n"), (("<i>x</i>", "1.5"), ("y & z", "-")), ("sitl campaign 'a b.toml' --out <d>",))
    page = report_html(Report("Study <1>", "sitl study s.toml --out d", "2026-12-23 18:00:00 UTC", "0.1.0",
                              (Section(evil, "sitl campaign x.toml --out d/campaign-x", (("k<", "v>"),),
                                       (evil,), (t,), (Figure(evil, png),)),)))
    assert "<script" not in page and "<i>x</i>" not in page and "https://" not in page
    assert html.escape(evil).replace("://", "&#58;//") in page and "&lt;i&gt;x&lt;/i&gt;" in page
    (image,) = _assert_self_contained(page)
    assert image == png
    assert page.count("sitl campaign &#x27;a b.toml&#x27; --out &lt;d&gt;") == 2  # both rows
    assert _rows_without_command(page) == []


def test_a_margins_document_gives_a_table_per_axis_each_row_with_its_margins_command():
    entry = MarginsEntry(0, "cdrc", "all", (5.0, 20.0), None, ("SIM_J_SCALE=1.1",))
    ok = {"gain_margin_db": 12.5, "phase_margin_deg": 48.25, "delay_margin_ms": 31.0, "disk_margin": 0.61,
          "crossover_hz": 2.345, "phase_crossover_hz": 9.8, "disk_gain_margin_db": 5.1, "disk_phase_margin_deg": 33.0,
          "max_angle_deg": 1.2, "saturation_pct": 0.0}
    why = "the identification flight diverged (|angle| > 60 deg): the loop is unstable at this amplitude"
    bad = {k: None for k in ok} | {"reasons": {"gain_margin_db": why}, "max_angle_deg": None, "saturation_pct": 3.0}
    doc = {"controller": "cdrc", "preset": "paper", "amplitude_rad_s2": 5.0, "margins": {"roll": ok, "pitch": ok},
           "by_amplitude": [{"amplitude_rad_s2": 5.0, "margins": {"roll": ok, "pitch": ok}},
                            {"amplitude_rad_s2": 20.0, "margins": {"roll": bad, "pitch": ok}}]}
    s = margins_section(entry, doc, None)
    assert [t.title for t in s.tables] == ["roll: loop broken at u_D", "pitch: loop broken at u_D"]
    roll = s.tables[0]
    assert roll.rows[0][:4] == ("5", "12.5", "48.25", "31")
    assert roll.rows[1][:3] == ("20", "-", "-")
    assert [roll.command(i) for i in range(2)] == [
        f"sitl margins --controller cdrc --axis roll --amplitude {a} --param SIM_J_SCALE=1.1 --json" for a in (5, 20)]
    assert any(why in n for n in s.notes)
    page = report_html(Report("m", "sitl study s.toml --out d", "now", "0", (s,)))
    assert _rows_without_command(page) == []
    assert "|angle| &gt; 60 deg" in page


def test_summary_markdown_tables_are_read_with_their_headings_and_escaped_bars():
    md = ("# Campaign: x\n\n- scenario: paper-2\n- re-run row 0 alone: `sitl sim --json`\n\n"
          "**Partial: 3 of 4 runs finished (interrupted).** more\n\n## Failed runs\n\n| run | why |\n|---:|---|\n"
          "| 3 | a \\| b |\n\n## Divergence\n\n| controller | rate |\n|---|---:|\n| pid | 0.0 % |\n")
    s = parse_summary_markdown(md)
    assert s.facts == (("scenario", "paper-2"), ("re-run row 0 alone", "sitl sim --json"))
    assert s.notes[0].startswith("Partial: 3 of 4")
    assert s.tables == (("Failed runs", ("run", "why"), (("3", "a | b"),)),
                        ("Divergence", ("controller", "rate"), (("pid", "0.0 %"),)))


# --- the real command line --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def flown_study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    d = tmp_path_factory.mktemp("study")
    _write(d, {"short.toml": SHORT, "c.toml": CAMPAIGN, "study.toml": STUDY})
    return d, _sitl("study", "study.toml", "--out", "out", "--workers", "2", cwd=d)


def test_sitl_study_flies_every_part_into_one_self_contained_report(flown_study):
    d, r = flown_study
    assert r.returncode == 0, r.stderr
    out = d / "out"
    page = (out / "report.html").read_text(encoding="utf-8")
    images = _assert_self_contained(page)
    # the campaign's three box plots and the margins entry's Bode figure, embedded byte for byte
    assert len(images) == 4
    assert (out / "campaign-c" / "max_error_true.png").read_bytes() in images
    assert (out / "margins-1.png").read_bytes() in images
    assert _rows_without_command(page) == []
    # each part's command, as its own command line takes it
    assert "<code>sitl campaign c.toml --out out/campaign-c</code>" in page
    assert "<code>sitl margins --controller pid --axis roll --amplitude 5 --json</code>" in page
    assert ("<code>sitl edge --controller rdcdrc --param SIM_MOTOR_TAU --from 0.02 --to 0.3 --scenario short.toml "
            "--seeds 1 --json</code>") in page
    assert "<code>sitl study study.toml --out out</code>" in page
    # the scenario's title, escaped
    assert "A &lt;b&gt;short&lt;/b&gt; step &amp; &quot;more&quot;" in page and "<b>short</b>" not in page
    # the campaign's tables are its summary's: the medians of summary.md are in the page
    summary = (out / "campaign-c" / "summary.md").read_text(encoding="utf-8")
    pid_median = re.search(r"^## max_abs_error_true_deg \(worst axis\)\n\n.*?^\| pid \| paper \| 2 \| ([^ ]+) \|",
                           summary, flags=re.S | re.M)
    assert pid_median is not None
    assert f'<td>pid</td><td>paper</td><td class="num">2</td><td class="num">{pid_median.group(1)}</td>' in page
    if (out / "campaign-c" / "summary.json").exists():  # the paired statistics, intervals included
        doc = json.loads((out / "campaign-c" / "summary.json").read_text(encoding="utf-8"))
        if doc.get("pairs"):
            assert "<th>ci95</th>" in page and "<th>p_value</th>" in page
    # the margins table holds the document's numbers
    margins = json.loads((out / "margins-1.json").read_text(encoding="utf-8"))["by_amplitude"][0]["margins"]["roll"]
    assert margins["crossover_hz"] is not None
    assert f'<td class="num">{margins["crossover_hz"]:.4g}</td>' in page
    # the edge's bracket, as sitl edge --json says it
    edge = json.loads((out / "edge-1.json").read_text(encoding="utf-8"))["edge"]
    assert edge["last_flying"] is not None and edge["first_diverging"] is not None
    assert (f'<td class="num">{edge["last_flying"]:.4g}</td><td class="num">{edge["first_diverging"]:.4g}</td>'
            in page)


def test_a_finished_study_folder_is_refused_without_force(flown_study):
    d, r = flown_study
    assert r.returncode == 0, r.stderr
    again = _sitl("study", "study.toml", "--out", "out", cwd=d, timeout=120)
    assert again.returncode == 2
    assert again.stderr.strip().count("\n") == 0, again.stderr
    assert "holds a finished study already (report.html); --force" in again.stderr


def test_a_campaign_file_given_to_sitl_study_is_the_report_of_that_campaign(tmp_path):
    _write(tmp_path, {"short.toml": SHORT,
                     "one.toml": 'scenario = "short.toml"\ncontrollers = ["pid", "rdcdrc"]\nseeds = [3]\n'})
    r = _sitl("study", "one.toml", "--out", "rep", "--workers", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    page = (tmp_path / "rep" / "report.html").read_text(encoding="utf-8")
    _assert_self_contained(page)
    assert "<h2>Campaign one</h2>" in page and "<code>sitl campaign one.toml --out rep/campaign-one</code>" in page
    assert (tmp_path / "rep" / "campaign-one" / "runs.csv").exists()
    assert "Margins" not in page and "Edge" not in page
    assert _rows_without_command(page) == []


@pytest.mark.parametrize("args, words", [
    (("study", "s.toml", "--out", "o", "--scheduler", "tcp://127.0.0.1:1"), ("--scheduler", "sitl campaign")),
    (("study", "s.toml", "--out", "o", "--param", "SIM_J_SCALE=1.1"), ("--param does not apply to sitl study",)),
    (("study", "nowhere.toml", "--out", "o"), ("nowhere.toml: no such study file",)),
    (("study", "s.toml", "--out", "o"), ("s.toml:8: [[margins]] 1 amplitdue: unknown key",)),
    (("study", "bad_ctrl.toml", "--out", "o"), ("bad_ctrl.toml:5: [[margins]] 1: unknown controller 'nope'",)),
])
def test_sitl_study_bad_input_is_one_line(tmp_path, args, words):
    _write(tmp_path, {"short.toml": SHORT, "c.toml": CAMPAIGN,
                      "s.toml": STUDY.replace("amplitude = [5.0]", "amplitdue = [5.0]"),
                      "bad_ctrl.toml": STUDY.replace('controller = "pid"', 'controller = "nope"')})
    r = _sitl(*args, cwd=tmp_path, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()  # nothing flown, no folder made
