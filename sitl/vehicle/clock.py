"""The lockstep clock rule of the SITL.

Real time runs on the shared absolute-deadline scheduler, `runtime.realtime`
(`DeadlineScheduler`, `WallTimer`, timer slack and SCHED_FIFO knobs), the same code the
GCS's setpoint streamer uses; it is re-exported here for the SITL's own modules.

Lockstep: the vehicle clock only moves when a setpoint asks; `lockstep_ticks` is the
pure rule that says how many 1 ms ticks a setpoint stamped `time_boot_ms` runs. See
docs/architecture.md, "Timing and threads".
"""

from __future__ import annotations

from runtime.realtime import (
    DEFAULT_MAX_CATCH_UP_NS,
    DEFAULT_SPIN_NS,
    DeadlineScheduler,
    RealtimeResult,
    WallTimer,
    get_timer_slack_ns,
    set_timer_slack_ns,
    try_realtime_scheduling,
)

__all__ = [
    "DEFAULT_MAX_CATCH_UP_NS", "DEFAULT_SPIN_NS", "DeadlineScheduler", "RealtimeResult", "WallTimer",
    "get_timer_slack_ns", "lockstep_ticks", "set_timer_slack_ns", "try_realtime_scheduling",
]


def lockstep_ticks(vehicle_t_ns: int, stamp_ms: int, tick_ns: int, max_step_ns: int) -> int:
    """Ticks a lockstep setpoint stamped `stamp_ms` runs from vehicle time vehicle_t_ns.

    0 for a setpoint from the past or the present; otherwise enough ticks to reach the
    stamp, at most max_step_ns of vehicle time.
    """
    target_ns = int(stamp_ms) * 1_000_000
    ahead_ns = target_ns - vehicle_t_ns
    if ahead_ns <= 0:
        return 0
    return min(ahead_ns, max_step_ns) // tick_ns
