"""Flights side by side (`gcs compare --lockstep` on embedded SITLs): one SITL child, one session and
one recording a flight, each flight on its own thread, as `sitl sim --compare` flies its runs.

Each flight is the one `gcs fly` flies (gcs.cli.vehicle.fly_one; its SITL writes its own onboard
log); only its progress is followed here instead of by gcs.cli.progress.show_progress, which needs
the main thread (it owns SIGINT): the flight threads hand their players to a `ProgressBoard`, and
the main thread shows one bar a flight, runs the vehicles' watchdogs and turns Ctrl-C into an
abort of every flight (each thread then raises KeyboardInterrupt through its own clean-up, and
the command does once they are all done).
"""

from __future__ import annotations

import argparse
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.cli.inputs import FlightInputs
from gcs.cli.progress import STATUS_PERIOD_S, abort_interrupted, event_lines, link_status
from gcs.cli.vehicle import flight_metadata, fly_one, vehicle_session
from runtime.stop_flag import StopFlag

#: how often the main thread updates the bars and runs the watchdogs, s (show_progress's own)
POLL_S = 0.1


@dataclass
class SideFlight:
    """One flight of the side-by-side set: its controller, SITL child and recording; after it,
    whether its recording is whole, or what it ended with (an exception, re-raised by the caller)."""

    controller: str
    sitl: Any
    path: Path
    recorded: bool = False
    error: BaseException | None = None


@dataclass
class _Followed:
    session: Any
    player: Any
    label: str
    watch: Callable[[], Any]
    slot: int
    done: bool = False
    shown_last: bool = False


@dataclass
class ProgressBoard:
    """The bars of the flights in flight (see the module docstring)."""

    err: Any
    quiet: bool
    #: set from the SIGINT handler (a flag, nothing that takes a lock)
    interrupted: StopFlag = field(default_factory=StopFlag)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _followed: list[_Followed] = field(default_factory=list)
    _finished: threading.Event = field(default_factory=threading.Event)

    def follow(self, session: Any, player: Any, label: str, watch: Callable[[], Any], slot: int = 0) -> None:
        """A flight thread: until its player ends (fly_one's progress; `slot`: its bar, in the flights'
        order); KeyboardInterrupt once the main thread says Ctrl-C (the flight aborted first, as
        show_progress does)."""
        unsubscribe = session.subscribe(event_lines(self.err))
        entry = _Followed(session, player, label, watch, slot)
        with self._lock:
            self._followed.append(entry)
        try:
            while not player.wait(POLL_S):
                if self.interrupted.is_set():
                    raise KeyboardInterrupt
            if self.interrupted.is_set():
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            abort_interrupted(player, unsubscribe)
            raise
        finally:
            unsubscribe()
            entry.done = True

    def flight_ended(self) -> None:
        """A flight thread is over (however it ended): the main thread looks again."""
        self._finished.set()

    def run(self, threads: Sequence[threading.Thread], total_s: float) -> None:
        """The main thread, until every flight thread is over: the bars, the watchdogs, Ctrl-C."""
        from rich.progress import BarColumn, Progress, TextColumn

        previous = signal.signal(signal.SIGINT, lambda _sig, _frame: self.interrupted.set())
        try:
            with Progress(TextColumn("{task.description}"), BarColumn(),
                          TextColumn("{task.completed:6.1f}/{task.total:g} s"), TextColumn("{task.fields[status]}"),
                          console=self.err, disable=self.quiet, transient=False) as bar:
                # one bar a flight in the flights' order, shown once the flight flies
                tasks = [bar.add_task("", total=total_s, status="", visible=False) for _ in threads]
                next_status = 0.0
                while any(t.is_alive() for t in threads):
                    self._finished.wait(POLL_S)
                    self._finished.clear()
                    with self._lock:
                        followed = list(self._followed)
                    now = time.monotonic()
                    with_status = now >= next_status
                    if with_status:
                        next_status = now + STATUS_PERIOD_S
                    for f in followed:
                        if f.shown_last:
                            continue
                        done = f.done  # read once: the last update shows the flight as it ended
                        task = tasks[f.slot]
                        if not bar.tasks[f.slot].visible:
                            bar.update(task, description=f.label, visible=True)
                        if not done and not self.interrupted.is_set():
                            f.watch()
                        f.shown_last = done
                        if self.quiet:
                            continue
                        completed = f.player.progress().scenario_time_s
                        if with_status or done:
                            bar.update(task, completed=completed, status=link_status(f.session))
                        else:
                            bar.update(task, completed=completed)
        finally:
            signal.signal(signal.SIGINT, previous)


def fly_side_by_side(args: argparse.Namespace, inputs: FlightInputs, flights: Sequence[SideFlight],
                     err: Any) -> None:
    """Every flight at once, each on its own SITL (`flights`: spawned already, from the main thread);
    returns when all are over, each SideFlight saying how its flight went (the caller raises), or
    raises KeyboardInterrupt once they are if Ctrl-C came meanwhile."""
    board = ProgressBoard(err, args.no_progress)

    def fly(flight: SideFlight, slot: int) -> None:
        def follow(session: Any, player: Any, label: str, watch: Callable[[], Any]) -> None:
            board.follow(session, player, label, watch, slot)

        try:
            first = (flight.path, flight_metadata(args, inputs, flight.controller))
            with vehicle_session(args, inputs, first, err, flight.sitl) as session:
                flight.recorded = fly_one(session, args, inputs, flight.controller, flight.path, err, flight.sitl,
                                          follow=follow)
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread, which raises it
            flight.error = exc
        finally:
            board.flight_ended()

    threads = [threading.Thread(target=fly, args=(f, i), name=f"gcs-compare-{f.controller}", daemon=True)
               for i, f in enumerate(flights)]
    for t in threads:
        t.start()
    try:
        board.run(threads, inputs.scenario.duration_s)
    except BaseException:
        board.interrupted.set()  # the flights stop too (Ctrl-C before the handler, or the bars failed)
        raise
    finally:
        for t in threads:
            t.join()
    if board.interrupted.is_set():
        raise KeyboardInterrupt
