"""The three built-in laws' arithmetic per tick (docs/controllers.md, "The built-in laws"),
marked by jit (CPython in the classes, compiled in the batch kernel).

Each function is one tick of a law after the TD's output (r1 = eta_r1, r2 = eta_r2, xi): the
outer loop, the inner loop per axis, and the updates of the law's states, in the order
docs/architecture.md, "The one tick" makes a contract. Called by sitl.control.rdcdrc, cdrc and
pid (which keep the states and the interfaces) and by the batch kernel.
"""

from __future__ import annotations

import math

from sitl.numerics.jit import jit
from sitl.numerics.observer_fns import drc_step, smo_step
from sitl.numerics.td_fns import wrap_pi

Vec3 = tuple[float, float, float]
_PI = math.pi


@jit
def wrapped_diff(a: float, b: float) -> float:
    """a - b wrapped to (-pi, pi] (the yaw error)."""
    e = a - b
    if not -_PI < e <= _PI:
        e = wrap_pi(e)
    return e


@jit
def outer_loop(eta0: float, eta1: float, eta2: float, r10: float, r11: float, r12: float,
               r20: float, r21: float, r22: float, k1: float) -> Vec3:
    """RDCDRC's and CDRC's outer loop (eq. 32): sigma_r = eta_r2 - k1 (eta - eta_r1), yaw wrapped."""
    e2 = wrapped_diff(eta2, r12)
    return (r20 - k1 * (eta0 - r10), r21 - k1 * (eta1 - r11), r22 - k1 * e2)


@jit
def rdcdrc_inner_axis(xi: float, sigma: float, r2: float, sigma_r: float, fv: float,
                      k1: float, k2: float, k3: float, delta: float, inv_delta: float, ka: float) -> float:
    """RDCDRC's inner loop on one axis (eq. 28): u_I with a = ka |fv_hat| and sat(e_sigma, delta)
    (ka = 1 is the paper's law, and 1.0 * x is x to the bit; ka = 0 switches the term off)."""
    es = sigma - sigma_r
    sg = 1.0 if es > 0.0 else (-1.0 if es < 0.0 else 0.0)
    return (xi - k1 * (sigma - r2) - k2 * es - k3 * sg
            - ka * abs(fv) * (sg if abs(es) >= delta else es * inv_delta))


@jit
def rdcdrc_law(r10: float, r11: float, r12: float, r20: float, r21: float, r22: float,
               xi0: float, xi1: float, xi2: float, eta0: float, eta1: float, eta2: float,
               s0: float, s1: float, s2: float, sh0: float, sh1: float, sh2: float,
               fv0: float, fv1: float, fv2: float, fc0: float, fc1: float, fc2: float,
               k1: float, k2: float, k3: float, delta: float, inv_delta: float, dt_s: float,
               a1_dt: float, a2_dt: float, g1: float, g2: float, k_w_dt: float, ka: float
               ) -> tuple[Vec3, Vec3, Vec3, Vec3, Vec3, Vec3]:
    """One RDCDRC tick: (sigma_r, u_I, u_D, new sigma_hat, new fv_hat, new f_c).

    The law uses the previous tick's fv_hat and f_c; u_D = u_I - f_c (eq. 29); then the SMO
    steps with u_I and sigma (eqs. 18-19) and the DRC with the new fv_hat (eq. 24).
    """
    sr0, sr1, sr2 = outer_loop(eta0, eta1, eta2, r10, r11, r12, r20, r21, r22, k1)
    u0 = rdcdrc_inner_axis(xi0, s0, r20, sr0, fv0, k1, k2, k3, delta, inv_delta, ka)
    u1 = rdcdrc_inner_axis(xi1, s1, r21, sr1, fv1, k1, k2, k3, delta, inv_delta, ka)
    u2 = rdcdrc_inner_axis(xi2, s2, r22, sr2, fv2, k1, k2, k3, delta, inv_delta, ka)
    sh, fv = smo_step(sh0, sh1, sh2, fv0, fv1, fv2, u0, u1, u2, s0, s1, s2, dt_s, a1_dt, a2_dt, g1, g2)
    fc = drc_step(fc0, fc1, fc2, fv[0], fv[1], fv[2], k_w_dt)
    return (sr0, sr1, sr2), (u0, u1, u2), (u0 - fc0, u1 - fc1, u2 - fc2), sh, fv, fc


@jit
def cdrc_law(r10: float, r11: float, r12: float, r20: float, r21: float, r22: float,
             xi0: float, xi1: float, xi2: float, eta0: float, eta1: float, eta2: float,
             s0: float, s1: float, s2: float, sh0: float, sh1: float, sh2: float,
             fh0: float, fh1: float, fh2: float, k1: float, k2: float, dt_s: float,
             a1_dt: float, a2_dt: float, g1: float, g2: float
             ) -> tuple[Vec3, Vec3, Vec3, Vec3, Vec3]:
    """One CDRC tick: (sigma_r, u_lin, u_D, new sigma_hat, new f_hat).

    The linear inner loop, u_D = u_lin - f_hat (the previous tick's estimate), then the SMO
    steps with u_D and sigma.
    """
    sr0, sr1, sr2 = outer_loop(eta0, eta1, eta2, r10, r11, r12, r20, r21, r22, k1)
    u0 = xi0 - k1 * (s0 - r20) - k2 * (s0 - sr0)
    u1 = xi1 - k1 * (s1 - r21) - k2 * (s1 - sr1)
    u2 = xi2 - k1 * (s2 - r22) - k2 * (s2 - sr2)
    d0 = u0 - fh0
    d1 = u1 - fh1
    d2 = u2 - fh2
    sh, fh = smo_step(sh0, sh1, sh2, fh0, fh1, fh2, d0, d1, d2, s0, s1, s2, dt_s, a1_dt, a2_dt, g1, g2)
    return (sr0, sr1, sr2), (u0, u1, u2), (d0, d1, d2), sh, fh


@jit
def clamp_integral(i: float, n: float, saturated: bool, lim: float) -> float:
    """PID's integrator update on one axis: frozen when saturated and growing, clamped to +-lim."""
    if saturated and abs(n) > abs(i):
        n = i
    return lim if n > lim else (-lim if n < -lim else n)


@jit
def pid_law(r10: float, r11: float, r12: float, r20: float, r21: float, r22: float,
            eta0: float, eta1: float, eta2: float, s0: float, s1: float, s2: float,
            i0: float, i1: float, i2: float, f0: float, f1: float, f2: float, primed: bool,
            sat0: bool, sat1: bool, sat2: bool,
            ap0: float, ap1: float, ap2: float, rp0: float, rp1: float, rp2: float,
            ri0: float, ri1: float, ri2: float, rd0: float, rd1: float, rd2: float,
            lim: float, alpha: float) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """One PID tick: (sigma_r, u_D, new integral, new filtered rate).

    Angle loop with the TD's rate as feed-forward (yaw wrapped); derivative of the low-passed
    measurement (zero on the first, unprimed tick, which starts the filter at the measurement);
    rate loop output with the integrator as it stands, then the integrator update.
    ri = rate_i dt, rd = rate_d / dt.
    """
    e2 = wrapped_diff(r12, eta2)
    sr0 = r20 + ap0 * (r10 - eta0)
    sr1 = r21 + ap1 * (r11 - eta1)
    sr2 = r22 + ap2 * e2
    if primed:
        d0 = alpha * (s0 - f0)
        d1 = alpha * (s1 - f1)
        d2 = alpha * (s2 - f2)
        f0, f1, f2 = f0 + d0, f1 + d1, f2 + d2
    else:
        d0 = d1 = d2 = 0.0
        f0, f1, f2 = s0, s1, s2
    er0 = sr0 - s0
    er1 = sr1 - s1
    er2 = sr2 - s2
    u = (rp0 * er0 + i0 - rd0 * d0, rp1 * er1 + i1 - rd1 * d1, rp2 * er2 + i2 - rd2 * d2)
    n = (clamp_integral(i0, i0 + ri0 * er0, sat0, lim), clamp_integral(i1, i1 + ri1 * er1, sat1, lim),
         clamp_integral(i2, i2 + ri2 * er2, sat2, lim))
    return (sr0, sr1, sr2), u, n, (f0, f1, f2)
