"""One control tick, composed in one place: sensors -> guard -> controller -> mixer -> plant.

Both the offline runner and the real-time SITL loop step a `Vehicle`; neither the
vehicle nor anything it holds has a clock, a socket or a logger. Vehicle time is a
tick counter (1 ms per tick), so a run is a pure function of its inputs and seed.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from protocol.mapping import max_total_thrust_n
from protocol.params import ParamError, ParamStore, controller_name, is_gain_param, spec
from sitl.control.base import ControlOutput
from sitl.control.factory import make_controller
from sitl.control.guard import MeasurementGuard
from sitl.numerics.layout import O_Q, TICK_NS, TICK_S
from sitl.numerics.vectors import NO_SATURATION, ZERO3, Vec3
from sitl.plant.airframe import Airframe
from sitl.plant.config import AirframeConfig
from sitl.plant.disturbances import Gust, HangingLoad
from sitl.plant.motors import Mixer
from sitl.plant.sensors import GyroFault
from sitl.vehicle import compiled as compiled_tick
from sitl.vehicle.failures import NO_FAULTS, UNIT_MOTOR, FailureRequest, FaultEvent, FaultState
from sitl.vehicle.records import TickRecord, TickRun

_ZERO_OUTPUT = ControlOutput(ZERO3, ZERO3, ZERO3, ZERO3, ZERO3, ZERO3, ZERO3, ZERO3, ZERO3, ZERO3)
_ZERO_AFFINE = (ZERO3, ZERO3)  #: no disturbance: (moment, torque), N m


@functools.cache
def _zero_affine(count: int) -> np.ndarray:
    """count ticks of no disturbance (tick_run's affine rows, which it only reads)."""
    return np.zeros((count, 6))


class ArmingError(RuntimeError):
    """Arming or a controller change refused; the message says why."""


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    """A small snapshot for telemetry and the ground station."""

    t_ns: int
    armed: bool
    ctrl: int
    thrust_N: float
    rejected_measurements: int


class Vehicle:
    """The simulated quadrotor and its flight controller, stepped one 1 ms tick at a time."""

    def __init__(self, params: ParamStore | None = None, compiled: bool = False) -> None:
        """params: the parameter table (default: the defaults); compiled: fly the armed ticks with
        the compiled tick where it models the vehicle (sitl.vehicle.compiled; the runner warms it
        up first), else the readable classes in CPython. Either gives the same floats."""
        self.params = params if params is not None else ParamStore()
        self._use_compiled = bool(compiled) and compiled_tick.ready()
        self._fast: compiled_tick.CompiledTick | None = None
        #: True while the compiled tick waits for the swinging loads to end (it does not model them)
        self._swing_wait = False
        self.t_ns = 0
        self._t_arm_ns = 0
        self.armed = False
        self._ticks_since_arm = 0
        self._eta_ref: Vec3 = ZERO3
        self._saturated = NO_SATURATION
        self._last_record: TickRecord | None = None
        #: the last tick of a run, its record not built yet: (t_ns, ctrl, reference, row); see last_record
        self._last_run_row: tuple[int, int, Vec3, list[float]] | None = None
        self._faults: FaultState = NO_FAULTS  # injected failures (sitl.vehicle.failures): kept across arming
        self._fault_events: list[FaultEvent] = []
        self._excitation: Vec3 | None = None  # added to the law's u_D before the mixer (excite)
        self._law_u_D: Vec3 = ZERO3
        self._build_plant()
        self._ctrl_type = int(self.params["CTRL_TYPE"])
        self.controller = make_controller(self._ctrl_type, self.params.as_dict(), dt_s=TICK_S)
        self.guard = MeasurementGuard()
        self.thrust_N = self.config.hover_thrust_n(self.params["SIM_THRUST_ACC"])

    # --- set-up -------------------------------------------------------------------------------

    def _build_plant(self) -> None:
        values = self.params.as_dict()
        self._plant_values = values  # what the airframe was built from (SIM_* apply at the next arm)
        self.config = AirframeConfig.from_params(values)
        seed = int(values["SIM_SEED"])
        self._sensor_rng = np.random.default_rng([seed, 0])
        self._dist_rng = np.random.default_rng([seed, 1])
        self.airframe = Airframe(self.config, self._sensor_rng)
        self.sensors = self.airframe.sensors
        self.mixer = Mixer(self.config)
        self._j_nominal = self.config.nominal_inertia
        self._td_every = max(1, round(values["TD_H"] / TICK_S))
        self.airframe.reset_level()

    @property
    def max_thrust_N(self) -> float:
        return max_total_thrust_n(self.config.k_f, self.config.omega_max_rad_s)

    @property
    def ctrl_type(self) -> int:
        return self._ctrl_type

    @property
    def ctrl_name(self) -> str:
        return controller_name(self._ctrl_type)

    @property
    def eta_ref(self) -> Vec3:
        return self._eta_ref

    @property
    def last_record(self) -> TickRecord | None:
        """The last tick's record (after a run, built from the run's last row when first asked)."""
        pending = self._last_run_row
        if pending is not None:
            self._last_run_row = None
            self._last_record = compiled_tick.row_record(*pending)
        return self._last_record

    @property
    def rejected_measurements(self) -> int:
        """Measurements in which the guard held a non-finite component (MeasurementGuard.rejected_count)."""
        fast = self._fast
        return fast.rejected if fast is not None else self.guard.rejected_count

    @property
    def tick_path(self) -> str:
        """"compiled" while the armed ticks run the compiled tick, else "python"."""
        return "compiled" if self._fast is not None else "python"

    def status(self) -> VehicleStatus:
        return VehicleStatus(self.t_ns, self.armed, self._ctrl_type, self.thrust_N, self.rejected_measurements)

    # --- the compiled tick's hand-over (sitl/vehicle/compiled.py) --------------------------------

    def _law_values(self) -> dict[str, float]:
        """The plant's values as built at arming, with the laws' gains as they are now."""
        merged = dict(self._plant_values)
        merged.update({k: v for k, v in self.params.as_dict().items() if is_gain_param(k)})
        return merged

    def _enter_compiled(self) -> None:
        if not (self._use_compiled and self.armed) or self._fast is not None:
            return
        values = self._law_values()
        if compiled_tick.eligible(values, self.controller) is not None:
            return
        if self.airframe.disturbances.swinging(self._sim_time_s()):
            self._swing_wait = True  # a load swings: the Python tick flies until none does (tick())
            return
        self._swing_wait = False
        fast = compiled_tick.CompiledTick(values, self.thrust_N, TICK_S)
        fast.from_objects(self.controller, self.airframe, self.guard, self._saturated)
        fast.excite(self._excitation)
        self._fast = fast

    def _leave_compiled(self) -> None:
        fast = self._fast
        if fast is None:
            return
        fast.to_objects(self.controller, self.airframe, self.guard)
        self._saturated = fast.saturated
        self._law_u_D = fast.law_u_D
        self._fast = None

    # --- an excitation at the law's output (`sitl margins`, `sitl rejection`) ------------------------

    def excite(self, d_rad_s2: Vec3 | None) -> None:
        """From the next armed tick on, add d_rad_s2 to the law's output u_D before the mixer
        (None: nothing added, the default). The law, its observer's inputs and the plant are as
        they are: the law sees the plant driven by u + d, as it would see a disturbance at its
        output. The tick's record carries u + d (what the mixer got); `law_u_D` the law's own."""
        self._excitation = d_rad_s2
        fast = self._fast
        if fast is not None:
            fast.excite(d_rad_s2)

    @property
    def law_u_D(self) -> Vec3:
        """The law's own output u_D on the last armed tick flown with an excitation, before it was added."""
        fast = self._fast
        return fast.law_u_D if fast is not None else self._law_u_D

    # --- commands -----------------------------------------------------------------------------

    def arm(self) -> None:
        """Start flying from zeroed controller states, level, with the generators reseeded."""
        if self.armed:
            return
        self._build_plant()
        if self._faults.any:
            self._apply_faults()  # the rebuilt airframe keeps the injected failures (as PX4: until OK)
        self.controller.reset()
        self._saturated = NO_SATURATION
        self._ticks_since_arm = 0
        self._t_arm_ns = self.t_ns
        self.armed = True
        self._enter_compiled()

    def disarm(self) -> None:
        """Rotors to idle, airframe back at rest on the bracket's stop, level."""
        self._leave_compiled()
        self._swing_wait = False
        self.armed = False
        self.airframe.reset_level()
        self.controller.reset()

    def reset(self) -> None:
        """Simulation reset (31012): level, at rest, controller states zeroed, loads cleared. Keeps armed."""
        self._leave_compiled()
        self.airframe.reset_level()
        self.airframe.disturbances.clear()
        self.controller.reset()
        self._saturated = NO_SATURATION
        self._ticks_since_arm = 0
        self._enter_compiled()

    def set_reference(self, eta_ref: Vec3) -> None:
        """The latest received reference (rad), held until the next one. Must be finite."""
        r = (float(eta_ref[0]), float(eta_ref[1]), float(eta_ref[2]))
        isfinite = math.isfinite
        if not (isfinite(r[0]) and isfinite(r[1]) and isfinite(r[2])):
            raise ValueError(f"reference must be finite, got {r}")
        self._eta_ref = r

    def set_thrust(self, total_thrust_N: float) -> None:
        if not math.isfinite(total_thrust_N) or total_thrust_N < 0:
            raise ValueError(f"thrust must be finite and >= 0, got {total_thrust_N}")
        self.thrust_N = float(total_thrust_N)
        if self._fast is not None:
            self._fast.set_thrust(self.thrust_N)

    def set_param(self, name: str, value: float) -> float:
        """Validate and apply a parameter; ParamError (unchanged) when refused."""
        if name in ("CTRL_TYPE", "CTRL_PRESET") and self.armed:
            if spec(name).validate(value) != self.params[name]:
                raise ParamError(f"{name}: cannot change the controller or its preset while armed (disarm first)")
        stored = self.params.set(name, value)
        if name == "CTRL_TYPE":
            self._ctrl_type = int(stored)
            self.controller = make_controller(self._ctrl_type, self.params.as_dict(), dt_s=TICK_S)
        elif is_gain_param(name):
            # the TD, the preset and every registered law's own rows (plug-ins' included) reach the law live
            self.controller.set_params(self.params.as_dict())
            self._td_every = max(1, round(self.params["TD_H"] / TICK_S))
            if self._fast is not None:
                self._fast.set_gains(self._law_values())
        # SIM_* parameters take effect at the next arm (the airframe is rebuilt there).
        return stored

    def add_load(self, mass_kg: float, x_m: float, y_m: float, duration_s: float,
                 torque_body_Nm: Vec3 = ZERO3) -> None:
        """Hang a mass at body (x, y) and/or apply a body torque, from now, for duration_s (0 = until cleared)."""
        self.airframe.disturbances.add(HangingLoad(mass_kg, x_m, y_m, self._sim_time_s(), duration_s,
                                                   torque_body_Nm, self.config.load_gravity))

    def add_gust(self, peak1_N: float, peak2_N: float, decay_s: float) -> None:
        """Fire the air jets under rotors 1 and 2 now."""
        self.airframe.disturbances.add(Gust(peak1_N, peak2_N, decay_s, self._sim_time_s(), self._dist_rng,
                                            arm_m=self.config.arm_length_m, k_f=self.config.k_f,
                                            k_t=self.config.k_t))

    def clear_disturbances(self) -> None:
        self.airframe.disturbances.clear()

    # --- failure injection (sitl/vehicle/failures.py, docs/failures.md) ---------------------------------

    @property
    def faults(self) -> FaultState:
        """The active injected failures."""
        return self._faults

    def inject_failure(self, request: FailureRequest) -> FaultState:
        """Apply an accepted MAV_CMD_INJECT_FAILURE from the next tick on; the faults persist until
        OK is injected for them (arming, disarming and reset keep them). The next tick's record
        carries the event (the onboard log's /fc/events)."""
        self._leave_compiled()
        self._faults = self._faults.apply(request)
        motor = request.unit == UNIT_MOTOR
        self._apply_faults(motors=motor, gyro=not motor)  # the other unit's fault (a gyro delay line) untouched
        self._fault_events.append(FaultEvent(request.describe(), self._faults))
        self._enter_compiled()  # again once every failure is cleared
        return self._faults

    def _apply_faults(self, motors: bool = True, gyro: bool = True) -> None:
        af = self.airframe
        f = self._faults
        if motors:
            for i, scale in enumerate(f.motor_scale):
                af.set_motor_fault(i, scale)
        if gyro:
            af.set_gyro_fault(GyroFault[f.gyro.value])

    def _sim_time_s(self) -> float:
        """The disturbance models' time: seconds since arming, exact on the 1 ms grid.

        Counting from arming (not from boot) makes a flight armed at any vehicle time
        give the same floats as the offline runner, which arms at 0.
        """
        return (self.t_ns - self._t_arm_ns) / 1e9

    # --- the tick -----------------------------------------------------------------------------

    def tick(self) -> TickRecord:
        """Advance the vehicle by one 1 ms tick.

        The order inside is a contract (docs/architecture.md, "The one tick").
        """
        t_s = self._sim_time_s()
        af = self.airframe
        if self._fast is not None:
            if not (af.disturbances.swinging_loads and af.disturbances.swinging(t_s)):
                return self._tick_compiled(t_s, af)
            self._leave_compiled()  # a load swings from this tick: the Python tick integrates it with the body
            self._swing_wait = True
        elif self._swing_wait and not af.disturbances.swinging(t_s):
            self._enter_compiled()  # the last swinging load has gone
            if self._fast is not None:
                return self._tick_compiled(t_s, af)
        truth_eta = af.euler()
        truth_sigma = af.omega_body()
        if self.armed:
            eta, sigma = self.sensors.measure(truth_eta, truth_sigma)
            eta, sigma = self.guard.filter(eta, sigma)
            td_due = self._ticks_since_arm % self._td_every == 0
            out = self.controller.update(self._eta_ref, eta, sigma, td_due, self._saturated)
            d = self._excitation
            if d is not None:
                u = self._law_u_D = out.u_D
                out = replace(out, u_D=(u[0] + d[0], u[1] + d[1], u[2] + d[2]))
            u = out.u_D
            j = self._j_nominal
            torque = (j[0] * u[0], j[1] * u[1], j[2] * u[2])
            omega_cmd, self._saturated = self.mixer.mix(torque, self.thrust_N)
            af.step(omega_cmd, t_s, TICK_S)
            self._ticks_since_arm += 1
        else:
            eta, sigma = truth_eta, truth_sigma
            out = _ZERO_OUTPUT
        return self._finish(TickRecord(self.t_ns, self._ctrl_type, eta, sigma, self._eta_ref, out, truth_eta,
                                       truth_sigma, af.omega_rotor(), af.dist_torque_Nm(),
                                       self.armed and self._saturated[2]))

    def _tick_compiled(self, t_s: float, af: Airframe) -> TickRecord:
        """tick()'s armed branch as one compiled call (sitl/vehicle/compiled.py): the same floats."""
        noise, row = self.sensors.next_draws()
        aff = af.disturbances.affine_Nm(t_s)
        td_due = self._ticks_since_arm % self._td_every == 0
        o = self._fast.step(td_due, self._eta_ref, noise, row, aff)  # type: ignore[union-attr]
        self._ticks_since_arm += 1
        af.record_disturbance(aff, (o[O_Q], o[O_Q + 1], o[O_Q + 2], o[O_Q + 3]))
        return self._finish(compiled_tick.tick_record(self.t_ns, self._ctrl_type, self._eta_ref, o,
                                                      af.dist_torque_Nm()))

    def tick_run(self, n_ticks: int) -> TickRun | None:
        """Up to n_ticks ticks in one compiled call (sitl.numerics.run_fns.tick_run), the reference
        held: the same floats as that many tick()s, and None (nothing flown) where tick() must fly
        them one at a time: off the compiled tick, a failure's event waiting for its tick's record,
        a swinging load. The run may stop short of n_ticks (at the end of the sensors' noise block);
        the vehicle's last record is the run's last tick's, as tick() leaves it."""
        fast = self._fast
        af = self.airframe
        if fast is None or self._fault_events or af.disturbances.swinging_loads:
            return None
        noise, row, count = self.sensors.next_draws_run(n_ticks)
        t0_ns = self.t_ns
        flat = af.disturbances.affine_run(t0_ns - self._t_arm_ns, count, TICK_NS)  # at the ticks' _sim_time_s
        if flat is None:
            aff = _zero_affine(count)
            last_aff = _ZERO_AFFINE
        else:
            aff = np.array(flat).reshape(count, 6)
            last_aff = ((flat[-6], flat[-5], flat[-4]), (flat[-3], flat[-2], flat[-1]))
        table = fast.run(self._ticks_since_arm, self._td_every, self._eta_ref, noise, row, aff)
        self._ticks_since_arm += count
        last = table[-1].tolist()
        af.record_disturbance(last_aff, (last[O_Q], last[O_Q + 1], last[O_Q + 2], last[O_Q + 3]))
        # the last tick's record, as _finish keeps it, is built only if someone asks (last_record)
        self._last_run_row = (t0_ns + (count - 1) * TICK_NS, self._ctrl_type, self._eta_ref, last)
        self.t_ns = t0_ns + count * TICK_NS
        return TickRun(t0_ns, self._ctrl_type, self._eta_ref, table)

    def _finish(self, rec: TickRecord) -> TickRecord:
        """Keep the tick's record (the failures injected since the last one on it) and count the tick."""
        self._last_run_row = None
        if self._fault_events:
            rec.events = tuple(self._fault_events)
            self._fault_events.clear()
        self._last_record = rec
        self.t_ns += TICK_NS
        return rec
