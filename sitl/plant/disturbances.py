"""Pluggable external disturbances: hung loads and the rotor-jet gust (docs/architecture.md, "The plant").

Every model's torque on the body has the affine form

    tau(t, q) = moment(t) x R(q)^T (0, 0, 1) + torque(t)        (N m, body FRD)

where R^T (0, 0, 1) is the world's down axis seen in the body, moment = sum F_i r_i
over forces F_i (N, positive along world down) acting at body points r_i (m), and
torque is a body-fixed torque. `affine_Nm(t)` returns (moment, torque) once per
step, so the integrator's four stages only redo one cross product.

The interface (`Disturbance`): `active(t_s)`, `expired(t_s)`, `affine_Nm(t_s)` and
`torque_Nm(t_s, q)`. Times in s, on the vehicle clock.

With SIM_PEND_LEN > 0 (the hard plant, docs/plant.md) a set turns every hung mass into
a `SwingingLoad`: a spherical pendulum on a string from the attachment point, whose
string tension the airframe integrates together with the body (sitl/plant/airframe.py);
its affine part is then only the load's body torque.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from protocol.params import default
from sitl.numerics.vectors import ZERO3, Vec3
from sitl.plant.config import AirframeConfig
from sitl.plant.rig import Quat, lever_torque_Nm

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

    __slots__ = ("mass_kg", "x_m", "y_m", "start_s", "duration_s", "torque_body_Nm", "end_s", "g_m_s2", "_aff")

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
        self.g_m_s2 = float(g)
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


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def body_to_world(q: Quat, v: Vec3) -> Vec3:
    """R(q) v: a body-frame vector in world NED coordinates (q unit, w x y z)."""
    w, x, y, z = q
    a, b, c = v
    return (
        (1.0 - 2.0 * (y * y + z * z)) * a + 2.0 * (x * y - w * z) * b + 2.0 * (x * z + w * y) * c,
        2.0 * (x * y + w * z) * a + (1.0 - 2.0 * (x * x + z * z)) * b + 2.0 * (y * z - w * x) * c,
        2.0 * (x * z - w * y) * a + 2.0 * (y * z + w * x) * b + (1.0 - 2.0 * (x * x + y * y)) * c,
    )


def world_to_body(q: Quat, v: Vec3) -> Vec3:
    """R(q)^T v: a world NED vector in body coordinates (q unit, w x y z)."""
    w, x, y, z = q
    a, b, c = v
    return (
        (1.0 - 2.0 * (y * y + z * z)) * a + 2.0 * (x * y + w * z) * b + 2.0 * (x * z - w * y) * c,
        2.0 * (x * y - w * z) * a + (1.0 - 2.0 * (x * x + z * z)) * b + 2.0 * (y * z + w * x) * c,
        2.0 * (x * z + w * y) * a + 2.0 * (y * z - w * x) * b + (1.0 - 2.0 * (x * x + y * y)) * c,
    )


_DOWN: Vec3 = (0.0, 0.0, 1.0)


class SwingingLoad:
    """A HangingLoad's mass on a string of length_m (m) from its attachment point r = (x, y, 0) body.

    A spherical pendulum in the world frame: the state is the string's unit direction
    u (world NED, attachment to mass; (0, 0, 1) hanging straight down) and its rate
    v = du/dt (1/s). The mass m at p = R r + L u obeys m p'' = m g e_down - T u with
    the string tension T (N) keeping |u| = 1, plus a swing damping -damp v (1/s) on
    u''. The string pulls the airframe at r with T u: torque r x (T R^T u). T depends on
    the airframe's angular acceleration (the load adds inertia along the string), so the
    airframe solves the coupled system in its RK4 step (sitl/plant/airframe.py).
    The load's body-frame torque (command 31010 params 5-7) stays in the affine part.
    g_m_s2 defaults to the load's own gravity (SIM_LOAD_G as the vehicle hangs it).
    """

    __slots__ = ("load", "mass_kg", "r_body_m", "length_m", "damp_per_s", "g_m_s2", "start_s", "end_s",
                 "u", "v", "_aff")

    def __init__(self, load: HangingLoad, length_m: float, damp_per_s: float, g_m_s2: float | None = None) -> None:
        if not length_m > 0.0:
            raise DisturbanceError(f"pendulum length {length_m} m must be positive")
        if damp_per_s < 0.0:
            raise DisturbanceError(f"pendulum damping {damp_per_s} 1/s is negative")
        if not load.mass_kg > 0.0:
            raise DisturbanceError(f"a swinging load needs a positive mass, got {load.mass_kg} kg")
        self.load = load
        self.mass_kg = load.mass_kg
        self.r_body_m: Vec3 = (load.x_m, load.y_m, 0.0)
        self.length_m = float(length_m)
        self.damp_per_s = float(damp_per_s)
        self.g_m_s2 = load.g_m_s2 if g_m_s2 is None else float(g_m_s2)
        self.start_s = load.start_s
        self.end_s = load.end_s
        self._aff: Affine = (ZERO3, load.torque_body_Nm)
        #: String direction, world NED (unit), attachment to mass.
        self.u: Vec3 = _DOWN
        #: du/dt, 1/s (perpendicular to u).
        self.v: Vec3 = ZERO3

    def reset(self) -> None:
        """Hanging straight down, at rest."""
        self.u = _DOWN
        self.v = ZERO3

    def set_swing(self, u: Vec3, v: Vec3 = ZERO3) -> None:
        """Set the string direction u (world, normalised) and its rate v (the part along u removed)."""
        n = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
        if not n > 0.0:
            raise DisturbanceError("the string direction must be non-zero")
        u = (u[0] / n, u[1] / n, u[2] / n)
        d = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
        self.u = u
        self.v = (v[0] - d * u[0], v[1] - d * u[1], v[2] - d * u[2])

    def swing_angle_rad(self) -> float:
        """Angle of the string from the world's down axis, rad."""
        return math.acos(max(-1.0, min(1.0, self.u[2])))

    def active(self, t_s: float) -> bool:
        return _window_active(t_s, self.start_s, self.end_s)

    def expired(self, t_s: float) -> bool:
        return t_s >= self.end_s

    def affine_Nm(self, t_s: float) -> Affine:
        return self._aff if self.start_s <= t_s < self.end_s else _ZERO_AFFINE

    def quasi_static_tension_N(self) -> float:
        """m (g u_down + L |v|^2): the tension with the attachment point at rest, N."""
        u, v = self.u, self.v
        return self.mass_kg * (self.g_m_s2 * u[2] + self.length_m * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))

    def string_torque_Nm(self, q: Quat) -> Vec3:
        """r x (T R^T u) with the quasi-static tension (attachment at rest), N m, body."""
        t = self.quasi_static_tension_N()
        ub = world_to_body(q, self.u)
        return _cross(self.r_body_m, (t * ub[0], t * ub[1], t * ub[2]))

    def torque_Nm(self, t_s: float, q: Quat) -> Vec3:
        """Body torque at t_s and q with the quasi-static tension (the airframe solves the exact one)."""
        if not self.active(t_s):
            return ZERO3
        s = self.string_torque_Nm(q)
        b = self.load.torque_body_Nm
        return (s[0] + b[0], s[1] + b[1], s[2] + b[2])



#: Gust jet: from this many decay times (plus log(19/26)) after the opening the decaying term
#: 19 e^(-(t - t0 - 0.04)/tau) / 26 is below 2^-58, a sixteenth of the last bit (2^-54) of 7/26: v is 7/26 exactly.
_FLOOR_DECAYS = 58.0 * math.log(2.0) + math.log((JET_PEAK_M_S - JET_FLOOR_M_S) / JET_PEAK_M_S)

# How DisturbanceSet evaluates an active model between two plan changes (see DisturbanceSet).
_CONST = 0  # a fixed contribution (a load in its window, a calm gust at its floor)
_FLOOR = 1  # a turbulent gust at its floor: (v/26)^2 fixed, only the noise varies
_CALL = 2  # anything else: its own affine_Nm


def gust_floor_s(gust: Gust) -> float:
    """Time from which the gust's jet speed is exactly its floor (the decaying term below the last bit), s."""
    return gust.start_s + JET_OPENING_S + gust.decay_s * _FLOOR_DECAYS


def _at_floor(gust: Gust, t_s: float) -> bool:
    dt = t_s - gust.start_s
    return dt >= JET_OPENING_S and (
        gust._v_floor + gust._v_span * math.exp((JET_OPENING_S - dt) * gust._inv_decay) == gust._v_floor)


class _Plan:
    """The active models of a DisturbanceSet between two changes, in the order added.

    entries: (kind, payload) per active model: _CONST with its 6 coefficients, _FLOOR with
    (gust, -arm, k_T / k_F), _CALL with the model. With bank (at least DisturbanceSet.bank_min
    floor gusts) the floor gusts are evaluated together with numpy and the contributions summed
    by a sequential cumulative sum over the columns of coef (column 0 is +0.0, then one column
    per entry): the same additions in the same order as the scalar loop, hence the same bits.
    coef holds the rows (moment x, moment y, torque z) the floor gusts feed, or all six rows when
    a model is asked one by one; otherwise the other three sums are fixed (fixed).
    """

    __slots__ = ("lo_s", "hi_s", "entries", "bank", "coef", "fixed", "call_cols", "ix", "starts", "ks",
                 "offs", "noise", "turb", "vv", "p1", "p2", "narm", "ratio", "gusts", "buf", "safe_from_s",
                 "safe_until_s")

    def __init__(self, lo_s: float, hi_s: float, entries: list[tuple[int, Any]], bank_min: int) -> None:
        self.lo_s = lo_s
        self.hi_s = hi_s
        self.entries = entries
        floor = [(j, p) for j, (k, p) in enumerate(entries) if k == _FLOOR]
        self.bank = len(floor) >= bank_min
        if not self.bank:
            return
        m = len(entries)
        self.call_cols: list[tuple[int, Disturbance]] = [
            (j + 1, p) for j, (k, p) in enumerate(entries) if k == _CALL]
        full = bool(self.call_cols)
        rows = (0, 1, 2, 3, 4, 5) if full else (0, 1, 5)
        coef = np.zeros((len(rows), m + 1))
        mz = cx = cy = 0.0
        for j, (kind, payload) in enumerate(entries):
            if kind == _CONST:
                c = payload  # 6 floats
                coef[:, j + 1] = [c[r] for r in rows]
                mz += c[2]
                cx += c[3]
                cy += c[4]
        self.coef = coef
        self.fixed = (mz, cx, cy)
        cols = np.array([j + 1 for j, _ in floor], dtype=np.intp)
        self.ix = np.ix_(np.array([0, 1, 5 if full else 2], dtype=np.intp), cols)
        gusts: list[Gust] = [p[0] for _, p in floor]
        self.gusts = gusts
        self.starts = np.array([g.start_s for g in gusts])
        self.ks = np.array([g._k for g in gusts], dtype=np.int64)
        self.offs = np.arange(len(gusts), dtype=np.int64) * _NOISE_BLOCK - self.ks
        self.noise = np.array([g._block for g in gusts])
        self.turb = np.array([g.turbulence for g in gusts])
        vf = gusts[0]._v_floor
        self.vv = vf * vf
        self.p1 = np.array([g.peak1_N for g in gusts])
        self.p2 = np.array([g.peak2_N for g in gusts])
        self.narm = np.array([-g._arm for g in gusts])
        self.ratio = np.array([g._ratio for g in gusts])
        self.buf = np.empty((3, len(gusts)))
        self.safe_from_s = self.safe_until_s = 0.0
        self.bounds()

    def bounds(self) -> None:
        """[safe_from, safe_until): times at which every floor gust's grid index is inside its block.

        Index int((t - start) 1000 + 1e-6) - k; the margins (1 us, 2 us) are far above the rounding.
        """
        self.safe_from_s = float(np.max(self.starts + self.ks / _TURB_RATE)) + 1e-6
        self.safe_until_s = float(np.min(self.starts + (self.ks + _NOISE_BLOCK) / _TURB_RATE)) - 2e-6

    def take_block(self, r: int) -> None:
        """Copy gust r's current block (after it drew one)."""
        g = self.gusts[r]
        self.ks[r] = g._k
        self.offs[r] = r * _NOISE_BLOCK - g._k
        self.noise[r] = g._block

    def refresh_noise(self) -> None:
        """Copy the blocks of the gusts that drew a new one since (the scalar path draws them)."""
        for r, g in enumerate(self.gusts):
            if g._k != self.ks[r]:
                self.take_block(r)
        self.bounds()


class DisturbanceSet:
    """The disturbances acting on one airframe: add, clear, sum; expired ones are dropped.

    config supplies the load gravity, arm length and k_T / k_F for add_load/add_gust,
    and the pendulum length and damping (SIM_PEND_LEN > 0: every HangingLoad with a mass
    added becomes a SwingingLoad); rng (optional) is the parent generator a new gust's
    turbulence generator is spawned from (spawning does not consume rng's own stream).

    Cost per step (docs/plant.md, "Cost per step"): the active models are planned once per
    change (a model added, cleared, dropped, a window opening or closing, a gust reaching its
    floor): loads become constant coefficients, a gust at its floor keeps only its noise to
    look up. With bank_min or more turbulent gusts at their floor the set evaluates them with
    numpy in one pass, so a step's cost stays nearly flat however many gusts a flight has had;
    the sum keeps the models' order, so the figures are bit-identical to summing model by model.
    calls_last_step counts the models evaluated one by one (their own affine_Nm or the scalar
    floor-gust path) in the last affine_Nm. Once added, a gust's noise is the set's to draw
    (the plan copies its blocks): call its turbulence_noise only on a gust outside a set.
    """

    __slots__ = ("_models", "_config", "_rng", "_next_expiry_s", "swinging_loads", "_plan", "bank_min",
                 "calls_last_step")

    #: Default number of floor gusts from which they are evaluated together (numpy) rather than one by one.
    BANK_MIN = 24

    def __init__(self, config: AirframeConfig | None = None, rng: np.random.Generator | None = None,
                 bank_min: int | None = None) -> None:
        self._models: list[Disturbance] = []
        self._next_expiry_s = math.inf
        self._config = AirframeConfig() if config is None else config
        self._rng = rng
        #: The SwingingLoads among the models (empty unless SIM_PEND_LEN > 0).
        self.swinging_loads: list[SwingingLoad] = []
        self._plan: _Plan | None = None
        self.bank_min = self.BANK_MIN if bank_min is None else max(1, int(bank_min))
        self.calls_last_step = 0

    def reseed(self, rng: np.random.Generator | None) -> None:
        """Use rng as the parent of later gusts' generators."""
        self._rng = rng

    @property
    def models(self) -> tuple[Disturbance, ...]:
        return tuple(self._models)

    def __len__(self) -> int:
        return len(self._models)

    def add(self, model: Disturbance) -> None:
        """Add a model; with SIM_PEND_LEN > 0 a HangingLoad with a mass is hung as a SwingingLoad."""
        c = self._config
        if c.pend_len_m > 0.0 and isinstance(model, HangingLoad) and model.mass_kg > 0.0:
            swing = SwingingLoad(model, c.pend_len_m, c.pend_damp_per_s)
            self.swinging_loads.append(swing)
            model = swing
        self._models.append(model)
        self._next_expiry_s = min(self._next_expiry_s, model.end_s)
        self._plan = None

    def clear(self) -> None:
        self._models.clear()
        self.swinging_loads.clear()
        self._next_expiry_s = math.inf
        self._plan = None

    def reset_swing(self) -> None:
        """Every swinging load back to hanging straight down, at rest."""
        for s in self.swinging_loads:
            s.reset()

    def swinging(self, t_s: float) -> list[SwingingLoad]:
        """The swinging loads active at t_s."""
        return [s for s in self.swinging_loads if s.start_s <= t_s < s.end_s]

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

    def planned_floor_gusts(self) -> int:
        """How many gusts the current plan evaluates together with numpy (0: none, or no plan yet)."""
        p = self._plan
        return len(p.gusts) if p is not None and p.bank else 0

    def _make_plan(self, t_s: float) -> _Plan:
        """Classify the models at t_s and find the interval [lo, hi) over which that holds."""
        lo = -math.inf
        hi = math.inf
        entries: list[tuple[int, Any]] = []
        for m in self._models:
            kind = type(m)
            if kind is HangingLoad or kind is SwingingLoad or kind is Gust:
                start = m.start_s  # type: ignore[attr-defined]
                end = m.end_s
                if t_s < start:
                    hi = min(hi, start)
                    continue
                lo = max(lo, start)
                if t_s >= end:
                    lo = max(lo, end)
                    continue
                hi = min(hi, end)
                if kind is Gust:
                    g: Gust = m  # type: ignore[assignment]
                    floor_s = gust_floor_s(g)
                    if t_s < floor_s or not _at_floor(g, t_s):
                        # (not at the floor past floor_s would be a libm surprise: asked again in 1 s)
                        hi = min(hi, floor_s if t_s < floor_s else t_s + 1.0)
                        entries.append((_CALL, g))
                        continue
                    lo = max(lo, floor_s)
                    if g.turbulence == 0.0:
                        entries.append((_CONST, _flat(g.affine_Nm(t_s))))
                    elif len(g._block) == _NOISE_BLOCK:
                        entries.append((_FLOOR, (g, -g._arm, g._ratio)))
                    else:  # noise not drawn yet (first asked at its floor): one by one for a step
                        hi = min(hi, t_s + TURBULENCE_DT_S)
                        entries.append((_CALL, g))
                else:
                    entries.append((_CONST, _flat(m._aff)))  # type: ignore[attr-defined]
            else:  # another model: asked every step (its own window)
                entries.append((_CALL, m))
        return _Plan(lo, hi, entries, self.bank_min)

    def affine_Nm(self, t_s: float) -> Affine:
        """Summed (moment, torque) of the models active at t_s, N m; drops expired models."""
        models = self._models
        if not models:
            self.calls_last_step = 0
            return _ZERO_AFFINE
        if t_s >= self._next_expiry_s:
            models = self._models = [m for m in models if not m.expired(t_s)]
            self._next_expiry_s = self._earliest_end()
            if self.swinging_loads:
                self.swinging_loads = [m for m in self.swinging_loads if not m.expired(t_s)]
            self._plan = None
        plan = self._plan
        if plan is None or not plan.lo_s <= t_s < plan.hi_s:
            plan = self._plan = self._make_plan(t_s)
        if plan.bank:
            aff = self._bank_affine(plan, t_s)
            if aff is not None:
                return aff
            aff = self._scalar_affine(plan.entries, t_s)
            plan.refresh_noise()
            return aff
        return self._scalar_affine(plan.entries, t_s)

    def affine_run(self, t0_ns: int, count: int, step_ns: int) -> list[float] | None:
        """affine_Nm at count consecutive steps, step j at (t0_ns + j step_ns) / 1e9 s, flattened
        (six floats a step: moment, torque), called in order as count affine_Nm calls would be;
        None when no model is set (every step's zero)."""
        if not self._models:
            self.calls_last_step = 0
            return None
        affine_Nm = self.affine_Nm
        flat: list[float] = []
        ext = flat.extend
        for j in range(count):
            (mx, my, mz), (tx, ty, tz) = affine_Nm((t0_ns + j * step_ns) / 1e9)
            ext((mx, my, mz, tx, ty, tz))
        return flat

    def _scalar_affine(self, entries: list[tuple[int, Any]], t_s: float) -> Affine:
        """The sum model by model, in order (zero terms skipped: they leave a sum from +0.0 unchanged)."""
        mx = my = mz = cx = cy = cz = 0.0
        calls = 0
        for kind, payload in entries:
            if kind == _CONST:
                ax, ay, az, tx, ty, tz = payload
                mx += ax
                my += ay
                mz += az
                cx += tx
                cy += ty
                cz += tz
                continue
            calls += 1
            if kind == _FLOOR:
                g, narm, ratio = payload
                # Gust.force_scale at the floor: v = 7/26 exactly; Gust.turbulence_noise inlined.
                i = int((t_s - g.start_s) * _TURB_RATE + 1e-6) - g._k
                block = g._block
                n = block[i] if 0 <= i < len(block) else g.turbulence_noise(t_s)
                v = g._v_floor
                f = v * v
                f *= 1.0 + g.turbulence * n
                if f == 0.0:
                    continue
                f1 = g.peak1_N * f
                f2 = g.peak2_N * f
                mx += f1 * narm
                my += f2 * narm
                cz += ratio * (f1 - f2)
                continue
            (ax, ay, az), (tx, ty, tz) = payload.affine_Nm(t_s)
            mx += ax
            my += ay
            mz += az
            cx += tx
            cy += ty
            cz += tz
        self.calls_last_step = calls
        return (mx, my, mz), (cx, cy, cz)

    def _bank_affine(self, plan: _Plan, t_s: float) -> Affine | None:
        """The sum with the floor gusts evaluated together. Blocks they need are drawn here in the
        models' order (as the scalar path would); None when time went back before a block (the
        scalar path's rule then answers)."""
        if not plan.safe_from_s <= t_s < plan.safe_until_s or plan.call_cols:
            if not self._draw_blocks(plan, t_s):
                return None
        n = plan.noise.take(((t_s - plan.starts) * _TURB_RATE + 1e-6).astype(np.int64) + plan.offs)
        f = plan.turb * n
        f += 1.0
        f *= plan.vv
        f1 = plan.p1 * f
        f2 = plan.p2 * f
        buf = plan.buf
        np.multiply(f1, plan.narm, out=buf[0])
        np.multiply(f2, plan.narm, out=buf[1])
        f1 -= f2
        np.multiply(f1, plan.ratio, out=buf[2])
        coef = plan.coef
        coef[plan.ix] = buf
        calls = len(plan.call_cols)
        self.calls_last_step = calls
        if calls:
            for j, m in plan.call_cols:
                coef[:, j] = _flat(m.affine_Nm(t_s))
            s = np.cumsum(coef, axis=1)[:, -1].tolist()
            return (s[0], s[1], s[2]), (s[3], s[4], s[5])
        mx, my, cz = np.cumsum(coef, axis=1)[:, -1].tolist()
        mz, cx, cy = plan.fixed
        return (mx, my, mz), (cx, cy, cz)

    def _draw_blocks(self, plan: _Plan, t_s: float) -> bool:
        """Draw the noise blocks the models need at t_s, in their order; False if time went back."""
        idx = ((t_s - plan.starts) * _TURB_RATE + 1e-6).astype(np.int64) - plan.ks
        draws: list[tuple[int, int]] = []
        if idx.max() >= _NOISE_BLOCK or idx.min() < 0:
            cols = plan.ix[1][0]
            draws = [(int(cols[r]), r) for r in np.flatnonzero((idx >= _NOISE_BLOCK) | (idx < 0)).tolist()]
        for c, (col, m) in enumerate(plan.call_cols):
            # A turbulent gust asked one by one may draw a block too: all draws in the models' order.
            if type(m) is Gust and m.turbulence != 0.0:  # type: ignore[attr-defined]
                g: Gust = m  # type: ignore[assignment]
                dt = t_s - g.start_s
                if dt > 0.0 and not 0 <= int(dt * _TURB_RATE + 1e-6) - g._k < len(g._block):
                    draws.append((col, -1 - c))
        if not draws:
            return True
        draws.sort()
        for _, r in draws:
            if r >= 0:
                plan.gusts[r].turbulence_noise(t_s)  # draws its block(s)
                plan.take_block(r)
            else:
                plan.call_cols[-1 - r][1].affine_Nm(t_s)  # draws; asked again for its value
        plan.bounds()
        idx = ((t_s - plan.starts) * _TURB_RATE + 1e-6).astype(np.int64) - plan.ks
        return not (idx.max() >= _NOISE_BLOCK or idx.min() < 0)

    def _earliest_end(self) -> float:
        return min((m.end_s for m in self._models), default=math.inf)

    def torque_Nm(self, t_s: float, q: Quat) -> Vec3:
        """Summed body torque of the active models at t_s and attitude q, N m."""
        return _affine_torque(self.affine_Nm(t_s), q)


def _flat(aff: Affine) -> tuple[float, float, float, float, float, float]:
    (ax, ay, az), (tx, ty, tz) = aff
    return (ax, ay, az, tx, ty, tz)
