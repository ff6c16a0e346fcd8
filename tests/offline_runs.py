"""Offline flights for the closed-loop and regression tests: the one adapter to the offline runner.

It holds no tests. `fly_offline` flies a built-in scenario (optionally cut short) with one
controller, baseline preset and seed, and returns what the vehicle recorded tick by tick.
In-process it takes every tick's samples from the runner's result where the runner flies runs of
ticks (`on_run`), else collects the vehicle's own tick records through `run_offline`'s `on_tick`,
on the compiled tick where numba is installed (as
`sitl sim` flies by default; tests/test_compiled_tick.py holds it equal to the Python tick); when
the in-process runner is gone or takes no `on_tick`, it runs `sitl sim --json` as a subprocess
instead (then only the metrics come back). The metrics come from
`protocol.results.flight_metrics`, the one place they are computed.

`fly_batch` flies several such flights at once on the batch stepper (docs/batch.md), which gives
run_offline's floats for every run it models (tests/test_batch.py holds the two equal, and
tests/test_regression.py one stored case on both): a module whose question is the law and the
plant, not the runner, asks for its flights with `batch=True` and pays about a twentieth of the CPU.
"""

from __future__ import annotations

import inspect
import json
import re
import subprocess
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import numpy as np

from protocol.params import ParamStore, preset_index
from protocol.results import AXIS_NAMES, MAX_ABS_ERROR_DEG, FlightSeries, flight_metrics
from protocol.scenario import parse_scenario

REPO = Path(__file__).resolve().parent.parent

Vec3f = tuple[float, float, float]


@dataclass(frozen=True)
class OfflineFlight:
    """One offline flight. t_s: time since arming (s); eta_rad: the attitude estimate the
    controller saw; eta_ref_rad: the raw setpoint held; eta_true_rad: the true attitude (all N x 3).
    Arrays are empty when the flight came from the subprocess (metrics only)."""

    scenario: str
    duration_s: float
    controller: str
    preset: str
    seed: int
    t_s: np.ndarray
    eta_rad: np.ndarray
    eta_ref_rad: np.ndarray
    eta_true_rad: np.ndarray
    max_abs_error_deg: Vec3f


def scenario_text(name: str, duration_s: float | None = None) -> str:
    """The TOML text of a built-in scenario, its duration replaced when duration_s is given."""
    text = (resources.files("protocol") / "scenarios" / f"{name}.toml").read_text()
    if duration_s is None:
        return text
    out, n = re.subn(r"(?m)^duration_s\s*=.*$", f"duration_s = {float(duration_s)!r}", text, count=1)
    if n != 1:
        raise ValueError(f"scenario {name}: no top-level duration_s line to shorten")
    return out


def fly_offline(name: str, controller: str, preset: str = "paper", seed: int = 1,
                duration_s: float | None = None) -> OfflineFlight:
    """Fly built-in scenario `name` (cut to duration_s if given) offline; see the module doc."""
    text = scenario_text(name, duration_s)
    scenario = parse_scenario(text, source=f"{name}.toml")
    try:
        from sitl.runners import offline
    except ImportError:
        return _fly_subprocess(text, name, scenario.duration_s, controller, preset, seed)
    run_offline = getattr(offline, "run_offline", None)
    if run_offline is None or "on_tick" not in inspect.signature(run_offline).parameters:
        return _fly_subprocess(text, name, scenario.duration_s, controller, preset, seed)
    params = ParamStore({"CTRL_PRESET": preset_index(preset), "SIM_SEED": seed})
    recs: list = []
    kwargs = {}
    if "compiled" in inspect.signature(run_offline).parameters:  # the compiled tick, as `sitl sim` flies
        from sitl.vehicle import compiled as compiled_tick

        if compiled_tick.available() is None:
            compiled_tick.warm_up()
            kwargs["compiled"] = True
    if "on_run" in inspect.signature(run_offline).parameters:
        # a runner that flies runs of compiled ticks when no on_tick wants them one by one: its
        # result's samples are every tick's record (tests/test_compiled_tick.py holds the two equal)
        run = run_offline(scenario, controller, params, **kwargs)
        t_s, eta, ref, true = run.t_s, run.eta_rad, run.eta_ref_rad, run.eta_true_rad
    else:
        run_offline(scenario, controller, params, on_tick=recs.append, **kwargs)
        t_ns = np.array([r.t_ns for r in recs], dtype=np.int64)
        t_s = (t_ns - t_ns[0]) / 1e9
        eta = np.array([r.eta for r in recs], dtype=float)
        ref = np.array([r.eta_ref for r in recs], dtype=float)
        true = np.array([r.truth_eta for r in recs], dtype=float)
    m = flight_metrics(FlightSeries(t_s=t_s, eta_rad=eta, eta_ref_rad=ref, eta_true_rad=true))
    mx = m.get(MAX_ABS_ERROR_DEG)
    assert mx is not None
    return OfflineFlight(name, scenario.duration_s, controller, preset, seed, t_s, eta, ref, true,
                         tuple(float(v) for v in mx.as_tuple()))  # type: ignore[arg-type]


def _fly_subprocess(text: str, name: str, duration_s: float, controller: str, preset: str,
                    seed: int) -> OfflineFlight:
    """`sitl sim --json` on the scenario text; only the metrics come back."""
    with TemporaryDirectory() as d:
        path = Path(d) / f"{name}.toml"
        path.write_text(text)
        out = subprocess.run([sys.executable, "-m", "sitl", "sim", "--json", "--no-log", "--scenario", str(path),
                              "--controller", controller, "--baselines", preset, "--seed", str(seed)],
                             cwd=REPO, capture_output=True, text=True, timeout=300)
    if out.returncode != 0:
        raise RuntimeError(f"sitl sim --json failed ({out.returncode}): {out.stderr.strip()[-500:]}")
    run = json.loads(out.stdout)["runs"][0]
    mx = run["metrics"][MAX_ABS_ERROR_DEG]
    empty = np.zeros((0, 3))
    return OfflineFlight(name, duration_s, controller, preset, seed, np.zeros(0), empty, empty, empty,
                         tuple(float(mx[a]) for a in AXIS_NAMES))  # type: ignore[arg-type]


def selected_params(request: Any, test_name: str) -> list[dict[str, Any]]:
    """The parameters of the selected (collected, not deselected) cases of `test_name` in the
    requesting module (request: a pytest FixtureRequest): what a module's fixture asks
    `offline_flight.prefetch` to fly ahead."""
    return [item.callspec.params for item in request.session.items
            if getattr(item, "module", None) is request.module and getattr(item, "originalname", None) == test_name
            and hasattr(item, "callspec")]


#: (scenario, controller, preset, seed, duration_s or None)
FlightKey = tuple[str, str, str, int, float | None]


def fly_key(key: FlightKey) -> OfflineFlight:
    return fly_offline(*key)


def fly_batch(keys: Iterable[FlightKey]) -> dict[FlightKey, OfflineFlight]:
    """The keys' flights on the batch stepper, one batch per scenario and duration (and thrust);
    a flight it does not model (a plug-in law, a plant it leaves to the scalar path) or whose values
    went non-finite is flown by fly_offline instead, as a campaign does, and so is every flight
    where numba (the batch's compiler) is not installed."""
    import importlib.util
    import warnings

    from protocol.params import controller_index
    from protocol.results import MAX_ABS_ERROR_DEG as MAX_ERR

    if importlib.util.find_spec("numba") is None:  # the batch's compiler (the `studies` extra)
        return {key: fly_key(key) for key in dict.fromkeys(keys)}
    from sitl.studies.batch.flight import fly_tape, tape_for, tape_thrust_norm
    from sitl.studies.batch.params import unsupported

    out: dict[FlightKey, OfflineFlight] = {}
    groups: dict[tuple[str, float | None, float], list[tuple[FlightKey, dict[str, float]]]] = {}
    for key in dict.fromkeys(keys):
        name, controller, preset, seed, duration_s = key
        try:
            store = ParamStore({"CTRL_PRESET": preset_index(preset), "SIM_SEED": seed})
            store.set("CTRL_TYPE", controller_index(controller))  # as run_offline sets it
        except ValueError:
            out[key] = fly_key(key)
            continue
        values = store.as_dict()
        if unsupported(values) is not None:
            out[key] = fly_key(key)
            continue
        groups.setdefault((name, duration_s, tape_thrust_norm(values)), []).append((key, values))
    for (name, duration_s, thrust_norm), group in groups.items():
        scenario = parse_scenario(scenario_text(name, duration_s), source=f"{name}.toml")
        tape = tape_for(scenario, thrust_norm)
        if isinstance(tape, str):  # a scenario the batch leaves to the scalar path
            out.update((key, fly_key(key)) for key, _ in group)
            continue
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            flights = fly_tape(tape, scenario, [v for _, v in group])
        for (key, _), f in zip(group, flights, strict=True):
            mx = f.metrics.get(MAX_ERR)
            if not f.finite or mx is None:
                out[key] = fly_key(key)
                continue
            out[key] = OfflineFlight(name, scenario.duration_s, key[1], key[2], key[3], f.t_s, f.eta_rad,
                                     f.eta_ref_rad, f.eta_true_rad,
                                     tuple(float(v) for v in mx.as_tuple()))  # type: ignore[arg-type]
    return out


class OfflineFlights:
    """fly(name, controller, preset="paper", seed=1, duration_s=None, batch=False) -> OfflineFlight,
    cached; batch=True: on the batch stepper (fly_batch), else through run_offline. `prefetch` flies
    the flights a module is about to ask for ahead: the batch's all at once, the runner's side by
    side, one process per core (each flight is a pure function of its inputs, so where it flew does
    not change it)."""

    def __init__(self) -> None:
        self._cache: dict[tuple[FlightKey, bool], OfflineFlight] = {}

    def __call__(self, name: str, controller: str, preset: str = "paper", seed: int = 1,
                 duration_s: float | None = None, *, batch: bool = False) -> OfflineFlight:
        key = (name, controller, preset, seed, duration_s)
        if (key, batch) not in self._cache:
            self._cache[(key, batch)] = fly_batch([key])[key] if batch else fly_key(key)
        return self._cache[(key, batch)]

    def prefetch(self, keys: Iterable[FlightKey], *, batch: bool = False) -> None:
        """Fly the keys not cached yet: with batch, in this process on the batch stepper; else in
        spawned worker processes (spawn: the test process has threads of earlier tests, which a
        fork would copy mid-state)."""
        import concurrent.futures as cf
        import multiprocessing as mp
        import os

        if batch:
            todo_b = [k for k in dict.fromkeys(keys) if (k, True) not in self._cache]
            self._cache.update(((k, True), f) for k, f in fly_batch(todo_b).items())
            return
        todo = list(dict.fromkeys(k for k in keys if (k, False) not in self._cache))
        workers = min(len(todo), os.cpu_count() or 1)
        if workers < 2:
            return  # one flight (or one core): flown when asked for
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            for key, flight in zip(todo, pool.map(fly_key, todo)):
                self._cache[(key, False)] = flight
