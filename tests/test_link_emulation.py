"""The emulated radio link (docs/link.md): the pure core's statistics, and the SITL over real UDP
(lockstep: decided on vehicle time, repeatable bit for bit; the byte budget's rate; live LINK_*
parameters and their refusals)."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import orjson
import pytest
from gcs_procs import run_gcs
from mavclient import MavClient, SitlProcess
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as mav

from protocol.link_profiles import PROFILES
from protocol.params import ParamStore
from sitl.link.emulator import HALF_NORMAL_STD, LinkConfig, LinkEmulator
from sitl.vehicle import compiled as compiled_tick

MS = 1_000_000
FRAME = 51  # bytes of a SET_ATTITUDE_TARGET once its trailing zeros are truncated


def values(**kw: float) -> dict[str, float]:
    v = ParamStore().as_dict()
    v.update({f"LINK_{k.upper()}": float(x) for k, x in kw.items()})
    return v


def link(**kw: float) -> LinkEmulator[int]:
    return LinkEmulator.from_values(values(**kw))


def losses(em: LinkEmulator[int], n: int, period_ns: int = 5 * MS) -> np.ndarray:
    """Offer n frames every period_ns on the uplink; True where a frame was lost."""
    up = em.uplink
    return np.array([not up.offer(k, FRAME, k * period_ns) for k in range(n)])


def burst_lengths(lost: np.ndarray) -> np.ndarray:
    x = np.concatenate(([0], lost.astype(np.int8), [0]))
    d = np.diff(x)
    return np.flatnonzero(d == -1) - np.flatnonzero(d == 1)


# --- the pure core ----------------------------------------------------------------------------


def test_defaults_and_the_perfect_profile_switch_nothing_on():
    assert not LinkConfig.from_values(ParamStore().as_dict()).active
    assert not LinkConfig.from_values(values(**{k[5:].lower(): v for k, v in PROFILES["perfect"].items()})).active
    for name in ("wifi", "sik-57k", "sik-115k", "lossy-bursty"):
        assert LinkConfig.from_values(values(**{k[5:].lower(): v for k, v in PROFILES[name].items()})).active


def test_gilbert_elliott_loss_and_mean_burst_within_4_sigma():
    n, loss, burst = 100_000, 0.20, 4.0
    lost = losses(link(loss_pct=20, burst=4, seed=3), n)
    # the chain's loss fraction: binomial variance times (1 + lam) / (1 - lam), lam = 1 - p - r
    r = 1 / burst
    p = r * loss / (1 - loss)
    lam = 1 - p - r
    sigma = math.sqrt(loss * (1 - loss) / n * (1 + lam) / (1 - lam))
    assert abs(lost.mean() - loss) < 4 * sigma
    bursts = burst_lengths(lost)
    # geometric lengths: mean 1 / r, std sqrt(1 - r) / r
    assert abs(bursts.mean() - burst) < 4 * math.sqrt(1 - r) / r / math.sqrt(len(bursts))


def test_independent_losses_when_burst_is_1():
    n, loss = 100_000, 0.10
    lost = losses(link(loss_pct=10, burst=1, seed=5), n)
    assert abs(lost.mean() - loss) < 4 * math.sqrt(loss * (1 - loss) / n)
    # independent: a run of losses is geometric with mean 1 / (1 - L)
    bursts = burst_lengths(lost)
    assert abs(bursts.mean() - 1 / (1 - loss)) < 4 * math.sqrt(loss) / (1 - loss) / math.sqrt(len(bursts))
    # and the next frame's fate does not depend on this one's
    assert abs(lost[1:][lost[:-1]].mean() - loss) < 4 * math.sqrt(loss * (1 - loss) / lost[:-1].sum())


def test_latency_and_jitter_mean_and_std_within_bounds():
    n, lat_ms, jit_ms = 100_000, 10.0, 2.0
    em = link(lat_ms=lat_ms, jit_ms=jit_ms, reorder=1, seed=9)
    up = em.uplink
    delays = np.empty(n)
    for k in range(n):
        up.offer(k, FRAME, 0)
        delays[k] = up.next_due_ns() / MS
        assert up.due(10**15) == [k]
    mean = lat_ms + jit_ms * math.sqrt(2 / math.pi) / HALF_NORMAL_STD
    assert delays.min() >= lat_ms
    assert abs(delays.mean() - mean) < 4 * jit_ms / math.sqrt(n)
    assert delays.std() == pytest.approx(jit_ms, rel=0.02)


def test_order_is_kept_without_reorder_and_not_with_it():
    kept = link(lat_ms=5, jit_ms=4, seed=2)
    free = link(lat_ms=5, jit_ms=4, reorder=1, seed=2)
    for k in range(2000):
        kept.uplink.offer(k, FRAME, k * MS)
        free.uplink.offer(k, FRAME, k * MS)
    assert kept.uplink.due(10**12) == list(range(2000))
    out = free.uplink.due(10**12)
    assert sorted(out) == list(range(2000)) and out != list(range(2000))


def test_byte_budget_throughput_is_baud_over_10_bits_per_byte():
    em = link(baud=57_600, queue=16)
    up = em.uplink
    n = 2000  # 10 s of 200 Hz setpoints
    delivered_at: list[int] = []
    for k in range(n):
        t = k * 5 * MS
        up.offer(k, FRAME, t)
        delivered_at += [t] * len(up.due(t))
    c = up.counters
    assert c.offered == n
    assert c.delivered + c.queue_dropped + c.in_flight == n
    # one 51-byte frame per 510 bits: 8.854 ms on the line, 112.94 frames/s
    per_frame_ns = FRAME * 10 * 10**9 // 57_600
    assert per_frame_ns == 8_854_166
    rate = (c.delivered - 1) / ((delivered_at[-1] - delivered_at[0]) / 1e9)
    assert rate == pytest.approx(57_600 / 10 / FRAME, rel=0.01)
    assert c.max_queue == 16 and c.in_flight <= 17
    assert em.take_overflow() and not em.take_overflow()  # told once per configuration


def test_queue_drops_beyond_link_queue():
    em = link(baud=9_600, queue=16)
    up = em.uplink
    accepted = [up.offer(k, FRAME, 0) for k in range(100)]
    assert accepted == [True] * 17 + [False] * 83  # one on the line, 16 waiting
    c = up.counters
    assert (c.queue_dropped, c.max_queue, c.in_flight) == (83, 16, 17)
    per_frame_ns = FRAME * 10 * 10**9 // 9_600
    assert up.due(per_frame_ns - 1) == [] and up.due(per_frame_ns) == [0]
    # a frame on the line leaves a place in the queue
    assert up.offer(100, FRAME, per_frame_ns)
    assert not up.offer(101, FRAME, per_frame_ns)
    em0 = link(baud=9_600, queue=0)
    assert [em0.uplink.offer(k, FRAME, 0) for k in range(3)] == [True, False, False]


def test_half_duplex_shares_one_budget():
    def run(half: int) -> tuple[int, int]:
        em = link(baud=57_600, queue=1000, half_duplex=half)
        for k in range(1000):
            em.uplink.offer(k, FRAME, k * 5 * MS)
            em.downlink.offer(k, FRAME, k * 5 * MS)
        t = 1000 * 5 * MS
        return len(em.uplink.due(t)), len(em.downlink.due(t))

    up_full, down_full = run(0)
    up_half, down_half = run(1)
    per_s = 57_600 / 10 / FRAME
    assert up_full == pytest.approx(5 * per_s, abs=2) and down_full == pytest.approx(5 * per_s, abs=2)
    assert up_half + down_half == pytest.approx(5 * per_s, abs=2)
    assert abs(up_half - down_half) <= 1  # taken in turn


def test_same_seed_same_fate_and_untimed_frames_do_not_move_the_timed_stream():
    def run(seed: int, untimed_every: int) -> list[int]:
        em = link(loss_pct=20, burst=4, lat_ms=3, jit_ms=2, seed=seed)
        up = em.uplink
        got = []
        for k in range(3000):
            if untimed_every and k % untimed_every == 0:
                up.pass_untimed(21, mav.MAVLINK_MSG_ID_HEARTBEAT)
            up.offer(k, FRAME, k * MS)
            got += [x * 10**9 + k for x in up.due(k * MS)]
        return got

    a = run(1, 0)
    assert a == run(1, 0)
    assert a == run(1, 7)  # heartbeats in between change nothing for the timed frames
    assert a != run(2, 0)


def test_untimed_frames_lose_independently_at_the_set_rate():
    em = link(loss_pct=30, burst=5)
    n = 20_000
    passed = sum(em.uplink.pass_untimed(30, mav.MAVLINK_MSG_ID_COMMAND_LONG) for _ in range(n))
    assert abs((n - passed) / n - 0.3) < 4 * math.sqrt(0.21 / n)
    assert em.uplink.counters.lost == n - passed and em.uplink.counters.delivered == passed


def test_reconfigure_keeps_counters_and_frames_in_flight():
    em = link(lat_ms=100)
    em.uplink.offer(1, FRAME, 0)
    em.reconfigure(LinkConfig.from_values(values(lat_ms=1, loss_pct=100)))
    assert not em.uplink.offer(2, FRAME, 0)  # 100 % loss now
    assert em.uplink.due(1 * MS) == [] and em.uplink.due(100 * MS) == [1]
    c = em.uplink.counters
    assert (c.offered, c.delivered, c.lost) == (2, 1, 1)


# --- over real UDP ----------------------------------------------------------------------------


def read_control(path) -> list[bytes]:
    with open(path, "rb") as f:
        return [m.data for _, _, m in make_reader(f).iter_messages(topics=["/fc/control"])]


SINE = """
name = "sine"
duration_s = 3.0
[[setpoint]]
axis = "roll"
kind = "sine"
start_s = 0.0
end_s = 3.0
amplitude_deg = 5.0
freq_hz = 2.0
[[event]]
at_s = 1.0
kind = "load"
mass_kg = 0.1
y_m = 0.1
duration_s = 1.0
"""


def _gcs_fly_lockstep(tmp_path, name: str, *args: str) -> tuple[list[bytes], dict[str, int]]:
    """`gcs fly --lockstep` of the SINE scenario: the onboard log's /fc/control, the recording's counts."""
    scen = tmp_path / "sine.toml"
    scen.write_text(SINE)
    out = tmp_path / name
    proc = run_gcs("fly", "--lockstep", "--scenario", str(scen), "--log-dir", str(out), "--no-progress",
                   *args, cwd=tmp_path, timeout_s=300)
    assert proc.returncode == 0, proc.stderr
    (onboard,) = out.glob("sitl-*.mcap")
    (rec,) = out.glob("gcs-*.mcap")
    with open(rec, "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {ch.topic: summary.statistics.channel_message_counts.get(cid, 0)
              for cid, ch in summary.channels.items()}
    with open(rec, "rb") as f:
        texts = [orjson.loads(m.data).get("text", "")
                 for _, _, m in make_reader(f).iter_messages(topics=["/mavlink/rx/STATUSTEXT"])]
    counts["budget texts"] = sum("byte budget exceeded" in str(t) for t in texts)
    return read_control(onboard), counts


def test_lockstep_flight_with_bursty_loss_completes_and_repeats_bit_for_bit(tmp_path):
    lossy = ("--param", "LINK_LOSS_PCT=20", "--param", "LINK_BURST=4")
    a, rec_a = _gcs_fly_lockstep(tmp_path, "a", *lossy)
    b, _ = _gcs_fly_lockstep(tmp_path, "b", *lossy)
    clean, rec_clean = _gcs_fly_lockstep(tmp_path, "clean")
    assert len(a) >= 3000 and a == b  # the onboard logs, bit for bit
    assert a != clean  # setpoints were lost: the held reference differs
    # about a fifth of the telemetry did not reach the ground station
    ratio = rec_a["/mavlink/rx/ATTITUDE"] / rec_clean["/mavlink/rx/ATTITUDE"]
    assert 0.55 < ratio < 0.95


def test_lockstep_flight_over_sik_57k_repeats_bit_for_bit(tmp_path):
    # budget, half duplex, latency, jitter and bursts; the GCS's wall-clock HEARTBEAT and TIMESYNC
    # get loss only (docs/link.md, "Time"), so they cannot move the setpoints' fate
    a, rec = _gcs_fly_lockstep(tmp_path, "a", "--link", "sik-57k")
    b, _ = _gcs_fly_lockstep(tmp_path, "b", "--link", "sik-57k")
    assert len(a) >= 3000 and a == b
    assert rec["budget texts"] == 1  # the budget overflowed, and the vehicle said so once


def _sitl_lockstep(tmp_path, *args: str) -> SitlProcess:
    return SitlProcess("--listen", "127.0.0.1:0", "--lockstep", *args, stderr_path=tmp_path / "err.txt")


def test_lockstep_profile_loss_and_latency_on_vehicle_time(tmp_path):
    # lossy-bursty: 20 ms one way, 5 ms jitter, 20 % losses in bursts of 5. One setpoint every 50 ms
    # of vehicle time, each with its own roll value; the onboard log shows when each took effect.
    stats = tmp_path / "stats.json"
    n, step_ms = 1500, 50  # 75 s of vehicle time
    with _sitl_lockstep(tmp_path, "--link", "lossy-bursty", "--log-dir", str(tmp_path / "logs"),
                        "--stats-json", str(stats)) as s, MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        for k in range(n):
            c.setpoint(k * step_ms, (k * 2e-5, 0.0, 0.0))
            if k % 20 == 19:
                c.wait_ack_ms((k - 10) * step_ms)
        c.setpoint(n * step_ms)
        c.wait_ack_ms(n * step_ms)
    summary = json.loads(stats.read_text())
    up = summary["link"]["uplink"]
    assert summary["link"]["emulated"] is True
    assert up["offered"] == n + 2  # the setpoints and one HEARTBEAT
    (log,) = (tmp_path / "logs").glob("sitl-*.mcap")
    first_seen: dict[int, int] = {}
    prev = None
    for data in read_control(log):
        r = orjson.loads(data)
        ref = r["eta_ref"][0]
        if ref != prev:
            prev = ref
            first_seen.setdefault(int(round(ref / 2e-5)), r["t_ns"])
    # setpoint k, if it arrived, took effect first at first_seen[k] (k = 0: the level start, skipped)
    d = np.array([(first_seen[k] - k * step_ms * MS) / MS for k in range(1, n) if k in first_seen])
    # loss: the link's own count, and the values that never reached the handler, within 4 sigma
    loss, r = 0.20, 1 / 5
    lam = 1 - r * loss / (1 - loss) - r
    sigma = math.sqrt(loss * (1 - loss) / n * (1 + lam) / (1 - lam))
    assert abs(up["lost"] / up["offered"] - loss) < 4 * sigma
    assert abs((1 - len(d) / (n - 1)) - loss) < 4 * sigma
    # latency: 20 ms + a half-normal of std 5 ms (mean 26.6 ms); handled at the next 1 ms tick boundary
    mean = 20 + 5 * math.sqrt(2 / math.pi) / HALF_NORMAL_STD
    assert mean - 4 * 5 / math.sqrt(len(d)) <= d.mean() <= mean + 1 + 4 * 5 / math.sqrt(len(d))
    assert d.std() == pytest.approx(5.0, rel=0.15)
    assert d.min() >= 20


def test_57k_budget_delivers_112_setpoints_a_second_and_says_so_once(tmp_path):
    stats = tmp_path / "stats.json"
    seconds = 10
    with _sitl_lockstep(tmp_path, "--no-log", "--param", "LINK_BAUD=57600", "--stats-json", str(stats)) as s, \
            MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        for k in range(seconds * 200 + 1):
            c.setpoint(5 * k)
            if k % 20 == 19:
                c.wait_ack_ms(5 * (k - 10))
        c.wait_ack_ms(seconds * 1000)
        c.barrier()
        texts = [t for t in c.statustexts() if "byte budget" in t]
    assert texts == ["link: byte budget exceeded, dropping frames (LINK_BAUD=57600, queue 16)"]
    summary = json.loads(stats.read_text())
    rate = summary["link"]["setpoints"] / summary["vehicle_time_s"]
    assert rate == pytest.approx(57_600 / 10 / FRAME, rel=0.03)  # 112.9/s
    up = summary["link"]["uplink"]
    assert up["queue_dropped"] > 800 and up["max_queue"] == 16
    assert up["offered"] == up["delivered"] + up["queue_dropped"] + up["in_flight"] + up["lost"]


def _vehicle_moves_on(c: MavClient, ms: int) -> None:
    """Until the vehicle's clock (ATTITUDE's time_boot_ms, through the lossy link) is `ms` past now."""
    since = c.mark()
    c.heartbeat()
    first = c.wait_for("ATTITUDE", timeout=30, since=since)
    for _ in range(30):
        c.heartbeat()  # stay a peer (telemetry goes to peers that sent a HEARTBEAT)
        try:
            c.wait_for("ATTITUDE", lambda m: m.time_boot_ms >= first.time_boot_ms + ms, timeout=2.0, since=since)
            return
        except AssertionError:
            continue
    raise AssertionError(f"the vehicle's clock did not move on by {ms} ms")


def test_live_link_parameters_refused_with_the_reason_and_the_link_unchanged(tmp_path):
    stats = tmp_path / "stats.json"
    with SitlProcess("--listen", "127.0.0.1:0", "--no-log", "--link", "wifi", "--stats-json", str(stats),
                     stderr_path=tmp_path / "err.txt") as s, MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        for name, bad, old in (("LINK_LOSS_PCT", 150.0, 0.5), ("LINK_BAUD", -5.0, 0.0),
                               ("LINK_LOSS_PCT", float("nan"), 0.5)):
            for _ in range(20):  # the link itself loses 0.5 % of frames: ask again if no answer
                since = c.mark()
                c.param_set(name, bad, mav.MAV_PARAM_TYPE_INT32 if name == "LINK_BAUD" else mav.MAV_PARAM_TYPE_REAL32)
                try:
                    pv = c.wait_for("PARAM_VALUE", lambda m, n=name: m.param_id == n, timeout=1.0, since=since)
                    text = c.wait_statustext(f"PARAM_SET refused: {name}", timeout=1.0, since=since)
                    break
                except AssertionError:
                    continue
            assert pv.param_value == pytest.approx(old)
            assert text.startswith(f"PARAM_SET refused: {name}: ")
        for _ in range(20):
            since = c.mark()
            c.param_set("LINK_LOSS_PCT", 40.0)
            try:
                pv = c.wait_for("PARAM_VALUE", lambda m: m.param_id == "LINK_LOSS_PCT", timeout=1.0, since=since)
                break
            except AssertionError:
                continue
        assert pv.param_value == pytest.approx(40.0)
        # the new loss acts at once, both ways: a TIMESYNC round trip survives 0.6 * 0.6 = 36 %
        since = c.mark()
        for k in range(400):
            c.send(mav.MAVLink_timesync_message(0, 10_000 + k))
            time.sleep(0.002)  # sleep-ok: sent as a 500 Hz stream, not a burst that overflows the socket
        _vehicle_moves_on(c, 1000)  # a lost reply never comes: wait a second of the vehicle's clock instead
        got = sum(1 for m in c.collect(since, mtype="TIMESYNC") if 10_000 <= m.ts1 < 10_400)
        assert abs(got / 400 - 0.36) < 4 * math.sqrt(0.36 * 0.64 / 400)
    summary = json.loads(stats.read_text())
    assert "LINK_LOSS_PCT=40 " in summary["link"]["config"] and "LINK_BAUD=0 " in summary["link"]["config"]


def test_sys_status_drop_rate_comm_counts_both_directions(tmp_path):
    with SitlProcess("--listen", "127.0.0.1:0", "--no-log", "--param", "LINK_LOSS_PCT=30",
                     stderr_path=tmp_path / "err.txt") as s, MavClient(s.addr) as c:
        start = time.monotonic()
        k = 0
        while time.monotonic() - start < 5.5:
            if k % 100 == 0:
                c.heartbeat()
            c.setpoint(5 * k)
            k += 1
            time.sleep(0.005)  # sleep-ok: the 200 Hz setpoint stream's pace is what the rates are counted on
        rates = [m.drop_rate_comm for m in c.collect(0, mtype="SYS_STATUS")]
    # the first window began before the client; after it, per second ~ 200 setpoints up and
    # ~ 130 telemetry frames down at 30 %: 4 sigma is about 10 points
    assert len(rates) >= 2, "no SYS_STATUS came through"
    assert all(1800 <= r <= 4200 for r in rates[1:]), rates


# --- the offline runner: the same service, on vehicle time ------------------------------------


def test_offline_flight_through_the_link_repeats_and_arms_after_the_first_setpoint():
    from protocol.scenario import parse_scenario
    from sitl.runners.offline import run_offline

    scenario = parse_scenario(SINE.replace("duration_s = 3.0", "duration_s = 1.5"), "sine.toml")

    def fly(**link: float):
        p = ParamStore()
        p.update({f"LINK_{k.upper()}": float(v) for k, v in link.items()})
        arm_ns: list[int] = []

        def on_tick(rec) -> None:
            if not arm_ns and any(x != 0.0 for x in rec.control.u_D):  # idle rotors, no law, until armed
                arm_ns.append(rec.t_ns)

        compiled_tick.warm_up()
        run = run_offline(scenario, "rdcdrc", p, on_tick=on_tick, compiled=True)
        return run, arm_ns[0]

    a, arm_a = fly(loss_pct=20, burst=4, lat_ms=20, jit_ms=5)
    b, _ = fly(loss_pct=20, burst=4, lat_ms=20, jit_ms=5)
    clean, arm_clean = fly()
    assert a.complete and np.array_equal(a.eta_rad, b.eta_rad) and np.array_equal(a.eta_ref_rad, b.eta_ref_rad)
    assert arm_clean == 0
    # the first setpoint crossed the link 20 ms + jitter after it was sent; ARM went again after each setpoint
    assert 20 * MS <= arm_a <= 60 * MS
    assert not np.array_equal(a.eta_ref_rad, clean.eta_ref_rad)


def test_lockstep_uplink_frame_is_handled_at_the_first_tick_boundary_after_its_due_time():
    from sitl.link.endpoint import MemoryEndpoint
    from sitl.link.handler import LinkHandler
    from sitl.link.service import VehicleService
    from sitl.vehicle.tick import Vehicle

    p = ParamStore()
    p.update({"LINK_LAT_MS": 3.0})
    v = Vehicle(p)
    h = LinkHandler(v, lockstep=True, unix_us=lambda: 0, monotonic_s=lambda: v.t_ns * 1e-9)
    ep = MemoryEndpoint(encode_outgoing=False)
    svc = VehicleService(ep, h)
    refs: dict[int, float] = {}
    h.on_record = lambda rec: refs.__setitem__(rec.t_ns // MS, rec.eta_ref[0])
    gcs = mav.MAVLink(None, 255, 190)

    def setpoint(t_ms: int, roll: float) -> list[int]:
        ep.deliver(mav.MAVLink_set_attitude_target_message(t_ms, 1, 1, 7, [math.cos(roll / 2), math.sin(roll / 2),
                                                                             0, 0], 0, 0, 0, 0.29).pack(gcs))
        svc.lockstep_pass()
        acks = [m.time_boot_ms for m, _ in ep.sent if m.get_msgId() == mav.MAVLINK_MSG_ID_SYSTEM_TIME]
        ep.sent.clear()
        return acks

    assert svc.link_on
    assert setpoint(0, 0.01) == [0]  # acknowledged at once; its content is 3 ms away
    assert setpoint(5, 0.02) == [5]
    assert setpoint(10, 0.03) == [10]
    # setpoint 0 due at 3 ms: handled after tick 2, before tick 3; setpoint 5 before tick 8
    assert [round(refs[k], 6) for k in range(10)] == [0.0] * 3 + [0.01] * 5 + [0.02] * 2
    assert h.counters.setpoints == 2  # the third is still on its way
    up = svc.link.uplink.counters
    assert (up.offered, up.delivered, up.in_flight) == (3, 2, 1)
