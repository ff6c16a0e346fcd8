"""The link's fixed facts: identities, periods, ports and simulation command ids (docs/architecture.md, "The link")."""

from __future__ import annotations

VEHICLE_SYSID = 1
VEHICLE_COMPID = 1
GCS_SYSID = 255
GCS_COMPID = 190

DEFAULT_LISTEN_HOST = "127.0.0.1"
DEFAULT_LISTEN_PORT = 14560

CONTROL_PERIOD_NS = 1_000_000  #: 1 kHz control loop
SETPOINT_PERIOD_NS = 5_000_000  #: 200 Hz SET_ATTITUDE_TARGET
TELEMETRY_PERIOD_NS = 66_000_000  #: telemetry bundle
HEARTBEAT_PERIOD_NS = 1_000_000_000  #: HEARTBEAT and SYS_STATUS

CONTROL_PERIOD_S = CONTROL_PERIOD_NS / 1e9
SETPOINT_PERIOD_S = SETPOINT_PERIOD_NS / 1e9

#: Lockstep: the largest step one setpoint may advance the vehicle clock.
LOCKSTEP_MAX_STEP_NS = 1_000_000_000

# Simulation commands in MAV_CMD's user range.
CMD_SIM_LOAD = 31010  #: p1 mass kg, p2 x m, p3 y m, p4 duration s (0 = until cleared), p5-7 body torque N m
CMD_SIM_GUST = 31011  #: p1, p2 peak force N under rotors 1 and 2, p3 decay s
CMD_SIM_RESET = 31012  #: level, controller states zeroed, loads cleared

#: DEBUG_VECT names of the telemetry bundle.
DEBUG_VECT_NAMES = ("FC", "FV", "GAIN", "UD", "DIST")

#: SET_ATTITUDE_TARGET type_mask: ignore body roll, pitch and yaw rates (bits 0-2).
SETPOINT_TYPE_MASK = 0b0000_0111
