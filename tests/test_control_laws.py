"""RDCDRC, CDRC and PID laws on hand-worked inputs, the measurement guard, the factory,
and each controller closed around a double-integrator plant.

Hand-worked cases share one TD state, set directly and read one 1 ms tick after a TD
step (td_due False, so eta_r1 = x1 + x2 * 0.001):
  x1 = (0.1, 0.0, 3.0) rad, x2 = (0.5, 0.0, 0.0) rad/s, xi = (2.0, 0.0, 0.0) rad/s^2
  -> eta_r1 = (0.1005, 0.0, 3.0), eta_r2 = (0.5, 0, 0), xi = (2, 0, 0)
and one measurement:
  eta = (0.05, 0.0, -3.0) rad, sigma = (0.7, 0.5, -0.8) rad/s.
The yaw error eta - eta_r1 = -3 - 3 = -6 rad wraps to -6 + 2 pi = 0.283185 rad.
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from protocol import params
from protocol.params import PRESETS, ParamError, ParamStore
from sitl.control.base import ControlOutput
from sitl.control.cdrc import CdrcController, CdrcGains
from sitl.control.factory import gains_from_params, make_controller
from sitl.control.guard import MeasurementGuard
from sitl.control.pid import PidController, PidGains, lowpass_alpha
from sitl.control.rdcdrc import RdcdrcController, RdcdrcGains, sat
from sitl.control.td import TdGains, sign

DT = 0.001
TWO_PI = 2.0 * math.pi
YAW_E = -6.0 + TWO_PI  # 0.283185307...
X1 = (0.1, 0.0, 3.0)
X2 = (0.5, 0.0, 0.0)
XI = (2.0, 0.0, 0.0)
ETA = (0.05, 0.0, -3.0)
SIGMA = (0.7, 0.5, -0.8)
REF = (0.0, 0.0, 0.0)  # not used: the TD does not step on these ticks


def _paper_rdcdrc() -> RdcdrcGains:
    return RdcdrcGains.from_params({})


def _flat(out: ControlOutput) -> list[float]:
    return [v for name in ControlOutput.__slots__ for v in getattr(out, name)]


# --------------------------------------------------------------------------- sat / sign


def test_sign_and_sat_around_delta():
    delta = 0.3
    assert sign(0.0) == 0.0 and sat(0.0, delta) == 0.0
    assert sat(0.3, delta) == 1.0  # |x| >= delta: sign(x)
    assert sat(-0.3, delta) == -1.0
    assert sat(0.2999, delta) == pytest.approx(0.2999 / 0.3)  # x / delta inside
    assert sat(-0.15, delta) == pytest.approx(-0.5)
    assert sat(0.3001, delta) == 1.0
    assert sat(-5.0, delta) == -1.0
    assert sat(1e-12, delta) == pytest.approx(1e-12 / 0.3)


# --------------------------------------------------------------------------- RDCDRC


def _rdcdrc_in_state() -> RdcdrcController:
    c = RdcdrcController(_paper_rdcdrc(), DT)
    c.td.set_state(X1, X2, XI)
    c.observer.sigma_hat = SIGMA  # zero observer error: f_hat stays put this tick
    c.observer.f_hat = (1.5, -0.2, 0.0)
    c.drc.f_c = (0.8, -0.4, 0.1)
    return c


def test_rdcdrc_gains_from_param_table():
    g = _paper_rdcdrc()
    assert (g.k1, g.k2, g.k3, g.delta, g.k_w) == (3.0, 2.5, 2.0, 0.3, 10.0)
    assert (g.zeta, g.d, g.td.r0, g.td.h0, g.td.h) == (50.0, -0.1, 10.0, 0.1, 0.005)
    assert RdcdrcGains.from_params({"RD_K3": 4.0}).k3 == 4.0
    with pytest.raises(ParamError):
        RdcdrcGains.from_params({"RD_K1": -1.0})


def test_rdcdrc_inner_loop_hand_worked():
    # Paper gains k1 = 3, k2 = 2.5, k3 = 2, delta = 0.3. Previous tick's fv_hat =
    # (1.5, -0.2, 0) so a = (1.5, 0.2, 0); f_c = (0.8, -0.4, 0.1).
    c = _rdcdrc_in_state()
    out = c.update(REF, ETA, SIGMA, False)
    # Outer loop: u_O = eta_r2 - k1 e_eta
    #   roll  e = 0.05 - 0.1005 = -0.0505   -> 0.5 + 3 * 0.0505 = 0.6515
    #   pitch e = 0                         -> 0
    #   yaw   e = 0.283185 (wrapped)        -> -3 * 0.283185 = -0.849556
    assert out.sigma_r == pytest.approx((0.6515, 0.0, -3.0 * YAW_E), abs=1e-12)
    assert out.eta_r1 == pytest.approx((0.1005, 0.0, 3.0), abs=1e-12)
    # Inner loop: u_I = xi - k1 (sigma - eta_r2) - k2 e_s - k3 sign(e_s) - a sat(e_s)
    #   roll  e_s = 0.7 - 0.6515 = 0.0485 (< delta): sat = 0.0485 / 0.3 = 0.161667
    #         u_I = 2 - 3 * 0.2 - 2.5 * 0.0485 - 2 - 1.5 * 0.161667
    #             = 2 - 0.6 - 0.12125 - 2 - 0.2425 = -0.96375
    #   pitch e_s = 0.5 - 0 = 0.5 (>= delta): sat = 1
    #         u_I = 0 - 3 * 0.5 - 2.5 * 0.5 - 2 - 0.2 * 1 = -4.95
    #   yaw   e_s = -0.8 + 0.849556 = 0.049556: a = 0
    #         u_I = 0 - 3 * (-0.8) - 2.5 * 0.049556 - 2 = 2.4 - 0.123890 - 2 = 0.276110
    yaw_es = -0.8 + 3.0 * YAW_E
    u_i = (-0.96375, -4.95, 2.4 - 2.5 * yaw_es - 2.0)
    assert out.u_I == pytest.approx(u_i, abs=1e-12)
    assert u_i[2] == pytest.approx(0.276110, abs=1e-6)
    # u_D = u_I - f_c = (-0.96375 - 0.8, -4.95 + 0.4, 0.276110 - 0.1)
    assert out.u_D == pytest.approx((-1.76375, -4.55, u_i[2] - 0.1), abs=1e-12)
    # The record carries what this tick's law used (pre-update values).
    assert out.fv_hat == (1.5, -0.2, 0.0)
    assert out.gain == (1.5, 0.2, 0.0)
    assert out.f_c == (0.8, -0.4, 0.1)
    assert out.sigma_hat == SIGMA
    assert out.eta_r2 == X2 and out.xi == XI
    # Then: SMO with this tick's u_I (observer error 0, so f_hat unchanged and
    # sigma_hat = sigma + dt (u_I + f_hat)), DRC with the new f_hat: f_c += 0.01 f_hat.
    smo = c.observer
    assert smo.f_hat == (1.5, -0.2, 0.0)
    assert smo.sigma_hat == pytest.approx(
        (0.7 + DT * (u_i[0] + 1.5), 0.5 + DT * (u_i[1] - 0.2), -0.8 + DT * u_i[2]), abs=1e-15
    )
    assert c.drc.f_c == pytest.approx((0.8 + 0.015, -0.4 - 0.002, 0.1), abs=1e-15)


def test_rdcdrc_negative_rate_error_and_zero_error():
    # sigma = sigma_r exactly on roll (e_s = 0: sign and sat both 0) and a negative
    # pitch error inside the boundary layer: e_s = -0.15 -> sat = -0.5.
    c = RdcdrcController(_paper_rdcdrc(), DT)
    c.observer.sigma_hat = (0.0, -0.15, 0.0)
    c.observer.f_hat = (0.4, 1.0, 0.0)
    out = c.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, -0.15, 0.0), False)
    # roll:  u_I = 0 - 0 - 0 - 2 * 0 - 0.4 * 0 = 0
    # pitch: u_I = 0 - 3 (-0.15) - 2.5 (-0.15) - 2 (-1) - 1.0 (-0.5)
    #            = 0.45 + 0.375 + 2 + 0.5 = 3.325
    assert out.u_I == pytest.approx((0.0, 3.325, 0.0), abs=1e-12)


def test_rdcdrc_yaw_wrap_in_outer_loop():
    # eta_yaw = +179 deg, eta_r1 yaw = -179 deg: e = 358 deg wraps to -2 deg, so
    # sigma_r yaw = -k1 e = +3 * 2 deg = +6 deg/s (not -1074 deg/s).
    c = RdcdrcController(_paper_rdcdrc(), DT)
    c.td.set_state((0.0, 0.0, math.radians(-179.0)), (0.0, 0.0, 0.0))
    out = c.update(REF, (0.0, 0.0, math.radians(179.0)), (0.0, 0.0, 0.0), False)
    assert out.sigma_r[2] == pytest.approx(math.radians(6.0), abs=1e-12)
    # And the other way: eta = -179 deg, eta_r1 = +179 deg -> e = +2 deg -> -6 deg/s.
    c.td.set_state((0.0, 0.0, math.radians(179.0)), (0.0, 0.0, 0.0))
    out = c.update(REF, (0.0, 0.0, math.radians(-179.0)), (0.0, 0.0, 0.0), False)
    assert out.sigma_r[2] == pytest.approx(math.radians(-6.0), abs=1e-12)


def test_rdcdrc_set_gains_keeps_state_and_reset_zeroes():
    c = _rdcdrc_in_state()
    c.update(REF, ETA, SIGMA, True)
    before = (c.td.eta_r1, c.observer.f_hat, c.drc.f_c)
    g = RdcdrcGains.from_params({"RD_K2": 5.0, "RD_KW": 20.0})
    c.set_gains(g)
    assert c.gains is g
    assert (c.td.eta_r1, c.observer.f_hat, c.drc.f_c) == before
    assert c.drc.k_w == 20.0
    c.reset()
    z = (0.0, 0.0, 0.0)
    assert c.td.eta_r1 == c.td.eta_r2 == c.td.xi == z
    assert c.observer.f_hat == c.observer.sigma_hat == c.drc.f_c == z
    out = c.update(REF, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)
    assert _flat(out) == [0.0] * 30


def test_rdcdrc_td_step_happens_before_the_law():
    # On a td_due tick the law uses the TD state after the step: from rest towards
    # ref = 1 rad, xi = fhan(-1, 0) = +10, x1 stays 0, x2 = 0.005 * 10 = 0.05.
    c = RdcdrcController(_paper_rdcdrc(), DT)
    out = c.update((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)
    assert out.xi[0] == pytest.approx(10.0)
    assert out.eta_r2[0] == pytest.approx(0.05)
    assert out.eta_r1[0] == 0.0
    # sigma_r = 0.05; e_s = -0.05 -> u_I = 10 - 3 (0 - 0.05) - 2.5 (-0.05) + 2 = 12.275
    assert out.u_I[0] == pytest.approx(10.0 + 0.15 + 0.125 + 2.0)


# --------------------------------------------------------------------------- CDRC


def test_cdrc_hand_worked():
    g = CdrcGains.from_params({})
    assert (g.k1, g.k2, g.zeta, g.d) == (3.0, 2.5, 50.0, -0.1)
    c = CdrcController(g, DT)
    c.td.set_state(X1, X2, XI)
    c.observer.sigma_hat = SIGMA
    c.observer.f_hat = (1.5, -0.2, 0.0)
    out = c.update(REF, ETA, SIGMA, False)
    # Same outer loop as RDCDRC: sigma_r = (0.6515, 0, -0.849556).
    assert out.sigma_r == pytest.approx((0.6515, 0.0, -3.0 * YAW_E), abs=1e-12)
    # u_lin = xi - k1 (sigma - eta_r2) - k2 e_s
    #   roll  2 - 3 * 0.2 - 2.5 * 0.0485 = 2 - 0.6 - 0.12125 = 1.27875
    #   pitch 0 - 3 * 0.5 - 2.5 * 0.5 = -2.75
    #   yaw   0 + 2.4 - 2.5 * 0.049556 = 2.276110
    yaw_es = -0.8 + 3.0 * YAW_E
    u_lin = (1.27875, -2.75, 2.4 - 2.5 * yaw_es)
    assert out.u_I == pytest.approx(u_lin, abs=1e-12)
    # u_D = u_lin - f_hat = (1.27875 - 1.5, -2.75 + 0.2, 2.276110)
    assert out.u_D == pytest.approx((-0.22125, -2.55, u_lin[2]), abs=1e-12)
    assert out.fv_hat == (1.5, -0.2, 0.0)
    assert out.f_c == out.gain == (0.0, 0.0, 0.0)
    # Observer fed u_D: sigma_hat = sigma + dt (u_D + f_hat) = sigma + dt u_lin.
    assert c.observer.sigma_hat == pytest.approx(
        tuple(s + DT * u for s, u in zip(SIGMA, u_lin)), abs=1e-15
    )


def test_cdrc_observer_sees_the_whole_disturbance():
    # Hold the attitude at the reference with a constant plant disturbance f: the
    # observer, fed u_D, estimates f itself (not f minus a compensation).
    c = CdrcController(CdrcGains.from_params({}), DT)
    eta, sigma, f = [0.0] * 3, [0.0] * 3, (2.0, -1.0, 0.5)
    for k in range(1500):
        out = c.update(REF, tuple(eta), tuple(sigma), k % 5 == 0)
        for i in range(3):
            sigma[i] += DT * (out.u_D[i] + f[i])
            eta[i] += DT * sigma[i]
    assert c.observer.f_hat == pytest.approx(f, rel=1e-3)


# --------------------------------------------------------------------------- PID


def test_pid_gains_from_param_table():
    g = PidGains.from_params({})
    assert g.angle_p == (6.5, 6.5, 4.0)
    assert g.rate_p == (20.0, 20.0, 12.0)
    assert g.rate_i == (40.0, 40.0, 10.0)
    assert g.rate_d == (0.5, 0.5, 0.0)
    assert (g.int_lim, g.dterm_cutoff_hz) == (100.0, 30.0)
    assert PidGains.from_params(PRESETS["tuned"]).rate_p == tuple(  # the values: presets/tuned-pid.toml
        PRESETS["tuned"][f"MC_{a}RATE_P"] for a in ("ROLL", "PITCH", "YAW"))


def test_pid_hand_worked_two_ticks():
    c = PidController(PidGains.from_params({}), DT)
    c.td.set_state(X1, X2, XI)
    out = c.update(REF, ETA, SIGMA, False)
    # Angle loop: sigma_r = eta_r2 + P (eta_r1 - eta)
    #   roll  0.5 + 6.5 (0.1005 - 0.05) = 0.5 + 0.32825 = 0.82825
    #   pitch 0
    #   yaw   4 * wrap(3 - (-3)) = 4 * (6 - 2 pi) = -1.132741
    assert out.sigma_r == pytest.approx((0.82825, 0.0, -4.0 * YAW_E), abs=1e-12)
    # Rate loop, first tick: filter primed at the measurement (no D kick), I = 0:
    #   roll  20 (0.82825 - 0.7) = 20 * 0.12825 = 2.565
    #   pitch 20 (0 - 0.5) = -10
    #   yaw   12 (-1.132741 + 0.8) = 12 * (-0.332741) = -3.992895
    e_yaw = -4.0 * YAW_E + 0.8
    assert out.u_D == pytest.approx((2.565, -10.0, 12.0 * e_yaw), abs=1e-12)
    assert out.u_I == out.u_D
    assert out.xi == XI
    assert out.f_c == out.fv_hat == out.sigma_hat == out.gain == (0.0, 0.0, 0.0)
    # Integrator after the tick: I += I_gain dt e = (0.04 * 0.12825, 0.04 * (-0.5), 0.01 e_yaw)
    i1 = (0.04 * 0.12825, -0.02, 0.01 * e_yaw)
    assert c.integral == pytest.approx(i1, abs=1e-15)

    # Second tick: roll and pitch reported saturated; new rates (0.8, -0.5, -0.8).
    alpha = lowpass_alpha(30.0, DT)  # 1 - exp(-2 pi 30 0.001) = 1 - exp(-0.188496) = 0.1717958
    assert alpha == pytest.approx(0.1717958, abs=1e-7)
    out = c.update(REF, ETA, (0.8, -0.5, -0.8), False, (True, True, False))
    # eta_r1 roll = 0.1 + 0.5 * 0.002 = 0.101 -> sigma_r = 0.5 + 6.5 * 0.051 = 0.8315
    # roll:  e = 0.8315 - 0.8 = 0.0315; filtered rate moves alpha (0.8 - 0.7), so
    #        d(sigma_f)/dt = 0.1717958 * 0.1 / 0.001 = 17.17958 and D term = 0.5 * 17.17958
    #        u_D = 20 * 0.0315 + 0.00513 - 8.58979 = 0.63 + 0.00513 - 8.58979 = -7.95466
    #        integrating would grow I (0.00513 -> 0.00639) while saturated: held.
    # pitch: e = 0 - (-0.5) = 0.5; d(sigma_f)/dt = alpha (-0.5 - 0.5) / 0.001 = -171.7958
    #        u_D = 20 * 0.5 - 0.02 + 0.5 * 171.7958 = 10 - 0.02 + 85.8979 = 95.8779
    #        integrating shrinks |I| (-0.02 + 0.04 * 0.5 = 0): allowed although saturated.
    # yaw:   same error as before, D = 0, not saturated: u_D = 12 e_yaw + 0.01 e_yaw
    #        and I doubles.
    d_roll = alpha * 0.1 / DT
    d_pitch = alpha * -1.0 / DT
    assert out.sigma_r[0] == pytest.approx(0.8315, abs=1e-12)
    assert out.u_D == pytest.approx(
        (20 * 0.0315 + i1[0] - 0.5 * d_roll, 20 * 0.5 + i1[1] - 0.5 * d_pitch, 12.0 * e_yaw + i1[2]),
        abs=1e-9,
    )
    assert out.u_D[0] == pytest.approx(-7.95466, abs=1e-5)
    assert out.u_D[1] == pytest.approx(95.8779, abs=1e-4)
    assert c.integral == pytest.approx((i1[0], 0.0, 2.0 * i1[2]), abs=1e-15)


def test_pid_integrator_clamp():
    # Rate error 10 rad/s held for 1 s: I would reach 40 * 10 * 1 = 400, clamped to MC_RATE_INT_LIM = 100.
    c = PidController(PidGains.from_params({}), DT)
    for _ in range(1000):
        c.update(REF, (0.0, 0.0, 0.0), (-10.0, 10.0, 0.0), False)
    assert c.integral == pytest.approx((100.0, -100.0, 0.0))


def test_pid_reset():
    c = PidController(PidGains.from_params({}), DT)
    for k in range(20):
        c.update((0.2, 0.1, 0.0), (0.0, 0.0, 0.0), (0.1, 0.0, 0.0), k % 5 == 0)
    c.reset()
    assert c.integral == c.sigma_filtered == (0.0, 0.0, 0.0)
    assert c.td.eta_r1 == c.td.eta_r2 == (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- guard


def test_measurement_guard_holds_last_good_values():
    g = MeasurementGuard()
    nan, inf = float("nan"), float("inf")
    # Before any good value a bad component reads 0.
    eta, sigma = g.filter((nan, 0.1, 0.2), (0.3, inf, 0.5))
    assert eta == (0.0, 0.1, 0.2) and sigma == (0.3, 0.0, 0.5)
    assert g.rejected_count == 1 and g.rejected_components == 2
    # Good values pass through untouched.
    eta, sigma = g.filter((1.0, 2.0, 3.0), (4.0, 5.0, 6.0))
    assert eta == (1.0, 2.0, 3.0) and sigma == (4.0, 5.0, 6.0)
    assert g.rejected_count == 1
    # Then each bad component holds its own last good value.
    eta, sigma = g.filter((1.5, -inf, 3.5), (nan, nan, 6.5))
    assert eta == (1.5, 2.0, 3.5) and sigma == (4.0, 5.0, 6.5)
    assert g.rejected_count == 2 and g.rejected_components == 5
    # Large but finite values are good values, even when their sum overflows.
    eta, sigma = g.filter((1e308, 1e308, 0.0), (0.0, 0.0, 0.0))
    assert eta == (1e308, 1e308, 0.0)
    assert g.rejected_count == 2


def test_guarded_controller_never_outputs_nan():
    guard = MeasurementGuard()
    c = RdcdrcController(_paper_rdcdrc(), DT)
    nan = float("nan")
    for k in range(50):
        bad = k % 3 == 0
        eta, sigma = guard.filter((nan if bad else 0.01, 0.0, 0.0), (0.0, nan if bad else 0.02, 0.0))
        out = c.update((0.1, 0.0, 0.0), eta, sigma, k % 5 == 0)
        assert all(math.isfinite(v) for v in _flat(out))


# --------------------------------------------------------------------------- factory


@pytest.mark.parametrize(
    "ctrl_type, cls, gains_cls",
    [(0, PidController, PidGains), (1, CdrcController, CdrcGains), (2, RdcdrcController, RdcdrcGains)],
)
def test_factory_builds_each_controller_with_table_defaults(ctrl_type, cls, gains_cls):
    assert params.CONTROLLER_NAMES[ctrl_type] == cls.__name__.removesuffix("Controller").lower()
    store = ParamStore()
    c = make_controller(ctrl_type, store.as_dict())
    assert isinstance(c, cls)
    assert c.gains == gains_cls.from_params({})
    assert gains_from_params(ctrl_type, store.as_dict()) == c.gains
    # A ParamStore works as the values mapping too, and a missing name reads the default.
    assert make_controller(ctrl_type, store).gains == c.gains
    assert make_controller(ctrl_type, {}).gains == c.gains
    # set_gains takes the controller's own gains class.
    c.set_gains(gains_from_params(ctrl_type, {"TD_R0": 20.0}))
    assert c.gains.td.r0 == 20.0 and c.td.r0 == 20.0
    # set_params does the same from parameter values, keeping the states.
    c.set_params({"TD_R0": 30.0})
    assert c.gains.td.r0 == 30.0 and c.td.r0 == 30.0
    out = c.update((0.1, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)
    assert isinstance(out, ControlOutput)


def test_factory_defaults_match_the_param_table():
    g = gains_from_params(2, {})
    assert g.k1 == params.default("RD_K1") and g.zeta == params.default("RD_ZETA")
    assert g.td.h == params.default("TD_H")
    # The three laws share one TdGains, read from the same TD_* rows.
    assert gains_from_params(0, {}).td == gains_from_params(1, {}).td == g.td == TdGains(10.0, 0.1, 0.005)
    p = gains_from_params(0, {})
    assert p.rate_i[2] == params.default("MC_YAWRATE_I")


def test_factory_refuses_unknown_type():
    for bad in (3, -1, 1.5, float("nan")):
        with pytest.raises(ParamError):
            make_controller(bad, {})
        with pytest.raises(ParamError):
            gains_from_params(bad, {})
    assert isinstance(make_controller(2.0, {}), RdcdrcController)  # ParamStore stores floats


def test_gains_refuse_values_that_would_make_nan():
    g = RdcdrcGains.from_params({})
    for bad in ({"delta": 0.0}, {"d": 0.5}, {"k1": float("nan")}):
        with pytest.raises(ValueError):
            dataclasses.replace(g, **bad)
    with pytest.raises(ValueError):
        dataclasses.replace(PidGains.from_params({}), rate_p=(1.0, -1.0, 1.0))
    with pytest.raises(ValueError):
        dataclasses.replace(CdrcGains.from_params({}), zeta=0.0)
    for bad_td in ({"h0": -0.1}, {"r0": 0.0}, {"h": float("inf")}):
        with pytest.raises(ValueError):
            dataclasses.replace(g.td, **bad_td)


# --------------------------------------------------------------------------- closed loop


def _fly(controller, seconds: float = 4.0, f: float = 2.0):
    """Double integrator eta_dot = sigma, sigma_dot = u_D + f (semi-implicit Euler, 1 ms),
    10 deg step references on roll and yaw, -10 deg on pitch. Returns the largest
    angle error (deg) after t = 2 s and every output record's values."""
    ref = (math.radians(10.0), math.radians(-10.0), math.radians(10.0))
    eta = [0.0, 0.0, 0.0]
    sigma = [0.0, 0.0, 0.0]
    worst_after_2s = 0.0
    finite = True
    for k in range(int(seconds / DT)):
        out = controller.update(ref, (eta[0], eta[1], eta[2]), (sigma[0], sigma[1], sigma[2]), k % 5 == 0)
        finite = finite and all(math.isfinite(v) for v in _flat(out))
        for i in range(3):
            sigma[i] += DT * (out.u_D[i] + f)
            eta[i] += DT * sigma[i]
        if (k + 1) * DT >= 2.0:
            worst_after_2s = max(worst_after_2s, max(abs(math.degrees(eta[i] - ref[i])) for i in range(3)))
    return worst_after_2s, finite


@pytest.mark.parametrize("ctrl_type", [0, 1, 2])
def test_closed_loop_tracks_a_10_deg_step_within_1_deg_in_2_s(ctrl_type):
    c = make_controller(ctrl_type, PRESETS["paper"])
    worst, finite = _fly(c)
    assert finite
    assert worst < 1.0, f"{params.CONTROLLER_NAMES[ctrl_type]}: {worst:.3f} deg after 2 s"


@pytest.mark.parametrize("ctrl_type", [0, 1, 2])
def test_controllers_never_output_nan_on_extreme_finite_inputs(ctrl_type):
    c = make_controller(ctrl_type, {})
    values = (0.0, -0.0, 1e-300, -1e-300, 1e-9, 3.2, -3.2, 1e3, -1e3, 1e6, math.pi, -math.pi)
    n = len(values)
    for k in range(600):
        ref = (values[k % n], values[(k * 7) % n], values[(k * 5) % n])
        eta = (values[(k * 3) % n], values[(k * 11) % n], values[(k + 4) % n])
        sigma = (values[(k * 13) % n], values[(k + 1) % n], values[(k * 2) % n])
        out = c.update(ref, eta, sigma, k % 5 == 0, (k % 2 == 0, False, k % 3 == 0))
        assert all(math.isfinite(v) for v in _flat(out)), (k, out)
