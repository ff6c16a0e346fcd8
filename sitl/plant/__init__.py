"""The simulated airframe on its 3-DOF rig: pure models stepped by the caller."""

from sitl.plant.airframe import Airframe, PlantFaults
from sitl.plant.config import AirframeConfig
from sitl.plant.disturbances import Disturbance, DisturbanceError, DisturbanceSet, Gust, HangingLoad
from sitl.plant.motors import Mixer, Motors
from sitl.plant.rig import Rig
from sitl.plant.rigid_body import RigidBody
from sitl.plant.sensors import GyroFault, Sensors

__all__ = [
    "Airframe",
    "AirframeConfig",
    "Disturbance",
    "DisturbanceError",
    "DisturbanceSet",
    "Gust",
    "GyroFault",
    "HangingLoad",
    "Mixer",
    "Motors",
    "PlantFaults",
    "Rig",
    "RigidBody",
    "Sensors",
]
