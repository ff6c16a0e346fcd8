"""Frequency-domain rejection (sitl.studies.rejection, sitl rejection; docs/margins.md, "Rejection").

The known answer: the linear loop of tests/test_margins.py, L(s) = K e^{-sT} / (s (τs + 1)),
simulated tick by tick with the disturbance added at the controller's output; S = V/D from the
sine dwell must be 1 / (1 + L) with the hold's half tick, and its peak the closed form's.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_margins import DELAY_S, DT_S, TAU_S, K
from test_margins import _simulate as simulate_loop

from sitl.studies.margins import DEFAULT_FREQS_HZ, DwellPlan, dwell_plan
from sitl.studies.rejection import Sensitivity, estimate_sensitivity, rejection_bandwidth_hz, sensitivity_peak

REPO = Path(__file__).resolve().parent.parent
EFFECTIVE_DELAY_S = DELAY_S + DT_S / 2


def _simulate(plan: DwellPlan, amplitude: float, noise: float = 0.0, seed: int = 1) -> np.ndarray:
    """v = u + d (the plant's input) of the margins check's linear loop at every tick."""
    return simulate_loop(plan, amplitude, noise, seed)[1]


def _s_exact(f_hz: np.ndarray) -> np.ndarray:
    s = 2j * np.pi * f_hz
    loop = K * np.exp(-s * EFFECTIVE_DELAY_S) / (s * (TAU_S * s + 1.0)) * np.sinc(f_hz * DT_S)
    return 1.0 / (1.0 + loop)


def test_the_sensitivity_of_the_simulated_linear_loop_is_one_over_one_plus_l():
    plan = dwell_plan(DEFAULT_FREQS_HZ)
    sens = estimate_sensitivity(plan, 1.0, _simulate(plan, 1.0))
    exact = _s_exact(sens.freq_hz)
    assert np.max(np.abs(sens.s / exact - 1.0)) < 2e-3  # every measured point, 0.3 to 120 Hz
    assert np.all(sens.fit > 0.99)
    # the peak: the closed form's max |S| on a fine grid, and where it is
    fine = np.geomspace(0.3, 120.0, 200_001)
    mag = np.abs(_s_exact(fine))
    peak_db, peak_hz = sensitivity_peak(sens)
    assert peak_db == pytest.approx(20 * math.log10(float(mag.max())), abs=0.1)
    # the peak is flat: its frequency is read to within half the grid's step (the points are 23 % apart)
    assert peak_hz == pytest.approx(float(fine[np.argmax(mag)]), rel=0.12)
    # below the crossover the loop rejects (|S| < 1), |S| = 1 first near the crossover
    low = fine[np.argmax(mag >= 1.0)]
    assert rejection_bandwidth_hz(sens) == pytest.approx(float(low), rel=0.05)


def test_measurement_noise_leaves_the_peak_within_a_few_tenths_of_a_db():
    plan = dwell_plan(DEFAULT_FREQS_HZ)
    sens = estimate_sensitivity(plan, 1.0, _simulate(plan, 1.0, noise=0.002, seed=3))
    fine = np.geomspace(0.3, 120.0, 200_001)
    assert sensitivity_peak(sens)[0] == pytest.approx(20 * math.log10(float(np.abs(_s_exact(fine)).max())), abs=0.3)


def test_rejection_bandwidth_reads_the_first_upward_crossing():
    f = np.array([1.0, 2.0, 4.0, 8.0])
    s = Sensitivity(f, 10 ** (np.array([-20.0, -10.0, 10.0, 0.0]) / 20), np.ones(4))
    assert rejection_bandwidth_hz(s) == pytest.approx(10 ** (math.log10(2) + 0.5 * math.log10(2)), rel=1e-9)
    assert rejection_bandwidth_hz(Sensitivity(f, np.full(4, 2.0 + 0j), np.ones(4))) is None


def _sitl(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "sitl", "rejection", *argv], cwd=REPO, capture_output=True,
                          text=True, timeout=900)


def test_sitl_rejection_flies_the_vehicle_and_writes_its_document(tmp_path: Path):
    fig = tmp_path / "s.png"
    res = _sitl("--controller", "rdcdrc", "--axis", "roll", "--freq", "1", "--freq", "5", "--freq", "20",
                "--noise", "0.005", "--noise", "0.02", "--duration-s", "2", "--figure", str(fig), "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    roll = doc["sensitivity"]["roll"]
    assert roll["freq_hz"] == pytest.approx([1.0, 5.0, 20.0], rel=1e-3) and not roll["diverged"]
    assert len(roll["s_db"]) == 3 and all(math.isfinite(x) for x in roll["s_db"])
    assert roll["peak_db"] >= max(roll["s_db"]) - 1e-3
    pts = doc["noise_sweep"]["points"]
    assert [p["gyro_noise_rad_s"] for p in pts] == [0.005, 0.02]
    # more gyro noise, more chatter: the same seed's draws scaled by 4
    assert all(p["seeds"] == 1 and p["diverged"] == 0 for p in pts)
    assert all(b > a for a, b in zip(pts[0]["chatter_rms_rad_s2"], pts[1]["chatter_rms_rad_s2"], strict=True))
    assert fig.stat().st_size > 10_000
    assert "peak |S| dB" in res.stderr


@pytest.mark.parametrize(("argv", "words"), [
    (["--controller", "nope"], "unknown controller"),
    (["--controller", "pid", "--freq", "3"], "at least two frequencies"),
    (["--controller", "pid", "--freq", "3", "--freq", "300"], "--freq"),
    (["--controller", "pid", "--noise", "-1"], "--noise -1"),
    (["--controller", "pid", "--amplitude", "0"], "--amplitude 0"),
])
def test_bad_input_is_one_line_and_exit_2(argv: list[str], words: str):
    res = _sitl(*argv)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in res.stderr


STUDY = """\
[[rejection]]
controllers = ["pid", "rdcdrc"]
axis = "roll"
freqs_hz = [1, 5, 20]
noise = [0.005]
duration_s = 2.0
"""


def test_a_rejection_entry_of_a_study_file_parses_and_each_row_gets_its_command(tmp_path: Path):
    from sitl.studies.study import parse_study, rejection_section

    spec = parse_study(STUDY, str(tmp_path / "s.toml"))
    (r,) = spec.rejections
    assert r.controllers == ("pid", "rdcdrc") and r.freqs_hz == (1.0, 5.0, 20.0) and r.noise == (0.005,)
    assert r.line == 1
    doc = {"controller": "pid", "amplitude_rad_s2": 5.0,
           "sensitivity": {"roll": {"peak_db": 4.5, "peak_hz": 5.0, "rejection_bandwidth_hz": 3.0,
                                    "max_angle_deg": 0.6, "saturation_pct": 0.0, "diverged": False}},
           "noise_sweep": {"scenario": "paper-2", "duration_s": 2.0, "seeds": [1],
                           "points": [{"gyro_noise_rad_s": 0.005, "chatter_rms_rad_s2": [1.0, 2.0, 3.0],
                                       "rms_error_true_deg": [0.1, 0.2, 0.3], "diverged": 0, "seeds": 1}]}}
    sec = rejection_section(r, [doc], None)
    peaks, sweep = sec.tables
    assert peaks.rows[0][:4] == ("pid", "roll", "4.5", "5")
    assert peaks.command(0).startswith("sitl rejection --controller pid --axis roll")
    assert "--noise 0 " in peaks.command(0)
    assert sweep.rows[0][1] == "0.005" and "--noise 0.005" in sweep.command(0)


@pytest.mark.parametrize(("text", "words"), [
    ("[[rejection]]\naxis = \"roll\"\n", "s.toml:1: [[rejection]] 1 controllers"),
    ("[[rejection]]\ncontrollers = [\"pid\"]\nnoise = \"x\"\n", "s.toml:3: [[rejection]] 1 noise"),
    ("[[rejection]]\ncontrollers = [\"pid\"]\nfreq = [1]\n", "unknown key; did you mean 'freqs_hz'?"),
])
def test_faults_of_a_rejection_entry_name_the_file_and_line(tmp_path: Path, text: str, words: str):
    from sitl.studies.study import StudyError, parse_study

    with pytest.raises(StudyError) as exc:
        parse_study(text, "s.toml")
    assert words in str(exc.value)


def test_sitl_study_with_a_rejection_entry_writes_its_figure_and_tables(tmp_path: Path):
    (tmp_path / "s.toml").write_text(STUDY)
    res = subprocess.run([sys.executable, "-m", "sitl", "study", "s.toml", "--out", "out"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    page = (tmp_path / "out" / "report.html").read_text()
    assert "Rejection 1: pid, rdcdrc, roll" in page and "Gyro-noise sweep" in page
    assert "sitl rejection --controller rdcdrc --axis roll" in page
    assert "data:image/png;base64," in page
    doc = json.loads((tmp_path / "out" / "rejection-1.json").read_text())
    assert [d["controller"] for d in doc["rejection"]] == ["pid", "rdcdrc"]
