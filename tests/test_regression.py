"""Regression figures: max |error| per axis of paper-2 offline, every controller, both presets, three seeds.

A guard against unnoticed changes to the law, the plant or the runner, not a claim about
which controller is better: the stored figures are what this code produced when they
were last regenerated, whatever they show.

Runs: seed 1 flies the whole 60 s paper-2; seeds 2 and 3 fly it cut to 30 s. The loads
hang from 10 s to 20 s and from 15 s to 25 s, so the roll and pitch peaks (at a load's
attaching or release) lie inside the first 30 s and the rest is reference-zero hover
(yaw's peak is noise-level and may come later: within the tolerance, checked below).

The cases fly on the batch stepper (offline_runs.fly_batch: all 18 in about 1.3 s of CPU, against
about 30 s through run_offline one by one), whose runs are run_offline's float for float
(tests/test_batch.py); one case is flown through run_offline too and must give the batch's
figures to the bit (test_the_offline_runner_gives_the_batchs_figure_to_the_bit), so the stored
figures guard the runner as well.

Tolerance: |now - stored| <= 2 % of stored + 0.05 deg per axis. A run is a pure
function of its inputs and seed (bit for bit on one machine); the tolerance absorbs
float-level differences (a refactor that reorders arithmetic, another libm) and nothing
that moves a peak error by more than 2 %.

Regenerate after an intended change: RDCDRC_UPDATE_REGRESSION=1 pytest tests/test_regression.py
(then review the diff of tests/data/regression.json and say why the figures moved).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from offline_runs import selected_params

from protocol.results import AXIS_NAMES

DATA = Path(__file__).with_name("data") / "regression.json"
UPDATE = os.environ.get("RDCDRC_UPDATE_REGRESSION") == "1"

SCENARIO = "paper-2"
CONTROLLERS = ("pid", "cdrc", "rdcdrc")
PRESETS = ("paper", "tuned")
SEEDS = (1, 2, 3)
#: seed -> duration flown (None: the scenario's own 60 s)
DURATION_S = {1: None, 2: 30.0, 3: 30.0}
REL_TOL = 0.02
ABS_TOL_DEG = 0.05

CASES = [(c, p, s) for c in CONTROLLERS for p in PRESETS for s in SEEDS]


@pytest.fixture(scope="module", autouse=True)
def _flights_ahead(request, offline_flight):
    """The selected cases' flights, flown side by side before the first case asks."""
    keys = [(SCENARIO, p["controller"], p["preset"], p["seed"], DURATION_S[p["seed"]])
            for p in selected_params(request, "test_max_abs_error_matches_the_stored_figure")]
    for p in selected_params(request, "test_cutting_paper2_at_30s_keeps_its_peaks"):
        keys += [(SCENARIO, p["controller"], "paper", 1, None), (SCENARIO, p["controller"], "paper", 1, 30.0)]
    offline_flight.prefetch(keys, batch=True)


def case_key(controller: str, preset: str, seed: int) -> str:
    d = DURATION_S[seed]
    return f"{SCENARIO}/{'full' if d is None else f'{d:g}s'}/{controller}/{preset}/seed{seed}"


def _load() -> dict:
    if not DATA.exists():
        return {"runs": {}}
    return json.loads(DATA.read_text())


@pytest.fixture(scope="module")
def stored():
    doc = _load()
    yield doc
    if UPDATE:
        _write(doc["runs"])


def _write(runs: dict) -> None:
    """The data file: a header, then one line per run (so a regeneration's diff reads run by run)."""
    about = ("Max |error| (deg) per axis of offline flights (the estimate minus the raw setpoint held, "
             "from arming); made by RDCDRC_UPDATE_REGRESSION=1 pytest tests/test_regression.py")
    lines = [f'  {json.dumps(k)}: {json.dumps(runs[k])}' for k in sorted(runs)]
    DATA.parent.mkdir(exist_ok=True)
    DATA.write_text("{\n" + f'"about": {json.dumps(about)},\n'
                    + f'"tolerance": {json.dumps({"rel": REL_TOL, "abs_deg": ABS_TOL_DEG})},\n'
                    + '"runs": {\n' + ",\n".join(lines) + "\n}}\n")


def test_data_file_covers_exactly_the_cases(stored):
    if UPDATE:
        pytest.skip("regenerating")
    assert set(stored["runs"]) == {case_key(*c) for c in CASES}
    assert stored["tolerance"] == {"rel": REL_TOL, "abs_deg": ABS_TOL_DEG}


@pytest.mark.parametrize(("controller", "preset", "seed"), CASES)
def test_max_abs_error_matches_the_stored_figure(stored, offline_flight, controller, preset, seed):
    flight = offline_flight(SCENARIO, controller, preset, seed, DURATION_S[seed], batch=True)
    got = dict(zip(AXIS_NAMES, flight.max_abs_error_deg))
    key = case_key(controller, preset, seed)
    if UPDATE:
        stored["runs"][key] = {"max_abs_error_deg": {a: round(v, 6) for a, v in got.items()}}
        return
    assert key in stored["runs"], f"no stored figure for {key}: regenerate with RDCDRC_UPDATE_REGRESSION=1"
    want = stored["runs"][key]["max_abs_error_deg"]
    for axis in AXIS_NAMES:
        tol = REL_TOL * abs(want[axis]) + ABS_TOL_DEG
        assert abs(got[axis] - want[axis]) <= tol, (
            f"{key} {axis}: max |error| {got[axis]:.4f} deg, stored {want[axis]:.4f} deg (tolerance {tol:.4f})")


@pytest.mark.parametrize("controller", ["pid", "rdcdrc"])
def test_cutting_paper2_at_30s_keeps_its_peaks(offline_flight, controller):
    """The choice above: the 30 s cut of seed 1 gives the full run's figures within the tolerance."""
    full = offline_flight(SCENARIO, controller, "paper", 1, None, batch=True).max_abs_error_deg
    cut = offline_flight(SCENARIO, controller, "paper", 1, 30.0, batch=True).max_abs_error_deg
    assert cut[0] == full[0] and cut[1] == full[1]  # roll and pitch peaks: exactly the same ticks
    assert abs(cut[2] - full[2]) <= REL_TOL * full[2] + ABS_TOL_DEG


def test_the_offline_runner_gives_the_batchs_figure_to_the_bit(offline_flight):
    """One stored case through run_offline (the link path, the vehicle's tick): the batch's floats
    exactly, and its arrays too, so every stored figure is the runner's."""
    runner = offline_flight(SCENARIO, "cdrc", "tuned", 3, DURATION_S[3])
    batch = offline_flight(SCENARIO, "cdrc", "tuned", 3, DURATION_S[3], batch=True)
    assert runner.max_abs_error_deg == batch.max_abs_error_deg
    for a, b in ((runner.t_s, batch.t_s), (runner.eta_rad, batch.eta_rad), (runner.eta_ref_rad, batch.eta_ref_rad),
                 (runner.eta_true_rad, batch.eta_true_rad)):
        assert a.shape == b.shape and np.array_equal(a, b)
