"""The batch tick: `sitl.vehicle.tick.Vehicle.tick` for N vehicles, compiled with numba (docs/batch.md).

One call advances every vehicle of a slice by the ticks of one chunk, in the scalar path's
order (sensors -> guard -> TD -> law -> mixer -> motors -> rig and disturbances -> RK4; the
contract of docs/architecture.md, "The one tick"). The TD, the laws, the mixer, the motors and
the RK4 under the rig's torque are the compiled functions of sitl.numerics that the scalar
classes call too (docs/batch.md, "The numerics once"), so the floats are the scalar tick's;
what is written here is the sensors' part, the guard, the loads' sum and the bookkeeping.

State row S[v, :] and constants row P[v, :] use the column names below and those of
sitl.studies.batch.params.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.numerics.jit import jit
from sitl.numerics.law_fns import cdrc_law, pid_law, rdcdrc_law
from sitl.numerics.mixer_fns import mix
from sitl.numerics.motor_fns import lag4, rotor_torque
from sitl.numerics.rigid_fns import rk4_rig_step
from sitl.numerics.td_fns import td_advance, td_step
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


@jit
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
    for v in range(n_v):
        s = S[v]
        p = P[v]
        law = ctrl[v]
        every = td_every[v]
        nl = n_loads[v]
        row = rec_row[v]
        # constants
        jn0, jn1, jn2 = p[JN0], p[JN0 + 1], p[JN0 + 2]
        thrust = p[THRUST]
        inv_kf = p[MIX_INV_KF]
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
                (x10, x11, x12), (x20, x21, x22), (xv0, xv1, xv2) = td_step(
                    x10, x11, x12, x20, x21, x22, rf0, rf1, rf2, td_r0, td_h0, td_h)
                td_ticks = 0.0
                r10, r11, r12 = x10, x11, x12
            else:
                td_ticks += 1.0
                r10, r11, r12 = td_advance(x10, x11, x12, x20, x21, x22, td_ticks, dt, td_h)
            r20, r21, r22 = x20, x21, x22
            # --- the law ---
            if law == CTRL_PID:
                _, (u0, u1, u2), (pi0, pi1, pi2), (pf0, pf1, pf2) = pid_law(
                    r10, r11, r12, r20, r21, r22, e0, e1, e2, m0, m1, m2, pi0, pi1, pi2, pf0, pf1, pf2, primed,
                    sat0, sat1, sat2, ap0, ap1, ap2, rp0, rp1, rp2, ri0, ri1, ri2, rd0, rd1, rd2, lim, pid_alpha)
                primed = True
            elif law == CTRL_CDRC:
                _, _, (u0, u1, u2), (sh0, sh1, sh2), (fh0, fh1, fh2) = cdrc_law(
                    r10, r11, r12, r20, r21, r22, xv0, xv1, xv2, e0, e1, e2, m0, m1, m2, sh0, sh1, sh2,
                    fh0, fh1, fh2, k1, k2, dt, a1s, a2s, g1s, g2s)
            else:
                _, _, (u0, u1, u2), (sh0, sh1, sh2), (fh0, fh1, fh2), (fc0, fc1, fc2) = rdcdrc_law(
                    r10, r11, r12, r20, r21, r22, xv0, xv1, xv2, e0, e1, e2, m0, m1, m2, sh0, sh1, sh2,
                    fh0, fh1, fh2, fc0, fc1, fc2, k1, k2, k3, delta, inv_delta, dt, a1s, a2s, g1s, g2s, drc_g, 1.0)
            # --- Mixer.mix (torque = J_nominal u_D) ---
            (oc1, oc2, oc3, oc4), (sat0, sat1, sat2) = mix(jn0 * u0, jn1 * u1, jn2 * u2, thrust, inv_kf, inv_lkf,
                                                           inv_kt, slo, shi)
            # --- Motors.step, Motors.torque_Nm (the general formulas; factors 1 give the plain ones) ---
            w1, w2, w3, w4 = lag4(w1, w2, w3, w4, oc1, oc2, oc3, oc4, wlo, whi, ef0, ef1, ef2, ef3, mot_a, mot_a)
            rx, ry, rz = rotor_torque(w1, w2, w3, w4, lk, kt, cf0, cf1, cf2, cf3, 1.0, 1.0, 1.0, 1.0)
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
            # --- RigidBody.step (RK4) under the rig's stage torque ---
            (qw, qx, qy, qz), (ts0, ts1, ts2) = rk4_rig_step(
                qw, qx, qy, qz, ts0, ts1, ts2, gm0 + dmx, gm1 + dmy, gm2 + dmz, rx + dcx, ry + dcy, rz + dcz,
                b0, b1, b2, cl0, cl1, cl2, rk, (ax, ay, az), (ix, iy, iz), dt)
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
