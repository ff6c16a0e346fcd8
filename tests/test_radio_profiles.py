"""The ground station's control plane over the project's own radios (docs/link-gcs.md, "Commands and
parameters"): real-time flights over the shipped link profiles, the TUI's engine changing profile
through every one and back while it streams, and a GCS that gives up on arming making sure the
vehicle is disarmed. Real processes, real UDP, the SITL's own link emulator."""

from __future__ import annotations

import re
from concurrent.futures import Future
from pathlib import Path

from gcs_procs import run_gcs, start_sitl, wait_until

from gcs.engine.player import ARM_TRIES
from gcs.events import Armed, CommandFailed
from gcs.logread import read_events

SHORT = """
name = "short-radio"
duration_s = 2.0
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 0.5
end_s = 1.5
value_deg = 5.0
[[event]]
at_s = 1.0
kind = "gust"
peak1_N = 0.3
peak2_N = 0.2
decay_s = 0.5
"""


def _fly(tmp_path, name: str, profile: str):
    scen = tmp_path / "short.toml"
    scen.write_text(SHORT)
    out = tmp_path / name
    return run_gcs("fly", "--scenario", str(scen), "--link", profile, "--log-dir", str(out), "--no-progress",
                   cwd=tmp_path, timeout_s=120)


def _sent_rate(stderr: str) -> float:
    m = re.search(r"the GCS sent setpoints at (\d+)/s of the 200 asked", stderr)
    assert m, stderr
    return float(m.group(1))


#: the one way a flight over these radios may still fail (docs/link-gcs.md, "Arming over a lossy radio"):
#: every one of the player's arming tries unanswered within its 0.5 s of streaming, the link unable to
#: carry the exchange; the GCS then makes sure of the disarm and says so in the flight's one line
ARM_WINDOW = (f"arming not acknowledged within 0.5 s of streaming ({ARM_TRIES} tries); the vehicle is disarmed "
              "(its HEARTBEAT says so")


def _arming_tries(log_dir: Path) -> int:
    """The try that armed, from the recording: the Armed event's note, checked against the events
    that said each try before it went unanswered."""
    (rec,) = log_dir.glob("gcs-*.mcap")
    events = [e for _, e in read_events(rec)]
    (armed,) = [e for e in events if isinstance(e, Armed)]
    failed = [e for e in events if isinstance(e, CommandFailed) and e.text.startswith("arming try ")]
    m = re.search(r"\(arming try (\d+) of (\d+)\)", armed.text)
    tries = int(m.group(1)) if m else 1
    assert m is None or int(m.group(2)) == ARM_TRIES, armed.text
    assert [e.text.split(" not ")[0] for e in failed] == [f"arming try {k} of {ARM_TRIES}" for k in range(1, tries)]
    return tries


def _flights(tmp_path, profile: str, n: int) -> list:
    """n flights over `profile`: (process, the arming try that armed) of each that flew (exit 0); any
    other must have failed in the one line of ARM_WINDOW, never otherwise."""
    done = []
    for k in range(n):
        proc = _fly(tmp_path, f"{profile}-{k}", profile)
        if proc.returncode != 0:
            lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("gcs: flight ")]
            assert proc.returncode == 1 and len(lines) == 1 and ARM_WINDOW in lines[0], proc.stderr
            continue
        assert "tracking error from the recording" in proc.stdout
        done.append((proc, _arming_tries(tmp_path / f"{profile}-{k}")))
    return done


def test_real_time_flights_over_lossy_bursty_complete(tmp_path):
    # each flight completes (its arm retried when a try went unanswered) or fails in ARM_WINDOW's one
    # line, three tries unanswered: a link that could not carry the exchange, said so
    done = _flights(tmp_path, "lossy-bursty", 3)
    assert done, "none of 3 flights over lossy-bursty completed"
    for proc, tries in done:
        # every PARAM_SET of the profile and the flight's commands were answered, however many tries it took
        m = re.search(r"control: (\d+) commands and parameter sets took (\d+) attempts, (\d+) unanswered",
                      proc.stderr)
        # (a try given up drops its mode change or its arm still retried: one unanswered each)
        assert m and int(m.group(3)) <= tries - 1, proc.stderr
        assert int(m.group(2)) >= int(m.group(1))
        # no byte budget: the streamer never yields, and the vehicle's counter says what got through;
        # a flight that needed a second try streamed nothing between its tries (docs/link-gcs.md)
        if tries == 1:
            assert _sent_rate(proc.stderr) >= 190
        assert "yielded" not in proc.stderr


def test_real_time_flight_over_sik_57k_arms_and_completes(tmp_path):
    ((proc, _),) = _flights(tmp_path, "sik-57k", 1) or [(None, 0)]
    assert proc is not None, "the flight over sik-57k did not arm in three tries"
    # the half-duplex line: the streamer left slots to the mode, the arm, the gust and the disarm
    m = re.search(r"\((\d+) slots yielded to commands and parameters\)", proc.stderr)
    assert m and int(m.group(1)) > 0, proc.stderr
    assert "0 unanswered" in proc.stderr
    assert "gcs: warning: sik-57k carries " in proc.stderr or "(SPRX) did not reach the GCS" in proc.stderr
    # the table rests on sparse telemetry, and says so beside the figure
    assert "note: sparse telemetry (" in proc.stdout, proc.stdout


def _answer(fut: Future, timeout_s: float = 60.0):
    return fut.result(timeout_s)


def test_tui_engine_changes_profile_through_every_one_and_back_then_flies(tmp_path):
    from gcs.engine.local import LocalEngine
    from gcs.engine.rules import LINK_CYCLE
    from gcs.engine.stats import flight_active

    sitl = start_sitl(lockstep=False, cwd=tmp_path)
    eng = LocalEngine(connection=sitl.connection_string, lockstep=False, log_dir=tmp_path, vehicle_timeout_s=10.0,
                      scenario_dirs=(str(tmp_path),))
    posted: list = []
    eng.bind(posted.append)
    eng.start()
    try:
        assert eng.wait_ready(30.0) and not eng.start_error, eng.start_error
        eng.set_reference_deg(0.0, 0.0, 0.0)  # the manual stream, before the arm's OFFBOARD asks for it
        assert wait_until(lambda: (eng.session.link.link_view().vehicle_sp_rate_hz or 0) > 50, 20.0)
        assert _answer(eng.arm_command(True)).accepted
        assert wait_until(lambda: eng.session.health().link.armed is True, 20.0)
        answers = []
        for name in (*LINK_CYCLE[1:], LINK_CYCLE[0]):  # wifi, sik-57k, sik-115k, lossy-bursty, perfect
            a = _answer(eng.disturbance_command(f"link_{name}"))
            answers.append((name, a.accepted, a.text))
        assert all(ok for _, ok, _ in answers), answers
        values = eng.session.params()
        assert values["LINK_BAUD"] == 0 and values["LINK_LOSS_PCT"] == 0 and values["LINK_HALF_DUPLEX"] == 0
        # the status is the vehicle's: armed from its HEARTBEAT, and the link came back
        assert wait_until(lambda: eng.status().armed is True and eng.status().link == "ok", 20.0)
        assert _answer(eng.arm_command(False)).accepted
        assert wait_until(lambda: eng.session.health().link.armed is False, 20.0)
        scen = tmp_path / "short.toml"
        scen.write_text(SHORT)
        assert _answer(eng.scenario_command(str(scen))).accepted
        assert wait_until(lambda: not flight_active(eng.session.player.state), 60.0)
        assert eng.session.player.state.value == "done", eng.session.player.progress().error
        assert eng.session.streamer.stats().yielded > 0  # the sik lines took slots from the stream
    finally:
        eng.close()
        sitl.stop()
