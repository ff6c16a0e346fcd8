"""The vehicle of a headless flight: the embedded SITL child, the session on it, its parameters,
and one flight into one recording."""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from gcs.cli.errors import FlightCutShort, FlightFailed, UsageError
from gcs.cli.inputs import FlightInputs
from gcs.cli.output import say
from gcs.cli.progress import show_progress


def sitl_log_dir(args: argparse.Namespace) -> Path | None:
    if args.no_sitl_log:
        return None
    return Path(args.sitl_log_dir or args.log_dir)


def _spawn_sitl(args: argparse.Namespace) -> Any:
    """One local SITL child, spawned (not yet waited for); FlightFailed if it cannot start."""
    from gcs.embedded import EmbeddedSitl, EmbeddedSitlError

    sitl_logs = sitl_log_dir(args)
    if sitl_logs is not None:
        sitl_logs.mkdir(parents=True, exist_ok=True)
    sitl = EmbeddedSitl(lockstep=args.lockstep, signing_key_path=args.signing_key, log_dir=sitl_logs)
    try:
        sitl.spawn()
    except EmbeddedSitlError as exc:
        raise FlightFailed(str(exc)) from None
    return sitl


@contextlib.contextmanager
def embedded_sitl(args: argparse.Namespace) -> Iterator[Any]:
    """The local SITL child (None with --connect), spawned at once (once the inputs are
    checked), so that its Python starts up while the GCS loads its engine; stopped at the end."""
    if args.connect is not None:
        yield None
        return
    sitl = _spawn_sitl(args)
    try:
        yield sitl
    finally:
        sitl.stop()


@contextlib.contextmanager
def embedded_sitls(args: argparse.Namespace, n: int) -> Iterator[list[Any]]:
    """`n` local SITL children, one a flight flown side by side, all spawned at once from the calling
    thread (the main one: gcs.embedded, a child's death signal follows the thread that forked it);
    told to stop together at the end, then waited for."""
    sitls: list[Any] = []
    try:
        for _ in range(n):
            sitls.append(_spawn_sitl(args))
        yield sitls
    finally:
        for sitl in sitls:
            sitl.terminate()
        for sitl in sitls:
            sitl.stop()


@contextlib.contextmanager
def vehicle_session(args: argparse.Namespace, inputs: FlightInputs, first_recording: tuple[Path, dict] | None,
                    err: Any, sitl: Any = None) -> Iterator[Any]:
    """A started session with a vehicle found, on `sitl` (an `embedded_sitl` child; None: --connect).
    first_recording (path, metadata): recorded from the link's first frame on."""
    from gcs.embedded import EmbeddedSitlError
    from gcs.engine.session import GcsSession, SessionConfig
    from gcs.link import LinkConfigError
    from runtime.realtime_policy import RealtimePolicy

    with contextlib.ExitStack() as stack:
        connection = args.connect
        if sitl is not None:
            # after the session closed, the child is told to stop and closes its onboard log while the
            # recording is read back; `embedded_sitl` waits for it at the very end
            stack.callback(sitl.terminate)
            try:
                sitl.wait_ready()
            except EmbeddedSitlError as exc:
                raise FlightFailed(str(exc)) from None
            connection = sitl.connection_string
            stack.callback(say_onboard_logs, sitl, err)
        session = GcsSession(SessionConfig(connection=connection, lockstep=args.lockstep,
                                           signing_key=inputs.signing_key, target_system=args.target_system,
                                           realtime=RealtimePolicy.ground_station()))
        if inputs.foxglove is not None:  # attached before the link starts: every frame is served
            _serve_foxglove(stack, session, inputs.foxglove, args, err)
        try:
            session.start()
        except LinkConfigError as exc:
            raise UsageError(str(exc)) from None
        stack.callback(session.close)
        if first_recording is not None:
            session.start_recording(*first_recording)
        if sitl is None:  # --connect: say at once what it waits for (a port with nothing there is silent)
            say(err, f"waiting for a vehicle on {connection} (up to {args.vehicle_timeout:g} s; "
                      "--vehicle-timeout S) ...")
        if not session.wait_vehicle(args.vehicle_timeout):
            raise FlightFailed(f"{session.link.state_text()[1]}: giving up after {args.vehicle_timeout:g} s "
                               f"(--vehicle-timeout S waits longer)")
        identity = session.link.identity
        refusal = identity.refusal() if identity is not None else None
        if refusal is not None:
            raise FlightFailed(f"{refusal}; `gcs {args.command}` flies only the rdcdrc SITL")
        stack.callback(say_link_counts, session, err, getattr(args, "link", None) or "")
        yield session


def _serve_foxglove(stack: contextlib.ExitStack, session: Any, address: Any, args: argparse.Namespace,
                    err: Any) -> None:
    """The Foxglove bridge on the session (docs/foxglove.md), closed before the session."""
    from gcs.foxglove.live import serve_session
    from gcs.foxglove.server import FoxgloveAddressError
    from gcs.foxglove.services import SessionCommands

    own = (f"`gcs {args.command}` flies its own scenarios (scenario_start is for the TUI: "
           "`gcs --foxglove PORT`)")
    try:
        bridge = serve_session(address, session, SessionCommands(session, own_flights=own))
    except FoxgloveAddressError as exc:
        raise UsageError(str(exc)) from None
    stack.callback(bridge.close)
    say(err, f"foxglove: {bridge.url}")


def say_onboard_logs(sitl: Any, err: Any) -> None:
    stopped = sitl.onboard_log_errors()
    for p in sitl.onboard_logs():
        if stopped:  # not whole: the SITL said so (its STATUSTEXT is in the recording too)
            say(err, f"onboard log: {p} (incomplete: {stopped[0]}; logging stopped there, the file may end "
                      f"without a footer: `gcs recover {p}`)")
        else:
            say(err, f"onboard log: {p}")


def make_sure_disarmed(session: Any) -> str:
    """A flight given up: the disarm sent with retries until a HEARTBEAT says so (gcs.commands.ensure_disarmed),
    in words: that the vehicle is disarmed, or plainly that it may still be armed."""
    from gcs.commands import ensure_disarmed

    session.stop_streaming()
    return ensure_disarmed(session.link).text


def say_link_counts(session: Any, err: Any, profile: str = "") -> None:
    """After the flights: the link as it was (what the GCS sent and yielded, what the vehicle accepted,
    the control plane's retries; docs/link-gcs.md), what it carried that was not the vehicle's good
    frames, and who else was heard."""
    from gcs.engine.stats import ControlPlaneFigures, flight_link_lines

    h = session.link.health()
    link = session.link
    n_cmd, att_cmd, lost_cmd = link.commands.exchanges()
    sets = list(link.params.set_history)
    srtt = link.rtt.srtt_s
    control = ControlPlaneFigures(n_cmd + len(sets), att_cmd + sum(a for a, _ in sets),
                                  lost_cmd + sum(1 for _, ok in sets if not ok),
                                  None if srtt is None else srtt * 1e3)
    for line in flight_link_lines(h.view, session.streamer.stats(), control, profile=profile):
        say(err, line)
    counts = h.counters.describe()
    if counts:
        say(err, f"gcs: warning: the link carried {counts} (counted and ignored; the vehicle's own frames were kept)")
    if h.other_systems:
        others = ", ".join(f"sysid {s} ({name})" for s, name in h.other_systems)
        say(err, f"gcs: warning: other systems on the link: {others}; followed sysid {h.target_system} only "
                  "(--target-system N follows another)")


def _set_param(session: Any, name: str, value: float, timeout_s: float = 10.0) -> None:
    res = session.set_param(name, value).result(timeout_s)
    if not res.accepted:
        raise FlightFailed(f"parameter {res.describe()}")


def _fetch_params(session: Any, timeout_s: float = 15.0) -> dict[str, float]:
    """The vehicle's parameter table; FlightFailed naming what the vehicle did not answer."""
    from concurrent.futures import TimeoutError as FutureTimeout

    from gcs.params_cache import ParamFetchError

    try:
        return session.fetch_params(timeout_s)
    except ParamFetchError as exc:
        raise FlightFailed(f"parameters: {exc}") from None
    except FutureTimeout:
        raise FlightFailed(f"parameters: the vehicle did not answer PARAM_REQUEST_LIST within {timeout_s:g} s"
                           ) from None


def prepare_vehicle(session: Any, controller: str, baselines: str, overrides: dict[str, float],
                    err: Any = None) -> dict[str, float]:
    """Controller, preset and overrides set by PARAM_SET while disarmed; returns the table after
    (the table before, with a warning, if the vehicle does not send it again: the flight does not need it)."""
    from protocol.params import controller_index, preset_index

    _fetch_params(session)
    _set_param(session, "CTRL_PRESET", preset_index(baselines))
    _set_param(session, "CTRL_TYPE", controller_index(controller))
    for name, value in overrides.items():
        _set_param(session, name, value)
    try:
        return _fetch_params(session)
    except FlightFailed as exc:
        if err is not None:
            say(err, f"gcs: warning: {exc}; the parameters recorded are the ones known before the sets")
        return session.params()


def flight_metadata(args: argparse.Namespace, inputs: FlightInputs, controller: str) -> dict:
    return {"scenario": inputs.scenario.name, "scenario_arg": args.scenario, "scenario_toml": inputs.scenario_toml,
            "controller": controller, "baselines": args.baselines, "preset": args.baselines,
            "command": " ".join(sys.argv[1:]) or "gcs"}


def _seed(params: dict[str, float]) -> int | None:
    v = params.get("SIM_SEED")
    return None if v is None else int(v)


def fly_one(session: Any, args: argparse.Namespace, inputs: FlightInputs, controller: str, path: Path,
            err: Any, sitl: Any = None, follow: Callable[[Any, Any, str, Callable[[], None]], None] | None = None
            ) -> bool:
    """One flight into one recording (closed at the end; started here unless it already runs at
    `path`); returns whether the recording is whole. A failing recording is reported and the
    flight goes on. A flight that armed and failed raises FlightCutShort once its recording is
    closed; the vehicle is watched while it flies (`session.check_vehicle`: its process `sitl`
    gone, or no frame for --vehicle-timeout, ends the flight there). `follow(session, player, label,
    watch)`: how the flight is followed until it ends (default: show_progress, on the main thread)."""
    from gcs.engine.player import FlightInfo, FlightState

    rec = session.recorder
    if rec is None or session.recording_path != path:
        rec = session.start_recording(path, flight_metadata(args, inputs, controller))
    if rec.error:
        say(err, f"gcs: {rec.error}; flying without a recording")
    try:
        params = prepare_vehicle(session, controller, args.baselines, inputs.overrides, err)
        session.update_metadata({"params": params, "thrust_norm": session.thrust_norm()})
        info = FlightInfo(controller=controller, preset=args.baselines, seed=_seed(params),
                          scenario_toml=inputs.scenario_toml)
        player = session.fly(inputs.scenario, info)

        def watch() -> None:
            session.check_vehicle(args.vehicle_timeout, sitl.exit_reason() if sitl is not None else None)

        label = f"{inputs.scenario.name} {controller.upper()}"
        if follow is None:
            show_progress(session, player, label, err, args.no_progress, watch=watch)
        else:
            follow(session, player, label, watch)
        progress = session.wait_flight(10.0)
        if progress is None or progress.state is not FlightState.DONE:
            gone = sitl.exit_reason() if sitl is not None else None
            hint = None if gone is not None else session.link.no_answer_hint()  # no process: nothing armed
            failed = FlightCutShort if player.arm_time_boot_ms is not None else FlightFailed
            raise failed(f"flight {inputs.scenario.name}/{controller} failed: "
                         f"{progress.error if progress else 'no flight'}" + (f"; {hint}" if hint else "")
                         + (f"; {make_sure_disarmed(session)}" if gone is None else ""))
    finally:
        stats = session.stop_recording()
    error = (stats or {}).get("error")
    if error and not rec.error:
        say(err, f"gcs: {error}")
    return not error


def fly_kept(session: Any, args: argparse.Namespace, inputs: FlightInputs, controller: str, path: Path,
             err: Any, sitl: Any = None) -> tuple[bool, FlightCutShort | None]:
    """fly_one, a flight cut short kept: (whether the recording is whole, the FlightCutShort raised once
    the tables of what was flown are shown, or None)."""
    try:
        return fly_one(session, args, inputs, controller, path, err, sitl), None
    except FlightCutShort as exc:
        return True, exc
