"""Random fleets and their scalar twins: what the batch's tests and benchmark compare (docs/batch.md).

`random_fleet` draws N vehicles, each its own parameters (controller, preset, gains, inertia
scale, rotor lag, noise levels, seed) and load; `scalar_truth` flies one of them with the
scalar `sitl.vehicle.tick.Vehicle` from arming with the same thrust, reference and loads, and
returns its true attitude at every tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from protocol.params import ParamStore, controller_index
from sitl.numerics.layout import THRUST
from sitl.studies.batch.stepper import LoadSpec
from sitl.vehicle.rows import VehicleConstants, vehicle_constants
from sitl.vehicle.tick import Vehicle

_CONTROLLERS = ("pid", "cdrc", "rdcdrc")


@dataclass(frozen=True, slots=True)
class Fleet:
    """N vehicles: their parameter tables, batch constants and loads."""

    params: list[ParamStore]
    constants: list[VehicleConstants]
    loads: list[list[LoadSpec]]


def step_reference(n_ticks: int) -> np.ndarray:
    """[n_ticks, 3] a reference with steps on every axis (rad): roll +10 deg at 0.1 s, pitch -8 deg
    at 0.4 s, yaw through +-180 deg at 0.8 s, roll back at 1.2 s (then held)."""
    ref = np.zeros((n_ticks, 3))
    ref[100:, 0] = math.radians(10.0)
    ref[400:, 1] = math.radians(-8.0)
    ref[800:, 2] = math.radians(179.0)
    ref[1000:, 2] = math.radians(-179.0)
    ref[1200:, 0] = 0.0
    return ref


def random_params(rng: np.random.Generator, controller: str | None = None) -> ParamStore:
    """A parameter table with random draws around the defaults (each vehicle its own)."""
    p = ParamStore()
    ctrl = controller if controller is not None else _CONTROLLERS[int(rng.integers(3))]
    p.set("CTRL_PRESET", int(rng.integers(2)))  # paper | tuned gains
    p.set("CTRL_TYPE", controller_index(ctrl))
    f = rng.uniform
    if ctrl == "pid":
        for axis in ("ROLL", "PITCH"):
            p.set(f"MC_{axis}_P", p[f"MC_{axis}_P"] * f(0.8, 1.2))
            p.set(f"MC_{axis}RATE_P", p[f"MC_{axis}RATE_P"] * f(0.8, 1.2))
            p.set(f"MC_{axis}RATE_I", p[f"MC_{axis}RATE_I"] * f(0.8, 1.2))
    elif ctrl == "cdrc":
        p.set("CDRC_K1", p["CDRC_K1"] * f(0.8, 1.2))
        p.set("CDRC_ZETA", p["CDRC_ZETA"] * f(0.8, 1.2))
    else:
        p.set("RD_K2", p["RD_K2"] * f(0.8, 1.2))
        p.set("RD_K3", p["RD_K3"] * f(0.8, 1.2))
        p.set("RD_ZETA", p["RD_ZETA"] * f(0.8, 1.2))
        p.set("RD_KW", p["RD_KW"] * f(0.8, 1.2))
    p.set("SIM_J_SCALE", f(0.9, 1.3))
    p.set("SIM_MOTOR_TAU", f(0.02, 0.05))
    p.set("SIM_GYRO_NOISE", f(0.003, 0.008))
    p.set("SIM_ATT_NOISE", f(0.0003, 0.0008))
    p.set("SIM_GYRO_BIAS_X", f(-0.01, 0.01))
    p.set("SIM_KF_M1", f(0.95, 1.05))
    p.set("SIM_SEED", int(rng.integers(1, 1_000_000)))
    return p


def random_load(rng: np.random.Generator, n_ticks: int) -> LoadSpec:
    """One load: 0.05-0.2 kg on an arm, hung somewhere in the first half, for 0-1 s (0: to the end)."""
    arm = float(rng.choice([-0.1, 0.1]))
    on_x = bool(rng.integers(2))
    return LoadSpec(float(rng.uniform(0.05, 0.2)), arm if on_x else 0.0, 0.0 if on_x else arm,
                    int(rng.integers(1, max(2, n_ticks // 2))), float(rng.choice([0.0, 0.5, 1.0])))


def random_fleet(n: int, rng: np.random.Generator, n_ticks: int, controller: str | None = None) -> Fleet:
    """n vehicles with random parameters and one random load each."""
    params = [random_params(rng, controller) for _ in range(n)]
    constants = [vehicle_constants(p.as_dict()) for p in params]
    loads = [[random_load(rng, n_ticks)] for _ in range(n)]
    return Fleet(params, constants, loads)


def scalar_truth(params: ParamStore, row: np.ndarray, loads: Sequence[LoadSpec], ref: np.ndarray) -> np.ndarray:
    """[len(ref), 3] the true attitude of the scalar Vehicle flying the batch vehicle's inputs
    (its thrust row[THRUST], reference ref[k] at tick k, the loads at their ticks), from arming."""
    v = Vehicle(params)
    v.set_thrust(float(row[THRUST]))
    v.arm()
    n = ref.shape[0]
    out = np.empty((n, 3))
    by_tick: dict[int, list[LoadSpec]] = {}
    for ld in loads:
        by_tick.setdefault(ld.start_tick, []).append(ld)
    rows = ref.tolist()
    for k in range(n):
        for ld in by_tick.get(k, ()):
            v.add_load(ld.mass_kg, ld.x_m, ld.y_m, ld.duration_s, ld.torque_body_Nm)
        r = rows[k]
        v.set_reference((r[0], r[1], r[2]))
        out[k] = v.tick().truth_eta
    return out
