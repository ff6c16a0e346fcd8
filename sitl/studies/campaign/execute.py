"""Flying a campaign's runs: local processes or a Dask cluster, rows kept in run order.

Both executors hand each finished chunk of rows to `on_rows`; `RowSink` writes runs.csv
in run order whatever order the chunks finish in, so one core, many cores and a cluster
give the same bytes. Ctrl-C (KeyboardInterrupt in the caller's thread) stops cleanly: no
new chunk starts, the chunks already running finish, and their rows are kept
(docs/campaigns.md, "Running").
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import math
import sys
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import IO, Any

from protocol.scenario import Scenario
from runtime.workers import flight_pool
from sitl.studies.campaign.runner import RunRow, csv_header, prime_batch, run_chunk
from sitl.studies.campaign.spec import RunSpec

#: at most this many runs in one task (a worker's share between two reports)
MAX_CHUNK = 8


def chunked(runs: Sequence[RunSpec], workers: int) -> list[list[RunSpec]]:
    """Runs split into tasks of consecutive runs: about four tasks per worker, at most MAX_CHUNK runs each."""
    size = max(1, min(MAX_CHUNK, math.ceil(len(runs) / max(1, workers * 4))))
    return [list(runs[i:i + size]) for i in range(0, len(runs), size)]


class RowSink:
    """Writes rows to runs.csv in run order: a row waits until every row before it is written.
    `close()` writes what is still waiting (after an interruption: the rows beyond a gap), in order."""

    def __init__(self, stream: IO[str], varied_names: Sequence[str], runs: Sequence[RunSpec]) -> None:
        self._writer = csv.writer(stream, lineterminator="\n")
        self._stream = stream
        self._order = [r.run for r in runs]
        self._next = 0
        self._waiting: dict[int, RunRow] = {}
        self.rows: dict[int, RunRow] = {}
        self._writer.writerow(csv_header(varied_names))
        stream.flush()

    def add(self, rows: Sequence[RunRow]) -> None:
        for row in rows:
            self.rows[row.run.run] = row
            self._waiting[row.run.run] = row
        wrote = False
        while self._next < len(self._order) and self._order[self._next] in self._waiting:
            self._writer.writerow(self._waiting.pop(self._order[self._next]).cells())
            self._next += 1
            wrote = True
        if wrote:
            self._stream.flush()

    def close(self) -> None:
        for k in sorted(self._waiting):
            self._writer.writerow(self._waiting[k].cells())
        self._waiting.clear()
        self._stream.flush()


class ClusterError(OSError):
    """The Dask cluster cannot fly the runs (unreachable, or a worker failed a task); says why."""


@dataclass(frozen=True, slots=True)
class Outcome:
    """How the flying ended: every run done, or interrupted (Ctrl-C) with `done` of `total`."""

    done: int
    total: int
    interrupted: bool


def run_local(runs: Sequence[RunSpec], scenario: Scenario, base_params: Mapping[str, float], workers: int,
              on_rows: Callable[[list[RunRow]], None], batch: bool = True) -> Outcome:
    """Fly the runs in `workers` processes (ProcessPoolExecutor, chunked); batch: the runs the
    batch stepper models are flown by it (docs/batch.md), else every run on the scalar path."""
    chunks = chunked(runs, workers)
    base = dict(base_params)
    if batch:
        prime_batch(runs, scenario, base)  # the forked workers inherit the compiled tick and the tapes
    pool = flight_pool(workers)
    futures = [pool.submit(run_chunk, c, scenario, base, batch) for c in chunks]
    seen: set[int] = set()
    done = 0
    try:
        for fut in cf.as_completed(futures):
            rows = fut.result()
            seen.add(id(fut))
            done += len(rows)
            on_rows(rows)
    except KeyboardInterrupt:
        pool.shutdown(wait=True, cancel_futures=True)  # running chunks finish; their rows are kept
        for f in futures:
            if id(f) not in seen and f.done() and not f.cancelled() and f.exception() is None:
                rows = f.result()
                done += len(rows)
                on_rows(rows)
        return Outcome(done, len(runs), True)
    pool.shutdown(wait=True)
    return Outcome(done, len(runs), False)


def run_dask(runs: Sequence[RunSpec], scenario: Scenario, base_params: Mapping[str, float], address: str,
             on_rows: Callable[[list[RunRow]], None], connect_timeout_s: float = 20.0,
             batch: bool = True) -> Outcome:
    """Fly the runs on the Dask distributed cluster at `address` (tcp://HOST:PORT). Its workers
    must import this project (installed in their Python environment). ClusterError if the
    scheduler is unreachable or a worker fails a task."""
    from distributed import Client, as_completed

    try:
        client = Client(address, timeout=connect_timeout_s)
    except (OSError, TimeoutError) as exc:
        raise ClusterError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    try:
        threads = max(1, sum(client.nthreads().values()))
        chunks = chunked(runs, threads)
        base = dict(base_params)
        scen = client.scatter(scenario, broadcast=True)
        token = uuid.uuid4().hex[:12]  # task names only; the rows do not depend on it
        futures = [client.submit(run_chunk, c, scen, base, batch, key=f"campaign-{token}-{c[0].run}")
                   for c in chunks]
        seen: set[str] = set()
        done = 0
        try:
            for fut in as_completed(futures):
                try:
                    rows = fut.result()
                except Exception as exc:  # raised on a remote worker: name it in one line
                    client.cancel(futures)
                    raise ClusterError(f"a Dask worker failed a task: {type(exc).__name__}: {exc} (is the project "
                                       "installed in every worker's Python environment?)") from None
                seen.add(fut.key)
                done += len(rows)
                on_rows(rows)
        except KeyboardInterrupt:
            finished = [f for f in futures if f.key not in seen and f.status == "finished"]
            client.cancel([f for f in futures if f.key not in seen and f.status != "finished"])
            for rows in client.gather(finished, errors="skip"):
                done += len(rows)
                on_rows(rows)
            return Outcome(done, len(runs), True)
        return Outcome(done, len(runs), False)
    finally:
        client.close()


class Progress:
    """Progress on stderr: a bar with the ETA on a terminal (rich), else one line every 10 %.
    clock: seconds, monotonic (injected so tests can drive it)."""

    def __init__(self, total: int, stream: IO[str] | None = None,
                 clock: Callable[[], float] = time.monotonic, tty: bool | None = None) -> None:
        self.total = total
        self.done = 0
        self.diverged = 0
        self._stream = stream if stream is not None else sys.stderr
        self._clock = clock
        self._t0 = clock()
        self._next_tenth = 1
        self._tty = self._stream.isatty() if tty is None else tty
        self._bar: Any = None
        self._task: Any = None

    def __enter__(self) -> Progress:
        if self._tty:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )
            from rich.progress import Progress as RichProgress

            self._bar = RichProgress(TextColumn("campaign"), BarColumn(), MofNCompleteColumn(),
                                     TextColumn("{task.fields[div]} diverged"), TimeElapsedColumn(),
                                     TextColumn("ETA"), TimeRemainingColumn(),
                                     console=Console(file=self._stream), transient=False)
            self._bar.start()
            self._task = self._bar.add_task("runs", total=self.total, div=0)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()

    def add(self, rows: Sequence[RunRow]) -> None:
        self.done += len(rows)
        self.diverged += sum(1 for r in rows if r.diverged)
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done, div=self.diverged)
            return
        crossed = False
        while self.total and self._next_tenth <= 10 and self.done * 10 >= self._next_tenth * self.total:
            self._next_tenth += 1
            crossed = True
        if crossed:
            self._stream.write(self.line() + "\n")
            self._stream.flush()

    def line(self) -> str:
        """`campaign: 40/400 runs (10 %), 2 diverged, 0:01:23 elapsed, ETA 0:12:27`."""
        elapsed = self._clock() - self._t0
        eta = elapsed / self.done * (self.total - self.done) if self.done else math.nan
        pct = 100.0 * self.done / self.total if self.total else 100.0
        return (f"campaign: {self.done}/{self.total} runs ({pct:.0f} %), {self.diverged} diverged, "
                f"{_hms(elapsed)} elapsed, ETA {_hms(eta)}")


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"
