"""The progress bar of a headless flight, its event lines on stderr, and Ctrl-C (a flag read between waits)."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from typing import Any

from gcs.cli.output import say

#: how often the progress bar's link figures are computed, s
STATUS_PERIOD_S = 0.5


def shown(ev: Any) -> bool:
    """Events worth a line on stderr during a headless flight."""
    from gcs.events import (
        CommandFailed,
        FailsafeChanged,
        LinkFault,
        LinkLost,
        LinkRegained,
        ParamRefused,
        RecorderError,
        StatusText,
        VehicleFound,
        VehicleLost,
    )

    if isinstance(ev, StatusText):
        return ev.severity <= 4
    return isinstance(ev, (LinkLost, LinkRegained, LinkFault, CommandFailed, ParamRefused, RecorderError,
                           VehicleFound, FailsafeChanged, VehicleLost))


def link_status(session: Any) -> str:
    """The link's figures beside a progress bar."""
    h = session.health().link
    rtt = f"{h.rtt_p50_ms:.2f} ms" if h.rtt_p50_ms is not None else "-"
    return (f"sp {h.setpoint_rate_hz:5.0f}/s  tel {h.telemetry_rate_hz:5.1f}/s  rtt {rtt}  "
            f"loss {h.rx_loss_pct:.2f}%")


def event_lines(err: Any) -> Callable[[Any], None]:
    """A session's event callback: a line on stderr for each event worth one (`shown`)."""

    def on_event(ev: Any) -> None:
        if shown(ev):
            say(err, f"[{ev.kind}] {ev.text}")

    return on_event


def abort_interrupted(player: Any, unsubscribe: Callable[[], None]) -> None:
    """Ctrl-C: the flight aborted (its disarm sent) and waited for, its events no longer shown."""
    unsubscribe()  # stopping on purpose: nothing of the shutdown is news
    player.abort("interrupted")
    player.wait(5.0)


def show_progress(session: Any, player: Any, label: str, err: Any, quiet: bool, watch: Any = None) -> None:
    """The flight's progress bar until it ends; `watch()` is called every 0.1 s (the vehicle's watchdog)."""
    from rich.progress import BarColumn, Progress, TextColumn

    from runtime.stop_flag import StopFlag

    # Ctrl-C sets a flag that the loop below reads: KeyboardInterrupt is raised here, between
    # two waits, never inside a lock of the link, the recorder or the progress bar (where the
    # shutdown that follows could wait on it for ever)
    interrupted = StopFlag()
    previous = signal.signal(signal.SIGINT, lambda _sig, _frame: interrupted.set())
    unsubscribe = session.subscribe(event_lines(err))
    try:
        total = player.scenario.duration_s
        with Progress(TextColumn("{task.description}"), BarColumn(),
                      TextColumn("{task.completed:6.1f}/{task.total:g} s"), TextColumn("{task.fields[status]}"),
                      console=err, disable=quiet, transient=False) as bar:
            task = bar.add_task(label, total=total, status="")
            # the link's figures take a few ms of the GIL the streamer and the link share: twice a
            # second is enough for people, and none without a bar
            next_status = 0.0
            while not player.wait(0.1):
                if interrupted.is_set():
                    raise KeyboardInterrupt
                if watch is not None:
                    watch()
                if quiet:
                    continue
                now = time.monotonic()
                if now >= next_status:
                    next_status = now + STATUS_PERIOD_S
                    bar.update(task, completed=player.progress().scenario_time_s, status=link_status(session))
                else:
                    bar.update(task, completed=player.progress().scenario_time_s)
            if not quiet:
                bar.update(task, completed=player.progress().scenario_time_s, status=link_status(session))
        if interrupted.is_set():
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        abort_interrupted(player, unsubscribe)
        raise
    finally:
        signal.signal(signal.SIGINT, previous)
        unsubscribe()
