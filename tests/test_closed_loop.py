"""Closed-loop behaviour of the three controllers on the simulated rig (issue: flight-control core)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.params import ParamStore
from protocol.scenario import load_scenario
from sitl.offline import run_offline
from sitl.vehicle import Vehicle


@pytest.fixture(scope="module")
def paper2():
    sc = load_scenario("paper-2")
    return {c: run_offline(sc, c) for c in ("pid", "cdrc", "rdcdrc")}


@pytest.fixture(scope="module")
def paper3():
    sc = load_scenario("paper-3")
    return {c: run_offline(sc, c) for c in ("pid", "cdrc", "rdcdrc")}


@pytest.mark.parametrize("axis", [0, 1])
def test_scenario2_paper_ordering(paper2, axis):
    pid, cdrc, rd = (paper2[c].stats.max_deg[axis] for c in ("pid", "cdrc", "rdcdrc"))
    assert pid > cdrc > rd


@pytest.mark.parametrize("axis", [0, 1])
def test_scenario3_paper_ordering(paper3, axis):
    pid, cdrc, rd = (paper3[c].stats.max_deg[axis] for c in ("pid", "cdrc", "rdcdrc"))
    assert pid > cdrc > rd


def test_scenario2_rdcdrc_errors_in_paper_band(paper2):
    roll, pitch, _ = paper2["rdcdrc"].stats.max_deg
    assert 2.0 <= roll <= 6.0  # paper Table 1: 3.67
    assert 5.0 <= pitch <= 12.0  # paper Table 1: 8.11


def test_scenario2_loads_move_the_attitude_when_applied(paper2):
    """The roll weight hangs at 10 s, the pitch weight at 15 s: errors appear then, not before."""
    r = paper2["rdcdrc"]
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
def test_scenario1_every_step_tracked_within_1deg_in_under_2s(controller):
    r = run_offline(load_scenario("paper-1"), controller)
    assert len(r.settling) == 9  # three steps on each of three axes
    for axis, t_step, settle in r.settling:
        assert settle < 2.0, f"axis {axis} step at {t_step} s settled in {settle} s"


def test_same_seed_same_run_and_other_seed_differs():
    sc = load_scenario("paper-3")
    a = run_offline(sc, "rdcdrc", ParamStore({"SIM_SEED": 7}))
    b = run_offline(sc, "rdcdrc", ParamStore({"SIM_SEED": 7}))
    c = run_offline(sc, "rdcdrc", ParamStore({"SIM_SEED": 8}))
    assert np.array_equal(a.eta_rad, b.eta_rad)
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
