"""The link client, parameter cache and commands against a scripted vehicle on a real UDP socket.

`FakeVehicle` is a small MAVLink peer (a thread, a socket on 127.0.0.1, pymavlink's codec)
that can drop parameter indexes, swallow command acks and parameter sets, refuse values
(with the fixed-form STATUSTEXT of protocol.vehicle_state) and report a failsafe in its
HEARTBEAT, so the protocol's retries, refusals and vehicle state can be tested without
the SITL.
"""

from __future__ import annotations

import hashlib
import socket
import threading
import time
from concurrent.futures import Future

import pytest
from pymavlink.dialects.v20 import common as mav
from waits import wait_until

from gcs.events import FailsafeChanged, LinkLost, LinkRegained, StatusText, VehicleFound
from gcs.link import LinkClient, LinkConfigError, SigningKeyFileError, load_signing_key, validate_connection_string
from gcs.params_cache import decode_param_value
from protocol.statustext import CHUNK_BYTES, StatustextAssembler, StatustextFields
from protocol.telemetry import heartbeat as vehicle_heartbeat
from protocol.telemetry import statustext, sys_status
from protocol.vehicle_state import param_refusal_text

#: the fake's failsafe knobs (what it reports in the fields protocol.vehicle_state defines)
FAILSAFE_SETPOINT_LOST = 1
FAILSAFE_HEARTBEAT_LOST = 2


class FakeVehicle:
    """A scripted MAVLink vehicle (sysid 1, compid 1) on 127.0.0.1:<free port>."""

    def __init__(self, params: dict[str, float] | None = None, *, drop_param_indexes=(), drop_acks: int = 0,
                 signing_key: bytes | None = None, heartbeat_period_s: float = 0.1, lockstep: bool = False,
                 port: int = 0) -> None:
        self.params = dict(params or {"A_GAIN": 1.5, "B_LIMIT": 10.0, "C_MODE": 2.0, "D_X": 0.25})
        self.int_params = {"C_MODE"}
        self.limits = {"B_LIMIT": (0.0, 100.0)}
        self.drop_param_indexes = set(drop_param_indexes)
        self.drop_acks = drop_acks
        self.drop_sets: dict[str, int] = {}  # name -> PARAM_SETs of it to swallow (lost frames)
        self.failsafe_bits = 0
        self.lockstep = lockstep
        self.t_ms = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self.mav = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 1
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.peer = None
        self.received: list = []
        self.commands: list = []
        self.rejected = 0
        self.armed = False
        self._stop = threading.Event()
        self._hb_period = heartbeat_period_s
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._lock = threading.Lock()

    @property
    def connection(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def start(self) -> FakeVehicle:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def send(self, msg) -> None:
        if self.peer is None:
            return
        with self._lock:
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, self.peer)

    def say(self, text: str, severity: int = 4) -> None:
        """A STATUSTEXT, in 50-byte chunks when longer (as the SITL sends them)."""
        self._chunk_id = getattr(self, "_chunk_id", 0) + 1
        for m in statustext(severity, text, self._chunk_id):
            self.send(m)

    def _param_value(self, name: str) -> mav.MAVLink_param_value_message:
        names = list(self.params)
        ptype = mav.MAV_PARAM_TYPE_INT32 if name in self.int_params else mav.MAV_PARAM_TYPE_REAL32
        return mav.MAVLink_param_value_message(name.encode(), self.params[name], ptype, len(names), names.index(name))

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + self._hb_period
                # as the SITL: SYS_STATUS (the setpoint stream's health bit) just before the HEARTBEAT
                # (system_status CRITICAL during a failsafe)
                unhealthy = ("setpoint_timeout",) if self.failsafe_bits & FAILSAFE_SETPOINT_LOST else ()
                self.send(sys_status(0.0, 0, unhealthy=unhealthy))
                self.send(vehicle_heartbeat(self.armed, critical=bool(self.failsafe_bits)))
            try:
                data, addr = self.sock.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            try:
                msgs = self.mav.parse_buffer(data) or []
            except mav.MAVError:
                self.rejected += 1
                continue
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.rejected += 1
                    continue
                self.received.append(m)
                if m.get_type() == "HEARTBEAT":
                    self.peer = addr
                self._handle(m)

    def _handle(self, m) -> None:
        t = m.get_type()
        names = list(self.params)
        if t == "PARAM_REQUEST_LIST":
            for i, name in enumerate(names):
                if i not in self.drop_param_indexes:
                    self.send(self._param_value(name))
        elif t == "PARAM_REQUEST_READ":
            if m.param_index >= 0:
                self.drop_param_indexes.discard(m.param_index)
                self.send(self._param_value(names[m.param_index]))
            else:
                name = m.param_id.rstrip("\0") if isinstance(m.param_id, str) else m.param_id.decode()
                if name in self.params:
                    self.send(self._param_value(name))
        elif t == "PARAM_SET":
            name = m.param_id.rstrip("\0") if isinstance(m.param_id, str) else m.param_id.decode()
            if self.drop_sets.get(name, 0) > 0:
                self.drop_sets[name] -= 1
                return
            if name not in self.params:
                self.say(param_refusal_text(name, "unknown parameter"))
                return
            lo, hi = self.limits.get(name, (-1e9, 1e9))
            if not lo <= m.param_value <= hi:
                self.send(self._param_value(name))
                self.say(param_refusal_text(name, f"{m.param_value:g} is out of range [{lo:g}, {hi:g}]"))
                return
            self.params[name] = m.param_value
            self.send(self._param_value(name))
        elif t == "COMMAND_LONG":
            self.commands.append(m)
            if self.drop_acks > 0:
                self.drop_acks -= 1
                return
            if m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = m.param1 == 1.0
            self.send(mav.MAVLink_command_ack_message(m.command, mav.MAV_RESULT_ACCEPTED, 0, 0, 255, 190))
        elif t == "TIMESYNC" and m.tc1 == 0:
            self.send(mav.MAVLink_timesync_message(time.monotonic_ns(), m.ts1))
        elif t == "SET_ATTITUDE_TARGET" and self.lockstep:
            if m.time_boot_ms > self.t_ms:
                self.t_ms = m.time_boot_ms
            self.send(mav.MAVLink_system_time_message(0, self.t_ms))


class ListRecorder:
    def __init__(self):
        self.frames: list[tuple[str, object, int]] = []
        self.events = []

    def record(self, direction, msg, log_time_ns=None):
        self.frames.append((direction, msg, log_time_ns))

    def record_event(self, kind, text, data=None, log_time_ns=None):
        self.events.append((kind, text, data))


def _wait(pred, timeout_s=5.0):
    return wait_until(pred, timeout_s, poll_s=0.01)


@pytest.fixture
def vehicle():
    v = FakeVehicle().start()
    yield v
    v.stop()


def test_finds_vehicle_and_records_every_frame(vehicle):
    rec = ListRecorder()
    events = []
    link = LinkClient(vehicle.connection, recorder=rec)
    link.add_listener(events.append)  # before the link starts: its VehicleFound cannot come first
    with link:
        assert link.wait_vehicle(3.0)
        assert link.target() == (1, 1)
        link.send_timesync()
        assert _wait(lambda: link.health().rtt_last_ms is not None)
        h = link.health()
        assert h.connected and not h.link_lost
        assert h.rtt_last_ms > 0
        assert h.rx_lost == 0
        assert h.failsafe_causes == () and not h.failsafe
    dirs = {d for d, _, _ in rec.frames}
    assert dirs == {"rx", "tx"}
    assert all(t is not None and t > 1.6e18 for _, _, t in rec.frames)
    assert any(m.get_type() == "HEARTBEAT" for d, m, _ in rec.frames if d == "tx")
    found = [e for e in events if isinstance(e, VehicleFound)]
    assert len(found) == 1, events
    assert (found[0].sysid, found[0].compid, found[0].vehicle_type) == (1, 1, mav.MAV_TYPE_QUADROTOR)


def test_param_list_fills_missing_indexes(vehicle):
    vehicle.drop_param_indexes = {1, 3}
    with LinkClient(vehicle.connection) as link:
        assert link.wait_vehicle(3.0)
        values = link.params.fetch_all().result(10.0)
    assert values == {"A_GAIN": 1.5, "B_LIMIT": 10.0, "C_MODE": 2.0, "D_X": 0.25}
    reads = [m for m in vehicle.received if m.get_type() == "PARAM_REQUEST_READ"]
    assert sorted(m.param_index for m in reads) == [1, 3]


def test_param_set_accepted_and_refused_with_reason(vehicle):
    with LinkClient(vehicle.connection) as link:
        assert link.wait_vehicle(3.0)
        link.params.fetch_all().result(10.0)
        ok = link.params.set("A_GAIN", 2.25).result(5.0)
        assert ok.accepted and ok.value == 2.25
        assert link.params.get("A_GAIN") == 2.25
        bad = link.params.set("B_LIMIT", 500.0).result(5.0)
        assert not bad.accepted
        assert bad.value == 10.0
        assert bad.reason == "500 is out of range [0, 100]"
        unknown = link.params.set("NOPE", 1.0).result(5.0)
        assert not unknown.accepted and unknown.reason == "unknown parameter"
        assert link.params.read("D_X").result(5.0) == 0.25


def test_command_retried_until_acknowledged(vehicle):
    vehicle.drop_acks = 2
    with LinkClient(vehicle.connection) as link:
        assert link.wait_vehicle(3.0)
        res = link.arm(True, timeout_s=0.1, retries=3).result(5.0)
    assert res.accepted and res.attempts == 3
    confirmations = [m.confirmation for m in vehicle.commands]
    assert confirmations == [0, 1, 2]


def test_command_gives_up_at_its_total_bound(vehicle):
    # a real-time vehicle: the attempts wait the measured round trip, as many as fit in total_s
    # (the retries are a least); the ones dropped: every ack until the bound
    vehicle.drop_acks = 1000
    with LinkClient(vehicle.connection) as link:
        assert link.wait_vehicle(3.0)
        res = link.command(31010, (0.1, 0.0, 0.1, 10.0), timeout_s=0.05, retries=2, total_s=0.6).result(5.0)
    assert res.timed_out and not res.accepted and res.attempts > 3
    assert [m.confirmation for m in vehicle.commands] == list(range(res.attempts))


def test_same_command_id_queued_in_order(vehicle):
    with LinkClient(vehicle.connection) as link:
        assert link.wait_vehicle(3.0)
        f1: Future = link.command(31010, (0.1,))
        f2: Future = link.command(31010, (0.2,))
        assert f1.result(5.0).accepted and f2.result(5.0).accepted
    assert [round(m.param1, 3) for m in vehicle.commands] == [0.1, 0.2]


def test_link_lost_and_regained():
    v = FakeVehicle().start()
    port = v.port
    events = []
    link = LinkClient(v.connection, link_timeout_s=0.3).start()
    link.add_listener(events.append)
    try:
        assert link.wait_vehicle(3.0)
        v.stop()
        assert _wait(lambda: any(isinstance(e, LinkLost) for e in events), 3.0)
        lost = next(e for e in events if isinstance(e, LinkLost))
        assert lost.silence_s > 0.3
        assert link.health().link_lost
        with FakeVehicle(port=port):
            assert _wait(lambda: any(isinstance(e, LinkRegained) for e in events), 5.0)
            assert link.health().connected
            assert next(e for e in events if isinstance(e, LinkRegained)).lost_count == 1
    finally:
        link.close()


def test_closing_on_purpose_is_quiet():
    """Closing the link (Ctrl-C, the end of a flight) while the vehicle goes silent raises no link_lost."""
    events = []
    with FakeVehicle() as v:
        link = LinkClient(v.connection, link_timeout_s=0.2).start()
        link.add_listener(events.append)
        assert link.wait_vehicle(3.0)
    link.close()  # the vehicle went away just before: still no event from the closing link
    time.sleep(0.3)  # sleep-ok: a silence longer than the 0.2 s link timeout is what is tested
    assert not any(isinstance(e, LinkLost) for e in events)


def test_signing_signs_and_rejects_unsigned(tmp_path):
    key_file = tmp_path / "key.txt"
    key_file.write_text("correct horse battery staple\n")
    key = load_signing_key(key_file)
    assert key == hashlib.sha256(b"correct horse battery staple").digest()
    with FakeVehicle(signing_key=key) as v:
        with LinkClient(v.connection, signing_key=key) as link:
            assert link.wait_vehicle(3.0)
            assert all(m._signed for m in v.received if hasattr(m, "_signed"))
    # a vehicle with another key refuses the GCS's frames
    with FakeVehicle(signing_key=b"\x01" * 32) as v:
        with LinkClient(v.connection, signing_key=key) as link:
            assert not link.wait_vehicle(0.5)
            assert v.rejected > 0 and not v.received
    # a signing GCS refuses an unsigned vehicle
    with FakeVehicle() as v:
        with LinkClient(v.connection, signing_key=key) as link:
            assert not link.wait_vehicle(0.5)
            h = link.health()
            assert h.bad_frames > 0 and h.signing_rejected > 0


def test_raw_key_file(tmp_path):
    p = tmp_path / "k.bin"
    p.write_bytes(bytes(range(32)))
    assert load_signing_key(p) == bytes(range(32))
    with pytest.raises(SigningKeyFileError, match="missing"):
        load_signing_key(tmp_path / "missing")


@pytest.mark.parametrize("conn", ["", "nonsense", "udpout:127.0.0.1", "udpout:127.0.0.1:99999", "udpout:1.2.3.4:x",
                                  "tcp:no-such-host.invalid:5760", "udpout:127.0.0.1:0", "/dev/does-not-exist"])
def test_bad_connection_strings(conn):
    with pytest.raises(LinkConfigError):
        validate_connection_string(conn)


@pytest.mark.parametrize("conn", ["udpout:127.0.0.1:14560", "udpin:0.0.0.0:14550", "udp:127.0.0.1:0",
                                  "tcp:localhost:5760"])
def test_good_connection_strings(conn):
    validate_connection_string(conn)


def test_decode_param_values():
    assert decode_param_value(2.0, mav.MAV_PARAM_TYPE_INT32) == 2.0
    import struct
    bytewise = struct.unpack("<f", struct.pack("<i", 7))[0]
    assert decode_param_value(bytewise, mav.MAV_PARAM_TYPE_INT32) == 7.0
    f32 = struct.unpack("<f", struct.pack("<f", 2.12e-6))[0]
    assert decode_param_value(f32, mav.MAV_PARAM_TYPE_REAL32) == 2.12e-6


# --- refusals matched by exact name ------------------------------------------------------------


@pytest.mark.parametrize("pending,refused", [("TD_H", "TD_H0"), ("RD_D", "RD_DELTA"), ("RD_DELTA", "RD_D")])
def test_a_refusal_fails_only_the_parameter_it_names(pending, refused):
    """A refusal of TD_H0 while a set of TD_H waits (its first PARAM_SET lost) leaves TD_H pending:
    it is accepted on the retry. (Matching by `name in text` failed it: "TD_H" is in "TD_H0".)"""
    params = {"TD_H": 0.005, "TD_H0": 0.1, "RD_D": -0.1, "RD_DELTA": 0.3}
    with FakeVehicle(params) as v:
        v.limits = {refused: (0.0, 1.0)}
        v.drop_sets = {pending: 1}
        with LinkClient(v.connection) as link:
            assert link.wait_vehicle(3.0)
            ok = link.params.set(pending, -0.5 if pending == "RD_D" else 0.5)
            bad = link.params.set(refused, 7.0).result(5.0)
            assert not bad.accepted and bad.name == refused
            assert bad.reason == "7 is out of range [0, 1]" and bad.value == params[refused]
            res = ok.result(5.0)
    assert res.accepted, res.describe()
    assert res.name == pending and res.value == (-0.5 if pending == "RD_D" else 0.5)


def test_only_the_fixed_form_refuses():
    """A STATUSTEXT that merely mentions a parameter (not `PARAM_SET refused: NAME: reason`) does not
    fail its pending set, nor does a refusal whose reason names it."""
    with FakeVehicle({"RD_D": -0.1, "RD_DELTA": 0.3}) as v:
        v.drop_sets = {"RD_DELTA": 1}
        with LinkClient(v.connection) as link:
            assert link.wait_vehicle(3.0)
            fut = link.params.set("RD_DELTA", 0.5)
            v.say("RD_DELTA is being changed")
            v.say(param_refusal_text("RD_D", "must stay below RD_DELTA"))
            res = fut.result(5.0)
    assert res.accepted and res.value == 0.5


# --- vehicle state from HEARTBEAT fields -------------------------------------------------------


def test_failsafe_from_heartbeat_fields_not_words():
    events = []
    with FakeVehicle(heartbeat_period_s=0.05) as v:
        with LinkClient(v.connection) as link:
            link.add_listener(events.append)
            assert link.wait_vehicle(3.0)
            v.say("failsafe: setpoint stream lost")  # words only: no failsafe state
            assert _wait(lambda: any(isinstance(e, StatusText) for e in events))
            time.sleep(0.15)  # sleep-ok: a silence: no failsafe state may follow the words
            assert link.health().failsafe_causes == ()
            v.failsafe_bits = FAILSAFE_SETPOINT_LOST
            assert _wait(lambda: link.health().failsafe_causes == ("setpoint_timeout",))
            assert link.health().system_status == mav.MAV_STATE_CRITICAL and link.health().failsafe
            v.armed = False  # the heartbeat failsafe disarms: CRITICAL while disarmed says so
            v.failsafe_bits = FAILSAFE_HEARTBEAT_LOST
            assert _wait(lambda: link.health().failsafe_causes == ("gcs_heartbeat_timeout",))
            assert link.health().flight_mode == "STABILIZED"
            v.failsafe_bits = 0
            assert _wait(lambda: link.health().failsafe_causes == ())
    changes = [e for e in events if isinstance(e, FailsafeChanged)]
    assert [(e.active, e.causes) for e in changes] == [
        (True, ("setpoint_timeout",)), (True, ("gcs_heartbeat_timeout",)), (False, ())]


# --- STATUSTEXT reassembly (protocol.statustext) -----------------------------------------------


def test_long_statustext_reassembled_over_udp():
    text = "PARAM_SET refused: TD_H0: " + "x" * 80 + " end"
    events = []
    with FakeVehicle() as v:
        with LinkClient(v.connection) as link:
            link.add_listener(events.append)
            assert link.wait_vehicle(3.0)
            v.say(text, severity=3)
            v.say("y" * CHUNK_BYTES)  # exactly one chunk's worth: ends with an empty chunk
            assert _wait(lambda: sum(isinstance(e, StatusText) for e in events) == 2)
    got = [(e.severity, e.text) for e in events if isinstance(e, StatusText)]
    assert got == [(3, text), (4, "y" * CHUNK_BYTES)]


def _chunks(text: str, chunk_id: int = 7):
    return [StatustextFields(m.severity, m.text, m.id, m.chunk_seq) for m in statustext(5, text, chunk_id)]


def test_assembler_single_and_chunked():
    a = StatustextAssembler()
    assert a.feed({"severity": 6, "text": b"short\0\0\0", "id": 0, "chunk_seq": 0}) == "short"
    text = "abc" * 40  # 120 bytes: chunks of 50, 50, 20
    parts = _chunks(text)
    assert len(parts) == 3
    assert [a.feed(p) for p in parts] == [None, None, text]
    assert a.pending() == 0


def test_assembler_out_of_order_interleaved_and_exact_multiple():
    a = StatustextAssembler()
    one, two = _chunks("1" * 75, 1), _chunks("2" * 100, 2)  # 100 bytes: 50, 50 and an empty last chunk
    assert len(two) == 3 and two[-1].text in (b"", "")
    assert a.feed(one[1]) is None
    assert a.feed(two[0]) is None
    assert a.feed(one[0]) == "1" * 75
    assert a.feed(two[2]) is None and a.feed(two[1]) == "2" * 100


def test_assembler_drops_texts_whose_last_chunk_never_comes():
    a = StatustextAssembler(max_pending=2)
    for cid in (1, 2, 3):
        assert a.feed(_chunks("z" * 60, cid)[0]) is None
    assert a.pending() == 2
    assert a.feed(_chunks("z" * 60, 1)[1]) is None  # id 1 was dropped: its tail alone is incomplete


# --- the session's typed events ----------------------------------------------------------------


def test_session_events_are_typed_and_recorded(vehicle, tmp_path):
    """The session against the scripted vehicle, recording into a real MCAP file: what subscribers get
    are gcs.events dataclasses, and the recording reads back as the same typed events."""
    from gcs.engine.session import GcsSession, SessionConfig
    from gcs.events import ManualCommand, ParamChanged, ParamRefused
    from gcs.logread import read_events
    from protocol.scenario import GustEvent

    session = GcsSession(SessionConfig(connection=vehicle.connection))
    got = []
    session.subscribe(got.append)
    path = tmp_path / "session.mcap"
    session.start_recording(path)  # before the link opens, so the vehicle's first frames are recorded too
    with session:
        assert session.wait_vehicle(3.0)
        session.fetch_params(10.0)
        assert session.set_param("A_GAIN", 3.5).result(5.0).accepted
        assert not session.set_param("B_LIMIT", 500.0).result(5.0).accepted
        assert session.send_event(GustEvent(0.0, peak1_N=0.6, peak2_N=0.4, decay_s=2.0)).result(5.0).accepted
        vehicle.failsafe_bits = FAILSAFE_SETPOINT_LOST
        assert _wait(lambda: any(isinstance(e, FailsafeChanged) for e in got))
        assert _wait(lambda: any(isinstance(e, ManualCommand) for e in got))
    timed = read_events(path)
    recorded = [e for _, e in timed]
    assert all(t > 1.6e18 for t, _ in timed)  # log time: the wall clock
    assert recorded == got  # every delivered event was recorded, typed, in order
    changed = next(e for e in recorded if isinstance(e, ParamChanged))
    assert (changed.name, changed.value) == ("A_GAIN", 3.5)
    refused = next(e for e in recorded if isinstance(e, ParamRefused))
    assert (refused.name, refused.requested, refused.value, refused.timed_out) == ("B_LIMIT", 500.0, 10.0, False)
    manual = next(e for e in recorded if isinstance(e, ManualCommand))
    assert manual.accepted and manual.command == 31011 and manual.params == (0.6, 0.4, 2.0, 0.0, 0.0, 0.0, 0.0)
    fs = next(e for e in recorded if isinstance(e, FailsafeChanged))
    assert fs.active and fs.causes == ("setpoint_timeout",)
    assert not any(isinstance(e, LinkLost) for e in recorded)  # closing the session is quiet
