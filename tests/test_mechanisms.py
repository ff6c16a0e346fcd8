"""Mechanism tests: what each law's parts do under a constant load (the paper's Fig. 9 story).

Under a constant disturbance the RDCDRC's virtual channel (the SMO's f_v_hat) takes the
disturbance first and hands it to the compensation channel: f_c = k_w * integral(f_v_hat)
settles to the lumped disturbance with time constant 1/k_w (eq. 26, the low-pass) while
f_v_hat returns to zero. CDRC's observer estimates the whole lumped disturbance, and the
PID's rate integrator takes the load up. The TD reaches a step without overshoot.

These tests check mechanisms, never that one controller beats another.

Two plants:
- the ideal plant of eq. 8, sigma_dot = u_D + f with f constant, eta_dot = sigma (small
  angles: no kinematic coupling), forward Euler at 1 ms. Eq. 26 holds there exactly up to
  the observer's own convergence, so the time constant is checked on it;
- the simulated airframe (`Vehicle`): there the lumped disturbance is not constant during
  the transient (the 30 ms rotor lag makes the applied torque trail the command, and the
  10 % inertia error turns part of u_D into disturbance), so f_c first overshoots and no
  clean 1/k_w curve exists; what is checked there is where each estimate settles, which
  is computed by hand from the plant's parameters (`lumped_disturbance_rad_s2`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.params import ParamStore
from sitl.control.cdrc import CdrcController
from sitl.control.pid import PidController
from sitl.control.rdcdrc import RdcdrcController, RdcdrcGains
from sitl.vehicle.tick import Vehicle

DT_S = 0.001
TD_EVERY = 5  # TD_H / DT_S
#: a constant body torque (N m) on all three axes, small enough that no rotor clips
TORQUE_NM = (0.05, -0.04, 0.01)


# --------------------------------------------------------------------------- the ideal plant


def ideal_plant_run(k_w: float, f: tuple[float, float, float], seconds: float) -> dict[str, np.ndarray]:
    """RDCDRC (paper gains but k_w) on sigma_dot = u_D + f from rest at zero, reference zero.

    Returns per tick (after the tick's update): f_c, fv_hat, sigma_hat (the observer's
    states), and the plant's sigma and eta before the tick (the law's inputs).
    """
    values = ParamStore().as_dict()
    values["RD_KW"] = k_w
    law = RdcdrcController(RdcdrcGains.from_params(values), DT_S)
    eta = [0.0, 0.0, 0.0]
    sigma = [0.0, 0.0, 0.0]
    out: dict[str, list] = {"f_c": [], "fv_hat": [], "sigma_hat": [], "sigma": [], "eta": []}
    for k in range(int(round(seconds / DT_S))):
        out["sigma"].append(tuple(sigma))
        out["eta"].append(tuple(eta))
        u = law.update((0.0, 0.0, 0.0), (eta[0], eta[1], eta[2]), (sigma[0], sigma[1], sigma[2]),
                       k % TD_EVERY == 0).u_D
        out["f_c"].append(law.drc.f_c)
        out["fv_hat"].append(law.observer.f_hat)
        out["sigma_hat"].append(law.observer.sigma_hat)
        for i in range(3):
            eta[i] += DT_S * sigma[i]
            sigma[i] += DT_S * (u[i] + f[i])
    return {k: np.array(v) for k, v in out.items()}


F_IDEAL = (3.0, -2.0, 1.0)  # rad/s^2, one value per axis


@pytest.mark.parametrize("k_w", [2.0, 10.0])
def test_f_c_follows_the_low_pass_of_eq_26_with_time_constant_1_over_kw(k_w):
    """f_c(t) = f (1 - exp(-k_w t)): at t = 1/k_w and 3/k_w, 1 - e^-1 and 1 - e^-3 of f.

    Tolerance 0.05 of f. Eq. 26 is exact only for an exact estimate f_v_hat = f - f_c;
    the SMO (zeta = 50) needs some 20-40 ms to converge after the step (the time integral
    of its error on a step alone is 25 ms), which moves f_c by a few percent of f at
    k_w = 10 (measured: 0.03 at 1/k_w, a 0.02 overshoot at 3/k_w) and by less at
    k_w = 2. A neighbouring time constant is far outside: 2/k_w would give 0.39 at 1/k_w,
    1/(1.5 k_w) 0.78.
    """
    run = ideal_plant_run(k_w, F_IDEAL, 8.0 / k_w)
    frac = run["f_c"] / np.array(F_IDEAL)
    for n in (1, 3):
        k = int(round(n / k_w / DT_S)) - 1  # the state after the tick ending at t = n / k_w
        want = 1.0 - math.exp(-n)
        assert np.all(np.abs(frac[k] - want) <= 0.05), (n, frac[k], want)
    assert np.all(np.abs(frac[-1] - 1.0) <= 1e-3)  # settled at f after 8 time constants


def test_f_v_hat_takes_the_step_first_then_returns_to_zero():
    """The virtual channel reacts within the observer's time (tens of ms), the compensation
    channel within 1/k_w; at the end f_v_hat is back at zero and so is the attitude error.
    Measured at 50 ms: f_v_hat has peaked at 0.83 of f, f_c is at 0.26 (the ideal low-pass
    would be at 1 - exp(-0.5) = 0.39: f_c lags it by the observer's convergence)."""
    k_w = 10.0
    run = ideal_plant_run(k_w, F_IDEAL, 1.0)
    f = np.array(F_IDEAL)
    fv = run["fv_hat"] / f
    first_50ms = fv[:50]
    assert np.all(first_50ms.max(axis=0) >= 0.7)  # f_v_hat has taken most of the step in 50 ms
    assert np.all(run["f_c"][49] / f <= 1.0 - math.exp(-k_w * 0.05) + 0.01)  # f_c: no faster than eq. 26
    assert np.all(np.abs(fv[-1]) <= 1e-3)  # back to zero after 10 time constants
    assert np.all(np.degrees(np.abs(run["eta"][-1])) < 0.05)  # the attitude is back at the reference


def test_sigma_hat_tracks_sigma_on_the_ideal_plant():
    """sigma_hat after a tick predicts the next tick's sigma. Within the observer's transient
    (first 50 ms) the error stays below the plant's own excursion; afterwards it stays at
    the level of the law's switching term, k3 * dt = 0.002 rad/s per tick."""
    run = ideal_plant_run(10.0, F_IDEAL, 1.0)
    predicted = run["sigma_hat"][:-1]
    actual = run["sigma"][1:]
    err = np.abs(predicted - actual)
    assert np.all(err[:50].max(axis=0) <= 0.02)
    assert np.all(err[50:].max(axis=0) <= 0.005)
    assert np.all(np.abs(actual).max(axis=0) >= 0.002)  # sigma did move


# --------------------------------------------------------------------------- the airframe


def lumped_disturbance_rad_s2(vehicle: Vehicle, torque_Nm: tuple[float, float, float]) -> np.ndarray:
    """The lumped disturbance as u_D sees it once the vehicle has settled at level, rad/s^2.

    At rest (sigma_dot = 0, sigma = 0) the rotors' torque J_nom u_D balances the external
    torque and the rig's: J_nom u_D + tau_ext + tau_rig = 0. The law's model is
    sigma_dot = u_D + f, so f = -u_D = (tau_ext + tau_rig) / J_nom, per axis, with the
    controller's nominal inertia: the 10 % inertia error only acts while sigma_dot != 0.
    tau_rig at level is the centre-of-mass offset's gravity torque r x (0, 0, m g)
    = (m g r_y, -m g r_x, 0); friction and the gyroscopic terms vanish at rest.
    With the defaults: m g = 0.81 * 9.81 = 7.946 N, r = (2, -3, 4) mm, so
    tau_rig = (-0.0238, -0.0159, 0) N m and, for TORQUE_NM, f = (6.83, -15.23, 1.37) rad/s^2.
    """
    cfg = vehicle.config
    mg = cfg.mass_kg * cfg.gravity
    rx, ry, _ = cfg.com_offset_m
    tau_rig = (mg * ry, -mg * rx, 0.0)
    j = cfg.nominal_inertia
    return np.array([(torque_Nm[i] + tau_rig[i]) / j[i] for i in range(3)])


def disturbance_estimate(vehicle: Vehicle) -> tuple[float, float, float]:
    """What each law holds as its estimate of the lumped disturbance, rad/s^2:
    RDCDRC f_c, CDRC its observer's f_hat, PID minus its rate integrator."""
    c = vehicle.controller
    if isinstance(c, RdcdrcController):
        return c.drc.f_c
    if isinstance(c, CdrcController):
        return c.observer.f_hat
    assert isinstance(c, PidController)
    i = c.integral
    return (-i[0], -i[1], -i[2])


def fly_under_torque(ctrl: str, settle_s: float, load_s: float, torque_Nm=TORQUE_NM):
    """Arm level (reference zero, default plant and noise), settle, then apply a constant
    body torque; returns (vehicle, estimates before the load (N x 3), after, records after)."""
    v = Vehicle(ParamStore({"CTRL_TYPE": ("pid", "cdrc", "rdcdrc").index(ctrl)}))
    v.set_reference((0.0, 0.0, 0.0))
    v.arm()
    before = []
    for _ in range(int(round(settle_s / DT_S))):
        v.tick()
        before.append(disturbance_estimate(v))
    v.add_load(0.0, 0.0, 0.0, 0.0, torque_Nm)
    after, recs = [], []
    for _ in range(int(round(load_s / DT_S))):
        recs.append(v.tick())
        after.append(disturbance_estimate(v))
    return v, np.array(before), np.array(after), recs


@pytest.mark.parametrize("ctrl", ["pid", "cdrc", "rdcdrc"])
def test_disturbance_estimate_settles_to_the_lumped_disturbance(ctrl):
    """Each law's estimate (the mean over the last second) settles at the hand-computed
    (tau_ext + tau_rig) / J_nom, before the load (the rig alone) and under it.

    Tolerance 3 % + 0.05 rad/s^2: the hand value leaves out the mean of the joint friction
    over the small limit cycle the switching and the noise keep up, and the rotors'
    rectification of the command's chatter (torque goes with omega^2, the lag acts on
    omega); measured, these move the settled estimates by 0.1-2 %. An estimate relative to
    the true inertia would be 9 % off, one that missed the rig's gravity 50 % off.
    """
    v, before, after, recs = fly_under_torque(ctrl, settle_s=4.0, load_s=5.0)
    assert recs[-1].dist_torque_Nm == pytest.approx(TORQUE_NM, abs=1e-12)  # the load is what we think
    rig_only = lumped_disturbance_rad_s2(v, (0.0, 0.0, 0.0))
    loaded = lumped_disturbance_rad_s2(v, TORQUE_NM)
    for got, want in ((before[-1000:].mean(axis=0), rig_only), (after[-1000:].mean(axis=0), loaded)):
        assert np.all(np.abs(got - want) <= 0.03 * np.abs(want) + 0.05), (got, want)


def test_rdcdrc_f_v_hat_returns_to_zero_under_the_load():
    """While f_c takes the load up, the virtual channel's estimate goes up and comes back to zero."""
    v, _, _, recs = fly_under_torque("rdcdrc", settle_s=3.0, load_s=3.0)
    fv = np.array([r.control.fv_hat for r in recs])
    step = lumped_disturbance_rad_s2(v, TORQUE_NM) - lumped_disturbance_rad_s2(v, (0.0, 0.0, 0.0))
    assert np.all(np.abs(fv[:200]).max(axis=0) >= 0.5 * np.abs(step))  # it took the step first (measured 1.3-1.4)
    assert np.all(np.abs(fv[-1000:].mean(axis=0)) <= 0.01 * np.abs(step))  # and gave it back (measured 0.001)


def test_rdcdrc_sigma_hat_tracks_sigma_under_the_load():
    """On the airframe sigma_hat (the record's, a one-tick prediction) follows the measured
    rates through the load's transient: its error is a fraction of the rates' own swing.
    Looser than on the ideal plant: the observer is fed u_I, which reaches the body only
    through the 30 ms rotor lag. Measured ratio 0.29 on roll and pitch; bound 0.4."""
    _, _, _, recs = fly_under_torque("rdcdrc", settle_s=3.0, load_s=1.0)
    sigma = np.array([r.sigma for r in recs])
    sigma_hat = np.array([r.control.sigma_hat for r in recs])
    err_rms = np.sqrt(np.mean((sigma_hat - sigma) ** 2, axis=0))
    swing_rms = np.sqrt(np.mean(sigma**2, axis=0))
    assert np.all(err_rms[:2] <= 0.4 * swing_rms[:2]), (err_rms, swing_rms)
    # yaw barely moves (the yaw torque is small): there the error is at the noise level
    assert err_rms[2] <= 3.0 * ParamStore()["SIM_GYRO_NOISE"]


@pytest.mark.parametrize("ref_deg", [10.0, -25.0, 2.0])
def test_td_reaches_a_step_monotonically_without_overshoot(ref_deg):
    """The vehicle's eta_r1 for a roll step (TD stepped every 5 ms, linear between steps).

    The discrete fhan with h0 >= h reaches a step without overshoot: eta_r1 moves towards
    the reference monotonically and stops on it (to float precision, 1e-9 rad), its
    acceleration xi stays within r0, and it takes at least the time full acceleration r0
    from rest needs to cover 98 % of the step, sqrt(2 * 0.98 |step| / r0).
    """
    v = Vehicle(ParamStore({"CTRL_TYPE": 2}))
    r0 = v.params["TD_R0"]
    v.arm()
    ref = math.radians(ref_deg)
    v.set_reference((ref, 0.0, 0.0))
    recs = [v.tick() for _ in range(3000)]
    r1 = np.array([r.control.eta_r1[0] for r in recs]) * math.copysign(1.0, ref)
    xi = np.array([r.control.xi[0] for r in recs])
    assert np.all(np.diff(r1) >= -1e-12)
    assert r1.max() <= abs(ref) + 1e-9
    assert abs(r1[-1] - abs(ref)) <= 1e-9
    assert np.abs(xi).max() <= r0 + 1e-12
    t98 = np.argmax(r1 >= 0.98 * abs(ref)) * DT_S
    assert t98 >= math.sqrt(2.0 * 0.98 * abs(ref) / r0)
    assert t98 < 1.0
    # the other axes were not disturbed
    assert all(r.control.eta_r1[1] == 0.0 and r.control.eta_r1[2] == 0.0 for r in recs)
