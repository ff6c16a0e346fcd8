"""Foxglove as a live front end (docs/foxglove.md): a real WebSocket client speaking
foxglove.sdk.v1 (tests/foxglove_client.py, the `websockets` package) against the real
`gcs fly`, a session with an embedded SITL, the TUI's engine, and its child process.
Recordings are read back with logio. No wall-clock assertions: counts and queues."""

from __future__ import annotations

import contextlib
import math
import re
import socket
import subprocess
import threading
from pathlib import Path

import pytest
from foxglove_client import FoxgloveClient
from gcs_procs import env, run_gcs, start_sitl, wait_until

from gcs.foxglove.live import EngineFrontEnd, serve_session
from gcs.foxglove.server import FoxgloveAddress, FoxgloveAddressError, check_port, parse_address
from gcs.foxglove.services import SERVICE_NAMES, SessionCommands
from gcs.logread import iter_messages, open_log
from logio.reader import iter_records
from protocol.logschema import EVENTS_TOPIC, RAW_RX_TOPIC, RAW_TX_TOPIC

ANY_PORT = FoxgloveAddress("127.0.0.1", 0)


def _decoded_topics(topics) -> set[str]:
    return {t for t in topics if t not in (RAW_RX_TOPIC, RAW_TX_TOPIC)}


def _busy_port() -> tuple[socket.socket, int]:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s, s.getsockname()[1]


# --- addresses -------------------------------------------------------------------------------------

def test_parse_address():
    assert parse_address("8765") == FoxgloveAddress("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == FoxgloveAddress("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == FoxgloveAddress("::1", 9000)
    assert parse_address("8765").url == "ws://127.0.0.1:8765"
    for bad in ("abc", "host:", "70000", "-1"):
        with pytest.raises(FoxgloveAddressError):
            parse_address(bad)


def test_port_in_use_is_one_line_and_exit_2_before_anything_flies(tmp_path):
    held, port = _busy_port()
    with held:
        with pytest.raises(FoxgloveAddressError, match=f"^--foxglove {port}: port in use \\(choose another\\)$"):
            check_port(parse_address(str(port)))
        fly = run_gcs("fly", "--scenario", "paper-2", "--lockstep", "--foxglove", str(port), "--log-dir",
                      str(tmp_path / "logs"), cwd=tmp_path, timeout_s=60)
        tui = run_gcs("--foxglove", str(port), "--log-dir", str(tmp_path / "logs"), cwd=tmp_path, timeout_s=60)
    line = f"gcs: error: --foxglove {port}: port in use (choose another)\n"
    assert (fly.returncode, fly.stderr) == (2, line)
    assert (tui.returncode, tui.stderr) == (2, line)
    assert not (tmp_path / "logs").exists()  # nothing flew, nothing was recorded
    bad = run_gcs("fly", "--scenario", "paper-2", "--foxglove", "nope", cwd=tmp_path, timeout_s=60)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "expected [HOST:]PORT" in bad.stderr


# --- gcs fly --foxglove: the channels are the recording's ------------------------------------------

#: client A's socket receive buffer (the kernel doubles it, up to net.core.rmem_max)
A_RCVBUF_BYTES = 4 * 1024 * 1024


class _FlyRun:
    """`gcs fly --lockstep --scenario paper-2 --foxglove 0 --record X.mcap`, a client subscribed to
    every channel as it appears (A), and a second one (B) connecting mid-flight."""

    def __init__(self, tmp: Path) -> None:
        self.rec = tmp / "fly.mcap"
        proc = subprocess.Popen(
            [*_gcs(), "fly", "--lockstep", "--scenario", "paper-2", "--foxglove", "0", "--record", str(self.rec),
             "--no-progress", "--no-sitl-log", "--log-dir", str(tmp)],
            cwd=tmp, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.stderr: list[str] = []
        url = None
        assert proc.stderr is not None
        for line in proc.stderr:
            self.stderr.append(line)
            m = re.search(r"^foxglove: (ws://127\.0\.0\.1:\d+)$", line.strip())
            if m:
                url = m.group(1)
                break
        assert url is not None, "".join(self.stderr)
        drain = threading.Thread(target=lambda: self.stderr.extend(proc.stderr or ()), daemon=True)
        drain.start()
        # A's socket holds what its reader has not read yet (4 MiB asked, the whole flight's frames): a
        # lockstep flight runs as fast as the CPU allows, and on a loaded machine the test's reader thread
        # falls behind; past the SDK's per-client backlog (1,024 messages) the server would drop the oldest
        self.a = FoxgloveClient(url, rcvbuf_bytes=A_RCVBUF_BYTES)
        self.b: FoxgloveClient | None = None
        self.a_topics_when_b_came: set[str] = set()
        try:
            while proc.poll() is None:
                self.a.subscribe_all()
                if self.b is None and len(self.a.messages_on("/mavlink/rx/ATTITUDE")) >= 200:
                    self.a_topics_when_b_came = set(self.a.topics())
                    self.b = FoxgloveClient(url)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(0.02)  # the flight's end, or 20 ms on to subscribe to what appeared since
            self.returncode = proc.wait(60)
            drain.join(10)
            self.stdout = proc.stdout.read() if proc.stdout else ""
        finally:
            if proc.poll() is None:
                proc.kill()
            self.a.close()
            if self.b is not None:
                self.b.close()


def _gcs() -> list[str]:
    import sys

    return [sys.executable, "-m", "gcs"]


@pytest.fixture(scope="module")
def fly_run(tmp_path_factory) -> _FlyRun:
    return _FlyRun(tmp_path_factory.mktemp("foxglove-fly"))


def test_fly_serves_the_recordings_channels_and_schemas(fly_run):
    assert fly_run.returncode == 0, "".join(fly_run.stderr)
    advertised = fly_run.a.topics()
    with open_log(fly_run.rec) as log:
        recorded = {t: ch for t, ch in log.channels.items() if t not in (RAW_RX_TOPIC, RAW_TX_TOPIC)}
        schemas = log.summary.schemas
        assert set(advertised) == set(recorded)
        assert {EVENTS_TOPIC, "/mavlink/rx/ATTITUDE", "/mavlink/tx/SET_ATTITUDE_TARGET"} <= set(advertised)
        for topic, ch in recorded.items():
            adv = advertised[topic]
            schema = schemas[ch.schema_id]
            assert (adv["encoding"], adv["schemaName"], adv["schemaEncoding"]) == (
                ch.message_encoding, schema.name, schema.encoding), topic
            assert adv["schema"].encode() == schema.data, topic  # the JSON Schema, byte for byte


def test_fly_messages_received_live_are_the_recordings_bytes(fly_run):
    a = fly_run.a
    by_key: dict[tuple[str, int], list[bytes]] = {}
    for ch, msg in iter_records(fly_run.rec):
        by_key.setdefault((ch.topic, msg.log_time), []).append(bytes(msg.data))
    live = list(a.messages)
    assert len(live) > 20_000
    # the bridge serves from the link's first frame to the link's close; the recording starts just after
    # the link (a GCS HEARTBEAT may go out between the two) and stops at the flight's end, while the link
    # still runs as `gcs fly` reads the recording back (HEARTBEAT, SYS_STATUS: longer on a loaded
    # machine): what was served within the recording's span
    first_ns = min(log_time for _topic, log_time in by_key)
    last_ns = max(log_time for _topic, log_time in by_key)
    last_on: dict[str, int] = {}  # each topic's last log time in the recording
    for topic, log_time in by_key:
        last_on[topic] = max(log_time, last_on.get(topic, log_time))
    within = [m for m in live if m.topic != EVENTS_TOPIC and first_ns <= m.log_time_ns <= last_ns]
    missing = [m for m in within if m.payload not in by_key.get((m.topic, m.log_time_ns), [])]
    # What raced: the recording stops while the link's threads still run. A thread stamps a frame's
    # log time, then records it: a frame stamped just before the stop reaches the recorder just after
    # (dropped) yet is served, while another thread's later frame was recorded. One thread sends or
    # receives each decoded topic, so such a frame comes after its own topic's last recorded one (its
    # raw twin has the same direction and log time); any other frame missing is a real mismatch.
    raw = (RAW_RX_TOPIC, RAW_TX_TOPIC)
    in_flight = [m for m in missing if m.topic not in raw and m.log_time_ns > last_on.get(m.topic, -1)]
    twins = {(m.topic.split("/")[2], m.log_time_ns) for m in in_flight}  # ("rx" | "tx", log time)
    unexplained = [m for m in missing if m not in in_flight
                   and not (m.topic in raw and (m.topic.split("/")[3], m.log_time_ns) in twins)]
    assert len(within) > 20_000 and unexplained == [] and len(in_flight) <= 4, (unexplained[:5], in_flight)
    # every ATTITUDE frame after A subscribed (the flight's 909, 60 s at 66 ms), up to the recording's last
    att = [m for m in a.messages_on("/mavlink/rx/ATTITUDE") if m.log_time_ns <= last_on["/mavlink/rx/ATTITUDE"]]
    rec_att = [(lt, p) for _, lt, _, p in iter_messages(fly_run.rec, "/mavlink/rx/ATTITUDE")]
    first = att[0].log_time_ns
    assert [m.log_time_ns for m in att] == [lt for lt, _ in rec_att if lt >= first]
    assert len(att) > len(rec_att) // 2  # A subscribed early in the flight (how early: the machine's load)
    # decoded values: the same floats the recording gives back
    rec_by_t = dict(rec_att)
    for m in att[::50]:
        got, want = m.json(), rec_by_t[m.log_time_ns]
        assert got["time_boot_ms"] == want["time_boot_ms"]
        assert all(math.isclose(got[k], want[k], rel_tol=0, abs_tol=0) for k in ("roll", "pitch", "yaw"))
    # and every frame of the busy channels from the first one A got on each
    for topic in ("/mavlink/tx/SET_ATTITUDE_TARGET", "/mavlink/rx/DEBUG_VECT", "/mavlink/rx/ATTITUDE_TARGET"):
        got = sorted(m.log_time_ns for m in a.messages_on(topic) if m.log_time_ns <= last_on[topic])
        want = sorted(lt for _, lt, _, _ in iter_messages(fly_run.rec, topic) if lt >= got[0])
        assert got == want, topic
    assert len(a.messages_on("/mavlink/tx/SET_ATTITUDE_TARGET")) > 11_000  # of the flight's 12,000
    # events: the same typed events (by kind and text), in order
    rec_events = [(p["kind"], p["text"]) for _, _, _, p in iter_messages(fly_run.rec, EVENTS_TOPIC)]
    live_events = [(e["kind"], e["text"]) for e in (m.json() for m in a.messages_on(EVENTS_TOPIC))]
    kinds = [k for k, _ in live_events]
    assert "arm" in kinds and "scenario_end" in kinds
    flight = live_events[:kinds.index("scenario_end") + 1]  # the recording stops after the flight's end
    assert all(e in rec_events for e in flight), [e for e in flight if e not in rec_events]


def test_fly_client_connecting_mid_flight_is_advertised_every_channel_at_once(fly_run):
    b = fly_run.b
    assert b is not None, "the flight ended before 200 ATTITUDE messages reached client A"
    first_ops = [op["op"] for op in b.json_ops[:3]]
    assert first_ops[:2] == ["serverInfo", "advertise"]
    at_once = {ch["topic"] for ch in b.json_ops[1]["channels"]}
    assert fly_run.a_topics_when_b_came <= at_once
    assert "/mavlink/rx/ATTITUDE" in at_once and EVENTS_TOPIC in at_once
    assert set(b.services) == set(SERVICE_NAMES)


# --- a session with an embedded SITL: parameters and services -----------------------------------------

@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A lockstep SITL, a session and its bridge (gcs fly's wiring: SessionCommands)."""
    from gcs.engine.session import GcsSession, SessionConfig

    tmp = tmp_path_factory.mktemp("foxglove-session")
    sitl = start_sitl(lockstep=True, cwd=tmp)
    session = GcsSession(SessionConfig(connection=sitl.connection_string, lockstep=True))
    bridge = serve_session(ANY_PORT, session, SessionCommands(session, own_flights="this caller flies its own"))
    session.start()
    try:
        assert session.wait_vehicle(15.0)
        session.fetch_params(15.0)
        yield session, bridge
    finally:
        bridge.close()
        session.close()
        sitl.stop()


def test_parameters_read_set_and_refused(served):
    session, bridge = served
    with FoxgloveClient(bridge.url) as c:
        assert "parameters" in c.server_info["capabilities"]
        table = c.get_parameters()
        assert {p["name"] for p in table} == set(session.params())
        assert len(table) > 50
        (h0,) = c.get_parameters(["TD_H0"])
        assert h0 == {"name": "TD_H0", "type": "float64", "value": pytest.approx(session.params()["TD_H0"])}
        c.subscribe_parameters(["TD_H0"])
        # a set: PARAM_SET, and the reply is the vehicle's value after its answer (float32 on the wire)
        (done,) = c.set_parameters({"TD_H0": 0.25})
        assert done["name"] == "TD_H0" and done["value"] == pytest.approx(0.25, abs=1e-7)
        assert session.params()["TD_H0"] == pytest.approx(0.25, abs=1e-7)
        c.wait_for(lambda: any(p["name"] == "TD_H0" for p in c.parameter_updates), 10.0, "subscribed update")
        # refused by the vehicle (out of range): a status message with its reason, the value unchanged
        (kept,) = c.set_parameters({"TD_H0": 5.0})
        assert kept["value"] == pytest.approx(0.25, abs=1e-7)
        status = c.wait_for(lambda: [s for s in c.statuses if "TD_H0" in s["message"]], 10.0, "status")[-1]
        assert status["level"] == 1  # warning
        assert status["message"].startswith("PARAM_SET TD_H0 = 5 refused (value stays 0.25): ")
        assert "range" in status["message"]
        # not a number: refused here, said the same way
        (same,) = c.set_parameters({"TD_H0": "fast"})
        assert same["value"] == pytest.approx(0.25, abs=1e-7)
        c.wait_for(lambda: any("not a number" in s["message"] for s in c.statuses), 10.0, "status")
        c.set_parameters({"TD_H0": h0["value"]})


def test_session_services_arm_without_a_setpoint_stream_arms_stabilized(served):
    session, bridge = served
    with FoxgloveClient(bridge.url) as c:
        assert c.wait_for(lambda: set(c.services) == set(SERVICE_NAMES), 5.0, "the services")
        assert not session.streaming
        # no stream: the vehicle arms holding level, STABILIZED (docs/link.md, "Flight modes")
        res = c.call_service("arm", {})
        assert res.ok, res.message
        res = c.call_service("disarm", {})
        assert res.ok, res.message
        res = c.call_service("scenario_start", {"name": "paper-2"})
        assert (res.ok, res.message) == (False, "Refused: this caller flies its own")
        res = c.call_service("scenario_start", {"nmae": "paper-2"})
        assert not res.ok and "unknown field 'nmae' (valid: name)" in res.message


# --- the TUI's engine: its services and their refusals ------------------------------------------------

@pytest.fixture(scope="module")
def tui_engine(tmp_path_factory):
    from gcs.engine.local import LocalEngine

    tmp = tmp_path_factory.mktemp("foxglove-tui")
    sitl = start_sitl(lockstep=True, cwd=tmp)
    posted: list = []
    eng = LocalEngine(connection=sitl.connection_string, lockstep=True, log_dir=tmp, vehicle_timeout_s=10.0,
                      front_ends=(("foxglove", EngineFrontEnd("127.0.0.1:0")),))
    eng.bind(posted.append)
    eng.start()
    try:
        assert eng.wait_ready(30.0) and not eng.start_error, eng.start_error
        yield eng, posted
    finally:
        eng.close()
        sitl.stop()


def test_tui_engine_services_arm_and_refuse_a_scenario_while_armed(tui_engine):
    from gcs.engine.messages import CommandDone, LinkNotice

    eng, posted = tui_engine
    assert eng.bridge is not None
    assert any(isinstance(m, LinkNotice) and m.text == f"foxglove: {eng.bridge.url}" for m in posted)
    assert wait_until(lambda: eng.session.streamer.stats().sent > 20, 10.0)  # its manual stream is running
    with FoxgloveClient(eng.bridge.url) as c:
        assert c.wait_for(lambda: set(c.services) == set(SERVICE_NAMES), 5.0, "the services")
        res = c.call_service("arm", {})
        assert res.ok, res.message
        assert res.json() == {"accepted": True, "text": "arm: accepted"}
        assert wait_until(lambda: eng.session.health().link.armed, 10.0)  # the vehicle's HEARTBEAT says armed
        assert eng.session.streaming  # the engine streamed the manual reference first, as its key does
        refused = c.call_service("scenario_start", {"name": "paper-2"})
        assert (refused.ok, refused.message) == (
            False, "Refused: disarm first: a scenario arms the vehicle itself (its clock starts at arming)")
        assert not eng.flying
        gust = c.call_service("gust")
        assert gust.ok and gust.json()["text"] == "fire the gust (0.60 N / 0.40 N, decay 2 s): accepted"
        bad = c.call_service("load", {"weight": "yaw"})
        assert (bad.ok, bad.message) == (False, "Refused: load: weight 'yaw': valid are roll, pitch")
        assert c.call_service("load", {"weight": "pitch"}).ok
        assert c.call_service("clear").ok
        assert c.call_service("disarm").ok
        assert wait_until(lambda: not eng.session.health().link.armed, 10.0)
        stop = c.call_service("scenario_stop")
        assert (stop.ok, stop.message) == (False, "Refused: no scenario in flight")
    # the TUI saw what Foxglove did, as if its keys had been pressed
    done = [m.text for m in posted if isinstance(m, CommandDone)]
    assert "arm: accepted" in done and "disarm: accepted" in done
    assert any(isinstance(m, LinkNotice) and m.text.startswith("disarm first") for m in posted)


def test_tui_process_engine_serves_foxglove(tmp_path):
    """`gcs --foxglove PORT`: the bridge in the engine's own process, beside the link."""
    from gcs.engine.process import ProcessEngine

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sitl = start_sitl(lockstep=True, cwd=tmp_path)
    eng = ProcessEngine(connection=sitl.connection_string, lockstep=True, log_dir=str(tmp_path),
                        vehicle_timeout_s=10.0, front_ends=(("foxglove", EngineFrontEnd(f"127.0.0.1:{port}")),))
    eng.start()
    try:
        assert eng.wait_ready(60.0)
        with FoxgloveClient(f"ws://127.0.0.1:{port}") as c:
            assert c.wait_for(lambda: set(c.services) == set(SERVICE_NAMES), 5.0, "the services")
            assert len(c.get_parameters()) > 50
            c.wait_topics({"/mavlink/rx/HEARTBEAT", "/mavlink/tx/SET_ATTITUDE_TARGET", EVENTS_TOPIC})
            c.subscribe_all()
            c.wait_for(lambda: len(c.messages_on("/mavlink/tx/SET_ATTITUDE_TARGET")) > 20, 20.0, "setpoints")
    finally:
        eng.close()
        sitl.stop()


# --- a stalled client ---------------------------------------------------------------------------------

def test_stalled_client_costs_the_streamer_and_the_other_clients_nothing(tmp_path):
    """A client that subscribes to everything and never reads (a 4 KiB receive buffer, the SDK's
    per-client queue cut to 64): the lockstep flight sends every setpoint, the bridge's queue never
    backs up, the reading client gets every ATTITUDE frame recorded after it subscribed, and the
    stalled one, reading at last, finds the SDK dropped what it could not take (the loopback's
    send buffer still holds megabytes of it)."""
    from gcs.engine.player import FlightState
    from gcs.engine.session import GcsSession, SessionConfig
    from protocol.scenario import load_scenario

    sitl = start_sitl(lockstep=True, cwd=tmp_path)
    # stop-and-wait (window 1): the pace this test was made for; with the window the flight's ~20,000
    # messages a second outrun even the reading client's 64-message queue in the SDK
    session = GcsSession(SessionConfig(connection=sitl.connection_string, lockstep=True, lockstep_window=1))
    bridge = serve_session(ANY_PORT, session, SessionCommands(session), backlog=64)
    rec = tmp_path / "stall.mcap"
    peak_queue = [0]
    stop = threading.Event()

    def watch() -> None:
        while not stop.wait(0.01):
            peak_queue[0] = max(peak_queue[0], bridge.queued)

    watcher = threading.Thread(target=watch, daemon=True)
    session.start()
    try:
        assert session.wait_vehicle(15.0)
        session.fetch_params(15.0)
        session.start_manual()  # lockstep at real time: the telemetry channels appear
        assert wait_until(lambda: "/mavlink/rx/DEBUG_VECT" in bridge.channels.topics(), 10.0)
        stalled = FoxgloveClient(bridge.url, read=False, rcvbuf_bytes=4096)
        stalled.subscribe_all()
        healthy = FoxgloveClient(bridge.url)
        # its reader thread takes the advertise ops after the constructor returns: wait for them
        attitude = healthy.wait_topics({"/mavlink/rx/ATTITUDE", "/mavlink/rx/DEBUG_VECT"})["/mavlink/rx/ATTITUDE"]
        # the healthy client takes ATTITUDE only: subscribed to everything, its own reader (a thread of
        # this process, beside the session's) fell more than the SDK's 64 messages behind on a loaded
        # machine, and the SDK dropped for it too (seen once in a full suite run)
        healthy.subscribe([int(attitude["id"])])
        assert wait_until(lambda: len(healthy.messages_on("/mavlink/rx/ATTITUDE")) > 3, 10.0)
        subscribed_ns = healthy.messages_on("/mavlink/rx/ATTITUDE")[0].log_time_ns
        session.start_recording(rec)
        watcher.start()
        # the whole 60 s: the kernel's buffers and the SDK's queue hold ~20,000 of the stalled client's
        # messages, and fewer channels may be advertised to it on a loaded machine; cut to 45 s, a
        # busy run sent it 15,269 and it got them all (nothing to drop, nothing shown)
        session.fly(load_scenario("paper-2"))
        progress = session.wait_flight(300.0)
        assert progress is not None and progress.state is FlightState.DONE, progress
        session.stop_recording()
        assert wait_until(lambda: bridge.queued == 0, 10.0)
        stop.set()
        watcher.join()
        recorded = [lt for _, lt, _, _ in iter_messages(rec, "/mavlink/rx/ATTITUDE") if lt >= subscribed_ns]
        # served (bridge.queued == 0) is not yet read: wait for the healthy client's reader to have them all
        wait_until(lambda: set(recorded) <= {m.log_time_ns for m in healthy.messages_on("/mavlink/rx/ATTITUDE")},
                   30.0, poll_s=0.05)
        got = {m.log_time_ns for m in healthy.messages_on("/mavlink/rx/ATTITUDE")}
        assert len(recorded) >= 900 and set(recorded) <= got
        setpoints = sum(1 for _ in iter_messages(rec, "/mavlink/tx/SET_ATTITUDE_TARGET"))
        assert setpoints >= 12_000  # every 5 ms of the 60 s flight
        assert bridge.dropped == 0 and peak_queue[0] < 2_000
        # what the stalled client subscribed to and would have been sent: at least the recording's
        # messages on those topics since the subscription (the recording started after it)
        live = sum(1 for topic in {ch["topic"] for ch in stalled.channels.values()}
                   for _, lt, _, _ in iter_messages(rec, topic) if lt >= subscribed_ns)
        stalled.start_reading()
        counts = [-1]

        def settled() -> bool:  # what the kernel's buffers and the SDK's queue still held has arrived
            counts.append(len(stalled.messages))
            return counts[-1] == counts[-2]

        wait_until(settled, 20.0, poll_s=0.5)
        # the SDK dropped what the stalled client could not take (its kernel buffers hold a few MB)
        assert stalled.closed or live - len(stalled.messages) > 1_000, (live, len(stalled.messages))
        healthy.close()
        stalled.close()
    finally:
        stop.set()
        bridge.close()
        session.close()
        sitl.stop()
