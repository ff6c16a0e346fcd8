"""Flying a campaign's runs: local processes or a Dask cluster, rows kept in run order.

Both executors hand each finished chunk of rows to `on_rows`; `RowSink` writes runs.csv
in run order whatever order the chunks finish in, so one core, many cores and a cluster
give the same bytes; `RunsFile` is the campaign's own runs.csv, each row appended as it lands
(nothing finished is lost, whatever ends the process) and put in run order at the end. A stop
request (sitl.studies.campaign.cli turns Ctrl-C and SIGTERM into one) stops cleanly: the first
lets the runs in the air land, a second one stops at once; a worker that dies is replaced and
its runs flown again (docs/campaigns.md, "Running").
"""

from __future__ import annotations

import csv
import functools
import logging
import math
import os
import signal
import sys
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from protocol.scenario import Scenario
from runtime.stop_flag import TwoStageStop
from runtime.worker_pool import DIED, DONE, ERROR, ITEM, WorkerPool
from sitl.studies.campaign.runner import RunRow, batch_rows, csv_header, prime_batch, run_chunk, run_one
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


class OutputError(OSError):
    """A file of the campaign's --out folder cannot be written; the message says which and why."""


class RunsFile:
    """DIR/runs.csv as the campaign flies: `start(kept)` writes the header and the rows kept from
    before (--resume), in run order; `add(rows)` appends each row as it lands and flushes, so a
    campaign ended by anything, SIGKILL included, leaves every row it had finished (in the order
    they landed); `finish(rows)` writes it again in run order (a temporary file, then renamed:
    the old one stays whole if that fails). `written`: the rows the file is known to hold.
    OutputError on any write fault."""

    def __init__(self, path: Path, header: Sequence[str]) -> None:
        self.path = path
        self._header = list(header)
        self._stream: IO[str] | None = None
        self.written = 0

    def _fault(self, exc: OSError) -> OutputError:
        return OutputError(f"cannot write {self.path}: {exc.strerror or exc}")

    def _rewrite(self, rows: Sequence[RunRow]) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            with open(tmp, "w", encoding="utf-8", newline="") as f:
                w = csv.writer(f, lineterminator="\n")
                w.writerow(self._header)
                for r in sorted(rows, key=lambda r: r.run.run):
                    w.writerow(r.cells())
            os.replace(tmp, self.path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise self._fault(exc) from None
        self.written = len(rows)

    def start(self, kept: Sequence[RunRow]) -> None:
        self._rewrite(kept)
        try:
            self._stream = open(self.path, "a", encoding="utf-8", newline="")
        except OSError as exc:
            raise self._fault(exc) from None
        self._writer = csv.writer(self._stream, lineterminator="\n")

    def add(self, rows: Sequence[RunRow]) -> None:
        if self._stream is None:
            raise OutputError(f"{self.path}: not started")
        try:
            for r in rows:
                self._writer.writerow(r.cells())
            self._stream.flush()
        except OSError as exc:
            raise self._fault(exc) from None
        self.written += len(rows)

    def close(self) -> None:
        """Close the appended file (a write fault at close is ignored: `written` says what it holds)."""
        if self._stream is not None:
            stream, self._stream = self._stream, None
            try:
                stream.close()
            except OSError:
                pass

    def finish(self, rows: Sequence[RunRow]) -> None:
        self.close()
        self._rewrite(rows)


class ClusterError(OSError):
    """The Dask cluster cannot fly the runs (unreachable, or a worker failed a task); says why."""


@dataclass(frozen=True, slots=True)
class Outcome:
    """How the flying ended: every run done, or interrupted (Ctrl-C) with `done` of `total`."""

    done: int
    total: int
    interrupted: bool


#: how many times a run is flown in a worker that dies before its row is a failed one
MAX_ATTEMPTS = 2
#: how often the parent looks at its stop request and refreshes the progress, s
POLL_S = 0.2


def fly_rows(scenario: Scenario, base_params: Mapping[str, float], batch: bool,
             runs: Sequence[RunSpec]) -> Iterator[RunRow]:
    """A task's rows, each as soon as it is flown (a worker sends each one on): the runs the
    batch stepper flies first (together), then the others one by one (run_chunk's rows)."""
    logging.getLogger("sitl.link").setLevel(logging.WARNING)
    done = batch_rows(runs, scenario, base_params) if batch else {}
    for r in runs:
        if r.run in done:
            yield done[r.run]
    for r in runs:
        if r.run not in done:
            yield run_one(r, scenario, base_params)


def _died_text(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def run_local(runs: Sequence[RunSpec], scenario: Scenario, base_params: Mapping[str, float], workers: int,
              on_rows: Callable[[list[RunRow]], None], batch: bool = True, stop: TwoStageStop | None = None,
              say: Callable[[str], None] | None = None, idle: Callable[[], None] | None = None,
              fly: Callable[[Scenario, Mapping[str, float], bool, Sequence[RunSpec]], Iterable[RunRow]] = fly_rows,
              ) -> Outcome:
    """Fly the runs in `workers` forked processes (runtime.workers.WorkerPool, chunked; every
    row handed to on_rows as it lands); batch: the runs the batch stepper models are flown by
    it (docs/batch.md), else every run on the scalar path.

    stop: its first request stops the flying once the runs in the air have landed (no new one
    starts), `stop.now` at once (the workers killed; their runs are not rows). A worker that
    dies is replaced and the runs of its task not yet returned are flown again, one per task;
    a run whose worker died MAX_ATTEMPTS times is a failed row. say: one line for people (a
    worker died); idle: called every POLL_S while waiting. A KeyboardInterrupt (no signal
    handler installed) stops at once. fly: what a worker runs for a task (fly_rows)."""
    stop = stop if stop is not None else TwoStageStop()
    base = dict(base_params)
    chunks = chunked(runs, workers)
    if not chunks:
        return Outcome(0, 0, False)
    if batch:
        prime_batch(runs, scenario, base)  # the forked workers inherit the compiled tick and the tapes
    queue: deque[list[RunSpec]] = deque(chunks)
    in_hand: dict[int, list[RunSpec]] = {}  # task -> its runs not returned yet
    attempts: dict[int, int] = {}
    next_key = 0
    done = 0
    stopping = False
    pool = WorkerPool(min(workers, len(chunks)), functools.partial(fly, scenario, base, batch))
    try:
        while queue or in_hand:
            if stop.now:
                break
            if stop.soft and not stopping:
                stopping = True
                pool.stop_tasks()
            if stopping and not in_hand:
                break
            while not stopping and queue and pool.idle():
                task = queue.popleft()
                in_hand[next_key] = list(task)
                pool.submit(next_key, task)
                next_key += 1
            for ev in pool.events(POLL_S):
                left = in_hand.get(ev.key, [])
                if ev.kind == ITEM:
                    row: RunRow = ev.value
                    left[:] = [r for r in left if r.run != row.run.run]
                    done += 1
                    on_rows([row])
                elif ev.kind == DONE:
                    in_hand.pop(ev.key, None)  # runs left in it: the task was stopped
                elif ev.kind == ERROR:
                    in_hand.pop(ev.key, None)
                    rows = [RunRow(r, None, False, False, (str(ev.value),), f"the worker raised {ev.value}")
                            for r in left]
                    done += len(rows)
                    on_rows(rows)
                elif ev.kind == DIED:
                    in_hand.pop(ev.key, None)
                    why = _died_text(ev.value)
                    again: list[RunSpec] = []
                    failed: list[RunRow] = []
                    for r in left:
                        attempts[r.run] = attempts.get(r.run, 0) + 1
                        if len(left) == 1 and attempts[r.run] >= MAX_ATTEMPTS:
                            failed.append(RunRow(r, None, False, False, (), f"its worker process died "
                                                 f"{attempts[r.run]} times ({why})"))
                        else:
                            again.append(r)
                    if say is not None and left:
                        said = (f"run {left[0].run}" if len(left) == 1
                                else f"runs {', '.join(str(r.run) for r in left)}")
                        fate = ("flown again" if again and not stopping and not stop.now
                                else "a failed row" if failed else "not flown")
                        say(f"campaign: a worker process died ({why}) flying {said}: {fate}; "
                            "a new worker took its place")
                    if not stopping:
                        queue.extendleft([r] for r in reversed(again))
                    if failed:
                        done += len(failed)
                        on_rows(failed)
            if idle is not None:
                idle()
    except KeyboardInterrupt:
        stop.request("Ctrl-C", now=True)
    finally:
        pool.close(kill=stop.now or bool(in_hand))
    return Outcome(done, len(runs), stop.soft)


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
                 clock: Callable[[], float] = time.monotonic, tty: bool | None = None, already: int = 0) -> None:
        self.total = total
        #: runs finished, the `already` finished before this process (--resume) included
        self.done = already
        self._already = already
        self.diverged = 0
        self._stream = stream if stream is not None else sys.stderr
        self._clock = clock
        self._t0 = clock()
        self._next_tenth = 1
        while total and self._next_tenth <= 10 and already * 10 >= self._next_tenth * total:
            self._next_tenth += 1  # the tenths passed before this process are not said again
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
                                     console=Console(file=self._stream), transient=False,
                                     auto_refresh=False)  # no thread of its own: workers are forked later
            self._bar.start()
            self._task = self._bar.add_task("runs", total=self.total, div=0, completed=self.done)
            self._bar.refresh()
        return self

    def refresh(self) -> None:
        """Redraw the bar (elapsed time moves on between rows); nothing off a terminal."""
        if self._bar is not None:
            self._bar.refresh()

    def say(self, text: str) -> None:
        """One line for people, above the bar on a terminal."""
        if self._bar is not None:
            self._bar.console.print(text, markup=False, highlight=False)
            self._bar.refresh()
        else:
            self._stream.write(text + "\n")
            self._stream.flush()

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()

    def add(self, rows: Sequence[RunRow]) -> None:
        self.done += len(rows)
        self.diverged += sum(1 for r in rows if r.diverged)
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done, div=self.diverged)
            self._bar.refresh()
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
        flown = self.done - self._already
        eta = elapsed / flown * (self.total - self.done) if flown > 0 else math.nan
        pct = 100.0 * self.done / self.total if self.total else 100.0
        return (f"campaign: {self.done}/{self.total} runs ({pct:.0f} %), {self.diverged} diverged, "
                f"{_hms(elapsed)} elapsed, ETA {_hms(eta)}")


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"
