"""Closed-loop behaviour of the three controllers on the simulated rig (issue: flight-control core).

What each run must show whatever the controller: loads move the attitude when they hang
and not before, steps are tracked, runs repeat from their seed, bad measurements are held.
How large the errors are is pinned by tests/test_regression.py; why the disturbance is
rejected, by tests/test_mechanisms.py. No test here compares one controller with another.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from offline_runs import selected_params

from protocol.mapping import wrap_pi_array
from protocol.params import ParamStore
from sitl.vehicle.tick import Vehicle


@pytest.fixture(scope="module", autouse=True)
def _flights_ahead(request, offline_flight):
    """The selected cases' flights, flown together on the batch stepper before the first case asks
    (run_offline's floats: tests/test_batch.py, tests/test_regression.py)."""
    offline_flight.prefetch(
        [("paper-2", p["controller"], "paper", 1, None)
         for p in selected_params(request, "test_scenario2_loads_move_the_attitude_when_applied")]
        + [("paper-1", p["controller"], "paper", 1, None)
           for p in selected_params(request, "test_scenario1_every_step_tracked_within_1deg_in_under_2s")],
        batch=True)


def settling_times_s(t_s: np.ndarray, eta_rad: np.ndarray, eta_ref_rad: np.ndarray,
                     band_deg: float = 1.0) -> list[tuple[int, float, float]]:
    """For every step of the reference (a jump of 1 deg or more on one axis): (axis, step time s,
    time after it until that axis's |error| stays within band_deg up to the next step on any axis)."""
    err = np.degrees(eta_rad - eta_ref_rad)
    err[:, 2] = np.degrees(wrap_pi_array(eta_rad[:, 2] - eta_ref_rad[:, 2]))
    jumps = [np.nonzero(np.abs(np.degrees(np.diff(eta_ref_rad[:, ax]))) >= 1.0)[0] + 1 for ax in range(3)]
    ends = np.unique(np.concatenate(jumps + [np.array([len(t_s)])]))
    out = []
    for ax in range(3):
        for start in jumps[ax]:
            end = int(ends[np.searchsorted(ends, start, side="right")])
            outside = np.nonzero(np.abs(err[start:end, ax]) > band_deg)[0]
            if len(outside) == 0:
                settle = 0.0
            elif start + outside[-1] + 1 >= end:
                settle = math.inf
            else:
                settle = float(t_s[start + outside[-1] + 1] - t_s[start])
            out.append((ax, float(t_s[start]), settle))
    return sorted(out, key=lambda x: x[1])


@pytest.mark.parametrize("controller", ["pid", "cdrc", "rdcdrc"])
def test_scenario2_loads_move_the_attitude_when_applied(offline_flight, controller):
    """The roll weight hangs at 10 s, the pitch weight at 15 s: errors appear then, not before."""
    r = offline_flight("paper-2", controller, batch=True)
    assert len(r.t_s) == 60_000
    e = np.degrees(np.abs(r.eta_rad - r.eta_ref_rad))
    settled_before = e[(r.t_s > 2.0) & (r.t_s < 9.99)]
    assert settled_before.max() < 0.5  # rig disturbances only (the start-up transient is over by 2 s)
    roll_hit = r.t_s[np.argmax(e[:, 0])]
    pitch_hit = r.t_s[np.argmax(e[:, 1])]
    assert 10.0 <= roll_hit < 10.6 or 20.0 <= roll_hit < 20.6
    assert 15.0 <= pitch_hit < 15.6 or 25.0 <= pitch_hit < 25.6
    # the roll weight pulls the right arm down: positive roll error right after 10 s
    i = np.argmax(r.t_s >= 10.15)
    assert r.eta_rad[i, 0] > 0.0
    # the pitch weight pulls the nose down: negative pitch right after 15 s
    j = np.argmax(r.t_s >= 15.15)
    assert r.eta_rad[j, 1] < 0.0


@pytest.mark.parametrize("controller", ["pid", "cdrc", "rdcdrc"])
def test_scenario1_every_step_tracked_within_1deg_in_under_2s(offline_flight, controller):
    r = offline_flight("paper-1", controller, batch=True)
    settling = settling_times_s(r.t_s, r.eta_rad, r.eta_ref_rad)
    assert len(settling) == 9  # three steps on each of three axes
    for axis, t_step, settle in settling:
        assert settle < 2.0, f"axis {axis} step at {t_step} s settled in {settle} s"


def test_same_seed_same_run_and_other_seed_differs():
    from offline_runs import fly_offline  # uncached: the point is to fly the same seed twice

    a = fly_offline("paper-3", "rdcdrc", seed=7, duration_s=15.0)
    b = fly_offline("paper-3", "rdcdrc", seed=7, duration_s=15.0)
    c = fly_offline("paper-3", "rdcdrc", seed=8, duration_s=15.0)
    assert len(a.eta_rad) == 15_000
    assert np.array_equal(a.eta_rad, b.eta_rad) and np.array_equal(a.eta_true_rad, b.eta_true_rad)
    assert not np.array_equal(a.eta_rad, c.eta_rad)


class _FaultySensors:
    """A sensor model that returns NaN on every 10th sample and inf on every 37th."""

    def __init__(self, inner):
        self.inner = inner
        self.n = 0

    def measure(self, eta, sigma):
        self.n += 1
        e, s = self.inner.measure(eta, sigma)
        if self.n % 10 == 0:
            e = (math.nan, e[1], e[2])
        if self.n % 37 == 0:
            s = (s[0], math.inf, s[2])
        return e, s


@pytest.mark.parametrize("ctrl_type", [0, 1, 2])
def test_non_finite_measurements_are_held_and_counted(ctrl_type):
    v = Vehicle(ParamStore({"CTRL_TYPE": ctrl_type}))
    v.set_reference((0.1, 0.0, 0.0))
    v.arm()
    v.sensors = _FaultySensors(v.sensors)
    outs = [v.tick() for _ in range(2000)]
    assert all(all(math.isfinite(x) for x in rec.control.u_D) for rec in outs)
    assert all(all(math.isfinite(x) for x in rec.eta + rec.sigma) for rec in outs)
    # 200 NaN ticks + 54 inf ticks - 5 ticks with both (multiples of 370)
    assert v.guard.rejected_count == 200 + 54 - 5
    assert abs(outs[-1].truth_eta[0] - 0.1) < math.radians(1.0)


def test_disarmed_vehicle_rests_level_and_rotors_idle():
    v = Vehicle()
    v.add_load(0.2, 0.1, 0.0, 0.0)
    recs = [v.tick() for _ in range(100)]
    assert recs[-1].truth_eta == (0.0, 0.0, 0.0)
    assert recs[-1].omega_rad_s == (150.0, 150.0, 150.0, 150.0)
    assert recs[-1].t_ns == 99_000_000
