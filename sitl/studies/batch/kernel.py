"""The batch tick: `sitl.vehicle.tick.Vehicle.tick` for N vehicles, compiled with numba (docs/batch.md).

One call advances every vehicle of a slice by the ticks of one chunk. The arithmetic is the
scalar path's, expression for expression and in the same order (sensors -> guard -> TD ->
law -> mixer -> motors -> rig and disturbances -> RK4), so the floats agree with the
scalar tick to the last bits the transcendental functions (atan2, asin, tanh, pow) allow.
The order inside one tick is the contract of docs/architecture.md, "The one tick".

State row S[v, :] and constants row P[v, :] use the column names below and those of
sitl.studies.batch.params.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numpy as np
from numba import njit

from sitl.studies.batch.params import (
    AP0,
    BIAS0,
    CF0,
    COUL0,
    CTRL_CDRC,
    CTRL_PID,
    DELTA,
    DRC_G,
    EFF0,
    GM0,
    INT_LIM,
    INV_DELTA,
    JN0,
    K1,
    K2,
    K3,
    MIX_INV_KF,
    MIX_INV_KT,
    MIX_INV_LKF,
    MIX_SMAX,
    MIX_SMIN,
    MOT_ALPHA,
    MOT_HI,
    MOT_KT,
    MOT_LKF,
    MOT_LO,
    PID_ALPHA,
    RB_AX,
    RB_AY,
    RB_AZ,
    RB_IX,
    RB_IY,
    RB_IZ,
    RD0,
    RI0,
    RIG_K,
    RP0,
    SMO_A1,
    SMO_A2,
    SMO_G1,
    SMO_G2,
    TD_H0,
    TD_HS,
    TD_R0,
    THRUST,
    VISC0,
)

# Columns of the state row S[v, column].
(Q0, Q1, Q2, Q3, W0, W1, W2, ROT0, ROT1, ROT2, ROT3, X10, X11, X12, X20, X21, X22, XI0, XI1, XI2,
 SH0, SH1, SH2, FH0, FH1, FH2, FC0, FC1, FC2, PI0, PI1, PI2, PF0, PF1, PF2, GE0, GE1, GE2, GS0, GS1, GS2,
 SAT0, SAT1, SAT2, PRIMED, TD_TICKS, REJECTED, N_STATE) = range(48)
#: Columns of a tick record R[v, k, column]: eta (as the law saw it), eta_ref, true eta, u_D, saturated.
REC_WIDTH = 13
_PI = math.pi
_TWO_PI = 2.0 * math.pi
_F = TypeVar("_F", bound=Callable[..., Any])


def _jit(fn: _F) -> _F:
    """numba's njit: compiled on first call, cached on disk, the GIL released, IEEE division."""
    return cast(_F, njit(cache=True, nogil=True, error_model="numpy")(fn))


@_jit
def _sign(x: float) -> float:
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@_jit
def _wrap_pi(a: float) -> float:
    """protocol.mapping.wrap_pi."""
    b = float(np.fmod(a + math.pi, 2.0 * math.pi))
    if b <= 0.0:
        b += 2.0 * math.pi
    return b - math.pi


@_jit
def _wrap_if_needed(a: float) -> float:
    if -_PI < a <= _PI:
        return a
    return _wrap_pi(a)


@_jit
def _fhan(x1: float, x2: float, r0: float, h0: float) -> float:
    """sitl.control.td.fhan."""
    d1 = r0 * h0 * h0
    a0 = h0 * x2
    y = x1 + a0
    a1 = math.sqrt(d1 * (d1 + 8.0 * abs(y)))
    a2 = a0 + _sign(y) * (a1 - d1) * 0.5
    sy = (_sign(y + d1) - _sign(y - d1)) * 0.5
    a = (a0 + y - a2) * sy + a2
    sa = (_sign(a + d1) - _sign(a - d1)) * 0.5
    sg_a = _sign(a)
    return -r0 * (a / d1 - sg_a) * sa - r0 * sg_a


@_jit
def _smo_axis(sh: float, f: float, u: float, sigma: float, dt: float, a1: float, a2: float, g1: float,
              g2: float) -> tuple[float, float]:
    """One axis of SlidingModeObserver.update: the new (sigma_hat, f_hat)."""
    e = sigma - sh
    if e != 0.0:
        m = abs(e)
        return sh + dt * (u + f) + a1 * math.copysign(m**g1, e), f + a2 * math.copysign(m**g2, e)
    return sh + dt * (u + f), f


@_jit
def _torque(c0: float, c1: float, c2: float, c3: float, c4: float, c5: float, b0: float, b1: float, b2: float,
            k0: float, k1: float, k2: float, k: float, w: float, x: float, y: float, z: float,
            pp: float, qq: float, r: float) -> tuple[float, float, float]:
    """Airframe._make_torque_fn's stage torque (rig gravity, friction, disturbances, rotors)."""
    gx = 2.0 * (x * z - w * y)
    gy = 2.0 * (y * z + w * x)
    gz = 1.0 - 2.0 * (x * x + y * y)
    return (c3 + c1 * gz - c2 * gy - b0 * pp - k0 * math.tanh(pp * k),
            c4 + c2 * gx - c0 * gz - b1 * qq - k1 * math.tanh(qq * k),
            c5 + c0 * gy - c1 * gx - b2 * r - k2 * math.tanh(r * k))


@_jit
def step_chunk(S: np.ndarray, P: np.ndarray, ctrl: np.ndarray, td_every: np.ndarray, noise: np.ndarray,
               ref: np.ndarray, t_s: np.ndarray, k0: int, loads: np.ndarray, n_loads: np.ndarray,
               rec: np.ndarray, rec_row: np.ndarray, rec_k0: int, dt: float) -> None:
    """Advance vehicles 0..N-1 of S by the len(t_s) ticks of one chunk.

    noise[v, j, 6]: tick j's sensor draws (already scaled); ref[j, 3]: the reference held at
    tick j; t_s[j]: the disturbance models' time of tick j (s since arming); k0: ticks since
    arming at the chunk's first tick; loads[v, l, 8]: (start_s, end_s, moment xyz, torque xyz);
    rec[rec_row[v], rec_k0 + j, :] gets tick j's record when rec_row[v] >= 0. Each vehicle's
    state is held in locals over the chunk and written back at its end.
    """
    n_v = S.shape[0]
    n_t = t_s.shape[0]
    hh = 0.5 * dt
    sx = dt / 6.0
    for v in range(n_v):
        s = S[v]
        p = P[v]
        law = ctrl[v]
        every = td_every[v]
        nl = n_loads[v]
        row = rec_row[v]
        # constants
        jn0, jn1, jn2 = p[JN0], p[JN0 + 1], p[JN0 + 2]
        thrust_s = p[THRUST] * p[MIX_INV_KF] * 0.25
        inv_lkf = p[MIX_INV_LKF]
        inv_kt = p[MIX_INV_KT]
        slo, shi = p[MIX_SMIN], p[MIX_SMAX]
        mot_a, wlo, whi = p[MOT_ALPHA], p[MOT_LO], p[MOT_HI]
        ef0, ef1, ef2, ef3 = p[EFF0], p[EFF0 + 1], p[EFF0 + 2], p[EFF0 + 3]
        cf0, cf1, cf2, cf3 = p[CF0], p[CF0 + 1], p[CF0 + 2], p[CF0 + 3]
        lk, kt = p[MOT_LKF], p[MOT_KT]
        ax, ay, az = p[RB_AX], p[RB_AY], p[RB_AZ]
        ix, iy, iz = p[RB_IX], p[RB_IY], p[RB_IZ]
        gm0, gm1, gm2 = p[GM0], p[GM0 + 1], p[GM0 + 2]
        b0, b1, b2 = p[VISC0], p[VISC0 + 1], p[VISC0 + 2]
        cl0, cl1, cl2 = p[COUL0], p[COUL0 + 1], p[COUL0 + 2]
        rk = p[RIG_K]
        bias0, bias1, bias2 = p[BIAS0], p[BIAS0 + 1], p[BIAS0 + 2]
        td_r0, td_h0, td_h = p[TD_R0], p[TD_H0], p[TD_HS]
        k1, k2, k3 = p[K1], p[K2], p[K3]
        delta, inv_delta = p[DELTA], p[INV_DELTA]
        a1s, a2s, g1s, g2s = p[SMO_A1], p[SMO_A2], p[SMO_G1], p[SMO_G2]
        drc_g = p[DRC_G]
        ap0, ap1, ap2 = p[AP0], p[AP0 + 1], p[AP0 + 2]
        rp0, rp1, rp2 = p[RP0], p[RP0 + 1], p[RP0 + 2]
        ri0, ri1, ri2 = p[RI0], p[RI0 + 1], p[RI0 + 2]
        rd0, rd1, rd2 = p[RD0], p[RD0 + 1], p[RD0 + 2]
        lim = p[INT_LIM]
        pid_alpha = p[PID_ALPHA]
        # state
        qw, qx, qy, qz = s[Q0], s[Q1], s[Q2], s[Q3]
        ts0, ts1, ts2 = s[W0], s[W1], s[W2]
        w1, w2, w3, w4 = s[ROT0], s[ROT1], s[ROT2], s[ROT3]
        x10, x11, x12 = s[X10], s[X11], s[X12]
        x20, x21, x22 = s[X20], s[X21], s[X22]
        xv0, xv1, xv2 = s[XI0], s[XI1], s[XI2]
        sh0, sh1, sh2 = s[SH0], s[SH1], s[SH2]
        fh0, fh1, fh2 = s[FH0], s[FH1], s[FH2]
        fc0, fc1, fc2 = s[FC0], s[FC1], s[FC2]
        pi0, pi1, pi2 = s[PI0], s[PI1], s[PI2]
        pf0, pf1, pf2 = s[PF0], s[PF1], s[PF2]
        ge0, ge1, ge2 = s[GE0], s[GE1], s[GE2]
        gs0, gs1, gs2 = s[GS0], s[GS1], s[GS2]
        sat0, sat1, sat2 = s[SAT0] != 0.0, s[SAT1] != 0.0, s[SAT2] != 0.0
        primed = s[PRIMED] != 0.0
        td_ticks = s[TD_TICKS]
        rejected = s[REJECTED]
        phase = k0 % every  # ticks since arming modulo the TD period, counted on
        for j in range(n_t):
            # --- truth and sensors (Sensors.measure; the general formula is the plain one when
            # the bias is zero) ---
            te0 = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
            sn = 2.0 * (qw * qy - qz * qx)
            te1 = math.asin(max(-1.0, min(1.0, sn)))
            te2 = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            yaw = te2 + noise[v, j, 2]
            if yaw > _PI:
                yaw -= _TWO_PI
            elif yaw <= -_PI:
                yaw += _TWO_PI
            e0 = te0 + noise[v, j, 0]
            e1 = te1 + noise[v, j, 1]
            e2 = yaw
            m0 = ts0 + bias0 + noise[v, j, 3]
            m1 = ts1 + bias1 + noise[v, j, 4]
            m2 = ts2 + bias2 + noise[v, j, 5]
            # --- MeasurementGuard.filter ---
            total = e0 + e1 + e2 + m0 + m1 + m2
            if not total - total == 0.0:
                held = 0
                if not math.isfinite(e0):
                    e0 = ge0
                    held += 1
                if not math.isfinite(e1):
                    e1 = ge1
                    held += 1
                if not math.isfinite(e2):
                    e2 = ge2
                    held += 1
                if not math.isfinite(m0):
                    m0 = gs0
                    held += 1
                if not math.isfinite(m1):
                    m1 = gs1
                    held += 1
                if not math.isfinite(m2):
                    m2 = gs2
                    held += 1
                if held:
                    rejected += 1.0
            ge0, ge1, ge2, gs0, gs1, gs2 = e0, e1, e2, m0, m1, m2
            # --- TrackingDifferentiator.tick ---
            rf0, rf1, rf2 = ref[j, 0], ref[j, 1], ref[j, 2]
            td_due = phase == 0
            phase += 1
            if phase == every:
                phase = 0
            if td_due:
                ref2 = x12 + _wrap_if_needed(rf2 - x12)
                xi0 = _fhan(x10 - rf0, x20, td_r0, td_h0)
                xi1 = _fhan(x11 - rf1, x21, td_r0, td_h0)
                xi2 = _fhan(x12 - ref2, x22, td_r0, td_h0)
                x10, x11, x12 = x10 + td_h * x20, x11 + td_h * x21, _wrap_if_needed(x12 + td_h * x22)
                x20, x21, x22 = x20 + td_h * xi0, x21 + td_h * xi1, x22 + td_h * xi2
                xv0, xv1, xv2 = xi0, xi1, xi2
                td_ticks = 0.0
                r10, r11, r12 = x10, x11, x12
            else:
                td_ticks += 1.0
                tt = td_ticks * dt
                if tt > td_h:
                    tt = td_h
                r10 = x10 + x20 * tt
                r11 = x11 + x21 * tt
                r12 = _wrap_if_needed(x12 + x22 * tt)
            r20, r21, r22 = x20, x21, x22
            # --- the law ---
            if law == CTRL_PID:
                ee2 = r12 - e2
                if not -_PI < ee2 <= _PI:
                    ee2 = _wrap_pi(ee2)
                sr0 = r20 + ap0 * (r10 - e0)
                sr1 = r21 + ap1 * (r11 - e1)
                sr2 = r22 + ap2 * ee2
                if primed:
                    d0 = pid_alpha * (m0 - pf0)
                    d1 = pid_alpha * (m1 - pf1)
                    d2 = pid_alpha * (m2 - pf2)
                    pf0, pf1, pf2 = pf0 + d0, pf1 + d1, pf2 + d2
                else:
                    d0 = d1 = d2 = 0.0
                    pf0, pf1, pf2 = m0, m1, m2
                    primed = True
                er0 = sr0 - m0
                er1 = sr1 - m1
                er2 = sr2 - m2
                u0 = rp0 * er0 + pi0 - rd0 * d0
                u1 = rp1 * er1 + pi1 - rd1 * d1
                u2 = rp2 * er2 + pi2 - rd2 * d2
                n0 = pi0 + ri0 * er0
                n1 = pi1 + ri1 * er1
                n2 = pi2 + ri2 * er2
                if sat0 and abs(n0) > abs(pi0):
                    n0 = pi0
                if sat1 and abs(n1) > abs(pi1):
                    n1 = pi1
                if sat2 and abs(n2) > abs(pi2):
                    n2 = pi2
                pi0 = lim if n0 > lim else (-lim if n0 < -lim else n0)
                pi1 = lim if n1 > lim else (-lim if n1 < -lim else n1)
                pi2 = lim if n2 > lim else (-lim if n2 < -lim else n2)
            else:
                ee2 = e2 - r12
                if not -_PI < ee2 <= _PI:
                    ee2 = _wrap_pi(ee2)
                sr0 = r20 - k1 * (e0 - r10)
                sr1 = r21 - k1 * (e1 - r11)
                sr2 = r22 - k1 * ee2
                if law == CTRL_CDRC:
                    ul0 = xv0 - k1 * (m0 - r20) - k2 * (m0 - sr0)
                    ul1 = xv1 - k1 * (m1 - r21) - k2 * (m1 - sr1)
                    ul2 = xv2 - k1 * (m2 - r22) - k2 * (m2 - sr2)
                    u0 = ul0 - fh0
                    u1 = ul1 - fh1
                    u2 = ul2 - fh2
                    sh0, fh0 = _smo_axis(sh0, fh0, u0, m0, dt, a1s, a2s, g1s, g2s)
                    sh1, fh1 = _smo_axis(sh1, fh1, u1, m1, dt, a1s, a2s, g1s, g2s)
                    sh2, fh2 = _smo_axis(sh2, fh2, u2, m2, dt, a1s, a2s, g1s, g2s)
                else:
                    es = m0 - sr0
                    sg = 1.0 if es > 0.0 else (-1.0 if es < 0.0 else 0.0)
                    ui0 = (xv0 - k1 * (m0 - r20) - k2 * es - k3 * sg
                           - abs(fh0) * (sg if abs(es) >= delta else es * inv_delta))
                    es = m1 - sr1
                    sg = 1.0 if es > 0.0 else (-1.0 if es < 0.0 else 0.0)
                    ui1 = (xv1 - k1 * (m1 - r21) - k2 * es - k3 * sg
                           - abs(fh1) * (sg if abs(es) >= delta else es * inv_delta))
                    es = m2 - sr2
                    sg = 1.0 if es > 0.0 else (-1.0 if es < 0.0 else 0.0)
                    ui2 = (xv2 - k1 * (m2 - r22) - k2 * es - k3 * sg
                           - abs(fh2) * (sg if abs(es) >= delta else es * inv_delta))
                    u0 = ui0 - fc0
                    u1 = ui1 - fc1
                    u2 = ui2 - fc2
                    sh0, fh0 = _smo_axis(sh0, fh0, ui0, m0, dt, a1s, a2s, g1s, g2s)
                    sh1, fh1 = _smo_axis(sh1, fh1, ui1, m1, dt, a1s, a2s, g1s, g2s)
                    sh2, fh2 = _smo_axis(sh2, fh2, ui2, m2, dt, a1s, a2s, g1s, g2s)
                    fc0 = fc0 + drc_g * fh0
                    fc1 = fc1 + drc_g * fh1
                    fc2 = fc2 + drc_g * fh2
            # --- Mixer.mix (torque = J_nominal u_D) ---
            xx = jn0 * u0 * inv_lkf * 0.5
            yy = jn1 * u1 * inv_lkf * 0.5
            zz = jn2 * u2 * inv_kt * 0.25
            s1 = thrust_s + zz + yy
            s3 = thrust_s + zz - yy
            s2 = thrust_s - zz - xx
            s4 = thrust_s - zz + xx
            c1 = c2 = c3 = c4 = False
            if s1 < slo:
                s1, c1 = slo, True
            elif s1 > shi:
                s1, c1 = shi, True
            if s2 < slo:
                s2, c2 = slo, True
            elif s2 > shi:
                s2, c2 = shi, True
            if s3 < slo:
                s3, c3 = slo, True
            elif s3 > shi:
                s3, c3 = shi, True
            if s4 < slo:
                s4, c4 = slo, True
            elif s4 > shi:
                s4, c4 = shi, True
            sat0 = c2 or c4
            sat1 = c1 or c3
            sat2 = sat0 or sat1
            # --- Motors.step ---
            oc1 = math.sqrt(s1)
            oc2 = math.sqrt(s2)
            oc3 = math.sqrt(s3)
            oc4 = math.sqrt(s4)
            oc1 = wlo if oc1 < wlo else whi if oc1 > whi else oc1
            oc2 = wlo if oc2 < wlo else whi if oc2 > whi else oc2
            oc3 = wlo if oc3 < wlo else whi if oc3 > whi else oc3
            oc4 = wlo if oc4 < wlo else whi if oc4 > whi else oc4
            w1 = w1 + (oc1 * ef0 - w1) * mot_a
            w2 = w2 + (oc2 * ef1 - w2) * mot_a
            w3 = w3 + (oc3 * ef2 - w3) * mot_a
            w4 = w4 + (oc4 * ef3 - w4) * mot_a
            # --- Motors.torque_Nm (the general formula; factors 1 give the plain one) ---
            q1 = w1 * w1
            q2 = w2 * w2
            q3 = w3 * w3
            q4 = w4 * w4
            rx = lk * (cf3 * q4 - cf1 * q2)
            ry = lk * (cf0 * q1 - cf2 * q3)
            rz = kt * (q1 + q3 - q2 - q4)
            # --- DisturbanceSet.affine_Nm (loads in the order added) ---
            t = t_s[j]
            dmx = dmy = dmz = dcx = dcy = dcz = 0.0
            for li in range(nl):
                if loads[v, li, 0] <= t < loads[v, li, 1]:
                    dmx += loads[v, li, 2]
                    dmy += loads[v, li, 3]
                    dmz += loads[v, li, 4]
                    dcx += loads[v, li, 5]
                    dcy += loads[v, li, 6]
                    dcz += loads[v, li, 7]
            c0_ = gm0 + dmx
            c1_ = gm1 + dmy
            c2_ = gm2 + dmz
            c3_ = rx + dcx
            c4_ = ry + dcy
            c5_ = rz + dcz
            # --- RigidBody.step (RK4) ---
            w0, x0, y0, z0 = qw, qx, qy, qz
            p0, q0, r0_ = ts0, ts1, ts2
            tx, ty, tz = _torque(c0_, c1_, c2_, c3_, c4_, c5_, b0, b1, b2, cl0, cl1, cl2, rk,
                                 w0, x0, y0, z0, p0, q0, r0_)
            kw1 = -0.5 * (x0 * p0 + y0 * q0 + z0 * r0_)
            kx1 = 0.5 * (w0 * p0 + y0 * r0_ - z0 * q0)
            ky1 = 0.5 * (w0 * q0 + z0 * p0 - x0 * r0_)
            kz1 = 0.5 * (w0 * r0_ + x0 * q0 - y0 * p0)
            kp1 = tx * ix + ax * q0 * r0_
            kq1 = ty * iy + ay * r0_ * p0
            kr1 = tz * iz + az * p0 * q0
            w, x, y, z = w0 + hh * kw1, x0 + hh * kx1, y0 + hh * ky1, z0 + hh * kz1
            pp, qq, rr = p0 + hh * kp1, q0 + hh * kq1, r0_ + hh * kr1
            tx, ty, tz = _torque(c0_, c1_, c2_, c3_, c4_, c5_, b0, b1, b2, cl0, cl1, cl2, rk, w, x, y, z, pp, qq, rr)
            kw2 = -0.5 * (x * pp + y * qq + z * rr)
            kx2 = 0.5 * (w * pp + y * rr - z * qq)
            ky2 = 0.5 * (w * qq + z * pp - x * rr)
            kz2 = 0.5 * (w * rr + x * qq - y * pp)
            kp2 = tx * ix + ax * qq * rr
            kq2 = ty * iy + ay * rr * pp
            kr2 = tz * iz + az * pp * qq
            w, x, y, z = w0 + hh * kw2, x0 + hh * kx2, y0 + hh * ky2, z0 + hh * kz2
            pp, qq, rr = p0 + hh * kp2, q0 + hh * kq2, r0_ + hh * kr2
            tx, ty, tz = _torque(c0_, c1_, c2_, c3_, c4_, c5_, b0, b1, b2, cl0, cl1, cl2, rk, w, x, y, z, pp, qq, rr)
            kw3 = -0.5 * (x * pp + y * qq + z * rr)
            kx3 = 0.5 * (w * pp + y * rr - z * qq)
            ky3 = 0.5 * (w * qq + z * pp - x * rr)
            kz3 = 0.5 * (w * rr + x * qq - y * pp)
            kp3 = tx * ix + ax * qq * rr
            kq3 = ty * iy + ay * rr * pp
            kr3 = tz * iz + az * pp * qq
            w, x, y, z = w0 + dt * kw3, x0 + dt * kx3, y0 + dt * ky3, z0 + dt * kz3
            pp, qq, rr = p0 + dt * kp3, q0 + dt * kq3, r0_ + dt * kr3
            tx, ty, tz = _torque(c0_, c1_, c2_, c3_, c4_, c5_, b0, b1, b2, cl0, cl1, cl2, rk, w, x, y, z, pp, qq, rr)
            kw4 = -0.5 * (x * pp + y * qq + z * rr)
            kx4 = 0.5 * (w * pp + y * rr - z * qq)
            ky4 = 0.5 * (w * qq + z * pp - x * rr)
            kz4 = 0.5 * (w * rr + x * qq - y * pp)
            kp4 = tx * ix + ax * qq * rr
            kq4 = ty * iy + ay * rr * pp
            kr4 = tz * iz + az * pp * qq
            w = w0 + sx * (kw1 + 2.0 * (kw2 + kw3) + kw4)
            x = x0 + sx * (kx1 + 2.0 * (kx2 + kx3) + kx4)
            y = y0 + sx * (ky1 + 2.0 * (ky2 + ky3) + ky4)
            z = z0 + sx * (kz1 + 2.0 * (kz2 + kz3) + kz4)
            nn = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
            qw, qx, qy, qz = w * nn, x * nn, y * nn, z * nn
            ts0 = p0 + sx * (kp1 + 2.0 * (kp2 + kp3) + kp4)
            ts1 = q0 + sx * (kq1 + 2.0 * (kq2 + kq3) + kq4)
            ts2 = r0_ + sx * (kr1 + 2.0 * (kr2 + kr3) + kr4)
            # --- the record ---
            if row >= 0:
                kk = rec_k0 + j
                rec[row, kk, 0], rec[row, kk, 1], rec[row, kk, 2] = e0, e1, e2
                rec[row, kk, 3], rec[row, kk, 4], rec[row, kk, 5] = rf0, rf1, rf2
                rec[row, kk, 6], rec[row, kk, 7], rec[row, kk, 8] = te0, te1, te2
                rec[row, kk, 9], rec[row, kk, 10], rec[row, kk, 11] = u0, u1, u2
                rec[row, kk, 12] = 1.0 if sat2 else 0.0
        # write the state back
        s[Q0], s[Q1], s[Q2], s[Q3] = qw, qx, qy, qz
        s[W0], s[W1], s[W2] = ts0, ts1, ts2
        s[ROT0], s[ROT1], s[ROT2], s[ROT3] = w1, w2, w3, w4
        s[X10], s[X11], s[X12] = x10, x11, x12
        s[X20], s[X21], s[X22] = x20, x21, x22
        s[XI0], s[XI1], s[XI2] = xv0, xv1, xv2
        s[SH0], s[SH1], s[SH2] = sh0, sh1, sh2
        s[FH0], s[FH1], s[FH2] = fh0, fh1, fh2
        s[FC0], s[FC1], s[FC2] = fc0, fc1, fc2
        s[PI0], s[PI1], s[PI2] = pi0, pi1, pi2
        s[PF0], s[PF1], s[PF2] = pf0, pf1, pf2
        s[GE0], s[GE1], s[GE2] = ge0, ge1, ge2
        s[GS0], s[GS1], s[GS2] = gs0, gs1, gs2
        s[SAT0], s[SAT1], s[SAT2] = (1.0 if sat0 else 0.0), (1.0 if sat1 else 0.0), (1.0 if sat2 else 0.0)
        s[PRIMED] = 1.0 if primed else 0.0
        s[TD_TICKS] = td_ticks
        s[REJECTED] = rejected
