"""Tracking-error figures shared by the offline runner, the ground station and the report. Pure."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.mapping import wrap_pi_array

AXIS_NAMES = ("roll", "pitch", "yaw")


@dataclass(frozen=True, slots=True)
class ErrorStats:
    """Per axis (roll, pitch, yaw): max |error| and RMS error in degrees over the window."""

    max_deg: tuple[float, float, float]
    rms_deg: tuple[float, float, float]
    samples: int


def tracking_errors_rad(eta_rad: np.ndarray, eta_ref_rad: np.ndarray) -> np.ndarray:
    """eta - eta_ref per sample (N x 3), the yaw column wrapped to (-pi, pi]."""
    e = np.asarray(eta_rad, dtype=float) - np.asarray(eta_ref_rad, dtype=float)
    e[:, 2] = wrap_pi_array(e[:, 2])
    return e


def error_stats(eta_rad: np.ndarray, eta_ref_rad: np.ndarray) -> ErrorStats:
    """Max |error| and RMS error per axis, in degrees."""
    e = np.degrees(tracking_errors_rad(eta_rad, eta_ref_rad))
    if e.shape[0] == 0:
        nan3 = (math.nan, math.nan, math.nan)
        return ErrorStats(nan3, nan3, 0)
    mx = np.max(np.abs(e), axis=0)
    rms = np.sqrt(np.mean(e * e, axis=0))
    return ErrorStats(tuple(float(x) for x in mx), tuple(float(x) for x in rms), int(e.shape[0]))


def settling_times_s(t_s: np.ndarray, eta_rad: np.ndarray, eta_ref_rad: np.ndarray, band_deg: float = 1.0,
                     min_step_deg: float = 1.0) -> list[tuple[int, float, float]]:
    """For every step of the reference: (axis, step time s, settling time s).

    The settling time is how long after the step the error on that axis enters
    band_deg and stays there until the next step on any axis (the other axes' steps
    disturb it through the coupling); inf if it never does.
    """
    t = np.asarray(t_s, dtype=float)
    e = np.degrees(np.abs(tracking_errors_rad(eta_rad, eta_ref_rad)))
    ref = np.degrees(np.asarray(eta_ref_rad, dtype=float))
    jumps_by_axis = [np.nonzero(np.abs(np.diff(ref[:, ax])) >= min_step_deg)[0] + 1 for ax in range(3)]
    all_jumps = np.unique(np.concatenate(jumps_by_axis + [np.array([len(t)])]))
    out: list[tuple[int, float, float]] = []
    for ax in range(3):
        for start in jumps_by_axis[ax]:
            end = int(all_jumps[np.searchsorted(all_jumps, start, side="right")])
            outside = np.nonzero(e[start:end, ax] > band_deg)[0]
            if len(outside) == 0:
                settle = 0.0
            elif outside[-1] + start + 1 >= end:
                settle = math.inf
            else:
                settle = float(t[start + outside[-1] + 1] - t[start])
            out.append((ax, float(t[start]), settle))
    return sorted(out, key=lambda x: x[1])


def format_table(columns: dict[str, ErrorStats], paper: dict[str, tuple[float, float, float]] | None = None,
                 title: str = "", rms: bool = False) -> str:
    """The paper's Table 1/2 layout: one column per controller, rows roll/pitch/yaw, max |error| deg.

    With `paper`, each cell shows our figure and the paper's in parentheses.
    """
    names = list(columns)
    head = f"{'Angles (deg)':<14}" + "".join(f"{n.upper():>18}" for n in names)
    lines = [title] if title else []
    lines.append(head)
    for ax, axis in enumerate(AXIS_NAMES):
        cells = []
        for n in names:
            st = columns[n]
            v = st.rms_deg[ax] if rms else st.max_deg[ax]
            p = paper.get(n) if paper else None
            cells.append(f"{v:8.2f} ({p[ax]:6.2f})" if p else f"{v:8.2f}{'':9}")
        lines.append(f"{axis.capitalize():<14}" + "".join(f"{c:>18}" for c in cells))
    if paper:
        lines.append("(in parentheses: the paper's figure)")
    return "\n".join(lines)
