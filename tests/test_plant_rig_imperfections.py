"""A rig's imperfections (docs/plant.md, "A rig's imperfections"): each against its analytic
behaviour, their defaults bit-identical, and the rig preset flown on paper-2."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from offline_runs import scenario_text

from protocol.params import ParamStore, default
from sitl.plant.airframe import Airframe
from sitl.plant.config import AirframeConfig
from sitl.plant.esc import CommandDelay, RotorLag, quantise_command
from sitl.plant.estimator import ComplementaryFilter
from sitl.plant.imu import GyroLowPass, RotorVibration, butterworth2_coefficients, quantise3, vibration_phases
from sitl.plant.sensors import Sensors
from sitl.studies.margins import fourier_coefficient
from sitl.vehicle import compiled as compiled_tick

REPO = Path(__file__).resolve().parent.parent
CFG = AirframeConfig()
DT = 1e-3
QUIET = dataclasses.replace(CFG, gyro_noise_rad_s=0.0, att_noise_rad=0.0)
RIG_PARAMS = ("SIM_ESC_DELAY", "SIM_ESC_STEPS", "SIM_MOTOR_SLEW", "SIM_MOTOR_TAU_DN", "SIM_GYRO_QUANT",
              "SIM_GYRO_LPF", "SIM_VIB_GYRO", "SIM_CF_GAIN")


def _commands(n: int) -> list[tuple[float, float, float, float]]:
    """Idle for 5 ticks, then a different step on each rotor, then down again at tick 60."""
    lo = CFG.omega_min_rad_s
    out = []
    for k in range(n):
        if k < 5:
            out.append((lo, lo, lo, lo))
        elif k < 60:
            out.append((1000.0, 1200.0, 900.0, 1500.0))
        else:
            out.append((400.0, 300.0, 700.0, 600.0))
    return out


def _rotor_speeds(config: AirframeConfig, n: int) -> np.ndarray:
    af = Airframe(config, np.random.default_rng(1))
    out = np.empty((n, 4))
    for k, c in enumerate(_commands(n)):
        af.step(c, k * DT, DT)
        out[k] = af.omega_rotor()
    return out


# --- ESC ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("ticks", [1, 3, 7])
def test_an_esc_delay_of_n_ticks_shifts_the_rotor_response_by_exactly_n_ticks(ticks: int) -> None:
    n = 150
    plain = _rotor_speeds(CFG, n)
    delayed = _rotor_speeds(dataclasses.replace(CFG, esc_delay_ticks=ticks), n)
    assert np.array_equal(delayed[ticks:], plain[:-ticks])
    assert np.all(delayed[:ticks] == CFG.omega_min_rad_s)
    assert not np.array_equal(delayed, plain)


def test_the_command_delay_line_starts_at_idle_and_returns_what_was_pushed_n_ticks_ago() -> None:
    line = CommandDelay(2, 150.0)
    got = [line.push((float(k),) * 4)[0] for k in range(5)]
    assert got == [150.0, 150.0, 0.0, 1.0, 2.0]
    line.reset()
    assert line.push((9.0,) * 4) == (150.0,) * 4


def test_the_slew_limit_caps_the_rotor_acceleration() -> None:
    slew = 5000.0  # rad/s^2: 5 rad/s per tick, far below the lag's first step (about 28 rad/s)
    w = _rotor_speeds(dataclasses.replace(CFG, motor_slew_rad_s2=slew), 150)
    dw = np.diff(np.vstack([np.full(4, CFG.omega_min_rad_s), w]), axis=0) / DT
    assert np.max(np.abs(dw)) <= slew * (1 + 1e-9)
    # the cap binds: the first step up runs at the limit on every rotor
    assert dw[5] == pytest.approx([slew] * 4, rel=1e-9)
    plain = np.diff(np.vstack([np.full(4, CFG.omega_min_rad_s), _rotor_speeds(CFG, 150)]), axis=0) / DT
    assert np.max(np.abs(plain)) > 4 * slew


def test_spin_up_and_spin_down_follow_their_own_time_constants() -> None:
    tau_up, tau_dn = CFG.motor_tau_s, 0.075
    lag = RotorLag(tau_up, tau_dn, 0.0)
    w0, c_up = 200.0, 1200.0
    w = (w0,) * 4
    for _ in range(40):
        w = lag.step(w, (c_up,) * 4, DT)
    assert w[0] == pytest.approx(c_up - (c_up - w0) * math.exp(-0.040 / tau_up), rel=1e-12)
    top = w[0]
    c_dn = 300.0
    for _ in range(90):
        w = lag.step(w, (c_dn,) * 4, DT)
    assert w[0] == pytest.approx(c_dn + (top - c_dn) * math.exp(-0.090 / tau_dn), rel=1e-12)
    # through the airframe: the same rotors with SIM_MOTOR_TAU_DN at SIM_MOTOR_TAU are the plain lag
    same = dataclasses.replace(CFG, motor_tau_dn_s=CFG.motor_tau_s)
    assert RotorLag.from_config(same) is None
    assert np.array_equal(_rotor_speeds(same, 120), _rotor_speeds(CFG, 120))
    slow_down = _rotor_speeds(dataclasses.replace(CFG, motor_tau_dn_s=tau_dn), 120)
    plain = _rotor_speeds(CFG, 120)
    assert np.array_equal(slow_down[:60], plain[:60])  # spin-up unchanged
    assert np.all(slow_down[70] > plain[70])  # spin-down slower


def test_esc_command_quantisation_lands_on_its_levels() -> None:
    lo, hi, steps = CFG.omega_min_rad_s, CFG.omega_max_rad_s, 2000
    q = (hi - lo) / steps
    rng = np.random.default_rng(3)
    for c in rng.uniform(lo - 50, hi + 50, size=(200, 4)):
        out = quantise_command(tuple(c), lo, hi, steps)
        for x, raw in zip(out, c, strict=True):
            k = (x - lo) / q
            assert abs(k - round(k)) < 1e-9 and 0 <= round(k) <= steps
            assert abs(x - min(hi, max(lo, raw))) <= q / 2 + 1e-9
    # through the airframe the rotors chase the nearest level: 1000.3 rad/s -> 999.75 (q = 0.875)
    af = Airframe(dataclasses.replace(CFG, esc_steps=steps, motor_tau_s=0.0), np.random.default_rng(1))
    af.step((1000.3,) * 4, 0.0, DT)
    assert af.omega_rotor()[0] == pytest.approx(lo + round((1000.3 - lo) / q) * q, abs=1e-9)


# --- the gyro ------------------------------------------------------------------------------------------


def test_gyro_quantisation_rounds_to_its_step() -> None:
    q = 0.001065
    s = Sensors(dataclasses.replace(CFG, gyro_quant_rad_s=q), np.random.default_rng(2))
    plain = Sensors(CFG, np.random.default_rng(2))
    for k in range(500):
        sigma_true = (0.3 * math.sin(k * 0.01), -0.2, 0.05 * k * DT)
        _, got = s.measure((0.0, 0.0, 0.0), sigma_true)
        _, raw = plain.measure((0.0, 0.0, 0.0), sigma_true)
        for x, r in zip(got, raw, strict=True):
            assert abs(x / q - round(x / q)) < 1e-6
            assert abs(x - r) <= q / 2 + 1e-12
    assert quantise3((0.0016, -0.0016, 0.0004), 0.001) == (0.002, -0.002, 0.0)


def _gain_at(cutoff_hz: float, f_hz: float) -> float:
    lpf = GyroLowPass(cutoff_hz, 1000.0)
    n = 4000
    x = np.sin(2 * np.pi * f_hz * np.arange(n) * DT)
    y = np.array([lpf.apply((v, 0.0, 0.0))[0] for v in x])
    cycles_ticks = round(round(f_hz * 2.0) / (f_hz * DT))  # the last whole cycles in 2 s
    a, b = n - cycles_ticks, n
    return abs(fourier_coefficient(y[a:b], f_hz, DT)) / abs(fourier_coefficient(x[a:b], f_hz, DT))


@pytest.mark.parametrize("cutoff_hz", [30.0, 80.0, 200.0])
def test_the_gyro_low_pass_is_3_db_down_at_its_cutoff(cutoff_hz: float) -> None:
    assert _gain_at(cutoff_hz, cutoff_hz) == pytest.approx(1 / math.sqrt(2), rel=1e-3)
    assert _gain_at(cutoff_hz, cutoff_hz / 10) == pytest.approx(1.0, abs=2e-3)
    assert _gain_at(cutoff_hz, min(450.0, cutoff_hz * 2)) < 0.3
    b0, b1, b2, a1, a2 = butterworth2_coefficients(cutoff_hz, 1000.0)
    assert (b0 + b1 + b2) / (1 + a1 + a2) == pytest.approx(1.0, rel=1e-12)  # unit DC gain


def test_the_low_pass_reaches_the_controllers_gyro() -> None:
    s = Sensors(dataclasses.replace(QUIET, gyro_lpf_hz=50.0), np.random.default_rng(1))
    lpf = GyroLowPass(50.0, 1000.0)
    for k in range(300):
        x = (math.sin(k * 0.3), 0.1, -0.1)
        assert s.measure((0.0, 0.0, 0.0), x)[1] == lpf.apply(x)


def test_vibration_peaks_at_the_rotor_frequency() -> None:
    amp = 0.05
    cfg = dataclasses.replace(QUIET, vib_gyro_rad_s=amp)
    af = Airframe(cfg, np.random.default_rng(1))
    af.set_state((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    hover = 1025.0  # rad/s: 163.1 Hz
    for k in range(600):  # the 30 ms lag settles (exp(-20))
        af.step((hover,) * 4, k * DT, DT)
    n = 4096
    vib = np.empty((n, 3))
    speeds = []
    for k in range(n):
        eta_meas, sigma = af.measure()
        true = af.omega_body()
        vib[k] = np.subtract(sigma, true)
        speeds.append(af.omega_rotor()[0])
        af.step((hover,) * 4, (600 + k) * DT, DT)
    f_rotor = float(np.mean(speeds)) / (2 * math.pi)
    freqs = np.fft.rfftfreq(n, DT)
    for axis in range(3):
        spec = np.abs(np.fft.rfft(vib[:, axis] * np.hanning(n)))
        peak = freqs[int(np.argmax(spec[1:])) + 1]
        assert abs(peak - f_rotor) <= freqs[1]
        assert f_rotor == pytest.approx(163.1, abs=0.2)
    # four rotors at one speed: one sine of amplitude |sum_i exp(j psi_ia)| A (2.18 A)
    psi = vibration_phases()
    for axis in range(3):
        expected = amp * abs(sum(np.exp(1j * psi[i][axis]) for i in range(4)))
        assert expected == pytest.approx(2.1825 * amp, rel=1e-4)
        assert np.sqrt(2 * np.mean(vib[:, axis] ** 2)) == pytest.approx(expected, rel=0.01)
    v = RotorVibration(amp)
    v.advance((1.0, 0.0, 0.0, 0.0), 1.0)
    assert v.gyro_rad_s()[0] == pytest.approx(amp * (math.sin(1.0 + psi[0][0]) + sum(math.sin(psi[i][0])
                                                                                    for i in (1, 2, 3))), abs=1e-12)


def test_vibration_of_rotors_at_different_speeds_has_one_line_per_rotor() -> None:
    v = RotorVibration(0.01)
    w = (900.0, 1000.0, 1100.0, 1200.0)
    n = 4096
    x = np.empty(n)
    for k in range(n):
        x[k] = v.gyro_rad_s()[0]
        v.advance(w, DT)
    spec = np.abs(np.fft.rfft(x * np.hanning(n)))
    freqs = np.fft.rfftfreq(n, DT)
    top4 = sorted(freqs[np.argsort(spec)[-12:]])
    for wi in w:
        assert min(abs(f - wi / (2 * math.pi)) for f in top4) <= freqs[1]
    assert np.sqrt(np.mean(x ** 2)) == pytest.approx(0.01 * math.sqrt(2.0), rel=0.05)


# --- the complementary filter ------------------------------------------------------------------------------


def test_a_gyro_bias_leaves_the_complementary_filters_steady_error_by_hand() -> None:
    k_gain, bias = 2.0, 0.01
    # e = (e + dt b)(1 - K dt) at steady state: e = b (1 - K dt) / K (one axis: the Euler
    # kinematics couple nothing at a pure roll, or a pure pitch, from level)
    expected = bias * (1 - k_gain * DT) / k_gain
    for axis in (0, 1):
        cf = ComplementaryFilter(k_gain, DT)
        b = [0.0, 0.0, 0.0]
        b[axis] = bias
        for _ in range(20_000):  # 20 s: 40 time constants
            est = cf.update((0.0, 0.0, 0.0), (b[0], b[1], b[2]))
        want = [0.0, 0.0, 0.0]
        want[axis] = expected
        assert est == pytest.approx(want, rel=1e-9, abs=1e-15)
    # a bias on every axis: about b/K each (the kinematics' cross terms move it by ~1 %)
    cf = ComplementaryFilter(k_gain, DT)
    for _ in range(20_000):
        est = cf.update((0.0, 0.0, 0.0), (bias, -bias, 0.5 * bias))
    assert est == pytest.approx((expected, -expected, 0.5 * expected), rel=0.02)


def test_the_estimate_follows_the_gyro_at_high_frequency_and_the_reference_at_low() -> None:
    cf = ComplementaryFilter(1.0, DT)
    cf.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    # a 0.2 rad/s roll rate for 0.1 s with the reference stuck at 0: the estimate integrates it
    for _ in range(100):
        est = cf.update((0.0, 0.0, 0.0), (0.2, 0.0, 0.0))
    assert est[0] == pytest.approx(0.02, rel=0.06)  # 0.2 x 0.1 s, less 5 % pulled back to 0
    # then no rate: it decays to the reference with the time constant 1/K = 1 s
    for _ in range(1000):
        est = cf.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert abs(est[0]) < 0.02 * math.exp(-1.0) * 1.05


def test_the_rig_sensors_feed_bias_through_the_estimate() -> None:
    cfg = dataclasses.replace(QUIET, cf_gain_per_s=2.0, gyro_bias_rad_s=(0.01, 0.0, 0.0))
    s = Sensors(cfg, np.random.default_rng(1))
    for _ in range(20_000):
        eta, sigma = s.measure((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert sigma == (0.01, 0.0, 0.0)
    assert eta[0] == pytest.approx(0.01 * (1 - 2.0 * DT) / 2.0, rel=1e-9)
    # without the filter the bias never reaches the attitude
    s2 = Sensors(dataclasses.replace(cfg, cf_gain_per_s=0.0), np.random.default_rng(1))
    assert s2.measure((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))[0] == (0.0, 0.0, 0.0)


# --- defaults, the parameters, the batch path ------------------------------------------------------------------


def test_the_parameters_default_to_the_plant_without_them() -> None:
    assert not AirframeConfig().rig_imperfections
    assert not AirframeConfig.from_params({n: default(n) for n in RIG_PARAMS}).rig_imperfections
    assert AirframeConfig.from_params({"SIM_MOTOR_TAU_DN": 0.03}) == AirframeConfig(motor_tau_dn_s=0.03)
    assert not AirframeConfig(motor_tau_dn_s=0.03).rig_imperfections  # = SIM_MOTOR_TAU: symmetric
    for name, value in (("SIM_ESC_DELAY", 1), ("SIM_ESC_STEPS", 2000), ("SIM_MOTOR_SLEW", 1e4),
                        ("SIM_MOTOR_TAU_DN", 0.05), ("SIM_GYRO_QUANT", 1e-3), ("SIM_GYRO_LPF", 80),
                        ("SIM_VIB_GYRO", 0.01), ("SIM_CF_GAIN", 2.0)):
        assert AirframeConfig.from_params({name: value}).rig_imperfections, name


def test_the_batch_path_takes_a_rig_and_still_refuses_swinging_loads() -> None:
    """A rig's imperfections and sensor latency are in the compiled tick (tests/test_batch.py holds
    the batch's runs.csv equal to the scalar path's); swinging loads are not."""
    from sitl.studies.batch.params import unsupported

    values = ParamStore().as_dict()
    assert unsupported(values) is None
    values["SIM_GYRO_LPF"] = 80.0
    values["SIM_ESC_DELAY"] = 3
    assert unsupported(values) is None
    values["SIM_GYRO_LAT"] = 1
    assert unsupported(values) is None
    values["SIM_PEND_LEN"] = 0.3
    assert "swinging" in (unsupported(values) or "")


def _log_messages(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()]


def _sim_log(tmp: Path, name: str, scenario: Path, *params: str) -> Path:
    out = tmp / name
    argv = [sys.executable, "-m", "sitl", "sim", "--scenario", str(scenario), "--controller", "rdcdrc",
            "--log-dir", str(out)]
    for p in params:
        argv += ["--param", p]
    res = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    logs = sorted(out.glob("*.mcap"))
    assert len(logs) == 1
    return logs[0]


def test_an_offline_flight_at_the_defaults_logs_the_same_bits_as_without_the_parameters(tmp_path: Path) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text(scenario_text("paper-2", 30.0))  # both loads hang and are released by 25 s
    absent = _log_messages(_sim_log(tmp_path, "absent", scenario))
    explicit = _log_messages(_sim_log(tmp_path, "explicit", scenario, *(f"{n}={default(n):g}" for n in RIG_PARAMS),
                                      "SIM_MOTOR_TAU_DN=0.03"))
    fc = [m for m in absent if m[0].startswith("/fc/")]
    assert len(fc) > 1000
    assert fc == [m for m in explicit if m[0].startswith("/fc/")]
    # and a rig parameter does change them: the first 2 s of the same flight with a 1-tick ESC delay
    first = tmp_path / "first.toml"
    first.write_text(scenario_text("paper-2", 2.0).split("[[event]]")[0])  # its events come later
    truth = [m for m in fc if m[0] == "/fc/truth"]
    other = [m for m in _log_messages(_sim_log(tmp_path, "rig", first, "SIM_ESC_DELAY=1")) if m[0] == "/fc/truth"]
    assert len(other) == 2000 and [m[1] for m in other] == [m[1] for m in truth[:2000]]
    assert other != truth[:2000]


def test_rdcdrc_with_paper_gains_flies_paper2_on_the_rig_preset() -> None:
    """Whether it flies is measured, not assumed: max |true angle| stays below 60 deg (a campaign's divergence)."""
    from protocol.presets import option_values
    from protocol.scenario import load_scenario
    from sitl.runners.offline import run_offline

    params = ParamStore()
    params.update(dict(option_values(str(REPO / "presets" / "rig.toml"), None)))
    assert AirframeConfig.from_params(params).rig_imperfections
    compiled_tick.warm_up()  # the compiled tick models the rig (tests/test_compiled_tick.py)
    run = run_offline(load_scenario("paper-2"), "rdcdrc", params, compiled=True)
    assert run.complete and run.eta_true_rad.shape[0] >= 60_000
    assert math.degrees(float(np.max(np.abs(run.eta_true_rad)))) < 60.0
