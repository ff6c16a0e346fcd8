"""Every command in the fenced `sh` blocks of the README and of the manual (docs/**/*.md), run as written.

The README and every page of docs/ are read here: every command line of an `sh` block (comments
stripped, `;`-joined commands split) must match exactly one row of KINDS, the table below, which
says how that kind of command is run and what proves it worked. A command the table does not know
fails `test_every_readme_command_is_known`, naming its page, so nobody adds an untested command; a
row no command matches fails it too, so the table cannot go stale. A command shown on two pages is
run once. Commands too long for a test (`sitl tune`, the 768-run studies) are in `text` blocks.

Commands run in a fresh folder (pytest's tmp_path) that holds a `.venv` symlink to the venv
running the tests, exactly as a user types them (`bash -c`, so globs and redirections are the
shell's). Placeholder files (`LOG.mcap`, `IN.tlog`, `key.bin`, the dated
`logs/gcs-20261214T120000Z.mcap`) are made by the test under those very names, so even those
commands run verbatim; the table says what each one is. Everything flies lockstep or briefly
in real time; the slow ones (the `gcs compare` + `gcs report` flow, each `sitl sim --compare`)
are a test each. The two fresh-machine commands are not re-run: their install steps are
checked against `.ci/run`, which is what CI runs; their last part (`.venv/bin/gcs`) is the TUI
command, which its own test runs; they must be the README's own. The SITL server commands bind
the README's fixed port 127.0.0.1:14560 and are probed with a HEARTBEAT over UDP; the Foxglove
commands serve the port they name. Each such command runs in a network namespace of its own
(tests/netns.py: `unshare -n`, as root), its probes and second commands (MAVProxy, the TUI) made
in that namespace, so no fixed port is bound in the host's network and a user's running `sitl`
is never in the way. Only where namespaces are unavailable (not root, or no `unshare`/`nsenter`)
do they fall back to the host's network, one at a time per port under a file lock.
"""

from __future__ import annotations

import json
import math
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from mavclient import MavClient
from netns import Isolation, isolation
from waits import wait_until

from logio.reader import channel_counts

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = REPO / "docs"
CI_RUN = REPO / ".ci" / "run"
VENV = Path(sys.prefix)
SITL_ADDR = ("127.0.0.1", 14560)  # the README's: `sitl` binds it, `--connect` and MAVProxy use it
DATED = "logs/gcs-20261214T120000Z.mcap"  # the README's example of a dated recording name

# --- the README's commands ------------------------------------------------------------------


def _split_line(line: str) -> list[str]:
    """One shell line without its comment, split at `;` (outside quotes); `&&` chains stay whole."""
    parts: list[str] = []
    cur: list[str] = []
    quote = ""
    for i, ch in enumerate(line):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            break
        elif ch == ";":
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur))
    return [" ".join(p.split()) for p in parts if p.strip()]


def readme_commands(text: str) -> list[str]:
    """Every command of the fenced ```sh blocks, in order."""
    commands, in_sh = [], False
    for line in text.splitlines():
        fence = line.strip()
        if fence.startswith("```"):
            in_sh = not in_sh and fence[3:].strip() == "sh"
            continue
        if in_sh:
            commands += _split_line(line)
    return commands


@dataclass(frozen=True)
class Kind:
    name: str
    pattern: str  # a regular expression the whole command matches
    run: str  # how the test runs it
    proof: str  # what shows that it worked
    made: str = ""  # the placeholder files the test makes, under the README's own names


KINDS: tuple[Kind, ...] = (
    Kind("fresh-main", r"python3 -m venv \.venv && \.venv/bin/pip install -e \. && \.venv/bin/gcs",
         "not re-run: its install steps are compared with .ci/run's; `.venv/bin/gcs` is the tui kind",
         "the venv and pip steps are the README test command's (the one .ci/run runs) without its extra"),
    Kind("fresh-test", r"python3 -m venv \.venv && \.venv/bin/pip install -e '\.\[test\]' && "
         r"\.venv/bin/python -m pytest -q",
         "not re-run (it is this suite)", "the line is, character for character, a line of .ci/run"),
    Kind("pip-extra", r"\.venv/bin/pip install -e '\.\[(\w+)\]'",
         "not re-run", "pyproject.toml declares the extra and .ci/run installs it with the same pip"),
    Kind("sitl-sim", r"\.venv/bin/sitl sim --scenario [\w.-]+(?: --controller \w+| --compare)(?: --baselines \w+)?"
         r"(?: --link [\w-]+)?",
         "run to its exit", "exit 0; per run three axis lines of finite max |e| and an onboard log that "
         "reads as MCAP with /fc/control; with --compare the Roll/Pitch/Yaw table of PID, CDRC, RDCDRC"),
    Kind("sitl-sim-plant", r"\.venv/bin/sitl sim --scenario [\w.-]+ --compare --no-log(?: --baselines \w+)?"
         r"(?: --param [A-Z0-9_]+=[\d.]+| --preset-file presets/[\w.-]+\.toml)+",
         "run to its exit", "exit 0; the Roll/Pitch/Yaw table of PID, CDRC, RDCDRC; no onboard log",
         made="presets/: a copy of the repo's presets/ folder"),
    Kind("sitl-campaign", r"\.venv/bin/sitl campaign campaigns/[\w.-]+\.toml --out [\w-]+",
         "run to its exit", "exit 0; OUT/runs.csv has one row per run with the contract's columns, OUT/summary.md "
         "and the box plots exist", made="campaigns/ and presets/: copies of the repo's folders"),
    Kind("gcs-link-budget", r"\.venv/bin/gcs link-budget --profile [\w-]+",
         "run to its exit", "exit 0; the SET_ATTITUDE_TARGET row reads 51 bytes, 200/s, 102,000 bit/s; a line says "
         "how many setpoints of 200 per second get through"),
    Kind("gcs-fly-link", r"\.venv/bin/gcs fly --scenario [\w.-]+ --link [\w-]+ --lockstep",
         "run to its exit", "exit 0; the error table; the recording's parameters hold the profile's LINK_BAUD"),
    Kind("gcs-fly-foxglove", r"\.venv/bin/gcs fly --scenario [\w.-]+ --lockstep --foxglove (\d+)",
         "in the background; a foxglove.sdk.v1 client subscribes to /mavlink/rx/ATTITUDE",
         "the `foxglove: ws://127.0.0.1:PORT` line on stderr; an ATTITUDE message received live; exit 0"),
    Kind("gcs-replay-foxglove", r"\.venv/bin/gcs replay logs/gcs-20261214T120000Z\.mcap --foxglove 8765",
         "in the background; a foxglove.sdk.v1 client (tests/foxglove_replay_client.py) plays it at 16x, "
         "then SIGINT", "the `foxglove: ws://127.0.0.1:8765` line; an ATTITUDE frame received; exit 0",
         made=f"{DATED}: a copy of the gcs-fly recording"),
    Kind("gcs-fly", r"\.venv/bin/gcs fly --scenario [\w.-]+ --controller \w+ --lockstep",
         "run to its exit (once per module, its files shared)",
         "exit 0; the error table; the recording it names, and one onboard log, both in logs/"),
    Kind("gcs-compare", r"\.venv/bin/gcs compare --scenario [\w.-]+ --lockstep",
         "run to its exit, in a folder that already holds the gcs-fly command's files",
         "exit 0; the Roll/Pitch/Yaw table of PID, CDRC, RDCDRC; three recordings and three more onboard logs "
         "(one SITL a flight)"),
    Kind("gcs-report", r"\.venv/bin/gcs report logs/gcs-\*\.mcap --onboard logs/sitl-\*\.mcap --out report/",
         "right after gcs-compare in the same folder (so the globs expand to 4 recordings and 4 onboard logs)",
         "exit 0; report/report.md names every flight, each paired with its 1 kHz onboard log; its PNGs exist"),
    Kind("gcs-report-json", r"\.venv/bin/gcs report logs/gcs-\*\.mcap --onboard logs/sitl-\*\.mcap --json > "
         r"[\w./-]+\.json",
         "after gcs-report in the same folder",
         "exit 0; the file is one JSON document: every flight once from telemetry and once from its onboard log"),
    Kind("gcs-replay", r"\.venv/bin/gcs replay logs/gcs-20261214T120000Z\.mcap",
         "in tmux (100x30), then `q`", "the REPLAY bar names the file and its length; exit 0",
         made=f"{DATED}: a copy of the gcs-fly recording"),
    Kind("gcs-recover", r"\.venv/bin/gcs recover logs/gcs-20261214T120000Z\.mcap",
         "run to its exit", "exit 0; logs/gcs-20261214T120000Z.recovered.mcap opens, with ATTITUDE frames",
         made=f"{DATED}: the gcs-fly recording cut at 60 % of its bytes, as a killed writer leaves it"),
    Kind("gcs-export", r"\.venv/bin/gcs export LOG\.mcap --tlog OUT\.tlog",
         "run to its exit", "exit 0; OUT.tlog holds MAVLink frames (gcs import reads it back, below)",
         made="LOG.mcap: a copy of the gcs-fly recording"),
    Kind("gcs-import", r"\.venv/bin/gcs import IN\.tlog --mcap OUT\.mcap",
         "run to its exit, after gcs-export", "exit 0; OUT.mcap opens, with ATTITUDE frames",
         made="IN.tlog: the OUT.tlog gcs-export wrote"),
    Kind("sitl-serve", r"\.venv/bin/sitl",
         "started; probed over UDP; SIGINT", "'listening on 127.0.0.1:14560'; a HEARTBEAT is answered by the "
         "vehicle's HEARTBEAT; exit 0 on SIGINT; an onboard log logs/sitl-*.mcap"),
    Kind("sitl-serve-link", r"\.venv/bin/sitl (?:--link [\w-]+|--lockstep(?: --param LINK_[A-Z_]+=[\d.]+)+)",
         "started; probed over UDP; SIGINT", "as sitl-serve (lockstep: as sitl-serve-lockstep); --stats-json is "
         "not asked: the LINK_* values are read back by PARAM_REQUEST_READ"),
    Kind("sitl-serve-lockstep", r"\.venv/bin/sitl --lockstep",
         "started; probed over UDP; SIGINT", "as sitl-serve, and a setpoint stamped 5 ms is acknowledged by "
         "SYSTEM_TIME 5 ms"),
    Kind("sitl-serve-signing", r"\.venv/bin/sitl --signing-key key\.bin",
         "started; probed over UDP; SIGINT", "a HEARTBEAT signed with the key is answered by a signed HEARTBEAT; "
         "an unsigned setpoint is refused and counted in SYS_STATUS errors_comm; exit 0",
         made="key.bin: 32 random bytes"),
    Kind("mavproxy", r"\.venv/bin/mavproxy\.py --master=udpout:127\.0\.0\.1:14560",
         "skipped unless .venv/bin/mavproxy.py exists; else against the sitl-serve command, stdin "
         "`param show RD_*`, `param set RD_K2 3`", "MAVProxy detects vehicle 1 and shows RD_K2 as 3"),
    Kind("tui", r"\.venv/bin/gcs",
         "in tmux (100x30), then `q`", "LINK OK and the fly screen; exit 0; a recording in logs/"),
    Kind("tui-connect", r"\.venv/bin/gcs --connect udpout:127\.0\.0\.1:14560",
         "in tmux (100x30) against the sitl-serve command, then `q`", "LINK OK and the fly screen; exit 0"),
)

KINDS_BY_NAME = {k.name: k for k in KINDS}


def kinds_of(command: str) -> list[Kind]:
    return [k for k in KINDS if re.fullmatch(k.pattern, command)]


def pages() -> list[Path]:
    """The README, then every page of the manual."""
    return [README, *sorted(DOCS.rglob("*.md"))]


def commands_by_page() -> dict[str, list[str]]:
    """Each page's commands (its path relative to the repo), in order."""
    return {str(p.relative_to(REPO)): readme_commands(p.read_text(encoding="utf-8")) for p in pages()}


def _commands() -> list[str]:
    """Every command of every page, each once, in page order."""
    return list(dict.fromkeys(c for found in commands_by_page().values() for c in found))


def commands_of(name: str) -> list[str]:
    return [c for c in _commands() if [k.name for k in kinds_of(c)] == [name]]


def _one(name: str) -> str:
    found = commands_of(name)
    if not found:
        pytest.fail(f"neither the README nor docs/ has a {name} command, which this test needs")
    return found[0]


# --- running them -----------------------------------------------------------------------------


def fresh_folder(path: Path) -> Path:
    """A folder as a user's checkout looks to the README's commands: `.venv` there."""
    if not (VENV / "bin" / "gcs").exists():
        pytest.skip(f"the venv running the tests ({VENV}) has no bin/gcs: not an editable install")
    path.mkdir(parents=True, exist_ok=True)
    (path / ".venv").symlink_to(VENV)
    return path


def run(command: str, folder: Path, timeout_s: float = 300.0) -> subprocess.CompletedProcess[str]:
    """The command as written, by bash, in `folder`."""
    done = subprocess.run(["bash", "-c", command], cwd=folder, capture_output=True, text=True,
                          timeout=timeout_s, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, (f"`{command}` exited {done.returncode}\nstdout:\n{done.stdout}\n"
                                  f"stderr:\n{done.stderr}")
    return done


AXIS_ROW = re.compile(r"^\s*(roll|pitch|yaw)\s+max \|e\|\s+(\S+) deg", re.M)
TABLE_ROW = re.compile(r"^(Roll|Pitch|Yaw)\s+(\d+\.\d+) \(\s*\S+\)\s+(\d+\.\d+) \(\s*\S+\)\s+(\d+\.\d+) \(", re.M)


def assert_paper_table(text: str) -> None:
    header = re.search(r"^Angles \(deg\)\s+PID\s+CDRC\s+RDCDRC\s*$", text, re.M)
    assert header, f"no PID/CDRC/RDCDRC table:\n{text}"
    assert [m.group(1) for m in TABLE_ROW.finditer(text)] == ["Roll", "Pitch", "Yaw"], text


def logs(folder: Path, pattern: str) -> list[Path]:
    return sorted((folder / "logs").glob(pattern))


# --- the table and the README agree ------------------------------------------------------------


def test_every_readme_command_is_known():
    by_page = commands_by_page()
    assert len(by_page["README.md"]) >= 10, f"the README's sh blocks were not found: {by_page['README.md']}"
    commands = _commands()
    unknown = [f"{page}: {c}" for page, found in by_page.items() for c in found if not kinds_of(c)]
    assert not unknown, ("commands this test does not know (add a row to KINDS, with how it is run "
                         f"and what proves it works; or show a long run in a `text` block): {unknown}")
    ambiguous = {c: [k.name for k in kinds_of(c)] for c in commands if len(kinds_of(c)) > 1}
    assert not ambiguous, ambiguous
    unused = [k.name for k in KINDS if not any(re.fullmatch(k.pattern, c) for c in commands)]
    assert not unused, f"rows of KINDS no command of the README or docs/ matches any more (remove them): {unused}"


def test_the_front_page_has_the_quick_start():
    # the README is the front page: the fresh-machine commands, an offline and a MAVLink flight, the TUI
    readme = [[k.name for k in kinds_of(c)] for c in commands_by_page()["README.md"]]
    for name in ("fresh-main", "fresh-test", "sitl-sim", "gcs-fly", "sitl-serve", "tui"):
        assert [name] in readme, f"the README has no {name} command"
    assert len(README.read_text(encoding="utf-8").splitlines()) <= 300, "the README is a front page: at most 300 lines"


def test_the_docs_pages_are_found():
    # the manual's commands are collected from these pages, or the rows they feed pass vacuously
    found = commands_by_page()
    assert {"docs/foxglove.md", "docs/link-flights.md", "docs/plant.md"} <= {p for p, c in found.items() if c}


def test_the_parser_reads_comments_chains_and_quotes():
    text = ("x\n```sh\na b   # c; d\n\ne f; g h  # i\nj 'k; #l' && m\n```\n```\nnot sh\n```\n"
            "```sh\nn\n```\n")
    assert readme_commands(text) == ["a b", "e f", "g h", "j 'k; #l' && m", "n"]


def test_the_fresh_machine_commands_are_what_ci_runs():
    ci_lines = [line.strip() for line in CI_RUN.read_text().splitlines()]
    test_line, main_line = _one("fresh-test"), _one("fresh-main")
    assert test_line in ci_lines, f"`{test_line}` is not a line of .ci/run"
    test_steps, main_steps = test_line.split(" && "), main_line.split(" && ")
    assert main_steps[0] == test_steps[0]
    assert shlex.split(main_steps[1]) == [t.replace(".[test]", ".") for t in shlex.split(test_steps[1])]
    assert [k.name for k in kinds_of(main_steps[2])] == ["tui"]  # run by test_tui


def test_pip_extras_are_what_ci_installs():
    import tomllib

    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    ci_pips = [shlex.split(part) for line in CI_RUN.read_text().splitlines()
               for part in re.split(r"&&|\|\|", line) if ".venv/bin/pip install" in part]
    for command in commands_of("pip-extra"):
        extra = re.fullmatch(KINDS_BY_NAME["pip-extra"].pattern, command).group(1)
        assert extra in extras, f"pyproject.toml has no [{extra}] extra"
        # -q and --no-compile change what pip prints and whether it compiles bytecode, not what it installs
        assert shlex.split(command) in [[t for t in p if t not in ("-q", "--no-compile")] for p in ci_pips], \
            f"`{command}` is not how .ci/run installs [{extra}]"


@pytest.mark.parametrize("page", ["README.md", "docs/tui.md"])
def test_the_readme_key_map_is_the_tuis(page):
    """The key table of the README (and of the TUI's page) names, per screen, exactly the keys the TUI binds there."""
    from gcs.tui.screens.help import keymap_rows

    bound: dict[str, set[str]] = {}
    for screen, label, _what in keymap_rows():
        keys = [label] if label == "/" else label.split("/")
        bound.setdefault(screen, set()).update(keys)
    text = (REPO / page).read_text(encoding="utf-8")
    rows = re.findall(r"^\| (\w+) \| ((?:`[^`]+` ?)+) \| [^|]+ \|$", text, re.M)
    assert rows, f"no key table in {page}"
    readme: dict[str, set[str]] = {}
    for screen, keys in rows:
        readme.setdefault(screen, set()).update(re.findall(r"`([^`]+)`", keys))
    assert readme == bound


# --- offline ------------------------------------------------------------------------------------


@pytest.mark.parametrize("command", commands_of("sitl-sim"))
def test_sitl_sim(command, tmp_path):
    folder = fresh_folder(tmp_path)
    done = run(command, folder)
    out = done.stdout
    runs = 3 if "--compare" in command else 1
    values = [float(m.group(2)) for m in AXIS_ROW.finditer(out)]
    assert len(values) == 3 * runs and all(math.isfinite(v) for v in values), out
    onboard = re.findall(r"onboard log: (\S+\.mcap)", out)
    assert len(onboard) == runs, out
    for path in onboard:
        assert channel_counts(folder / path).get("/fc/control", 0) > 0
    if "--compare" in command:
        assert_paper_table(out)


@pytest.mark.parametrize("command", commands_of("sitl-sim-plant"))
def test_sitl_sim_plant(command, tmp_path):
    folder = fresh_folder(tmp_path)
    shutil.copytree(REPO / "presets", folder / "presets")
    done = run(command, folder)
    assert_paper_table(done.stdout)
    assert not logs(folder, "sitl-*.mcap") and "onboard log:" not in done.stdout


@pytest.mark.parametrize("command", commands_of("sitl-campaign"))
def test_sitl_campaign(command, tmp_path):
    import csv

    from sitl.studies.campaign.spec import parse_spec

    folder = fresh_folder(tmp_path)
    shutil.copytree(REPO / "campaigns", folder / "campaigns")
    shutil.copytree(REPO / "presets", folder / "presets")
    spec_path, out = re.fullmatch(r"\S+ campaign (\S+) --out (\S+)", command).groups()
    n_runs = parse_spec((folder / spec_path).read_text(), str(folder / spec_path)).n_runs
    run(command, folder, timeout_s=600.0)
    with open(folder / out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == n_runs and [r["run"] for r in rows] == [str(i) for i in range(n_runs)]
    assert {"controller", "preset", "seed", "max_abs_error_true_deg_pitch", "diverged"} <= set(rows[0])
    assert (folder / out / "summary.md").read_text().strip()
    assert list((folder / out).glob("*.png"))


@pytest.mark.parametrize("command", commands_of("gcs-link-budget"))
def test_gcs_link_budget(command, tmp_path):
    out = run(command, fresh_folder(tmp_path)).stdout
    rows = [line.split() for line in out.splitlines() if line.strip().startswith("SET_ATTITUDE_TARGET")]
    assert rows and rows[0][:4] == ["SET_ATTITUDE_TARGET", "51", "200", "102,000"], out
    assert re.search(r"about \d+ of 200 per second get through", out), out


# --- headless ground station -------------------------------------------------------------------


@pytest.fixture
def foxglove_ports() -> Iterator[Isolation]:
    """The Foxglove commands' fixed ports: each command in its own network namespace (or, the fallback,
    one such command at a time on each port of the host's network)."""
    ports = sorted({int(p) for c in _commands() for p in re.findall(r"--foxglove (\d+)", c)})
    with isolation(ports) as net:
        yield net


@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> Path:
    """A folder in which the README's `gcs fly` command ran; its stdout in fly.out."""
    folder = fresh_folder(tmp_path_factory.mktemp("readme-fly"))
    done = run(_one("gcs-fly"), folder)
    (folder / "fly.out").write_text(done.stdout)
    return folder


def recording_of(folder: Path) -> Path:
    found = logs(folder, "gcs-*.mcap")
    assert len(found) == 1, found
    return found[0]


def test_gcs_fly(flown):
    out = (flown / "fly.out").read_text()
    assert re.search(r"^Axis\s+max \|e\| \(deg\)\s+RMS \(deg\)$", out, re.M), out
    named = re.search(r"^recording: (\S+\.mcap)$", out, re.M)
    assert named and (flown / named.group(1)) == recording_of(flown), out
    assert channel_counts(recording_of(flown)).get("/mavlink/rx/ATTITUDE", 0) > 0
    onboard = logs(flown, "sitl-*.mcap")
    assert len(onboard) == 1 and channel_counts(onboard[0]).get("/fc/control", 0) > 0


@pytest.mark.parametrize("command", commands_of("gcs-fly-link"))
def test_gcs_fly_link(command, tmp_path):
    folder = fresh_folder(tmp_path)
    out = run(command, folder).stdout
    assert re.search(r"^Axis\s+max \|e\| \(deg\)\s+RMS \(deg\)$", out, re.M), out
    (recording,) = logs(folder, "gcs-*.mcap")
    assert channel_counts(recording).get("/mavlink/tx/PARAM_SET", 0) >= 8  # the profile's LINK_* values


@pytest.mark.parametrize("command", commands_of("gcs-fly-foxglove"))
def test_gcs_fly_foxglove(command, tmp_path, foxglove_ports):
    from foxglove_client import FoxgloveClient

    port = int(re.fullmatch(KINDS_BY_NAME["gcs-fly-foxglove"].pattern, command).group(1))
    folder = fresh_folder(tmp_path)
    net = foxglove_ports
    proc = subprocess.Popen(net.argv(command), cwd=folder, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        lines: list[str] = []
        for line in proc.stderr:
            lines.append(line)
            if line.startswith("foxglove: ws://"):
                break
        assert lines and lines[-1].strip() == f"foxglove: ws://127.0.0.1:{port}", lines
        threading.Thread(target=proc.stderr.read, daemon=True).start()  # the pipe never fills
        with net.make(proc.pid, lambda: FoxgloveClient(f"ws://127.0.0.1:{port}")) as client:
            topics = client.wait_topics(["/mavlink/rx/ATTITUDE"], 60.0)
            client.subscribe([topics["/mavlink/rx/ATTITUDE"]["id"]])
            client.wait_for(lambda: client.messages_on("/mavlink/rx/ATTITUDE"), 60.0, "a live ATTITUDE")
        assert proc.wait(timeout=300) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_gcs_compare_then_report(flown, tmp_path):
    """compare, then the report commands as written: 4 flights in 4 recordings, 4 onboard logs (compare flies its
    flights side by side, one SITL each)."""
    folder = fresh_folder(tmp_path)
    (folder / "logs").mkdir()
    for path in logs(flown, "*.mcap"):
        shutil.copy2(path, folder / "logs" / path.name)
    fly_onboard = {p.name for p in logs(folder, "sitl-*.mcap")}
    compare = run(_one("gcs-compare"), folder)
    assert_paper_table(compare.stdout)
    named = re.findall(r"^recording (\w+): (\S+\.mcap)$", compare.stdout, re.M)
    assert [n for n, _ in named] == ["pid", "cdrc", "rdcdrc"], compare.stdout
    assert all((folder / p).exists() for _, p in named)
    assert len(logs(folder, "gcs-*.mcap")) == 4 and len(logs(folder, "sitl-*.mcap")) == 4

    scenario = re.search(r"--scenario ([\w.-]+)", _one("gcs-compare")).group(1)
    flown_run = "{}-{}".format(*re.search(r"--scenario ([\w.-]+) --controller (\w+)", _one("gcs-fly")).groups())
    expected = {flown_run} | {f"{scenario}-{c}" for c in ("pid", "cdrc", "rdcdrc")}
    compare_onboard = {f"logs/{p.name}" for p in logs(folder, "sitl-*.mcap")} - {f"logs/{n}" for n in fly_onboard}
    # paired by the vehicle's identity, clock and attitudes: every SITL is system 1 with a clock from 0, and
    # each compare flight had a SITL of its own, so each has its own onboard log
    compared = sorted(expected - {flown_run})

    for command in commands_of("gcs-report"):
        run(command, folder)
        md = (folder / "report" / "report.md").read_text()
        listed = re.findall(r"^\| \[([\w.-]+)\]\(#run-[\w.-]+\) \| .*\| 1 kHz onboard log \| yes \|", md, re.M)
        assert sorted(listed) == sorted(expected), md[:3000]
        sections = dict(re.findall(r"^## Run ([\w.-]+)\n(?:.*\n)*?- Onboard log: `([^`]+)`", md, re.M))
        assert set(sections) == expected and sections[flown_run] == f"logs/{min(fly_onboard)}", md[:3000]
        assert sorted(sections[name] for name in compared) == sorted(compare_onboard), md[:3000]
        assert len(list((folder / "report").glob("*.png"))) >= len(expected)

    for command in commands_of("gcs-report-json"):
        run(command, folder)
        out = folder / re.search(r"> ([\w./-]+\.json)$", command).group(1)
        runs = json.loads(out.read_text())["runs"]
        pairs = sorted((r["name"], r["source"]) for r in runs)
        assert pairs == sorted((n, s) for n in expected for s in ("onboard", "telemetry"))
        assert all(r["complete"] for r in runs)


def test_gcs_recover(flown, tmp_path):
    folder = fresh_folder(tmp_path)
    (folder / "logs").mkdir()
    data = recording_of(flown).read_bytes()
    (folder / DATED).write_bytes(data[: int(len(data) * 0.6)])
    for command in commands_of("gcs-recover"):
        run(command, folder)
        recovered = folder / DATED.replace(".mcap", ".recovered.mcap")
        assert channel_counts(recovered).get("/mavlink/rx/ATTITUDE", 0) > 0


def test_gcs_export_then_import(flown, tmp_path):
    folder = fresh_folder(tmp_path)
    shutil.copy2(recording_of(flown), folder / "LOG.mcap")
    for command in commands_of("gcs-export"):
        run(command, folder)
        assert (folder / "OUT.tlog").stat().st_size > 0
    shutil.copy2(folder / "OUT.tlog", folder / "IN.tlog")
    for command in commands_of("gcs-import"):
        run(command, folder)
        topics = channel_counts(folder / "OUT.mcap")
        assert topics.get("/mavlink/rx/ATTITUDE", 0) == channel_counts(folder / "LOG.mcap")["/mavlink/rx/ATTITUDE"]


# --- in a terminal -------------------------------------------------------------------------------


def tmux_pane(command: str, folder: Path):
    from test_tui_tmux import TMUX, Pane

    if TMUX is None:
        pytest.skip("tmux is not installed")
    # COLUMNS/LINES from the tmux server's environment would override the pane's real size
    return Pane(f"unset COLUMNS LINES; cd {shlex.quote(str(folder))} && {command}", 100, 30,
                folder / "exit-status")


def wait_match(pane, pattern: str, timeout_s: float = 30.0) -> str:
    """The screen once `pattern` matches on it."""
    seen: list[str] = []

    def matches() -> bool:
        seen[:] = [pane.text()]
        return re.search(pattern, seen[0]) is not None

    if not wait_until(matches, timeout_s, poll_s=0.1):
        raise AssertionError(f"/{pattern}/ not on the screen after {timeout_s:g} s:\n{seen[0]}")
    return seen[0]


def quit_pane(pane) -> None:
    pane.keys("q")
    status = pane.exit_status()
    assert status == "0", f"exit status {status!r}:\n{pane.text()}"


@pytest.mark.parametrize("command", commands_of("gcs-replay"))
def test_gcs_replay(command, flown, tmp_path):
    folder = fresh_folder(tmp_path)
    (folder / "logs").mkdir()
    shutil.copy2(recording_of(flown), folder / DATED)
    pane = tmux_pane(command, folder)
    try:
        pane.wait("REPLAY", 90.0)
        screen = wait_match(pane, r"REPLAY\s+gcs-20261214T120000Z\.mcap .*\d\d:\d\d\.\d / \d\d:\d\d\.\d")
        assert Path(DATED).name in screen
        quit_pane(pane)
    finally:
        pane.close()


@pytest.mark.parametrize("command", commands_of("gcs-replay-foxglove"))
def test_gcs_replay_foxglove(command, flown, tmp_path, foxglove_ports):
    from foxglove_replay_client import MessageData, ReplayClient

    folder = fresh_folder(tmp_path)
    (folder / "logs").mkdir()
    shutil.copy2(recording_of(flown), folder / DATED)
    net = foxglove_ports
    proc = subprocess.Popen(net.argv(command), cwd=folder, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL)
    try:
        line = proc.stderr.readline()
        assert line.startswith("foxglove: ws://127.0.0.1:8765 "), line
        with net.make(proc.pid, lambda: ReplayClient("ws://127.0.0.1:8765")) as client:
            subs = client.subscribe("/mavlink/rx/ATTITUDE")
            assert client.request("play", 16.0).status == "playing"
            frame = client.wait_for(lambda m: isinstance(m, MessageData), 30.0)
            assert isinstance(frame, MessageData) and subs[frame.subscription_id] == "/mavlink/rx/ATTITUDE"
            assert "time_boot_ms" in json.loads(frame.data)  # an ATTITUDE message, decoded as the recording holds it
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("command", commands_of("tui"))
def test_tui(command, tmp_path):
    folder = fresh_folder(tmp_path)
    pane = tmux_pane(command, folder)
    try:
        pane.wait("LINK OK", 90.0)
        pane.wait("Attitude deg")
        quit_pane(pane)
    finally:
        pane.close()
    assert logs(folder, "gcs-*.mcap"), "the TUI recorded nothing"


# --- the SITL server on the README's port ------------------------------------------------------


@pytest.fixture
def readme_port() -> Iterator[Isolation]:
    """127.0.0.1:14560 for each README server: its own network namespace (or, the fallback, one
    server at a time on the host's port)."""
    with isolation([SITL_ADDR[1]]) as net:
        yield net


class Server:
    """A README `sitl` command started as written in `folder` (in its own network namespace when
    `net` isolates); stop() sends SIGINT. `client()` makes a MavClient where the server is."""

    def __init__(self, command: str, folder: Path, net: Isolation) -> None:
        self.command = command
        self.net = net
        self.err = open(folder / "sitl.err", "w")
        self.err_path = folder / "sitl.err"
        self.proc = subprocess.Popen(net.argv(command), cwd=folder, stdout=subprocess.PIPE,
                                     stderr=self.err, text=True, stdin=subprocess.DEVNULL)
        self.lines: list[str] = []
        started = threading.Event()
        threading.Thread(target=self._read, args=(started,), daemon=True).start()
        started.wait(30.0)
        line = self.lines[0].strip() if self.lines else ""
        if line != f"listening on {SITL_ADDR[0]}:{SITL_ADDR[1]}":
            self.stop()
            raise AssertionError(f"`{command}` did not start: {line!r}\n{self.err_path.read_text()}")

    def client(self, key: bytes | None = None) -> MavClient:
        return self.net.make(self.proc.pid, lambda: MavClient(SITL_ADDR, key=key))

    def enter(self, command: str) -> str:
        """`command` as a shell line that runs where the server is."""
        return self.net.enter(self.proc.pid, command)

    def _read(self, started: threading.Event) -> None:
        """Every stdout line (so the pipe never fills); `started` once the first has come, or at EOF."""
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            started.set()
        started.set()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(20.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        self.err.close()
        return rc


@pytest.mark.parametrize("name", ["sitl-serve", "sitl-serve-lockstep", "sitl-serve-signing", "sitl-serve-link"])
def test_sitl_server(name, tmp_path, readme_port):
    from pymavlink.dialects.v20 import common as mav

    commands = commands_of(name)
    if not commands:
        pytest.skip(f"the README has no {name} command")  # test_every_readme_command_is_known says so
    folder = fresh_folder(tmp_path)
    key = os.urandom(32)
    (folder / "key.bin").write_bytes(key)
    for command in commands:
        server = Server(command, folder, readme_port)
        try:
            with server.client(key=key if name == "sitl-serve-signing" else None) as c:
                hb = None
                for _ in range(10):  # an emulated radio may lose a heartbeat either way
                    c.heartbeat()
                    try:
                        hb = c.wait_for("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout=2.0)
                        break
                    except AssertionError:
                        continue
                assert hb is not None and hb.type == mav.MAV_TYPE_QUADROTOR
                if name == "sitl-serve-lockstep" or (name == "sitl-serve-link" and "--lockstep" in command):
                    c.setpoint(5)
                    c.wait_ack_ms(5)
                if name == "sitl-serve-signing":
                    assert hb.get_header().incompat_flags & mav.MAVLINK_IFLAG_SIGNED
                    base = c.sys_status().errors_comm
                    with server.client() as unsigned:
                        unsigned.setpoint(0)
                    c.barrier()
                    assert c.sys_status().errors_comm == base + 1
        finally:
            rc = server.stop()
        assert rc == 0, f"`{command}` exited {rc} on SIGINT:\n{server.err_path.read_text()}"
        assert logs(folder, "sitl-*.mcap"), "no onboard log"


@pytest.mark.parametrize("command", commands_of("tui-connect"))
def test_tui_connect(command, tmp_path, readme_port):
    folder = fresh_folder(tmp_path)
    server = Server(_one("sitl-serve"), folder, readme_port)
    try:
        pane = tmux_pane(server.enter(command), folder)
        try:
            pane.wait("LINK OK", 90.0)
            pane.wait("Attitude deg")
            quit_pane(pane)
        finally:
            pane.close()
    finally:
        assert server.stop() == 0


@pytest.mark.parametrize("command", commands_of("mavproxy"))
def test_mavproxy(command, tmp_path, readme_port):
    if not (VENV / "bin" / "mavproxy.py").exists():
        pytest.skip("MAVProxy is not installed (.venv/bin/pip install -e '.[mavproxy]')")
    from test_sitl_mavproxy import Lines

    folder = fresh_folder(tmp_path)
    server = Server(_one("sitl-serve"), folder, readme_port)
    proc = subprocess.Popen(["bash", "-c", f"exec {server.enter(command)}"], cwd=folder, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    out = Lines(proc.stdout)
    try:
        out.wait(r"Detected vehicle 1:1", 30.0)
        out.wait(r"Received \d+ parameters", 30.0)
        proc.stdin.write("param show RD_*\n")
        proc.stdin.flush()
        out.wait(r"RD_K1\s+\d")
        proc.stdin.write("param set RD_K2 3\n")
        proc.stdin.flush()

        def shows_3() -> bool:  # MAVProxy's cache takes the value when the PARAM_VALUE echo arrives
            proc.stdin.write("param show RD_K2\n")
            proc.stdin.flush()
            return re.search(r"RD_K2\s+3(\.0+)?\b", out.wait(r"RD_K2\s+\d")) is not None

        if not wait_until(shows_3, 30.0, poll_s=0.1):
            raise AssertionError("MAVProxy never showed RD_K2 3:\n" + "\n".join(out.seen))
        proc.stdin.write("exit\n")
        proc.stdin.close()
    finally:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:  # MAVProxy's own shutdown is not under test
            proc.kill()
            proc.wait()
        assert server.stop() == 0
