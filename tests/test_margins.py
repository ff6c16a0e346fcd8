"""Stability margins by system identification (sitl.studies.margins, sitl margins; docs/margins.md).

The known answer: a linear loop L(s) = K e^{-sT} / (s (τs + 1)), simulated tick by tick with the
same injection at the controller's output as the vehicle runner uses, identified by the same
sine dwell and estimator, and its margins compared with the closed forms.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq

from protocol.params import ParamStore, controller_index
from sitl.studies.margins import (
    DEFAULT_FREQS_HZ,
    DwellPlan,
    FrequencyResponse,
    dwell_plan,
    estimate_loop,
    fourier_coefficient,
    loop_margins,
    refine_frequencies,
)

K, TAU_S, DELAY_S, DT_S = 10.0, 0.03, 0.020, 1e-3


def _simulate(plan: DwellPlan, amplitude: float, noise: float = 0.0, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """u (controller output) and v = u + d (plant input) of the linear loop at every tick: the plant
    1/(s(τs+1)) discretised exactly with a zero-order hold, its input delayed by T, the controller
    u = −K·y on the measured output (with white measurement noise)."""
    a = np.array([[0.0, 1.0], [0.0, -1.0 / TAU_S]])
    b = np.array([[0.0], [1.0 / TAU_S]])
    m = expm(np.block([[a, b], [np.zeros((1, 3))]]) * DT_S)
    ad, bd = m[:2, :2], m[:2, 2]
    d = plan.signal(amplitude)
    lag = round(DELAY_S / DT_S)
    line = np.zeros(lag)
    x = np.zeros(2)
    rng = np.random.default_rng(seed)
    u = np.empty(d.shape[0])
    v = np.empty(d.shape[0])
    for k in range(d.shape[0]):
        y = x[0] + noise * rng.standard_normal()
        u[k] = -K * y
        v[k] = u[k] + d[k]
        delayed = line[k % lag]
        line[k % lag] = v[k]
        x = ad @ x + bd * delayed
    return u, v


def _closed_form(delay_s: float) -> dict[str, float]:
    """The margins of K e^{-s·delay} / (s (τs + 1)) by hand: |L(jωc)| = 1, ∠L(jω180) = −180°."""
    wc = brentq(lambda w: K / (w * math.sqrt(1 + (TAU_S * w) ** 2)) - 1.0, 0.1, 1e3)
    pm = 90.0 - math.degrees(math.atan(TAU_S * wc)) - math.degrees(wc * delay_s)
    w180 = brentq(lambda w: math.atan(TAU_S * w) + w * delay_s - math.pi / 2, 0.1, 1e3)
    gm = 20.0 * math.log10(w180 * math.sqrt(1 + (TAU_S * w180) ** 2) / K)
    return {"gm_db": gm, "pm_deg": pm, "dm_ms": math.radians(pm) / wc * 1e3, "fc_hz": wc / (2 * math.pi),
            "f180_hz": w180 / (2 * math.pi)}


def _loop(f_hz: np.ndarray, delay_s: float) -> np.ndarray:
    s = 2j * np.pi * f_hz
    return K * np.exp(-s * delay_s) / (s * (TAU_S * s + 1.0))


#: the simulated loop holds u over each tick (zero-order hold): half a tick more delay than T
EFFECTIVE_DELAY_S = DELAY_S + DT_S / 2


def test_closed_form_case_is_a_reasonable_loop():
    c = _closed_form(EFFECTIVE_DELAY_S)
    assert 1.0 < c["fc_hz"] < 2.0 and 55 < c["pm_deg"] < 70 and 10 < c["gm_db"] < 20


def test_margins_of_an_exact_response_equal_the_closed_forms():
    # a coarse analytic response (40 points): the PCHIP interpolation must find the crossovers
    f = np.geomspace(0.1, 100.0, 40)
    m = loop_margins(FrequencyResponse(f, _loop(f, DELAY_S)))
    c = _closed_form(DELAY_S)
    assert m.gain_margin_db == pytest.approx(c["gm_db"], abs=0.02)
    assert m.phase_margin_deg == pytest.approx(c["pm_deg"], abs=0.05)
    assert m.delay_margin_ms == pytest.approx(c["dm_ms"], rel=2e-3)
    assert m.crossover_hz == pytest.approx(c["fc_hz"], rel=2e-3)
    assert m.phase_crossover_hz == pytest.approx(c["f180_hz"], rel=2e-3)
    # the disk margin: α = 1 / max|S − 1/2| over a fine grid of the analytic loop
    fine = np.geomspace(0.01, 400.0, 400_001)
    alpha = 1.0 / np.max(np.abs(1.0 / (1.0 + _loop(fine, DELAY_S)) - 0.5))
    assert m.disk_margin == pytest.approx(alpha, rel=2e-3)
    # what the disk guarantees is never more than the classical margins
    assert m.disk_gain_margin_db is not None and m.disk_gain_margin_db <= m.gain_margin_db
    assert m.disk_phase_margin_deg is not None and m.disk_phase_margin_deg <= m.phase_margin_deg
    assert m.reasons == {}


def test_identification_of_the_simulated_linear_loop_gives_the_known_margins():
    # noise-free: the sine dwell's exact Fourier coefficients leave only the interpolation's error
    plan = dwell_plan(DEFAULT_FREQS_HZ)
    fr = estimate_loop(plan, *_simulate(plan, 1.0))
    # the hold's own response: half a tick of delay (in EFFECTIVE_DELAY_S) and sin(ωΔ/2)/(ωΔ/2)
    exact = _loop(fr.freq_hz, EFFECTIVE_DELAY_S) * np.sinc(fr.freq_hz * DT_S)
    assert np.max(np.abs(fr.loop / exact - 1.0)) < 2e-3  # every measured point, to 120 Hz
    m = loop_margins(fr)
    c = _closed_form(EFFECTIVE_DELAY_S)
    assert m.gain_margin_db == pytest.approx(c["gm_db"], abs=0.05)
    assert m.phase_margin_deg == pytest.approx(c["pm_deg"], abs=0.1)
    assert m.delay_margin_ms == pytest.approx(c["dm_ms"], rel=5e-3)
    assert m.crossover_hz == pytest.approx(c["fc_hz"], rel=5e-3)


def test_identification_with_measurement_noise_and_a_refined_second_dwell():
    # the tolerance stated in docs/margins.md: GM 0.3 dB, PM 0.5 deg, delay margin and crossover 1 %
    noise = 0.002  # rad on the measured output: about a tenth of the response at the phase crossover
    plan = dwell_plan(DEFAULT_FREQS_HZ)
    fr = estimate_loop(plan, *_simulate(plan, 1.0, noise, seed=3))
    m = loop_margins(fr)
    extra = refine_frequencies(fr, m)
    assert extra and all(fr.freq_hz[0] <= x <= fr.freq_hz[-1] for x in extra)
    plan2 = dwell_plan(extra)
    fr = fr.merged(estimate_loop(plan2, *_simulate(plan2, 1.0, noise, seed=4)))
    m = loop_margins(fr)
    c = _closed_form(EFFECTIVE_DELAY_S)
    assert m.gain_margin_db == pytest.approx(c["gm_db"], abs=0.3)
    assert m.phase_margin_deg == pytest.approx(c["pm_deg"], abs=0.5)
    assert m.delay_margin_ms == pytest.approx(c["dm_ms"], rel=0.01)
    assert m.crossover_hz == pytest.approx(c["fc_hz"], rel=0.01)


def test_dwell_plan_holds_whole_cycles_and_ends_each_step_at_zero():
    plan = dwell_plan([0.37, 3.3, 47.0])
    for s in plan.steps:
        assert s.freq_hz * s.window_ticks * plan.dt_s == pytest.approx(s.cycles, abs=1e-9)
        assert s.window_ticks * plan.dt_s >= 1.0 - 1e-9 and s.cycles >= 4
    x = plan.signal(2.0)
    assert x.shape[0] == plan.total_ticks
    assert np.max(np.abs(x)) <= 2.0 + 1e-12
    for _first, b in plan.windows():
        assert abs(x[b - 1]) < 2.0 * 2 * math.pi * 47.0 * plan.dt_s + 1e-9  # one tick from a zero
    # a known sine's coefficient, exactly
    s = plan.steps[1]
    t = np.arange(s.window_ticks) * plan.dt_s
    c = fourier_coefficient(1.5 * np.cos(2 * np.pi * s.freq_hz * t + 0.3), s.freq_hz, plan.dt_s)
    assert abs(c - 1.5 * np.exp(0.3j)) < 1e-9


def test_a_margin_that_does_not_exist_is_none_with_a_reason():
    f = np.geomspace(0.1, 100.0, 50)
    small = 0.5 / (1.0 + 2j * np.pi * f)  # |L| < 1 everywhere, phase above −90°
    m = loop_margins(FrequencyResponse(f, small))
    assert m.phase_margin_deg is None and m.delay_margin_ms is None and m.crossover_hz is None
    assert m.gain_margin_db is None
    assert "no gain crossover" in m.reasons["phase_margin_deg"] and "below 1" in m.reasons["phase_margin_deg"]
    assert "no phase crossover" in m.reasons["gain_margin_db"]
    assert m.disk_margin is not None and m.disk_margin > 2.0  # |S − 1/2| < 1/2 everywhere
    d = m.as_dict()
    assert d["gain_margin_db"] is None and set(d["reasons"]) >= {"gain_margin_db", "phase_margin_deg"}


def test_dwell_plan_refuses_a_frequency_the_tick_cannot_carry():
    with pytest.raises(ValueError, match="frequency"):
        dwell_plan([200.0])
    with pytest.raises(ValueError):
        dwell_plan([])


# --- on the simulated vehicle ---------------------------------------------------------------------


def test_the_hook_at_u_d_with_no_excitation_leaves_the_flight_unchanged():
    from sitl.studies.margins_run import HOVER_S, fly_dwell
    from sitl.vehicle.tick import Vehicle

    p = ParamStore()
    p.set("CTRL_TYPE", controller_index("rdcdrc"))
    plan = dwell_plan([5.0], min_window_s=0.2, min_settle_s=0.1)
    flown = fly_dwell(p.as_dict(), 0, 0.0, plan, hover_s=0.5)
    plain = Vehicle(_store(p.as_dict()))
    plain.set_reference((0.0, 0.0, 0.0))
    plain.arm()
    for _ in range(500):
        plain.tick()
    u = [plain.tick().control.u_D[0] for _ in range(plan.total_ticks)]
    assert np.array_equal(flown.u, np.array(u)) and np.array_equal(flown.v, flown.u)
    assert not flown.diverged and HOVER_S > 0


@pytest.mark.parametrize("law", ["pid", "cdrc", "rdcdrc"])
def test_a_dwell_flies_the_same_floats_on_the_compiled_tick(law):
    """The excitation at u_D is the compiled tick's too (Vehicle.excite): a dwell on roll at 40 rad/s^2
    (the mixer saturates on some ticks) gives u and v to the bit on either tick, and the compiled
    vehicle stays on the compiled tick while excited."""
    from sitl.studies.margins_run import fly_dwell
    from sitl.vehicle import compiled as compiled_tick
    from sitl.vehicle.tick import Vehicle

    compiled_tick.warm_up()
    p = ParamStore()
    p.set("CTRL_TYPE", controller_index(law))
    plan = dwell_plan([2.0, 9.0], min_window_s=0.2, min_settle_s=0.1)
    on_python = fly_dwell(p.as_dict(), 0, 40.0, plan, hover_s=0.3, compiled=False)
    on_compiled = fly_dwell(p.as_dict(), 0, 40.0, plan, hover_s=0.3, compiled=True)
    assert np.array_equal(on_python.u, on_compiled.u) and np.array_equal(on_python.v, on_compiled.v)
    assert not np.array_equal(on_python.u, on_python.v)  # the excitation was there
    assert on_python.saturation_pct == on_compiled.saturation_pct
    v = Vehicle(_store(p.as_dict()), compiled=True)
    v.arm()
    v.excite((1.0, -2.0, 0.5))
    rec = v.tick()
    assert v.tick_path == "compiled"
    u = v.law_u_D
    assert rec.control.u_D == (u[0] + 1.0, u[1] - 2.0, u[2] + 0.5)


def _store(values):
    s = ParamStore()
    s.update(dict(values))
    return s


def _sitl(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sitl", *args], capture_output=True, text=True, timeout=timeout)


def test_sitl_margins_json_figure_and_amplitudes(tmp_path):
    fig = tmp_path / "bode.png"
    r = _sitl("margins", "--controller", "pid", "--axis", "roll", "--amplitude", "5", "--amplitude", "20",
              "--figure", str(fig), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    roll = doc["margins"]["roll"]
    assert set(roll) >= {"gain_margin_db", "phase_margin_deg", "delay_margin_ms", "disk_margin", "crossover_hz"}
    assert 20.0 < roll["phase_margin_deg"] < 150.0
    assert 0.5 < roll["crossover_hz"] < 20.0
    assert roll["delay_margin_ms"] == pytest.approx(
        roll["phase_margin_deg"] / 360.0 / roll["crossover_hz"] * 1e3, rel=0.02)
    assert 0.0 < roll["disk_margin"] < 2.0
    assert roll["fit_at_crossover"] > 0.8  # the loop answers the sine with a sine near the crossover
    assert roll["gain_margin_db"] is not None or "gain_margin_db" in roll["reasons"]
    assert [b["amplitude_rad_s2"] for b in doc["by_amplitude"]] == [5.0, 20.0]
    # the rig's friction matters less as the amplitude grows: the crossover moves up (docs/margins.md)
    assert doc["by_amplitude"][1]["margins"]["roll"]["crossover_hz"] > roll["crossover_hz"]
    assert doc["by_amplitude"][0]["margins"]["roll"] == roll
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "PM deg" in r.stderr  # the table went to stderr with --json


def test_the_identified_delay_margin_predicts_where_added_sensor_latency_destabilises():
    """The delay margin means what it says: delaying every measurement (attitude and gyro) by
    less than it keeps the hover, by more makes the loop oscillate and grow (PID, paper preset)."""
    from sitl.studies.margins_run import identify_axis
    from sitl.vehicle import compiled as compiled_tick

    p = ParamStore()
    p.set("CTRL_TYPE", controller_index("pid"))
    compiled_tick.warm_up()  # the identification and the flights below on the compiled tick: the same floats
    dm = identify_axis(p.as_dict(), "roll", 5.0).margins
    assert dm is not None and dm.delay_margin_ms is not None
    below, above = math.floor(0.8 * dm.delay_margin_ms), math.ceil(1.25 * dm.delay_margin_ms)
    assert _oscillation_grows(p, below) is False
    assert _oscillation_grows(p, above) is True


def _oscillation_grows(p: ParamStore, latency_ticks: int) -> bool:
    from sitl.vehicle.tick import Vehicle

    s = _store(p.as_dict())
    s.set("SIM_ATT_LAT", latency_ticks)
    s.set("SIM_GYRO_LAT", latency_ticks)
    v = Vehicle(s, compiled=True)
    v.set_reference((0.0, 0.0, 0.0))
    v.arm()
    v.add_load(0.0, 0.0, 0.0, 0.2, (0.01, 0.0, 0.0))  # a 0.2 s torque kick on roll
    peak = [0.0, 0.0]
    for k in range(8000):
        a = abs(v.tick().truth_eta[0])
        if not math.isfinite(a) or a > math.radians(60):
            return True
        half = 0 if k < 4000 else 1
        peak[half] = max(peak[half], a)
    return peak[1] > peak[0]


def test_sitl_margins_bad_input_is_one_line():
    for args, words in ((("--controller", "pid", "--amplitude", "-1"), "--amplitude"),
                        (("--controller", "nope"), "unknown controller"),
                        (("--controller", "pid", "--link", "wifi"), "--link does not apply")):
        r = _sitl("margins", *args, timeout=60)
        assert r.returncode == 2
        assert words in r.stderr and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
