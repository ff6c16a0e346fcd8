"""What one control tick produces: the data of the onboard log's /fc/control and /fc/truth."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from sitl.control.base import ControlOutput
from sitl.numerics.vectors import Vec3
from sitl.vehicle.failures import FaultEvent

if TYPE_CHECKING:
    import numpy as np


@dataclass(slots=True)
class TickRecord:
    """One 1 ms tick. Read-only by convention: not frozen, because a frozen dataclass costs
    about 1 us more to build (one object.__setattr__ per field), once per tick.

    t_ns: vehicle time of the tick (ns since boot). ctrl: CTRL_TYPE (0 PID, 1 CDRC,
    2 RDCDRC). eta (rad), sigma (rad/s): the measurements the controller saw.
    eta_ref: the reference it was given (rad). control: the law's output.
    truth_eta, truth_sigma: the true attitude and rates; omega_rad_s: rotor speeds;
    dist_torque_Nm: the true torque of the disturbance models (loads, gusts);
    saturated: the mixer clipped a rotor command on this tick.
    events: the failures injected or cleared since the previous tick (the onboard log's /fc/events).
    """

    t_ns: int
    ctrl: int
    eta: Vec3
    sigma: Vec3
    eta_ref: Vec3
    control: ControlOutput
    truth_eta: Vec3
    truth_sigma: Vec3
    omega_rad_s: tuple[float, float, float, float]
    dist_torque_Nm: Vec3
    saturated: bool = False
    events: tuple[FaultEvent, ...] = ()

    def control_fields(self) -> dict:
        """The /fc/control message (field names: docs/architecture.md, "The logs")."""
        c = self.control
        return {
            "t_ns": self.t_ns,
            "ctrl": self.ctrl,
            "eta": self.eta,
            "sigma": self.sigma,
            "eta_ref": self.eta_ref,
            "eta_r1": c.eta_r1,
            "eta_r2": c.eta_r2,
            "xi": c.xi,
            "sigma_r": c.sigma_r,
            "u_I": c.u_I,
            "u_D": c.u_D,
            "f_c": c.f_c,
            "fv_hat": c.fv_hat,
            "sigma_hat": c.sigma_hat,
            "gain": c.gain,
        }

    def truth_fields(self) -> dict:
        """The /fc/truth message (saturated: the mixer clipped a rotor command on this tick)."""
        return {
            "t_ns": self.t_ns,
            "eta": self.truth_eta,
            "sigma": self.truth_sigma,
            "omega_rad_s": self.omega_rad_s,
            "dist_torque_Nm": self.dist_torque_Nm,
            "saturated": self.saturated,
        }


@dataclass(frozen=True, slots=True)
class TickRun:
    """Consecutive armed ticks flown in one compiled call (sitl.vehicle.tick.Vehicle.tick_run).

    t0_ns: the first tick's vehicle time (tick j's is t0_ns + j ms); ctrl: CTRL_TYPE; eta_ref:
    the reference held through the run (rad); table[j]: tick j's record as the compiled tick
    writes it (columns O_* of sitl.numerics.layout, read by sitl.vehicle.compiled.tick_record)
    with the disturbances' true torque at O_DIST, one row of float64 a tick. No events: a tick
    with one is not in a run. A consumer takes the columns it needs from the table (the
    metrics' samples), one tick's row (`row`: the telemetry due), or every row (`rows`: the
    onboard log), so that no run converts more floats than are read.
    """

    t0_ns: int
    ctrl: int
    eta_ref: Vec3
    table: np.ndarray

    def __len__(self) -> int:
        return int(self.table.shape[0])

    def row(self, j: int) -> list[float]:
        """Tick j's record as Python floats."""
        return self.table[j].tolist()  # type: ignore[no-any-return]

    def rows(self) -> list[list[float]]:
        """Every tick's record as Python floats."""
        return self.table.tolist()  # type: ignore[no-any-return]
