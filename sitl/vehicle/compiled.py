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
and the tick record; `CompiledTick.run` flies a run of ticks in one call instead
(`sitl.numerics.run_fns.tick_run`, `Vehicle.tick_run`), the coefficients gathered first and the
records kept as rows (`sitl.vehicle.records.TickRun`, read by `tick_record`).

Nothing here compiles in the middle of a flight: `warm_up()` compiles (or loads from numba's
cache) before a runner starts its loop, and a vehicle uses the compiled tick only once warm
(`ready()`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from runtime.imports import skipped_import
from sitl.control.base import ControlOutput
from sitl.control.cdrc import CdrcController
from sitl.control.pid import PidController
from sitl.control.rdcdrc import RdcdrcController
from sitl.numerics import layout as col
from sitl.numerics.layout import TICK_NS
from sitl.numerics.tick_fns import delay_lines
from sitl.vehicle.records import TickRecord, TickRun
from sitl.vehicle.rows import initial_state, state_width, tick_unsupported, vehicle_constants

if TYPE_CHECKING:
    from sitl.control.base import AttitudeController
    from sitl.control.guard import MeasurementGuard
    from sitl.plant.airframe import Airframe
    from sitl.plant.sensors import DelayLine, Sensors

_BUILT_IN = (PidController, CdrcController, RdcdrcController)
Vec3 = tuple[float, float, float]
#: The record's columns where tick_record reads them by position (sitl.numerics.layout's O_* names;
#: tests/test_compiled_tick.py holds the two equal).
OUT_POSITIONS = {"O_TE": 0, "O_TS": 3, "O_ETA": 6, "O_SIGMA": 9, "O_R1": 12, "O_R2": 15, "O_XI": 18, "O_SR": 21,
                 "O_UI": 24, "O_UD": 27, "O_FC": 30, "O_FV": 33, "O_SH": 36, "O_GAIN": 39, "O_ROT": 42,
                 "O_SAT": 46, "O_Q": 49, "O_DIST": 53}
_state: dict[str, Any] = {}  # the compiled function once warm (filled by warm_up)
#: GyroFault member name -> the compiled tick's GYRO_MODE code
_GYRO_MODES = {"OK": col.GYRO_OK, "STUCK": col.GYRO_STUCK, "GARBAGE": col.GYRO_GARBAGE, "DELAYED": col.GYRO_DELAYED}


def available() -> str | None:
    """None if numba can be imported here, else why not (the [studies] extra installs it)."""
    import importlib.util

    if importlib.util.find_spec("numba") is None:  # found, not imported: the ahead-of-time tick needs no numba
        return "numba is not installed (pip install -e '.[studies]')"
    return None


def warm_up(*, blas: bool = True, aot: bool = True, build: str = "background") -> None:
    """Load the tick now, before any loop starts: the ahead-of-time module (sitl.numerics.aot,
    built first on a fresh checkout), else numba's JIT (compiled, or loaded from numba's cache);
    ImportError without numba. Later vehicles of this process may use it (`ready()`).

    ``aot=False`` takes numba's JIT whatever is built (tests, benchmarks). ``build``: what to do
    when the module is missing (sitl.numerics.aot.BUILD_MODES: "background" by default, "wait"
    builds it first). ``blas=False`` is for an entry point's own process (`sitl`, `sitl sim`),
    which compiles nothing else: if it comes to the JIT, numba then registers no linear algebra
    (np.dot, np.linalg in compiled code) for this process, and so skips importing scipy.linalg to
    look for BLAS, about half of the JIT's warm-up (docs/benchmarks.md, "Starting a SITL"). A
    process that has scipy.linalg already is left as it is."""
    if "tick" in _state:
        return
    from protocol.params import ParamStore

    fn: Any = None
    run: Any = None
    if aot:
        from sitl.numerics import aot as ahead

        fn = ahead.load(build=build)
        if fn is not None:
            run = ahead.load_entry(ahead.RUN_ENTRY, build=build)
    # numba imports scipy.linalg.cython_blas when it first loads its registries (at the JIT's first
    # call), and registers its linear algebra if that works
    with contextlib.nullcontext() if blas or run is not None else skipped_import("scipy.linalg"):
        if run is None:
            from sitl.numerics.jit import compiled
            from sitl.numerics.run_fns import tick_run
            from sitl.numerics.tick_fns import vehicle_tick

            fn, run = compiled(vehicle_tick), compiled(tick_run)
        _first_call(fn, run, ParamStore().as_dict())
    _state["run"] = run
    _state["tick"] = fn


def _first_call(fn: Any, run: Any, values: Mapping[str, float]) -> None:
    """One tick of a default vehicle, and a run of one (the JIT compiles or loads here, not in a loop)."""
    c = vehicle_constants(values)
    fn(initial_state(c.row), c.row, c.ctrl, True, np.zeros((1, 6)), 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
       0.0, 1e-3, np.empty(col.OUT_WIDTH))
    run(initial_state(c.row), c.row, c.ctrl, 0, 1, np.zeros((1, 6)), 0, 0.0, 0.0, 0.0, np.zeros((1, 6)), 1e-3,
        np.empty((1, col.RUN_WIDTH)))


def tick_source() -> str | None:
    """Which compiled tick this process loaded: "aot" (the ahead-of-time module), "jit" (numba's),
    or None before warm_up()."""
    fn = _state.get("tick")
    if fn is None:
        return None
    return "jit" if hasattr(fn, "py_func") else "aot"


def ready() -> bool:
    """True once warm_up() has run in this process."""
    return "tick" in _state


def tick_record(t_ns: int, ctrl: int, ref: Vec3, o: Sequence[float], dist_Nm: Vec3) -> TickRecord:
    """The TickRecord of a compiled tick from its record o (columns O_* of sitl.numerics.layout, read
    by position: OUT_POSITIONS), the reference it held and the disturbances' torque."""
    out = ControlOutput((o[12], o[13], o[14]), (o[15], o[16], o[17]), (o[18], o[19], o[20]),
                        (o[21], o[22], o[23]), (o[24], o[25], o[26]), (o[27], o[28], o[29]),
                        (o[30], o[31], o[32]), (o[33], o[34], o[35]), (o[36], o[37], o[38]),
                        (o[39], o[40], o[41]))
    return TickRecord(t_ns, ctrl, (o[6], o[7], o[8]), (o[9], o[10], o[11]), ref, out, (o[0], o[1], o[2]),
                      (o[3], o[4], o[5]), (o[42], o[43], o[44], o[45]), dist_Nm, o[48] != 0.0)


def row_record(t_ns: int, ctrl: int, ref: Vec3, o: Sequence[float]) -> TickRecord:
    """The TickRecord of one row of a run (Vehicle.tick_run): tick_record with the disturbances'
    torque the row holds at O_DIST."""
    d = col.O_DIST
    return tick_record(t_ns, ctrl, ref, o, (o[d], o[d + 1], o[d + 2]))


def run_records(run: TickRun) -> list[TickRecord]:
    """The TickRecords of a run of ticks (Vehicle.tick_run), as tick() would have given them."""
    t0, ctrl, ref = run.t0_ns, run.ctrl, run.eta_ref
    return [row_record(t0 + j * TICK_NS, ctrl, ref, o) for j, o in enumerate(run.rows())]


def eligible(values: Mapping[str, float], controller: AttitudeController) -> str | None:
    """Why a vehicle with these parameter values and this law must take the Python tick, or None if
    the compiled one can fly it (injected failures included: the hand-over takes them)."""
    if not ready():
        return "the compiled tick is not warm (sitl.vehicle.compiled.warm_up)"
    kind: type = type(controller)
    if kind not in _BUILT_IN:  # exactly a built-in class, not a subclass
        return "a plug-in law"
    return tick_unsupported(values)


class CompiledTick:
    """One vehicle's rows and its compiled tick.

    values: the parameter values the airframe was built from at arming, with the laws' gains
    as they are now; thrust_N: the total thrust held.
    """

    __slots__ = ("s", "p", "law", "dt_s", "out", "_fn")

    def __init__(self, values: Mapping[str, float], thrust_N: float, dt_s: float) -> None:
        c = vehicle_constants(values, thrust_N)
        self.p = c.row
        self.law = c.ctrl
        self.dt_s = dt_s
        # the scalar path's row has room for an injected DELAYED gyro's line after the latency lines
        self.s = initial_state(c.row, state_width(c.row) + 3 * int(c.row[col.DELAYED_TICKS]))
        self.out = np.empty(col.OUT_WIDTH)
        self._fn = _state["tick"]

    def set_thrust(self, thrust_N: float) -> None:
        self.p[col.THRUST] = thrust_N

    def set_gains(self, values: Mapping[str, float]) -> None:
        """New gains from the next tick on, states kept. values: every parameter, the plant's as built
        at arming and the laws' as they are now (Vehicle._law_values)."""
        self.p = vehicle_constants(values, float(self.p[col.THRUST])).row

    def step(self, td_due: bool, ref: Vec3, noise: np.ndarray, row: int, affine: tuple[Vec3, Vec3]) -> list[float]:
        """One armed tick (td_due: the TD steps; ref: the reference held, rad; noise[row]: this
        tick's scaled draws; affine: the disturbances' moment and torque, N m): its record, the
        columns O_* of sitl.numerics.layout (`tick_record` reads them)."""
        (mx, my, mz), (tx, ty, tz) = affine
        self._fn(self.s, self.p, self.law, td_due, noise, row, ref[0], ref[1], ref[2], mx, my, mz, tx, ty, tz,
                 self.dt_s, self.out)
        return self.out.tolist()  # type: ignore[no-any-return]

    def run(self, k0: int, td_every: int, ref: Vec3, noise: np.ndarray, row: int,
            affine: np.ndarray) -> np.ndarray:
        """len(affine) armed ticks in one call (sitl.numerics.run_fns.tick_run): k0 ticks since arming
        at the first, the TD every td_every ticks, noise[row + j] and affine[j] (moment, torque, N m)
        tick j's; each tick's record (O_* columns) with the disturbances' torque at O_DIST, a row
        a tick."""
        rows = np.empty((affine.shape[0], col.RUN_WIDTH))
        _state["run"](self.s, self.p, self.law, k0, td_every, noise, row, ref[0], ref[1], ref[2], affine, self.dt_s,
                      rows)
        return rows

    def excite(self, d_rad_s2: Vec3 | None) -> None:
        """The excitation added to u_D from the next tick on (None: none; Vehicle.excite)."""
        s = self.s
        if d_rad_s2 is None:
            s[col.EXC_ON] = 0.0
            return
        s[col.EXC_ON] = 1.0
        s[col.EXC0], s[col.EXC0 + 1], s[col.EXC0 + 2] = d_rad_s2

    @property
    def law_u_D(self) -> Vec3:
        """The law's own u_D on the last tick flown with an excitation, before it."""
        s = self.s
        return (float(s[col.LU0]), float(s[col.LU0 + 1]), float(s[col.LU0 + 2]))

    @property
    def rejected(self) -> int:
        return int(self.s[col.REJECTED])

    @property
    def saturated(self) -> tuple[bool, bool, bool]:
        s = self.s
        return s[col.SAT0] != 0.0, s[col.SAT0 + 1] != 0.0, s[col.SAT0 + 2] != 0.0

    # --- the hand-over ----------------------------------------------------------------------------

    def from_objects(self, controller: AttitudeController, airframe: Airframe, guard: MeasurementGuard,
                     saturated: tuple[bool, bool, bool]) -> None:
        """Take the state of the readable objects."""
        s = self.s
        s[col.Q0:col.Q0 + 4] = airframe.quaternion
        s[col.W0:col.W0 + 3] = airframe.omega_body()
        s[col.ROT0:col.ROT0 + 4] = airframe.true_rotor_speeds()
        td = controller.td  # type: ignore[attr-defined]
        s[col.X10:col.X10 + 3] = td.eta_r1
        s[col.X20:col.X20 + 3] = td.eta_r2
        s[col.XI0:col.XI0 + 3] = td.xi
        s[col.TD_TICKS] = td.ticks_since_step
        if isinstance(controller, PidController):
            s[col.PI0:col.PI0 + 3] = controller.integral
            s[col.PF0:col.PF0 + 3] = controller.sigma_filtered
            s[col.PRIMED] = 1.0 if controller.primed else 0.0
        elif isinstance(controller, CdrcController | RdcdrcController):
            s[col.SH0:col.SH0 + 3] = controller.observer.sigma_hat
            s[col.FH0:col.FH0 + 3] = controller.observer.f_hat
            if isinstance(controller, RdcdrcController):
                s[col.FC0:col.FC0 + 3] = controller.drc.f_c
        eta, sigma = guard.last_good
        s[col.GE0:col.GE0 + 3] = eta
        s[col.GS0:col.GS0 + 3] = sigma
        s[col.REJECTED] = guard.rejected_count
        s[col.SAT0:col.SAT0 + 3] = [1.0 if x else 0.0 for x in saturated]
        sensors = airframe.sensors
        s[col.GR0:col.GR0 + 3] = sensors.last_sigma
        # a rig's states (sitl.plant.imu, sitl.plant.estimator, sitl.plant.esc)
        if sensors.vibration is not None:
            s[col.VIB0:col.VIB0 + 4] = sensors.vibration.angles_rad
        if sensors.lowpass is not None:
            started, x1, x2, y1, y2 = sensors.lowpass.state()
            s[col.LPF_STARTED] = 1.0 if started else 0.0
            s[col.LX10:col.LX10 + 3], s[col.LX20:col.LX20 + 3] = x1, x2
            s[col.LY10:col.LY10 + 3], s[col.LY20:col.LY20 + 3] = y1, y2
        if sensors.estimator is not None:
            est = sensors.estimator.estimate
            s[col.CF_STARTED] = 0.0 if est is None else 1.0
            if est is not None:
                s[col.CFE0:col.CFE0 + 3] = est
        if airframe.esc_delay is not None:
            _line_into_row(s, col.N_STATE, airframe.esc_delay.contents(), col.ESC_IDX)
        # the injected failures (sitl.plant.airframe.PlantFaults) and the sensors' delay lines
        faults = airframe.faults()
        s[col.MF0:col.MF0 + 4] = faults.motor_thrust_scale
        s[col.GYRO_MODE] = _GYRO_MODES[faults.gyro.name]
        s[col.STUCK0:col.STUCK0 + 3] = sensors.stuck_sigma
        for line, first, idx_col, started_col in self._sensor_lines(sensors):
            if line is not None:
                values = line.contents()
                _line_into_row(s, first, values, idx_col)
                s[started_col] = 1.0 if values else 0.0

    def to_objects(self, controller: AttitudeController, airframe: Airframe, guard: MeasurementGuard) -> None:
        """Give the state back to the readable objects (the saturation flags: `saturated`)."""
        v = self.s.tolist()

        def vec(i: int) -> tuple[float, float, float]:
            return (v[i], v[i + 1], v[i + 2])

        airframe.set_state((v[col.Q0], v[col.Q0 + 1], v[col.Q0 + 2], v[col.Q0 + 3]), vec(col.W0), normalise=False)
        airframe.set_rotor_speeds((v[col.ROT0], v[col.ROT0 + 1], v[col.ROT0 + 2], v[col.ROT0 + 3]))
        sensors = airframe.sensors
        sensors.last_sigma = vec(col.GR0)
        if sensors.vibration is not None:
            sensors.vibration.set_angles((v[col.VIB0], v[col.VIB0 + 1], v[col.VIB0 + 2], v[col.VIB0 + 3]))
        if sensors.lowpass is not None:
            sensors.lowpass.set_state(v[col.LPF_STARTED] != 0.0, vec(col.LX10), vec(col.LX20), vec(col.LY10),
                                      vec(col.LY20))
        if sensors.estimator is not None:
            sensors.estimator.set_estimate(vec(col.CFE0) if v[col.CF_STARTED] != 0.0 else None)
        delay = airframe.esc_delay
        if delay is not None:
            delay.load(_line_from_row(v, col.N_STATE, 4, delay.ticks, col.ESC_IDX))  # type: ignore[arg-type]
        for line, first, idx_col, started_col in self._sensor_lines(sensors):
            if line is not None:
                line.load(_line_from_row(v, first, 3, line.ticks, idx_col)  # type: ignore[arg-type]
                          if v[started_col] != 0.0 else [])

        controller.td.set_state(vec(col.X10), vec(col.X20), vec(col.XI0), int(v[col.TD_TICKS]))  # type: ignore[attr-defined]
        if isinstance(controller, PidController):
            controller.set_state(vec(col.PI0), vec(col.PF0), v[col.PRIMED] != 0.0)
        elif isinstance(controller, CdrcController | RdcdrcController):
            controller.observer.sigma_hat = vec(col.SH0)
            controller.observer.f_hat = vec(col.FH0)
            if isinstance(controller, RdcdrcController):
                controller.drc.f_c = vec(col.FC0)
        guard.restore(vec(col.GE0), vec(col.GS0), int(v[col.REJECTED]))

    def _sensor_lines(self, sensors: Sensors) -> list[tuple[DelayLine | None, int, int, int]]:
        """(line, first column, next-slot column, started column) of the attitude's, the gyro's and a
        DELAYED gyro's delay lines (sitl.numerics.tick_fns.delay_lines)."""
        att0, gyro0, fault0 = delay_lines(self.p)
        return [(sensors.attitude_line, att0, col.ATT_IDX, col.ATT_STARTED),
                (sensors.gyro_line, gyro0, col.GYRO_IDX, col.GYRO_STARTED),
                (sensors.fault_line, fault0, col.FLT_IDX, col.FLT_STARTED)]


def _line_into_row(s: np.ndarray, first: int, values: Sequence[Sequence[float]], idx_col: int) -> None:
    """A delay line's values (oldest first) into the row from column first, its next slot the oldest."""
    s[first:first + sum(len(x) for x in values)] = [c for x in values for c in x]
    s[idx_col] = 0.0


def _line_from_row(v: list[float], first: int, width: int, ticks: int, idx_col: int) -> list[tuple[float, ...]]:
    """A delay line's values from the row (the list of its floats), oldest first: the ring read from
    its next slot on."""
    slots = [tuple(v[j:j + width]) for j in range(first, first + width * ticks, width)]
    k = int(v[idx_col])
    return slots[k:] + slots[:k]
