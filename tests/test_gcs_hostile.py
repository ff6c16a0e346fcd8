"""A vehicle that lies: the ground station against broken, hostile and foreign vehicles, one test
(or a few) per kind of lie, through real UDP sockets on 127.0.0.1, real MCAP files and the real
`gcs` command. The 20,000-datagram fuzz flight is tests/test_gcs_fuzz.py.
"""

from __future__ import annotations

import math
import socket
from dataclasses import dataclass

import pytest
from gcs_procs import SHORT_PAPER_1, free_udp_port, run_gcs, wait_until
from hostile_relay import ESCAPES, ScriptedVehicle
from pymavlink.dialects.v20 import common as mav
from waits import wait_for

from gcs.events import StatusText
from gcs.link import SIGNED_VEHICLE_HINT, LinkClient
from gcs.logread import iter_messages
from gcs.tui.messages import StatusSnapshot
from gcs.tui.widgets.logpane import format_entry
from gcs.tui.widgets.status import status_lines
from protocol.framing import parse_bytes
from protocol.text_safety import is_safe, safe_text

NAN, INF = float("nan"), float("inf")


class RawVehicle:
    """A socket that speaks for the vehicle (sysid 1) to a LinkClient: it learns the GCS's address
    from its first datagram and then sends whatever bytes the test gives it, one datagram each."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(3.0)
        self.port = self.sock.getsockname()[1]
        self.mav = mav.MAVLink(None, 1, 1)
        self.gcs: tuple[str, int] | None = None

    @property
    def connection(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def frame(self, msg, sysid: int = 1) -> bytes:
        p = self.mav if sysid == 1 else mav.MAVLink(None, sysid, 1)
        buf = msg.pack(p)
        p.seq = (p.seq + 1) % 256
        return buf

    def heartbeat(self, sysid: int = 1, autopilot: int = mav.MAV_AUTOPILOT_GENERIC) -> bytes:
        return self.frame(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, autopilot, 0, 0, 3, 3), sysid)

    def wait_gcs(self) -> None:
        _, self.gcs = self.sock.recvfrom(4096)

    def send(self, *datagrams: bytes) -> None:
        assert self.gcs is not None
        for d in datagrams:
            self.sock.sendto(d, self.gcs)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def raw():
    v = RawVehicle()
    yield v
    v.close()


def _link(raw: RawVehicle, **kw) -> LinkClient:
    link = LinkClient(raw.connection, **kw).start()
    raw.wait_gcs()
    return link


# --- 1. one datagram, one parse -----------------------------------------------------------------


def test_a_datagram_cut_inside_a_frame_costs_no_frame_of_the_next(raw):
    link = _link(raw)
    try:
        hb = raw.heartbeat()
        att = raw.frame(mav.MAVLink_attitude_message(66, 0.1, 0.2, 0.3, 0, 0, 0))
        raw.send(hb[:7], hb)  # the first datagram ends inside a frame; the next one is whole
        assert link.wait_vehicle(2.0)
        corrupt = bytearray(att)
        corrupt[12] ^= 0x10
        raw.send(b"\x00garbage" + bytes(corrupt) + att)  # a good frame behind a bad one, same datagram
        assert wait_until(lambda: link.latest("ATTITUDE") is not None, 2.0)
        assert link.latest("ATTITUDE").roll == pytest.approx(0.1)
        c = link.counters()
        # garbage and the corrupt frame form one fault region before the good frame: one bad piece
        assert c.truncated == 1 and c.bad_frames == 1 and c.flagged_datagrams == 2 and c.datagrams == 3
        assert link.health().bad_frames == c.bad_frames + c.truncated
    finally:
        link.close()


def test_framing_is_per_datagram_and_resynchronises():
    enc = mav.MAVLink(None, 1, 1)
    dec = mav.MAVLink(None)
    hb = mav.MAVLink_heartbeat_message(2, 0, 0, 0, 3, 3).pack(enc)
    a = parse_bytes(hb[:-3], dec)
    assert (a.frames, a.truncated) == ([], 1)
    b = parse_bytes(hb, dec)  # nothing of the cut frame is left over
    assert len(b.frames) == 1 and not b.faulty
    c = parse_bytes(b"\xfd\xf0\x00" + hb, dec)  # a start byte whose frame cannot fit, then a good frame
    assert len(c.frames) == 1 and c.bad == 1
    s1 = parse_bytes(hb[:5], dec, stream=True)  # a stream keeps the start of a frame for the next read
    s2 = parse_bytes(s1.tail + hb[5:], dec, stream=True)
    assert s1.tail == hb[:5] and len(s2.frames) == 1


def test_status_bar_shows_the_counts():
    @dataclass(frozen=True)
    class Snap(StatusSnapshot):  # the figures the engine's snapshot is asked to carry (see the report)
        bad_frames: int = 0
        nonfinite_frames: int = 0
        other_systems: int = 0
        link_text: str = ""

    plain = status_lines(Snap(link="ok", bad_frames=12, nonfinite_frames=3, other_systems=2)).plain
    assert "bad 12" in plain and "nan 3" in plain and "+2 sys" in plain
    waiting = status_lines(Snap(link="connecting", link_text="waiting for a vehicle on udpout:x:1\x1b[2J")).plain
    assert "waiting for a vehicle on udpout:x:1\\x1b[2J" in waiting and "\x1b" not in waiting
    assert "bad" not in status_lines(StatusSnapshot(link="ok")).plain


# --- 2. non-finite values -------------------------------------------------------------------------


def test_nonfinite_fields_are_recorded_without_loss_and_counted(raw, tmp_path):
    from gcs.engine.session import GcsSession, SessionConfig

    path = tmp_path / "nan.mcap"
    session = GcsSession(SessionConfig(connection=raw.connection))
    session.start()
    try:
        session.start_recording(path)
        raw.wait_gcs()
        raw.send(raw.heartbeat())
        assert session.wait_vehicle(2.0)
        raw.send(raw.frame(mav.MAVLink_attitude_message(66, NAN, INF, -INF, 0.0, 0.0, 0.0)),
                 raw.frame(mav.MAVLink_debug_vect_message(b"UD", 66_000, NAN, 1.0, INF)),
                 raw.frame(mav.MAVLink_actuator_output_status_message(66_000, 4, [INF, 1.0, 2.0, 3.0] + [0.0] * 28)),
                 raw.frame(mav.MAVLink_attitude_message(132, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)))
        assert wait_until(lambda: session.link.counters().nonfinite_frames == 3, 2.0)
        assert wait_until(lambda: session.link.vehicle_time_ms() == 132, 2.0)  # a NaN frame never set the clock
    finally:
        session.close()
    att = [m for _, _, _, m in iter_messages(path, ["/mavlink/rx/ATTITUDE"])]
    assert math.isnan(att[0]["roll"]) and att[0]["pitch"] == INF and att[0]["yaw"] == -INF
    ud = next(m for _, _, _, m in iter_messages(path, ["/mavlink/rx/DEBUG_VECT"]))
    assert math.isnan(ud["x"]) and ud["z"] == INF
    act = next(m for _, _, _, m in iter_messages(path, ["/mavlink/rx/ACTUATOR_OUTPUT_STATUS"]))
    assert act["actuator"][0] == INF
    from mcap.reader import make_reader

    with path.open("rb") as f:  # the JSON as written: the strings logio.schema documents
        data = [m.data for _, _, m in make_reader(f).iter_messages(topics=["/mavlink/rx/ATTITUDE"])]
    assert b'"roll":"NaN"' in data[0] and b'"pitch":"Infinity"' in data[0] and b'"yaw":"-Infinity"' in data[0]


# --- 3. the vehicle's text ------------------------------------------------------------------------


@pytest.mark.parametrize(("text", "shown"), [
    ("plain text [bold]stays[/bold]", "plain text [bold]stays[/bold]"),
    ("\x1b]0;owned\x07\x1b[2J", "\\x1b]0;owned\\x07\\x1b[2J"),
    ("line\r\nnext\tx\x7f\x9b", "line\\r\\nnext\\tx\\x7f\\x9b"),
    ("abc\u202eevil\u200b", "abc\\u202eevil\\u200b"),
    ("cut\x00after", "cut"),
    (b"\xff\xfeok\x1b", "\\xff\\xfeok\\x1b"),
    ("déjà vu ✓", "déjà vu ✓"),
])
def test_safe_text_escapes_what_a_terminal_would_interpret(text, shown):
    out = safe_text(text)
    assert out == shown and is_safe(out)
    assert safe_text(out) == out  # showing it twice changes nothing


def test_safe_text_is_bounded():
    assert safe_text("\x1b" * 1000, max_chars=40) == "\\x1b" * 10 + "..."


def test_statustext_reaches_events_and_panes_escaped(raw):
    link = _link(raw)
    got: list = []
    link.add_listener(got.append)
    try:
        raw.send(raw.heartbeat())
        assert link.wait_vehicle(2.0)
        raw.send(raw.frame(mav.MAVLink_statustext_message(mav.MAV_SEVERITY_ERROR, ESCAPES.encode(), 0, 0)))
        assert wait_until(lambda: any(isinstance(e, StatusText) for e in got), 2.0)
    finally:
        link.close()
    ev = next(e for e in got if isinstance(e, StatusText))
    assert is_safe(ev.text) and "\\x1b]0;owned\\x07" in ev.text and "[bold]red[/bold]" in ev.text
    assert link.counters().escaped_texts == 1
    assert all(is_safe(t) for _, _, t in link.statustexts())
    line = format_entry("vehicle", 3, "[bold]x[/bold]\x1b[2J", clock=False)
    assert line.plain == "ERROR  [bold]x[/bold]\\x1b[2J"  # markup shown, not interpreted; escapes escaped
    assert {str(s.style) for s in line.spans} <= {"bold red"}  # no style from the text itself


# --- 4. vehicles that do not behave ---------------------------------------------------------------


def _fly_args(tmp_path, conn: str, *extra: str) -> list[str]:
    scenario = tmp_path / "short-1.toml"
    scenario.write_text(SHORT_PAPER_1)
    return ["fly", "--scenario", str(scenario), "--controller", "pid", "--connect", conn, "--no-record",
            "--no-progress", *extra]


def _one_line_failure(out) -> str:
    assert out.returncode == 1, (out.returncode, out.stderr)
    assert "Traceback" not in out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("gcs: ") and "warning" not in ln]
    assert len(lines) == 1, out.stderr
    return lines[0]


def test_a_vehicle_that_never_answers_parameters(tmp_path):
    with ScriptedVehicle(answer_params=False) as v:
        out = run_gcs(*_fly_args(tmp_path, v.connection), cwd=tmp_path, timeout_s=60)
    line = _one_line_failure(out)
    assert "did not answer PARAM_REQUEST_LIST" in line
    assert v.received["PARAM_REQUEST_LIST"] >= 2  # asked again before giving up


def test_a_vehicle_that_never_answers_commands(tmp_path):
    params = {"CTRL_PRESET": 0.0, "CTRL_TYPE": 2.0}
    with ScriptedVehicle(answer_params=True, answer_commands=False, params=params) as v:
        out = run_gcs(*_fly_args(tmp_path, v.connection), cwd=tmp_path, timeout_s=60)
    line = _one_line_failure(out)
    assert "arming not acknowledged" in line
    assert v.received["COMMAND_LONG"] >= 1


def test_a_foreign_autopilot_is_named_and_refused(tmp_path):
    with ScriptedVehicle(autopilot=mav.MAV_AUTOPILOT_PX4, answer_params=True, params={"X": 1.0}) as v:
        out = run_gcs(*_fly_args(tmp_path, v.connection), cwd=tmp_path, timeout_s=60)
    line = _one_line_failure(out)
    assert "is a PX4 autopilot" in line and "not the rdcdrc SITL" in line
    assert v.received["PARAM_SET"] == 0  # refused before anything was changed on it
    with ScriptedVehicle(autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA) as v:
        out = run_gcs(*_fly_args(tmp_path, v.connection), cwd=tmp_path, timeout_s=60)
    assert "is an ArduPilot autopilot" in _one_line_failure(out)


def test_another_target_system_is_waited_for_in_words(tmp_path):
    with ScriptedVehicle(sysid=1) as v:
        out = run_gcs(*_fly_args(tmp_path, v.connection, "--target-system", "2", "--vehicle-timeout", "1.5"),
                      cwd=tmp_path, timeout_s=60)
    line = _one_line_failure(out)
    assert f"waiting for vehicle sysid 2 on {v.connection}" in line
    assert "heard sysid 1 (GENERIC)" in line and "--target-system" in line
    bad = run_gcs(*_fly_args(tmp_path, v.connection, "--target-system", "300"), cwd=tmp_path, timeout_s=60)
    assert bad.returncode == 2 and "1-255" in bad.stderr


def test_the_chosen_vehicle_is_followed_and_the_others_counted(raw):
    link = _link(raw, target_system=2)
    try:
        raw.send(raw.heartbeat(sysid=1), raw.heartbeat(sysid=2, autopilot=mav.MAV_AUTOPILOT_GENERIC),
                 raw.heartbeat(sysid=3, autopilot=mav.MAV_AUTOPILOT_PX4))
        assert link.wait_vehicle(2.0)
        assert wait_until(lambda: len(link.health().other_systems) == 2, 2.0)
        h = link.health()
        assert link.target() == (2, 1) and h.vehicle == (2, 1)
        assert h.other_systems == ((1, "GENERIC"), (3, "PX4"))
        assert h.counters.foreign_frames == 2
        raw.send(raw.frame(mav.MAVLink_attitude_message(66, 0.5, 0, 0, 0, 0, 0), sysid=1))
        assert wait_until(lambda: link.health().counters.foreign_frames == 3, 10.0)  # the link has taken it
        assert link.latest("ATTITUDE") is None  # sysid 1's telemetry is not this vehicle's
    finally:
        link.close()


def test_an_unsigned_gcs_against_a_signed_sitl_is_told_to_give_a_key(tmp_path):
    from gcs.embedded import EmbeddedSitl

    key = tmp_path / "key.txt"
    key.write_text("correct horse battery staple\n")
    with EmbeddedSitl(signing_key_path=key, log_dir=None, cwd=tmp_path) as sitl:
        out = run_gcs(*_fly_args(tmp_path, sitl.connection_string), cwd=tmp_path, timeout_s=60)
    line = _one_line_failure(out)
    assert SIGNED_VEHICLE_HINT in line and "CTRL_PRESET" in line


def test_with_no_vehicle_the_link_says_what_it_waits_for_and_keeps_trying():
    port = free_udp_port()
    link = LinkClient(f"udpout:127.0.0.1:{port}").start()
    try:
        # the link's own clock says how long it has waited: a second of it, whatever the machine's load
        def waited_a_second():
            h = link.health()
            return h if "HEARTBEAT for 1 s" in h.state_text else None

        h = wait_for("a second without a vehicle", waited_a_second, 30.0)
        assert h.state == "waiting" and not h.connected
        assert h.state_text.startswith(f"waiting for a vehicle on udpout:127.0.0.1:{port} (no HEARTBEAT for 1 s")
        with ScriptedVehicle(port=port):  # a vehicle that comes up later is found: the link kept sending
            assert link.wait_vehicle(3.0)
            assert link.health().state == "connected"
            assert link.health().state_text == f"vehicle 1/1 (the rdcdrc SITL) on udpout:127.0.0.1:{port}"
    finally:
        link.close()
