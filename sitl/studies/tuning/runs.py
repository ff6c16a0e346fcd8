"""The runner of a tuning's flights: each `RunRequest` is one campaign run
(`sitl.studies.campaign.runner.run_one`), reduced to the figures a trial needs (docs/tuning.md,
"The runs").

So a trial's flight is the same flight as the campaign row with the same parameters: the
table built in the campaign's order (the paper preset, then the request's overrides, then
SIM_SEED), flown by `sitl.runners.offline.run_offline`, its metrics from
`protocol.results.flight_metrics`, and `diverged` as the campaign decides it (|a true angle|
> 60 deg or a non-finite state; a flight the vehicle would not fly). A run is a pure function
of its parameters and seed, so the same request always gives the same figures.
"""

from __future__ import annotations

from collections.abc import Sequence

from protocol.results import AXIS_NAMES, CHATTER_RMS, EFFORT_RMS, MAX_ABS_ERROR_TRUE_DEG
from protocol.scenario import Scenario
from sitl.studies.campaign.runner import RunRow, run_chunk, run_one
from sitl.studies.campaign.spec import RunSpec
from sitl.studies.tuning.problem import RunFigures, RunRequest


def _axes(row: RunRow, metric: str) -> tuple[float, float, float]:
    a, b, c = (row.value(metric, axis) for axis in AXIS_NAMES)
    return (a, b, c)


def figures_of(row: RunRow) -> RunFigures:
    """The figures of one campaign row (NaN where the row has no metric)."""
    return RunFigures(_axes(row, MAX_ABS_ERROR_TRUE_DEG), _axes(row, CHATTER_RMS), _axes(row, EFFORT_RMS),
                      row.diverged or not row.complete)


class OfflineRunner:
    """Flies RunRequests on one scenario as campaign runs; `runs` counts the flights flown."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.runs = 0

    def __call__(self, request: RunRequest) -> RunFigures:
        base = {k: v for k, v in request.overrides.items() if k != "SIM_SEED"}
        spec = RunSpec(run=self.runs, controller=request.controller, preset="paper", seed=request.seed)
        self.runs += 1
        return figures_of(run_one(spec, self.scenario, base))


class ChunkRunner:
    """Flies many RunRequests on one scenario at once as campaign runs
    (`sitl.studies.campaign.runner.run_chunk`): the batch stepper flies together every run it
    models (docs/batch.md), the offline runner the others; the figures are the same as
    OfflineRunner's, float for float. `runs` counts the flights flown."""

    def __init__(self, scenario: Scenario, batch: bool = True) -> None:
        self.scenario = scenario
        self.batch = batch
        self.runs = 0

    def __call__(self, requests: Sequence[RunRequest]) -> list[RunFigures]:
        specs = [RunSpec(run=i, controller=r.controller, preset="paper", seed=r.seed,
                         varied=tuple((k, float(v)) for k, v in r.overrides.items() if k != "SIM_SEED"))
                 for i, r in enumerate(requests)]
        self.runs += len(specs)
        return [figures_of(row) for row in run_chunk(specs, self.scenario, {}, batch=self.batch)]
