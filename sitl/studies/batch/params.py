"""What the batch tick does not model (docs/batch.md, "What falls back").

The constants rows are `sitl.vehicle.rows`' (the compiled tick's); `unsupported` adds what a
campaign run needs beyond one vehicle's tick: the link and the failsafe.
"""

from __future__ import annotations

from collections.abc import Mapping

from sitl.link.emulator import LinkConfig
from sitl.vehicle.rows import tick_unsupported


def unsupported(values: Mapping[str, float]) -> str | None:
    """Why the batch tick cannot fly a vehicle with these parameter values, or None if it can.

    Not modelled: what the compiled tick does not (sitl.vehicle.rows.tick_unsupported), swinging
    loads, the emulated link (LINK_*), and failsafe timeouts short enough to fire in a scenario flight
    (docs/batch.md, "What falls back").
    """
    why = tick_unsupported(values)
    if why is not None:
        return why
    if values["SIM_PEND_LEN"] > 0.0:  # the scalar vehicle hands the swinging ticks to the Python tick
        return "swinging loads (SIM_PEND_LEN > 0)"
    if LinkConfig.from_values(values).active:
        return "the emulated link (LINK_*)"
    if values["FS_SP_TIMEOUT"] <= 0.005 or values["FS_HB_TIMEOUT"] <= 1.0:
        return "a failsafe timeout shorter than the scenario's setpoint or heartbeat period"
    return None
