"""The scenario player's arming in real time over a lossy radio (gcs.engine.player, docs/link-gcs.md).

The ARM goes out within the 0.5 s window; when its acknowledgement is lost the player learns
from the vehicle's HEARTBEAT (armed_now) or from a late COMMAND_ACK, within ARM_CONFIRM_MS more.
Otherwise, given a way to make sure of the disarm, it goes silent (no setpoint) past the
vehicle's setpoint timeout and tries the whole pre-arm again, ARM_TRIES in all, and fails after
the last. Driven step by step on a fake clock: no link, no threads.
"""

from __future__ import annotations

from concurrent.futures import Future

from pymavlink.dialects.v20 import common as mav

from gcs.commands import CommandResult, DisarmCheck
from gcs.engine.player import (
    ARM_CONFIRM_MS,
    ARM_TRIES,
    MAX_PREARM_MS,
    RETRY_SILENCE_MS,
    STEP_MS,
    FlightState,
    ScenarioPlayer,
)
from gcs.events import Armed, CommandFailed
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


class _Tries:
    """The GCS side of several arming tries: one arm Future per try (`answers[k]`: None leaves the k-th
    unanswered), the disarm checks asked for, and every step's setpoint (silent or not)."""

    def __init__(self, answers: list, disarmed: bool = True) -> None:
        self.answers = answers
        self.arm_futures: list[Future] = []
        self.checks = 0
        self.disarmed = disarmed
        self.steps: list[tuple[int, bool]] = []  # (t_ms, silent)
        self.arm_sent_ms: list[int] = []

    def player(self, events: list) -> ScenarioPlayer:
        scenario = load_scenario("paper-1")

        def arm(on: bool) -> Future:
            fut: Future = Future()
            if not on:
                fut.set_result(CommandResult(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_ACCEPTED, 1))
                return fut
            k = len(self.arm_futures)
            if k < len(self.answers) and self.answers[k] is not None:
                answer = self.answers[k]  # a result of the ARM, or (command, result) of the one refused
                cmd, result = answer if isinstance(answer, tuple) else (mav.MAV_CMD_COMPONENT_ARM_DISARM, answer)
                fut.set_result(CommandResult(cmd, result, 1))
            self.arm_futures.append(fut)
            self.arm_sent_ms.append(self.steps[-1][0])
            return fut

        def make_sure_disarmed() -> Future:
            self.checks += 1
            fut: Future = Future()
            fut.set_result(DisarmCheck(self.disarmed, 2, "the vehicle is disarmed (its HEARTBEAT says so)"
                                       if self.disarmed else "the vehicle may still be ARMED: no HEARTBEAT"))
            return fut

        def command(cmd: int, params: tuple[float, ...]) -> Future:
            done: Future = Future()
            done.set_result(CommandResult(cmd, mav.MAV_RESULT_ACCEPTED, 1))
            return done

        return ScenarioPlayer(scenario, thrust_norm=0.29, lockstep=False, arm=arm, command=command,
                              report=events.append, vehicle_time_now=lambda: 1000, armed_now=lambda: False,
                              make_sure_disarmed=make_sure_disarmed)

    def run(self, player: ScenarioPlayer, until_ms: int) -> None:
        t = 0
        while t <= until_ms and player.state is FlightState.PREARM:
            sp = player.setpoint_at(t)
            assert sp is not None
            self.steps.append((t, sp.silent))
            player.after_step(t)
            t += STEP_MS


def _streams(steps: list[tuple[int, bool]]) -> list[tuple[int, int]]:
    """The (first, last) t_ms of each run of sent (not silent) steps."""
    runs: list[tuple[int, int]] = []
    for t, silent in steps:
        if silent:
            continue
        if runs and runs[-1][1] == t - STEP_MS:
            runs[-1] = (runs[-1][0], t)
        else:
            runs.append((t, t))
    return runs


def test_an_unanswered_try_is_followed_by_silence_and_a_fresh_pre_arm_that_arms():
    events: list = []
    tries = _Tries([None, mav.MAV_RESULT_ACCEPTED])
    player = tries.player(events)
    tries.run(player, 3 * (MAX_PREARM_MS + ARM_CONFIRM_MS + RETRY_SILENCE_MS))
    assert player.state is FlightState.PLAYING
    assert tries.checks == 1 and len(tries.arm_futures) == 2
    # two streams, the second starting at least RETRY_SILENCE_MS (past the 0.5 s setpoint timeout) after
    # the first stopped, and each ARM sent within 0.5 s of its own stream's start
    runs = _streams(tries.steps)
    assert len(runs) == 2, runs
    assert runs[1][0] - runs[0][1] >= RETRY_SILENCE_MS
    for (start, _), sent in zip(runs, tries.arm_sent_ms, strict=True):
        assert 0 <= sent - start < MAX_PREARM_MS
    failed = [e for e in events if isinstance(e, CommandFailed)]
    assert len(failed) == 1 and f"arming try 1 of {ARM_TRIES} not acknowledged" in failed[0].text
    (armed,) = [e for e in events if isinstance(e, Armed)]
    assert f"(arming try 2 of {ARM_TRIES})" in armed.text


def test_every_try_unanswered_fails_after_the_last_in_one_message():
    events: list = []
    tries = _Tries([None] * ARM_TRIES)
    player = tries.player(events)
    tries.run(player, (ARM_TRIES + 1) * (MAX_PREARM_MS + ARM_CONFIRM_MS + RETRY_SILENCE_MS))
    assert player.state is FlightState.FAILED
    assert player.progress().error == f"arming not acknowledged within 0.5 s of streaming ({ARM_TRIES} tries)"
    assert len(tries.arm_futures) == ARM_TRIES and tries.checks == ARM_TRIES - 1
    assert len(_streams(tries.steps)) == ARM_TRIES
    assert not any(isinstance(e, Armed) for e in events)


def test_a_disarm_that_cannot_be_made_sure_of_ends_the_tries():
    events: list = []
    tries = _Tries([None, mav.MAV_RESULT_ACCEPTED], disarmed=False)
    player = tries.player(events)
    tries.run(player, 3 * (MAX_PREARM_MS + ARM_CONFIRM_MS + RETRY_SILENCE_MS))
    assert player.state is FlightState.FAILED and len(tries.arm_futures) == 1
    error = player.progress().error or ""
    assert error.startswith("arming not acknowledged") and "may still be ARMED" in error


class _Clock:
    """Monotonic ns for the real-time streamer: every read advances 1 us, a sleep its request."""

    def __init__(self) -> None:
        self.now = 1_000_000_000

    def clock(self) -> int:
        self.now += 1_000
        return self.now

    def sleep(self, s: float) -> None:
        self.now += int(s * 1e9) + 50_000


def test_through_the_real_time_streamer_the_silence_between_tries_sends_nothing():
    from gcs.engine.streamer import RealtimeStreamer
    from protocol.scenario import parse_scenario

    scenario = parse_scenario('name = "tries"\nduration_s = 0.2\n')
    arms: list[Future] = []
    sent: list[int] = []

    def arm(on: bool) -> Future:
        fut: Future = Future()
        if not on or len(arms) == 1:  # the second try's ARM and the disarm are answered at once
            fut.set_result(CommandResult(mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_RESULT_ACCEPTED, 1))
        arms.append(fut)
        return fut

    def make_sure_disarmed() -> Future:
        fut: Future = Future()
        fut.set_result(DisarmCheck(True, 1, "the vehicle is disarmed (its HEARTBEAT says so)"))
        return fut

    player = ScenarioPlayer(scenario, thrust_norm=0.3, lockstep=False, arm=arm,
                            command=lambda c, p: Future(), armed_now=lambda: False,
                            make_sure_disarmed=make_sure_disarmed)
    fc = _Clock()
    s = RealtimeStreamer(lambda m: sent.append(m.time_boot_ms), player, boot_ns=fc.now, clock_ns=fc.clock,
                         sleep_s=fc.sleep)
    s.run()
    assert player.state is FlightState.DONE
    gaps = [b - a for a, b in zip(sent, sent[1:])]
    assert max(gaps) > RETRY_SILENCE_MS and sorted(set(gaps))[:1] == [STEP_MS]
    assert sum(1 for g in gaps if g > STEP_MS) == 1  # one silence, between the two tries
    assert s.stats().yielded == 0  # silent steps are not yielded ones


def test_an_offboard_refused_for_want_of_setpoints_is_tried_again():
    """Over a slow radio the try's stream may not have reached the vehicle when OFFBOARD does: the
    vehicle refuses it (DENIED), and the player tries the pre-arm again as for an unanswered try."""
    events: list = []
    tries = _Tries([(mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_DENIED), mav.MAV_RESULT_ACCEPTED])
    player = tries.player(events)
    tries.run(player, 3 * (MAX_PREARM_MS + ARM_CONFIRM_MS + RETRY_SILENCE_MS))
    assert player.state is FlightState.PLAYING
    assert tries.checks == 1 and len(tries.arm_futures) == 2
    failed = [e for e in events if isinstance(e, CommandFailed)]
    assert len(failed) == 1 and failed[0].text.startswith(f"arming try 1 of {ARM_TRIES} not accepted (")
    assert "MAV_RESULT_DENIED" in failed[0].text


def test_an_offboard_refused_on_every_try_fails_as_refused():
    events: list = []
    refused = (mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_DENIED)
    tries = _Tries([refused] * ARM_TRIES)
    player = tries.player(events)
    tries.run(player, 4 * (MAX_PREARM_MS + ARM_CONFIRM_MS + RETRY_SILENCE_MS))
    assert player.state is FlightState.FAILED and len(tries.arm_futures) == ARM_TRIES
    assert "arming refused" in player.progress().error
