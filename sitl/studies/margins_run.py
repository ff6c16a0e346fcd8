"""`sitl margins`: the loop's stability margins, identified on the simulated vehicle (docs/margins.md).

    sitl margins --controller rdcdrc [--axis roll|pitch|yaw|all] [--amplitude X ...]
                 [--preset-file F] [--param NAME=VALUE ...] [--figure FILE.png] [--json]

One axis at a time, the vehicle (`sitl.vehicle.tick.Vehicle`, the one tick, with its plant)
hovers level with every reference at 0 while a sine dwell (`sitl.studies.margins`) is added to
the law's output u_D on that axis before the mixer (`Vehicle.excite`, on the compiled tick as on
the Python one, the same floats): the law itself, its observer's inputs and the plant are
unchanged, so the law sees the plant driven by v = u + d exactly as it would see a disturbance
at its output. L(jω) = −U/V per frequency, a second dwell near the crossovers, then
the margins. Each dwell starts from a fresh arm and a few seconds of hover.

The options every sitl command takes mean here: --param, --preset-file, --baselines, --seed
(SIM_SEED: the sensor noise) and --tick as for `sitl sim`; --no-log is accepted (nothing is logged);
--link and --log-dir are refused (no link and no log in this loop).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from protocol.params import ParamError, ParamStore, controller_index
from protocol.results import AXIS_NAMES
from sitl.options import add_tick_argument, compiled_from_args
from sitl.studies.margins import (
    DEFAULT_FREQS_HZ,
    DwellPlan,
    FrequencyResponse,
    Margins,
    dwell_plan,
    estimate_loop,
    loop_margins,
    refine_frequencies,
)

#: the excitation's default amplitude at u_D, rad/s^2 (docs/margins.md, "Amplitude")
DEFAULT_AMPLITUDE_RAD_S2 = 5.0
#: hover before each dwell, s (the integrators settle on the rig's offset)
HOVER_S = 3.0
#: |true angle| beyond which the identification flight has diverged (as a campaign's runs), deg
DIVERGED_ANGLE_DEG = 60.0


class MarginsError(Exception):
    """A margins run that cannot be done; the message is the one line to print."""


@dataclass(frozen=True, slots=True)
class Dwell:
    """One dwell flown: the law's output u and the plant's input v on the excited axis at every
    tick of the plan, the largest |true angle| during it (deg), the share of ticks a rotor was at a limit
    (%), and whether the flight diverged (then u and v stop where it did)."""

    u: np.ndarray
    v: np.ndarray
    max_angle_deg: float
    saturation_pct: float
    diverged: bool


def fly_dwell(values: Mapping[str, float], axis: int, amplitude: float, plan: DwellPlan,
              hover_s: float = HOVER_S, compiled: bool = True) -> Dwell:
    """Arm a vehicle with these parameter values, hover hover_s, then add the plan's sine
    (amplitude rad/s^2) to u_D on axis (0 roll, 1 pitch, 2 yaw) and record u and v.
    compiled: fly the compiled tick where it models the vehicle and this process has warmed it up
    (the entry points do: sitl.options.compiled_from_args); the same floats either way."""
    from sitl.vehicle.tick import Vehicle

    store = ParamStore()
    store.update(dict(values))
    vehicle = Vehicle(store, compiled=compiled)
    vehicle.set_reference((0.0, 0.0, 0.0))
    vehicle.excite((0.0, 0.0, 0.0))  # the hover's too: u_D + 0.0, as the dwell's other axes
    vehicle.arm()
    limit = math.radians(DIVERGED_ANGLE_DEG)
    max_angle = 0.0  # during the excitation (the hover's settling from arming is not the dwell's)
    for _ in range(round(hover_s / plan.dt_s)):
        vehicle.tick()
    excitation = plan.signal(amplitude)
    n = excitation.shape[0]
    u = np.zeros(n)
    v = np.zeros(n)
    saturated = 0
    d = [0.0, 0.0, 0.0]
    diverged = False
    excite = vehicle.excite
    for k in range(n):
        d[axis] = float(excitation[k])
        excite((d[0], d[1], d[2]))
        rec = vehicle.tick()
        uk = vehicle.law_u_D[axis]
        u[k] = uk
        v[k] = rec.control.u_D[axis]  # u + d, as the mixer got it
        saturated += rec.saturated
        a = max(abs(x) for x in rec.truth_eta)
        if not (a <= limit and math.isfinite(uk)):  # NaN-safe
            diverged = True
            u, v = u[:k + 1], v[:k + 1]
            max_angle = a if math.isfinite(a) else math.inf
            break
        if a > max_angle:
            max_angle = a
    return Dwell(u, v, math.degrees(max_angle), 100.0 * saturated / max(1, u.shape[0]), diverged)


@dataclass(frozen=True, slots=True)
class AxisResult:
    """One axis identified at one amplitude: its response (both dwells' points), margins, and
    what the flights saw (None margins and a reason when a dwell diverged)."""

    axis: str
    amplitude_rad_s2: float
    response: FrequencyResponse | None
    margins: Margins | None
    max_angle_deg: float
    saturation_pct: float
    diverged: bool
    duration_s: float

    def as_dict(self) -> dict[str, object]:
        if self.margins is None:
            keys = ("gain_margin_db", "phase_margin_deg", "delay_margin_ms", "disk_margin", "crossover_hz")
            why = "the identification flight diverged (|angle| > 60 deg): the loop is unstable at this amplitude"
            out: dict[str, object] = {k: None for k in keys}
            out["reasons"] = {k: why for k in keys}
        else:
            out = self.margins.as_dict()
        out["max_angle_deg"] = round(self.max_angle_deg, 3) if math.isfinite(self.max_angle_deg) else None
        out["saturation_pct"] = round(self.saturation_pct, 3)
        fr, m = self.response, self.margins
        if fr is not None and m is not None and m.crossover_hz is not None and fr.fit.size:
            # the fundamental's share of v at the measured point nearest the crossover (docs/margins.md)
            i = int(np.argmin(np.abs(np.log(fr.freq_hz / m.crossover_hz))))
            out["fit_at_crossover"] = round(float(fr.fit[i]), 4)
        return out


def identify_axis(values: Mapping[str, float], axis: str, amplitude: float,
                  freqs_hz: Sequence[float] = DEFAULT_FREQS_HZ, refine: bool = True) -> AxisResult:
    """The margins of one axis at one excitation amplitude: a coarse dwell over freqs_hz, then
    (refine) a second one about the crossovers and the disk margin's peak."""
    ax = AXIS_NAMES.index(axis)
    plan = dwell_plan(freqs_hz)
    flown = fly_dwell(values, ax, amplitude, plan)
    seconds = plan.duration_s
    if flown.diverged:
        return AxisResult(axis, amplitude, None, None, flown.max_angle_deg, flown.saturation_pct, True, seconds)
    fr = estimate_loop(plan, flown.u, flown.v)
    m = loop_margins(fr)
    max_angle, sat = flown.max_angle_deg, flown.saturation_pct
    if refine:
        extra = refine_frequencies(fr, m)
        if extra:
            plan2 = dwell_plan(extra)
            second = fly_dwell(values, ax, amplitude, plan2)
            seconds += plan2.duration_s
            if second.diverged:
                return AxisResult(axis, amplitude, fr, None, second.max_angle_deg, second.saturation_pct, True,
                                  seconds)
            fr = fr.merged(estimate_loop(plan2, second.u, second.v))
            m = loop_margins(fr)
            max_angle, sat = max(max_angle, second.max_angle_deg), max(sat, second.saturation_pct)
    return AxisResult(axis, amplitude, fr, m, max_angle, sat, False, seconds)


# --- the command ------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    g = p.add_argument_group("sitl margins")
    return [
        g.add_argument("--controller", required=True, help="the law whose loop is identified (pid, cdrc, rdcdrc, ...)"),
        g.add_argument("--axis", default="all", choices=(*AXIS_NAMES, "all"), help="the axis excited (default all)"),
        g.add_argument("--amplitude", type=float, action="append", default=None, metavar="RAD_S2",
                       help=f"excitation amplitude at u_D, rad/s^2 (default {DEFAULT_AMPLITUDE_RAD_S2:g}); "
                            "repeat it to identify at several (the results under by_amplitude)"),
        g.add_argument("--figure", metavar="FILE.png", default=None, help="write a Bode figure of L(jw) to FILE"),
        g.add_argument("--json", action="store_true",
                       help="print one JSON document on stdout (human text goes to stderr)"),
        add_tick_argument(g),
    ]


def _values(args: argparse.Namespace) -> dict[str, float]:
    from protocol.controllers import controllers
    from sitl.options import params_from_args

    if args.link:
        raise MarginsError("--link does not apply to sitl margins: the identification loop has no link")
    if args.log_dir != "logs":
        raise MarginsError("--log-dir does not apply to sitl margins: it writes no onboard log")
    names = [c.name for c in controllers()]
    name = args.controller.strip().lower()
    if name not in names:
        raise ParamError(f"unknown controller {args.controller!r}; valid: {', '.join(names)}")
    store = params_from_args(args)
    store.set("CTRL_TYPE", controller_index(name))
    return store.as_dict()


def run(args: argparse.Namespace) -> int:
    """`sitl margins`: 0, or 2 with one line on a fault of the command line."""
    try:
        values = _values(args)
        amplitudes = args.amplitude or [DEFAULT_AMPLITUDE_RAD_S2]
        for a in amplitudes:
            if not (math.isfinite(a) and 0.0 < a <= 500.0):
                raise MarginsError(f"--amplitude {a:g}: give an amplitude in (0, 500] rad/s^2")
        if args.figure is not None and not Path(args.figure).resolve().parent.is_dir():
            raise MarginsError(f"--figure {args.figure}: its folder does not exist")
        compiled_from_args(args)  # warmed here: the dwells fly it where it models the vehicle
    except (MarginsError, ParamError, ValueError) as exc:
        sys.stderr.write(f"sitl margins: error: {exc}\n")
        return 2
    axes = list(AXIS_NAMES) if args.axis == "all" else [args.axis]
    human = sys.stderr if args.json else sys.stdout
    results: list[list[AxisResult]] = []
    name = args.controller.strip().lower()
    label = f"{name} ({args.baselines}{' + ' + args.preset_file if args.preset_file else ''})"
    for a in amplitudes:
        row = [identify_axis(values, ax, a) for ax in axes]
        results.append(row)
        human.write(format_table(label, a, row) + "\n")
        human.flush()
    if args.figure is not None:
        write_bode(Path(args.figure), label, results)
        human.write(f"Bode figure: {args.figure}\n")
    if args.json:
        sys.stdout.write(json.dumps(margins_document(name, values, results, by_amplitude=args.amplitude is not None,
                                                     preset_file=args.preset_file)) + "\n")
    return 0


def margins_document(controller: str, values: Mapping[str, float], results: Sequence[Sequence[AxisResult]],
                     by_amplitude: bool, preset_file: str | None = None) -> dict[str, Any]:
    """The --json document: margins per axis at the first amplitude; with --amplitude, every
    amplitude's under by_amplitude."""
    from protocol.params import PRESET_NAMES

    doc: dict[str, Any] = {
        "controller": controller,
        "preset": PRESET_NAMES[int(values["CTRL_PRESET"])],
        "preset_file": preset_file,
        "amplitude_rad_s2": results[0][0].amplitude_rad_s2,
        "margins": {r.axis: r.as_dict() for r in results[0]},
    }
    if by_amplitude:
        doc["by_amplitude"] = [{"amplitude_rad_s2": row[0].amplitude_rad_s2,
                                "margins": {r.axis: r.as_dict() for r in row}} for row in results]
    return doc


def _cell(x: float | None, fmt: str) -> str:
    width = int(fmt.split(".")[0])
    return "-".rjust(width) if x is None or not math.isfinite(x) else format(x, fmt)


def format_table(controller: str, amplitude: float, row: Sequence[AxisResult]) -> str:
    """The human table of one amplitude's axes."""
    lines = [f"{controller}: loop broken at u_D, sine dwell of {amplitude:g} rad/s^2",
             f"  {'axis':<6}{'GM dB':>8}{'PM deg':>8}{'DM ms':>8}{'disk a':>8}{'(+-dB':>7}{' +-deg)':>8}"
             f"{'fc Hz':>8}{'f180 Hz':>9}{'max deg':>9}{'sat %':>7}"]
    for r in row:
        m = r.margins
        if m is None:
            lines.append(f"  {r.axis:<6}diverged during the identification (max |angle| {r.max_angle_deg:.0f} deg)")
            continue
        lines.append(f"  {r.axis:<6}{_cell(m.gain_margin_db, '8.2f')}{_cell(m.phase_margin_deg, '8.1f')}"
                     f"{_cell(m.delay_margin_ms, '8.2f')}{_cell(m.disk_margin, '8.3f')}"
                     f"{_cell(m.disk_gain_margin_db, '7.2f')}{_cell(m.disk_phase_margin_deg, '8.1f')}"
                     f"{_cell(m.crossover_hz, '8.2f')}{_cell(m.phase_crossover_hz, '9.2f')}"
                     f"{r.max_angle_deg:9.2f}{r.saturation_pct:7.1f}")
        for k, why in m.reasons.items():
            lines.append(f"        {k}: {why}")
    return "\n".join(lines)


def write_bode(path: Path, controller: str, results: Sequence[Sequence[AxisResult]]) -> None:
    """Magnitude (dB) and phase (deg) of L(jω) per axis and amplitude, measured points and the
    interpolation the margins read, with the gain and phase crossovers marked."""
    from runtime.figures import agg_figure
    from sitl.studies.margins import dense_response

    fig = agg_figure((8, 7), layout="constrained")
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    colours = {"roll": "tab:blue", "pitch": "tab:orange", "yaw": "tab:green"}
    styles = ["-", "--", ":", "-."]
    for j, row in enumerate(results):
        for r in row:
            if r.response is None:
                continue
            c = colours.get(r.axis, "k")
            ls = styles[j % len(styles)]
            d = dense_response(r.response)
            label = f"{r.axis}, {r.amplitude_rad_s2:g} rad/s^2"
            ax_m.semilogx(d.freq_hz, 20 * np.log10(np.abs(d.loop)), ls, color=c, label=label, lw=1.2)
            ax_m.semilogx(r.response.freq_hz, 20 * np.log10(np.abs(r.response.loop)), ".", color=c, ms=4)
            ph = np.degrees(np.unwrap(np.angle(d.loop)))
            shift = 360.0 * math.floor((ph[0] + 180.0) / 360.0 + 0.5)  # show the first point within ±180
            ax_p.semilogx(d.freq_hz, ph - shift, ls, color=c, lw=1.2)
            if r.margins is not None and r.margins.crossover_hz is not None:
                ax_m.axvline(r.margins.crossover_hz, color=c, lw=0.6, alpha=0.6)
                ax_p.axvline(r.margins.crossover_hz, color=c, lw=0.6, alpha=0.6)
    ax_m.axhline(0.0, color="k", lw=0.8)
    lo, hi = ax_p.get_ylim()
    lo, hi = min(lo, -200.0), max(hi, -160.0)
    for k in range(-180 - 360 * 4, 180 + 1, 360):  # the −180° lines (mod 360) within the curves' range
        if lo <= k <= hi:
            ax_p.axhline(k, color="k", lw=0.8)
    ax_p.set_ylim(lo, hi)
    ax_m.set_ylabel("|L| (dB)")
    ax_p.set_ylabel("phase of L (deg)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_m.set_title(f"{controller}\nloop transfer L(jw) at u_D; vertical lines: gain crossovers", fontsize=10)
    ax_m.grid(True, which="both", alpha=0.3)
    ax_p.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=8)
    fig.savefig(path, dpi=110)
