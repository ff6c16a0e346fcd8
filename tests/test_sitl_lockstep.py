"""Lockstep over UDP gives the offline runner's numbers; identical input gives identical onboard logs."""

from __future__ import annotations

import math

import numpy as np
import orjson
import pytest
from mavclient import MavClient, SitlProcess, fly_lockstep
from mcap.reader import make_reader

from protocol.mapping import max_total_thrust_n, thrust_to_normalised
from protocol.metrics import error_stats
from protocol.params import ParamStore
from protocol.scenario import load_scenario, parse_scenario
from sitl.runners.offline import run_offline
from sitl.vehicle import compiled as compiled_tick


def hover_thrust_norm() -> float:
    p = ParamStore()
    return thrust_to_normalised(p["SIM_MASS"] * p["SIM_THRUST_ACC"],
                                max_total_thrust_n(p["SIM_KF"], p["SIM_OMEGA_MAX"]))


def read_control(path, t_from_ns: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t, eta, ref = [], [], []
    with open(path, "rb") as f:
        for _, _, msg in make_reader(f).iter_messages(topics=["/fc/control"]):
            r = orjson.loads(msg.data)
            if r["t_ns"] >= t_from_ns:
                t.append(r["t_ns"])
                eta.append(r["eta"])
                ref.append(r["eta_ref"])
    return np.array(t), np.array(eta), np.array(ref)


def fly(scenario, tmp_path, name: str, arm_at_ms: int = 0):
    logs = tmp_path / name
    with SitlProcess("--listen", "127.0.0.1:0", "--lockstep", "--log-dir", str(logs),
                     stderr_path=tmp_path / f"{name}.err") as s, MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        since = c.mark()
        arm_ms = fly_lockstep(c, scenario, hover_thrust_norm(), arm_at_ms=arm_at_ms)
        att = c.collect(since, mtype="ATTITUDE")
    assert s.proc.returncode == 0, s.stderr()
    (log,) = logs.glob("sitl-*.mcap")
    return log, arm_ms, att


def test_scenario_2_over_udp_in_lockstep_gives_the_offline_numbers(tmp_path, offline_flight):
    scenario = load_scenario("paper-2")
    log, arm_ms, att = fly(scenario, tmp_path, "paper2", arm_at_ms=100)
    t, eta, ref = read_control(log, arm_ms * 1_000_000)
    t, eta, ref = t[:60000], eta[:60000], ref[:60000]
    assert len(t) == 60000 and t[0] == arm_ms * 1_000_000
    offline = offline_flight("paper-2", "rdcdrc")  # the offline runner's ticks
    lock, off = error_stats(eta, ref), error_stats(offline.eta_rad, offline.eta_ref_rad)
    assert lock.max_deg == off.max_deg  # bit-identical
    assert lock.rms_deg == off.rms_deg
    assert np.array_equal(eta, offline.eta_rad) and np.array_equal(ref, offline.eta_ref_rad)
    # the load commands moved the attitude as offline: telemetry (float32) along the offline run
    tel = {(m.time_boot_ms - arm_ms): (m.roll, m.pitch) for m in att if m.time_boot_ms >= arm_ms}
    ticks = [k for k in tel if k < 60000]
    roll_tel = np.array([tel[k][0] for k in ticks])
    assert roll_tel == pytest.approx(offline.eta_rad[ticks, 0], abs=1e-6)
    pitch_tel = np.array([tel[k][1] for k in ticks])
    assert pitch_tel == pytest.approx(offline.eta_rad[ticks, 1], abs=1e-6)
    before = np.abs(offline.eta_rad[5000:10000, 0]).max()
    after_roll_load = np.abs(offline.eta_rad[10000:11000, 0]).max()
    after_pitch_load = np.abs(offline.eta_rad[15000:16000, 1]).max()
    assert after_roll_load > 5 * before and math.degrees(after_pitch_load) > 2.0


SHORT = """
name = "short"
duration_s = 1.5
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 0.2
end_s = 1.5
value_deg = 5.0
[[event]]
at_s = 0.5
kind = "load"
mass_kg = 0.1
y_m = 0.1
duration_s = 0.5
[[event]]
at_s = 0.8
kind = "gust"
peak1_N = 0.6
peak2_N = 0.4
decay_s = 0.5
"""


def test_identical_input_gives_identical_logs_bit_for_bit(tmp_path):
    scenario = parse_scenario(SHORT)
    log_a, _, _ = fly(scenario, tmp_path, "a", arm_at_ms=50)
    log_b, _, _ = fly(scenario, tmp_path, "b", arm_at_ms=50)
    assert log_a.read_bytes() == log_b.read_bytes()
    t, eta, ref = read_control(log_a, 50_000_000)
    compiled_tick.warm_up()
    offline = run_offline(scenario, "rdcdrc", compiled=True)
    # The disturbance models count time from arming, so arming 50 ms after boot gives the
    # offline runner's floats exactly, gust included.
    assert np.array_equal(eta[:1500], offline.eta_rad)
