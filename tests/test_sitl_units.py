"""The SITL's pure pieces without sockets: telemetry packing, clocks, failsafe, loop statistics,
the endpoint's parser and signature checks, and the link handler fed messages directly."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from protocol import telemetry as tm
from protocol.link import DEBUG_VECT_NAMES, TELEMETRY_PERIOD_NS
from protocol.mapping import euler_to_quat, quat_to_euler
from protocol.params import PARAM_SPECS, ParamStore
from protocol.signing import signing_key_from_bytes
from runtime.realtime import DeadlineScheduler, WallTimer
from sitl.link.endpoint import Received, SignatureChecker, UdpEndpoint, parse_host_port
from sitl.link.handler import LinkHandler
from sitl.runners.loopstats import LoopStats
from sitl.vehicle.clock import lockstep_ticks
from sitl.vehicle.failsafe import Failsafe, FailsafeEvent
from sitl.vehicle.tick import Vehicle

GCS = ("127.0.0.1", 40000)


def _roundtrip(msg, sender=None):
    tx = sender or mav.MAVLink(None, 1, 1)
    rx = mav.MAVLink(None, 0, 0)
    return rx.parse_buffer(msg.pack(tx))[0]


# --- protocol/telemetry -----------------------------------------------------------------------


def test_bundle_packs_every_contract_message_from_a_tick():
    v = Vehicle()
    v.set_reference((0.1, -0.05, 0.2))
    v.arm()
    rec = None
    for _ in range(10):
        rec = v.tick()
    msgs = [_roundtrip(m) for m in tm.telemetry_bundle(rec, 0.291)]
    types = [m.get_type() for m in msgs]
    assert types.count("ATTITUDE") == 1 and types.count("ATTITUDE_TARGET") == 1
    assert types.count("ACTUATOR_OUTPUT_STATUS") == 1
    assert [m.name for m in msgs if m.get_type() == "DEBUG_VECT"] == list(DEBUG_VECT_NAMES)
    att = msgs[types.index("ATTITUDE")]
    assert att.time_boot_ms == rec.t_ns // 1_000_000
    assert att.roll == pytest.approx(rec.eta[0], abs=1e-6)
    tgt = msgs[types.index("ATTITUDE_TARGET")]
    assert quat_to_euler(*tgt.q) == pytest.approx(rec.control.eta_r1, abs=1e-6)
    assert tgt.body_roll_rate == pytest.approx(rec.control.sigma_r[0], abs=1e-6)
    assert tgt.thrust == pytest.approx(0.291, abs=1e-7)
    aos = msgs[types.index("ACTUATOR_OUTPUT_STATUS")]
    assert aos.active == 4 and aos.actuator[:4] == pytest.approx(rec.omega_rad_s, rel=1e-6)
    dist = [m for m in msgs if m.get_type() == "DEBUG_VECT" and m.name == "DIST"][0]
    assert (dist.x, dist.y, dist.z) == pytest.approx(rec.dist_torque_Nm, abs=1e-7)


def test_heartbeat_statustext_and_param_value_encodings():
    hb = _roundtrip(tm.heartbeat(True))
    assert hb.type == mav.MAV_TYPE_QUADROTOR and hb.autopilot == mav.MAV_AUTOPILOT_GENERIC and tm.is_armed(hb)
    assert not tm.is_armed(_roundtrip(tm.heartbeat(False)))
    long_text = "PARAM_SET refused: RD_K2: 1e+06 is out of range; valid range (0, 500] 1/s"
    parts = [_roundtrip(m) for m in tm.statustext(mav.MAV_SEVERITY_WARNING, long_text, 3)]
    assert len(parts) == 2 and all(p.id == 3 for p in parts)
    assert tm.join_statustext(parts) == long_text
    assert len(tm.statustext(6, "short")) == 1
    pv = _roundtrip(tm.param_value("CTRL_TYPE", 2.0))
    assert pv.param_type == mav.MAV_PARAM_TYPE_INT32 and tm.param_from_wire(pv.param_value, pv.param_type) == 2.0
    assert pv.param_value != 2.0  # bytewise, PX4 style (AUTOPILOT_VERSION: PARAM_ENCODE_BYTEWISE)
    assert pv.param_count == len(PARAM_SPECS) and pv.param_index == 0
    assert _roundtrip(tm.param_value("RD_K1", 3.0)).param_type == mav.MAV_PARAM_TYPE_REAL32


def test_link_float_decoding():
    # a parameter set over the link reads back as the decimal the sender typed
    assert tm.decimal_from_float32(float(np.float32(0.1))) == 0.1
    assert math.isnan(tm.decimal_from_float32(float("nan")))
    # thrust: exactly what the float32 field carries, times the maximum (no rounding to mirror anything)
    f32 = float(np.float32(8.91 / 30.6128))
    assert tm.thrust_from_link(f32, 30.6128) == f32 * 30.6128
    assert tm.thrust_from_link(f32, 30.6128) == pytest.approx(8.91, abs=1e-5)


# --- clocks -----------------------------------------------------------------------------------


class FakeClock:
    def __init__(self) -> None:
        self.t = 0
        self.sleeps: list[float] = []

    def now(self) -> int:
        self.t += 1000  # each read costs 1 us
        return self.t

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += int(s * 1e9) + 30_000  # wakes 30 us late


def test_deadline_scheduler_keeps_the_grid_and_runs_missed_ticks_back_to_back():
    c = FakeClock()
    s = DeadlineScheduler(1_000_000, spin_ns=200_000, now_ns=c.now, sleep=c.sleep)
    t0 = s.start(10_000_000)
    d0, start0 = s.wait()
    assert d0 == t0 and start0 >= t0 and start0 - t0 < 10_000
    c.t += 3_500_000  # a 3.5 ms stall
    starts = [s.wait() for _ in range(5)]
    assert [d for d, _ in starts] == [t0 + k * 1_000_000 for k in range(1, 6)]
    late = [st - d for d, st in starts]
    assert late[0] > 2_000_000 and late[1] > 1_000_000  # caught up back to back, not skipped
    assert late[-1] < 10_000
    assert s.skipped_ticks == 0


def test_deadline_scheduler_reanchors_after_a_long_stall_and_counts_it():
    c = FakeClock()
    s = DeadlineScheduler(1_000_000, max_catch_up_ns=50_000_000, now_ns=c.now, sleep=c.sleep)
    s.start(0)
    s.wait()
    c.t += 200_000_000
    s.wait()
    assert s.skipped_ticks >= 190 and s.resyncs == 1


def test_lockstep_ticks_rule():
    assert lockstep_ticks(0, 5, 1_000_000, 1_000_000_000) == 5
    assert lockstep_ticks(5_000_000, 5, 1_000_000, 1_000_000_000) == 0  # present
    assert lockstep_ticks(9_000_000, 5, 1_000_000, 1_000_000_000) == 0  # past
    assert lockstep_ticks(0, 5000, 1_000_000, 1_000_000_000) == 1000  # at most 1 s


def test_wall_timer_fires_once_per_period_without_bursts():
    t = WallTimer(1000, 0)
    assert t.due(0) and not t.due(999) and t.due(1000)
    assert t.due(10_000) and not t.due(10_500)


# --- failsafe ---------------------------------------------------------------------------------


def test_setpoint_failsafe_fires_once_at_the_timeout_and_resumes():
    f = Failsafe()
    assert not f.setpoint_fresh(0, 0.5)
    f.on_setpoint(1_000_000_000)
    assert f.setpoint_fresh(1_499_000_000, 0.5) and not f.setpoint_fresh(1_500_000_000, 0.5)
    assert f.check_setpoint(1_499_000_000, 0.5, armed=True) is None
    assert f.check_setpoint(1_500_000_000, 0.5, armed=True) is FailsafeEvent.SETPOINT_LOST
    assert f.check_setpoint(1_600_000_000, 0.5, armed=True) is None
    assert f.on_setpoint(1_700_000_000) is FailsafeEvent.SETPOINT_RESUMED


def test_heartbeat_failsafe_counts_from_arming_without_heartbeats():
    f = Failsafe()
    f.on_arm(0)
    assert f.check_heartbeat(4_900_000_000, 5.0, armed=True) is None
    assert f.check_heartbeat(5_000_000_000, 5.0, armed=True) is FailsafeEvent.HEARTBEAT_LOST
    f.on_heartbeat(6_000_000_000)
    assert f.check_heartbeat(10_000_000_000, 5.0, armed=True) is None
    assert f.check_heartbeat(11_000_000_000, 5.0, armed=False) is None
    assert f.check_heartbeat(11_000_000_000, 5.0, armed=True) is FailsafeEvent.HEARTBEAT_LOST


# --- loop statistics --------------------------------------------------------------------------


def test_loop_stats_percentiles_late_ticks_and_mean_period():
    st = LoopStats(1_000_000, window_ticks=100, wall_ns=lambda: 0, cpu_ns=lambda: 0, thread_cpu_ns=lambda: 0)
    for k in range(1000):
        deadline = k * 1_000_000
        start = deadline + (2_000_000 if k == 500 else 5_000)
        st.record(deadline, start, start + 20_000)
        if st.window_ready:
            st.take_window(deadline)
    s = st.summary()
    assert s.ticks == 1000 and s.late_ticks == 1 and s.long_periods == 1
    assert s.mean_period_ms == pytest.approx(1.0)
    assert s.period_err_max_us == pytest.approx(2000.0 - 5.0, abs=0.2)
    assert s.period_err_p50_us == 0.0
    assert s.tick_cost_p50_us == pytest.approx(20.0, abs=0.2)


# --- endpoint ---------------------------------------------------------------------------------


@pytest.fixture
def endpoint():
    ep = UdpEndpoint("127.0.0.1", 0)
    yield ep
    ep.close()


def _frame(msg, sysid=255, compid=190):
    return msg.pack(mav.MAVLink(None, sysid, compid))


def test_parser_counts_bad_crc_truncated_and_garbage(endpoint):
    good = _frame(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    assert len(endpoint.parse(good, GCS)) == 1
    bad_crc = bytearray(good)
    bad_crc[12] ^= 0xFF
    assert endpoint.parse(bytes(bad_crc), GCS) == []
    assert endpoint.counters.bad_frames == 1
    assert endpoint.parse(good[:7], GCS) == []
    assert endpoint.counters.truncated == 1
    assert endpoint.parse(b"\x00\x01\x02hello", GCS) == []
    assert endpoint.counters.bad_frames == 2
    # a truncated frame does not swallow the next datagram
    assert len(endpoint.parse(good, GCS)) == 1
    assert endpoint.peers == {GCS: endpoint.peers[GCS]}


def test_signing_key_file_rules_and_checker():
    raw = bytes(range(32))
    assert signing_key_from_bytes(raw) == raw
    assert signing_key_from_bytes(b"secret phrase\n") == hashlib.sha256(b"secret phrase").digest()
    key = hashlib.sha256(b"k").digest()
    tx = mav.MAVLink(None, 255, 190)
    tx.signing.secret_key = key
    tx.signing.sign_outgoing = True
    tx.signing.timestamp = 1000
    frame = mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(tx)
    chk = SignatureChecker(key)
    assert chk.check(frame, 255, 190, 1000)[0] == SignatureChecker.OK
    assert chk.check(frame, 255, 190, 1000)[0] == SignatureChecker.REPLAY
    assert SignatureChecker(hashlib.sha256(b"other").digest()).check(frame, 255, 190, 1000)[0] == SignatureChecker.BAD


def test_parse_host_port():
    assert parse_host_port("127.0.0.1:0") == ("127.0.0.1", 0)
    for bad in ("localhost", "127.0.0.1:x", "h:70000"):
        with pytest.raises(ValueError):
            parse_host_port(bad)


# --- link handler without sockets ---------------------------------------------------------------


def _rx(msg, sysid=255, compid=190):
    m = mav.MAVLink(None, 0, 0).parse_buffer(msg.pack(mav.MAVLink(None, sysid, compid)))[0]
    return Received(m, GCS, False)


def _sp(t_ms, q=None, thrust=0.291, euler=(0.0, 0.0, 0.0)):
    q = list(euler_to_quat(*euler)) if q is None else q
    return _rx(mav.MAVLink_set_attitude_target_message(t_ms, 1, 1, 7, q, 0, 0, 0, thrust))


def _sent(h, mtype):
    return [m for m, _ in list(h.outbox.urgent) + list(h.outbox.bulk) if m.get_type() == mtype]


def test_handler_refuses_bad_setpoints_and_holds_the_reference():
    h = LinkHandler(Vehicle())
    h.handle(_sp(0, euler=(0.1, 0.0, 0.0)))
    assert h.vehicle.eta_ref == pytest.approx((0.1, 0.0, 0.0), abs=1e-6)
    for bad in (_sp(5, q=[float("nan"), 0, 0, 0]), _sp(5, q=[0, 0, 0, 0]), _sp(5, q=[2, 0, 0, 0]),
                _sp(5, q=[float("inf"), 0, 0, 0]), _sp(5, thrust=1.5), _sp(5, thrust=-0.1),
                _sp(5, thrust=float("nan"))):
        h.handle(bad)
    assert h.counters.setpoints_refused == 7 and h.counters.rejected == 7
    assert h.vehicle.eta_ref == pytest.approx((0.1, 0.0, 0.0), abs=1e-6)
    assert _sent(h, "STATUSTEXT")


def test_handler_lockstep_advances_then_applies_then_acknowledges():
    h = LinkHandler(Vehicle(), lockstep=True)
    h.handle(_sp(0))
    assert h.vehicle.t_ns == 0 and _sent(h, "SYSTEM_TIME")[-1].time_boot_ms == 0
    h.handle(_sp(20, euler=(0.2, 0, 0)))
    assert h.vehicle.t_ns == 20_000_000 and h.vehicle.eta_ref[0] == pytest.approx(0.2, abs=1e-6)
    assert _sent(h, "SYSTEM_TIME")[-1].time_boot_ms == 20
    h.handle(_sp(10))  # from the past: acknowledged, the clock stays
    assert h.vehicle.t_ns == 20_000_000 and _sent(h, "SYSTEM_TIME")[-1].time_boot_ms == 20
    h.handle(_sp(25, q=[0, 0, 0, 0]))  # refused: still advances, previous reference holds
    assert h.vehicle.t_ns == 25_000_000 and _sent(h, "SYSTEM_TIME")[-1].time_boot_ms == 25
    assert h.counters.setpoints_refused == 1
    h.handle(_sp(5000))  # at most 1 s at a time
    assert h.vehicle.t_ns == 1_025_000_000
    atts = _sent(h, "ATTITUDE")
    assert [a.time_boot_ms for a in atts] == list(range(0, 1025, TELEMETRY_PERIOD_NS // 1_000_000))


def test_handler_param_set_echo_and_refusals():
    h = LinkHandler(Vehicle())
    h.handle(_rx(mav.MAVLink_param_set_message(1, 1, b"RD_K2", 4.0, 9)))
    assert _sent(h, "PARAM_VALUE")[-1].param_value == 4.0 and h.vehicle.params["RD_K2"] == 4.0
    h.handle(_rx(mav.MAVLink_param_set_message(1, 1, b"RD_K2", 1e6, 9)))
    assert _sent(h, "PARAM_VALUE")[-1].param_value == 4.0
    h.handle(_rx(mav.MAVLink_param_set_message(1, 1, b"RD_K2", float("nan"), 9)))
    h.handle(_rx(mav.MAVLink_param_set_message(1, 1, b"NO_SUCH", 1.0, 9)))
    assert h.counters.params_refused == 2 and h.counters.params_unknown == 1
    # a preset broadcasts every gain it changed
    n = len(_sent(h, "PARAM_VALUE"))
    h.handle(_rx(mav.MAVLink_param_set_message(1, 1, b"CTRL_PRESET", 1.0, 6)))
    changed = {m.param_id for m in _sent(h, "PARAM_VALUE")[n:]}
    assert {"CTRL_PRESET", "MC_ROLL_P", "CDRC_K2"} <= changed


def test_handler_commands():
    h = LinkHandler(Vehicle())
    def cmd(c, *p):
        return _rx(mav.MAVLink_command_long_message(1, 1, c, 0, *(list(p) + [0.0] * (7 - len(p)))))
    h.handle(cmd(176, 1, 6))  # DO_SET_MODE OFFBOARD without a setpoint stream (docs/link.md, "Flight modes")
    assert _sent(h, "COMMAND_ACK")[-1].result == mav.MAV_RESULT_DENIED and not h.vehicle.armed
    assert h.counters.rejected == 0  # a state refusal is not a bad frame
    h.handle(_sp(0))
    h.handle(cmd(176, 1, 6))
    h.handle(cmd(400, 1))
    assert _sent(h, "COMMAND_ACK")[-1].result == mav.MAV_RESULT_ACCEPTED and h.vehicle.armed
    h.handle(cmd(31010, 0.1, 0, 0.1, 10))
    assert len(h.vehicle.airframe.disturbances) == 1
    h.handle(cmd(31010))  # every param zero: clears all loads
    assert len(h.vehicle.airframe.disturbances) == 0
    h.handle(cmd(31010, float("nan")))
    h.handle(cmd(12345))
    acks = [a.result for a in _sent(h, "COMMAND_ACK")[-3:]]
    assert acks == [mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED, mav.MAV_RESULT_UNSUPPORTED]
    assert h.counters.rejected == 2
    h.handle(cmd(512, 148))
    assert _sent(h, "AUTOPILOT_VERSION")
    h.handle(cmd(400, 0))
    assert not h.vehicle.armed


def test_handler_setpoint_failsafe_levels_the_reference_on_vehicle_time():
    p = ParamStore()
    h = LinkHandler(Vehicle(p))
    h.handle(_sp(0, euler=(0.1, 0.05, 0.2)))
    h.handle(_rx(mav.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)))  # OFFBOARD
    h.handle(_rx(mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
    recs = [h.tick() for _ in range(501)]
    assert recs[499].eta_ref[0] == pytest.approx(0.1, abs=1e-6)  # tick at 499 ms: the setpoint holds
    assert recs[500].t_ns == 500_000_000  # the tick 0.5 s after the last setpoint flies level, yaw held
    assert recs[500].eta_ref == pytest.approx((0.0, 0.0, 0.2), abs=1e-6)
    assert any("failsafe" in m.text for m in _sent(h, "STATUSTEXT"))


def test_a_live_gain_change_reaches_the_law_and_keeps_its_states():
    """Vehicle.set_param of a gain row (protocol.params.is_gain_param) hands the law every value
    through its set_params: new gains from the next tick, no reset of the law's states."""
    v = Vehicle(ParamStore({"CTRL_TYPE": 2}))
    v.set_reference((0.1, 0.0, 0.0))
    v.arm()
    for _ in range(50):
        v.tick()
    law = v.controller
    states_before = (law.td.eta_r1, law.td.eta_r2, law.td.xi)
    assert v.set_param("RD_K1", 7.5) == 7.5
    assert v.controller is law and law.gains.k1 == 7.5  # the same law, new gains
    assert (law.td.eta_r1, law.td.eta_r2, law.td.xi) == states_before  # its states kept
    v.set_param("TD_H", 0.004)
    assert law.gains.td.h == 0.004
    v.set_param("SIM_MASS", v.params["SIM_MASS"] * 1.1)  # not a gain: the law is left alone
    assert law.gains.k1 == 7.5 and v.ctrl_name == "rdcdrc"
