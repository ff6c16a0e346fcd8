"""Stability margins by system identification: excitation, L(jω) estimation, margins. Pure.

The loop is broken at the controller's output u_D (docs/margins.md): an excitation d is added
to u_D before the mixer, so the plant is driven by v = u + d while the law's own output is u.
Around the loop u = −L·v, hence L(jω) = −U(jω) / V(jω). The excitation is a sine dwell: one
frequency at a time, each held for a whole number of cycles after a settling time, and U and V
are the exact Fourier coefficients at that frequency over those cycles (noise and harmonics
of other frequencies average out; nothing is windowed or leaked).

Margins from a sampled response (`loop_margins`): the response is interpolated on a dense
logarithmic grid (PCHIP of log|L| and of the unwrapped phase), then
- gain crossovers |L| = 1: phase margin PM = 180° + ∠L (wrapped to (−180°, 180°]), the smallest
  over the crossovers; delay margin min over crossovers of (PM mod 360°)/ω, in ms;
- phase crossovers ∠L = −180° (mod 360°): gain margin −20 log10|L|, the smallest positive one
  (how much the gain may grow); a crossover where |L| > 1 gives the lower gain margin (how
  much it may shrink), reported apart;
- the symmetric disk margin α = 1 / max_ω |S − 1/2| = 1 / max_ω |(1 − L) / (2 (1 + L))|,
  S = 1/(1 + L) (Seiler, Packard and Gahinet, "An introduction to disk margins", IEEE Control
  Systems 2020): every simultaneous gain and phase change inside the disk of that size keeps
  the loop stable; the gain range it guarantees is [(2 − α)/(2 + α), (2 + α)/(2 − α)] and the
  phase ±2·atan(α/2).
No I/O, no clock; numpy and scipy only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

#: the loop's tick, s (the vehicle's 1 ms)
DEFAULT_DT_S = 1e-3
#: the coarse sweep's frequencies: 30 log-spaced points, 0.3 to 120 Hz (a quarter of the 1 kHz tick's Nyquist)
DEFAULT_FREQS_HZ: tuple[float, ...] = tuple(float(f) for f in np.geomspace(0.3, 120.0, 30))


@dataclass(frozen=True, slots=True)
class DwellStep:
    """One frequency of a sine dwell: the exact frequency (a whole number of cycles fits the
    window), the ticks to settle (the amplitude ramps in over them) and the ticks measured."""

    freq_hz: float
    settle_ticks: int
    window_ticks: int
    cycles: int


@dataclass(frozen=True, slots=True)
class DwellPlan:
    """A sine dwell: its steps in order, back to back, at tick dt_s."""

    steps: tuple[DwellStep, ...]
    dt_s: float = DEFAULT_DT_S

    @property
    def total_ticks(self) -> int:
        return sum(s.settle_ticks + s.window_ticks for s in self.steps)

    @property
    def duration_s(self) -> float:
        return self.total_ticks * self.dt_s

    def signal(self, amplitude: float) -> np.ndarray:
        """The excitation at every tick of the plan: amplitude·sin(2πft) per step, the amplitude
        ramped in (raised cosine) over the first half of the settling time; each step ends at a
        zero of its sine, so steps join without a jump."""
        out = np.empty(self.total_ticks)
        k = 0
        for s in self.steps:
            n = s.settle_ticks + s.window_ticks
            t = np.arange(n) * self.dt_s
            env = np.ones(n)
            ramp = max(1, s.settle_ticks // 2)
            env[:ramp] = 0.5 - 0.5 * np.cos(np.pi * np.arange(ramp) / ramp)
            # the window ends at a whole cycle: start the phase so that the last sample + 1 is a zero
            phase = -2.0 * np.pi * s.freq_hz * n * self.dt_s
            out[k:k + n] = amplitude * env * np.sin(2.0 * np.pi * s.freq_hz * t + phase)
            k += n
        return out

    def windows(self) -> list[tuple[int, int]]:
        """The (first, end) tick of each step's measured window."""
        out = []
        k = 0
        for s in self.steps:
            out.append((k + s.settle_ticks, k + s.settle_ticks + s.window_ticks))
            k += s.settle_ticks + s.window_ticks
        return out


def dwell_plan(freqs_hz: Sequence[float], dt_s: float = DEFAULT_DT_S, *, min_cycles: int = 4,
               min_window_s: float = 1.0, settle_cycles: float = 2.0, min_settle_s: float = 0.5) -> DwellPlan:
    """A sine dwell over freqs_hz (each nudged so that a whole number of cycles spans a whole
    number of ticks): each measured over at least min_cycles cycles and min_window_s seconds,
    after settle_cycles cycles and at least min_settle_s seconds of settling."""
    if not freqs_hz:
        raise ValueError("a sine dwell needs at least one frequency")
    steps = []
    nyquist = 0.5 / dt_s
    for f in freqs_hz:
        if not (math.isfinite(f) and 0.0 < f <= nyquist / 4):
            raise ValueError(f"frequency {f!r} Hz: give one in (0, {nyquist / 4:g}] Hz")
        cycles = max(min_cycles, math.ceil(f * min_window_s))
        window = round(cycles / (f * dt_s))
        exact = cycles / (window * dt_s)
        settle = max(round(min_settle_s / dt_s), round(settle_cycles / (exact * dt_s)))
        steps.append(DwellStep(exact, settle, window, cycles))
    return DwellPlan(tuple(steps), dt_s)


def fourier_coefficient(x: np.ndarray, freq_hz: float, dt_s: float) -> complex:
    """The complex amplitude of x at freq_hz over its samples (a whole number of cycles):
    x ≈ Re(X e^{jωt}), t = 0 at the first sample."""
    n = x.shape[0]
    t = np.arange(n) * dt_s
    return complex(2.0 / n * np.sum(x * np.exp(-2j * np.pi * freq_hz * t)))


@dataclass(frozen=True, slots=True)
class FrequencyResponse:
    """L(jω) at freq_hz (ascending); fit: per frequency, the share of v's variance in its window
    that the fundamental holds (1 = a pure sine; noise, harmonics and transients lower it)."""

    freq_hz: np.ndarray
    loop: np.ndarray
    fit: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def merged(self, other: FrequencyResponse) -> FrequencyResponse:
        """The two responses' points together, by frequency (other's where both have one)."""
        f = np.concatenate([self.freq_hz, other.freq_hz])
        ll = np.concatenate([self.loop, other.loop])
        fit = np.concatenate([_fit_or_ones(self), _fit_or_ones(other)])
        order = np.argsort(f, kind="stable")
        f, ll, fit = f[order], ll[order], fit[order]
        keep = np.ones(f.shape[0], dtype=bool)
        keep[:-1] = np.diff(f) > 1e-12 * f[1:]
        return FrequencyResponse(f[keep], ll[keep], fit[keep])


def _fit_or_ones(fr: FrequencyResponse) -> np.ndarray:
    return fr.fit if fr.fit.shape == fr.freq_hz.shape else np.ones(fr.freq_hz.shape[0])


def estimate_loop(plan: DwellPlan, u_out: np.ndarray, v_in: np.ndarray) -> FrequencyResponse:
    """L(jω) = −U/V at each step of the plan, from the law's output u and the plant's input
    v = u + d recorded at every tick of the plan."""
    if u_out.shape[0] != plan.total_ticks or v_in.shape[0] != plan.total_ticks:
        raise ValueError(f"expected {plan.total_ticks} samples, got {u_out.shape[0]} and {v_in.shape[0]}")
    freqs, loop, fit = [], [], []
    for s, (a, b) in zip(plan.steps, plan.windows(), strict=True):
        uu = u_out[a:b]
        vv = v_in[a:b]
        U = fourier_coefficient(uu, s.freq_hz, plan.dt_s)
        V = fourier_coefficient(vv, s.freq_hz, plan.dt_s)
        freqs.append(s.freq_hz)
        loop.append(-U / V if V != 0 else complex("nan"))
        var = float(np.var(vv))
        fit.append(min(1.0, abs(V) ** 2 / 2.0 / var) if var > 0 else 0.0)
    return FrequencyResponse(np.array(freqs), np.array(loop, dtype=complex), np.array(fit))


# --- margins from a frequency response ----------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Margins:
    """A loop's margins (None where the margin does not exist in the measured band; reasons says
    why, by field name). gain_margin_db: the smallest upward gain margin; lower_gain_margin_db
    (negative) the downward one where a phase crossover has |L| > 1; delay_margin_ms the
    smallest added delay that brings a gain crossover to −180°; disk_margin α of the symmetric
    disk, with the gain (dB) and phase (deg) margins it guarantees together."""

    gain_margin_db: float | None
    phase_margin_deg: float | None
    delay_margin_ms: float | None
    disk_margin: float | None
    crossover_hz: float | None
    phase_crossover_hz: float | None = None
    lower_gain_margin_db: float | None = None
    disk_gain_margin_db: float | None = None
    disk_phase_margin_deg: float | None = None
    band_hz: tuple[float, float] = (math.nan, math.nan)
    reasons: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        """The JSON form: the five contract keys first, then the others; reasons only when any."""
        out: dict[str, object] = {
            "gain_margin_db": _r(self.gain_margin_db), "phase_margin_deg": _r(self.phase_margin_deg),
            "delay_margin_ms": _r(self.delay_margin_ms), "disk_margin": _r(self.disk_margin, 4),
            "crossover_hz": _r(self.crossover_hz, 4), "phase_crossover_hz": _r(self.phase_crossover_hz, 4),
            "lower_gain_margin_db": _r(self.lower_gain_margin_db),
            "disk_gain_margin_db": _r(self.disk_gain_margin_db),
            "disk_phase_margin_deg": _r(self.disk_phase_margin_deg),
            "band_hz": [_r(self.band_hz[0], 4), _r(self.band_hz[1], 4)],
        }
        if self.reasons:
            out["reasons"] = dict(self.reasons)
        return out


def _r(x: float | None, digits: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), digits)


def wrap_deg(x: np.ndarray | float) -> np.ndarray | float:
    """Angles to (−180, 180] degrees."""
    return 180.0 - np.mod(180.0 - np.asarray(x, dtype=float), 360.0)


def dense_response(fr: FrequencyResponse, points_per_decade: int = 2000) -> FrequencyResponse:
    """The response on a dense log grid over its band: PCHIP of log|L| and of the unwrapped
    phase in log frequency (exact at the measured points, no overshoot between them)."""
    # imported here: `sitl --help` need not load scipy
    from scipy.interpolate import PchipInterpolator  # type: ignore[import-untyped]

    ok = np.isfinite(fr.loop) & (np.abs(fr.loop) > 0)
    f = fr.freq_hz[ok]
    ll = fr.loop[ok]
    if f.shape[0] < 2:
        raise ValueError("a frequency response needs at least two finite points")
    x = np.log10(f)
    mag = np.log(np.abs(ll))
    ph = np.unwrap(np.angle(ll))
    n = max(2, int(math.ceil((x[-1] - x[0]) * points_per_decade)) + 1)
    xd = np.linspace(x[0], x[-1], n)
    magd = PchipInterpolator(x, mag)(xd)
    phd = PchipInterpolator(x, ph)(xd)
    return FrequencyResponse(10.0 ** xd, np.exp(magd + 1j * phd))


def _crossings(y: np.ndarray) -> np.ndarray:
    """Indices i where y changes sign between i and i + 1 (or touches zero at i)."""
    s = np.sign(y)
    return np.nonzero((s[:-1] == 0) | (s[:-1] * s[1:] < 0))[0]


def _interp_at(i: int, y: np.ndarray, *values: np.ndarray) -> list[float]:
    """Linear interpolation of each of values between i and i + 1 where y crosses zero."""
    y0, y1 = float(y[i]), float(y[i + 1])
    w = 0.0 if y1 == y0 else y0 / (y0 - y1)
    return [float(v[i] + w * (v[i + 1] - v[i])) for v in values]


def loop_margins(fr: FrequencyResponse, *, dense: bool = True) -> Margins:
    """The margins of the loop whose response is fr (see the module's docstring for the
    definitions). dense=False uses the given points as they are (an analytic response already
    on a fine grid)."""
    d = dense_response(fr) if dense else fr
    f = d.freq_hz
    mag_db = 20.0 * np.log10(np.abs(d.loop))
    phase_deg = np.degrees(np.unwrap(np.angle(d.loop)))
    band = (float(f[0]), float(f[-1]))
    where = f"between {band[0]:.3g} and {band[1]:.3g} Hz"
    reasons: dict[str, str] = {}

    # gain crossovers
    pm = dm = fc = None
    best_pm = math.inf
    best_dm = math.inf
    for i in _crossings(mag_db):
        fi, phi = _interp_at(int(i), mag_db, f, phase_deg)
        pm_i = float(wrap_deg(180.0 + phi))
        dm_i = math.radians(pm_i % 360.0) / (2.0 * math.pi * fi) * 1e3
        if pm_i < best_pm:
            best_pm, pm, fc = pm_i, pm_i, fi
        if dm_i < best_dm:
            best_dm, dm = dm_i, dm_i
    if pm is None:
        above = bool(mag_db[0] > 0)
        reasons["phase_margin_deg"] = f"no gain crossover {where} (|L| {'above' if above else 'below'} 1 throughout)"
        reasons["delay_margin_ms"] = reasons["phase_margin_deg"]
        reasons["crossover_hz"] = reasons["phase_margin_deg"]

    # phase crossovers: unwrapped phase at −180 + k·360
    gm = lower = fpc = None
    turns = (phase_deg + 180.0) / 360.0
    for k in range(int(math.floor(turns.min())), int(math.ceil(turns.max())) + 1):
        y = turns - k
        for i in _crossings(y):
            fi, mi = _interp_at(int(i), y, f, mag_db)
            gm_i = -mi
            if gm_i > 0 and (gm is None or gm_i < gm):
                gm, fpc = gm_i, fi
            elif gm_i <= 0 and (lower is None or gm_i > lower):
                lower = gm_i
    if gm is None:
        reasons["gain_margin_db"] = f"no phase crossover with |L| < 1 {where}"

    # symmetric disk margin
    s_minus_half = np.abs(1.0 / (1.0 + d.loop) - 0.5)
    peak = float(np.max(s_minus_half))
    alpha = 1.0 / peak if peak > 0 else math.inf
    disk_gm = None  # α ≥ 2: every gain increase is covered (infinite)
    if alpha < 2.0:
        disk_gm = 20.0 * math.log10((2.0 + alpha) / (2.0 - alpha))
    disk_pm = math.degrees(2.0 * math.atan(alpha / 2.0)) if math.isfinite(alpha) else None
    return Margins(gm, pm, dm, alpha, fc, fpc, lower, disk_gm, disk_pm, band, reasons)


def refine_frequencies(fr: FrequencyResponse, m: Margins, spread: float = 0.04) -> list[float]:
    """Frequencies worth a second dwell: about each crossover found and the disk margin's peak,
    at (1 − spread, 1, 1 + spread) times it, inside the measured band."""
    lo, hi = float(fr.freq_hz[0]), float(fr.freq_hz[-1])
    centres = [c for c in (m.crossover_hz, m.phase_crossover_hz) if c is not None]
    d = dense_response(fr)
    centres.append(float(d.freq_hz[int(np.argmax(np.abs(1.0 / (1.0 + d.loop) - 0.5)))]))
    out: list[float] = []
    for c in centres:
        for r in (1.0 - spread, 1.0, 1.0 + spread):
            x = c * r
            if lo <= x <= hi and all(abs(x - y) > 1e-3 * x for y in out):
                out.append(x)
    return sorted(out)
