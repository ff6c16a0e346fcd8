"""Flights from an onboard log (`sitl-*.mcap`): the SITL's 1 kHz `/fc/control` and `/fc/truth`.

A flight is a stretch of armed ticks: ticks where the controller has an output (u_D,
u_I, sigma_r or eta_r1 not all zero; a disarmed vehicle logs zeros), ended by
DISARMED_GAP_TICKS ticks without one or a gap in the ticks' times. Per tick: the
attitude the controller saw (`eta`), the raw setpoint it held (`eta_ref`, exactly what
it used), u_D, the true attitude (`/fc/truth` eta, same tick) and whether a rotor was at
a limit: a `saturated` field of `/fc/truth` where the log has one, else omega_rad_s
within SATURATION_TOL of SIM_OMEGA_MIN / SIM_OMEGA_MAX (the log's parameters, else the
defaults). The controller is the one `ctrl` names on most of the stretch; the scenario
comes from the log's metadata (or, paired, from the recording: gcs.report.pairing).

A decimated log (`--log-rate`: its metadata's ``log_rate_hz`` below 1000, one tick kept in
1000 / rate) gives its flights from the ticks it kept: the gap that ends a flight is
DISARMED_GAP_TICKS ms of its own ticks (at least one), the tracking errors and effort come
from those ticks, and the metrics that need every tick (chatter: u_D[k] - u_D[k-1] over
consecutive 1 ms ticks; the saturation share) are omitted; each such flight has a note naming
the rate (docs/architecture.md, "The logs").
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gcs.flights import SOURCE_ONBOARD, Flight, FlightSamples, Trace
from gcs.logread import LogReader, channel_counts, open_log, read_columns
from gcs.report.controllers import controller_name_of
from protocol.link import VEHICLE_COMPID, VEHICLE_SYSID
from protocol.logschema import LOG_RATE_KEY, ONBOARD_TICK_HZ, TOPIC_CONTROL, TOPIC_TRUTH
from protocol.params import PRESET_NAMES
from protocol.params import default as param_default
from protocol.scenario import Scenario, ScenarioError, load_scenario

CONTROL_FIELDS = ("ctrl", "eta", "sigma", "eta_ref", "eta_r1", "sigma_r", "u_I", "u_D", "f_c", "fv_hat", "gain")
TRUTH_FIELDS = ("eta", "dist_torque_Nm", "omega_rad_s")
#: this many ticks in a row without a controller output end a flight
DISARMED_GAP_TICKS = 10
#: a rotor within this share of the speed range of a limit counts as at the limit
SATURATION_TOL = 1e-3
_MS = 1_000_000


def _schema_has(log: LogReader, topic: str, name: str) -> bool:
    ch = log.channels.get(topic)
    if ch is None or log.summary is None or ch.schema_id not in log.summary.schemas:
        return False
    try:
        schema = json.loads(log.summary.schemas[ch.schema_id].data)
    except ValueError:
        return False
    return isinstance(schema, dict) and name in (schema.get("properties") or {})


def _params(md: dict[str, str]) -> dict[str, float]:
    try:
        v = json.loads(md.get("params") or "{}")
    except ValueError:
        return {}
    if not isinstance(v, dict):
        return {}
    return {str(k): float(x) for k, x in v.items() if isinstance(x, (int, float)) and not isinstance(x, bool)}


def _int_md(md: dict[str, str], key: str) -> int | None:
    try:
        return int(md[key])
    except (KeyError, ValueError):
        return None


def log_rate_of(md: dict[str, str]) -> int:
    """The ticks per second an onboard log kept (its metadata's log_rate_hz; absent or not a
    divisor of the tick rate: every tick)."""
    rate = _int_md(md, LOG_RATE_KEY)
    return rate if rate is not None and 0 < rate <= ONBOARD_TICK_HZ and ONBOARD_TICK_HZ % rate == 0 \
        else ONBOARD_TICK_HZ


def read_onboard_data(path: Path, *, truth: bool = True) -> tuple[dict[str, str], dict[str, dict[str, np.ndarray]]]:
    """(the log's metadata, {topic: columns}) of an onboard log; truth=False leaves /fc/truth unread."""
    with open_log(path) as log:
        counts = channel_counts(log)
        wanted: dict[str, tuple[str, ...]] = {TOPIC_CONTROL: CONTROL_FIELDS}
        if truth and counts.get(TOPIC_TRUTH):
            wanted[TOPIC_TRUTH] = TRUTH_FIELDS + (("saturated",) if _schema_has(log, TOPIC_TRUTH, "saturated") else ())
        return log.metadata, read_columns(log, wanted)


def armed_stretches(v_ns: np.ndarray, active: np.ndarray, gap_ticks: int = DISARMED_GAP_TICKS,
                    tick_ns: int = _MS) -> list[tuple[int, int]]:
    """[start, stop) index ranges of armed ticks (see the module docstring); v_ns sorted;
    tick_ns: the time from one logged tick to the next (a decimated log's is longer)."""
    idx = np.nonzero(active)[0]
    if not len(idx):
        return []
    breaks = np.nonzero((np.diff(idx) > gap_ticks) | (np.diff(v_ns[idx]) > gap_ticks * tick_ns))[0]
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    stops = np.concatenate([idx[breaks] + 1, [idx[-1] + 1]])
    return [(int(a), int(b)) for a, b in zip(starts, stops)]


def _at_ticks(values: np.ndarray, order: np.ndarray, k: np.ndarray, hit: np.ndarray) -> np.ndarray:
    """/fc/truth values (in `order`) at the control ticks: index k, NaN where no record matched."""
    arr: np.ndarray = np.asarray(values, dtype=float)[order][k]
    arr[~hit] = np.nan
    return arr


def read_onboard_flights(path: Path, *, truth: bool = True) -> list[Flight]:
    """See gcs.report.onboard.flights_from_onboard."""
    md, cols = read_onboard_data(path, truth=truth)
    c = cols[TOPIC_CONTROL]
    v = np.asarray(c["log_time_ns"], dtype=np.int64)
    if not len(v):
        return []
    order = np.argsort(v, kind="stable")
    if (np.diff(order) != 1).any():
        c = {k: np.asarray(a)[order] for k, a in c.items()}
        v = v[order]
    active = np.zeros(len(v), dtype=bool)
    for out_name in ("u_D", "u_I", "sigma_r", "eta_r1"):
        active |= np.nan_to_num(np.abs(np.asarray(c[out_name], dtype=float))).sum(axis=1) > 0
    truth_cols = cols.get(TOPIC_TRUTH)
    params = _params(md)
    lo = params.get("SIM_OMEGA_MIN", float(param_default("SIM_OMEGA_MIN")))
    hi = params.get("SIM_OMEGA_MAX", float(param_default("SIM_OMEGA_MAX")))
    tol = SATURATION_TOL * (hi - lo)
    scen_name = md.get("scenario") or ""
    scen: Scenario | None = None
    if scen_name:
        try:
            scen = load_scenario(md.get("scenario_arg") or scen_name)
        except (ScenarioError, OSError):
            scen = None
    preset_i = params.get("CTRL_PRESET")
    preset = PRESET_NAMES[int(preset_i)] if preset_i is not None and 0 <= int(preset_i) < len(PRESET_NAMES) else ""
    seed = int(params["SIM_SEED"]) if "SIM_SEED" in params else None
    rate_hz = log_rate_of(md)
    every = ONBOARD_TICK_HZ // rate_hz  #: 1 ms ticks from one logged tick to the next
    flights = []
    for i, (a, b) in enumerate(armed_stretches(v, active, max(1, DISARMED_GAP_TICKS // every), every * _MS)):
        arm_ns, end_ns = int(v[a]), int(v[b - 1]) + every * _MS
        notes: list[str] = []
        if every > 1:
            notes.append(f"onboard log at {rate_hz} Hz (--log-rate: one tick in {every}): errors and effort from "
                         "those ticks; chatter and saturation, which need every tick, omitted")
        if scen is not None:
            end_ns = min(end_ns, arm_ns + int(round(scen.duration_s * 1e9)))
        sel = (v >= arm_ns) & (v < end_ns)
        ctrl = np.asarray(c["ctrl"])[sel]
        controller = "unknown"
        if ctrl.dtype.kind in "iu" and len(ctrl):
            most = int(np.bincount(ctrl.astype(np.int64)).argmax())
            controller = controller_name_of(most) or "unknown"
        elif md.get("controller"):
            controller = md["controller"]
        t = (v[sel] - arm_ns) / 1e9
        eta_true = sat = dist = omega = None
        if truth_cols is not None and len(truth_cols["log_time_ns"]):
            tv = np.asarray(truth_cols["log_time_ns"], dtype=np.int64)
            torder = np.argsort(tv, kind="stable")
            tv = tv[torder]
            k = np.clip(np.searchsorted(tv, v[sel]), 0, len(tv) - 1)
            hit = tv[k] == v[sel]
            if (~hit).any():
                notes.append(f"{rate_hz} Hz onboard log: {int((~hit).sum())} tick(s) without a {TOPIC_TRUTH} "
                             "record")

            eta_true = _at_ticks(truth_cols["eta"], torder, k, hit)
            omega = _at_ticks(truth_cols["omega_rad_s"], torder, k, hit)
            dist = _at_ticks(truth_cols["dist_torque_Nm"], torder, k, hit)
            if "saturated" in truth_cols:
                sat = np.nan_to_num(_at_ticks(truth_cols["saturated"], torder, k, hit)) != 0
            else:
                sat = ((omega <= lo + tol) | (omega >= hi - tol)).any(axis=1)
        traces = {key: Trace(t, np.asarray(c[f], dtype=float)[sel]) for key, f in (
            ("eta", "eta"), ("sigma", "sigma"), ("ref", "eta_ref"), ("eta_r1", "eta_r1"), ("sigma_r", "sigma_r"),
            ("u_D", "u_D"), ("f_c", "f_c"), ("fv_hat", "fv_hat"), ("gain", "gain"))}
        if dist is not None and omega is not None:
            traces["dist"] = Trace(t, dist)
            traces["omega"] = Trace(t, omega)
        samples = FlightSamples(SOURCE_ONBOARD, path, t, traces["eta"].values, traces["ref"].values,
                                eta_true_rad=eta_true, u_D_rad_s2=traces["u_D"].values, saturated=sat,
                                per_tick=every == 1, traces=traces)
        if scen is not None:
            complete = (end_ns - arm_ns) >= int(round(scen.duration_s * 1e9)) - _MS
        else:
            complete = False
            notes.append("onboard log alone: its scenario is not known here, so whether the flight ran to its end "
                         "is not known")
        flights.append(Flight(
            path=path, index=i, scenario=scen.name if scen is not None else (scen_name or "unknown"),
            controller=controller, preset=preset, seed=seed, arm_ns=arm_ns, end_ns=end_ns, complete=complete,
            armed_from="onboard log: first tick with a controller output", scenario_def=scen,
            lockstep=(md.get("mode") == "lockstep") if md.get("mode") else None,
            sysid=_int_md(md, "sysid") or VEHICLE_SYSID, compid=_int_md(md, "compid") or VEHICLE_COMPID,
            onboard=samples, notes=tuple(notes)))
    return flights


def flights_from_onboard(path: str | Path, *, truth: bool = True) -> list[Flight]:
    """Every armed stretch of an onboard log (`sitl-*.mcap`) as a Flight of source "onboard".
    truth=False: /fc/truth is not read (a quarter of the time), so the flights carry the
    controller's side only: the metrics of the true attitude, saturation, the rotors and the true
    disturbance are left out, the others are the same."""
    return read_onboard_flights(Path(path), truth=truth)
