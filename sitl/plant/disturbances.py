"""Pluggable external disturbances: hung loads and the rotor-jet gust (docs/architecture.md, "The plant").

Every model's torque on the body has the affine form

    tau(t, q) = moment(t) x R(q)^T (0, 0, 1) + torque(t)        (N m, body FRD)

where R^T (0, 0, 1) is the world's down axis seen in the body, moment = sum F_i r_i
over forces F_i (N, positive along world down) acting at body points r_i (m), and
torque is a body-fixed torque. `affine_Nm(t)` returns (moment, torque) once per
step, so the integrator's four stages only redo one cross product.

The interface (`Disturbance`): `active(t_s)`, `expired(t_s)`, `affine_Nm(t_s)` and
`torque_Nm(t_s, q)`. Times in s, on the vehicle clock.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from protocol.params import default
from sitl.plant.config import AirframeConfig
from sitl.plant.rig import Quat, lever_torque_Nm
from sitl.vectors import ZERO3, Vec3

Affine = tuple[Vec3, Vec3]
_ZERO_AFFINE: Affine = (ZERO3, ZERO3)

#: Gust jet: speed at the end of the opening, m/s.
JET_PEAK_M_S = 26.0
#: Gust jet: speed it decays to, m/s.
JET_FLOOR_M_S = 7.0
#: Gust jet: duration of the linear opening 0 -> JET_PEAK_M_S, s.
JET_OPENING_S = 0.04
#: Turbulence: relative amplitude (the +-30 % of the scenario-3 gust; docs/architecture.md, "The plant").
TURBULENCE_GAIN = 0.3
#: Turbulence: first-order filter cut-off, Hz.
TURBULENCE_CUTOFF_HZ = 5.0
#: Turbulence: the fixed time grid its noise is generated on, s.
TURBULENCE_DT_S = 0.001
_NOISE_BLOCK = 1024
_TURB_RATE = 1.0 / TURBULENCE_DT_S


class DisturbanceError(ValueError):
    """A disturbance model given impossible values."""


class Disturbance(Protocol):
    """One external disturbance model."""

    #: Time from which the model never acts again, s (math.inf: until cleared).
    end_s: float

    def active(self, t_s: float) -> bool:
        """True while the model acts on the body at time t_s."""
        ...

    def expired(self, t_s: float) -> bool:
        """True once the model will never act again (a DisturbanceSet then drops it)."""
        ...

    def affine_Nm(self, t_s: float) -> Affine:
        """(moment N m, body torque N m) at t_s; see the module docstring. Zeros when inactive."""
        ...

    def torque_Nm(self, t_s: float, q: Quat) -> Vec3:
        """Body torque, N m, at time t_s and attitude q (w, x, y, z)."""
        ...


def _window_active(t_s: float, start_s: float, end_s: float) -> bool:
    return start_s <= t_s < end_s


def _affine_torque(aff: Affine, q: Quat) -> Vec3:
    moment, torque = aff
    g = lever_torque_Nm(moment, q)
    return (g[0] + torque[0], g[1] + torque[1], g[2] + torque[2])


class HangingLoad:
    """A mass hung at body point (x, y, 0), pulled along world gravity, plus a body torque.

    mass_kg kg at x_m, y_m (m, body FRD); active for start_s <= t < start_s + duration_s
    (duration_s = 0: until cleared); torque_body_Nm a constant body-frame torque, N m;
    g_m_s2 the load's gravity (default SIM_LOAD_G, 10 m/s^2). Torque
    r x (R^T (0, 0, m g)): at level, 0.1 kg at y = +0.1 m gives +0.1 N m roll.
    """

    __slots__ = ("mass_kg", "x_m", "y_m", "start_s", "duration_s", "torque_body_Nm", "end_s", "_aff")

    def __init__(
        self,
        mass_kg: float,
        x_m: float,
        y_m: float,
        start_s: float,
        duration_s: float = 0.0,
        torque_body_Nm: Vec3 = ZERO3,
        g_m_s2: float | None = None,
    ) -> None:
        if duration_s < 0.0:
            raise DisturbanceError(f"load duration {duration_s} s is negative")
        g = default("SIM_LOAD_G") if g_m_s2 is None else g_m_s2
        self.mass_kg = float(mass_kg)
        self.x_m = float(x_m)
        self.y_m = float(y_m)
        self.start_s = float(start_s)
        self.duration_s = float(duration_s)
        self.torque_body_Nm: Vec3 = (float(torque_body_Nm[0]), float(torque_body_Nm[1]), float(torque_body_Nm[2]))
        self.end_s = math.inf if duration_s == 0.0 else self.start_s + self.duration_s
        mg = self.mass_kg * g
        self._aff: Affine = ((mg * self.x_m, mg * self.y_m, 0.0), self.torque_body_Nm)

    def active(self, t_s: float) -> bool:
        return _window_active(t_s, self.start_s, self.end_s)

    def expired(self, t_s: float) -> bool:
        return t_s >= self.end_s

    def affine_Nm(self, t_s: float) -> Affine:
        return self._aff if self.start_s <= t_s < self.end_s else _ZERO_AFFINE

    def torque_Nm(self, t_s: float, q: Quat) -> Vec3:
        return _affine_torque(self.affine_Nm(t_s), q)


class Gust:
    """The rotor-jet gust of scenario 3: an upward force under rotors 1 and 2.

    Jet speed v(t): linear 0 -> 26 m/s over the 40 ms opening from start_s, then
    7 + 19 exp(-(t - start_s - 0.04) / decay_s) m/s. The force under rotor i is
    peak_i (v / 26)^2 (1 + turbulence n(t)) N, upward in the world (along -z NED),
    at body points (l, 0, 0) and (0, l, 0); plus a rotor-drag yaw torque
    (k_T / k_F)(F1 - F2) N m about body z. n(t) is unit-variance white noise through
    a first-order 5 Hz low-pass on a fixed 1 ms grid from start_s, clipped to [-1, 1],
    drawn from rng in blocks, so its value depends only on rng's seed and t.
    turbulence = 0 turns it off (rng may then be None). Active from start_s for
    duration_s (0: until cleared). arm_m (m), k_f (N s^2/rad^2) and k_t (N m s^2/rad^2)
    default to the parameter table's defaults.
    """

    __slots__ = (
        "peak1_N", "peak2_N", "decay_s", "start_s", "duration_s", "turbulence",
        "_rng", "_arm", "_ratio", "end_s", "_a", "_b", "_n", "_k", "_block",
        "_v_floor", "_v_span", "_inv_decay",
    )

    def __init__(
        self,
        peak1_N: float,
        peak2_N: float,
        decay_s: float,
        start_s: float,
        rng: np.random.Generator | None,
        *,
        turbulence: float = TURBULENCE_GAIN,
        duration_s: float = 0.0,
        arm_m: float | None = None,
        k_f: float | None = None,
        k_t: float | None = None,
    ) -> None:
        if not decay_s > 0.0:
            raise DisturbanceError(f"gust decay {decay_s} s must be positive")
        if duration_s < 0.0:
            raise DisturbanceError(f"gust duration {duration_s} s is negative")
        if turbulence != 0.0 and rng is None:
            raise DisturbanceError("a turbulent gust needs a random generator")
        self.peak1_N = float(peak1_N)
        self.peak2_N = float(peak2_N)
        self.decay_s = float(decay_s)
        self.start_s = float(start_s)
        self.duration_s = float(duration_s)
        self.turbulence = float(turbulence)
        self._rng = rng
        self._arm = default("SIM_ARM_LEN") if arm_m is None else float(arm_m)
        kf = default("SIM_KF") if k_f is None else float(k_f)
        kt = default("SIM_KT") if k_t is None else float(k_t)
        self._ratio = kt / kf  # yaw torque per unit force difference, m
        self.end_s = math.inf if duration_s == 0.0 else self.start_s + self.duration_s
        a = math.exp(-2.0 * math.pi * TURBULENCE_CUTOFF_HZ * TURBULENCE_DT_S)
        self._a = a
        self._b = math.sqrt(1.0 - a * a)  # keeps the filtered noise at unit variance
        # Grid point 0 (n = 0) is the block before the first drawn one.
        self._n = 0.0  # filter state at the end of the current block
        self._k = 0  # grid index of the current block's first point
        self._block: list[float] = [0.0]
        # Jet speed relative to the peak, for the fast path.
        self._v_floor = JET_FLOOR_M_S / JET_PEAK_M_S
        self._v_span = (JET_PEAK_M_S - JET_FLOOR_M_S) / JET_PEAK_M_S
        self._inv_decay = 1.0 / self.decay_s

    def active(self, t_s: float) -> bool:
        return _window_active(t_s, self.start_s, self.end_s)

    def expired(self, t_s: float) -> bool:
        return t_s >= self.end_s

    def jet_speed_m_s(self, t_s: float) -> float:
        """Jet speed v at t_s, m/s (0 before the start)."""
        dt = t_s - self.start_s
        if dt < 0.0:
            return 0.0
        if dt < JET_OPENING_S:
            return JET_PEAK_M_S * dt / JET_OPENING_S
        return JET_FLOOR_M_S + (JET_PEAK_M_S - JET_FLOOR_M_S) * math.exp(-(dt - JET_OPENING_S) / self.decay_s)

    def turbulence_noise(self, t_s: float) -> float:
        """n(t) in [-1, 1]: filtered unit noise on the 1 ms grid from start_s, held between points.

        Grid point k (time start_s + k ms) holds n_k = a n_(k-1) + sqrt(1 - a^2) w_k,
        n_0 = 0, clipped to [-1, 1]. Computed a block of grid points at a time; asking
        for a point before the current block gives the block's first value.
        """
        dt = t_s - self.start_s
        if dt <= 0.0:
            return 0.0
        i = int(dt * _TURB_RATE + 1e-6) - self._k
        block = self._block
        while i >= len(block):
            i -= len(block)
            self._k += len(block)
            block = self._next_block()
        return block[i] if i >= 0 else block[0]

    def _next_block(self) -> list[float]:
        a, b, n = self._a, self._b, self._n
        out: list[float] = []
        append = out.append
        for w in self._rng.standard_normal(_NOISE_BLOCK).tolist():  # type: ignore[union-attr]
            n = a * n + b * w
            append(-1.0 if n < -1.0 else 1.0 if n > 1.0 else n)
        self._n = n
        self._block = out
        return out

    def force_scale(self, t_s: float) -> float:
        """(v / 26)^2 (1 + turbulence n(t)) at t_s; 0 when inactive."""
        if not self.start_s <= t_s < self.end_s:
            return 0.0
        dt = t_s - self.start_s
        if dt < JET_OPENING_S:
            v = dt / JET_OPENING_S
        else:
            v = self._v_floor + self._v_span * math.exp((JET_OPENING_S - dt) * self._inv_decay)
        f = v * v
        if self.turbulence != 0.0:
            f *= 1.0 + self.turbulence * self.turbulence_noise(t_s)
        return f

    def forces_N(self, t_s: float) -> tuple[float, float]:
        """Upward forces (F1 under rotor 1, F2 under rotor 2), N; zeros when inactive."""
        f = self.force_scale(t_s)
        return self.peak1_N * f, self.peak2_N * f

    def affine_Nm(self, t_s: float) -> Affine:
        f = self.force_scale(t_s)
        if f == 0.0:
            return _ZERO_AFFINE
        f1 = self.peak1_N * f
        f2 = self.peak2_N * f
        # Upward = minus world down: moment = -(F1 (l, 0, 0) + F2 (0, l, 0)).
        return (-f1 * self._arm, -f2 * self._arm, 0.0), (0.0, 0.0, self._ratio * (f1 - f2))

    def torque_Nm(self, t_s: float, q: Quat) -> Vec3:
        return _affine_torque(self.affine_Nm(t_s), q)


class DisturbanceSet:
    """The disturbances acting on one airframe: add, clear, sum; expired ones are dropped.

    config supplies the load gravity, arm length and k_T / k_F for add_load/add_gust;
    rng (optional) is the parent generator a new gust's turbulence generator is
    spawned from (spawning does not consume rng's own stream).
    """

    __slots__ = ("_models", "_config", "_rng", "_next_expiry_s")

    def __init__(self, config: AirframeConfig | None = None, rng: np.random.Generator | None = None) -> None:
        self._models: list[Disturbance] = []
        self._next_expiry_s = math.inf
        self._config = AirframeConfig() if config is None else config
        self._rng = rng

    def reseed(self, rng: np.random.Generator | None) -> None:
        """Use rng as the parent of later gusts' generators."""
        self._rng = rng

    @property
    def models(self) -> tuple[Disturbance, ...]:
        return tuple(self._models)

    def __len__(self) -> int:
        return len(self._models)

    def add(self, model: Disturbance) -> None:
        self._models.append(model)
        self._next_expiry_s = min(self._next_expiry_s, model.end_s)

    def clear(self) -> None:
        self._models.clear()
        self._next_expiry_s = math.inf

    def add_load(
        self,
        mass_kg: float,
        x_m: float,
        y_m: float,
        start_s: float,
        duration_s: float = 0.0,
        torque_body_Nm: Vec3 = ZERO3,
    ) -> HangingLoad:
        """Add a HangingLoad (command 31010) with this airframe's load gravity; returns it."""
        load = HangingLoad(mass_kg, x_m, y_m, start_s, duration_s, torque_body_Nm, self._config.load_gravity)
        self.add(load)
        return load

    def add_gust(
        self, peak1_N: float, peak2_N: float, decay_s: float, start_s: float, *, turbulence: float = TURBULENCE_GAIN
    ) -> Gust:
        """Add a Gust (command 31011) with this airframe's arm and k_T / k_F; returns it.

        Its generator is spawned from the set's rng (required when turbulence != 0).
        """
        rng = None
        if turbulence != 0.0:
            if self._rng is None:
                raise DisturbanceError("a turbulent gust needs the set to have a random generator")
            rng = self._rng.spawn(1)[0]
        c = self._config
        gust = Gust(peak1_N, peak2_N, decay_s, start_s, rng, turbulence=turbulence, arm_m=c.arm_length_m,
                    k_f=c.k_f, k_t=c.k_t)
        self.add(gust)
        return gust

    def affine_Nm(self, t_s: float) -> Affine:
        """Summed (moment, torque) of the models active at t_s, N m; drops expired models."""
        models = self._models
        if not models:
            return _ZERO_AFFINE
        if t_s >= self._next_expiry_s:
            models = self._models = [m for m in models if not m.expired(t_s)]
            self._next_expiry_s = self._earliest_end()
        mx = my = mz = cx = cy = cz = 0.0
        for m in models:
            (ax, ay, az), (tx, ty, tz) = m.affine_Nm(t_s)
            mx += ax
            my += ay
            mz += az
            cx += tx
            cy += ty
            cz += tz
        return (mx, my, mz), (cx, cy, cz)

    def _earliest_end(self) -> float:
        return min((m.end_s for m in self._models), default=math.inf)

    def torque_Nm(self, t_s: float, q: Quat) -> Vec3:
        """Summed body torque of the active models at t_s and attitude q, N m."""
        return _affine_torque(self.affine_Nm(t_s), q)
