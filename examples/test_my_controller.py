"""A user's regression test of their controller, on the `vehicle` fixture (docs/scripting.md).

The `vehicle` fixture comes from rdcdrc's pytest plugin (`pytest11` entry point `rdcdrc`,
module gcs.pytest_plugin): an embedded lockstep SITL for each test, configured from the
`rdcdrc_vehicle` marker, stopped when the test ends. Lockstep makes every run the same
to the last bit, so the bounds below are regression bounds, not statistics.

    python -m pytest examples/test_my_controller.py
"""

from __future__ import annotations

import math

import numpy as np
import pytest

STEP_DEG = 10.0
SETTLE_WITHIN_S = 0.8
TOLERANCE_DEG = 1.0
#: this controller's max |error| bounds under the shipped scenario 2 (deg, roll and pitch)
PAPER_2_BOUND_DEG = (5.0, 10.0)


@pytest.mark.rdcdrc_vehicle(controller="rdcdrc", preset="paper", seed=1)
def test_a_roll_step_is_tracked_within_1_deg_in_0_8_s(vehicle):
    vehicle.arm()
    vehicle.hold(0.5)  # level
    vehicle.fly_setpoints(lambda t_s: (math.radians(STEP_DEG), 0.0, 0.0), duration_s=1.5)
    flight = vehicle.disarm()

    s = flight.samples("onboard")  # the vehicle's own 1 kHz samples
    step_at = s.t_s[np.argmax(s.eta_ref_rad[:, 0] > 0)]
    error_deg = np.degrees(np.abs(s.eta_rad - s.eta_ref_rad))
    after = s.t_s >= step_at + SETTLE_WITHIN_S
    assert after.any()
    assert error_deg[after].max() < TOLERANCE_DEG


@pytest.mark.rdcdrc_vehicle(controller="rdcdrc", preset="paper", seed=1)
def test_max_error_under_scenario_2_stays_below_its_bound(vehicle):
    flight = vehicle.fly("paper-2")  # the shipped scenario 2: two hanging weights, zero reference

    assert flight.complete
    roll, pitch, _yaw = flight.max_abs_error_deg()
    assert roll < PAPER_2_BOUND_DEG[0]
    assert pitch < PAPER_2_BOUND_DEG[1]
