"""One vehicle's tick on its rows, marked by jit: what the compiled paths run (docs/batch.md,
"The compiled tick").

`vehicle_tick` is `sitl.vehicle.tick.Vehicle.tick`'s armed branch for a built-in law on the
plant the compiled tick models (a rig's imperfections included), in the same order
(docs/architecture.md, "The one tick"): truth -> sensors -> guard -> TD -> law -> mixer ->
ESC -> motors -> rig and disturbances -> RK4. It composes the functions of this package that
the readable classes call too, so its floats are theirs. The scalar path calls it once a tick
(`sitl.vehicle.compiled.CompiledTick`); the batch kernel calls it for every vehicle and tick
of a chunk (`sitl.studies.batch.kernel.step_chunk`).
"""

from __future__ import annotations

import math

import numpy as np

from sitl.numerics.jit import jit
from sitl.numerics.law_fns import cdrc_law, pid_law, rdcdrc_law
from sitl.numerics.layout import (
    AP0,
    ATT_IDX,
    ATT_LAT,
    ATT_STARTED,
    BIAS0,
    CF0,
    CF_DT,
    CF_KDT,
    CF_ON,
    CF_STARTED,
    CFE0,
    COUL0,
    CTRL_CDRC,
    CTRL_PID,
    DELAYED_TICKS,
    DELTA,
    DRC_G,
    EFF0,
    ESC_DELAY,
    ESC_IDX,
    ESC_Q,
    ESC_STEPS,
    EXC0,
    EXC_ON,
    FC0,
    FH0,
    FLT_IDX,
    FLT_STARTED,
    GARBAGE_GAIN,
    GE0,
    GM0,
    GR0,
    GS0,
    GYRO_DELAYED,
    GYRO_GARBAGE,
    GYRO_IDX,
    GYRO_LAT,
    GYRO_MODE,
    GYRO_QUANT,
    GYRO_STARTED,
    GYRO_STUCK,
    INT_LIM,
    INV_DELTA,
    JN0,
    K1,
    K2,
    K3,
    KA,
    LAG_DN,
    LAG_UP,
    LPF_A1,
    LPF_A2,
    LPF_B0,
    LPF_B1,
    LPF_B2,
    LPF_ON,
    LPF_STARTED,
    LU0,
    LX10,
    LX20,
    LY10,
    LY20,
    MF0,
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
    N_STATE,
    O_ETA,
    O_FC,
    O_FV,
    O_GAIN,
    O_Q,
    O_R1,
    O_R2,
    O_ROT,
    O_SAT,
    O_SH,
    O_SIGMA,
    O_SR,
    O_TE,
    O_TS,
    O_UD,
    O_UI,
    O_XI,
    PF0,
    PI0,
    PID_ALPHA,
    PRIMED,
    PSI0,
    Q0,
    RB_AX,
    RB_IX,
    RD0,
    REJECTED,
    RI0,
    RIG_K,
    RIG_LAG,
    ROT0,
    RP0,
    SAT0,
    SH0,
    SLEW_STEP,
    SMO_A1,
    SMO_A2,
    SMO_G1,
    SMO_G2,
    STUCK0,
    TD_H0,
    TD_HS,
    TD_R0,
    TD_TICKS,
    THRUST,
    VIB0,
    VIB_A,
    VISC0,
    W0,
    X10,
    X20,
    XI0,
)
from sitl.numerics.mixer_fns import mix
from sitl.numerics.motor_fns import lag4, rotor_torque
from sitl.numerics.rig_fns import complementary, esc_level, lowpass2, quantise, rig_lag, rotor_angle, vibration_axis
from sitl.numerics.rigid_fns import rk4_rig_step
from sitl.numerics.td_fns import td_advance, td_step

_PI = math.pi
_TWO_PI = 2.0 * math.pi


@jit
def _held(value: float, last: float) -> tuple[float, int]:
    """The guard on one component: (value, 0) if finite, else (last good value, 1)."""
    if math.isfinite(value):
        return value, 0
    return last, 1


@jit
def delay_lines(p: np.ndarray) -> tuple[int, int, int]:
    """Where the state row of a vehicle of constants p holds its delay lines (sitl.numerics.layout;
    the ESC's starts at N_STATE): the first column of the attitude's, of the gyro's and of an
    injected DELAYED gyro's, the last also the length of a row without that line (the batch's)."""
    att0 = N_STATE + 4 * int(p[ESC_DELAY])
    gyro0 = att0 + 3 * int(p[ATT_LAT])
    return att0, gyro0, gyro0 + 3 * int(p[GYRO_LAT])


@jit
def _delayed(s: np.ndarray, first: int, ticks: int, idx_col: int, started_col: int,
             v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """sitl.plant.sensors.DelayLine.push on a line of 3-vectors in the state row (its `ticks` slots
    from column `first`, its next slot at s[idx_col]): the value pushed `ticks` ticks ago; the
    first push fills the line with itself (s[started_col] 0 until then)."""
    if s[started_col] == 0.0:
        for k in range(ticks):
            s[first + 3 * k], s[first + 3 * k + 1], s[first + 3 * k + 2] = v0, v1, v2
        s[idx_col] = 0.0
        s[started_col] = 1.0
    k = int(s[idx_col])
    j = first + 3 * k
    o0, o1, o2 = s[j], s[j + 1], s[j + 2]
    s[j], s[j + 1], s[j + 2] = v0, v1, v2
    s[idx_col] = float((k + 1) % ticks)
    return o0, o1, o2


@jit
def vehicle_tick(s: np.ndarray, p: np.ndarray, law: int, td_due: bool, noise: np.ndarray, i: int,
                 rf0: float, rf1: float, rf2: float, dmx: float, dmy: float, dmz: float,
                 dcx: float, dcy: float, dcz: float, dt: float, out: np.ndarray) -> None:
    """Advance the vehicle of state row s (constants row p, law code `law`) by one armed tick.

    td_due: the TD steps this tick; noise[i, :6]: this tick's sensor draws, already scaled
    (attitude then gyro, as sitl.plant.sensors.Sensors draws them); rf: the reference held
    (rad); dm, dc: the disturbances' total moment (N m, turned with the attitude like the rig's
    gravity) and constant body torque (N m) over the step; dt: the tick (s). out gets the
    tick's record (columns O_* of sitl.numerics.layout).
    """
    qw, qx, qy, qz = s[Q0], s[Q0 + 1], s[Q0 + 2], s[Q0 + 3]
    ts0, ts1, ts2 = s[W0], s[W0 + 1], s[W0 + 2]
    # --- truth and sensors (Sensors.measure; the general formula is the plain one when the bias is zero) ---
    te0 = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    sn = 2.0 * (qw * qy - qz * qx)
    te1 = math.asin(max(-1.0, min(1.0, sn)))
    te2 = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    # the hard plant's sensor latency: the true values of ATT_LAT and GYRO_LAT ticks ago
    a0, a1, a2 = te0, te1, te2
    g0, g1, g2 = ts0, ts1, ts2
    n_att = int(p[ATT_LAT])
    n_gyro = int(p[GYRO_LAT])
    mode = s[GYRO_MODE]
    if n_att > 0 or n_gyro > 0 or mode == GYRO_DELAYED:
        att0, gyro0, fault0 = delay_lines(p)
        if n_att > 0:
            a0, a1, a2 = _delayed(s, att0, n_att, ATT_IDX, ATT_STARTED, te0, te1, te2)
        if n_gyro > 0:
            g0, g1, g2 = _delayed(s, gyro0, n_gyro, GYRO_IDX, GYRO_STARTED, ts0, ts1, ts2)
        if mode == GYRO_DELAYED:  # an injected DELAYED gyro: its own line after the latency's
            g0, g1, g2 = _delayed(s, fault0, int(p[DELAYED_TICKS]), FLT_IDX, FLT_STARTED, g0, g1, g2)
    yaw = a2 + noise[i, 2]
    if yaw > _PI:
        yaw -= _TWO_PI
    elif yaw <= -_PI:
        yaw += _TWO_PI
    e0 = a0 + noise[i, 0]
    e1 = a1 + noise[i, 1]
    e2 = yaw
    # --- the gyro (Sensors._measure_hard): a STUCK one holds its value; else bias, noise (x the
    # GARBAGE gain), a rig's vibration and LSB; then the complementary filter on the raw gyro and
    # the low-pass the law reads it through ---
    va = p[VIB_A]
    if mode == GYRO_STUCK:
        m0, m1, m2 = s[STUCK0], s[STUCK0 + 1], s[STUCK0 + 2]
    else:
        gain = p[GARBAGE_GAIN] if mode == GYRO_GARBAGE else 1.0
        m0 = g0 + p[BIAS0] + gain * noise[i, 3]
        m1 = g1 + p[BIAS0 + 1] + gain * noise[i, 4]
        m2 = g2 + p[BIAS0 + 2] + gain * noise[i, 5]
        if va > 0.0:
            f1, f2, f3, f4 = s[VIB0], s[VIB0 + 1], s[VIB0 + 2], s[VIB0 + 3]
            m0 = m0 + vibration_axis(f1, f2, f3, f4, p[PSI0], p[PSI0 + 3], p[PSI0 + 6], p[PSI0 + 9], va)
            m1 = m1 + vibration_axis(f1, f2, f3, f4, p[PSI0 + 1], p[PSI0 + 4], p[PSI0 + 7], p[PSI0 + 10], va)
            m2 = m2 + vibration_axis(f1, f2, f3, f4, p[PSI0 + 2], p[PSI0 + 5], p[PSI0 + 8], p[PSI0 + 11], va)
        lsb = p[GYRO_QUANT]
        if lsb > 0.0:
            m0, m1, m2 = quantise(m0, lsb), quantise(m1, lsb), quantise(m2, lsb)
        s[GR0], s[GR0 + 1], s[GR0 + 2] = m0, m1, m2
    if p[CF_ON] != 0.0:
        if s[CF_STARTED] != 0.0:
            e0, e1, e2 = complementary(s[CFE0], s[CFE0 + 1], s[CFE0 + 2], e0, e1, e2, m0, m1, m2, p[CF_DT],
                                       p[CF_KDT])
        s[CF_STARTED] = 1.0
        s[CFE0], s[CFE0 + 1], s[CFE0 + 2] = e0, e1, e2
    if p[LPF_ON] != 0.0:
        if s[LPF_STARTED] == 0.0:
            s[LX10], s[LX10 + 1], s[LX10 + 2] = m0, m1, m2
            s[LX20], s[LX20 + 1], s[LX20 + 2] = m0, m1, m2
            s[LY10], s[LY10 + 1], s[LY10 + 2] = m0, m1, m2
            s[LY20], s[LY20 + 1], s[LY20 + 2] = m0, m1, m2
            s[LPF_STARTED] = 1.0
        b0, b1, b2, a1, a2 = p[LPF_B0], p[LPF_B1], p[LPF_B2], p[LPF_A1], p[LPF_A2]
        y0 = lowpass2(m0, s[LX10], s[LX20], s[LY10], s[LY20], b0, b1, b2, a1, a2)
        y1 = lowpass2(m1, s[LX10 + 1], s[LX20 + 1], s[LY10 + 1], s[LY20 + 1], b0, b1, b2, a1, a2)
        y2 = lowpass2(m2, s[LX10 + 2], s[LX20 + 2], s[LY10 + 2], s[LY20 + 2], b0, b1, b2, a1, a2)
        s[LX20], s[LX20 + 1], s[LX20 + 2] = s[LX10], s[LX10 + 1], s[LX10 + 2]
        s[LX10], s[LX10 + 1], s[LX10 + 2] = m0, m1, m2
        s[LY20], s[LY20 + 1], s[LY20 + 2] = s[LY10], s[LY10 + 1], s[LY10 + 2]
        s[LY10], s[LY10 + 1], s[LY10 + 2] = y0, y1, y2
        m0, m1, m2 = y0, y1, y2
    # --- MeasurementGuard.filter ---
    total = e0 + e1 + e2 + m0 + m1 + m2
    if not total - total == 0.0:
        e0, h0 = _held(e0, s[GE0])
        e1, h1 = _held(e1, s[GE0 + 1])
        e2, h2 = _held(e2, s[GE0 + 2])
        m0, h3 = _held(m0, s[GS0])
        m1, h4 = _held(m1, s[GS0 + 1])
        m2, h5 = _held(m2, s[GS0 + 2])
        if h0 + h1 + h2 + h3 + h4 + h5:
            s[REJECTED] += 1.0
    s[GE0], s[GE0 + 1], s[GE0 + 2], s[GS0], s[GS0 + 1], s[GS0 + 2] = e0, e1, e2, m0, m1, m2
    # --- TrackingDifferentiator.tick ---
    x10, x11, x12 = s[X10], s[X10 + 1], s[X10 + 2]
    x20, x21, x22 = s[X20], s[X20 + 1], s[X20 + 2]
    if td_due:
        (x10, x11, x12), (x20, x21, x22), (xv0, xv1, xv2) = td_step(
            x10, x11, x12, x20, x21, x22, rf0, rf1, rf2, p[TD_R0], p[TD_H0], p[TD_HS])
        s[X10], s[X10 + 1], s[X10 + 2] = x10, x11, x12
        s[X20], s[X20 + 1], s[X20 + 2] = x20, x21, x22
        s[XI0], s[XI0 + 1], s[XI0 + 2] = xv0, xv1, xv2
        s[TD_TICKS] = 0.0
        r10, r11, r12 = x10, x11, x12
    else:
        xv0, xv1, xv2 = s[XI0], s[XI0 + 1], s[XI0 + 2]
        s[TD_TICKS] += 1.0
        r10, r11, r12 = td_advance(x10, x11, x12, x20, x21, x22, s[TD_TICKS], dt, p[TD_HS])
    # --- the law (the observer's and the DRC's states used are the previous tick's) ---
    sh0, sh1, sh2 = s[SH0], s[SH0 + 1], s[SH0 + 2]
    fh0, fh1, fh2 = s[FH0], s[FH0 + 1], s[FH0 + 2]
    fc0, fc1, fc2 = s[FC0], s[FC0 + 1], s[FC0 + 2]
    g0 = g1 = g2 = 0.0
    if law == CTRL_PID:
        (sr0, sr1, sr2), (u0, u1, u2), (pi0, pi1, pi2), (pf0, pf1, pf2) = pid_law(
            r10, r11, r12, x20, x21, x22, e0, e1, e2, m0, m1, m2, s[PI0], s[PI0 + 1], s[PI0 + 2],
            s[PF0], s[PF0 + 1], s[PF0 + 2], s[PRIMED] != 0.0, s[SAT0] != 0.0, s[SAT0 + 1] != 0.0, s[SAT0 + 2] != 0.0,
            p[AP0], p[AP0 + 1], p[AP0 + 2], p[RP0], p[RP0 + 1], p[RP0 + 2], p[RI0], p[RI0 + 1], p[RI0 + 2],
            p[RD0], p[RD0 + 1], p[RD0 + 2], p[INT_LIM], p[PID_ALPHA])
        s[PI0], s[PI0 + 1], s[PI0 + 2] = pi0, pi1, pi2
        s[PF0], s[PF0 + 1], s[PF0 + 2] = pf0, pf1, pf2
        s[PRIMED] = 1.0
        ui0, ui1, ui2 = u0, u1, u2
    elif law == CTRL_CDRC:
        (sr0, sr1, sr2), (ui0, ui1, ui2), (u0, u1, u2), (n0, n1, n2), (v0, v1, v2) = cdrc_law(
            r10, r11, r12, x20, x21, x22, xv0, xv1, xv2, e0, e1, e2, m0, m1, m2, sh0, sh1, sh2,
            fh0, fh1, fh2, p[K1], p[K2], dt, p[SMO_A1], p[SMO_A2], p[SMO_G1], p[SMO_G2])
        s[SH0], s[SH0 + 1], s[SH0 + 2] = n0, n1, n2
        s[FH0], s[FH0 + 1], s[FH0 + 2] = v0, v1, v2
    else:
        ka = p[KA]
        (sr0, sr1, sr2), (ui0, ui1, ui2), (u0, u1, u2), (n0, n1, n2), (v0, v1, v2), (c0, c1, c2) = rdcdrc_law(
            r10, r11, r12, x20, x21, x22, xv0, xv1, xv2, e0, e1, e2, m0, m1, m2, sh0, sh1, sh2,
            fh0, fh1, fh2, fc0, fc1, fc2, p[K1], p[K2], p[K3], p[DELTA], p[INV_DELTA], dt,
            p[SMO_A1], p[SMO_A2], p[SMO_G1], p[SMO_G2], p[DRC_G], ka)
        s[SH0], s[SH0 + 1], s[SH0 + 2] = n0, n1, n2
        s[FH0], s[FH0 + 1], s[FH0 + 2] = v0, v1, v2
        s[FC0], s[FC0 + 1], s[FC0 + 2] = c0, c1, c2
        g0, g1, g2 = ka * abs(fh0), ka * abs(fh1), ka * abs(fh2)
    # --- an excitation at u_D (Vehicle.excite; the record's u_D is what the mixer gets) ---
    if s[EXC_ON] != 0.0:
        s[LU0], s[LU0 + 1], s[LU0 + 2] = u0, u1, u2
        u0, u1, u2 = u0 + s[EXC0], u1 + s[EXC0 + 1], u2 + s[EXC0 + 2]
    # --- Mixer.mix (torque = J_nominal u_D) ---
    (oc1, oc2, oc3, oc4), (sat0, sat1, sat2) = mix(
        p[JN0] * u0, p[JN0 + 1] * u1, p[JN0 + 2] * u2, p[THRUST], p[MIX_INV_KF], p[MIX_INV_LKF], p[MIX_INV_KT],
        p[MIX_SMIN], p[MIX_SMAX])
    # --- a rig's ESC (Airframe.step): the delay line, then the command levels ---
    lo, hi = p[MOT_LO], p[MOT_HI]
    delay = int(p[ESC_DELAY])
    if delay > 0:
        k = int(s[ESC_IDX])
        j = N_STATE + 4 * k
        d1, d2, d3, d4 = s[j], s[j + 1], s[j + 2], s[j + 3]
        s[j], s[j + 1], s[j + 2], s[j + 3] = oc1, oc2, oc3, oc4
        s[ESC_IDX] = float((k + 1) % delay)
        oc1, oc2, oc3, oc4 = d1, d2, d3, d4
    if p[ESC_STEPS] > 0.0:
        q = p[ESC_Q]
        oc1, oc2, oc3, oc4 = esc_level(oc1, lo, hi, q), esc_level(oc2, lo, hi, q), esc_level(oc3, lo, hi, q), \
            esc_level(oc4, lo, hi, q)
    # --- Motors.step, Motors.torque_Nm (the general formulas; factors 1 give the plain ones) ---
    if p[RIG_LAG] != 0.0:  # the rig's lag: spin-up and spin-down constants, the slew limit
        up, dn, ms = p[LAG_UP], p[LAG_DN], p[SLEW_STEP]
        w1 = rig_lag(s[ROT0], (lo if oc1 < lo else hi if oc1 > hi else oc1) * p[EFF0], up, dn, ms)
        w2 = rig_lag(s[ROT0 + 1], (lo if oc2 < lo else hi if oc2 > hi else oc2) * p[EFF0 + 1], up, dn, ms)
        w3 = rig_lag(s[ROT0 + 2], (lo if oc3 < lo else hi if oc3 > hi else oc3) * p[EFF0 + 2], up, dn, ms)
        w4 = rig_lag(s[ROT0 + 3], (lo if oc4 < lo else hi if oc4 > hi else oc4) * p[EFF0 + 3], up, dn, ms)
    else:
        w1, w2, w3, w4 = lag4(s[ROT0], s[ROT0 + 1], s[ROT0 + 2], s[ROT0 + 3], oc1, oc2, oc3, oc4, lo, hi,
                              p[EFF0], p[EFF0 + 1], p[EFF0 + 2], p[EFF0 + 3], p[MOT_ALPHA], p[MOT_ALPHA])
    # an injected motor failure: rotor i pushes s_i x its thrust and drag, and reads as sqrt(s_i) w_i
    s1, s2, s3, s4 = s[MF0], s[MF0 + 1], s[MF0 + 2], s[MF0 + 3]
    v1, v2, v3, v4 = math.sqrt(s1) * w1, math.sqrt(s2) * w2, math.sqrt(s3) * w3, math.sqrt(s4) * w4
    if va > 0.0:  # the rotors turn the vibration's angles (RotorVibration.advance)
        s[VIB0] = rotor_angle(s[VIB0], v1, dt)
        s[VIB0 + 1] = rotor_angle(s[VIB0 + 1], v2, dt)
        s[VIB0 + 2] = rotor_angle(s[VIB0 + 2], v3, dt)
        s[VIB0 + 3] = rotor_angle(s[VIB0 + 3], v4, dt)
    rx, ry, rz = rotor_torque(w1, w2, w3, w4, p[MOT_LKF], p[MOT_KT], p[CF0] * s1, p[CF0 + 1] * s2,
                              p[CF0 + 2] * s3, p[CF0 + 3] * s4, s1, s2, s3, s4)
    # --- RigidBody.step (RK4) under the rig's stage torque ---
    (nw, nx, ny, nz), (n0, n1, n2) = rk4_rig_step(
        qw, qx, qy, qz, ts0, ts1, ts2, p[GM0] + dmx, p[GM0 + 1] + dmy, p[GM0 + 2] + dmz, rx + dcx, ry + dcy,
        rz + dcz, p[VISC0], p[VISC0 + 1], p[VISC0 + 2], p[COUL0], p[COUL0 + 1], p[COUL0 + 2], p[RIG_K],
        (p[RB_AX], p[RB_AX + 1], p[RB_AX + 2]), (p[RB_IX], p[RB_IX + 1], p[RB_IX + 2]), dt)
    s[Q0], s[Q0 + 1], s[Q0 + 2], s[Q0 + 3] = nw, nx, ny, nz
    s[W0], s[W0 + 1], s[W0 + 2] = n0, n1, n2
    s[ROT0], s[ROT0 + 1], s[ROT0 + 2], s[ROT0 + 3] = w1, w2, w3, w4
    s[SAT0], s[SAT0 + 1], s[SAT0 + 2] = (1.0 if sat0 else 0.0), (1.0 if sat1 else 0.0), (1.0 if sat2 else 0.0)
    # --- the record ---
    out[O_TE], out[O_TE + 1], out[O_TE + 2] = te0, te1, te2
    out[O_TS], out[O_TS + 1], out[O_TS + 2] = ts0, ts1, ts2
    out[O_ETA], out[O_ETA + 1], out[O_ETA + 2] = e0, e1, e2
    out[O_SIGMA], out[O_SIGMA + 1], out[O_SIGMA + 2] = m0, m1, m2
    out[O_R1], out[O_R1 + 1], out[O_R1 + 2] = r10, r11, r12
    out[O_R2], out[O_R2 + 1], out[O_R2 + 2] = x20, x21, x22
    out[O_XI], out[O_XI + 1], out[O_XI + 2] = xv0, xv1, xv2
    out[O_SR], out[O_SR + 1], out[O_SR + 2] = sr0, sr1, sr2
    out[O_UI], out[O_UI + 1], out[O_UI + 2] = ui0, ui1, ui2
    out[O_UD], out[O_UD + 1], out[O_UD + 2] = u0, u1, u2
    out[O_FC], out[O_FC + 1], out[O_FC + 2] = fc0, fc1, fc2
    out[O_FV], out[O_FV + 1], out[O_FV + 2] = fh0, fh1, fh2
    out[O_SH], out[O_SH + 1], out[O_SH + 2] = sh0, sh1, sh2
    out[O_GAIN], out[O_GAIN + 1], out[O_GAIN + 2] = g0, g1, g2
    out[O_ROT], out[O_ROT + 1], out[O_ROT + 2], out[O_ROT + 3] = v1, v2, v3, v4
    out[O_SAT], out[O_SAT + 1], out[O_SAT + 2] = s[SAT0], s[SAT0 + 1], s[SAT0 + 2]
    out[O_Q], out[O_Q + 1], out[O_Q + 2], out[O_Q + 3] = qw, qx, qy, qz
