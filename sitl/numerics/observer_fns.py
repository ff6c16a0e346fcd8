"""The sliding mode observer's and the DRC's arithmetic (paper eqs. 18-19, 24),
marked by jit (CPython in the classes, compiled in the batch kernel).

Forward Euler at the control period. Called by sitl.control.observer, the laws of
sitl.numerics.law_fns and, through them, the batch kernel.
"""

from __future__ import annotations

import math

from sitl.numerics.jit import jit

Vec3 = tuple[float, float, float]


@jit
def theta(x: float, gamma: float) -> float:
    """Theta(x, gamma) = |x|^gamma sign(x), with Theta(0, gamma) = 0 for every gamma >= 0."""
    if x == 0.0:
        return 0.0
    return math.copysign(abs(x) ** gamma, x)


@jit
def smo_axis(sigma_hat: float, f_hat: float, u: float, sigma: float, dt_s: float, a1_dt: float, a2_dt: float,
             g1: float, g2: float) -> tuple[float, float]:
    """One axis of one SMO step: the new (sigma_hat, f_hat).

    a1_dt = 2 zeta dt, a2_dt = zeta^2 dt; g1, g2 the Theta exponents. Theta(e, g) =
    |e|^g sign(e), zero at e == 0 (also when g2 == 0, d == -1).
    """
    e = sigma - sigma_hat
    if e != 0.0:
        m = abs(e)
        return (sigma_hat + dt_s * (u + f_hat) + a1_dt * math.copysign(m**g1, e),
                f_hat + a2_dt * math.copysign(m**g2, e))
    return sigma_hat + dt_s * (u + f_hat), f_hat


@jit
def smo_step(sh0: float, sh1: float, sh2: float, f0: float, f1: float, f2: float, u0: float, u1: float, u2: float,
             s0: float, s1: float, s2: float, dt_s: float, a1_dt: float, a2_dt: float, g1: float, g2: float
             ) -> tuple[Vec3, Vec3]:
    """One three-axis SMO step with input u (rad/s^2) and measured rates s (rad/s):
    the new (sigma_hat, f_hat)."""
    n0, m0 = smo_axis(sh0, f0, u0, s0, dt_s, a1_dt, a2_dt, g1, g2)
    n1, m1 = smo_axis(sh1, f1, u1, s1, dt_s, a1_dt, a2_dt, g1, g2)
    n2, m2 = smo_axis(sh2, f2, u2, s2, dt_s, a1_dt, a2_dt, g1, g2)
    return (n0, n1, n2), (m0, m1, m2)


@jit
def drc_step(c0: float, c1: float, c2: float, fv0: float, fv1: float, fv2: float, k_w_dt: float) -> Vec3:
    """One DRC Euler step (eq. 24): f_c += k_w dt fv_hat."""
    return (c0 + k_w_dt * fv0, c1 + k_w_dt * fv1, c2 + k_w_dt * fv2)

