"""The setpoint streamer and the scenario player, driven by injected clocks (no sockets)."""

from __future__ import annotations

import math
import time
from concurrent.futures import Future

import pytest
from pymavlink.dialects.v20 import common as mav
from waits import wait_until

from gcs.commands import CommandResult
from gcs.engine.player import FlightInfo, FlightState, ScenarioPlayer, event_command, scenario_time_s
from gcs.engine.streamer import (
    FunctionSource,
    LockstepFault,
    LockstepStreamer,
    ManualSource,
    RealtimeStreamer,
    Setpoint,
    nominal_thrust_norm,
    setpoint_message,
)
from gcs.events import Armed, Disarmed, ScenarioEnded, ScenarioEventSent, ScenarioStarted
from protocol.link import CMD_SIM_GUST, CMD_SIM_LOAD, CMD_SIM_RESET, SETPOINT_TYPE_MASK
from protocol.mapping import quat_to_euler
from protocol.scenario import ClearEvent, GustEvent, LoadEvent, ResetEvent, load_scenario, parse_scenario


class FakeClock:
    """Monotonic ns; every read advances 1 us (so a spin ends), sleep advances by the request + late_ns."""

    def __init__(self, start_ns: int = 1_000_000_000, late_ns: int = 50_000) -> None:
        self.now = start_ns
        self.late_ns = late_ns
        self.extra_late: dict[int, int] = {}  # sleep call index -> extra ns
        self.sleeps = 0

    def clock(self) -> int:
        self.now += 1_000
        return self.now

    def sleep(self, s: float) -> None:
        self.now += int(s * 1e9) + self.late_ns + self.extra_late.get(self.sleeps, 0)
        self.sleeps += 1


def test_thrust_from_the_parameter_table():
    assert nominal_thrust_norm() == pytest.approx(0.291, abs=5e-4)
    assert nominal_thrust_norm({"SIM_MASS": 1.62}) == pytest.approx(2 * 0.29105, abs=1e-4)


def test_setpoint_message_fields():
    msg = setpoint_message(1234, Setpoint((0.1, -0.2, 0.3), 0.291), (1, 1))
    assert msg.time_boot_ms == 1234 and msg.type_mask == SETPOINT_TYPE_MASK
    assert msg.thrust == pytest.approx(0.291)
    r, p, y = quat_to_euler(*msg.q)
    assert (r, p, y) == pytest.approx((0.1, -0.2, 0.3), abs=1e-12)
    buf = msg.pack(mav.MAVLink(None, 255, 190))
    back = mav.MAVLink(None).decode(bytearray(buf))
    assert back.time_boot_ms == 1234


def test_realtime_deadlines_on_a_5ms_grid():
    fc = FakeClock()
    sent = []
    src = FunctionSource(lambda t: (t, 0.0, 0.0), 0.3, duration_s=0.995)
    s = RealtimeStreamer(lambda m: sent.append((fc.now, m)), src, boot_ns=fc.now - 3_300_000,
                         clock_ns=fc.clock, sleep_s=fc.sleep)
    s.run()
    stamps = [m.time_boot_ms for _, m in sent]
    assert len(stamps) == 200
    assert all(b - a == 5 for a, b in zip(stamps, stamps[1:]))
    assert stamps[0] % 5 == 0
    # each frame went out at (not before) its deadline, within the spin's precision
    for t_ns, m in sent:
        deadline = s.boot_ns + m.time_boot_ms * 1_000_000
        assert 0 <= t_ns - deadline < 20_000
    st = s.stats()
    assert st.sent == 200 and st.skipped == 0
    assert st.period_p99_ms == pytest.approx(5.0, abs=0.05)


def test_realtime_skips_missed_deadlines_without_a_burst():
    fc = FakeClock()
    fc.extra_late = {30: 12_000_000}  # one sleep wakes 12 ms late
    sent = []
    src = FunctionSource(lambda t: (0.0, 0.0, 0.0), 0.3, duration_s=0.5)
    s = RealtimeStreamer(lambda m: sent.append(m), src, boot_ns=fc.now, clock_ns=fc.clock, sleep_s=fc.sleep)
    s.run()
    stamps = [m.time_boot_ms for m in sent]
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert max(gaps) == 15 and gaps.count(15) == 1
    assert set(gaps) <= {5, 15}
    assert s.stats().skipped == 2


def test_manual_source_is_thread_safe_and_checked():
    src = ManualSource(0.29)
    assert src.setpoint_at(0) == Setpoint((0.0, 0.0, 0.0), 0.29)
    src.set_reference(0.1, 0.2, 0.3)
    assert src.setpoint_at(5).eta_ref_rad == (0.1, 0.2, 0.3)
    with pytest.raises(ValueError):
        src.set_reference(math.nan, 0, 0)
    with pytest.raises(ValueError):
        src.set_thrust(1.5)


def test_realtime_thread_streams_on_the_grid_until_stopped():
    """The real thread and clock: setpoints stamped on the 5 ms grid, in order, none after stop().
    (How close to 5 ms they go out is measured in benchmarks/bench_link.py, not asserted here.)"""
    sent = []
    src = ManualSource(0.29)
    s = RealtimeStreamer(lambda m: sent.append(m.time_boot_ms), src)
    s.start()
    wait_until(lambda: len(sent) >= 20, 10.0, poll_s=0.01)
    s.stop()
    assert not s.running and s.error is None
    n = len(sent)
    assert n >= 20
    assert all(t % 5 == 0 for t in sent)
    assert all(b > a for a, b in zip(sent, sent[1:]))
    assert s.stats().sent == n
    time.sleep(0.05)  # sleep-ok: the silence after stop() is what is tested (10 periods of the grid)
    assert len(sent) == n


class FakeLockstepVehicle:
    """Acknowledges every setpoint at once (optionally not the first few)."""

    def __init__(self, drop_first: int = 0) -> None:
        self.t_ms = 0
        self.log: list[tuple[str, int]] = []
        self.drop_first = drop_first

    def send(self, msg) -> None:
        self.log.append(("sp", msg.time_boot_ms))
        if self.drop_first > 0:
            self.drop_first -= 1
            return
        self.t_ms = max(self.t_ms, msg.time_boot_ms)

    def wait_ack(self, t_ms: int, timeout_s: float) -> int | None:
        return self.t_ms if self.t_ms >= t_ms else None


def test_lockstep_steps_and_resends_on_timeout():
    v = FakeLockstepVehicle(drop_first=2)
    faults = []
    src = FunctionSource(lambda t: (0.0, 0.0, 0.0), 0.3, duration_s=0.05)
    s = LockstepStreamer(v.send, v.wait_ack, src, ack_timeout_s=0.0, on_fault=faults.append)
    s.run()
    stamps = [t for _, t in v.log]
    assert stamps[:3] == [5, 5, 5]  # resent twice
    assert stamps[3:] == list(range(10, 60, 5))
    assert s.stats().ack_timeouts == 2
    assert faults == [LockstepFault(5, 0.0), LockstepFault(5, 0.0, resends=2, recovered=True)]
    assert "resending" in faults[0].text and "after 2 resend(s)" in faults[1].text


def test_lockstep_continues_from_the_vehicle_clock():
    v = FakeLockstepVehicle()
    v.t_ms = 1234
    src = FunctionSource(lambda t: (0.0, 0.0, 0.0), 0.3, duration_s=0.02)
    s = LockstepStreamer(v.send, v.wait_ack, src, start_ms=lambda: 1234)
    s.run()
    assert [t for _, t in v.log] == [1235, 1240, 1245, 1250, 1255]


def _done(result: int = mav.MAV_RESULT_ACCEPTED, command: int = 0) -> Future:
    f: Future = Future()
    f.set_result(CommandResult(command, result, 1))
    return f


class Recorded:
    def __init__(self, vehicle: FakeLockstepVehicle):
        self.v = vehicle
        self.events: list = []

    def arm(self, on: bool) -> Future:
        self.v.log.append(("arm" if on else "disarm", self.v.t_ms))
        return _done()

    def command(self, cmd: int, params) -> Future:
        self.v.log.append((f"cmd{cmd}", self.v.t_ms))
        return _done(command=cmd)

    def report(self, event):
        self.events.append(event)


SHORT = """
name = "short"
duration_s = 0.2
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 0.05
end_s = 0.15
value_deg = 10.0
[[event]]
at_s = 0.1
kind = "load"
mass_kg = 0.1
y_m = 0.1
duration_s = 0.05
[[event]]
at_s = 0.123
kind = "gust"
peak1_N = 0.6
peak2_N = 0.4
"""


def test_player_lockstep_sequence():
    scenario = parse_scenario(SHORT)
    v = FakeLockstepVehicle()
    v.t_ms = 7  # the vehicle is not on the 5 ms grid yet
    rec = Recorded(v)
    player = ScenarioPlayer(scenario, thrust_norm=0.291, lockstep=True, arm=rec.arm, command=rec.command,
                            report=rec.report, info=FlightInfo(controller="rdcdrc", preset="paper", seed=3,
                                                                scenario_toml=SHORT))
    refs = []

    def send(msg):
        refs.append((msg.time_boot_ms, quat_to_euler(*msg.q)[0]))
        v.send(msg)

    s = LockstepStreamer(send, v.wait_ack, player, start_ms=lambda: v.t_ms)
    s.run()
    assert player.state is FlightState.DONE and player.wait(0)
    log = v.log
    sp = [t for k, t in log if k == "sp"]
    arm_i = next(i for i, (k, _) in enumerate(log) if k == "arm")
    t_arm = log[arm_i][1]
    assert t_arm % 5 == 0 and t_arm == sp[19]  # 20 pre-arm setpoints, arm on the grid
    assert sp[0] == 10
    assert player.arm_time_boot_ms == t_arm
    # the load at 0.1 s: after the setpoint stamped t_arm + 100, before the next one
    i_load = next(i for i, (k, _) in enumerate(log) if k == f"cmd{CMD_SIM_LOAD}")
    assert log[i_load - 1] == ("sp", t_arm + 100) and log[i_load + 1] == ("sp", t_arm + 105)
    # the gust at 0.123 s, off the grid, gets a step of its own
    i_gust = next(i for i, (k, _) in enumerate(log) if k == f"cmd{CMD_SIM_GUST}")
    assert log[i_gust - 1] == ("sp", t_arm + 123) and log[i_gust + 1] == ("sp", t_arm + 125)
    # play to the end, disarm, stop: the last setpoint is stamped t_arm + 200
    assert log[-1][0] == "disarm" and log[-2] == ("sp", t_arm + 200)
    assert sp[-1] == t_arm + 200
    # the references: t = 0 before arming; the step on (50 ms, 150 ms] on the 5 ms grid, held off-grid
    by_t = dict(refs)
    assert by_t[t_arm] == 0.0
    assert by_t[t_arm + 50] == pytest.approx(0.0, abs=1e-12)
    assert by_t[t_arm + 55] == pytest.approx(math.radians(10), abs=1e-9)
    assert by_t[t_arm + 123] == pytest.approx(math.radians(10), abs=1e-9)
    assert by_t[t_arm + 145] == pytest.approx(math.radians(10), abs=1e-9)
    # t = 150 ms is exactly 0.15 s (protocol.scenario.tick_time_s), the segment's closed end: still on
    assert by_t[t_arm + 150] == pytest.approx(math.radians(10), abs=1e-9)
    assert by_t[t_arm + 155] == pytest.approx(0.0, abs=1e-12)
    types = [type(e) for e in rec.events]
    assert types == [Armed, ScenarioStarted, ScenarioEventSent, ScenarioEventSent, Disarmed, ScenarioEnded]
    armed, start = rec.events[0], rec.events[1]
    assert armed.time_boot_ms == t_arm and armed.lockstep and armed.prearm_setpoints == 20
    assert start.arm_time_boot_ms == t_arm and start.n_ticks == 200 and start.controller == "rdcdrc"
    assert (start.preset, start.seed, start.scenario_toml) == ("paper", 3, SHORT)
    load, gust = rec.events[2], rec.events[3]
    assert (load.event, load.command, load.time_boot_ms) == ("load", CMD_SIM_LOAD, t_arm + 100)
    assert load.params == (0.1, 0.0, 0.1, 0.05, 0.0, 0.0, 0.0)
    assert (gust.event, gust.command, gust.time_boot_ms) == ("gust", CMD_SIM_GUST, t_arm + 123)
    assert rec.events[-1].ok and rec.events[-1].error is None


def test_player_arm_refused_ends_the_stream():
    scenario = parse_scenario(SHORT)
    v = FakeLockstepVehicle()
    events = []
    player = ScenarioPlayer(scenario, thrust_norm=0.3, lockstep=True,
                            arm=lambda on: _done(mav.MAV_RESULT_DENIED), command=lambda c, p: _done(),
                            report=events.append)
    LockstepStreamer(v.send, v.wait_ack, player).run()
    assert player.state is FlightState.FAILED
    assert "arming refused" in player.progress().error
    assert [type(e) for e in events] == [ScenarioEnded]
    assert not events[-1].ok and "arming refused" in events[-1].error
    assert len(v.log) == 20


def test_player_realtime_arms_without_blocking_the_stream():
    scenario = parse_scenario(SHORT)
    fc = FakeClock()
    pending: list[Future] = []
    sent = []

    def arm(on):
        f: Future = Future()
        pending.append(f)  # acknowledged a few steps later, by send() below
        return f

    player = ScenarioPlayer(scenario, thrust_norm=0.3, lockstep=False, arm=arm, command=lambda c, p: _done(),
                            vehicle_time_now=lambda: 4242)

    def send(msg):
        sent.append(msg.time_boot_ms)
        if pending and len(sent) in (23, 70) or (pending and player.state is FlightState.DISARMING):
            f = pending.pop(0)
            if not f.done():
                f.set_result(CommandResult(400, mav.MAV_RESULT_ACCEPTED, 1))

    s = RealtimeStreamer(send, player, boot_ns=fc.now, clock_ns=fc.clock, sleep_s=fc.sleep)
    s.run()
    assert player.state is FlightState.DONE
    assert player.arm_time_boot_ms == 4242
    assert all(b - a == 5 for a, b in zip(sent, sent[1:]))  # the stream never paused for the arm


def test_event_commands():
    assert event_command(LoadEvent(1.0, mass_kg=0.1, y_m=0.1, duration_s=10.0)) == \
        (CMD_SIM_LOAD, (0.1, 0.0, 0.1, 10.0, 0.0, 0.0, 0.0))
    assert event_command(GustEvent(1.0, peak1_N=0.6, peak2_N=0.4, decay_s=2.0)) == \
        (CMD_SIM_GUST, (0.6, 0.4, 2.0, 0.0, 0.0, 0.0, 0.0))
    assert event_command(ClearEvent(1.0)) == (CMD_SIM_LOAD, (0.0,) * 7)
    assert event_command(ResetEvent(1.0)) == (CMD_SIM_RESET, (0.0,) * 7)


def test_scenario_time_matches_the_offline_runner():
    from sitl.vehicle.tick import TICK_NS

    for i in (0, 1, 9999, 10000, 10005, 59995):
        assert scenario_time_s(i) == i * TICK_NS / 1e9
    sc = load_scenario("paper-1")
    assert sc.reference_rad(scenario_time_s(10000)) == (0.0, 0.0, 0.0)
    assert sc.reference_rad(scenario_time_s(10005))[0] == pytest.approx(math.radians(10))


def test_lockstep_pacing_rebases_when_the_vehicle_clock_is_ahead():
    """A GCS joining a lockstep SITL whose clock ran ahead must not sleep the difference away."""
    v = FakeLockstepVehicle()
    v.t_ms = 10_000  # the vehicle is 10 s ahead of what the streamer starts from
    now = [0]
    sleeps: list[float] = []

    def sleep(s: float) -> None:
        sleeps.append(s)
        now[0] += int(s * 1e9)

    src = FunctionSource(lambda t: (0.0, 0.0, 0.0), 0.3, duration_s=10.05)
    s = LockstepStreamer(v.send, v.wait_ack, src, start_ms=lambda: 0, real_time_factor=1.0,
                         clock_ns=lambda: now[0], sleep_s=sleep)
    s.run()
    assert max(sleeps) <= 0.0051  # paced 5 ms per step, never the 10 s the vehicle was ahead
    assert len(sleeps) >= 5
