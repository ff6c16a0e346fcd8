"""The link client, parameter cache and commands against a scripted vehicle on a real UDP socket.

`FakeVehicle` is a small MAVLink peer (a thread, a socket on 127.0.0.1, pymavlink's codec)
that can drop parameter indexes, swallow command acks and refuse values, so the
protocol's retries and refusals can be tested without the SITL.
"""

from __future__ import annotations

import hashlib
import socket
import threading
import time
from concurrent.futures import Future

import pytest
from pymavlink.dialects.v20 import common as mav

from gcs.link import LinkClient, LinkConfigError, load_signing_key, validate_connection_string
from gcs.params_cache import decode_param_value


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

    def start(self) -> "FakeVehicle":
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
                self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_GENERIC,
                                                        128 if self.armed else 0, 0, 3, 3))
            try:
                data, addr = self.sock.recvfrom(4096)
            except (socket.timeout, OSError):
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
            if name not in self.params:
                self.send(mav.MAVLink_statustext_message(4, f"PARAM_SET refused: unknown parameter {name!r}".encode()[:50]))
                return
            lo, hi = self.limits.get(name, (-1e9, 1e9))
            if not lo <= m.param_value <= hi:
                self.send(self._param_value(name))
                self.send(mav.MAVLink_statustext_message(4, f"{name}: {m.param_value:g} is out of range".encode()))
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
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture
def vehicle():
    v = FakeVehicle().start()
    yield v
    v.stop()


def test_finds_vehicle_and_records_every_frame(vehicle):
    rec = ListRecorder()
    events = []
    with LinkClient(vehicle.connection, recorder=rec) as link:
        link.add_listener(events.append)
        assert link.wait_vehicle(3.0)
        assert link.target() == (1, 1)
        link.send_timesync()
        assert _wait(lambda: link.health().rtt_last_ms is not None)
        h = link.health()
        assert h.connected and not h.link_lost
        assert 0 < h.rtt_last_ms < 100
        assert h.rx_lost == 0
    dirs = {d for d, _, _ in rec.frames}
    assert dirs == {"rx", "tx"}
    assert all(t is not None and t > 1.6e18 for _, _, t in rec.frames)
    assert any(m.get_type() == "HEARTBEAT" for d, m, _ in rec.frames if d == "tx")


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
        assert "out of range" in bad.reason
        unknown = link.params.set("NOPE", 1.0).result(5.0)
        assert not unknown.accepted and "unknown parameter" in unknown.reason
        assert link.params.read("D_X").result(5.0) == 0.25


def test_command_retried_until_acknowledged(vehicle):
    vehicle.drop_acks = 2
    with LinkClient(vehicle.connection) as link:
        assert link.wait_vehicle(3.0)
        res = link.arm(True, timeout_s=0.1, retries=3).result(5.0)
    assert res.accepted and res.attempts == 3
    confirmations = [m.confirmation for m in vehicle.commands]
    assert confirmations == [0, 1, 2]


def test_command_gives_up_after_retries(vehicle):
    vehicle.drop_acks = 10
    with LinkClient(vehicle.connection) as link:
        assert link.wait_vehicle(3.0)
        res = link.command(31010, (0.1, 0.0, 0.1, 10.0), timeout_s=0.05, retries=2).result(5.0)
    assert res.timed_out and not res.accepted and res.attempts == 3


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
        t_stop = time.monotonic()
        assert _wait(lambda: any(e.kind == "link_lost" for e in events), 3.0)
        assert time.monotonic() - t_stop < 0.3 + 0.25
        assert link.health().link_lost
        with FakeVehicle(port=port):
            assert _wait(lambda: any(e.kind == "link_regained" for e in events), 5.0)
            assert link.health().connected
    finally:
        link.close()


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
    with pytest.raises(LinkConfigError):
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
