"""Scripted flights for tests and notebooks: a vehicle in a `with` block (docs/scripting.md).

    from gcs import script

    with script.vehicle(controller="rdcdrc", preset="paper", seed=1) as v:   # embedded lockstep SITL
        v.set_param("TD_H", 0.01)                  # ParamRefusedError names the vehicle's reason
        flight = v.fly("paper-2")                  # a whole flight: arm, play, disarm
        flight.metrics.get("max_abs_error_deg")    # protocol.results.FlightMetrics (1 kHz onboard)
        v.arm()
        v.fly_setpoints(lambda t_s: (0.1 if t_s > 0.2 else 0.0, 0.0, 0.0), duration_s=1.0)
        v.load(mass_kg=0.1, y_m=0.1, duration_s=0.5)   # a weight: +y_m is a positive roll torque
        v.hold(0.5)
        tel = v.telemetry()                        # gcs.flights.FlightSamples, t_s since arming
        manual = v.disarm()                        # ScriptedFlight of the manual flight

Everything goes through the ground station's own engine (gcs.engine.session.GcsSession: the link,
the setpoint streamer, the recorder, the scenario player) and the one SITL launcher
(gcs.embedded.EmbeddedSitl); nothing of `sitl` is imported. Leaving the block disarms,
stops the stream, closes the link and stops the SITL child, also on an exception. What a
script streams is gcs.engine.setpoints' ReferenceSource; `scenario_toml` (a Scenario as its
file) is protocol.scenario_text's, re-exported here.

Flights. A flight is arming to disarming. Each has its own GCS recording in `log_dir`
(`gcs-<UTC time>.mcap`) and, with an embedded SITL, its stretch of the SITL's 1 kHz
onboard log (`sitl-*.mcap`, same folder). When a flight ends its recording is read by
gcs.flights (`flights_from_recording`), paired with its onboard stretch (gcs.report.pairing)
and its metrics computed by protocol.results.flight_metrics: the same numbers `gcs fly
--json` (source "telemetry") and `gcs report --json` (source "onboard") give for the same
flight. In lockstep the onboard source is exact: `fly("paper-2")` gives the max errors of
`sitl sim --scenario paper-2 --json`.

Time. In lockstep the vehicle clock moves only while the script streams: `arm()`
(100 ms of pre-arm setpoints), `fly()`, `fly_setpoints()`, `hold()`; between calls it
stands still, so parameters, weights and gusts apply exactly at the current tick. In
real time the vehicle runs on; between calls the last reference is held (streamed), so
the setpoint failsafe never fires.

Telemetry and onboard arrays. `telemetry()` is the current flight's ATTITUDE (66 ms)
against the reference in force at each sample, as received so far (after the flight:
its recording's telemetry). `onboard()` is the 1 kHz `/fc/control` and `/fc/truth` of
the current or last flight; the SITL writes its log in whole seconds of vehicle time, so
during a flight it ends at the last whole second written, and is whole after `disarm()`.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import logging
import math
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.embedded import EmbeddedSitl, EmbeddedSitlError
from gcs.engine.player import FlightInfo, FlightState
from gcs.engine.scenario_files import open_scenario
from gcs.engine.session import GcsSession, SessionConfig
from gcs.engine.setpoints import STEP_MS, ReferenceFn, ReferenceSource, Vec3, as_reference
from gcs.events import Armed, Disarmed
from gcs.flights import (
    SOURCE_ONBOARD,
    SOURCE_TELEMETRY,
    Flight,
    FlightSamples,
    flight_result,
)
from gcs.report.onboard import flights_from_onboard
from gcs.report.recording import flights_from_recording
from protocol.params import PRESET_NAMES, controller_index, preset_index
from protocol.results import FlightMetrics, FlightSeries, RunResult, flight_metrics
from protocol.scenario import ClearEvent, GustEvent, LoadEvent, ResetEvent, Scenario
from protocol.scenario_text import scenario_toml

__all__ = ["CommandRefusedError", "FlightFailedError", "ParamRefusedError", "ScriptError", "ScriptedFlight",
           "ScriptedVehicle", "VehicleStartError", "scenario_toml", "vehicle"]

log = logging.getLogger(__name__)

#: pre-arm streaming before an arm() (the scenario player streams as long)
PREARM_MS = 100
#: how long a PARAM_SET or a command may take to be answered, s
ANSWER_TIMEOUT_S = 10.0
#: how long the onboard log may take to hold a finished flight's end (real time), s
ONBOARD_WAIT_S = 5.0
_MS = 1_000_000


# --- errors -----------------------------------------------------------------------------------


class ScriptError(RuntimeError):
    """The script asked for something the vehicle or the block cannot do now."""


class VehicleStartError(ScriptError):
    """No vehicle: the SITL child did not start, or no HEARTBEAT came."""


class ParamRefusedError(ScriptError):
    """The vehicle refused a PARAM_SET: `name`, `requested`, `value` (unchanged), `reason`
    (the vehicle's own words, from `PARAM_SET refused: <NAME>: <reason>`)."""

    def __init__(self, name: str, requested: float, value: float | None, reason: str) -> None:
        self.name = name
        self.requested = requested
        self.value = value
        self.reason = reason
        shown = "unknown" if value is None else f"{value:g}"
        super().__init__(f"PARAM_SET {name} = {requested:g} refused (value stays {shown}): {reason}")


class CommandRefusedError(ScriptError):
    """The vehicle refused (or did not acknowledge) a command: arming, a weight, a gust..."""

    def __init__(self, what: str, detail: str) -> None:
        self.what = what
        self.detail = detail
        super().__init__(f"{what}: {detail}")


class FlightFailedError(ScriptError):
    """A scenario flight did not run to its end; `flight` is what was flown (or None)."""

    def __init__(self, text: str, flight: ScriptedFlight | None = None) -> None:
        self.flight = flight
        super().__init__(text)


# --- results ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScriptedFlight:
    """One flight (arming to disarming) and its results.

    flight: gcs.flights.Flight (what flew, its samples per source); recording: its GCS
    recording; onboard_log: the SITL's onboard log it was paired with (None: not paired);
    results: source ("onboard", "telemetry") -> protocol.results.RunResult. `source` is the
    best one there is (onboard, else telemetry); `result`, `metrics` and the arrays are its.
    """

    flight: Flight
    recording: Path
    onboard_log: Path | None
    results: Mapping[str, RunResult] = field(default_factory=dict)

    @property
    def source(self) -> str:
        best = self.flight.best_source
        if best is None:
            raise ScriptError(f"{self.recording}: the flight has no samples (no telemetry, no onboard log)")
        return best

    @property
    def result(self) -> RunResult:
        """The RunResult of the best source (what `--json` prints for it)."""
        return self.results[self.source]

    @property
    def metrics(self) -> FlightMetrics:
        return self.result.metrics

    @property
    def complete(self) -> bool:
        return self.flight.complete

    def samples(self, source: str | None = None) -> FlightSamples:
        """The samples of `source` ("onboard", "telemetry"; None: the best)."""
        s = self.flight.samples(source or self.source)
        if s is None:
            raise ScriptError(f"the flight has no {source} samples; it has: {', '.join(self.flight.sources) or 'none'}")
        return s

    @property
    def t_s(self) -> np.ndarray:
        """Time since arming, s (best source)."""
        return self.samples().t_s

    @property
    def eta_rad(self) -> np.ndarray:
        """Attitude (roll, pitch, yaw) rad per sample, N x 3 (best source)."""
        return self.samples().eta_rad

    @property
    def eta_ref_rad(self) -> np.ndarray:
        """The reference the vehicle held at each sample, N x 3 (best source)."""
        return self.samples().eta_ref_rad

    def max_abs_error_deg(self, source: str | None = None) -> tuple[float, float, float]:
        """max |eta - eta_ref| per axis, degrees (the `max_abs_error_deg` metric)."""
        res = self.results[source or self.source]
        v = res.metrics.get("max_abs_error_deg")
        if v is None:
            raise ScriptError("no max_abs_error_deg for this flight")
        return tuple(math.nan if x is None else float(x) for x in v.as_tuple())  # type: ignore[return-value]


# --- scenarios ------------------------------------------------------------------------------


def _resolve_scenario(scenario: str | Path | Scenario) -> tuple[Scenario, str, str]:
    """(the Scenario, its TOML text for the recording, the argument as gcs fly records it)."""
    if isinstance(scenario, Scenario):
        return scenario, scenario_toml(scenario), scenario.name
    arg = str(scenario)
    # the script's own path (any folder: its author is the user), read as the front ends read theirs
    # (gcs.engine.scenario_files: a regular file of at most 1 MiB, a FIFO refused, never waited on);
    # ScenarioError (a ValueError) names the file, line and field
    found = open_scenario(arg, None)
    if found.path is not None:
        return found.scenario, found.toml_text, arg
    return found.scenario, scenario_toml(found.scenario), arg


def _wait_for_chunks(path: Path, until_ns: int, timeout_s: float) -> bool:
    """Wait (at most timeout_s of wall time) until the whole chunks of the log being written at
    path reach log time until_ns; whether they did. Polls the records' heads (logio.records.chunks_end_ns)."""
    from logio.records import chunks_end_ns

    deadline = time.monotonic() + timeout_s
    while True:
        end = chunks_end_ns(path)
        if end is not None and end >= until_ns:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)


# --- the vehicle ------------------------------------------------------------------------------


@dataclass
class _Current:
    """The manual flight in progress (arm() to disarm())."""

    arm_ms: int
    recording: Path
    setpoints: list[tuple[int, Vec3]] = field(default_factory=list)


class ScriptedVehicle:
    """A vehicle under a script; made by `vehicle(...)` (see the module docstring)."""

    def __init__(self, session: GcsSession, *, log_dir: Path, lockstep: bool, sitl: EmbeddedSitl | None = None,
                 tool: str = "gcs.script") -> None:
        self.session = session
        self.log_dir = Path(log_dir)
        self.lockstep = lockstep
        self.sitl = sitl
        self._tool = tool
        self._lock = threading.Lock()
        self._attitude: list[tuple[int, float, float, float]] = []
        self._current: _Current | None = None
        self._source: ReferenceSource | None = None
        self._last: ScriptedFlight | None = None
        self._closed = False
        self._last_ref: Vec3 = (0.0, 0.0, 0.0)
        session.link.add_message_listener(self._on_message)

    # --- state -----------------------------------------------------------------------------

    @property
    def sitl_pid(self) -> int | None:
        """The embedded SITL child's process id (None when connected to a running vehicle)."""
        return self.sitl.pid if self.sitl is not None else None

    @property
    def armed(self) -> bool:
        """Armed by this script (arm() without disarm() yet)."""
        return self._current is not None

    @property
    def last_flight(self) -> ScriptedFlight | None:
        return self._last

    def vehicle_time_ms(self) -> int:
        """The vehicle's clock, ms since its boot (lockstep: where it stands)."""
        link = self.session.link
        if self.lockstep:
            known = [t for t in (link.acked_time_ms(), link.vehicle_time_ms()) if t is not None]
            return max(known) if known else 0
        t = link.estimate_vehicle_time_ms()
        return t if t is not None else (link.vehicle_time_ms() or 0)

    def params(self) -> dict[str, float]:
        """The vehicle's parameter table as last reported (fetched when the block starts)."""
        return dict(self.session.params())

    def param(self, name: str) -> float:
        values = self.session.params()
        if name not in values:
            raise ScriptError(f"the vehicle has no parameter {name!r}")
        return float(values[name])

    @property
    def controller(self) -> str:
        from protocol.controllers import controller

        return controller(self.param("CTRL_TYPE")).name

    @property
    def preset(self) -> str:
        i = int(self.param("CTRL_PRESET"))
        return PRESET_NAMES[i] if 0 <= i < len(PRESET_NAMES) else str(i)

    @property
    def seed(self) -> int | None:
        v = self.session.params().get("SIM_SEED")
        return None if v is None else int(v)

    def _check_open(self) -> None:
        if self._closed:
            raise ScriptError("the vehicle's block has ended")

    # --- parameters ------------------------------------------------------------------------

    def set_param(self, name: str, value: float, timeout_s: float = ANSWER_TIMEOUT_S) -> float:
        """PARAM_SET and wait for the answer; returns the value the vehicle reports.
        ParamRefusedError (with the vehicle's reason) when it refuses, or says nothing."""
        self._check_open()
        res = self.session.set_param(name, float(value)).result(timeout_s)
        if not res.accepted:
            reason = res.reason or ("no answer from the vehicle" if res.timed_out else "refused")
            raise ParamRefusedError(name, float(value), res.value, reason)
        return float(res.value if res.value is not None else value)

    def set_params(self, values: Mapping[str, float]) -> None:
        for name, value in values.items():
            self.set_param(name, value)

    def configure(self, *, controller: str | None = None, preset: str | None = None, seed: int | None = None,
                  params: Mapping[str, float] | None = None) -> None:
        """Controller (a registered name), gain preset, SIM_SEED and other parameters, in that
        order, as `gcs fly` sets them; a name or value the vehicle refuses raises."""
        if preset is not None:
            self.set_param("CTRL_PRESET", preset_index(preset))
        if controller is not None:
            self.set_param("CTRL_TYPE", controller_index(controller))
        if seed is not None:
            self.set_param("SIM_SEED", int(seed))
        for name, value in (params or {}).items():
            self.set_param(name, value)

    # --- streaming -------------------------------------------------------------------------

    def _tap(self, time_boot_ms: int, ref: Vec3) -> None:
        cur = self._current
        if cur is None:
            return
        t = time_boot_ms if self.lockstep else self.vehicle_time_ms()
        cur.setpoints.append((int(t), ref))

    def _on_message(self, msg: Any, _wall_ns: int) -> None:  # the link's receive thread: keep it short
        if msg.get_type() == "ATTITUDE":
            with self._lock:
                self._attitude.append((int(msg.time_boot_ms), float(msg.roll), float(msg.pitch), float(msg.yaw)))

    def _stream(self, reference: Callable[[float], Sequence[float]], duration_s: float | None) -> ReferenceSource:
        """Stream `reference` for duration_s of vehicle time (see ReferenceSource); blocks until done."""
        s = self.session
        duration_ms = None if duration_s is None else int(round(duration_s * 1000))
        if duration_ms is not None and duration_ms < 0:
            raise ValueError(f"duration_s must be >= 0, got {duration_s}")
        start = self.vehicle_time_ms() if self.lockstep else None
        src = ReferenceSource(reference, s.thrust_norm(), lockstep=self.lockstep, start_ms=start,
                            duration_ms=duration_ms, hold=self._last_ref, tap=self._tap)
        if duration_ms == 0:
            return src
        self._source = src
        if self.lockstep:
            s.start_stream(src, real_time_factor=None)
            while not s.streamer.wait_done(0.5):
                if self._closed:
                    break
            s.stop_streaming()  # joins the ended thread, so the next start() starts a new one
        else:
            s.start_stream(src)
            timeout = (duration_s or 0.0) + 10.0
            if not src.done.wait(timeout):
                raise ScriptError(f"the setpoint stream did not cover {duration_s:g} s within {timeout:g} s")
        if s.streamer.error is not None:
            raise ScriptError(f"the setpoint streamer failed: {s.streamer.error}")
        self._last_ref = src.held
        if src.error is not None:
            raise src.error
        return src

    def _answer(self, what: str, fut: Any) -> None:
        try:
            res = fut.result(ANSWER_TIMEOUT_S)
        except TimeoutError:
            raise CommandRefusedError(what, f"no answer within {ANSWER_TIMEOUT_S:g} s") from None
        if not res.accepted:
            notes = [t for _, sev, t in self.session.statustexts()[-3:] if sev <= 4]
            raise CommandRefusedError(what, res.describe() + (f" ({notes[-1]})" if notes else ""))

    # --- flights ---------------------------------------------------------------------------

    def _metadata(self, scenario: Scenario | None, toml_text: str, arg: str) -> dict[str, Any]:
        md = {"tool": self._tool, "controller": self.controller, "preset": self.preset, "baselines": self.preset,
              "params": self.params(), "thrust_norm": self.session.thrust_norm(),
              "started_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")}
        if scenario is not None:
            md.update({"scenario": scenario.name, "scenario_arg": arg, "scenario_toml": toml_text})
        return md

    def _new_recording(self, metadata: dict[str, Any]) -> Path:
        from logio.writer import default_log_path

        self.log_dir.mkdir(parents=True, exist_ok=True)
        path = default_log_path(self.log_dir, "gcs", dt.datetime.now(dt.UTC))
        rec = self.session.start_recording(path, metadata)
        if getattr(rec, "error", None):
            raise ScriptError(f"cannot record the flight: {rec.error}")
        return path

    def arm(self) -> None:
        """Stream the held reference (level at first) for 100 ms, then arm; the vehicle stays
        armed, holding it, until disarm(). Starts the flight's recording."""
        self._check_open()
        if self._current is not None:
            raise ScriptError("already armed")
        path = self._new_recording(self._metadata(None, "", ""))
        with self._lock:
            self._attitude.clear()
        held = self._last_ref = (0.0, 0.0, 0.0)
        self._current = _Current(arm_ms=-1, recording=path)
        try:
            self._stream(lambda _t: held, PREARM_MS / 1000.0)
            self._answer("arming", self.session.arm_offboard())  # the standard flow: OFFBOARD, then arm
        except BaseException:
            self._current = None
            self.session.stop_streaming()
            self.session.stop_recording()
            raise
        t = self.vehicle_time_ms()
        self._current.arm_ms = t
        self._current.setpoints = [(t, held)]
        self.session.record_event(Armed(f"armed at vehicle time {t} ms (script)", time_boot_ms=t,
                                        gcs_time_boot_ms=t, lockstep=self.lockstep,
                                        vehicle_time_estimated=not self.lockstep))

    def _require_armed(self, what: str) -> _Current:
        self._check_open()
        if self._current is None:
            raise ScriptError(f"{what}: arm() first (fly() arms and disarms by itself)")
        return self._current

    def fly_setpoints(self, setpoints: ReferenceFn | Iterable[Sequence[float]], duration_s: float) -> None:
        """Stream a reference for duration_s (s of vehicle time), armed.

        setpoints: a function t_s -> (roll_rad, pitch_rad, yaw_rad), or an iterable (a
        generator) of (t_s, roll_rad, pitch_rad, yaw_rad) samples, each held until the next;
        t_s counts from this call. Afterwards the last reference is held (see the module
        docstring). An exception of the function is raised here."""
        self._require_armed("fly_setpoints")
        self._stream(as_reference(setpoints), float(duration_s))

    def hold(self, duration_s: float, roll_rad: float | None = None, pitch_rad: float | None = None,
             yaw_rad: float | None = None) -> None:
        """Hold a constant reference (default: the last one) for duration_s of vehicle time."""
        self._require_armed("hold")
        last = self._last_ref
        ref = (last[0] if roll_rad is None else float(roll_rad), last[1] if pitch_rad is None else float(pitch_rad),
               last[2] if yaw_rad is None else float(yaw_rad))
        self._stream(lambda _t: ref, float(duration_s))

    def _event(self, event: Any, what: str) -> None:
        self._check_open()
        self._answer(what, self.session.send_event(event))

    def load(self, mass_kg: float = 0.0, x_m: float = 0.0, y_m: float = 0.0, duration_s: float = 0.0,
             torque_Nm: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Hang mass_kg at body (x_m forward, y_m right), acting along gravity, and/or a body torque,
        for duration_s (0: until clear()); a scenario's `load` event now. A weight at +y_m is a
        positive roll torque (m g y_m), at +x_m a negative pitch torque. CommandRefusedError if refused."""
        t = tuple(float(x) for x in torque_Nm)
        self._event(LoadEvent(0.0, mass_kg=float(mass_kg), x_m=float(x_m), y_m=float(y_m),
                              duration_s=float(duration_s), torque_Nm=(t[0], t[1], t[2])), "load")

    def gust(self, peak1_N: float, peak2_N: float, decay_s: float = 2.0) -> None:
        """Fire the air jets under rotors 1 and 2 (N, upward), decaying over decay_s."""
        self._event(GustEvent(0.0, peak1_N=float(peak1_N), peak2_N=float(peak2_N), decay_s=float(decay_s)), "gust")

    def clear(self) -> None:
        """Remove every weight and gust."""
        self._event(ClearEvent(0.0), "clear")

    def reset(self) -> None:
        """Level the vehicle at rest, controller states zeroed, loads cleared (stays armed)."""
        self._event(ResetEvent(0.0), "reset")

    def disarm(self) -> ScriptedFlight:
        """Disarm and end the flight: its recording is closed and read, paired with its onboard
        stretch, and returned as a ScriptedFlight."""
        cur = self._require_armed("disarm")
        try:
            self._answer("disarm", self.session.disarm())
            t = self.vehicle_time_ms()
            self.session.record_event(Disarmed("disarmed (script)", time_boot_ms=t, gcs_time_boot_ms=t))
        finally:
            self.session.stop_streaming()
            self._current = None
        return self._finish_flight(cur.recording, None)

    def fly(self, scenario: str | Path | Scenario, timeout_s: float | None = None) -> ScriptedFlight:
        """Fly a scenario (a shipped name, a .toml path or a Scenario) as `gcs fly` does: pre-arm
        stream, arm, play the setpoints and events, disarm. Returns the flight; FlightFailedError
        when it did not run to its end (the vehicle refused to arm, the link failed...)."""
        self._check_open()
        if self._current is not None:
            raise ScriptError("fly(): disarm() first (fly() arms and disarms by itself)")
        scen, toml_text, arg = _resolve_scenario(scenario)
        path = self._new_recording(self._metadata(scen, toml_text, arg))
        info = FlightInfo(controller=self.controller, preset=self.preset, seed=self.seed, scenario_toml=toml_text)
        player = self.session.fly(scen, info)
        limit = timeout_s if timeout_s is not None else 60.0 + scen.duration_s * (4.0 if self.lockstep else 1.0)
        if not player.wait(limit):
            player.abort(f"not over within {limit:g} s")
            player.wait(10.0)
        progress = self.session.wait_flight(10.0)
        self.session.stop_streaming()
        self._last_ref = (0.0, 0.0, 0.0)
        try:
            flight = self._finish_flight(path, scen)
        except ScriptError as exc:
            if progress is None or progress.state is not FlightState.DONE:
                raise FlightFailedError(f"flight {scen.name} failed: {progress.error if progress else 'no flight'}"
                                        ) from exc
            raise
        if progress is None or progress.state is not FlightState.DONE:
            raise FlightFailedError(f"flight {scen.name} failed: {progress.error if progress else 'no flight'}",
                                    flight)
        return flight

    def _finish_flight(self, recording: Path, scenario: Scenario | None) -> ScriptedFlight:
        stats = self.session.stop_recording() or {}
        if stats.get("error"):
            raise ScriptError(f"the flight's recording {recording} failed: {stats['error']}")
        flights = flights_from_recording(recording)
        if not flights:
            raise ScriptError(f"{recording}: no flight in the recording")
        fl = flights[-1]
        onboard_path: Path | None = None
        if self.sitl is not None and self.sitl.log_dir is not None:
            fl, onboard_path = self._pair_onboard(fl)
        results = {src: flight_result(fl, src) for src in fl.sources}
        out = ScriptedFlight(fl, recording, onboard_path, results)
        self._last = out
        return out

    # --- the onboard log -------------------------------------------------------------------

    def _onboard_path(self) -> Path | None:
        logs = self.sitl.onboard_logs() if self.sitl is not None else []
        return logs[-1] if logs else None

    def _read_onboard(self, until_ns: int | None) -> tuple[list[Flight], Path | None]:
        """The onboard log's flights as written so far; until_ns: first make sure the log holds
        vehicle time up to there (lockstep: by streaming disarmed; real time: by waiting)."""
        from logio.errors import LogError
        from logio.recover import recover

        path = self._onboard_path()
        if path is None:
            return [], None
        deadline = time.monotonic() + ONBOARD_WAIT_S
        if until_ns is not None:
            # The log is written in whole seconds of vehicle time. Each recovery below copies all of
            # it, so first wait, reading only the records' heads, for the chunk that holds until_ns
            # (reading first and retrying took two copies a lockstep flight, up to five in real time);
            # in lockstep the vehicle clock moves only with setpoints: hold it level past that second.
            if self.lockstep:
                self._stream_past_second(until_ns)
            _wait_for_chunks(path, until_ns, max(0.0, deadline - time.monotonic()))
        with tempfile.TemporaryDirectory(prefix="rdcdrc-script-") as tmp:
            copy = Path(tmp) / "onboard.mcap"
            res = None
            for _ in range(4 if self.lockstep else 1000):
                try:
                    res = recover(path, copy)
                except LogError as exc:
                    res = None
                    log.debug("onboard log not readable yet: %s", exc)
                last = res.last_log_time_ns if res is not None else None
                if until_ns is None or (last is not None and last >= until_ns):
                    break
                if self.lockstep:  # not there yet (its encoding was still under way): the next second too
                    self._stream_past_second(max(until_ns, self.vehicle_time_ms() * _MS))
                elif time.monotonic() > deadline:
                    break
                else:
                    time.sleep(0.2)
            if res is None:
                return [], path
            return flights_from_onboard(res.output or path), path

    def _stream_past_second(self, until_ns: int) -> None:
        """Lockstep: stream a level hold until the vehicle clock is two setpoints into the second
        after the one holding until_ns (that second's chunk of the onboard log is sealed then);
        nothing if it is there already."""
        now = self.vehicle_time_ms()
        target_ms = int(until_ns // _MS) // 1000 * 1000 + 1000 + 2 * STEP_MS
        if target_ms > now:
            self._stream(lambda _t: (0.0, 0.0, 0.0), (target_ms - now) / 1000.0)

    def _pair_onboard(self, fl: Flight) -> tuple[Flight, Path | None]:
        from gcs.report.pairing import pair_flights

        onboard, path = self._read_onboard(fl.end_ns + 10 * _MS)
        if not onboard:
            return fl, None
        paired, _ = pair_flights([fl], onboard)
        got = paired[0]
        return got, (path if got.onboard is not None else None)

    # --- arrays ----------------------------------------------------------------------------

    def telemetry(self) -> FlightSamples:
        """The current flight's telemetry so far (ATTITUDE against the reference in force, t_s
        since arming), or the last flight's when none is in progress."""
        self._check_open()
        cur = self._current
        if cur is None:
            if self._last is None:
                raise ScriptError("telemetry(): no flight yet (arm() or fly() first)")
            return self._last.samples(SOURCE_TELEMETRY)
        with self._lock:
            att = np.array(self._attitude, dtype=float).reshape(-1, 4)
        att = att[att[:, 0] >= cur.arm_ms]
        stamps = np.array([t for t, _ in cur.setpoints], dtype=float)
        refs = np.array([r for _, r in cur.setpoints], dtype=float).reshape(-1, 3)
        k = np.searchsorted(stamps, att[:, 0], side="right") - 1
        eta_ref = refs[np.clip(k, 0, len(refs) - 1)] if len(refs) else np.zeros((len(att), 3))
        return FlightSamples(SOURCE_TELEMETRY, cur.recording, (att[:, 0] - cur.arm_ms) / 1000.0, att[:, 1:4],
                             eta_ref)

    def onboard(self) -> FlightSamples:
        """The 1 kHz onboard samples (/fc/control, /fc/truth) of the current flight (up to the
        last whole second the SITL has written) or of the last flight."""
        self._check_open()
        cur = self._current
        if cur is None:
            if self._last is None:
                raise ScriptError("onboard(): no flight yet (arm() or fly() first)")
            return self._last.samples(SOURCE_ONBOARD)
        if self.sitl is None or self.sitl.log_dir is None:
            raise ScriptError("onboard(): no onboard log (the vehicle is not an embedded SITL with a log folder)")
        flights, _ = self._read_onboard(None)
        arm_ns = cur.arm_ms * _MS
        tol = 0 if self.lockstep else 100 * _MS
        for f in flights:
            if f.onboard is not None and abs(f.arm_ns - arm_ns) <= max(tol, _MS):
                return f.onboard
        raise ScriptError("onboard(): the onboard log holds no sample of this flight yet (it is written in "
                          "whole seconds of vehicle time)")

    def metrics(self, source: str | None = None) -> FlightMetrics:
        """protocol.results.flight_metrics of the current flight's samples so far (telemetry, or
        source="onboard"), or the last flight's metrics."""
        cur = self._current
        if cur is None:
            if self._last is None:
                raise ScriptError("metrics(): no flight yet")
            return self._last.results[source or self._last.source].metrics
        s = self.onboard() if source == SOURCE_ONBOARD else self.telemetry()
        return flight_metrics(FlightSeries(s.t_s, s.eta_rad, s.eta_ref_rad, eta_true_rad=s.eta_true_rad,
                                           u_D_rad_s2=s.u_D_rad_s2, saturated=s.saturated, per_tick=s.per_tick))

    # --- the end ---------------------------------------------------------------------------

    def close(self) -> None:
        """Disarm (if armed) and stop streaming; the session and the SITL are stopped by the block."""
        if self._closed:
            return
        if self._current is not None:
            try:
                self.session.disarm().result(2.0)
            except (TimeoutError, RuntimeError) as exc:
                log.warning("disarming at the end of the block: %s", exc)
            self._current = None
        self._closed = True
        self.session.stop_streaming()


@contextlib.contextmanager
def vehicle(*, lockstep: bool = True, controller: str | None = "rdcdrc", preset: str | None = "paper",
            seed: int | None = None, params: Mapping[str, float] | None = None, log_dir: str | Path | None = None,
            connect: str | None = None, signing_key: str | Path | None = None, vehicle_timeout_s: float = 15.0,
            sitl_args: Sequence[str] = ()) -> Iterator[ScriptedVehicle]:
    """A vehicle for the block: an embedded SITL child (lockstep by default) or, with
    `connect` (a pymavlink connection string), a running one; configured with controller,
    preset, seed and params (see ScriptedVehicle.configure). log_dir: where the flights'
    recordings and the SITL's onboard log go (None: a temporary folder removed afterwards).
    signing_key: a MAVLink 2 key file (gcs --signing-key). sitl_args: more arguments of the
    SITL child. VehicleStartError if no vehicle comes up."""
    from gcs.link import LinkConfigError, SigningKeyFileError, load_signing_key

    with contextlib.ExitStack() as stack:
        folder = Path(log_dir) if log_dir is not None else Path(
            stack.enter_context(tempfile.TemporaryDirectory(prefix="rdcdrc-script-")))
        folder.mkdir(parents=True, exist_ok=True)
        try:
            key = load_signing_key(signing_key) if signing_key is not None else None
        except SigningKeyFileError as exc:
            raise VehicleStartError(f"signing key: {exc}") from None
        sitl = None
        connection = connect
        if connection is None:
            sitl = EmbeddedSitl(lockstep=lockstep, signing_key_path=signing_key, log_dir=folder,
                                extra_args=list(sitl_args))
            try:
                stack.enter_context(sitl)
            except EmbeddedSitlError as exc:
                raise VehicleStartError(str(exc)) from None
            connection = sitl.connection_string
        session = GcsSession(SessionConfig(connection=connection, lockstep=lockstep, signing_key=key))
        try:
            session.start()
        except LinkConfigError as exc:
            raise VehicleStartError(str(exc)) from None
        stack.callback(session.close)
        if not session.wait_vehicle(vehicle_timeout_s):
            raise VehicleStartError(f"no vehicle HEARTBEAT on {connection} within {vehicle_timeout_s:g} s")
        v = ScriptedVehicle(session, log_dir=folder, lockstep=lockstep, sitl=sitl)
        stack.callback(v.close)
        session.fetch_params()
        v.configure(controller=controller, preset=preset, seed=seed, params=params)
        yield v
