"""The ground station end to end: real `gcs` and `sitl` processes on 127.0.0.1, real MCAP files."""

from __future__ import annotations

import json
import math
import queue
import signal
import time

import numpy as np
import pytest
from gcs_procs import (
    SHORT_PAPER_1,
    SHORT_PAPER_3,
    child_pids,
    free_udp_port,
    pid_alive,
    popen_gcs,
    run_gcs,
    start_sitl,
    wait_until,
)

from gcs.events import (
    FailsafeChanged,
    LinkLost,
    LinkRegained,
    ParamChanged,
    ParamRefused,
    ScenarioStarted,
)
from gcs.flights import SOURCE_TELEMETRY, flight_result
from gcs.logread import channel_counts, iter_messages, open_log, read_events, schema_errors
from gcs.report.recording import flights_from_recording
from gcs.tlog import export_tlog
from protocol.logschema import EVENTS_TOPIC, RAW_RX_TOPIC, RAW_TX_TOPIC
from protocol.metrics import error_stats
from protocol.params import ParamStore
from protocol.scenario import load_scenario
from sitl.runners.offline import run_offline
from sitl.vehicle import compiled as compiled_tick

ATTITUDE_PERIOD_MS = 66


def _offline(scenario, controller: str):
    params = ParamStore()
    params.set("CTRL_PRESET", 0)
    compiled_tick.warm_up()  # as the lockstep SITLs fly (tests/test_compiled_tick.py holds it to the Python tick)
    return run_offline(scenario, controller, params, compiled=True)


def _flight_window(path):
    start = next(e for _, e in read_events(path) if isinstance(e, ScenarioStarted))
    return start.arm_time_boot_ms, start.n_ticks


class _Telemetry:
    """A recording's last flight as gcs.flights reads it: its telemetry samples on whole ticks."""

    def __init__(self, path):
        self.flight = flights_from_recording(path)[-1]
        tel = self.flight.telemetry
        assert tel is not None, f"{path}: no telemetry"
        self.tick = np.rint(tel.t_s * 1e3).astype(np.int64)
        self.eta_rad, self.eta_ref_rad = tel.eta_rad, tel.eta_ref_rad
        self.stats = error_stats(self.eta_rad, self.eta_ref_rad)
        self.n_ticks = int(round(self.flight.armed_s * 1e3))
        self.completed, self.controller = self.flight.complete, self.flight.controller


def _count_in_window(path, topic, arm_ms, n_ticks) -> int:
    return sum(1 for _, _, _, m in iter_messages(path, [topic]) if arm_ms <= m["time_boot_ms"] < arm_ms + n_ticks)


def _assert_matches_offline(fl, res, tol_deg=None):
    """Same attitude at the sampled ticks (float32 telemetry), same reference, so the same figures
    as the offline runner's at those ticks; with tol_deg, maxima close to the offline's over every tick
    (a step's 1 ms peak falls between 66 ms samples, so step scenarios pass None)."""
    assert fl.stats.samples == pytest.approx(fl.n_ticks / ATTITUDE_PERIOD_MS, abs=1.0)
    np.testing.assert_allclose(fl.eta_rad, res.eta_rad[fl.tick], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(fl.eta_ref_rad, res.eta_ref_rad[fl.tick])
    at_ticks = error_stats(res.eta_rad[fl.tick], res.eta_ref_rad[fl.tick])
    np.testing.assert_allclose(fl.stats.max_deg, at_ticks.max_deg, rtol=0, atol=1e-4)
    np.testing.assert_allclose(fl.stats.rms_deg, at_ticks.rms_deg, rtol=0, atol=1e-4)
    for ax in range(3):
        assert fl.stats.max_deg[ax] <= res.stats.max_deg[ax] + 1e-4
        if tol_deg is not None:
            assert fl.stats.max_deg[ax] == pytest.approx(res.stats.max_deg[ax], abs=tol_deg[ax])


@pytest.fixture(scope="module")
def paper2(tmp_path_factory):
    d = tmp_path_factory.mktemp("paper2")
    path = d / "p2.mcap"
    out = run_gcs("fly", "--scenario", "paper-2", "--controller", "rdcdrc", "--lockstep", "--record", str(path),
                  "--no-progress", cwd=d, timeout_s=120)
    assert out.returncode == 0, out.stderr
    return path, out, d


def test_paper2_lockstep_rates(paper2):
    path, out, _ = paper2
    arm_ms, n_ticks = _flight_window(path)
    assert n_ticks == 60_000 and arm_ms % 5 == 0
    seconds = n_ticks / 1000
    sp = _count_in_window(path, "/mavlink/tx/SET_ATTITUDE_TARGET", arm_ms, n_ticks)
    att = _count_in_window(path, "/mavlink/rx/ATTITUDE", arm_ms, n_ticks)
    assert sp / seconds == pytest.approx(200.0, abs=1.0)
    assert att / seconds == pytest.approx(1000 / ATTITUDE_PERIOD_MS, abs=1.0)
    counts = channel_counts(path)
    # at most 0.5 s of pre-arm streaming and nothing after disarm
    assert 12_000 < counts["/mavlink/tx/SET_ATTITUDE_TARGET"] <= 12_000 + 100 + 1
    assert counts["/mavlink/raw/tx"] >= counts["/mavlink/tx/SET_ATTITUDE_TARGET"]


def test_paper2_error_table_matches_the_offline_runner(paper2):
    path, out, _ = paper2
    scenario = load_scenario("paper-2")
    fl = _Telemetry(path)  # the scenario from the recording
    assert fl.completed and fl.controller == "rdcdrc"
    run = flight_result(fl.flight, SOURCE_TELEMETRY)
    np.testing.assert_allclose(run.metrics.get("max_abs_error_deg").as_tuple(), fl.stats.max_deg, rtol=0, atol=1e-9)
    res = _offline(scenario, "rdcdrc")
    _assert_matches_offline(fl, res, tol_deg=(0.5, 0.5, 0.05))
    # the printed table is the recording's
    for ax, name in enumerate(("roll", "pitch", "yaw")):
        line = next(x for x in out.stdout.splitlines() if x.startswith(name))
        assert f"{fl.stats.max_deg[ax]:.3f}" in line and f"{fl.stats.rms_deg[ax]:.3f}" in line
    assert str(path) in out.stdout


def test_paper2_schemas_are_valid_json(paper2):
    path, _, _ = paper2
    with open_log(path) as log:
        summary = log.summary
        assert summary is not None
        schemas = {sid: json.loads(s.data) for sid, s in summary.schemas.items()}
        for sid, schema in schemas.items():
            assert isinstance(schema, dict), sid
            assert schema.get("type") == "object" or all(o.get("type") == "object" for o in schema["oneOf"]), sid
        meta = log.metadata
    assert meta["scenario"] == "paper-2" and meta["controller"] == "rdcdrc"
    assert "RD_K1" in json.loads(meta["params"])
    seen: dict[str, int] = {}
    topics = {ch.topic: ch for ch in summary.channels.values()}
    for topic, _, _, payload in iter_messages(path):
        ch = topics[topic]
        if ch.schema_id == 0:
            assert topic in (RAW_RX_TOPIC, RAW_TX_TOPIC) and isinstance(payload, bytes)
            continue
        if seen.get(topic, 0) >= 3:
            continue
        seen[topic] = seen.get(topic, 0) + 1
        assert schema_errors(schemas[ch.schema_id], payload) == [], topic
    assert {"/mavlink/rx/ATTITUDE", "/mavlink/tx/SET_ATTITUDE_TARGET", EVENTS_TOPIC} <= set(seen)


def test_tlog_export_import_gives_the_same_frames(paper2, tmp_path):
    path, _, _ = paper2
    tlog = tmp_path / "p2.tlog"
    out = run_gcs("export", str(path), "--tlog", str(tlog), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    n = int(out.stdout.split(":")[1].split()[0])
    back = tmp_path / "back.mcap"
    out = run_gcs("import", str(tlog), "--mcap", str(back), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert f"{n} frames ({n} decoded" in out.stdout

    def frames(p):
        return [(lt // 1000, bytes(f)) for _, lt, _, f in iter_messages(p, [RAW_RX_TOPIC, RAW_TX_TOPIC])]

    assert frames(back) == frames(path)
    tlog2 = tmp_path / "again.tlog"
    export_tlog(back, tlog2)
    assert tlog2.read_bytes() == tlog.read_bytes()


@pytest.mark.parametrize("text,paper,tol", [(SHORT_PAPER_1, False, None), (SHORT_PAPER_3, True, (0.6, 0.6, 0.2))],
                         ids=["short-1", "short-3"])
def test_compare_lockstep_matches_offline(tmp_path, text, paper, tol):
    scen_file = tmp_path / "scenario.toml"
    scen_file.write_text(text)
    as_json = ["--json"] if paper else []  # short-3 also checks the --json document (the table then on stderr)
    out = run_gcs("compare", "--scenario", str(scen_file), "--lockstep", "--log-dir", str(tmp_path / "logs"),
                  "--no-progress", "--no-sitl-log", *as_json, cwd=tmp_path, timeout_s=120)
    assert out.returncode == 0, out.stderr
    human = out.stderr if as_json else out.stdout
    lines = human.splitlines()
    assert any("PID" in x and "CDRC" in x and "RDCDRC" in x for x in lines)
    if paper:
        assert "Table 2" in human and "(  2.63)" in human
        doc = json.loads(out.stdout)
        assert [r["controller"] for r in doc["runs"]] == ["pid", "cdrc", "rdcdrc"]
        assert all(r["scenario"] == "short-3" and r["source"] == "telemetry" and r["complete"] for r in doc["runs"])
    scenario = load_scenario(str(scen_file))
    recs = sorted((tmp_path / "logs").glob("gcs-*.mcap"))
    assert len(recs) == 3
    by_ctrl = {}
    for p in recs:
        fl = _Telemetry(p)
        by_ctrl[fl.controller] = fl
        _assert_matches_offline(fl, _offline(scenario, fl.controller), tol)
        arm_ms, n_ticks = _flight_window(p)
        sp = _count_in_window(p, "/mavlink/tx/SET_ATTITUDE_TARGET", arm_ms, n_ticks)
        assert sp / (n_ticks / 1000) == pytest.approx(200.0, abs=1.0)
    assert set(by_ctrl) == {"pid", "cdrc", "rdcdrc"}
    row = next(x for x in lines if x.startswith("Roll"))
    assert f"{by_ctrl['pid'].stats.max_deg[0]:.2f}" in row


def test_malformed_scenario_and_bad_connect_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nduration_s = 5.0\n\n[[setpoint]]\naxis = "roll"\nkind = "stepp"\nvalue_deg = 1\n')
    out = run_gcs("fly", "--scenario", str(bad), "--lockstep", cwd=tmp_path, timeout_s=30)
    assert out.returncode == 2
    assert f"{bad}:6" in out.stderr and "'kind'" in out.stderr
    out = run_gcs("fly", "--scenario", "paper-2", "--connect", "udpout:127.0.0.1:notaport", cwd=tmp_path, timeout_s=30)
    assert out.returncode == 2 and "notaport" in out.stderr
    out = run_gcs("compare", "--scenario", "paper-2", "--connect", "bogus", cwd=tmp_path, timeout_s=30)
    assert out.returncode == 2 and "bogus" in out.stderr
    assert not (tmp_path / "logs").exists() or not list((tmp_path / "logs").glob("*.mcap"))


def test_signed_lockstep_flight(tmp_path):
    key = tmp_path / "key.txt"
    key.write_text("a passphrase for the test\n")
    scen = tmp_path / "one.toml"
    scen.write_text('name = "one"\nduration_s = 1.0\n[[setpoint]]\naxis = "pitch"\nkind = "step"\nstart_s = 0.2\n'
                    'value_deg = 5.0\n')
    rec = tmp_path / "signed.mcap"
    out = run_gcs("fly", "--scenario", str(scen), "--lockstep", "--signing-key", str(key), "--record", str(rec),
                  "--no-progress", cwd=tmp_path, timeout_s=60)
    assert out.returncode == 0, out.stderr
    frames = [f for _, _, _, f in iter_messages(rec, [RAW_RX_TOPIC, RAW_TX_TOPIC])]
    assert frames and all(f[0] == 0xFD and f[2] & 0x01 for f in frames)  # MAVLink 2, signed
    fl = _Telemetry(rec)
    assert fl.completed and fl.stats.samples >= 14


def test_paper2_onboard_log_written_to_the_log_folder_by_default(paper2):
    _, out, d = paper2
    onboard = sorted((d / "logs").glob("sitl-*.mcap"))
    assert len(onboard) == 1 and f"onboard log: {onboard[0]}" in out.stderr
    with open_log(onboard[0]) as log:
        assert log.summary is not None and "/fc/control" in {c.topic for c in log.summary.channels.values()}


def test_paper2_scenario_started_is_typed_and_complete(paper2):
    path, _, _ = paper2
    starts = [e for _, e in read_events(path) if isinstance(e, ScenarioStarted)]
    assert len(starts) == 1
    st = starts[0]
    assert (st.scenario, st.controller, st.preset, st.lockstep) == ("paper-2", "rdcdrc", "paper", True)
    assert st.scenario_toml == load_scenario_text("paper-2") and st.n_ticks == 60_000


def load_scenario_text(name: str) -> str:
    from gcs.cli import scenario_text

    return scenario_text(name)


def test_no_sitl_log_writes_no_onboard_log(tmp_path):
    scen = tmp_path / "one.toml"
    scen.write_text('name = "one"\nduration_s = 0.5\n')
    out = run_gcs("fly", "--scenario", str(scen), "--lockstep", "--no-sitl-log", "--no-progress", cwd=tmp_path,
                  timeout_s=60)
    assert out.returncode == 0, out.stderr
    assert list((tmp_path / "logs").glob("gcs-*.mcap")) and not list((tmp_path / "logs").glob("sitl-*.mcap"))
    assert "onboard log" not in out.stderr


def test_sigkill_mid_flight_then_recover(tmp_path):
    rec = tmp_path / "killed.mcap"
    proc = popen_gcs("fly", "--scenario", "paper-2", "--record", str(rec), "--no-progress", "--no-sitl-log",
                     cwd=tmp_path)
    try:
        # wait until a few seconds of flight are on disk (the recorder ends a chunk every second)
        assert wait_until(lambda: rec.exists() and rec.stat().st_size > 80_000, 30.0), proc.stderr.read()
        sitl_pids = child_pids(proc.pid)
        assert sitl_pids, "the embedded SITL is not a child of the GCS"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
        proc.stderr.close()
    # PR_SET_PDEATHSIG: the SITL child does not outlive a SIGKILLed GCS
    assert wait_until(lambda: not any(pid_alive(p) for p in sitl_pids), 5.0)
    out = run_gcs("recover", str(rec), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    fixed = rec.with_name("killed.recovered.mcap")
    assert str(fixed) in out.stdout
    with open_log(fixed) as log:
        assert log.summary is not None
    # (how much a kill loses, at most about one chunk of a second, is measured in benchmarks, not here)
    events = [p["kind"] for _, _, _, p in iter_messages(fixed, [EVENTS_TOPIC])]
    assert "scenario_start" in events
    assert channel_counts(fixed)["/mavlink/tx/SET_ATTITUDE_TARGET"] > 200


def test_ctrl_c_during_fly_stops_quietly(tmp_path):
    """SIGINT (Ctrl-C) mid-flight: the GCS disarms, closes the link on purpose (no [link_lost] line),
    stops its SITL child and exits 130 with one line saying so."""
    rec = tmp_path / "interrupted.mcap"
    proc = popen_gcs("fly", "--scenario", "paper-2", "--record", str(rec), "--no-sitl-log", cwd=tmp_path)
    try:
        assert wait_until(lambda: rec.exists() and rec.stat().st_size > 40_000, 30.0)
        sitl_pids = child_pids(proc.pid)
        assert sitl_pids
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)  # fails only on a hang (busy machine: disarm, SITL stop)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, stderr
    assert stderr.rstrip().splitlines()[-1] == "gcs: interrupted"
    assert "link_lost" not in stderr and "link_fault" not in stderr and "Traceback" not in stderr
    assert not any(pid_alive(p) for p in sitl_pids)
    kinds = [p["kind"] for _, _, _, p in iter_messages(rec, [EVENTS_TOPIC])]
    assert "scenario_end" in kinds and "link_lost" not in kinds


def test_link_lost_reported_and_vehicle_picked_up_again(tmp_path):
    from gcs.engine.session import GcsSession, SessionConfig

    port = free_udp_port()
    sitl = start_sitl(port, cwd=tmp_path)
    rec_path = tmp_path / "fault.mcap"
    session = GcsSession(SessionConfig(connection=sitl.connection_string))
    events = session.events()
    session.start()
    try:
        session.start_recording(rec_path, {"scenario": "manual"})
        assert session.wait_vehicle(10.0)
        session.start_manual(0.0, math.radians(3.0), 0.0)
        res = session.set_param("RD_K1", -1.0).result(5.0)  # refused by the vehicle, with its reason
        assert not res.accepted and res.value == 3.0 and "out of range" in res.reason
        refused = _next_event(events, ParamRefused, 5.0)
        assert (refused.name, refused.requested, refused.value) == ("RD_K1", -1.0, 3.0)
        assert wait_until(lambda: session.health().link.telemetry_rate_hz > 10, 5.0)
        sitl.kill()
        lost = _next_event(events, LinkLost, 5.0)
        assert lost.silence_s > session.config.link_timeout_s
        assert session.health().link.link_lost
        sent_before = session.streamer.stats().sent
        sitl = start_sitl(port, cwd=tmp_path)
        assert _next_event(events, LinkRegained, 10.0).lost_count == 1
        assert session.streamer.stats().sent > sent_before  # the stream went on during the outage
        assert wait_until(lambda: session.health().link.connected and session.latest("ATTITUDE") is not None, 5.0)
        session.stop_streaming()
    finally:
        session.close()
        sitl.kill()
    kinds = [p["kind"] for _, _, _, p in iter_messages(rec_path, [EVENTS_TOPIC])]
    assert "link_lost" in kinds and "link_regained" in kinds and "param_refused" in kinds
    lost_t = next(lt for _, lt, _, p in iter_messages(rec_path, [EVENTS_TOPIC]) if p["kind"] == "link_lost")
    regained_t = next(lt for _, lt, _, p in iter_messages(rec_path, [EVENTS_TOPIC]) if p["kind"] == "link_regained")
    during = [lt for _, lt, _, _ in iter_messages(rec_path, ["/mavlink/tx/SET_ATTITUDE_TARGET"])
              if lost_t < lt < regained_t]
    assert len(during) > 50  # still recording while the vehicle was gone


def test_real_sitl_refusals_match_the_exact_name(tmp_path):
    """Against the SITL's own fixed-form refusals: TD_H0 and RD_DELTA refused while TD_H and RD_D,
    set at the same moment, are accepted; each event names its own parameter."""
    from gcs.engine.session import GcsSession, SessionConfig

    with start_sitl(cwd=tmp_path) as sitl:
        session = GcsSession(SessionConfig(connection=sitl.connection_string))
        events = session.events()
        with session:
            assert session.wait_vehicle(10.0)
            futs = {name: session.set_param(name, value) for name, value in
                    (("TD_H0", 5.0), ("TD_H", 0.004), ("RD_DELTA", -1.0), ("RD_D", -0.2))}
            res = {name: f.result(5.0) for name, f in futs.items()}
            assert res["TD_H"].accepted and res["RD_D"].accepted, {n: r.describe() for n, r in res.items()}
            assert not res["TD_H0"].accepted and not res["RD_DELTA"].accepted
            assert "range" in res["TD_H0"].reason and "range" in res["RD_DELTA"].reason
            seen = []
            while len(seen) < 4:
                seen.append(_next_event(events, (ParamChanged, ParamRefused), 5.0))
    assert {(type(e).__name__, e.name) for e in seen} == {
        ("ParamRefused", "TD_H0"), ("ParamChanged", "TD_H"), ("ParamRefused", "RD_DELTA"), ("ParamChanged", "RD_D")}


def test_real_sitl_failsafe_state_from_heartbeat(tmp_path):
    """Stop streaming setpoints: the SITL's HEARTBEAT reports the setpoint failsafe (system_status
    CRITICAL, custom_mode bit), and the session raises FailsafeChanged; streaming again clears it."""
    from gcs.engine.session import GcsSession, SessionConfig

    with start_sitl(cwd=tmp_path) as sitl:
        session = GcsSession(SessionConfig(connection=sitl.connection_string))
        events = session.events()
        with session:
            assert session.wait_vehicle(10.0)
            session.start_manual()
            assert wait_until(lambda: session.streamer.stats().sent > 40, 5.0)  # a fresh stream: arming allowed
            assert session.arm(True).result(5.0).accepted
            session.stop_streaming()
            on = _next_event(events, FailsafeChanged, 10.0)
            assert on.active and "setpoint_timeout" in on.causes
            assert "setpoint_timeout" in session.health().link.failsafe_causes
            session.start_manual()
            off = _next_event(events, FailsafeChanged, 10.0)
            assert not off.active or "setpoint_timeout" not in off.causes
            session.disarm().result(5.0)


def _next_event(q: queue.Queue, kind, timeout_s: float):
    """The next event of a type (or a tuple of types) from a session's events() queue."""
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise AssertionError(f"no {kind} event within {timeout_s} s")
        try:
            ev = q.get(timeout=remaining)
        except queue.Empty:
            continue
        if isinstance(ev, kind):
            return ev


def test_unwritable_recording_is_reported_and_the_flight_goes_on(tmp_path):
    scen = tmp_path / "one.toml"
    scen.write_text('name = "one"\nduration_s = 1.0\n')
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the recording's folder should be")
    out = run_gcs("fly", "--scenario", str(scen), "--lockstep", "--record", str(blocker / "x.mcap"), "--no-progress",
                  cwd=tmp_path, timeout_s=60)
    assert out.returncode == 1
    assert "flying without a recording" in out.stderr
    assert "the flight completed" in out.stderr
