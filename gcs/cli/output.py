"""What `gcs fly` and `gcs compare` show: the runs read back from the recordings, their tables, the
JSON document (--json), and the text for people on stderr."""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def err_console() -> Any:
    from rich.console import Console

    return Console(stderr=True, soft_wrap=True)


def say(err: Any, text: str) -> None:
    """Text for people on stderr: each line made safe (a vehicle's words may hold escape sequences), no markup."""
    from protocol.text_safety import safe_text

    err.print("\n".join(safe_text(line, max_chars=2000) for line in text.split("\n")), markup=False,
              highlight=False)


def runs_from_recording(path: Path) -> list:
    """The runs (protocol.results.RunResult, source "telemetry") of every flight in a recording,
    computed by gcs.flights, as `gcs report` computes them."""
    from gcs.flights import SOURCE_TELEMETRY, flight_result
    from gcs.report.recording import flights_from_recording

    return [flight_result(f, SOURCE_TELEMETRY) for f in flights_from_recording(path)]


def error_stats(run: Any) -> Any:
    from protocol.metrics import ErrorStats
    from protocol.results import MAX_ABS_ERROR_DEG, RMS_ERROR_DEG

    def axes(name: str) -> tuple[float, float, float]:
        v = run.metrics.get(name)
        vals = v.as_tuple() if v is not None else (None, None, None)
        return tuple(float("nan") if x is None else float(x) for x in vals)  # type: ignore[return-value]

    return ErrorStats(axes(MAX_ABS_ERROR_DEG), axes(RMS_ERROR_DEG), run.metrics.samples)


def onboard_max_deg(sitl: Any, run: Any) -> tuple[float, float, float] | None:
    """The onboard log's max |error| per axis of the last flight, when the run's table rests on sparse
    telemetry and the embedded SITL's log is at hand (the child is stopped first: its log is closed)."""
    from protocol.metrics import sparse_telemetry_note

    if sitl is None or not sparse_telemetry_note(run.metrics.samples, run.armed_s):
        return None
    from gcs.flights import SOURCE_ONBOARD, flight_result
    from gcs.report.onboard import flights_from_onboard
    from protocol.results import MAX_ABS_ERROR_DEG

    sitl.stop()
    logs = sitl.onboard_logs()
    try:
        flights = flights_from_onboard(logs[-1], truth=False) if logs else []  # the estimate's error only
    except Exception:  # noqa: BLE001 - an onboard log that cannot be read: the note goes without its figure
        return None
    if not flights:
        return None
    v = flight_result(flights[-1], SOURCE_ONBOARD).metrics.get(MAX_ABS_ERROR_DEG)
    vals = [x for x in (v.as_tuple() if v is not None else ()) if x is not None]
    if len(vals) != 3:
        return None
    return (float(vals[0]), float(vals[1]), float(vals[2]))


def sparse_note(run: Any) -> str:
    """The sparse-telemetry note of a run (protocol.metrics.sparse_telemetry_note; '' when dense)."""
    from protocol.metrics import sparse_telemetry_note

    return sparse_telemetry_note(run.metrics.samples, run.armed_s)


def format_run_table(run: Any, title: str = "", onboard_max_deg: tuple[float, float, float] | None = None) -> str:
    """Max |error| and RMS per axis of one run, degrees; a note beside it when it rests on sparse
    telemetry (protocol.metrics.sparse_telemetry_note), with the onboard log's figure when given."""
    from protocol.metrics import sparse_telemetry_note
    from protocol.results import AXIS_NAMES

    st = error_stats(run)
    lines = [title] if title else []
    lines.append(f"{'Axis':<8}{'max |e| (deg)':>15}{'RMS (deg)':>12}")
    for ax, name in enumerate(AXIS_NAMES):
        lines.append(f"{name:<8}{_f(st.max_deg[ax]):>15}{_f(st.rms_deg[ax]):>12}")
    lines.append(f"({st.samples} ATTITUDE samples over {run.armed_s:g} s since arming"
                 f"{'' if run.complete else '; the flight did not complete'})")
    note = sparse_telemetry_note(st.samples, run.armed_s, onboard_max_deg=onboard_max_deg)
    if note:
        lines.append(f"note: {note}")
    if run.faults:
        lines.append(faults_text(run))
    return "\n".join(lines)


def faults_text(run: Any) -> str:
    """A run's faults (protocol.results.Fault), one a line, and the notes its telemetry gaps put beside the figures."""
    lines = ["faults (the figures above do not show them):"]
    lines += [f"  {f.describe()}" for f in run.faults]
    lines += [f"  note: {n}" for n in run.notes if n.startswith("telemetry gap")]
    return "\n".join(lines)


def _f(x: float) -> str:
    return "n/a" if x != x else f"{x:.3f}"


def write_results(args: argparse.Namespace, runs: list, human: str, err: Any) -> None:
    """--json: the document on stdout and the human text on stderr; else the text on stdout."""
    if args.json:
        from protocol.results import results_document

        say(err, human)
        sys.stdout.write(results_document(runs) + "\n")
    else:
        sys.stdout.write(human + "\n")


@contextlib.contextmanager
def recording_folder(args: argparse.Namespace) -> Iterator[Path]:
    """The folder recordings go to: --log-dir, or with --no-record a temporary one removed after."""
    if args.no_record:
        with tempfile.TemporaryDirectory(prefix="gcs-norecord-") as tmp:
            yield Path(tmp)
    else:
        folder = Path(args.log_dir)
        folder.mkdir(parents=True, exist_ok=True)
        yield folder
