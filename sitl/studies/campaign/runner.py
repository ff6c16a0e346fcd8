"""One campaign run, flown offline: `run_one(run, scenario, base_params) -> RunRow`.

A pure function of its inputs (no file, socket or clock it depends on): the parameter
table is built in a fixed order, the scenario flown with `sitl.runners.offline.run_offline`, the
metrics taken from `protocol.results.flight_metrics` (through the run's result) and
flattened in the column order of runs.csv. A run that diverges, or that the vehicle does
not fly (OfflineFlightError), is a row with `diverged` = 1, never an exception
(docs/campaigns.md, "Divergence"). A run in which the vehicle refused an event (a load beyond
its limits, a failure it does not have) is a failed row: `failed` says why (docs/campaigns.md,
"Outputs").
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from protocol.params import PRESET_NAMES, ParamStore, preset_index
from protocol.results import AXIS_NAMES, METRIC_NAMES, FlightMetrics
from protocol.scenario import Scenario
from sitl.studies.campaign.spec import RunSpec

#: |angle| of the true attitude beyond which a run has diverged, deg
DIVERGED_ANGLE_DEG = 60.0
#: the metric columns of runs.csv, in order: METRIC_AXIS
METRIC_COLUMNS = tuple(f"{m}_{a}" for m in METRIC_NAMES for a in AXIS_NAMES)


@dataclass(frozen=True, slots=True)
class RunRow:
    """One run's outcome: the run, its metrics (None when the vehicle did not fly it),
    whether it diverged, whether the flight reached the scenario's end armed, the
    vehicle's notes (or why it did not fly), and why the row failed ("" = it did not): an
    event the vehicle refused, a flight it did not fly, a worker process that died."""

    run: RunSpec
    metrics: FlightMetrics | None
    diverged: bool
    complete: bool = True
    notes: tuple[str, ...] = ()
    failed: str = ""

    def value(self, metric: str, axis: str) -> float:
        """One metric on one axis; NaN when absent."""
        if self.metrics is None:
            return math.nan
        v = self.metrics.get(metric)
        if v is None:
            return math.nan
        x = v.as_tuple()[AXIS_NAMES.index(axis)]
        return math.nan if x is None else float(x)

    def worst(self, metric: str) -> float:
        """The largest of a metric's three axes; NaN when it has none."""
        vals = [self.value(metric, a) for a in AXIS_NAMES]
        finite = [v for v in vals if not math.isnan(v)]
        return max(finite) if finite else math.nan

    def cells(self) -> list[str]:
        """The row of runs.csv: run, controller, preset, seed, the varied values, the metrics
        (METRIC_AXIS; empty where absent), diverged, failed. Floats as repr, so they read back exactly."""
        r = self.run
        out = [str(r.run), r.controller, r.preset, str(r.seed), *(_cell(v) for _, v in r.varied)]
        for m in METRIC_NAMES:
            av = self.metrics.get(m) if self.metrics is not None else None
            out += [_cell(x) for x in (av.as_tuple() if av is not None else (None, None, None))]
        out.append("1" if self.diverged else "0")
        out.append(self.failed)
        return out


def _cell(v: float | None) -> str:
    if v is None:
        return ""
    return repr(float(v))


def csv_header(varied_names: Sequence[str]) -> list[str]:
    """The columns of runs.csv."""
    return ["run", "controller", "preset", "seed", *varied_names, *METRIC_COLUMNS, "diverged", "failed"]


def row_from_cells(run: RunSpec, cells: Sequence[str]) -> RunRow:
    """A row of runs.csv read back (`--resume`): the cells of `RunRow.cells()` for this run,
    whose metrics come back bit for bit. ValueError if a cell is not what cells() writes."""
    from protocol.results import AxisValues

    n_fixed = 4 + len(run.varied)
    n_metric = 3 * len(METRIC_NAMES)
    if len(cells) != n_fixed + n_metric + 2:
        raise ValueError(f"{len(cells)} cells, expected {n_fixed + n_metric + 2}")
    values: dict[str, AxisValues] = {}
    for i, m in enumerate(METRIC_NAMES):
        xs = [None if c == "" else float(c) for c in cells[n_fixed + 3 * i:n_fixed + 3 * i + 3]]
        if any(x is not None for x in xs):
            values[m] = AxisValues(xs[0], xs[1], xs[2])
    div, failed = cells[n_fixed + n_metric], cells[n_fixed + n_metric + 1]
    if div not in ("0", "1"):
        raise ValueError(f"diverged {div!r} is not 0 or 1")
    metrics = FlightMetrics(values, 0) if values else None
    row = RunRow(run, metrics, div == "1", True, (), failed)
    if row.cells() != list(cells):
        raise ValueError("the cells do not read back as written")
    return row


#: the words of a vehicle's notice that refused an event (sitl/link/handler.py, sitl/vehicle/failures.py)
REFUSAL_WORDS = ("refused", "not supported")


def refusals(notes: Sequence[str]) -> tuple[str, ...]:
    """The vehicle's notes that say it refused an event (load, gust, failure, parameter set)."""
    return tuple(n for n in notes if any(w in n for w in REFUSAL_WORDS))


def run_params(run: RunSpec, base_params: Mapping[str, float]) -> ParamStore:
    """The run's parameter table, in this order: CTRL_PRESET (the named preset; paper under
    a preset file), the preset file's values, the base values (the campaign's fixed values and
    --param), SIM_SEED, the varied values. ParamError if the table refuses a value."""
    store = ParamStore()
    store.set("CTRL_PRESET", preset_index(run.preset) if run.preset in PRESET_NAMES else 0)
    if run.preset_values:
        store.update(dict(run.preset_values))
    if base_params:
        store.update(dict(base_params))
    store.set("SIM_SEED", run.seed)
    if run.varied:
        store.update(dict(run.varied))
    return store


def diverged(eta_true_rad: np.ndarray, *others: np.ndarray) -> bool:
    """|a true angle| > 60 deg on any axis at any tick, or a non-finite value in any array."""
    arrays = (eta_true_rad, *others)
    if any(not bool(np.all(np.isfinite(a))) for a in arrays):
        return True
    if eta_true_rad.size == 0:
        return False
    return bool(np.max(np.abs(eta_true_rad)) > math.radians(DIVERGED_ANGLE_DEG))


def run_one(run: RunSpec, scenario: Scenario, base_params: Mapping[str, float]) -> RunRow:
    """Fly one run offline and return its row, on the compiled tick where it models the vehicle
    (sitl.vehicle.compiled, warmed up in this process on its first run; the same floats as the
    Python tick). ParamError if its parameters are refused (the campaign checks every run's
    table before flying)."""
    from sitl.runners.offline import OfflineFlightError, run_offline
    from sitl.vehicle import compiled as compiled_tick

    compiled = compiled_tick.available() is None
    if compiled:
        compiled_tick.warm_up()
    params = run_params(run, base_params)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # overflow in a diverging plant: the row says so
        try:
            flight = run_offline(scenario, run.controller, params, compiled=compiled)
        except OfflineFlightError as exc:
            return RunRow(run, None, True, False, (f"not flown: {exc}",), f"not flown: {exc}")
        except ArithmeticError as exc:  # OverflowError in a math call of a run gone to infinity
            return RunRow(run, None, True, False, (f"stopped: {type(exc).__name__}: {exc}",))
    div = diverged(flight.eta_true_rad, flight.eta_rad, flight.u_D_rad_s2)
    refused = refusals(flight.notes)
    failed = "the vehicle refused an event: " + "; ".join(refused) if refused else ""
    return RunRow(run, flight.metrics, div, flight.complete, flight.notes, failed)


def run_chunk(runs: Sequence[RunSpec], scenario: Scenario, base_params: Mapping[str, float],
              batch: bool = True) -> list[RunRow]:
    """The rows of several runs (a worker's share of work per task), in their order. With batch,
    the runs the batch stepper can fly are flown together by it (`batch_rows`), the others by
    run_one. The link handler's routine notices (armed, disarmed) are silenced, as `sitl sim`
    does; refusals still reach the notes."""
    logging.getLogger("sitl.link").setLevel(logging.WARNING)
    done = batch_rows(runs, scenario, base_params) if batch else {}
    return [done[r.run] if r.run in done else run_one(r, scenario, base_params) for r in runs]


def _batch_values(runs: Sequence[RunSpec], base_params: Mapping[str, float]) -> list[tuple[RunSpec, dict[str, float]]]:
    """The runs the batch stepper models, each with its parameter values (CTRL_TYPE set as
    run_offline sets it); a run whose table is refused is left to run_one, which raises."""
    from protocol.params import ParamError, controller_index
    from sitl.studies.batch.params import unsupported

    chosen: list[tuple[RunSpec, dict[str, float]]] = []
    for r in runs:
        try:
            store = run_params(r, base_params)
            store.set("CTRL_TYPE", controller_index(r.controller))
        except ParamError:
            continue
        values = store.as_dict()
        if unsupported(values) is None:
            chosen.append((r, values))
    return chosen


def prime_batch(runs: Sequence[RunSpec], scenario: Scenario, base_params: Mapping[str, float]) -> None:
    """Compile the batch tick and decode the scenario's tapes now (a process about to fork its
    workers calls this, so that they inherit both)."""
    from sitl.studies.batch.flight import tape_for, tape_thrust_norm
    from sitl.studies.batch.stepper import warm_up

    tapes = [tape_for(scenario, t) for t in {tape_thrust_norm(v) for _, v in _batch_values(runs, base_params)}]
    if any(not isinstance(t, str) for t in tapes):
        warm_up()  # only when the batch will fly something: the numba import and cache load cost seconds


def batch_rows(runs: Sequence[RunSpec], scenario: Scenario, base_params: Mapping[str, float]) -> dict[int, RunRow]:
    """The rows of the runs the batch stepper flies (docs/batch.md), by run index: every run whose
    parameters and scenario it models, flown together; the others are left out (run_one flies
    them), and so is a run whose values the batch saw go non-finite, so that its row is the
    scalar path's (where Python raises on an overflow, the compiled tick carries infinities on).
    A run that diverges with finite values is the scalar path's float for float."""
    from sitl.studies.batch.flight import fly_tape, tape_for, tape_thrust_norm

    chosen = _batch_values(runs, base_params)
    out: dict[int, RunRow] = {}
    by_thrust: dict[float, list[tuple[RunSpec, dict[str, float]]]] = {}
    for r, values in chosen:
        by_thrust.setdefault(tape_thrust_norm(values), []).append((r, values))
    for thrust_norm, group in by_thrust.items():
        tape = tape_for(scenario, thrust_norm)
        if isinstance(tape, str):
            return out
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            flights = fly_tape(tape, scenario, [v for _, v in group])
        for (r, _), f in zip(group, flights, strict=True):
            if f.finite:
                out[r.run] = RunRow(r, f.metrics, diverged(f.eta_true_rad, f.eta_rad, f.u_D_rad_s2), True, ())
    return out
