"""Tracking differentiator, sliding mode observer and DRC against hand-computed numbers.

Unless a test says otherwise the TD uses the paper's r0 = 10 rad/s^2, h0 = 0.1 s,
h = 0.005 s, so d1 = r0 h0^2 = 10 * 0.01 = 0.1.
"""

from __future__ import annotations

import math

import pytest

from protocol.mapping import wrap_pi
from sitl.control.observer import DisturbanceRejectionCompensator, SlidingModeObserver, theta
from sitl.control.td import TrackingDifferentiator, fhan, sign

R0 = 10.0
H0 = 0.1
H = 0.005
DT = 0.001


# --------------------------------------------------------------------------- fhan


def test_sign_is_zero_at_zero():
    assert sign(0.0) == 0.0
    assert sign(-0.0) == 0.0
    assert sign(1e-300) == 1.0
    assert sign(-1e-300) == -1.0


def test_fhan_linear_region_positive():
    # x1 = 0.05, x2 = 0.2: a0 = h0 x2 = 0.02, y = x1 + a0 = 0.07, |y| <= d1 = 0.1.
    # a1 = sqrt(0.1 (0.1 + 8 * 0.07)) = sqrt(0.066) = 0.256905
    # a2 = 0.02 + (0.256905 - 0.1) / 2 = 0.0984525
    # sy = (sign(0.17) - sign(-0.03)) / 2 = (1 + 1) / 2 = 1
    # a = (0.02 + 0.07 - 0.0984525) * 1 + 0.0984525 = 0.09   (= a0 + y)
    # sa = (sign(0.19) - sign(-0.01)) / 2 = 1
    # fhan = -10 (0.09 / 0.1 - 1) * 1 - 10 * 1 = 1 - 10 = -9
    assert fhan(0.05, 0.2, R0, H0) == pytest.approx(-9.0, abs=1e-12)


def test_fhan_linear_region_negative():
    # x1 = -0.03, x2 = -0.1: a0 = -0.01, y = -0.04, |y| <= d1.
    # a1 = sqrt(0.1 (0.1 + 0.32)) = 0.204939; a2 = -0.01 - (0.204939 - 0.1) / 2 = -0.0624695
    # sy = (sign(0.06) - sign(-0.14)) / 2 = 1; a = a0 + y = -0.05
    # sa = (sign(0.05) - sign(-0.15)) / 2 = 1
    # fhan = -10 (-0.05 / 0.1 - (-1)) - 10 (-1) = -10 * 0.5 + 10 = 5
    assert fhan(-0.03, -0.1, R0, H0) == pytest.approx(5.0, abs=1e-12)


def test_fhan_far_positive_saturates_at_minus_r0():
    # x1 = 1, x2 = 0: a0 = 0, y = 1 > d1.
    # a1 = sqrt(0.1 (0.1 + 8)) = sqrt(0.81) = 0.9; a2 = 0 + 1 * (0.9 - 0.1) / 2 = 0.4
    # sy = (sign(1.1) - sign(0.9)) / 2 = 0, so a = a2 = 0.4 > d1
    # sa = (sign(0.5) - sign(0.3)) / 2 = 0; fhan = -r0 sign(0.4) = -10
    assert fhan(1.0, 0.0, R0, H0) == -10.0


def test_fhan_far_negative_saturates_at_plus_r0():
    # Mirror of the case above: y = -1, a2 = -0.4, sy = 0, sa = 0, fhan = -10 * (-1) = +10.
    assert fhan(-1.0, 0.0, R0, H0) == 10.0


def test_fhan_far_y_with_moving_state():
    # x1 = 0.5, x2 = 1: a0 = 0.1, y = 0.6 > d1.
    # a1 = sqrt(0.1 (0.1 + 4.8)) = sqrt(0.49) = 0.7; a2 = 0.1 + (0.7 - 0.1) / 2 = 0.4
    # sy = 0 so a = 0.4 > d1, sa = 0: fhan = -10
    assert fhan(0.5, 1.0, R0, H0) == -10.0


def test_fhan_far_y_but_small_a():
    # x1 = 1.35, x2 = -3.5: a0 = -0.35, y = 1.0 > d1, so sy = 0 and a = a2.
    # a1 = 0.9 (as above); a2 = -0.35 + (0.9 - 0.1) / 2 = 0.05, |a| <= d1
    # sa = (sign(0.15) - sign(-0.05)) / 2 = 1
    # fhan = -10 (0.05 / 0.1 - 1) * 1 - 10 * 1 = 5 - 10 = -5
    assert fhan(1.35, -3.5, R0, H0) == pytest.approx(-5.0, abs=1e-9)


def test_fhan_at_origin_and_on_the_boundary():
    # y = 0: a0 = 0, a1 = d1, a2 = 0, sy = 1, a = 0, sign(a) = 0: fhan = -10 (0 - 0) - 0 = 0.
    assert fhan(0.0, 0.0, R0, H0) == 0.0
    # y = d1 = 0.1 (x1 = 0.1, x2 = 0): a1 = sqrt(0.1 * 0.9) = 0.3, a2 = (0.3 - 0.1) / 2 = 0.1,
    # sy = (sign(0.2) - sign(0)) / 2 = 0.5, a = (0.1 - 0.1) * 0.5 + 0.1 = 0.1, and with
    # sa = 0.5: fhan = -10 (1 - 1) * 0.5 - 10 = -10; the two branches meet here.
    assert fhan(0.1, 0.0, R0, H0) == pytest.approx(-10.0, abs=1e-9)


def test_fhan_bounded_by_r0_and_odd():
    for x1 in (-3.0, -0.2, -0.05, 0.0, 0.01, 0.3, 2.0):
        for x2 in (-5.0, -0.3, 0.0, 0.4, 6.0):
            v = fhan(x1, x2, R0, H0)
            assert abs(v) <= R0 + 1e-12
            assert fhan(-x1, -x2, R0, H0) == pytest.approx(-v, abs=1e-12)


# --------------------------------------------------------------------------- TD


def test_td_one_step_from_known_state():
    td = TrackingDifferentiator(R0, H0, H)
    td.set_state((0.0, 0.05, 0.5), (0.0, 0.2, 1.0))
    td.step((1.0, 0.0, 0.0))
    # roll:  xi = fhan(0 - 1, 0) = +10;     x1 = 0 + 0.005 * 0 = 0;        x2 = 0 + 0.005 * 10 = 0.05
    # pitch: xi = fhan(0.05 - 0, 0.2) = -9; x1 = 0.05 + 0.005 * 0.2 = 0.051; x2 = 0.2 - 0.005 * 9 = 0.155
    # yaw:   xi = fhan(0.5 - 0, 1) = -10;   x1 = 0.5 + 0.005 * 1 = 0.505;   x2 = 1 - 0.005 * 10 = 0.95
    assert td.xi == pytest.approx((10.0, -9.0, -10.0), abs=1e-12)
    assert td.eta_r1 == pytest.approx((0.0, 0.051, 0.505), abs=1e-12)
    assert td.eta_r2 == pytest.approx((0.05, 0.155, 0.95), abs=1e-12)
    # Two 1 ms ticks later: x1 + x2 * 0.002 = (0.0001, 0.05131, 0.5069); x2 and xi held.
    r1, r2, xi = td.output(2, DT)
    assert r1 == pytest.approx((0.0001, 0.05131, 0.5069), abs=1e-12)
    assert r2 == td.eta_r2
    assert xi == td.xi
    # Right at the step (0 ticks) the output is the state itself.
    assert td.output(0, DT) == (td.eta_r1, td.eta_r2, td.xi)


def test_td_tick_counts_ticks_between_steps():
    td = TrackingDifferentiator(R0, H0, H)
    td.set_state((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    ref = (0.0, 0.0, 0.0)
    # Step: xi = fhan(0, 1) ... x1 = 0 + 0.005 * 1 = 0.005 (old x2 used for x1).
    r1, _, _ = td.tick(ref, True, DT)
    assert r1[0] == pytest.approx(0.005)
    x2 = td.eta_r2[0]
    for k in range(1, 5):
        r1, r2, _ = td.tick(ref, False, DT)
        assert r1[0] == pytest.approx(0.005 + x2 * k * DT)
        assert r2[0] == x2
    # A caller that forgets to step: the advance stops at one TD period h.
    for _ in range(10):
        r1, _, _ = td.tick(ref, False, DT)
    assert r1[0] == pytest.approx(0.005 + x2 * H)


def test_td_converges_to_step_without_overshoot():
    td = TrackingDifferentiator(R0, H0, H)
    ref = math.radians(10.0)
    peak = 0.0
    settle_s = None
    for k in range(600):  # 3 s of 5 ms steps
        td.step((ref, -ref, 0.0))
        x = td.eta_r1[0]
        peak = max(peak, x)
        if settle_s is None and abs(x - ref) < 0.01 * ref:
            settle_s = (k + 1) * H
        # The TD's acceleration is bounded by r0.
        assert abs(td.xi[0]) <= R0 + 1e-12
    assert settle_s is not None and settle_s < 1.0
    assert peak <= ref * 1.001  # no overshoot beyond 0.1 %
    assert td.eta_r1[0] == pytest.approx(ref, abs=1e-6)
    assert td.eta_r1[1] == pytest.approx(-ref, abs=1e-6)
    assert abs(td.eta_r2[0]) < 1e-6
    assert td.eta_r1[2] == 0.0 and td.eta_r2[2] == 0.0


def test_td_yaw_reference_crossing_180_deg_takes_the_short_way():
    # Yaw from +179 deg to -179 deg must move +2 deg through 180, exactly as roll does
    # for a plain 0 -> +2 deg step.
    td = TrackingDifferentiator(R0, H0, H)
    start = math.radians(179.0)
    td.set_state((0.0, 0.0, start), (0.0, 0.0, 0.0))
    ref = (math.radians(2.0), 0.0, math.radians(-179.0))
    for _ in range(400):
        td.step(ref)
        yaw = td.eta_r1[2]
        assert -math.pi < yaw <= math.pi  # kept on (-pi, pi]
        assert td.eta_r2[2] >= -1e-9  # never whips round the negative way
        assert wrap_pi(yaw - start) == pytest.approx(td.eta_r1[0], abs=1e-9)
        assert td.eta_r2[2] == pytest.approx(td.eta_r2[0], abs=1e-9)
    assert wrap_pi(td.eta_r1[2] - math.radians(-179.0)) == pytest.approx(0.0, abs=1e-6)


def test_td_reset_and_set_gains():
    td = TrackingDifferentiator(R0, H0, H)
    td.step((1.0, 1.0, 1.0))
    td.step((1.0, 1.0, 1.0))
    td.set_gains(20.0, 0.05, 0.01)
    assert td.eta_r2 != (0.0, 0.0, 0.0)  # set_gains keeps the state
    td.reset()
    assert td.eta_r1 == td.eta_r2 == td.xi == (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- SMO


def test_theta():
    # Theta(x, g) = |x|^g sign(x): Theta(-0.0625, 0.5) = -0.25, Theta(0.0625, 0.75) = 0.125.
    assert theta(-0.0625, 0.5) == pytest.approx(-0.25)
    assert theta(0.0625, 0.75) == pytest.approx(0.125)
    assert theta(0.0, 0.0) == 0.0  # sign(0) = 0, also for gamma = 0
    assert theta(-3.0, 0.0) == -1.0


def test_smo_gains_and_exponents():
    smo = SlidingModeObserver(50.0, -0.1, DT)
    # alpha1 = 2 * 50 = 100, alpha2 = 50^2 = 2500,
    # exponents 1 / (1 + 0.1) = 0.90909, (1 - 0.1) / (1 + 0.1) = 0.81818.
    assert smo.alpha1 == 100.0 and smo.alpha2 == 2500.0
    assert smo.exponents == pytest.approx((1.0 / 1.1, 0.9 / 1.1))


def test_smo_one_step_hand_computed():
    # zeta = 10 (alpha1 = 20, alpha2 = 100), d = -1/3: exponents 1/(1 + 1/3) = 0.75 and
    # (1 - 1/3)/(1 + 1/3) = 0.5, so |0.0625|^0.75 = 0.125 and |0.0625|^0.5 = 0.25.
    smo = SlidingModeObserver(10.0, -1.0 / 3.0, DT)
    smo.sigma_hat = (0.0, 0.5, 0.2)
    smo.f_hat = (0.0, 2.0, -1.0)
    smo.update((1.0, 1.0, -3.0), (0.0625, 0.4375, 0.2))
    # roll:  e = 0.0625 - 0 = 0.0625
    #        sigma_hat = 0 + 0.001 (1 + 0 + 20 * 0.125) = 0.0035
    #        f_hat     = 0 + 0.001 * 100 * 0.25 = 0.025
    # pitch: e = 0.4375 - 0.5 = -0.0625
    #        sigma_hat = 0.5 + 0.001 (1 + 2 - 20 * 0.125) = 0.5 + 0.0005 = 0.5005
    #        f_hat     = 2 - 0.001 * 100 * 0.25 = 1.975
    # yaw:   e = 0: no correction; sigma_hat = 0.2 + 0.001 (-3 - 1) = 0.196; f_hat = -1
    assert smo.sigma_hat == pytest.approx((0.0035, 0.5005, 0.196), abs=1e-12)
    assert smo.f_hat == pytest.approx((0.025, 1.975, -1.0), abs=1e-12)
    smo.reset()
    assert smo.sigma_hat == smo.f_hat == (0.0, 0.0, 0.0)


def test_smo_d_minus_one_is_sign_in_f_hat():
    # d = -1: exponents 0.5 and 0; Theta(e, 0) = sign(e). zeta = 10, e = 0.25:
    # sigma_hat = 0.001 (0 + 0 + 20 * 0.25^0.5) = 0.01; f_hat = 0.001 * 100 * 1 = 0.1.
    smo = SlidingModeObserver(10.0, -1.0, DT)
    smo.update((0.0, 0.0, 0.0), (0.25, 0.0, -0.25))
    assert smo.sigma_hat == pytest.approx((0.01, 0.0, -0.01))
    assert smo.f_hat == pytest.approx((0.1, 0.0, -0.1))


def test_smo_converges_to_constant_disturbance():
    # Plant sigma_dot = u + f, forward Euler at 1 ms; paper observer zeta = 50, d = -0.1.
    smo = SlidingModeObserver(50.0, -0.1, DT)
    f = (2.0, -1.5, 0.5)
    u = (1.0, 0.3, -2.0)
    sigma = [0.0, 0.0, 0.0]
    entered = [None, None, None]  # time of the last entry into the 1 % band
    for k in range(1000):
        smo.update(u, (sigma[0], sigma[1], sigma[2]))
        for i in range(3):
            sigma[i] += DT * (u[i] + f[i])
            inside = abs(smo.f_hat[i] - f[i]) <= 0.01 * abs(f[i])
            if not inside:
                entered[i] = None
            elif entered[i] is None:
                entered[i] = (k + 1) * DT
    for i in range(3):
        assert entered[i] is not None and entered[i] < 0.5, (i, entered[i])
        assert smo.f_hat[i] == pytest.approx(f[i], rel=1e-6)


# --------------------------------------------------------------------------- DRC


def test_drc_one_step():
    # f_c = k_w * integral(fv_hat dt): with k_w = 10, dt = 1 ms and fv_hat = (1, -2, 0.5)
    # f_c goes from (0.1, 0, 0) to (0.1 + 0.01, 0 - 0.02, 0 + 0.005).
    drc = DisturbanceRejectionCompensator(10.0, DT)
    drc.f_c = (0.1, 0.0, 0.0)
    drc.update((1.0, -2.0, 0.5))
    assert drc.f_c == pytest.approx((0.11, -0.02, 0.005))
    drc.set_gains(20.0)
    assert drc.f_c == pytest.approx((0.11, -0.02, 0.005))  # no jump on a gain change
    drc.reset()
    assert drc.f_c == (0.0, 0.0, 0.0)


def test_drc_with_exact_estimate_is_the_low_pass_of_eq_26():
    # With an exact estimate fv_hat = f - f_c (f_tilde = 0), eq. 26 reads
    # df_c/dt + k_w f_c = k_w f: f_c(t) = f (1 - exp(-k_w t)). Forward Euler gives
    # f (1 - (1 - k_w dt)^n), within 0.5 % of f of the continuous curve at 1 ms.
    k_w = 10.0
    f = 2.0
    drc = DisturbanceRejectionCompensator(k_w, DT)
    for n in range(1, 1001):
        c = drc.f_c[0]
        drc.update((f - c, f - c, f - c))
        assert drc.f_c[0] == pytest.approx(f * (1.0 - (1.0 - k_w * DT) ** n), rel=1e-9)
        assert abs(drc.f_c[0] - f * (1.0 - math.exp(-k_w * n * DT))) < 0.005 * f


def test_drc_and_smo_closed_loop_low_pass_on_a_step_disturbance():
    # sigma_dot = u_I - f_c + f with u_I = 0: the SMO (fed u_I) sees the virtual
    # disturbance f_v = f - f_c, and the DRC integrates its estimate. Eq. 26: f_c
    # follows f (1 - exp(-k_w t)); the observer adds a lag of about 2 / zeta = 40 ms,
    # so the match is loose during the first 0.3 s and tight afterwards.
    k_w = 10.0
    f = 2.0
    smo = SlidingModeObserver(50.0, -0.1, DT)
    drc = DisturbanceRejectionCompensator(k_w, DT)
    sigma = 0.0
    u_i = (0.0, 0.0, 0.0)
    fv_peak = 0.0
    for k in range(2000):
        f_c = drc.f_c[0]
        smo.update(u_i, (sigma, sigma, sigma))
        drc.update(smo.f_hat)
        sigma += DT * (u_i[0] - f_c + f)
        t = (k + 1) * DT
        ideal = f * (1.0 - math.exp(-k_w * t))
        err = abs(drc.f_c[0] - ideal)
        assert err < 0.2 * f
        if t >= 0.3:
            assert err < 0.03 * f
        fv = smo.f_hat[0]
        fv_peak = max(fv_peak, fv)
        if t >= 0.2:
            # fv_hat is the high-pass of eq. 27: it decays like f exp(-k_w t).
            assert fv <= 2.0 * f * math.exp(-k_w * (t - 0.05))
    assert fv_peak > 0.5 * f
    assert abs(smo.f_hat[0]) < 1e-6
    assert drc.f_c[0] == pytest.approx(f, rel=1e-6)
