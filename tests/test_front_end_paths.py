"""What a front end may read when asked to start a scenario by name (gcs.engine.scenario_files):
a shipped scenario, or a .toml file under the scenario folders named at start; anything else is
refused before it is opened, with the same one line whatever lies there (a missing file,
/etc/shadow, a FIFO, /dev/zero, another TOML file). A hostile Foxglove client (the real
WebSocket client of tests/foxglove_client.py) against a real bridge on a session with a real
lockstep SITL; the TUI's engine, scripts and the CLI's option too."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest
from foxglove_client import FoxgloveClient
from gcs_procs import start_sitl, wait_until

from gcs.engine.scenario_files import (
    MAX_SCENARIO_BYTES,
    ScenarioFolders,
    ScenarioRefused,
    open_scenario,
    read_bounded,
    resolve_scenario_path,
)
from gcs.foxglove.live import serve_session
from gcs.foxglove.server import FoxgloveAddress
from gcs.foxglove.services import SessionCommands
from protocol.scenario import ScenarioError, builtin_scenario_names

ANY_PORT = FoxgloveAddress("127.0.0.1", 0)
SHORT = 'name = "short"\nduration_s = 1.0\n[[setpoint]]\naxis = "roll"\nkind = "step"\nstart_s = 0.2\nvalue_deg = 5.0\n'
#: a valid scenario outside the folders: its name must never come back to a client
SECRET = 'name = "SECRET-NAME-42"\nduration_s = 1.0\nsecret_key = "SECRET-VALUE"\n'


@pytest.fixture
def folders(tmp_path: Path) -> dict[str, Path]:
    """An allowed folder with a good scenario, and around it the things a client must not read."""
    allowed = tmp_path / "scenarios"
    allowed.mkdir()
    (allowed / "short.toml").write_text(SHORT)
    (tmp_path / "other.toml").write_text(SECRET)
    os.mkfifo(tmp_path / "fifo.toml")
    os.mkfifo(allowed / "pipe.toml")  # a FIFO inside the folder: refused too, never waited on
    (allowed / "escape.toml").symlink_to(tmp_path / "other.toml")  # a link out of the folder
    return {"allowed": allowed, "tmp": tmp_path}


def _hostile(f: dict[str, Path]) -> list[str]:
    allowed, tmp = f["allowed"], f["tmp"]
    return ["/etc/shadow", str(tmp / "fifo.toml"), "/dev/zero", str(tmp / "other.toml"), str(tmp / "missing.toml"),
            str(allowed / "missing.toml"), str(allowed / "pipe.toml"), str(allowed / "escape.toml"),
            f"{allowed}/../other.toml", "/dev/zero/../../etc/passwd.toml", "paper-9", "../other.toml", ""]


def _shape(text: str, name: str) -> str:
    """The refusal with the name it echoes (cut to 80 characters) taken out: the same for every hostile name."""
    shown = name if len(name) <= 80 else name[:80] + "..."
    assert repr(shown) in text
    return text.replace(repr(shown), "NAME")


# --- the rules, without a vehicle ----------------------------------------------------------------

def test_every_hostile_name_gets_the_same_one_line_refusal_before_anything_is_opened(folders):
    allowed = ScenarioFolders.of([folders["allowed"]])
    shapes = set()
    for name in _hostile(folders):
        with pytest.raises(ScenarioRefused) as info:
            open_scenario(name, allowed)
        text = str(info.value)
        assert "\n" not in text and "SECRET" not in text and "Expected" not in text
        assert "No such file" not in text and "regular" not in text  # nothing of what is there
        shapes.add(_shape(text, name))
    assert len(shapes) == 1, shapes
    (shape,) = shapes
    assert shape.startswith(f"scenario NAME: not a shipped scenario ({', '.join(builtin_scenario_names())}) nor a "
                            ".toml file under the scenario folders (")
    assert shape.endswith("`gcs --scenario-dir DIR` names another")


def test_a_shipped_name_and_a_file_under_a_folder_are_read(folders):
    allowed = ScenarioFolders.of([folders["allowed"]])
    shipped = open_scenario("paper-2", allowed)
    assert shipped.path is None and shipped.scenario.name == "paper-2" and "[[event]]" in shipped.toml_text
    mine = open_scenario(str(folders["allowed"] / "short.toml"), allowed)
    assert mine.scenario.name == "short" and mine.toml_text == SHORT
    assert mine.path == (folders["allowed"] / "short.toml").resolve()
    # a bad file under the folder is the user's own: its line and field are said
    (folders["allowed"] / "bad.toml").write_text('name = "bad"\nduration_s = -1.0\n')
    with pytest.raises(ScenarioError, match=r"bad.toml:2: field 'duration_s': -1.0 must be > 0"):
        open_scenario(str(folders["allowed"] / "bad.toml"), allowed)


def test_the_default_folder_is_scenarios_of_the_current_directory(folders, monkeypatch):
    monkeypatch.chdir(folders["tmp"])
    default = ScenarioFolders.of(None)
    assert default.shown == ("scenarios",) and default.dirs == (folders["allowed"].resolve(),)
    assert open_scenario("scenarios/short.toml", default).scenario.name == "short"
    with pytest.raises(ScenarioRefused, match=r"under the scenario folders \(scenarios/\)"):
        resolve_scenario_path("other.toml", default)


def test_a_csv_file_named_by_a_scenario_is_read_under_the_folders_only(folders):
    allowed = ScenarioFolders.of([folders["allowed"]])
    (folders["allowed"] / "ref.csv").write_text("t_s,value_deg\n0.0,1.0\n0.5,2.0\n")
    seg = '[[setpoint]]\naxis = "roll"\nkind = "csv"\nfile = "{}"\n'
    (folders["allowed"] / "csv-in.toml").write_text('name = "c"\nduration_s = 1.0\n' + seg.format("ref.csv"))
    assert open_scenario(str(folders["allowed"] / "csv-in.toml"), allowed).scenario.segments
    (folders["tmp"] / "secret.csv").write_text("0.0,SECRET-CSV\n")
    for target in (str(folders["tmp"] / "secret.csv"), "../secret.csv", "/dev/zero"):
        (folders["allowed"] / "csv-out.toml").write_text('name = "c"\nduration_s = 1.0\n' + seg.format(target))
        with pytest.raises(ScenarioError, match="outside the scenario folders") as info:
            open_scenario(str(folders["allowed"] / "csv-out.toml"), allowed)
        assert "SECRET" not in str(info.value)


def test_reads_are_bounded_regular_files_only(folders):
    big = folders["allowed"] / "big.toml"
    big.write_bytes(b"#" * (MAX_SCENARIO_BYTES + 1))
    for path, why in ((big, "larger than 1024 KiB"), (folders["allowed"] / "pipe.toml", "not a regular file"),
                      (Path("/dev/zero"), "not a regular file")):
        with pytest.raises(OSError) as info:
            read_bounded(path)
        assert info.value.strerror == why
    # a script's own path (any folder): still bounded, a FIFO refused at once, never waited on
    with pytest.raises(ScenarioRefused, match=r"fifo.toml: cannot read: not a regular file$"):
        open_scenario(str(folders["tmp"] / "fifo.toml"), None)
    with pytest.raises(ScenarioError, match="other.toml:3: field 'secret_key'"):  # read: the user's own path
        open_scenario(str(folders["tmp"] / "other.toml"), None)
    assert open_scenario(str(folders["allowed"] / "short.toml"), None).scenario.name == "short"


def test_the_tui_engine_refuses_before_it_needs_a_vehicle(folders):
    from gcs.engine.local import LocalEngine
    from gcs.engine.messages import LinkNotice

    posted: list = []
    eng = LocalEngine(connection="udpout:127.0.0.1:9", scenario_dirs=(str(folders["allowed"]),))
    eng.bind(posted.append)  # never started: no link
    answers = {n: eng.scenario_command(n).result(1.0) for n in _hostile(folders)}
    assert not any(a.accepted for a in answers.values())
    assert len({_shape(a.text, n) for n, a in answers.items()}) == 1
    assert [m.text for m in posted if isinstance(m, LinkNotice)] == [a.text for a in answers.values()]
    # what may be flown passes the check and meets the next rule (no vehicle yet)
    for ok in ("paper-2", str(folders["allowed"] / "short.toml")):
        assert eng.scenario_command(ok).result(1.0).text == "scenario: not connected to a vehicle yet"


def test_gcs_scenario_dir_reaches_the_engine(tmp_path):
    from gcs.cli import parse_args
    from gcs.tui.app import engine_kwargs

    args = parse_args(["--scenario-dir", "a", "--scenario-dir", str(tmp_path)])
    assert engine_kwargs(args)["scenario_dirs"] == ("a", str(tmp_path))
    assert engine_kwargs(parse_args([]))["scenario_dirs"] is None  # the default: scenarios/
    from gcs.cli import UsageError

    with pytest.raises(UsageError, match="--scenario-dir does not apply to `gcs fly`"):
        parse_args(["fly", "--scenario", "paper-2", "--scenario-dir", "a"])


# --- a hostile Foxglove client against a live bridge -------------------------------------------------

@pytest.fixture
def served(tmp_path, folders):
    from gcs.engine.session import GcsSession, SessionConfig

    sitl = start_sitl(lockstep=True, cwd=tmp_path)
    session = GcsSession(SessionConfig(connection=sitl.connection_string, lockstep=True))
    bridge = serve_session(ANY_PORT, session, SessionCommands(session, scenario_dirs=(str(folders["allowed"]),)))
    session.start()
    try:
        assert session.wait_vehicle(15.0)
        yield session, bridge
    finally:
        bridge.close()
        session.close()
        sitl.stop()


def test_hostile_foxglove_client_learns_nothing_and_the_server_keeps_serving(served, folders):
    from gcs.engine.player import FlightState

    session, bridge = served
    threads_before = threading.active_count()
    with FoxgloveClient(bridge.url) as c:
        assert c.wait_for(lambda: "scenario_start" in c.services, 5.0, "the services")
        shapes = set()
        for name in [n for n in _hostile(folders) if n]:
            res = c.call_service("scenario_start", {"name": name}, timeout_s=20.0)  # each answered: no hang
            assert not res.ok
            assert res.message.startswith("Refused: scenario ")
            assert "SECRET" not in res.message and "TOML" not in res.message and "\n" not in res.message
            shapes.add(_shape(res.message, name))
        assert len(shapes) == 1, shapes
        # the server still serves, and what may be flown flies: a file under the folder, then a shipped name
        res = c.call_service("scenario_start", {"name": str(folders["allowed"] / "short.toml")})
        assert res.ok and res.json()["text"] == "scenario short (1 s)", res.message
        assert wait_until(lambda: session.player.state in (FlightState.DONE, FlightState.FAILED), 60.0)
        assert wait_until(lambda: not session.health().link.armed, 20.0)
        res = c.call_service("scenario_start", {"name": "paper-1"})
        assert res.ok and res.json()["text"] == "scenario paper-1 (60 s)", res.message
        stop = c.call_service("scenario_stop")
        assert stop.ok, stop.message
    assert session.player.scenario.name == "paper-1"
    # no handler thread was left behind waiting on a FIFO or reading /dev/zero
    assert wait_until(lambda: threading.active_count() <= threads_before, 10.0)
