"""A run of one vehicle's armed ticks in one compiled call (docs/batch.md, "The compiled tick").

The offline runner and lockstep advance the vehicle by the ticks between two setpoints
(`sitl.link.handler.LinkHandler.advance`); `tick_run` flies them as
`sitl.numerics.tick_fns.vehicle_tick`, tick after tick, as the scalar path's compiled tick does,
and keeps each tick's record with the disturbances' true torque after it (the record the
onboard log and the metrics take), so that the ticks of a run cost no Python each. Its
numerics digest covers this module too (sitl.numerics.jit.numerics_digest).
"""

from __future__ import annotations

import numpy as np

from sitl.numerics.jit import jit
from sitl.numerics.layout import O_DIST, O_Q
from sitl.numerics.rigid_fns import lever_torque
from sitl.numerics.tick_fns import vehicle_tick

__all__ = ["tick_run"]


@jit
def tick_run(s: np.ndarray, p: np.ndarray, law: int, k0: int, every: int, noise: np.ndarray, i0: int,
             rf0: float, rf1: float, rf2: float, aff: np.ndarray, dt: float, rows: np.ndarray) -> None:
    """Advance the vehicle of state row s by len(rows) armed ticks, the reference rf held.

    k0: ticks since arming at the first (the TD steps when that count is a multiple of `every`,
    as `Vehicle.tick` decides); noise[i0 + j]: tick j's sensor draws; aff[j]: tick j's
    disturbance moment and torque (DisturbanceSet.affine_Nm, N m). rows[j] gets tick j's record
    (columns O_* of sitl.numerics.layout) and at O_DIST the disturbances' torque at the step's
    start, as Airframe.dist_torque_Nm reports it.
    """
    phase = k0 % every
    for j in range(rows.shape[0]):
        r = rows[j]
        mx, my, mz = aff[j, 0], aff[j, 1], aff[j, 2]
        tx, ty, tz = aff[j, 3], aff[j, 4], aff[j, 5]
        vehicle_tick(s, p, law, phase == 0, noise, i0 + j, rf0, rf1, rf2, mx, my, mz, tx, ty, tz, dt, r)
        phase += 1
        if phase == every:
            phase = 0
        if mx == 0.0 and my == 0.0 and mz == 0.0:
            r[O_DIST], r[O_DIST + 1], r[O_DIST + 2] = tx, ty, tz
        else:
            gx, gy, gz = lever_torque(mx, my, mz, r[O_Q], r[O_Q + 1], r[O_Q + 2], r[O_Q + 3])
            r[O_DIST], r[O_DIST + 1], r[O_DIST + 2] = gx + tx, gy + ty, gz + tz
