"""The flights of one `sitl sim` command, flown one after another or side by side in processes.

`sitl sim --compare` flies one flight per controller; they share nothing (each its own
vehicle, its own onboard log), so they can fly in parallel worker processes. A worker runs
exactly what the sequential path runs (`fly_job`), so a flight's metrics, samples and log
bytes do not depend on the number of workers; only its wall time does (docs/architecture.md,
"The offline runner").

Results come back in the jobs' order: the caller prints each flight as soon as it and every
flight before it have landed.
"""

from __future__ import annotations

from collections.abc import Generator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from protocol.logschema import ONBOARD_TICK_HZ
from protocol.params import ParamStore
from protocol.scenario import Scenario
from runtime.workers import flight_pool
from sitl.runners.offline import OfflineRun, run_offline


@dataclass(frozen=True, slots=True)
class SimJob:
    """One offline flight: the scenario, the controller, its parameters, and where its onboard
    log goes (None: no log) with the log's metadata."""

    scenario: Scenario
    controller: str
    params: ParamStore
    log_path: Path | None = None
    log_metadata: Mapping[str, object] = field(default_factory=dict)
    log_rate_hz: int = ONBOARD_TICK_HZ  #: ticks per second the log keeps (--log-rate)
    compiled: bool = False  #: fly the compiled tick (sitl.vehicle.compiled; warmed up in the worker if not inherited)


def fly_job(job: SimJob) -> OfflineRun:
    """Fly one job (raises sitl.runners.offline.OfflineFlightError when the vehicle did not fly it).
    Its onboard log, if any, is closed whatever happens."""
    from sitl.onboard.log import OnboardLog

    if job.compiled:
        from sitl.vehicle import compiled as compiled_tick

        compiled_tick.warm_up()  # a forked worker has it from its parent already
    onboard = None
    if job.log_path is not None:
        onboard = OnboardLog(job.log_path, dict(job.log_metadata), background=False,
                             log_rate_hz=job.log_rate_hz)
    try:
        return run_offline(job.scenario, job.controller, job.params, on_tick=onboard.append if onboard else None,
                           compiled=job.compiled, on_run=onboard.append_run if onboard else None)
    finally:
        if onboard is not None:
            onboard.close()


def fly_jobs(jobs: Sequence[SimJob], workers: int) -> Generator[OfflineRun, None, None]:
    """The jobs' runs in the jobs' order, flown in up to `workers` processes (1: in this
    process, one after another). An OfflineFlightError of a job is raised when its turn comes;
    the jobs not started by then are cancelled."""
    workers = max(1, min(workers, len(jobs)))
    if workers == 1:
        for job in jobs:
            yield fly_job(job)
        return
    pool = flight_pool(workers)  # Ctrl-C: the parent waits for the flights in the air, cancels the rest
    try:
        futures = [pool.submit(fly_job, job) for job in jobs]
        for fut in futures:
            yield fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
