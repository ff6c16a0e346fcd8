"""The rows the compiled tick reads and writes (docs/batch.md, "The compiled tick").

A vehicle's constants row P[column], its state row S[column] and one tick's record
OUT[column], as flat float arrays: `sitl.numerics.tick_fns.vehicle_tick` steps one vehicle
one tick on them, the scalar path (`sitl.vehicle.compiled`) and the batch kernel
(`sitl.studies.batch.kernel`) alike. `sitl.vehicle.rows` fills P from the parameter values.
"""

from __future__ import annotations

#: One control tick: ns, and s (vehicle time is a count of them).
TICK_NS = 1_000_000
TICK_S = TICK_NS * 1e-9

# Columns of the constants row (P[column]).
(JN0, JN1, JN2, THRUST, MIX_INV_KF, MIX_INV_LKF, MIX_INV_KT, MIX_SMIN, MIX_SMAX,
 MOT_ALPHA, MOT_LO, MOT_HI, MOT_LKF, MOT_KT, EFF0, EFF1, EFF2, EFF3, CF0, CF1, CF2, CF3,
 RB_AX, RB_AY, RB_AZ, RB_IX, RB_IY, RB_IZ, GM0, GM1, GM2, VISC0, VISC1, VISC2, COUL0, COUL1, COUL2,
 RIG_K, BIAS0, BIAS1, BIAS2, TD_R0, TD_H0, TD_HS, K1, K2, K3, DELTA, INV_DELTA,
 SMO_A1, SMO_A2, SMO_G1, SMO_G2, DRC_G, AP0, AP1, AP2, RP0, RP1, RP2, RI0, RI1, RI2,
 RD0, RD1, RD2, INT_LIM, PID_ALPHA, KA,
 # a rig's imperfections (docs/plant.md): the ESC's delay (ticks), levels and level step, the rig's
 # lag (RIG_LAG 1: spin-up and spin-down factors, the slew limit's step), the gyro's LSB, the
 # vibration's amplitude and phases (PSI0 + 3 rotor + axis), the gyro low-pass (LPF_ON 1, its
 # coefficients) and the complementary filter (CF_ON 1, K dt, dt)
 ESC_DELAY, ESC_STEPS, ESC_Q, RIG_LAG, LAG_UP, LAG_DN, SLEW_STEP, GYRO_QUANT, VIB_A,
 LPF_ON, LPF_B0, LPF_B1, LPF_B2, LPF_A1, LPF_A2, CF_ON, CF_KDT, CF_DT,
 # the hard plant's sensor latency (whole ticks)
 ATT_LAT, GYRO_LAT,
 # an injected gyro failure's constants (sitl.plant.sensors): GARBAGE's noise gain, DELAYED's ticks
 GARBAGE_GAIN, DELAYED_TICKS, PSI0) = range(92)
N_CONST = PSI0 + 12

# Columns of the state row (S[column]): attitude quaternion, body rates, rotor speeds, the TD
# (x1, x2, xi), the observer (sigma_hat, fv_hat), the DRC (f_c), PID's integrators and
# filtered rates, the guard's last good values, the mixer's saturation flags, PID's primed
# flag, ticks since the TD's last step, and the guard's count of rejected measurements; then a
# rig's: the rotors' angles (the vibration), the gyro low-pass (started, x[k-1], x[k-2], y[k-1],
# y[k-2]), the complementary filter (started, its estimate), the raw gyro (what a STUCK fault
# holds), the ESC delay line's next slot, and the sensor latency lines' next slots and started
# flags; the injected failures (MF: each motor's thrust scale, 1 OK; GYRO_MODE: the gyro fault's
# GYRO_MODES code; STUCK: the value a STUCK gyro holds; the DELAYED fault's line's next slot and
# started flag); an excitation added to the law's output u_D before the mixer (EXC_ON 1: on, EXC:
# this tick's, set by the runner; LU: the law's own u_D of the last tick, before it: `sitl margins`,
# sitl.vehicle.tick.Vehicle.excite). The delay lines themselves follow at N_STATE: the ESC's (4 commands per tick of
# P[ESC_DELAY]), then the attitude's and the gyro's (3 true values per tick of P[ATT_LAT] and
# P[GYRO_LAT]), then, on the scalar path only, the DELAYED fault's (3 values per tick of
# P[DELAYED_TICKS]); sitl.numerics.tick_fns.delay_lines and sitl.vehicle.rows.state_width give it.
(Q0, Q1, Q2, Q3, W0, W1, W2, ROT0, ROT1, ROT2, ROT3, X10, X11, X12, X20, X21, X22, XI0, XI1, XI2,
 SH0, SH1, SH2, FH0, FH1, FH2, FC0, FC1, FC2, PI0, PI1, PI2, PF0, PF1, PF2, GE0, GE1, GE2, GS0, GS1, GS2,
 SAT0, SAT1, SAT2, PRIMED, TD_TICKS, REJECTED,
 VIB0, VIB1, VIB2, VIB3, LPF_STARTED, LX10, LX11, LX12, LX20, LX21, LX22, LY10, LY11, LY12, LY20, LY21, LY22,
 CF_STARTED, CFE0, CFE1, CFE2, GR0, GR1, GR2, ESC_IDX,
 ATT_IDX, ATT_STARTED, GYRO_IDX, GYRO_STARTED,
 MF0, MF1, MF2, MF3, GYRO_MODE, STUCK0, STUCK1, STUCK2, FLT_IDX, FLT_STARTED,
 EXC_ON, EXC0, EXC1, EXC2, LU0, LU1, LU2, N_STATE) = range(94)

# Columns of one tick's record (OUT[column]): the true attitude and rates at the tick's start,
# the measurements as the law saw them, the law's output (sitl.control.base.ControlOutput's
# fields in order), the rotor speeds after the step, the mixer's saturation flags (1.0 / 0.0)
# and the attitude quaternion at the step's start (where the disturbances' torque is reported).
(O_TE, O_TS, O_ETA, O_SIGMA, O_R1, O_R2, O_XI, O_SR, O_UI, O_UD, O_FC, O_FV, O_SH, O_GAIN) = range(0, 42, 3)
O_ROT = 42
O_SAT = 46
O_Q = 49
OUT_WIDTH = 53
#: A run of ticks (sitl.numerics.run_fns.tick_run) keeps each tick's record and, after it, the
#: disturbances' true torque at the step's start (N m; sitl.plant.airframe.Airframe.dist_torque_Nm).
O_DIST = 53
RUN_WIDTH = 56

#: GYRO_MODE codes: sitl.plant.sensors.GyroFault OK, STUCK, GARBAGE, DELAYED.
GYRO_OK, GYRO_STUCK, GYRO_GARBAGE, GYRO_DELAYED = 0, 1, 2, 3

#: Controller codes of the compiled tick (CTRL_TYPE of the three built-in laws).
CTRL_PID, CTRL_CDRC, CTRL_RDCDRC = 0, 1, 2
