"""Which onboard-log flight is which recording's flight: by the vehicle's identity and time.

A recording's flight and an onboard flight are the same flight when
- the vehicle's identity agrees (sysid/compid: the recording's VehicleFound event, the
  onboard log's metadata, else the SITL's fixed identity), and
- their windows on the vehicle clock overlap by at least MIN_OVERLAP of the shorter one
  (both clocks are the vehicle's: ATTITUDE's time_boot_ms and the onboard tick times), and
- where the telemetry's ATTITUDE times fall on onboard ticks, the attitudes agree to
  PAIR_TOLERANCE_RAD (float32 rounding, ~1e-7 rad; another SITL process's flight at the
  same vehicle times differs by the sensor noise, 5e-4 rad, at least).
Among several candidates the largest overlap wins; an onboard flight serves one
recording flight at most. File order, file names and the wall clock play no part.

The onboard samples count from the onboard log's own arming tick (exact; in real time the
recording's arming time is estimated from TIMESYNC) and are cut at the recording
flight's window length.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from gcs.flights import Flight

PAIR_TOLERANCE_RAD = 1e-5
MIN_OVERLAP = 0.5


def _same_vehicle(a: Flight, b: Flight) -> bool:
    if a.sysid is not None and b.sysid is not None and a.sysid != b.sysid:
        return False
    return not (a.compid is not None and b.compid is not None and a.compid != b.compid)


def overlap_share(a: Flight, b: Flight) -> float:
    """Overlap of the two windows on the vehicle clock, a share of the shorter window."""
    lo, hi = max(a.arm_ns, b.arm_ns), min(a.end_ns, b.end_ns)
    shorter = min(a.end_ns - a.arm_ns, b.end_ns - b.arm_ns)
    if shorter <= 0:
        return 0.0
    return max(0, hi - lo) / shorter


def attitude_mismatch_rad(recorded: Flight, onboard: Flight) -> float | None:
    """Median |ATTITUDE - onboard eta| at the telemetry times found among the onboard ticks
    (None when fewer than half are there: nothing to compare)."""
    tel, onb = recorded.telemetry, onboard.onboard
    if tel is None or onb is None or not tel.samples or not onb.samples:
        return None
    tv = recorded.arm_ns + np.rint(tel.t_s * 1e9).astype(np.int64)
    ov = onboard.arm_ns + np.rint(onb.t_s * 1e9).astype(np.int64)
    k = np.clip(np.searchsorted(ov, tv), 0, len(ov) - 1)
    hit = ov[k] == tv
    if hit.sum() < 0.5 * len(tv):
        return None
    diff = np.abs(onb.eta_rad[k[hit]] - tel.eta_rad[hit]).max(axis=1)
    diff = diff[np.isfinite(diff)]
    return float(np.median(diff)) if len(diff) else None


def attach_onboard(recorded: Flight, onboard: Flight) -> Flight:
    """The recording's flight with the onboard flight's samples (see the module docstring)."""
    assert onboard.onboard is not None
    notes = list(recorded.notes)
    d_ns = onboard.arm_ns - recorded.arm_ns
    if d_ns:
        notes.append(f"1 kHz onboard log: armed at vehicle time {onboard.arm_ns / 1e9:.3f} s, {d_ns / 1e6:+.0f} ms "
                     "from the recording's arming time; its samples count from there")
    controller = recorded.controller
    if onboard.controller != "unknown" and onboard.controller != recorded.controller:
        notes.append(f"the onboard log says {onboard.controller.upper()} (ctrl), the recording "
                     f"{recorded.controller.upper()}; the onboard log wins")
        controller = onboard.controller
    notes += [n for n in onboard.notes if n.startswith("1 kHz")]
    return dataclasses.replace(recorded, controller=controller, onboard=onboard.onboard.until(recorded.armed_s),
                               notes=tuple(notes))


def pair_flights(recorded: list[Flight], onboard: list[Flight]) -> tuple[list[Flight], list[Flight]]:
    """(the recordings' flights, with their onboard samples where found; the onboard flights left alone)."""
    used: set[int] = set()
    out = []
    for r in recorded:
        best, best_share = None, 0.0
        for j, o in enumerate(onboard):
            if j in used or not _same_vehicle(r, o):
                continue
            share = overlap_share(r, o)
            if share < MIN_OVERLAP:
                continue
            mis = attitude_mismatch_rad(r, o)
            if mis is not None and not (mis <= PAIR_TOLERANCE_RAD or math.isclose(mis, PAIR_TOLERANCE_RAD)):
                continue
            if share > best_share:
                best, best_share = j, share
        if best is None:
            out.append(r)
        else:
            used.add(best)
            out.append(attach_onboard(r, onboard[best]))
    return out, [o for j, o in enumerate(onboard) if j not in used]
