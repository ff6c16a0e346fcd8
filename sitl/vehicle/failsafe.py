"""Failsafes: setpoint loss -> level reference; GCS heartbeat loss -> disarm. Pure.

See docs/link.md, "Flight modes". What is active is reported by the link handler in MAVLink
fields (protocol.vehicle_state): HEARTBEAT system_status CRITICAL and the SYS_STATUS health bit
of the setpoint stream while it is lost (`setpoint_lost`), CRITICAL from the heartbeat failsafe's
disarm until the next arming (`disarmed_by_heartbeat_loss`).

Every method takes its times from the caller: the setpoint timeout always on the
vehicle clock (ns since boot), the heartbeat timeout on whatever clock the runner
passes as `hb_now_ns` (the vehicle clock in real time, the wall clock in lockstep,
where the vehicle may run 30 times faster than the GCS's 1 Hz heartbeat).
Timeouts are given in seconds on each call, so a changed FS_* parameter applies at once.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class FailsafeEvent(enum.Enum):
    SETPOINT_LOST = "setpoint lost"
    SETPOINT_RESUMED = "setpoint resumed"
    HEARTBEAT_LOST = "heartbeat lost"


@dataclass(slots=True)
class Failsafe:
    """State of both failsafes."""

    last_setpoint_ns: int | None = None
    setpoint_lost: bool = False
    last_heartbeat_ns: int | None = None
    _armed_at_ns: int | None = None
    heartbeat_lost: bool = False
    #: the heartbeat failsafe disarmed the vehicle; cleared at the next arming
    disarmed_by_heartbeat_loss: bool = False

    # --- inputs -----------------------------------------------------------------------------

    def on_setpoint(self, t_ns: int) -> FailsafeEvent | None:
        """A valid setpoint arrived at vehicle time t_ns; SETPOINT_RESUMED if the failsafe was active."""
        self.last_setpoint_ns = t_ns
        if self.setpoint_lost:
            self.setpoint_lost = False
            return FailsafeEvent.SETPOINT_RESUMED
        return None

    def on_heartbeat(self, hb_now_ns: int) -> None:
        """A GCS heartbeat arrived."""
        self.last_heartbeat_ns = hb_now_ns
        self.heartbeat_lost = False

    def on_arm(self, hb_now_ns: int) -> None:
        """Arming: without any heartbeat so far, the heartbeat timeout counts from now."""
        self._armed_at_ns = hb_now_ns
        self.heartbeat_lost = False
        self.disarmed_by_heartbeat_loss = False

    def reset_setpoint_clock(self) -> None:
        """Forget the setpoint stream (the vehicle clock restarted)."""
        self.last_setpoint_ns = None
        self.setpoint_lost = False

    # --- queries ----------------------------------------------------------------------------

    def setpoint_fresh(self, t_ns: int, timeout_s: float) -> bool:
        """True when a valid setpoint arrived less than timeout_s ago (the arming condition)."""
        return self.last_setpoint_ns is not None and t_ns - self.last_setpoint_ns < timeout_s * 1e9

    def setpoint_age_s(self, t_ns: int) -> float | None:
        return None if self.last_setpoint_ns is None else (t_ns - self.last_setpoint_ns) * 1e-9

    def check_setpoint(self, t_ns: int, timeout_s: float, armed: bool) -> FailsafeEvent | None:
        """SETPOINT_LOST once, at the first vehicle time >= last setpoint + timeout, while armed."""
        if self.setpoint_lost or not armed or self.last_setpoint_ns is None:
            return None
        if t_ns - self.last_setpoint_ns >= timeout_s * 1e9:
            self.setpoint_lost = True
            return FailsafeEvent.SETPOINT_LOST
        return None

    def heartbeat_reference_ns(self) -> int | None:
        """What the heartbeat timeout counts from: the last heartbeat, else the arming; None while
        the failsafe cannot fire (already lost, or neither happened)."""
        if self.heartbeat_lost:
            return None
        return self.last_heartbeat_ns if self.last_heartbeat_ns is not None else self._armed_at_ns

    def check_heartbeat(self, hb_now_ns: int, timeout_s: float, armed: bool) -> FailsafeEvent | None:
        """HEARTBEAT_LOST once while armed when no heartbeat came for timeout_s (from arming if none ever came)."""
        ref = self.last_heartbeat_ns if self.last_heartbeat_ns is not None else self._armed_at_ns
        if not armed or self.heartbeat_lost or ref is None:
            return None
        if hb_now_ns - ref >= timeout_s * 1e9:
            self.heartbeat_lost = True
            self.disarmed_by_heartbeat_loss = True
            return FailsafeEvent.HEARTBEAT_LOST
        return None
