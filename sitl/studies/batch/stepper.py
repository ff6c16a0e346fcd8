"""BatchStepper: N armed vehicles flown together from arming, chunk by chunk (docs/batch.md).

The runner of the compiled batch tick (sitl.studies.batch.kernel): it holds the state rows, draws
each vehicle's sensor noise from its own generator exactly as sitl.plant.sensors does
(`default_rng([SIM_SEED, 0])`, standard normals six per tick, times the 1-sigma values),
turns each vehicle's loads into the (start, end, moment, torque) rows DisturbanceSet sums,
and keeps the tick records of the vehicles asked for. Vehicle k of the batch flies as a
scalar `Vehicle` armed at time 0 with the same parameters, thrust, reference and loads.
"""

from __future__ import annotations

import concurrent.futures as cf
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sitl.numerics.layout import Q0
from sitl.numerics.vectors import ZERO3, Vec3
from sitl.plant.disturbances import HangingLoad
from sitl.studies.batch.kernel import REC_WIDTH, chunk_kernel
from sitl.vehicle.rows import VehicleConstants, initial_state, stack, state_width
from sitl.vehicle.tick import TICK_NS, TICK_S

#: Ticks per chunk: the noise of a chunk is drawn before it (N x CHUNK_TICKS x 6 floats).
CHUNK_TICKS = 256


@dataclass(frozen=True, slots=True)
class LoadSpec:
    """A load hung at tick start_tick (31010 as Vehicle.add_load takes it): mass_kg at body
    (x_m, y_m), for duration_s (0: until the end), plus a body torque (N m)."""

    mass_kg: float
    x_m: float
    y_m: float
    start_tick: int
    duration_s: float = 0.0
    torque_body_Nm: Vec3 = ZERO3


def tick_time_s(tick: int) -> float:
    """The disturbance models' time of a tick after arming at 0: Vehicle._sim_time_s's float."""
    return (tick * TICK_NS) / 1e9


class BatchStepper:
    """N vehicles, armed at tick 0, stepped `run(ref)` chunk by chunk.

    constants: one per vehicle (sitl.studies.batch.params.vehicle_constants); loads: per vehicle, the
    loads it gets (in the order added); record: the vehicles whose tick records are kept, and
    record_ticks how many ticks to keep room for; threads: vehicle slices stepped in parallel
    (the compiled tick releases the GIL; numpy's generators do too); aot=False: numba's JIT of
    the kernel even for one thread (sitl.studies.batch.kernel.chunk_kernel).
    """

    def __init__(self, constants: Sequence[VehicleConstants], loads: Sequence[Sequence[LoadSpec]] | None = None,
                 record: Sequence[int] = (), record_ticks: int = 0, threads: int = 1, aot: bool = True) -> None:
        n = len(constants)
        if n == 0:
            raise ValueError("a batch needs at least one vehicle")
        self.constants = list(constants)
        self.P, self.ctrl, self.td_every = stack(self.constants)
        #: the state rows: level, at rest, rotors at idle
        width = max(state_width(row) for row in self.P)  # the longest ESC delay line of the batch
        self.S: np.ndarray = np.stack([initial_state(row, width) for row in self.P])
        self._rngs = [np.random.default_rng([c.seed, 0]) for c in self.constants]
        self._scale = np.stack([c.noise_scale for c in self.constants])
        per = [list(x) for x in loads] if loads is not None else [[] for _ in range(n)]
        if len(per) != n:
            raise ValueError(f"{len(per)} load lists for {n} vehicles")
        width = max(1, max(len(x) for x in per))
        self._loads = np.zeros((n, width, 8))
        self._n_loads = np.array([len(x) for x in per], dtype=np.int64)
        for v, specs in enumerate(per):
            g = self.constants[v].config.load_gravity
            for li, ld in enumerate(specs):
                start = tick_time_s(ld.start_tick)
                hl = HangingLoad(ld.mass_kg, ld.x_m, ld.y_m, start, ld.duration_s, ld.torque_body_Nm, g)
                (mx, my, mz), (tx, ty, tz) = hl.affine_Nm(start)
                self._loads[v, li] = (hl.start_s, hl.end_s, mx, my, mz, tx, ty, tz)
        self._rec_row = np.full(n, -1, dtype=np.int64)
        for i, v in enumerate(record):
            self._rec_row[v] = i
        #: tick records of the recorded vehicles: [i, tick, REC_WIDTH] (see sitl.studies.batch.kernel)
        self.records = np.zeros((len(record), record_ticks if record else 0, REC_WIDTH))
        self.ticks = 0
        self._threads = max(1, min(threads, n))
        self._noise = np.empty((n, CHUNK_TICKS, 6))
        self._kernel = chunk_kernel(threads=self._threads, aot=aot)

    @property
    def n(self) -> int:
        return int(self.S.shape[0])

    def true_quaternions(self) -> np.ndarray:
        """[N, 4] attitude quaternions (w, x, y, z) now."""
        return self.S[:, Q0:Q0 + 4].copy()

    def run(self, ref_rad: np.ndarray) -> None:
        """Advance every vehicle by len(ref_rad) ticks; ref_rad[j] is the reference held at the
        j-th of them (rad, shared by the batch)."""
        ref = np.ascontiguousarray(ref_rad, dtype=float)
        total = ref.shape[0]
        if self.records.shape[0] and self.ticks + total > self.records.shape[1]:
            raise ValueError(f"room for {self.records.shape[1]} recorded ticks, asked for {self.ticks + total}")
        done = 0
        bounds = np.linspace(0, self.n, self._threads + 1).astype(int)
        pool = cf.ThreadPoolExecutor(self._threads) if self._threads > 1 else None
        try:
            while done < total:
                m = min(CHUNK_TICKS, total - done)
                k0 = self.ticks
                t_s = (np.arange(k0, k0 + m, dtype=np.int64) * TICK_NS) / 1e9
                chunk_ref = ref[done:done + m]
                if pool is None:
                    self._slice(0, self.n, m, k0, t_s, chunk_ref)
                else:
                    futs = [pool.submit(self._slice, int(a), int(b), m, k0, t_s, chunk_ref)
                            for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
                    for f in futs:
                        f.result()
                self.ticks += m
                done += m
        finally:
            if pool is not None:
                pool.shutdown(wait=True)

    def _slice(self, a: int, b: int, m: int, k0: int, t_s: np.ndarray, ref: np.ndarray) -> None:
        # a short last chunk gets a buffer of its own: the kernel always sees C-contiguous arrays
        noise = self._noise[a:b] if m == CHUNK_TICKS else np.empty((b - a, m, 6))
        for v in range(a, b):
            out = noise[v - a]
            self._rngs[v].standard_normal(out=out)
            out *= self._scale[v]
        self._kernel(self.S[a:b], self.P[a:b], self.ctrl[a:b], self.td_every[a:b], noise, ref, t_s, k0,
                     self._loads[a:b], self._n_loads[a:b], self.records, self._rec_row[a:b], k0, TICK_S)


def warm_up() -> None:
    """Compile the batch tick (or load it from numba's cache) now: a process that forks workers
    calls this first, so that they inherit it instead of each loading it again."""
    from protocol.params import ParamStore
    from sitl.vehicle.rows import vehicle_constants

    c = vehicle_constants(ParamStore().as_dict())
    BatchStepper([c], [[LoadSpec(0.1, 0.0, 0.1, 0, 0.0)]], record=[0], record_ticks=2).run(np.zeros((2, 3)))
