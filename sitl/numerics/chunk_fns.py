"""The batch tick: `sitl.vehicle.tick.Vehicle.tick` for N vehicles, marked by jit (docs/batch.md).

It lives with the numerics, so that their digest (sitl.numerics.jit.numerics_digest) covers it:
the ahead-of-time module that exports it beside the scalar tick (sitl.numerics.aot) and numba's
cache are both rebuilt when it changes. The batch runs it through sitl.studies.batch.kernel.

One call advances every vehicle of a slice by the ticks of one chunk. Each tick is
`sitl.numerics.tick_fns.vehicle_tick` on the vehicle's rows (columns of sitl.numerics.layout),
the compiled tick the scalar path runs too (docs/batch.md, "The compiled tick"); what is
written here is the TD's phase, the loads' sum and the records kept.
"""

from __future__ import annotations

import numpy as np

from sitl.numerics.jit import jit
from sitl.numerics.layout import N_STATE, O_ETA, O_SAT, O_TE, O_UD, OUT_WIDTH
from sitl.numerics.tick_fns import vehicle_tick

__all__ = ["N_STATE", "REC_WIDTH", "step_chunk"]

#: Columns of a tick record R[v, k, column]: eta (as the law saw it), eta_ref, true eta, u_D, saturated.
REC_WIDTH = 13


@jit
def step_chunk(S: np.ndarray, P: np.ndarray, ctrl: np.ndarray, td_every: np.ndarray, noise: np.ndarray,
               ref: np.ndarray, t_s: np.ndarray, k0: int, loads: np.ndarray, n_loads: np.ndarray,
               rec: np.ndarray, rec_row: np.ndarray, rec_k0: int, dt: float) -> None:
    """Advance vehicles 0..N-1 of S by the len(t_s) ticks of one chunk.

    noise[v, j, 6]: tick j's sensor draws (already scaled); ref[j, 3]: the reference held at
    tick j; t_s[j]: the disturbance models' time of tick j (s since arming); k0: ticks since
    arming at the chunk's first tick; loads[v, l, 8]: (start_s, end_s, moment xyz, torque xyz);
    rec[rec_row[v], rec_k0 + j, :] gets tick j's record when rec_row[v] >= 0. Each tick is
    sitl.numerics.tick_fns.vehicle_tick on the vehicle's rows, the scalar path's compiled tick.
    """
    n_v = S.shape[0]
    n_t = t_s.shape[0]
    out = np.empty(OUT_WIDTH)
    for v in range(n_v):
        s = S[v]
        p = P[v]
        law = ctrl[v]
        every = td_every[v]
        nl = n_loads[v]
        row = rec_row[v]
        vnoise = noise[v]
        phase = k0 % every  # ticks since arming modulo the TD period, counted on
        for j in range(n_t):
            td_due = phase == 0
            phase += 1
            if phase == every:
                phase = 0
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
            vehicle_tick(s, p, law, td_due, vnoise, j, ref[j, 0], ref[j, 1], ref[j, 2],
                         dmx, dmy, dmz, dcx, dcy, dcz, dt, out)
            if row >= 0:
                kk = rec_k0 + j
                rec[row, kk, 0], rec[row, kk, 1], rec[row, kk, 2] = out[O_ETA], out[O_ETA + 1], out[O_ETA + 2]
                rec[row, kk, 3], rec[row, kk, 4], rec[row, kk, 5] = ref[j, 0], ref[j, 1], ref[j, 2]
                rec[row, kk, 6], rec[row, kk, 7], rec[row, kk, 8] = out[O_TE], out[O_TE + 1], out[O_TE + 2]
                rec[row, kk, 9], rec[row, kk, 10], rec[row, kk, 11] = out[O_UD], out[O_UD + 1], out[O_UD + 2]
                rec[row, kk, 12] = out[O_SAT + 2]
