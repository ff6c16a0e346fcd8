"""Vehicle state carried in MAVLink fields, not prose (docs/link.md, "Flight modes"). Pure.

Flight mode. HEARTBEAT `custom_mode` in PX4's layout (below), with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
in `base_mode`, so standard ground stations (MAVSDK's telemetry.flight_mode()) read it.

Failsafe. Never in `custom_mode`: HEARTBEAT `system_status` is MAV_STATE_CRITICAL while a failsafe
is active (MAV_STATE_ACTIVE armed without one, MAV_STATE_STANDBY disarmed without one); SYS_STATUS
health bits say which (`HEALTH_BITS`: the setpoint stream lost, the onboard log stopped); a
disarmed vehicle that stays CRITICAL was disarmed by the GCS heartbeat failsafe (kept until the
next arming: `GCS_HEARTBEAT_CAUSE`); a STATUSTEXT goes out on each change.

Parameter refusals. When the SITL refuses a PARAM_SET it answers PARAM_VALUE with the
unchanged value and a STATUSTEXT in exactly this form:

    PARAM_SET refused: <NAME>: <reason>

`<NAME>` is the parameter's exact id (no spaces; at most 16 characters). The GCS matches
a pending set by that exact name, so a refusal of TD_H0 never fails a pending TD_H.
"""

from __future__ import annotations

import re

from pymavlink.dialects.v20 import common as mav

# --- Flight modes and failsafe fields (docs/link.md, "Flight modes") ------------------------------
#
# HEARTBEAT `custom_mode` in PX4's layout: main mode in bits 16-23 (sub mode 24-31, 0 here), with
# MAV_MODE_FLAG_CUSTOM_MODE_ENABLED in `base_mode`. Failsafe causes are never in `custom_mode`:
# `system_status` is MAV_STATE_CRITICAL during one, SYS_STATUS health bits say which (below), and a
# STATUSTEXT goes out on each change.

PX4_MAIN_MODE_SHIFT = 16
MODE_OFFBOARD = 6  #: PX4_CUSTOM_MAIN_MODE_OFFBOARD: SET_ATTITUDE_TARGET from outside
MODE_STABILIZED = 7  #: PX4_CUSTOM_MAIN_MODE_STABILIZED: level attitude hold, the airframe's own thrust
MODE_NAMES: dict[int, str] = {MODE_OFFBOARD: "OFFBOARD", MODE_STABILIZED: "STABILIZED"}


def custom_mode_of(main_mode: int) -> int:
    """HEARTBEAT custom_mode for a PX4 main mode (sub mode 0)."""
    return (int(main_mode) & 0xFF) << PX4_MAIN_MODE_SHIFT


def main_mode_of(custom_mode: int) -> int:
    """The PX4 main mode in a HEARTBEAT custom_mode."""
    return (int(custom_mode) >> PX4_MAIN_MODE_SHIFT) & 0xFF


def mode_name(custom_mode: int) -> str:
    """"OFFBOARD", "STABILIZED", or "mode N" for a main mode this vehicle does not have."""
    main = main_mode_of(custom_mode)
    return MODE_NAMES.get(main, f"mode {main}")


#: SYS_STATUS health bit -> failsafe or fault cause (present and enabled always; not healthy during it).
#: The setpoint stream is the vehicle's pilot input: RC_RECEIVER; the onboard log: LOGGING.
HEALTH_SETPOINT_STREAM = mav.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
HEALTH_ONBOARD_LOG = mav.MAV_SYS_STATUS_LOGGING
HEALTH_BITS: dict[int, str] = {
    HEALTH_SETPOINT_STREAM: "setpoint_timeout",
    HEALTH_ONBOARD_LOG: "onboard_log_stopped",
}
#: what SYS_STATUS reports as present and enabled (the bits above plus the sensors and loops it has)
SENSORS_PRESENT: int = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_AHRS
                   | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                   | HEALTH_SETPOINT_STREAM | HEALTH_ONBOARD_LOG)


def sensors_health(unhealthy_causes: tuple[str, ...] | frozenset[str]) -> int:
    """SYS_STATUS onboard_control_sensors_health: every present bit healthy except those of the causes."""
    bad = 0
    for bit, name in HEALTH_BITS.items():
        if name in unhealthy_causes:
            bad |= bit
    return int(SENSORS_PRESENT) & ~bad & 0xFFFFFFFF


def health_causes(present: int, health: int) -> tuple[str, ...]:
    """The causes whose SYS_STATUS bit is present but not healthy (empty: none)."""
    return tuple(name for bit, name in HEALTH_BITS.items() if present & bit and not health & bit)


#: the cause a GCS reads from a disarmed vehicle whose system_status is CRITICAL (the heartbeat
#: failsafe's disarm, kept until the next arming: no SYS_STATUS bit of `common` names a GCS link)
GCS_HEARTBEAT_CAUSE = "gcs_heartbeat_timeout"


PARAM_REFUSAL_PREFIX = "PARAM_SET refused: "
_REFUSAL = re.compile(r"^PARAM_SET refused: ([A-Za-z0-9_]{1,16}): (.*)$", re.DOTALL)


def param_refusal_text(name: str, reason: str) -> str:
    """The STATUSTEXT the SITL sends when it refuses a PARAM_SET of `name`."""
    return f"{PARAM_REFUSAL_PREFIX}{name}: {reason}"


def parse_param_refusal(text: str) -> tuple[str, str] | None:
    """(name, reason) if `text` is a parameter refusal in the fixed form, else None."""
    m = _REFUSAL.match(text)
    return (m.group(1), m.group(2)) if m else None
