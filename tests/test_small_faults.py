"""Small faults users met (issue 22, part 5), each with the behaviour that fixes it: real
processes of `gcs` and `sitl`, a real lockstep SITL, real MCAP recordings, a real Foxglove
bridge and WebSocket client, a real pytest run of the `vehicle` fixture."""

from __future__ import annotations

import logging
import os
import re
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from gcs_procs import REPO, env, popen_gcs, run_gcs, start_sitl, wait_until

SHORT_STEP = ('name = "short-step"\nduration_s = 1.5\n[[setpoint]]\naxis = "roll"\nkind = "step"\nstart_s = 0.2\n'
              'end_s = 1.5\nvalue_deg = 5.0\n')


def run_sitl(*args: str, cwd: Path, extra_env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sitl", *args], cwd=cwd, env={**env(), **(extra_env or {})},
                          capture_output=True, text=True, timeout=300)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --- a. did you mean ------------------------------------------------------------------------------

def test_a_misspelt_option_or_parameter_is_answered_with_the_closest_names(tmp_path):
    gcs = run_gcs("fly", "--scenaro", "paper-2", cwd=tmp_path, timeout_s=60)
    assert (gcs.returncode, gcs.stderr) == (2, "gcs: error: unknown option --scenaro: did you mean --scenario?\n")
    gcs = run_gcs("fly", "--scenario", "paper-2", "--param", "RD_K9=3", cwd=tmp_path, timeout_s=60)
    assert gcs.returncode == 2 and gcs.stderr.count("\n") == 1
    assert re.fullmatch(r"gcs: error: --param 'RD_K9=3': unknown parameter 'RD_K9'; did you mean RD_K\w+(, RD_\w+)*"
                        r"( or RD_\w+)?\?\n", gcs.stderr), gcs.stderr
    assert not (tmp_path / "logs").exists()  # refused before anything started
    sim = run_sitl("sim", "--scenaro", "paper-2", cwd=tmp_path)
    assert (sim.returncode, sim.stderr) == (2, "sitl sim: error: unknown option --scenaro: did you mean --scenario?\n")
    sim = run_sitl("--seed", "1", "sim", "--scenario", "paper-2", "--no-log", "--param", "RD_K9=3", cwd=tmp_path)
    assert sim.returncode == 2 and sim.stderr.startswith("sitl: error: unknown parameter 'RD_K9'; did you mean RD_K")
    assert "Traceback" not in sim.stderr


def test_a_did_you_mean_is_silent_when_nothing_is_close():
    from protocol.suggest import close_names, did_you_mean

    assert did_you_mean("--zzzz", ["--scenario", "--seed"]) == ""
    assert close_names("td_h", ["TD_H", "TD_H0", "SIM_MASS"]) == ["TD_H", "TD_H0"]  # case-blind, best first
    assert did_you_mean("SIM_MAS", ["TD_H", "SIM_MASS", "SIM_MOTOR_TAU"], n=1) == "did you mean SIM_MASS?"
    assert did_you_mean("RD_K", ["RD_K1", "RD_K2", "TD_H"]) == "did you mean RD_K1 or RD_K2?"


# --- b. --connect to nothing ----------------------------------------------------------------------

def test_b_connect_to_nothing_says_at_once_what_it_waits_for_and_gives_up_in_one_line(tmp_path):
    port = _free_udp_port()
    conn = f"udpout:127.0.0.1:{port}"
    # killed below (SIGKILL): its --no-record folder cannot be removed by it, so it lives in tmp_path
    proc = popen_gcs("fly", "--scenario", "paper-2", "--connect", conn, "--vehicle-timeout", "120", "--no-record",
                     "--no-progress", cwd=tmp_path, tmpdir=tmp_path)
    try:
        assert proc.stderr is not None
        first = proc.stderr.readline()
        assert proc.poll() is None  # said while it waits, not at the end
        assert first == f"waiting for a vehicle on {conn} (up to 120 s; --vehicle-timeout S) ...\n"
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    done = run_gcs("fly", "--scenario", "paper-2", "--connect", conn, "--vehicle-timeout", "1", "--no-record",
                   cwd=tmp_path, timeout_s=60)
    lines = done.stderr.splitlines()
    assert done.returncode == 1 and len(lines) == 2, done.stderr
    assert lines[0].startswith(f"waiting for a vehicle on {conn}")
    assert lines[1].startswith("gcs: ") and lines[1].endswith("giving up after 1 s (--vehicle-timeout S waits longer)")


# --- c. preset files name the real line -------------------------------------------------------------

@pytest.mark.parametrize("text, line, why", [
    ("# made by hand\nRD_K1 = 3.0\n\n[RD]\nK1 = 2\n", 4, "[RD]: a preset file is one flat table"),
    ("# x\n\nRD.K1 = 3\n", 3, "[RD]: a preset file is one flat table"),
    ("RD_K1 = 3\nRD_K2 = \n", 2, "not valid TOML: Invalid value"),
    ("# h\n'RD_K1' = 300\n", 2, "RD_K1: 300 is out of range"),
    ("RD_K1 = 3\n  RD_K9 = 1\n", 2, "unknown parameter 'RD_K9'; did you mean RD_K"),
])
def test_c_preset_file_errors_name_the_line(tmp_path, text, line, why):
    from protocol.presets import PresetFileError, load_preset_file

    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(PresetFileError) as info:
        load_preset_file(path)
    assert str(info.value).startswith(f"{path}:{line}: {why}"), str(info.value)
    out = run_sitl("sim", "--scenario", "paper-1", "--no-log", "--preset-file", str(path), cwd=tmp_path)
    assert out.returncode == 2 and f"{path}:{line}: " in out.stderr and ":0:" not in out.stderr


# --- d. paper_max_error_deg names registered controllers only ---------------------------------------

def test_d_an_unknown_controller_in_paper_max_error_deg_is_refused_with_the_valid_names():
    from protocol.params import CONTROLLER_NAMES
    from protocol.scenario import ScenarioError, parse_scenario

    text = 'name = "x"\nduration_s = 1.0\n\n[paper_max_error_deg]\npid = [1, 2, 3]\nrdcrdc = [1, 2, 3]\n'
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, "x.toml")
    assert str(info.value) == (f"x.toml:6: field 'paper_max_error_deg.rdcrdc': unknown controller; valid: "
                               f"{', '.join(CONTROLLER_NAMES)}")
    ok = parse_scenario(text.replace("rdcrdc", "rdcdrc"), "x.toml")
    assert set(ok.paper_max_error_deg) == {"pid", "rdcdrc"}


# --- e. a plug-in's own title in every table; sitl sim --compare --controllers -------------------------

@pytest.fixture(scope="module")
def pdob_env(tmp_path_factory):
    """The PD plug-in of test_controller_plugins, installed (a dist-info on PYTHONPATH) as `pdob`
    titled "PD+DOB"."""
    from test_controller_plugins import PD_LAW, PD_SPEC, _write_plugin

    root = tmp_path_factory.mktemp("pdob")
    spec = PD_SPEC.replace('name="pd", ctrl_type=3, title="PD"', 'name="pdob", ctrl_type=3, title="PD+DOB"')
    assert 'title="PD+DOB"' in spec
    _write_plugin(root / "site", "rdcdrc_pdob", "rdcdrc_pdob", {"__init__.py": spec, "law.py": PD_LAW},
                  "[rdcdrc.controllers]\npdob = rdcdrc_pdob:SPEC\n")
    law = (root / "site" / "rdcdrc_pdob" / "__init__.py")
    law.write_text(law.read_text().replace("rdcdrc_pd.law:PdController", "rdcdrc_pdob.law:PdController"))
    return root, {"PYTHONPATH": os.pathsep.join([str(root / "site"), str(REPO)])}


def test_e_a_plugins_title_is_kept_and_sitl_sim_compares_the_controllers_named(pdob_env):
    root, extra = pdob_env
    helped = run_sitl("sim", "--help", cwd=root, extra_env=extra)
    assert helped.returncode == 0
    flat = " ".join(helped.stdout.split())
    assert "fly every registered controller (pid, cdrc, rdcdrc, pdob; or those of --controllers)" in flat
    (root / "short.toml").write_text(SHORT_STEP)
    out = run_sitl("sim", "--scenario", "short.toml", "--compare", "--controllers", "pid,pdob", "--no-log",
                   cwd=root, extra_env=extra)
    assert out.returncode == 0, out.stderr
    assert "short-step / pid:" in out.stdout and "short-step / pdob:" in out.stdout
    assert "short-step / cdrc" not in out.stdout  # only the two named
    heads = [line for line in out.stdout.splitlines() if line.startswith(("Angles (deg)", "Metric (roll"))]
    assert len(heads) == 2 and all("PD+DOB" in h and "PDOB" not in h and " PID" in h for h in heads), heads
    bad = run_sitl("sim", "--scenario", "short.toml", "--compare", "--controllers", "pid,lqr", "--no-log",
                   cwd=root, extra_env=extra)
    assert bad.returncode == 2
    assert "unknown controller 'lqr' in --controllers; valid: pid, cdrc, rdcdrc, pdob" in bad.stderr
    alone = run_sitl("sim", "--scenario", "short.toml", "--controllers", "pid", "--no-log", cwd=root, extra_env=extra)
    assert alone.returncode == 2 and "--controllers goes with --compare" in alone.stderr


def test_e_column_titles_of_the_builtins_are_unchanged():
    from protocol.metrics import column_title

    assert [column_title(n) for n in ("pid", "cdrc", "rdcdrc", "run-7")] == ["PID", "CDRC", "RDCDRC", "RUN-7"]


# --- f. replay's event navigation skips the periodic link_stats ----------------------------------------

def test_f_replay_events_leave_out_the_once_a_second_link_stats(tmp_path):
    from gcs.engine.replay import read_events
    from gcs.events import FailsafeChanged, LinkStats, ManualCommand
    from gcs.recorder import Recorder

    t0 = 1_700_000_000_000_000_000
    rec = Recorder(tmp_path / "r.mcap", {}, clock=lambda: t0)
    for s in range(30):
        rec.record_event(LinkStats(text=f"link {s}"), t0 + s * 1_000_000_000)
    rec.record_event(ManualCommand("load 0.1 kg at (0, 0.1) m for 10 s: accepted", command=31010, accepted=True),
                     t0 + 10_500_000_000)
    rec.record_event(FailsafeChanged(text="setpoint lost"), t0 + 20_500_000_000)
    rec.close()
    shown = read_events(tmp_path / "r.mcap")
    assert [e.kind for e in shown] == ["manual_command", "failsafe"]
    assert shown[0].text.startswith("load 0.1 kg")
    everything = read_events(tmp_path / "r.mcap", periodic=True)
    assert sum(e.kind == "link_stats" for e in everything) == 30 and len(everything) == 32


# --- g. what was done by hand, in words -----------------------------------------------------------------

def test_g_event_words():
    from gcs.engine.event_words import event_words
    from gcs.engine.rules import DISTURBANCES
    from protocol.scenario import ClearEvent, FailureEvent, GustEvent, LinkEvent, LoadEvent

    assert event_words(LoadEvent(0.0, mass_kg=0.1, x_m=0.0, y_m=0.1, duration_s=10.0)) == \
        "load 0.1 kg at (0, 0.1) m for 10 s"
    assert event_words(LoadEvent(0.0, mass_kg=0.2, x_m=0.1, y_m=0.0, duration_s=0.0)) == \
        "load 0.2 kg at (0.1, 0) m until cleared"
    assert event_words(ClearEvent(0.0)) == "clear all loads and gusts"
    assert event_words(GustEvent(0.0, peak1_N=0.6, peak2_N=0.4, decay_s=2.0)) == "gust 0.6 N / 0.4 N, decay 2 s"
    assert event_words(FailureEvent(0.0, unit="motor", type="wrong", instance=1)) == "failure: motor 1 wrong"
    assert event_words(FailureEvent(0.0, unit="motor", type="ok", instance=0)) == "clear the failures of every motor"
    assert event_words(LinkEvent(0.0, values=(("LINK_LAT_MS", 50.0),))) == "link LINK_LAT_MS = 50"
    assert all("MAV_" not in event_words(ev) for _, ev in DISTURBANCES.values())


def test_g_the_last_flight_panel_says_loads_and_clears_in_words(tmp_path):
    from gcs.engine.messages import ScenarioResult
    from gcs.engine.rules import CLEAR, ROLL_WEIGHT
    from gcs.engine.session import GcsSession, SessionConfig
    from gcs.events import ManualCommand
    from gcs.tui.screens.compare import result_table

    sitl = start_sitl(lockstep=True, cwd=tmp_path)
    session = GcsSession(SessionConfig(connection=sitl.connection_string, lockstep=True))
    got: list[ManualCommand] = []
    session.subscribe(lambda ev: got.append(ev) if isinstance(ev, ManualCommand) else None)
    try:
        session.start()
        assert session.wait_vehicle(15.0)
        assert session.send_event(ROLL_WEIGHT).result(20.0).accepted
        assert session.send_event(CLEAR).result(20.0).accepted
        assert wait_until(lambda: len(got) == 2, 10.0)
    finally:
        session.close()
        sitl.stop()
    texts = tuple(ev.text for ev in got)
    assert texts == ("load 0.1 kg at (0, 0.1) m until cleared: accepted", "clear all loads and gusts: accepted")
    panel = result_table(ScenarioResult("paper-2", "t", "rdcdrc", "paper", True, None, manual=texts))
    assert "MAV_" not in panel and "31010" not in panel
    assert "load 0.1 kg at (0, 0.1) m until cleared: accepted; clear all loads and gusts: accepted" in panel


# --- h. a failing vehicle test says where its recordings are --------------------------------------------

def test_h_a_failing_vehicle_test_names_its_recordings(tmp_path):
    (tmp_path / "test_fails.py").write_text(textwrap.dedent("""
        def test_it_fails(vehicle):
            vehicle.arm()
            vehicle.hold(0.2)
            assert False, "on purpose"

        def test_it_passes(vehicle):
            pass
    """))
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--basetemp",
                          str(tmp_path / "base"), "-W", "ignore", str(tmp_path / "test_fails.py")],
                         cwd=tmp_path, env=env(), capture_output=True, text=True, timeout=300)
    assert out.returncode == 1, out.stdout[-3000:]
    assert "1 failed, 1 passed" in out.stdout
    m = re.search(r"recordings of the vehicle fixture kept in (\S+)\n((?:  .*\n)+)", out.stdout)
    assert m is not None, out.stdout[-3000:]
    folder = Path(m.group(1))
    assert folder.is_dir() and folder.name == "vehicle" and "test_it_fails" in str(folder)
    assert re.search(r"  gcs-\S+\.mcap \(\d+ bytes\)", m.group(2)), m.group(2)
    assert out.stdout.count("recordings of the vehicle fixture") == 1  # the passing test says nothing


# --- i. a client's bad messages: counted, logged once per client ----------------------------------------

def test_i_bad_foxglove_messages_are_counted_and_logged_once_per_client(caplog):
    from foxglove_client import FoxgloveClient

    from gcs.foxglove.server import SDK_CLIENT_LOGGER, FoxgloveAddress, FoxgloveBridge

    caplog.set_level(logging.INFO)
    bridge = FoxgloveBridge(FoxgloveAddress("127.0.0.1", 0))
    try:
        clients = [FoxgloveClient(bridge.url), FoxgloveClient(bridge.url)]
        for c in clients:
            for i in range(20):
                c.send_json({"op": "nonsense", "i": i})
                c.send_binary(b"\x99garbage")
        assert wait_until(lambda: bridge.counters.bad_messages == 80, 20.0), bridge.counters
        assert sorted(bridge.counters.bad_messages_by_client.values()) == [40, 40]
        # the server still serves: a new client is told the channels
        with FoxgloveClient(bridge.url) as fresh:
            assert fresh.server_info["name"] == "rdcdrc gcs"
        for c in clients:
            c.close()
    finally:
        bridge.close()
    loud = [r for r in caplog.records if r.name == SDK_CLIENT_LOGGER and r.levelno >= logging.WARNING]
    assert len(loud) == 2 and all(r.levelno == logging.WARNING for r in loud)
    assert all("further invalid messages from 127.0.0.1:" in r.getMessage() for r in loud)
    summary = [r.getMessage() for r in caplog.records if r.name == "gcs.foxglove.server"]
    assert "foxglove: 80 invalid message(s) from 2 client(s) were counted and ignored" in summary


# --- j. sitl sim says what its logs take -------------------------------------------------------------

def test_j_sitl_sim_says_the_size_and_place_of_its_onboard_logs(tmp_path):
    (tmp_path / "short.toml").write_text(SHORT_STEP)
    out = run_sitl("sim", "--scenario", "short.toml", "--log-dir", str(tmp_path / "logs"), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    (log,) = sorted((tmp_path / "logs").glob("sitl-*.mcap"))
    last = out.stdout.rstrip("\n").splitlines()[-1]
    assert last == f"1 onboard log: {log.stat().st_size / 1e6:.1f} MB in {tmp_path / 'logs'}/ (--no-log writes none)"
    quiet = run_sitl("sim", "--scenario", "short.toml", "--no-log", cwd=tmp_path)
    assert quiet.returncode == 0 and "onboard log" not in quiet.stdout
    helped = run_sitl("sim", "--help", cwd=tmp_path)
    assert "about 20 MB a 60 s flight" in " ".join(helped.stdout.split())
