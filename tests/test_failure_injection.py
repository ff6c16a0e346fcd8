"""Failure injection over real UDP (docs/failures.md): MAV_CMD_INJECT_FAILURE (420) and its
COMMAND_ACKs, the STATUSTEXTs, a motor's failure in ACTUATOR_OUTPUT_STATUS and in the physics,
the gyro's failures in the onboard log (measured vs true rates), /fc/events, and the scenario
events `failure` and `link` flown by a lockstep ground station and by the offline runner."""

from __future__ import annotations

import math
import time
from importlib import resources

import numpy as np
import orjson
import pytest
from mavclient import MavClient, SitlProcess
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as mav

from protocol import telemetry as tm
from protocol.mapping import nominal_thrust_norm
from protocol.params import ParamStore
from protocol.scenario import CommandAction, ParamAction, event_tick, load_scenario, parse_scenario, tick_time_s
from sitl.onboard.log import TOPIC_EVENTS
from sitl.runners.offline import run_offline
from sitl.vehicle import compiled as compiled_tick
from sitl.vehicle.failures import FaultState, GyroMode, decide

INJECT = mav.MAV_CMD_INJECT_FAILURE
MOTOR = mav.FAILURE_UNIT_SYSTEM_MOTOR
GYRO = mav.FAILURE_UNIT_SENSOR_GYRO
THRUST = nominal_thrust_norm(ParamStore().as_dict())
GYRO_NOISE = ParamStore()["SIM_GYRO_NOISE"]


def start(tmp_path, *args: str) -> SitlProcess:
    return SitlProcess("--listen", "127.0.0.1:0", "--lockstep", "--log-dir", str(tmp_path / "logs"), *args,
                       stderr_path=tmp_path / "sitl.err")


def fly(c: MavClient, text: str, window: int = 20) -> None:
    """Fly a scenario in lockstep as the ground station does, each event's actions (COMMAND_LONG,
    PARAM_SET) after the setpoint of its tick; armed at vehicle time 0."""
    scen = parse_scenario(text)
    c.heartbeat()
    c.setpoint(0, scen.reference_rad(0.0), THRUST)
    c.wait_ack_ms(0)
    assert c.offboard() == mav.MAV_RESULT_ACCEPTED
    assert c.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    events = sorted(scen.events, key=event_tick)
    ei = 0
    held = scen.reference_rad(0.0)
    last_hb = time.monotonic()
    for tick in range(1, scen.n_ticks + 1):
        due = ei < len(events) and event_tick(events[ei]) <= tick
        if tick % 5 and not due:
            continue
        if tick % 5 == 0:
            held = scen.reference_rad(tick_time_s(tick))
        c.setpoint(tick, held, THRUST)
        while ei < len(events) and event_tick(events[ei]) <= tick:
            for a in events[ei].actions():
                if isinstance(a, CommandAction):
                    c.command(a.command, *a.params)
                elif isinstance(a, ParamAction):
                    c.param_set(a.name, a.value, mav.MAV_PARAM_TYPE_INT32 if a.name == "SYS_FAILURE_EN"
                                else mav.MAV_PARAM_TYPE_REAL32)
            ei += 1
            c.wait_ack_ms(tick)  # the vehicle acted on them before the next tick
        if tick % (5 * window) == 0:
            c.wait_ack_ms(tick - 5 * window)
        if time.monotonic() - last_hb > 0.5:
            c.heartbeat()
            last_hb = time.monotonic()
    c.wait_ack_ms(scen.n_ticks)
    assert c.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED


def read_log(path) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages():
            out.setdefault(ch.topic, []).append(orjson.loads(msg.data))
    return out


def the_log(tmp_path) -> dict[str, list[dict]]:
    (log,) = (tmp_path / "logs").glob("sitl-*.mcap")
    return read_log(log)


# --- the decision, pure ---------------------------------------------------------------------


def test_the_decision_follows_px4():
    assert decide([MOTOR, mav.FAILURE_TYPE_WRONG, 1], enabled=False).result == mav.MAV_RESULT_DENIED
    d = decide([MOTOR, mav.FAILURE_TYPE_WRONG, 1, 0, 0, 0, 0], enabled=True)
    assert d.accepted and d.text == "failure injected: motor 1 WRONG (half thrust)"
    assert decide([MOTOR, mav.FAILURE_TYPE_OFF, 0], True).text == "failure injected: motors 1-4 OFF (no thrust)"
    assert decide([MOTOR, mav.FAILURE_TYPE_OK, 3], True).text == "failure cleared: motor 3"
    assert decide([GYRO, mav.FAILURE_TYPE_OK, 0], True).text == "failure cleared: gyro"
    assert decide([GYRO, mav.FAILURE_TYPE_DELAYED, 1], True).text == "failure injected: gyro DELAYED (20 ms late)"
    assert decide([mav.FAILURE_UNIT_SENSOR_BARO, 0, 0], True).result == mav.MAV_RESULT_UNSUPPORTED
    assert decide([MOTOR, mav.FAILURE_TYPE_STUCK, 1], True).result == mav.MAV_RESULT_UNSUPPORTED
    assert decide([GYRO, mav.FAILURE_TYPE_WRONG, 1], True).result == mav.MAV_RESULT_UNSUPPORTED
    assert decide([MOTOR, mav.FAILURE_TYPE_OFF, 5], True).result == -1  # no motor 5: invalid -> DENIED
    assert decide([MOTOR, 1.5, 1], True).result == -1
    s = FaultState().apply(d.request)  # type: ignore[arg-type]
    assert s.motor_scale == (0.5, 1.0, 1.0, 1.0) and s.gyro is GyroMode.OK
    s = s.apply(decide([MOTOR, mav.FAILURE_TYPE_OFF, 0], True).request)  # type: ignore[arg-type]
    assert s.motor_scale == (0.0, 0.0, 0.0, 0.0)
    s = s.apply(decide([MOTOR, mav.FAILURE_TYPE_OK, 0], True).request)  # type: ignore[arg-type]
    assert not s.any


# --- COMMAND_LONG 420 over UDP -------------------------------------------------------------------


def test_command_long_420_acks_denied_accepted_unsupported(tmp_path):
    with start(tmp_path) as s, MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        since = c.mark()
        assert c.command_ack(INJECT, MOTOR, mav.FAILURE_TYPE_WRONG, 1) == mav.MAV_RESULT_DENIED  # SYS_FAILURE_EN = 0
        assert "failure injection refused: SYS_FAILURE_EN is 0" in c.wait_statustext("SYS_FAILURE_EN", since=since)
        c.param_set("SYS_FAILURE_EN", 1, mav.MAV_PARAM_TYPE_INT32)
        c.wait_for("PARAM_VALUE", lambda m: m.param_id == "SYS_FAILURE_EN"  # an integer: bytewise
                   and tm.param_from_wire(m.param_value, m.param_type) == 1.0)
        since = c.mark()
        assert c.command_ack(INJECT, MOTOR, mav.FAILURE_TYPE_WRONG, 1) == mav.MAV_RESULT_ACCEPTED
        assert c.wait_statustext("failure injected", since=since) == "failure injected: motor 1 WRONG (half thrust)"
        assert c.command_ack(INJECT, mav.FAILURE_UNIT_SENSOR_BARO, mav.FAILURE_TYPE_OFF, 0) == \
            mav.MAV_RESULT_UNSUPPORTED
        assert c.command_ack(INJECT, MOTOR, mav.FAILURE_TYPE_GARBAGE, 1) == mav.MAV_RESULT_UNSUPPORTED
        assert c.command_ack(INJECT, GYRO, mav.FAILURE_TYPE_SLOW, 0) == mav.MAV_RESULT_UNSUPPORTED
        assert c.command_ack(INJECT, MOTOR, mav.FAILURE_TYPE_OFF, 5) == mav.MAV_RESULT_DENIED  # no motor 5
        # NaN in the params 420 does not read is MAVLink's "unused" (MAVSDK sends it); in one it reads, refused
        nan = float("nan")
        assert c.command_ack(INJECT, MOTOR, mav.FAILURE_TYPE_WRONG, 2, nan, nan, nan, nan) == mav.MAV_RESULT_ACCEPTED
        assert c.command_ack(INJECT, MOTOR, mav.FAILURE_TYPE_WRONG, nan) == mav.MAV_RESULT_DENIED
        # COMMAND_INT 420 means the same (params 1-3); another COMMAND_INT stays unsupported
        mark = c.mark()
        c.send(mav.MAVLink_command_int_message(1, 1, 0, INJECT, 0, 0, MOTOR, mav.FAILURE_TYPE_OFF, 4, 0, 0, 0, 0))
        assert c.wait_for("COMMAND_ACK", lambda m: m.command == INJECT, since=mark).result == mav.MAV_RESULT_ACCEPTED
        assert c.wait_statustext("motor 4", since=mark) == "failure injected: motor 4 OFF (no thrust)"
        mark = c.mark()
        c.send(mav.MAVLink_command_int_message(1, 1, 0, mav.MAV_CMD_DO_REPOSITION, 0, 0, 0, 0, 0, 0, 0, 0, 0))
        assert c.wait_for("COMMAND_ACK", lambda m: m.command == mav.MAV_CMD_DO_REPOSITION,
                          since=mark).result == mav.MAV_RESULT_UNSUPPORTED
        since = c.mark()
        assert c.command_ack(INJECT, GYRO, mav.FAILURE_TYPE_STUCK, 0) == mav.MAV_RESULT_ACCEPTED
        assert c.command_ack(INJECT, GYRO, mav.FAILURE_TYPE_OK, 0) == mav.MAV_RESULT_ACCEPTED
        assert c.command_ack(INJECT, MOTOR, mav.FAILURE_TYPE_OK, 0) == mav.MAV_RESULT_ACCEPTED
        c.barrier()
        texts = [t for t in c.statustexts(since) if t.startswith("failure")]
        assert texts == ["failure injected: gyro STUCK (last value held)", "failure cleared: gyro",
                         "failure cleared: motors 1-4"]
        # the unsupported and refused ones say why
        assert any("SENSOR_BARO (3) is not supported" in t for t in c.statustexts())
        assert any("no motor 5" in t for t in c.statustexts())
    assert s.proc.returncode == 0, s.stderr()


# --- a motor's failure: telemetry, physics, the onboard log ------------------------------------


MOTOR_FLIGHT = """
name = "motor"
duration_s = 8.0
[[event]]
at_s = 2.0
kind = "failure"
unit = "motor"
type = "wrong"
instance = 1
[[event]]
at_s = 5.0
kind = "failure"
unit = "motor"
type = "ok"
instance = 1
[[event]]
at_s = 6.0
kind = "failure"
unit = "motor"
type = "off"
instance = 2
"""


def test_a_motor_failure_shows_in_telemetry_physics_and_the_onboard_log(tmp_path):
    with start(tmp_path) as s, MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        since = c.mark()
        fly(c, MOTOR_FLIGHT)
        aos = c.collect(since, mtype="ACTUATOR_OUTPUT_STATUS")
        texts = [t for t in c.statustexts(since) if t.startswith("failure")]
    assert s.proc.returncode == 0, s.stderr()
    assert texts == ["failure injected: motor 1 WRONG (half thrust)", "failure cleared: motor 1",
                     "failure injected: motor 2 OFF (no thrust)"]
    # ACTUATOR_OUTPUT_STATUS: motor 2 OFF reports no output (its effective speed), the others fly on
    late = [m for m in aos if 6_100_000 <= m.time_usec <= 8_000_000]
    assert late and all(m.actuator[1] == 0.0 for m in late)
    assert all(min(m.actuator[0], m.actuator[2], m.actuator[3]) > 100.0 for m in late)
    before = [m for m in aos if 1_000_000 <= m.time_usec < 2_000_000]
    assert all(m.actuator[1] > 100.0 for m in before)

    log = the_log(tmp_path)
    events = log[TOPIC_EVENTS]
    assert [(e["t_ns"], e["text"], e["motor_thrust_scale"]) for e in events] == [
        (2_000_000_000, "failure injected: motor 1 WRONG (half thrust)", [0.5, 1.0, 1.0, 1.0]),
        (5_000_000_000, "failure cleared: motor 1", [1.0, 1.0, 1.0, 1.0]),
        (6_000_000_000, "failure injected: motor 2 OFF (no thrust)", [1.0, 0.0, 1.0, 1.0])]
    truth = {r["t_ns"] // 1_000_000: r for r in log["/fc/truth"]}
    ctrl = {r["t_ns"] // 1_000_000: r for r in log["/fc/control"]}
    # the reported speed of motor 1 drops by sqrt(0.5) at the first failed tick (the real speed is continuous)
    w_before, w_after = truth[1999]["omega_rad_s"][0], truth[2000]["omega_rad_s"][0]
    assert w_after / w_before == pytest.approx(math.sqrt(0.5), rel=0.01)
    # physics: the front motor's lost thrust pitches the nose down; the law compensates
    pitch = np.array([truth[k]["eta"][1] for k in range(1000, 5000)])
    quiet = np.abs(pitch[:1000]).max()  # 1-2 s, no failure
    hit = np.abs(pitch[1000:2000]).max()  # 2-3 s
    settled = np.abs(pitch[2500:3000]).max()  # 4.5-5 s
    assert math.degrees(hit) > 1.0 and hit > 10 * quiet
    assert settled < hit / 3
    # the law's disturbance estimate (f_v + f_c, pitch) moves by what the balance needs, by hand: the
    # mixer believes thrusts T1..T4 with T1 + T2 + T3 + T4 = 4 T0 (T0 = hover thrust / 4); motor 1
    # gives 0.5 T1 (thrust and drag). Level: pitch 0.5 T1 = T3, roll T2 = T4 = T, yaw (drag ~ thrust)
    # 0.5 T1 + T3 = 2 T, so T1 = 2 T, T3 = T and 5 T = 4 T0: T = 0.8 T0. The torque the law believes
    # it commands on pitch is L (T1 - T3) = 0.8 T0 L, i.e. u_D = 0.8 T0 L / Jyy (nominal).
    p = ParamStore()
    t0 = p["SIM_MASS"] * p["SIM_THRUST_ACC"] / 4.0
    expected = 0.8 * t0 * p["SIM_ARM_LEN"] / p["SIM_JYY"]
    fv = np.array([ctrl[k]["fv_hat"][1] + ctrl[k]["f_c"][1] for k in range(4000, 5000)]).mean()
    fv0 = np.array([ctrl[k]["fv_hat"][1] + ctrl[k]["f_c"][1] for k in range(1000, 2000)]).mean()
    assert abs(fv - fv0) == pytest.approx(expected, rel=0.05)


# --- the gyro's failures in the onboard log -------------------------------------------------------


GYRO_FLIGHT = """
name = "gyro"
duration_s = 11.0
[[setpoint]]
axis = "roll"
kind = "sine"
amplitude_deg = 5.0
freq_hz = 0.5
[[event]]
at_s = 2.0
kind = "failure"
unit = "gyro"
type = "garbage"
[[event]]
at_s = 4.0
kind = "failure"
unit = "gyro"
type = "stuck"
[[event]]
at_s = 4.5
kind = "failure"
unit = "gyro"
type = "ok"
[[event]]
at_s = 6.0
kind = "failure"
unit = "gyro"
type = "delayed"
instance = 1
[[event]]
at_s = 10.0
kind = "failure"
unit = "gyro"
type = "ok"
"""


def test_gyro_failures_in_the_measured_rates_vs_truth(tmp_path):
    with start(tmp_path) as s, MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        since = c.mark()
        fly(c, GYRO_FLIGHT)
        texts = [t for t in c.statustexts(since) if t.startswith("failure")]
    assert s.proc.returncode == 0, s.stderr()
    assert texts == ["failure injected: gyro GARBAGE (ten times the noise)",
                     "failure injected: gyro STUCK (last value held)", "failure cleared: gyro",
                     "failure injected: gyro DELAYED (20 ms late)", "failure cleared: gyro"]
    log = the_log(tmp_path)
    assert [e["gyro"] for e in log[TOPIC_EVENTS]] == ["GARBAGE", "STUCK", "OK", "DELAYED", "OK"]
    meas = np.array([r["sigma"] for r in log["/fc/control"]])[:11000]
    true = np.array([r["sigma"] for r in log["/fc/truth"]])[:11000]
    err = meas - true
    ok_std = err[500:2000].std(axis=0)
    garbage_std = err[2000:4000].std(axis=0)
    assert ok_std == pytest.approx([GYRO_NOISE] * 3, rel=0.08)  # 1500 samples: ~2 % standard error
    assert garbage_std == pytest.approx([10 * GYRO_NOISE] * 3, rel=0.08)
    # STUCK: the value of the last tick before it, held for every tick of it
    stuck = meas[4000:4500]
    assert np.all(stuck == meas[3999])
    assert np.abs(err[4600:6000]).std() < 2 * GYRO_NOISE  # back to normal
    # DELAYED: meas[k] = true[k - 20] + noise; the lag that fits best is 20 ticks
    k0, k1 = 6100, 9900
    sse = [float(((meas[k0:k1, 0] - true[k0 - lag:k1 - lag, 0]) ** 2).sum()) for lag in range(41)]
    assert int(np.argmin(sse)) == 20
    resid = meas[k0:k1] - true[k0 - 20:k1 - 20]
    assert resid.std(axis=0) == pytest.approx([GYRO_NOISE] * 3, rel=0.08)
    assert np.abs(meas[10100:11000] - true[10100:11000]).std() < 2 * GYRO_NOISE


# --- persistence, and the offline runner --------------------------------------------------------


def test_faults_persist_across_disarm_and_arm_until_ok(tmp_path):
    """As PX4: arming does not clear an injected failure; OK does."""
    with start(tmp_path, "--param", "SYS_FAILURE_EN=1") as s, MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        assert c.command_ack(INJECT, MOTOR, mav.FAILURE_TYPE_OFF, 3) == mav.MAV_RESULT_ACCEPTED
        since = c.mark()
        fly(c, 'name = "x"\nduration_s = 1.0\n')
        aos = [m for m in c.collect(since, mtype="ACTUATOR_OUTPUT_STATUS") if m.time_usec >= 200_000]
        assert aos and all(m.actuator[2] == 0.0 and m.actuator[0] > 100.0 for m in aos)
        assert c.command_ack(INJECT, MOTOR, mav.FAILURE_TYPE_OK, 0) == mav.MAV_RESULT_ACCEPTED
    assert s.proc.returncode == 0, s.stderr()


def test_the_motor_failure_scenario_over_udp_is_the_offline_flight(tmp_path):
    """The shipped scenario, flown in lockstep over UDP, gives the offline runner's ticks bit for bit
    (the event's PARAM_SET and COMMAND_LONG go out the same way in both)."""
    assert load_scenario("motor-failure").source == "motor-failure.toml"  # shipped with the package
    toml = (resources.files("protocol") / "scenarios" / "motor-failure.toml").read_text()
    short = toml.replace("duration_s = 60.0", "duration_s = 16.0").replace("duration_s = 10.0", "duration_s = 3.0")
    with start(tmp_path) as s, MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        fly(c, short)
    assert s.proc.returncode == 0, s.stderr()
    eta = np.array([r["eta"] for r in the_log(tmp_path)["/fc/control"]])[:16000]
    compiled_tick.warm_up()
    off = run_offline(parse_scenario(short), "rdcdrc", compiled=True)
    assert off.notes == ("failure injected: motor 1 WRONG (half thrust)",)
    assert np.array_equal(eta, off.eta_rad)
    # the failure did something: without it the pitch error stays far smaller
    no_fail = run_offline(parse_scenario(short.split("# motor 1 (front)")[0]), "rdcdrc", compiled=True)
    assert off.max_error_deg[1] > 1.5 * no_fail.max_error_deg[1]


def test_a_link_event_sets_the_link_parameters_offline():
    scen = parse_scenario('name = "l"\nduration_s = 2.0\n[[event]]\nat_s = 1.0\nkind = "link"\n'
                          'LINK_LOSS_PCT = 0\nLINK_SEED = 9\n')
    params = ParamStore()
    run = run_offline(scen, "rdcdrc", params)
    assert run.complete and not run.notes
    assert params["LINK_SEED"] == 9 and params["LINK_LOSS_PCT"] == 0  # the vehicle's table, set by PARAM_SET
