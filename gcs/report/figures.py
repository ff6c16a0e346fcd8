"""The report's PNG figures, like the paper's Figs. 3-13 (one set per run) and one comparison per scenario.

matplotlib is used through its Agg canvas directly (runtime.figures.agg_figure), chosen inside
the functions: nothing global (pyplot, the backend) is touched. 1 kHz traces are drawn as
min/max envelopes of PLOT_POINTS points (every peak kept); non-finite samples leave gaps, never
an error.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from gcs.flights import Flight, FlightSamples
from gcs.report.controllers import controller_info
from gcs.report.inputs import ReportError
from protocol.scenario import LoadEvent

#: Figure files per run ("<label>-<key>.png") and per compared scenario ("compare-<scenario>-attitude.png").
FIGURES = {
    "attitude": "attitude angles vs reference and eta_r1 (paper Figs. 3, 7, 11)",
    "rates": "angular velocities vs sigma_r (Figs. 4, 8)",
    "control": "control inputs u_D (Figs. 5, 10, 13)",
    "disturbance": "f_c, fv_hat, switching gain a and the true disturbance torque (Figs. 9, 12)",
    "rotors": "rotor speeds",
}
SOURCE_TITLES = {"telemetry": "66 ms telemetry", "onboard": "1 kHz onboard log"}


def _new_figure(rows: int, cols: int, width: float, height: float, title: str,
                top_in: float = 0.45) -> tuple[Any, Any]:
    from runtime.figures import agg_figure

    fig = agg_figure((width, height), dpi=100)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    # fixed margins: constrained layout measured as half the rendering time
    fig.subplots_adjust(left=0.75 / width, right=1 - 0.15 / width, bottom=0.55 / height, top=1 - top_in / height,
                        hspace=0.12 * rows / 3 + 0.05, wspace=0.32)
    fig.suptitle(title, fontsize=11)
    return fig, axes


#: Above this many samples a trace is drawn as its per-bucket min/max envelope: every peak
#: stays, and a 60 s 1 kHz trace draws in a fraction of the time.
PLOT_POINTS = 3000


def _envelope(t: np.ndarray, v: np.ndarray, points: int = PLOT_POINTS) -> tuple[np.ndarray, np.ndarray]:
    n = len(t)
    if n <= points:
        return t, v
    k = int(math.ceil(n / (points / 2)))
    m = n // k
    tb = t[: m * k].reshape(m, k)
    vb = v[: m * k].reshape(m, k)
    lo_i, hi_i = vb.argmin(axis=1), vb.argmax(axis=1)
    rows = np.arange(m)
    first = np.minimum(lo_i, hi_i)
    second = np.maximum(lo_i, hi_i)
    tt = np.column_stack([tb[rows, first], tb[rows, second]]).ravel()
    vv = np.column_stack([vb[rows, first], vb[rows, second]]).ravel()
    if m * k < n:
        tt, vv = np.concatenate([tt, t[m * k:]]), np.concatenate([vv, v[m * k:]])
    return tt, vv


def _line(ax: Any, t: np.ndarray, v: np.ndarray, **kw: Any) -> None:
    ax.plot(*_envelope(t, v), **kw)


def _steps(ax: Any, t: np.ndarray, v: np.ndarray, **kw: Any) -> None:
    """A piecewise-constant signal (the reference) drawn through its change points only."""
    if len(t) > 2:
        keep = np.ones(len(t), dtype=bool)
        keep[1:-1] = (np.diff(v[:-1]) != 0) | (np.diff(v[1:]) != 0)
        t, v = t[keep], v[keep]
    ax.plot(t, v, drawstyle="steps-post", **kw)


def _event_lines(ax: Any, flight: Flight) -> None:
    if flight.scenario_def is None:
        return
    for ev in flight.scenario_def.events:  # disturbance events: dotted at the start, dash-dotted where a load ends
        ax.axvline(ev.at_s, color="0.6", linestyle=":", linewidth=0.8)
        if isinstance(ev, LoadEvent) and ev.duration_s > 0:
            ax.axvline(ev.at_s + ev.duration_s, color="0.6", linestyle="-.", linewidth=0.6)


def _save(fig: Any, path: Path, figures: list[Path] | None = None) -> None:
    try:
        fig.savefig(path, dpi=100)
    except OSError as exc:
        raise ReportError(f"{path}: cannot write the figure: {exc.strerror or exc}") from exc
    if figures is not None:
        figures.append(path)


def _axis_label(ax: Any, text: str) -> None:
    ax.set_ylabel(text, fontsize=9)
    ax.grid(True, linewidth=0.3)
    ax.tick_params(labelsize=8)


def _run_title(flight: Flight, samples: FlightSamples, what: str) -> str:
    scen = flight.scenario_def.title if flight.scenario_def else flight.scenario
    cut = "" if flight.complete else ", cut short"
    return f"{what}: {scen}, {controller_info(flight.controller).title} ({SOURCE_TITLES[samples.source]}{cut})"


def plot_run(label: str, flight: Flight, out_dir: Path) -> list[Path]:
    """The run's figures (see FIGURES) from its best source; [] when it has no samples."""
    samples = flight.samples()
    if samples is None or "eta" not in samples.traces or len(samples.traces["eta"].t_s) == 0:
        return []
    tr = samples.traces
    figs: list[Path] = []
    deg = np.degrees
    units = ("Roll", "Pitch", "Yaw")

    fig, axes = _new_figure(3, 1, 9, 7, _run_title(flight, samples, "Attitude angles"))
    for ax_i, ax in enumerate(axes[:, 0]):
        if "ref" in tr:
            _steps(ax, tr["ref"].t_s, deg(tr["ref"].values[:, ax_i]), color="k", linewidth=0.9,
                    label="reference")
        if "eta_r1" in tr:
            _line(ax, tr["eta_r1"].t_s, deg(tr["eta_r1"].values[:, ax_i]), color="tab:orange", linewidth=0.8,
                    linestyle="--", label=r"$\eta_{r1}$ (TD)")
        _line(ax, tr["eta"].t_s, deg(tr["eta"].values[:, ax_i]), color="tab:blue", linewidth=0.8, label="measured")
        _event_lines(ax, flight)
        _axis_label(ax, f"{units[ax_i]} (deg)")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time since arming (s)", fontsize=9)
    _save(fig, out_dir / f"{label}-attitude.png", figs)

    if "sigma" in tr:
        fig, axes = _new_figure(3, 1, 9, 7, _run_title(flight, samples, "Angular velocities"))
        for ax_i, ax in enumerate(axes[:, 0]):
            if "sigma_r" in tr:
                _line(ax, tr["sigma_r"].t_s, deg(tr["sigma_r"].values[:, ax_i]), color="k", linewidth=0.8,
                        label=r"$\sigma_r$")
            _line(ax, tr["sigma"].t_s, deg(tr["sigma"].values[:, ax_i]), color="tab:blue", linewidth=0.7,
                    label=r"measured $\sigma$")
            _event_lines(ax, flight)
            _axis_label(ax, f"{('p', 'q', 'r')[ax_i]} (deg/s)")
        axes[0, 0].legend(fontsize=8, loc="upper right")
        axes[-1, 0].set_xlabel("time since arming (s)", fontsize=9)
        _save(fig, out_dir / f"{label}-rates.png", figs)

    if "u_D" in tr:
        fig, axes = _new_figure(3, 1, 9, 7, _run_title(flight, samples, "Control inputs u_D"))
        for ax_i, ax in enumerate(axes[:, 0]):
            _line(ax, tr["u_D"].t_s, tr["u_D"].values[:, ax_i], color="tab:blue", linewidth=0.7)
            _event_lines(ax, flight)
            _axis_label(ax, f"$u_{{D,{units[ax_i].lower()}}}$ (rad/s$^2$)")
        axes[-1, 0].set_xlabel("time since arming (s)", fontsize=9)
        _save(fig, out_dir / f"{label}-control.png", figs)

    cols = [(k, title, unit) for k, title, unit in (
        ("f_c", r"disturbance compensation $f_c$", "rad/s$^2$"),
        ("fv_hat", r"virtual disturbance estimate $\hat f_v$", "rad/s$^2$"),
        ("gain", "variable switching gain $a$", "rad/s$^2$"),
        ("dist", "true disturbance torque", "N m"),
    ) if k in tr]
    if cols:
        fig, axes = _new_figure(3, len(cols), 4.0 * len(cols), 7.5,
                                _run_title(flight, samples, "Disturbance compensation, estimates, gains"), top_in=0.7)
        for c, (key, title, unit) in enumerate(cols):
            axes[0, c].set_title(title, fontsize=9)
            for ax_i in range(3):
                ax = axes[ax_i, c]
                _line(ax, tr[key].t_s, tr[key].values[:, ax_i],
                      color=("tab:green", "tab:red", "tab:purple", "k")[c % 4], linewidth=0.7)
                _event_lines(ax, flight)
                _axis_label(ax, f"{units[ax_i]} ({unit})")
            axes[-1, c].set_xlabel("time since arming (s)", fontsize=9)
        _save(fig, out_dir / f"{label}-disturbance.png", figs)

    if "omega" in tr:
        fig, axes = _new_figure(1, 1, 9, 3.5, _run_title(flight, samples, "Rotor speeds"))
        ax = axes[0, 0]
        for k in range(tr["omega"].values.shape[1]):
            _line(ax, tr["omega"].t_s, tr["omega"].values[:, k], linewidth=0.7, label=f"rotor {k + 1}")
        _event_lines(ax, flight)
        _axis_label(ax, "rotor speed (rad/s)")
        ax.legend(fontsize=8, loc="upper right", ncols=4)
        ax.set_xlabel("time since arming (s)", fontsize=9)
        _save(fig, out_dir / f"{label}-rotors.png", figs)
    return figs


def plot_comparison(scenario_name: str, title: str, runs: list[tuple[str, Flight]], colors: dict[str, str],
                    out_dir: Path) -> Path:
    """Attitude of every run of one scenario on one figure, each run in its own colour."""
    fig, axes = _new_figure(3, 1, 9, 7, f"Attitude angles, runs compared: {title}")
    ref_drawn = False
    for name, flight in runs:
        samples = flight.samples()
        if samples is None or "eta" not in samples.traces:
            continue
        tr = samples.traces
        cut = "" if flight.complete else ", cut short"
        for ax_i, ax in enumerate(axes[:, 0]):
            if not ref_drawn and "ref" in tr:
                _steps(ax, tr["ref"].t_s, np.degrees(tr["ref"].values[:, ax_i]), color="k", linewidth=0.9,
                       label="reference")
            _line(ax, tr["eta"].t_s, np.degrees(tr["eta"].values[:, ax_i]), linewidth=0.8, color=colors.get(name),
                  label=f"{name} ({SOURCE_TITLES[samples.source]}{cut})")
        ref_drawn = ref_drawn or "ref" in tr
    for ax_i, ax in enumerate(axes[:, 0]):
        _event_lines(ax, runs[0][1])
        _axis_label(ax, f"{('Roll', 'Pitch', 'Yaw')[ax_i]} (deg)")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time since arming (s)", fontsize=9)
    path = out_dir / f"compare-{slug(Path(scenario_name).stem)}-attitude.png"
    _save(fig, path)
    return path


def slug(text: str) -> str:
    """A file-name-safe form of a run or scenario name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-.") or "run"
