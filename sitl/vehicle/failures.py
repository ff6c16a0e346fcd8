"""Failure injection: what a MAV_CMD_INJECT_FAILURE (420) asks and what the vehicle answers. Pure.

PX4's meaning (docs/failures.md): param 1 FAILURE_UNIT, param 2 FAILURE_TYPE, param 3 the
instance (0 = all), each a whole number carried as a float. The vehicle supports:

- FAILURE_UNIT_SYSTEM_MOTOR, instances 1-4 (0 = all four): OK (full thrust), OFF (no
  thrust), WRONG (half thrust). The thrust and the drag torque the rotor produces are scaled.
- FAILURE_UNIT_SENSOR_GYRO, instance 1 (0 = all, the one gyro): OK, STUCK (the last value
  held), GARBAGE (ten times the noise), DELAYED (20 ms late).

`decide(params, enabled)` gives the answer: DENIED while SYS_FAILURE_EN is 0 (checked
first, as PX4's commander does), UNSUPPORTED for any other unit or type, invalid (DENIED,
counted as a bad frame) for a parameter that is not a whole number or an instance the unit
does not have, ACCEPTED otherwise, with the STATUSTEXT that says what happened
("failure injected: motor 1 WRONG (half thrust)", "failure cleared: gyro").

`FaultState` is the vehicle's set of active faults: faults persist until OK is injected
for them (arming, disarming and the 31012 reset do not clear them), as in PX4.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from protocol.scenario import FAILURE_INSTANCES

UNIT_MOTOR = mav.FAILURE_UNIT_SYSTEM_MOTOR
UNIT_GYRO = mav.FAILURE_UNIT_SENSOR_GYRO
#: the vehicle's motors and gyros: one place (protocol.scenario), which the scenario file check reads too
N_MOTORS = FAILURE_INSTANCES["motor"]
N_GYROS = FAILURE_INSTANCES["gyro"]

#: the thrust scale of a motor per FAILURE_TYPE
MOTOR_SCALES: dict[int, float] = {
    mav.FAILURE_TYPE_OK: 1.0,
    mav.FAILURE_TYPE_OFF: 0.0,
    mav.FAILURE_TYPE_WRONG: 0.5,
}
#: what each motor failure type does, for people
MOTOR_EFFECTS: dict[int, str] = {
    mav.FAILURE_TYPE_OFF: "no thrust",
    mav.FAILURE_TYPE_WRONG: "half thrust",
}


class GyroMode(enum.Enum):
    """The gyro's fault mode; the member names are those of sitl.plant.sensors.GyroFault."""

    OK = "OK"
    STUCK = "STUCK"
    GARBAGE = "GARBAGE"
    DELAYED = "DELAYED"


GYRO_MODES: dict[int, GyroMode] = {
    mav.FAILURE_TYPE_OK: GyroMode.OK,
    mav.FAILURE_TYPE_STUCK: GyroMode.STUCK,
    mav.FAILURE_TYPE_GARBAGE: GyroMode.GARBAGE,
    mav.FAILURE_TYPE_DELAYED: GyroMode.DELAYED,
}
GYRO_EFFECTS: dict[GyroMode, str] = {
    GyroMode.STUCK: "last value held",
    GyroMode.GARBAGE: "ten times the noise",
    GyroMode.DELAYED: "20 ms late",
}

#: Outcome of a decision that is neither accepted, denied nor unsupported: the parameters are
#: wrong (the link handler answers DENIED and counts a bad frame).
INVALID = -1


def unit_name(unit: int) -> str:
    """'SYSTEM_MOTOR (101)', or the number alone for a unit the dialect does not name."""
    entry = mav.enums["FAILURE_UNIT"].get(unit)
    return f"{entry.name.removeprefix('FAILURE_UNIT_')} ({unit})" if entry is not None else f"unit {unit}"


def type_name(ftype: int) -> str:
    """'WRONG', or 'type N' for a type the dialect does not name."""
    entry = mav.enums["FAILURE_TYPE"].get(ftype)
    return entry.name.removeprefix("FAILURE_TYPE_") if entry is not None else f"type {ftype}"


@dataclass(frozen=True, slots=True)
class FailureRequest:
    """One MAV_CMD_INJECT_FAILURE: unit (FAILURE_UNIT), ftype (FAILURE_TYPE), instance (0 = all)."""

    unit: int
    ftype: int
    instance: int

    def describe(self) -> str:
        """The STATUSTEXT of this request once accepted."""
        if self.unit == UNIT_MOTOR:
            what = f"motor {self.instance}" if self.instance else "motors 1-4"
            if self.ftype == mav.FAILURE_TYPE_OK:
                return f"failure cleared: {what}"
            return f"failure injected: {what} {type_name(self.ftype)} ({MOTOR_EFFECTS[self.ftype]})"
        mode = GYRO_MODES[self.ftype]
        if mode is GyroMode.OK:
            return "failure cleared: gyro"
        return f"failure injected: gyro {mode.value} ({GYRO_EFFECTS[mode]})"


@dataclass(frozen=True, slots=True)
class FailureDecision:
    """The answer: result (a MAV_RESULT, or INVALID), the STATUSTEXT (or None), the request
    when accepted."""

    result: int
    text: str | None
    request: FailureRequest | None = None

    @property
    def accepted(self) -> bool:
        return bool(self.result == mav.MAV_RESULT_ACCEPTED)


def _whole(x: float) -> int | None:
    if not math.isfinite(x) or abs(x - round(x)) > 1e-3:
        return None
    return int(round(x))


def decide(params: Sequence[float], enabled: bool) -> FailureDecision:
    """What the vehicle answers to a 420 with these params 1-7; enabled: SYS_FAILURE_EN = 1."""
    if not enabled:
        return FailureDecision(mav.MAV_RESULT_DENIED,
                               "failure injection refused: SYS_FAILURE_EN is 0 (set it to 1 to allow it)")
    unit, ftype, instance = (_whole(float(p)) for p in params[:3])
    if unit is None or ftype is None or instance is None:
        return FailureDecision(INVALID, "failure injection refused: unit, type and instance must be whole numbers")
    if unit == UNIT_MOTOR:
        if ftype not in MOTOR_SCALES:
            return FailureDecision(mav.MAV_RESULT_UNSUPPORTED,
                                   f"failure injection: {type_name(ftype)} of a motor is not supported "
                                   "(OK, OFF, WRONG)")
        if not 0 <= instance <= N_MOTORS:
            return FailureDecision(INVALID, f"failure injection refused: no motor {instance} "
                                            f"(1-{N_MOTORS}, or 0 = all)")
    elif unit == UNIT_GYRO:
        if ftype not in GYRO_MODES:
            return FailureDecision(mav.MAV_RESULT_UNSUPPORTED,
                                   f"failure injection: {type_name(ftype)} of the gyro is not supported "
                                   "(OK, STUCK, GARBAGE, DELAYED)")
        if not 0 <= instance <= N_GYROS:
            return FailureDecision(INVALID, f"failure injection refused: no gyro {instance} (1, or 0 = all)")
    else:
        return FailureDecision(mav.MAV_RESULT_UNSUPPORTED,
                               f"failure injection: {unit_name(unit)} is not supported (SYSTEM_MOTOR, SENSOR_GYRO)")
    req = FailureRequest(unit, ftype, instance)
    return FailureDecision(mav.MAV_RESULT_ACCEPTED, req.describe(), req)


@dataclass(frozen=True, slots=True)
class FaultState:
    """The active faults: each motor's thrust scale (1 front, 2 right, 3 back, 4 left; 1.0 = OK)
    and the gyro's mode."""

    motor_scale: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    gyro: GyroMode = GyroMode.OK

    @property
    def any(self) -> bool:
        return self.gyro is not GyroMode.OK or any(s != 1.0 for s in self.motor_scale)

    def apply(self, req: FailureRequest) -> FaultState:
        """The state after an accepted request."""
        if req.unit == UNIT_MOTOR:
            scale = MOTOR_SCALES[req.ftype]
            m = list(self.motor_scale)
            for i in range(N_MOTORS):
                if req.instance in (0, i + 1):
                    m[i] = scale
            return FaultState((m[0], m[1], m[2], m[3]), self.gyro)
        return FaultState(self.motor_scale, GYRO_MODES[req.ftype])

    def describe(self) -> str:
        """'none', or e.g. 'motor 1 at 50 %, gyro STUCK'."""
        parts = [f"motor {i + 1} at {s * 100:g} %" for i, s in enumerate(self.motor_scale) if s != 1.0]
        if self.gyro is not GyroMode.OK:
            parts.append(f"gyro {self.gyro.value}")
        return ", ".join(parts) if parts else "none"

    def fields(self) -> dict[str, object]:
        """The onboard log's view: motor_thrust_scale (4 floats), gyro (mode name)."""
        return {"motor_thrust_scale": list(self.motor_scale), "gyro": self.gyro.value}


NO_FAULTS = FaultState()


@dataclass(frozen=True, slots=True)
class FaultEvent:
    """A failure injected or cleared: the STATUSTEXT's text and the faults active after it
    (the onboard log's /fc/events, stamped with the first tick it acts on)."""

    text: str
    faults: FaultState

    def fields(self, t_ns: int) -> dict[str, object]:
        """The /fc/events message: t_ns, text, motor_thrust_scale, gyro."""
        return {"t_ns": t_ns, "text": self.text, **self.faults.fields()}
