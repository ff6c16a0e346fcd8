"""The scenario player's arming in real time over a lossy radio (gcs.engine.player, docs/link-gcs.md).

The ARM goes out within the 0.5 s window; when its acknowledgement is lost the player learns
from the vehicle's HEARTBEAT (armed_now) or from a late COMMAND_ACK, within ARM_CONFIRM_MS more,
and fails otherwise. Driven step by step on a fake clock: no link, no threads.
"""

from __future__ import annotations

from concurrent.futures import Future

from pymavlink.dialects.v20 import common as mav

from gcs.commands import CommandResult
from gcs.engine.player import ARM_CONFIRM_MS, MAX_PREARM_MS, STEP_MS, FlightState, ScenarioPlayer
from gcs.events import Armed
from protocol.scenario import load_scenario


def _player(arm_future: Future, armed_now, events: list):
    scenario = load_scenario("paper-1")

    def arm(on: bool) -> Future:
        if on:
            return arm_future
        done: Future = Future()
        done.set_result(CommandResult(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_ACCEPTED, 1))
        return done

    def command(cmd: int, params: tuple[float, ...]) -> Future:
        done: Future = Future()
        done.set_result(CommandResult(cmd, mav.MAV_RESULT_ACCEPTED, 1))
        return done

    return ScenarioPlayer(scenario, thrust_norm=0.29, lockstep=False, arm=arm, command=command,
                          report=events.append, vehicle_time_now=lambda: 1000, armed_now=armed_now)


def _run_until(player: ScenarioPlayer, until_ms: int, on_step=None) -> int:
    t = 0
    while t <= until_ms and player.state is FlightState.PREARM:
        player.setpoint_at(t)
        player.after_step(t)
        if on_step is not None:
            on_step(t)
        t += STEP_MS
    return t


def test_an_arm_whose_ack_was_lost_is_taken_from_the_heartbeat():
    events: list = []
    armed = {"v": False}
    player = _player(Future(), lambda: armed["v"], events)

    def heartbeat_comes(t_ms: int) -> None:
        if t_ms >= MAX_PREARM_MS + 600:  # the 1 Hz HEARTBEAT after the window says armed
            armed["v"] = True

    _run_until(player, MAX_PREARM_MS + ARM_CONFIRM_MS + 100, heartbeat_comes)
    assert player.state is FlightState.PLAYING
    arm_events = [e for e in events if isinstance(e, Armed)]
    assert len(arm_events) == 1 and "COMMAND_ACK lost" in arm_events[0].text


def test_a_late_ack_within_the_confirm_time_arms():
    events: list = []
    fut: Future = Future()
    player = _player(fut, lambda: False, events)

    def ack(t_ms: int) -> None:
        if t_ms == MAX_PREARM_MS + 300 and not fut.done():
            fut.set_result(CommandResult(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_ACCEPTED, 3))

    _run_until(player, MAX_PREARM_MS + ARM_CONFIRM_MS + 100, ack)
    assert player.state is FlightState.PLAYING
    assert [e for e in events if isinstance(e, Armed)][0].text.endswith(" ms")  # no note: it was acknowledged


def test_no_ack_and_no_armed_heartbeat_fails_after_the_confirm_time():
    events: list = []
    player = _player(Future(), lambda: False, events)
    t_end = _run_until(player, MAX_PREARM_MS + ARM_CONFIRM_MS + 200)
    assert player.state is FlightState.FAILED
    assert MAX_PREARM_MS + ARM_CONFIRM_MS - STEP_MS <= t_end <= MAX_PREARM_MS + ARM_CONFIRM_MS + 2 * STEP_MS
    assert not any(isinstance(e, Armed) for e in events)


def test_an_unanswered_arm_is_still_checked_against_the_heartbeat():
    events: list = []
    fut: Future = Future()
    fut.set_result(CommandResult(mav.MAV_CMD_COMPONENT_ARM_DISARM, None, 4, timed_out=True))
    player = _player(fut, lambda: True, events)
    _run_until(player, MAX_PREARM_MS + ARM_CONFIRM_MS)
    assert player.state is FlightState.PLAYING


def test_a_refused_arm_fails_at_once():
    events: list = []
    fut: Future = Future()
    fut.set_result(CommandResult(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_DENIED, 1))
    player = _player(fut, lambda: True, events)
    t_end = _run_until(player, MAX_PREARM_MS)
    assert player.state is FlightState.FAILED and t_end < MAX_PREARM_MS
