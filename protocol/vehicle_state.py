"""Vehicle state carried in MAVLink fields, not prose (docs/architecture.md, "The link"). Pure.

Failsafe. The SITL's HEARTBEAT says whether a failsafe is active and why:
- `system_status` is MAV_STATE_CRITICAL while any failsafe is active, MAV_STATE_ACTIVE
  when armed without one, MAV_STATE_STANDBY when disarmed without one;
- `custom_mode` holds the causes as bits (FAILSAFE_BITS): bit 0 setpoint stream lost
  (reference levelled), bit 1 GCS heartbeat lost (disarmed). The heartbeat-lost bit stays
  set until the next arming, so a GCS that comes back sees why the vehicle disarmed.

Parameter refusals. When the SITL refuses a PARAM_SET it answers PARAM_VALUE with the
unchanged value and a STATUSTEXT in exactly this form:

    PARAM_SET refused: <NAME>: <reason>

`<NAME>` is the parameter's exact id (no spaces; at most 16 characters). The GCS matches
a pending set by that exact name, so a refusal of TD_H0 never fails a pending TD_H.
"""

from __future__ import annotations

import re

from pymavlink.dialects.v20 import common as mav

FAILSAFE_SETPOINT_LOST = 1 << 0
FAILSAFE_HEARTBEAT_LOST = 1 << 1

#: custom_mode bit -> cause name (the names in gcs events and the TUI)
FAILSAFE_BITS: dict[int, str] = {
    FAILSAFE_SETPOINT_LOST: "setpoint_timeout",
    FAILSAFE_HEARTBEAT_LOST: "gcs_heartbeat_timeout",
}


def heartbeat_state(armed: bool, failsafe_bits: int) -> tuple[int, int]:
    """(system_status, custom_mode) for a HEARTBEAT."""
    if failsafe_bits:
        status = mav.MAV_STATE_CRITICAL
    else:
        status = mav.MAV_STATE_ACTIVE if armed else mav.MAV_STATE_STANDBY
    return status, int(failsafe_bits) & 0xFFFFFFFF


def failsafe_causes(system_status: int, custom_mode: int) -> tuple[str, ...]:
    """The active failsafe causes of a HEARTBEAT from this SITL (empty: none)."""
    if system_status != mav.MAV_STATE_CRITICAL and not custom_mode:
        return ()
    causes = tuple(name for bit, name in FAILSAFE_BITS.items() if custom_mode & bit)
    if system_status == mav.MAV_STATE_CRITICAL and not causes:
        return ("unknown",)
    return causes


PARAM_REFUSAL_PREFIX = "PARAM_SET refused: "
_REFUSAL = re.compile(r"^PARAM_SET refused: ([A-Za-z0-9_]{1,16}): (.*)$", re.DOTALL)


def param_refusal_text(name: str, reason: str) -> str:
    """The STATUSTEXT the SITL sends when it refuses a PARAM_SET of `name`."""
    return f"{PARAM_REFUSAL_PREFIX}{name}: {reason}"


def parse_param_refusal(text: str) -> tuple[str, str] | None:
    """(name, reason) if `text` is a parameter refusal in the fixed form, else None."""
    m = _REFUSAL.match(text)
    return (m.group(1), m.group(2)) if m else None
