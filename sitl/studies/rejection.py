"""Frequency-domain rejection: the sensitivity |S(jω)| by sine-sweep torque disturbances, and a
gyro-noise sweep (docs/margins.md, "Rejection").

    sitl rejection --controller rdcdrc [--axis roll|pitch|yaw|all] [--amplitude X] [--freq HZ ...]
                   [--noise RAD_S ...] [--scenario paper-2] [--seeds N] [--duration-s S]
                   [--preset-file F] [--param NAME=VALUE ...] [--figure FILE.png] [--json]

Sensitivity: the disturbance d is a sine dwell (`sitl.studies.margins.dwell_plan`) added at the
torque, to the law's output u_D before the mixer, exactly as `sitl margins` injects it
(`sitl.studies.margins_run.fly_dwell`, the vehicle's one tick and plant). The plant is driven by
v = u + d and the law answers u = −L v, so v = d / (1 + L) = S d: S(jω) = V/D, the input
sensitivity, per frequency, from the exact Fourier coefficients over whole cycles. |S| < 1
(below 0 dB) is where the loop rejects a torque disturbance, |S| > 1 where it amplifies it; the
peak Ms = max|S| is the usual robustness figure (the Nyquist curve of L keeps a distance 1/Ms
from −1). The attitude's response to d is P·S·d with the open plant P: S is that response
normalised by the open plant's.

Noise sweep: the scenario flown at each gyro noise (SIM_GYRO_NOISE) with the campaign's runner
(`sitl.studies.campaign.runner.run_chunk`, the batch path where it models the run), chatter
(`chatter_rms_rad_s2`) and the true tracking error (`rms_error_true_deg`) per axis, mean over
the seeds, and how many seeds diverged.

The pure part (estimate_sensitivity, sensitivity_peak) does no I/O; the runners fly vehicles.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from protocol.params import ParamError
from protocol.results import AXIS_NAMES, CHATTER_RMS, RMS_ERROR_TRUE_DEG
from sitl.options import add_tick_argument, compiled_from_args
from sitl.studies.margins import DEFAULT_FREQS_HZ, DwellPlan, FrequencyResponse, dense_response, dwell_plan

#: the disturbance's default amplitude at u_D, rad/s^2 (as sitl margins')
DEFAULT_AMPLITUDE_RAD_S2 = 5.0
#: the gyro noise values of the default sweep, rad/s (SIM_GYRO_NOISE; the default plant has 0.005)
DEFAULT_NOISE_RAD_S: tuple[float, ...] = (0.0025, 0.005, 0.01, 0.02)


class RejectionError(Exception):
    """A rejection run that cannot be done; the message is the one line to print."""


# --- the pure part ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Sensitivity:
    """S(jω) at freq_hz (ascending) and, per frequency, the share of v's variance in its window
    that the fundamental holds (1 = a pure sine)."""

    freq_hz: np.ndarray
    s: np.ndarray
    fit: np.ndarray

    @property
    def magnitude_db(self) -> np.ndarray:
        return np.asarray(20.0 * np.log10(np.abs(self.s)))


def estimate_sensitivity(plan: DwellPlan, amplitude: float, v_in: np.ndarray) -> Sensitivity:
    """S(jω) = V/D per step of the plan, from the plant's input v = u + d at every tick and the
    plan's own disturbance d = plan.signal(amplitude)."""
    from sitl.studies.margins import fourier_coefficient

    if v_in.shape[0] != plan.total_ticks:
        raise ValueError(f"expected {plan.total_ticks} samples, got {v_in.shape[0]}")
    d = plan.signal(amplitude)
    freqs, out, fit = [], [], []
    for step, (a, b) in zip(plan.steps, plan.windows(), strict=True):
        vv = v_in[a:b]
        V = fourier_coefficient(vv, step.freq_hz, plan.dt_s)
        D = fourier_coefficient(d[a:b], step.freq_hz, plan.dt_s)
        freqs.append(step.freq_hz)
        out.append(V / D)
        var = float(np.var(vv))
        fit.append(min(1.0, abs(V) ** 2 / 2.0 / var) if var > 0 else 0.0)
    return Sensitivity(np.array(freqs), np.array(out, dtype=complex), np.array(fit))


def sensitivity_peak(sens: Sensitivity) -> tuple[float, float]:
    """(max |S| in dB, its frequency in Hz) over the measured band, on the margins' dense PCHIP
    interpolation of the measured points (exact at them)."""
    d = dense_response(FrequencyResponse(sens.freq_hz, sens.s))
    mag = np.abs(d.loop)
    i = int(np.argmax(mag))
    return float(20.0 * math.log10(float(mag[i]))), float(d.freq_hz[i])


def rejection_bandwidth_hz(sens: Sensitivity) -> float | None:
    """The lowest frequency where |S| first reaches 1 (0 dB) from below: up to it the loop rejects
    a torque disturbance (None if |S| < 1 throughout the band or already >= 1 at its start)."""
    mag_db = sens.magnitude_db
    if mag_db[0] >= 0.0:
        return None
    for i in range(mag_db.shape[0] - 1):
        if mag_db[i] < 0.0 <= mag_db[i + 1]:
            x0, x1 = math.log10(sens.freq_hz[i]), math.log10(sens.freq_hz[i + 1])
            w = float(mag_db[i] / (mag_db[i] - mag_db[i + 1]))
            return float(10.0 ** (x0 + w * (x1 - x0)))
    return None


# --- the runners -------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class AxisSensitivity:
    """One law's sensitivity on one axis (None when the sweep diverged)."""

    axis: str
    amplitude_rad_s2: float
    sensitivity: Sensitivity | None
    max_angle_deg: float
    saturation_pct: float
    diverged: bool

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"axis": self.axis, "amplitude_rad_s2": self.amplitude_rad_s2,
                               "diverged": self.diverged,
                               "max_angle_deg": _r(self.max_angle_deg), "saturation_pct": _r(self.saturation_pct)}
        s = self.sensitivity
        if s is None:
            out.update(peak_db=None, peak_hz=None, rejection_bandwidth_hz=None, freq_hz=[], s_db=[], s_phase_deg=[])
            return out
        peak_db, peak_hz = sensitivity_peak(s)
        out.update(peak_db=_r(peak_db), peak_hz=_r(peak_hz, 4), rejection_bandwidth_hz=_r(rejection_bandwidth_hz(s), 4),
                   freq_hz=[_r(f, 4) for f in s.freq_hz], s_db=[_r(x) for x in s.magnitude_db],
                   s_phase_deg=[_r(math.degrees(float(np.angle(x)))) for x in s.s], fit=[_r(x, 4) for x in s.fit])
        return out


def _r(x: float | None, digits: int = 3) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), digits)


def identify_sensitivity(values: Mapping[str, float], axis: str, amplitude: float,
                         freqs_hz: Sequence[float] = DEFAULT_FREQS_HZ) -> AxisSensitivity:
    """S(jω) of one axis: a sine dwell of amplitude rad/s^2 at u_D after the margins' hover."""
    from sitl.studies.margins_run import fly_dwell

    plan = dwell_plan(freqs_hz)
    flown = fly_dwell(values, AXIS_NAMES.index(axis), amplitude, plan)
    if flown.diverged:
        return AxisSensitivity(axis, amplitude, None, flown.max_angle_deg, flown.saturation_pct, True)
    return AxisSensitivity(axis, amplitude, estimate_sensitivity(plan, amplitude, flown.v), flown.max_angle_deg,
                           flown.saturation_pct, False)


@dataclass(frozen=True, slots=True)
class NoisePoint:
    """The scenario flown at one gyro noise: per axis, the mean over the seeds that flew of the
    chatter (rad/s^2) and the true rms error (deg); seeds that diverged, of how many."""

    gyro_noise_rad_s: float
    chatter_rms_rad_s2: tuple[float, float, float]
    rms_error_true_deg: tuple[float, float, float]
    diverged: int
    seeds: int

    def as_dict(self) -> dict[str, Any]:
        return {"gyro_noise_rad_s": self.gyro_noise_rad_s,
                "chatter_rms_rad_s2": [_r(x, 4) for x in self.chatter_rms_rad_s2],
                "rms_error_true_deg": [_r(x, 4) for x in self.rms_error_true_deg],
                "diverged": self.diverged, "seeds": self.seeds}


def noise_sweep(controller: str, preset: str, scenario: Any, noise_rad_s: Sequence[float], seeds: Sequence[int],
                base_params: Mapping[str, float]) -> list[NoisePoint]:
    """The scenario flown at each SIM_GYRO_NOISE value over the seeds (the campaign's runner)."""
    from sitl.studies.campaign.runner import run_chunk
    from sitl.studies.campaign.spec import RunSpec

    runs = [RunSpec(i * len(seeds) + j, controller, preset, s, (("SIM_GYRO_NOISE", float(x)),))
            for i, x in enumerate(noise_rad_s) for j, s in enumerate(seeds)]
    rows = run_chunk(runs, scenario, dict(base_params))
    out = []
    for i, x in enumerate(noise_rad_s):
        mine = rows[i * len(seeds):(i + 1) * len(seeds)]
        flew = [r for r in mine if not r.diverged and r.metrics is not None]

        def mean(metric: str, flew: list[Any] = flew) -> tuple[float, float, float]:
            vals = [[r.value(metric, a) for r in flew] for a in AXIS_NAMES]
            return tuple(float(np.mean(v)) if v else math.nan for v in vals)  # type: ignore[return-value]

        out.append(NoisePoint(float(x), mean(CHATTER_RMS), mean(RMS_ERROR_TRUE_DEG),
                              sum(1 for r in mine if r.diverged), len(mine)))
    return out


# --- the command ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RejectionRequest:
    """A checked command line."""

    controller: str
    axes: tuple[str, ...]
    amplitude: float
    noise_rad_s: tuple[float, ...]
    scenario: Any
    seeds: tuple[int, ...]
    preset: str
    base_params: dict[str, float]
    values: dict[str, float]
    preset_file: str | None = None
    freqs_hz: tuple[float, ...] = DEFAULT_FREQS_HZ


def add_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    g = p.add_argument_group("sitl rejection")
    return [
        g.add_argument("--controller", required=True, help="the law (pid, cdrc, rdcdrc, ...)"),
        g.add_argument("--axis", default="all", choices=(*AXIS_NAMES, "all"), help="the axis disturbed (default all)"),
        g.add_argument("--amplitude", type=float, default=DEFAULT_AMPLITUDE_RAD_S2, metavar="RAD_S2",
                       help=f"the sine disturbance at u_D, rad/s^2 (default {DEFAULT_AMPLITUDE_RAD_S2:g})"),
        g.add_argument("--freq", type=float, action="append", default=None, metavar="HZ",
                       help="a frequency of the sweep, Hz (repeat it; default the margins' 30 from 0.3 to 120 Hz)"),
        g.add_argument("--noise", type=float, action="append", default=None, metavar="RAD_S",
                       help="a gyro noise of the sweep, rad/s (repeat it; default "
                            f"{', '.join(f'{x:g}' for x in DEFAULT_NOISE_RAD_S)}; --noise 0 alone: no sweep)"),
        g.add_argument("--scenario", default="paper-2", help="the noise sweep's scenario (default paper-2)"),
        g.add_argument("--seeds", type=int, default=1, metavar="N", help="SIM_SEED 1..N at each noise (default 1)"),
        g.add_argument("--duration-s", type=float, default=None, metavar="S",
                       help="fly only the scenario's first S seconds"),
        g.add_argument("--figure", metavar="FILE.png", default=None, help="write |S(jw)| and the sweep to FILE"),
        g.add_argument("--json", action="store_true",
                       help="print one JSON document on stdout (human text goes to stderr)"),
        add_tick_argument(g),
    ]


def parse_request(args: argparse.Namespace) -> RejectionRequest:
    """The checked request; RejectionError, ParamError or ScenarioError with the one line to print."""
    from protocol.controllers import controllers
    from protocol.params import controller_index
    from protocol.presets import option_values
    from protocol.scenario import load_scenario
    from sitl.options import parse_param_assignments

    if args.link:
        raise RejectionError("--link does not apply to sitl rejection: its loops have no link")
    if args.log_dir != "logs":
        raise RejectionError("--log-dir does not apply to sitl rejection: it writes no onboard log")
    if args.seed is not None:
        raise RejectionError("--seed does not apply to sitl rejection: give --seeds N (SIM_SEED 1..N)")
    names = [c.name for c in controllers()]
    ctrl = args.controller.strip().lower()
    if ctrl not in names:
        raise ParamError(f"unknown controller {args.controller!r}; valid: {', '.join(names)}")
    if not (math.isfinite(args.amplitude) and 0.0 < args.amplitude <= 500.0):
        raise RejectionError(f"--amplitude {args.amplitude:g}: give an amplitude in (0, 500] rad/s^2")
    noise = tuple(args.noise) if args.noise is not None else DEFAULT_NOISE_RAD_S
    if noise == (0.0,):
        noise = ()
    for x in noise:
        if not (math.isfinite(x) and 0.0 <= x <= 1.0):
            raise RejectionError(f"--noise {x:g}: give a gyro noise in [0, 1] rad/s")
    if not 1 <= args.seeds <= 64:
        raise RejectionError(f"--seeds {args.seeds}: give 1 to 64")
    freqs = tuple(sorted(set(args.freq))) if args.freq else DEFAULT_FREQS_HZ
    if len(freqs) < 2:
        raise RejectionError("--freq: give at least two frequencies (the peak is read between them)")
    try:
        dwell_plan(freqs)
    except ValueError as exc:
        raise RejectionError(f"--freq: {exc}") from None
    scenario = load_scenario(args.scenario)
    if args.duration_s is not None:
        if not (math.isfinite(args.duration_s) and 0.0 < args.duration_s <= scenario.duration_s):
            raise RejectionError(f"--duration-s {args.duration_s:g}: give a time in (0, {scenario.duration_s:g}] s")
        scenario = dataclasses.replace(scenario, duration_s=args.duration_s)
    if args.figure is not None and not Path(args.figure).resolve().parent.is_dir():
        raise RejectionError(f"--figure {args.figure}: its folder does not exist")
    base = dict(option_values(args.preset_file, None))
    base.update(parse_param_assignments(args.param))
    for reserved in ("CTRL_TYPE", "CTRL_PRESET", "SIM_SEED", "SIM_GYRO_NOISE"):
        if reserved in base and (reserved != "SIM_GYRO_NOISE" or noise):
            raise RejectionError(f"--param {reserved}: set by --controller, --baselines, --seeds or --noise")
    from sitl.options import params_from_args

    store = params_from_args(args)
    store.set("CTRL_TYPE", controller_index(ctrl))
    axes = tuple(AXIS_NAMES) if args.axis == "all" else (args.axis,)
    return RejectionRequest(ctrl, axes, float(args.amplitude), noise, scenario, tuple(range(1, args.seeds + 1)),
                            args.baselines, base, store.as_dict(), args.preset_file, freqs)


def rejection_document(req: RejectionRequest, axes: Sequence[AxisSensitivity],
                       sweep: Sequence[NoisePoint]) -> dict[str, Any]:
    """The --json document: the sensitivity per axis, then the noise sweep."""
    return {"controller": req.controller, "preset": req.preset, "preset_file": req.preset_file,
            "amplitude_rad_s2": req.amplitude,
            "sensitivity": {a.axis: a.as_dict() for a in axes},
            "noise_sweep": {"scenario": req.scenario.name, "duration_s": req.scenario.duration_s,
                            "seeds": list(req.seeds), "points": [p.as_dict() for p in sweep]}}


def run_request(req: RejectionRequest) -> dict[str, Any]:
    """Fly the sweeps of one request; its document."""
    axes = [identify_sensitivity(req.values, a, req.amplitude, req.freqs_hz) for a in req.axes]
    sweep = noise_sweep(req.controller, req.preset, req.scenario,
                        req.noise_rad_s, req.seeds, req.base_params) if req.noise_rad_s else []
    return rejection_document(req, axes, sweep)


def format_text(doc: Mapping[str, Any]) -> str:
    """The human tables of one document."""
    lines = [f"{doc['controller']} ({doc['preset']}): torque disturbance of {doc['amplitude_rad_s2']:g} rad/s^2 "
             "at u_D, S = V/D",
             f"  {'axis':<6}{'peak |S| dB':>12}{'at Hz':>8}{'|S|<1 to Hz':>13}{'max deg':>9}"]
    for axis, s in doc["sensitivity"].items():
        if s["diverged"]:
            lines.append(f"  {axis:<6}diverged during the sweep")
            continue
        bw = s["rejection_bandwidth_hz"]
        lines.append(f"  {axis:<6}{s['peak_db']:12.2f}{s['peak_hz']:8.2f}"
                     f"{('-' if bw is None else f'{bw:.2f}'):>13}{s['max_angle_deg']:9.2f}")
    pts = doc["noise_sweep"]["points"]
    if pts:
        lines.append(f"gyro-noise sweep on {doc['noise_sweep']['scenario']} "
                     f"({doc['noise_sweep']['duration_s']:g} s, seeds {doc['noise_sweep']['seeds']}):")
        lines.append(f"  {'noise rad/s':>11}  chatter rad/s^2 (r/p/y)   rms true error deg (r/p/y)  diverged")
        for p in pts:
            ch = "/".join("-" if x is None else f"{x:.2f}" for x in p["chatter_rms_rad_s2"])
            er = "/".join("-" if x is None else f"{x:.3f}" for x in p["rms_error_true_deg"])
            lines.append(f"  {p['gyro_noise_rad_s']:>11g}  {ch:<25} {er:<27} {p['diverged']}/{p['seeds']}")
    return "\n".join(lines)


def write_figure(path: Path, docs: Sequence[Mapping[str, Any]]) -> None:
    """|S(jω)| in dB per law and axis (left) and, if swept, chatter and error against gyro noise (right)."""
    from runtime.figures import agg_figure

    swept = any(d["noise_sweep"]["points"] for d in docs)
    fig = agg_figure((15 if swept else 8, 4.8), layout="constrained")
    axs = fig.subplots(1, 3 if swept else 1, squeeze=False)
    ax_s = axs[0][0]
    styles = {"roll": "-", "pitch": "--", "yaw": ":"}
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"]
    for j, d in enumerate(docs):
        c = colours[j % len(colours)]
        for axis, s in d["sensitivity"].items():
            if s["diverged"] or not s["freq_hz"]:
                continue
            ax_s.semilogx(s["freq_hz"], s["s_db"], styles.get(axis, "-"), color=c, marker=".", ms=3,
                          label=f"{d['controller']} {axis} (peak {s['peak_db']:.1f} dB)")
    ax_s.axhline(0.0, color="k", lw=0.8)
    ax_s.set_xlabel("frequency (Hz)")
    ax_s.set_ylabel("|S(jw)| = |V/D| (dB)")
    ax_s.set_title("input sensitivity to a torque disturbance at u_D", fontsize=10)
    ax_s.grid(True, which="both", alpha=0.3)
    ax_s.legend(fontsize=7)
    if swept:
        ax_c, ax_e = axs[0][1], axs[0][2]
        for j, d in enumerate(docs):
            pts = d["noise_sweep"]["points"]
            if not pts:
                continue
            c = colours[j % len(colours)]
            x = [p["gyro_noise_rad_s"] for p in pts]
            for k, axis in enumerate(AXIS_NAMES):
                ch = [np.nan if p["chatter_rms_rad_s2"][k] is None else p["chatter_rms_rad_s2"][k] for p in pts]
                er = [np.nan if p["rms_error_true_deg"][k] is None else p["rms_error_true_deg"][k] for p in pts]
                ax_c.loglog(x, ch, styles[axis], color=c, marker="o", ms=3, label=f"{d['controller']} {axis}")
                ax_e.semilogx(x, er, styles[axis], color=c, marker="o", ms=3, label=f"{d['controller']} {axis}")
        ax_c.set_xlabel("gyro noise SIM_GYRO_NOISE (rad/s)")
        ax_c.set_ylabel("chatter rms (rad/s^2)")
        ax_e.set_xlabel("gyro noise SIM_GYRO_NOISE (rad/s)")
        ax_e.set_ylabel("rms true error (deg)")
        for a in (ax_c, ax_e):
            a.grid(True, which="both", alpha=0.3)
        ax_c.legend(fontsize=7)
        ax_c.set_title("gyro-noise sweep: chatter", fontsize=10)
        ax_e.set_title("gyro-noise sweep: tracking error", fontsize=10)
    fig.savefig(path, dpi=110)


def run(args: argparse.Namespace) -> int:
    """`sitl rejection`: 0, or 2 with one line on a fault of the command line."""
    from protocol.scenario import ScenarioError

    try:
        req = parse_request(args)
        compiled_from_args(args)  # warmed here: the dwell flies it where it models the vehicle
    except (RejectionError, ParamError, ScenarioError, ValueError) as exc:
        sys.stderr.write(f"sitl rejection: error: {exc}\n")
        return 2
    human = sys.stderr if args.json else sys.stdout
    doc = run_request(req)
    human.write(format_text(doc) + "\n")
    if args.figure is not None:
        write_figure(Path(args.figure), [doc])
        human.write(f"figure: {args.figure}\n")
    if args.json:
        sys.stdout.write(json.dumps(doc) + "\n")
    return 0
