"""Who the vehicle is: its first HEARTBEAT as a `VehicleIdentity`, autopilots named as people know them."""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

__all__ = ["AUTOPILOT_NAMES", "OUR_AUTOPILOT", "VehicleIdentity", "autopilot_name", "with_article"]

#: the autopilot this project's SITL says it is in its HEARTBEAT
OUR_AUTOPILOT = mav.MAV_AUTOPILOT_GENERIC
#: autopilots named as people know them
AUTOPILOT_NAMES = {mav.MAV_AUTOPILOT_PX4: "PX4", mav.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}


def with_article(name: str) -> str:
    """'an ArduPilot', 'a PX4'."""
    return f"an {name}" if name[:1] in "AEIOU" else f"a {name}"


def autopilot_name(autopilot: int) -> str:
    """'PX4', 'ArduPilot', or the MAV_AUTOPILOT enum's name without its prefix ('GENERIC')."""
    if autopilot in AUTOPILOT_NAMES:
        return AUTOPILOT_NAMES[autopilot]
    entry = mav.enums["MAV_AUTOPILOT"].get(autopilot)
    return entry.name.removeprefix("MAV_AUTOPILOT_") if entry is not None else f"autopilot {autopilot}"


@dataclass(frozen=True, slots=True)
class VehicleIdentity:
    """The vehicle the link follows, from its first HEARTBEAT."""

    sysid: int
    compid: int
    autopilot: int
    vehicle_type: int

    @property
    def foreign(self) -> bool:
        """Another autopilot than this project's SITL (PX4, ArduPilot...)."""
        return self.autopilot != OUR_AUTOPILOT

    def describe(self) -> str:
        what = f"{with_article(autopilot_name(self.autopilot))} autopilot" if self.foreign else "the rdcdrc SITL"
        return f"vehicle {self.sysid}/{self.compid} ({what})"

    def refusal(self) -> str | None:
        """Why a scenario cannot be flown on this vehicle (None: it can)."""
        if not self.foreign:
            return None
        return (f"vehicle {self.sysid}/{self.compid} is {with_article(autopilot_name(self.autopilot))} autopilot "
                f"(HEARTBEAT autopilot {self.autopilot}), not the rdcdrc SITL: its parameters, simulation "
                f"commands and lockstep are not this project's")

