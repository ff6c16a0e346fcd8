"""The tracking-error table of a flight, computed from its recording alone.

For every flight in a GCS recording (a `scenario_start` event on /gcs/events, whose
data give the vehicle's time_boot_ms at arming and the flight's length in ticks), the
measured attitude (/mavlink/rx/ATTITUDE, one sample per 66 ms, stamped with vehicle
time) is compared with the scenario's reference at the sample's vehicle time since
arming. The reference is taken as the vehicle held it: sampled on the 5 ms setpoint
grid and passed through the link's float32 quaternion (protocol.mapping.
setpoint_roundtrip), so a lockstep flight's errors equal the offline runner's at the
same ticks.

The scenario comes from the caller, or else from the recording's metadata
(`scenario_toml`, the file's text; or `scenario_arg`, a shipped name or a path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.logread import iter_messages, read_metadata
from protocol.logschema import EVENTS_TOPIC, mavlink_topic
from protocol.mapping import setpoint_roundtrip
from protocol.metrics import AXIS_NAMES, ErrorStats, error_stats
from protocol.scenario import Scenario, ScenarioError, load_scenario, parse_scenario, tick_time_s, TICK_NS

ATTITUDE_TOPIC = mavlink_topic("rx", "ATTITUDE")
STEP_MS = 5


class RecordingError(ValueError):
    """The recording holds no usable flight (no scenario_start event, no ATTITUDE samples...)."""


@dataclass(frozen=True, slots=True)
class FlightErrors:
    """One flight of a recording: its samples and its error figures (degrees)."""

    scenario: str
    controller: str | None
    arm_time_boot_ms: int
    n_ticks: int
    lockstep: bool
    completed: bool
    tick: np.ndarray  #: sample times, ms since arming (int)
    eta_rad: np.ndarray  #: (N, 3) measured roll, pitch, yaw
    eta_ref_rad: np.ndarray  #: (N, 3) the reference the vehicle held
    stats: ErrorStats

    @property
    def t_s(self) -> np.ndarray:
        return self.tick * 1e-3


def held_reference_rad(scenario: Scenario, ticks: np.ndarray) -> np.ndarray:
    """(N, 3) reference the vehicle held at each tick (ms since arming): sampled every 5 ms
    and passed through the link's float32 quaternion, computed as sitl.offline does."""
    cache: dict[int, np.ndarray] = {}
    out = np.empty((len(ticks), 3))
    for i, tick in enumerate(ticks):
        held = (int(tick) // STEP_MS) * STEP_MS
        ref = cache.get(held)
        if ref is None:
            ref = cache[held] = setpoint_roundtrip(np.array(scenario.reference_rad(tick_time_s(held))))
        out[i] = ref
    return out


def scenario_from_metadata(meta: dict[str, str]) -> Scenario:
    """The flown scenario as the recording's metadata describe it; RecordingError if they cannot."""
    text = meta.get("scenario_toml")
    arg = meta.get("scenario_arg") or meta.get("scenario")
    if text:
        base = Path(arg).parent if arg and arg.endswith(".toml") else None
        try:
            return parse_scenario(text, source=arg or "<recording>", base_dir=base)
        except ScenarioError as exc:
            raise RecordingError(f"the recording's scenario does not parse: {exc}") from None
    if arg:
        try:
            return load_scenario(arg)
        except ScenarioError as exc:
            raise RecordingError(f"the recording's scenario {arg!r}: {exc}") from None
    raise RecordingError("the recording names no scenario (metadata scenario_toml / scenario_arg)")


def flight_errors(path: str | Path, scenario: Scenario | None = None) -> list[FlightErrors]:
    """Every flight in the recording at `path`, in order (RecordingError if none)."""
    starts: list[tuple[int, dict]] = []
    ends: list[tuple[int, dict]] = []
    samples: list[tuple[int, int, float, float, float]] = []
    for topic, log_ns, _pub, payload in iter_messages(path, [EVENTS_TOPIC, ATTITUDE_TOPIC]):
        if topic == EVENTS_TOPIC:
            kind = payload.get("kind")
            if kind == "scenario_start":
                starts.append((log_ns, payload.get("data") or {}))
            elif kind == "scenario_end":
                ends.append((log_ns, payload.get("data") or {}))
        else:
            samples.append((log_ns, int(payload["time_boot_ms"]), float(payload["roll"]), float(payload["pitch"]),
                            float(payload["yaw"])))
    if not starts:
        raise RecordingError(f"{path}: no flight (no scenario_start event on {EVENTS_TOPIC})")
    if scenario is None:
        scenario = scenario_from_metadata(read_metadata(path))
    log_t = np.array([s[0] for s in samples], dtype=np.int64)
    vt = np.array([s[1] for s in samples], dtype=np.int64)
    eta = np.array([s[2:] for s in samples], dtype=float).reshape(-1, 3)
    flights = []
    for k, (start_ns, data) in enumerate(starts):
        arm = data.get("arm_time_boot_ms")
        if arm is None:
            raise RecordingError(f"{path}: scenario_start event without arm_time_boot_ms")
        n_ticks = int(data.get("n_ticks") or round(scenario.duration_s * 1e3))
        next_start = starts[k + 1][0] if k + 1 < len(starts) else None
        end = next((d for t, d in ends if t >= start_ns and (next_start is None or t < next_start)), None)
        window = log_t >= start_ns - 1_000_000_000  # a sample may be logged just before the event
        if next_start is not None:
            window &= log_t < next_start
        tick = vt - int(arm)
        sel = window & (tick >= 0) & (tick < n_ticks)
        order = np.argsort(tick[sel], kind="stable")
        ticks = tick[sel][order]
        # a frame received twice (never on a healthy link) counts once
        ticks, first = np.unique(ticks, return_index=True)
        e = eta[sel][order][first]
        ref = held_reference_rad(scenario, ticks)
        flights.append(FlightErrors(
            scenario=str(data.get("scenario", scenario.name)), controller=data.get("controller"),
            arm_time_boot_ms=int(arm), n_ticks=n_ticks, lockstep=bool(data.get("lockstep", False)),
            completed=bool(end and end.get("ok")), tick=ticks, eta_rad=e, eta_ref_rad=ref,
            stats=error_stats(e, ref)))
    return flights


def last_flight_errors(path: str | Path, scenario: Scenario | None = None) -> FlightErrors:
    """The last flight of the recording (RecordingError if it has none or no samples)."""
    fl = flight_errors(path, scenario)[-1]
    if fl.stats.samples == 0:
        raise RecordingError(f"{path}: the flight has no ATTITUDE samples")
    return fl


def format_error_table(fl: FlightErrors, title: str = "") -> str:
    """Max |error| and RMS per axis, degrees."""
    lines = [title] if title else []
    lines.append(f"{'Axis':<8}{'max |e| (deg)':>15}{'RMS (deg)':>12}")
    for ax, name in enumerate(AXIS_NAMES):
        mx, rms = fl.stats.max_deg[ax], fl.stats.rms_deg[ax]
        lines.append(f"{name:<8}{_f(mx):>15}{_f(rms):>12}")
    lines.append(f"({fl.stats.samples} ATTITUDE samples at 66 ms over {fl.n_ticks / 1000:g} s since arming"
                 f"{'' if fl.completed else '; the flight did not complete'})")
    return "\n".join(lines)


def _f(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:.3f}"
