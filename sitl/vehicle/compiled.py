"""The compiled tick on the scalar path: one `Vehicle`'s armed ticks as one compiled call each
(docs/batch.md, "The compiled tick").

`CompiledTick` holds the vehicle's state and constants rows (sitl.numerics.layout) and steps
them with `sitl.numerics.tick_fns.vehicle_tick`, numba's compiled form of the function the batch
kernel runs. The vehicle keeps its readable objects (the law, the airframe, the guard, the
sensors' generator, the disturbances): the compiled tick takes their state when it starts
(`from_objects`) and gives it back when the vehicle leaves it (`to_objects`: disarm, reset, a
failure injected, a law's gain the tick does not model), so either path can continue the other
to the bit. What stays in Python every tick: the noise draws (the sensors' own block), the
disturbances' coefficients (`DisturbanceSet.affine_Nm`, gusts and their turbulence included)
and the tick record.

Nothing here compiles in the middle of a flight: `warm_up()` compiles (or loads from numba's
cache) before a runner starts its loop, and a vehicle uses the compiled tick only once warm
(`ready()`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from sitl.control.cdrc import CdrcController
from sitl.control.pid import PidController
from sitl.control.rdcdrc import RdcdrcController
from sitl.numerics.layout import (
    CTRL_CDRC,
    CTRL_PID,
    FC0,
    FH0,
    GE0,
    GS0,
    OUT_WIDTH,
    PF0,
    PI0,
    PRIMED,
    Q0,
    REJECTED,
    ROT0,
    SAT0,
    SH0,
    TD_TICKS,
    THRUST,
    W0,
    X10,
    X20,
    XI0,
)
from sitl.vehicle.rows import initial_state, tick_unsupported, vehicle_constants

if TYPE_CHECKING:
    from sitl.control.base import AttitudeController
    from sitl.control.guard import MeasurementGuard
    from sitl.plant.airframe import Airframe

_BUILT_IN = (PidController, CdrcController, RdcdrcController)
_state: dict[str, Any] = {}  # the compiled function once warm (filled by warm_up)


def available() -> str | None:
    """None if numba can be imported here, else why not (the [studies] extra installs it)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return "numba is not installed (pip install -e '.[studies]')"
    return None


def warm_up() -> None:
    """Compile the tick (or load it from numba's cache) now, before any loop starts; ImportError
    without numba. Later vehicles of this process may use it (`ready()`)."""
    if "tick" in _state:
        return
    from protocol.params import ParamStore
    from sitl.numerics.jit import compiled
    from sitl.numerics.tick_fns import vehicle_tick

    fn = compiled(vehicle_tick)
    c = vehicle_constants(ParamStore().as_dict())
    s = initial_state(c.row)
    fn(s, c.row, c.ctrl, True, np.zeros((1, 6)), 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1e-3,
       np.empty(OUT_WIDTH))
    _state["tick"] = fn


def ready() -> bool:
    """True once warm_up() has run in this process."""
    return "tick" in _state


def eligible(values: Mapping[str, float], controller: AttitudeController, faults_any: bool) -> str | None:
    """Why a vehicle with these parameter values, this law and these faults must take the Python
    tick, or None if the compiled one can fly it."""
    if not ready():
        return "the compiled tick is not warm (sitl.vehicle.compiled.warm_up)"
    if not isinstance(controller, _BUILT_IN) or type(controller) not in _BUILT_IN:  # exactly a built-in class
        return "a plug-in law"
    if faults_any:
        return "an injected failure"
    return tick_unsupported(values)


class CompiledTick:
    """One vehicle's rows and its compiled tick.

    values: the parameter values the airframe was built from at arming, with the laws' gains
    as they are now; thrust_N: the total thrust held.
    """

    __slots__ = ("s", "p", "law", "dt_s", "out", "_fn", "_values")

    def __init__(self, values: Mapping[str, float], thrust_N: float, dt_s: float) -> None:
        c = vehicle_constants(values, thrust_N)
        self._values = dict(values)
        self.p = c.row
        self.law = c.ctrl
        self.dt_s = dt_s
        self.s = initial_state(c.row)
        self.out = np.empty(OUT_WIDTH)
        self._fn = _state["tick"]

    def set_thrust(self, thrust_N: float) -> None:
        self.p[THRUST] = thrust_N

    def set_gains(self, values: Mapping[str, float]) -> None:
        """New gains (the laws' and the TD's parameters) from the next tick on; states kept."""
        merged = dict(self._values)
        merged.update(values)
        thrust = float(self.p[THRUST])
        self.p = vehicle_constants(merged, thrust).row

    def step(self, td_due: bool, ref: tuple[float, float, float], noise: np.ndarray, row: int,
             affine: tuple[tuple[float, float, float], tuple[float, float, float]]) -> list[float]:
        """One armed tick; the record's floats (columns O_* of sitl.numerics.layout)."""
        (mx, my, mz), (tx, ty, tz) = affine
        self._fn(self.s, self.p, self.law, td_due, noise, row, ref[0], ref[1], ref[2], mx, my, mz, tx, ty, tz,
                 self.dt_s, self.out)
        return self.out.tolist()  # type: ignore[no-any-return]

    @property
    def rejected(self) -> int:
        return int(self.s[REJECTED])

    @property
    def saturated(self) -> tuple[bool, bool, bool]:
        s = self.s
        return s[SAT0] != 0.0, s[SAT0 + 1] != 0.0, s[SAT0 + 2] != 0.0

    # --- the hand-over ----------------------------------------------------------------------------

    def from_objects(self, controller: AttitudeController, airframe: Airframe, guard: MeasurementGuard,
                     saturated: tuple[bool, bool, bool]) -> None:
        """Take the state of the readable objects."""
        s = self.s
        s[Q0:Q0 + 4] = airframe.quaternion
        s[W0:W0 + 3] = airframe.omega_body()
        s[ROT0:ROT0 + 4] = airframe.true_rotor_speeds()
        td = controller.td  # type: ignore[attr-defined]
        s[X10:X10 + 3] = td.eta_r1
        s[X20:X20 + 3] = td.eta_r2
        s[XI0:XI0 + 3] = td.xi
        s[TD_TICKS] = td.ticks_since_step
        if isinstance(controller, PidController):
            s[PI0:PI0 + 3] = controller.integral
            s[PF0:PF0 + 3] = controller.sigma_filtered
            s[PRIMED] = 1.0 if controller.primed else 0.0
        elif isinstance(controller, CdrcController | RdcdrcController):
            s[SH0:SH0 + 3] = controller.observer.sigma_hat
            s[FH0:FH0 + 3] = controller.observer.f_hat
            if isinstance(controller, RdcdrcController):
                s[FC0:FC0 + 3] = controller.drc.f_c
        eta, sigma = guard.last_good
        s[GE0:GE0 + 3] = eta
        s[GS0:GS0 + 3] = sigma
        s[REJECTED] = guard.rejected_count
        s[SAT0:SAT0 + 3] = [1.0 if x else 0.0 for x in saturated]

    def to_objects(self, controller: AttitudeController, airframe: Airframe, guard: MeasurementGuard) -> None:
        """Give the state back to the readable objects (the saturation flags: `saturated`)."""
        v = self.s.tolist()

        def vec(i: int) -> tuple[float, float, float]:
            return (v[i], v[i + 1], v[i + 2])

        airframe.set_state((v[Q0], v[Q0 + 1], v[Q0 + 2], v[Q0 + 3]), vec(W0), normalise=False)
        airframe.set_rotor_speeds((v[ROT0], v[ROT0 + 1], v[ROT0 + 2], v[ROT0 + 3]))
        airframe.sensors.last_sigma = vec(GS0)
        controller.td.set_state(vec(X10), vec(X20), vec(XI0), int(v[TD_TICKS]))  # type: ignore[attr-defined]
        if self.law == CTRL_PID and isinstance(controller, PidController):
            controller.set_state(vec(PI0), vec(PF0), v[PRIMED] != 0.0)
        elif isinstance(controller, CdrcController | RdcdrcController):
            controller.observer.sigma_hat = vec(SH0)
            controller.observer.f_hat = vec(FH0)
            if self.law != CTRL_CDRC and isinstance(controller, RdcdrcController):
                controller.drc.f_c = vec(FC0)
        guard.restore(vec(GE0), vec(GS0), int(v[REJECTED]))
