"""The ground station's control plane (docs/link-gcs.md, "Commands and parameters"): retries timed by
the measured round trip with a bounded total, transmissions held while a narrow line drains, the
streamer yielding its slots, the parameter list completed over a lossy radio by re-requesting
indexes, and a GCS that gives up on arming making sure the vehicle is disarmed. The pure cores with
injected clocks; the rest against the real SITL and its link emulator over UDP."""

from __future__ import annotations

import pytest
from gcs_procs import start_sitl, wait_until
from pymavlink.dialects.v20 import common as mav
from test_gcs_streamer import FakeClock

from gcs.commands import MAX_ATTEMPT_S, CommandManager, RoundTrip, ensure_disarmed
from gcs.engine.stats import ControlPlaneFigures, flight_link_lines
from gcs.engine.streamer import FunctionSource, ManualSource, RealtimeStreamer
from gcs.link import LinkClient, LinkView
from protocol.link_budget import line_share
from protocol.link_profiles import PROFILES
from protocol.metrics import sparse_telemetry_note

MS = 1_000_000


class Clock:
    def __init__(self) -> None:
        self.now = 10**12

    def __call__(self) -> int:
        return self.now


def test_round_trip_estimate_follows_rfc_6298():
    rt = RoundTrip()
    assert rt.rto_s == 0.5 and rt.attempt_timeout_s(0, measured=True) == 0.5  # nothing measured yet
    assert rt.attempt_timeout_s(3, 0.1, measured=True) == 0.1  # the caller's wait until a round trip comes
    rt.add(0.1)
    assert rt.srtt_s == pytest.approx(0.1) and rt.rto_s == pytest.approx(0.1 + 2 * 0.05)
    for _ in range(50):
        rt.add(0.1)
    assert rt.rto_s == pytest.approx(0.1, rel=0.01)
    # measured: the round trip decides; otherwise the caller's wait is the least
    assert rt.attempt_timeout_s(0, 0.5, measured=True) == pytest.approx(0.1, rel=0.01)
    assert rt.attempt_timeout_s(0, 0.5, measured=False) == 0.5
    grown = [rt.attempt_timeout_s(k, measured=True) for k in range(12)]
    assert grown == sorted(grown) and grown[-1] == pytest.approx(4 * grown[0], rel=0.01)  # at most 4x
    rt.add(float("nan"))  # not a round trip
    slow = RoundTrip()
    slow.add(3.0)
    assert slow.attempt_timeout_s(5, measured=True) == MAX_ATTEMPT_S


def test_commands_retry_on_the_round_trip_until_the_total_bound():
    clock, sent = Clock(), []
    rt = RoundTrip()
    rt.add(0.05)
    cm = CommandManager(sent.append, clock, rtt=rt, measured=lambda: True)
    fut = cm.submit(400, (1.0,), timeout_s=0.5, retries=3, total_s=2.0)
    assert len(sent) == 1
    for _ in range(400):  # 4 s in steps of 10 ms: retried past the 3 retries, until the 2 s bound
        clock.now += 10 * MS
        cm.poll()
    res = fut.result(0)
    assert res.timed_out and res.attempts == len(sent) > 4
    assert [m.confirmation for m in sent] == list(range(len(sent)))
    assert cm.exchanges() == (1, len(sent), 1)
    # the first attempt waited the round trip's timeout (0.1 s), not the caller's 0.5 s
    assert len(sent) >= 2 * 2.0 / 0.5


def test_a_first_answer_feeds_the_round_trip_and_a_retried_one_does_not():
    clock, sent = Clock(), []
    cm = CommandManager(sent.append, clock, measured=lambda: True)
    fut = cm.submit(31010, (0.1,), timeout_s=0.1, retries=3)
    clock.now += 30 * MS
    cm.on_ack(mav.MAVLink_command_ack_message(31010, mav.MAV_RESULT_ACCEPTED))
    assert fut.result(0).accepted and cm.rtt.samples == 1 and cm.rtt.srtt_s == pytest.approx(0.03)
    fut = cm.submit(31010, (0.1,), timeout_s=0.1, retries=3)
    clock.now += 200 * MS
    cm.poll()  # retried
    clock.now += 5 * MS
    cm.on_ack(mav.MAVLink_command_ack_message(31010, mav.MAV_RESULT_ACCEPTED))
    assert fut.result(0).attempts == 2 and cm.rtt.samples == 1  # Karn: ambiguous, not a sample


def test_transmissions_wait_while_the_line_drains_and_a_disarm_supersedes_an_arm():
    clock, sent = Clock(), []
    hold = [0.2]
    cm = CommandManager(sent.append, clock, line_hold_s=lambda: hold[0])
    arm = cm.submit(400, (1.0,), timeout_s=0.1, retries=3)
    cm.poll()
    assert sent == [] and cm.pending() == 1  # held: the stream's queue has not drained yet
    hold[0] = 0.0
    cm.poll()
    assert len(sent) == 1 and sent[0].param1 == 1.0
    assert cm.cancel(400) == 1 and arm.result(0).timed_out and cm.pending() == 0
    disarm = cm.submit(400, (0.0,), timeout_s=0.1, retries=3)
    assert sent[-1].param1 == 0.0 and not disarm.done()


def test_line_share_of_the_profiles():
    narrow = {name: line_share(v).narrow for name, v in PROFILES.items()}
    assert narrow == {"perfect": False, "wifi": False, "sik-57k": True, "sik-115k": True, "lossy-bursty": False}
    sik = line_share(PROFILES["sik-57k"])
    # 16 frames of 51 bytes at 5,760 bytes/s, plus 10 ms and 3 x 2 ms of jitter
    assert sik.drain_s == pytest.approx(16 * 51 * 10 / 57_600 + 0.016)
    assert line_share({"LINK_BAUD": 57_600.0}).narrow  # full duplex, still below the stream's 102 kbit/s
    assert not line_share({"LINK_BAUD": 1_000_000.0}).narrow


def test_streamer_yields_slots_while_the_control_plane_waits():
    fc = FakeClock()
    sent: list[int] = []
    src = FunctionSource(lambda t: (0.0, 0.0, 0.0), 0.3, duration_s=1.0)
    steps: list[int] = []
    src_after = src.after_step
    src.after_step = lambda t: (steps.append(t), src_after(t))  # type: ignore[method-assign]
    # a command goes pending after the 20th setpoint and is answered 300 ms later
    s = RealtimeStreamer(lambda m: sent.append(m.time_boot_ms), src, boot_ns=fc.now, clock_ns=fc.clock,
                         sleep_s=fc.sleep, yield_slots=lambda: len(sent) >= 20 and steps[-1] - sent[19] < 300)
    s.run()
    st = s.stats()
    gaps = [b - a for a, b in zip(sent, sent[1:])]
    assert max(gaps) == 100 and gaps.count(100) >= 2  # one setpoint every 100 ms while yielding
    assert st.yielded == len(steps) - st.sent > 0  # every slot was still a step of the source
    assert st.sent_rate_hz() is not None and st.sent_rate_hz() < 200


def test_the_flight_link_lines_say_what_was_sent_yielded_and_accepted():
    from gcs.engine.streamer import StreamerStats

    st = StreamerStats("realtime", False, 331, 0, 2000, True, 5.0, 5.1, 9.0, yielded=70, first_sent_ns=0,
                       last_sent_ns=2_000_000_000)
    seen = LinkView(vehicle_sp_rate_hz=108.0, vehicle_sp_refused=0, telemetry_bundles=30, telemetry_lost=40,
                    latency_ms=80.0, streaming_sp_rate_hz=108.0, streaming_sp_rate_min_hz=100.0,
                    streaming_sp_age_max_ms=40.0, streaming_samples=12)
    lines = flight_link_lines(seen, st, ControlPlaneFigures(12, 15, 0, 90.0), profile="sik-57k")
    assert lines[0].startswith("link: the GCS sent setpoints at 165/s of the 200 asked (70 slots yielded")
    assert "the vehicle received setpoints at 108/s" in lines[0]
    assert lines[1] == "control: 12 commands and parameter sets took 15 attempts, 0 unanswered; round trip 90 ms " \
                       "(smoothed)"
    assert lines[2].startswith("gcs: warning: sik-57k carries 108 setpoints/s of the 200 asked")
    blind = LinkView(vehicle_sp_rate_hz=0.0, vehicle_sp_refused=0, telemetry_bundles=30, telemetry_lost=40)
    text = flight_link_lines(blind, st, ControlPlaneFigures())[0]
    assert "did not reach the GCS while it streamed" in text and "at 0/s" not in text


def test_sparse_telemetry_note():
    assert sparse_telemetry_note(600, 60.0) == ""
    note = sparse_telemetry_note(198, 60.0, onboard_max_deg=(3.42, 8.49, 0.1))
    assert note.startswith("sparse telemetry (3.3 frames/s, below 10/s)")
    assert "onboard log (1 kHz, against the setpoint the vehicle held) says max |e| 3.42 / 8.49 / 0.10 deg" in note
    assert "a gap of 2.0 s" in sparse_telemetry_note(900, 60.0, largest_gap_s=2.0)


# --- against the SITL -------------------------------------------------------------------------


def test_parameter_list_completes_over_loss_by_re_requesting_indexes(tmp_path):
    """lossy-bursty: 20 % of the frames lost in bursts of 5 each way, so the PARAM_VALUE stream
    arrives with holes; the GCS asks for the missing indexes one by one until the table is whole."""
    reads: list[int] = []
    with start_sitl(0, "--link", "lossy-bursty", cwd=tmp_path) as sitl, \
            LinkClient(sitl.connection_string) as link:
        link.add_send_listener(lambda m, _t: reads.append(m.param_index)
                               if m.get_type() == "PARAM_REQUEST_READ" else None)
        assert link.wait_vehicle(20.0)
        values = link.params.fetch_all().result(60.0)
        count = link.params.expected_count
        assert count is not None and len(values) >= count and link.params.complete
    assert reads and all(0 <= i < count for i in reads)  # holes filled by index, none by name


def test_giving_up_on_arming_makes_sure_the_vehicle_is_disarmed(tmp_path):
    with start_sitl(0, cwd=tmp_path) as sitl, LinkClient(sitl.connection_string) as link:
        assert link.wait_vehicle(20.0)
        streamer = RealtimeStreamer(link.send, ManualSource(0.291), target=link.target)
        streamer.start()
        try:
            assert link.arm(True, 0.2, 5).result(10.0).accepted  # the vehicle armed; say the GCS gave up
            assert wait_until(lambda: link.health().armed is True, 10.0)
            check = ensure_disarmed(link)
            assert check.disarmed and check.text.startswith("the vehicle is disarmed (its HEARTBEAT says so")
            assert link.health().armed is False
            # a vehicle the GCS can no longer reach: it says plainly that it may still be armed
            assert link.arm(True, 0.2, 5).result(10.0).accepted
            assert wait_until(lambda: link.health().armed is True, 10.0)
            link.params.set("LINK_LOSS_PCT", 100.0)  # its answer is lost with everything after it
            assert wait_until(lambda: (link.health().last_rx_age_s or 0) > 0.5, 10.0)
            lost = ensure_disarmed(link, total_s=1.0)
            assert not lost.disarmed and lost.text.startswith("the vehicle may still be ARMED: ")
        finally:
            streamer.stop()


def test_link_budget_says_what_the_control_plane_does_on_a_narrow_line():
    from gcs.link_budget import control_plane_line

    assert control_plane_line("sik-57k").endswith("once the queue has drained (158 ms)")
    assert "yields its slots" in control_plane_line("sik-115k")
    assert [control_plane_line(p) for p in ("perfect", "wifi", "lossy-bursty")] == ["", "", ""]
