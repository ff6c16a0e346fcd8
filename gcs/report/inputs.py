"""The report's inputs: which files are GCS recordings and which onboard logs, each counted once.

A file is told by its channels: `/mavlink/...` or `/gcs/events` make a GCS recording,
`/fc/control` an onboard log; either kind may be given anywhere. A file given twice
counts once, and so does a recording given with its `gcs recover` copy beside it
(`X.recovered.mcap` next to `X.mcap`): the original when it is intact, the recovered
copy otherwise; an original cut short (no footer) with its recovered copy beside it is
read through the copy even when only the original is named.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gcs.logread import channel_counts, check_mcap_file, open_log
from logio.errors import LogError
from protocol.logschema import EVENTS_TOPIC, TOPIC_CONTROL

KIND_RECORDING = "gcs"
KIND_ONBOARD = "onboard"
RECOVERED_SUFFIX = ".recovered.mcap"


class ReportError(LogError):
    """The report cannot be made (no inputs, unusable output folder...)."""


class UnknownLogError(ReportError):
    """An MCAP file that is neither a GCS recording nor an onboard log."""


@dataclass(frozen=True, slots=True)
class LogInput:
    path: Path
    kind: str  #: KIND_RECORDING | KIND_ONBOARD


def classify(path: Path) -> LogInput:
    """The kind of one log (LogError subclasses for a missing, non-MCAP or truncated file)."""
    with open_log(path) as log:
        topics = set(log.channels) | set(channel_counts(log))
    if TOPIC_CONTROL in topics:
        return LogInput(path, KIND_ONBOARD)
    if any(t.startswith("/mavlink/") for t in topics) or EVENTS_TOPIC in topics:
        return LogInput(path, KIND_RECORDING)
    raise UnknownLogError(f"{path}: an MCAP file, but neither a GCS recording (/mavlink/... channels) "
                          f"nor an onboard log ({TOPIC_CONTROL}); channels: {', '.join(sorted(topics)) or 'none'}")


def _original_of(path: Path) -> Path:
    name = path.name
    if name.endswith(RECOVERED_SUFFIX):
        return path.with_name(name[: -len(RECOVERED_SUFFIX)] + ".mcap")
    return path


def _recovered_of(path: Path) -> Path:
    return path.with_name(path.name[: -len(".mcap")] + RECOVERED_SUFFIX) if path.name.endswith(".mcap") else path


def _intact(path: Path) -> bool:
    try:
        return check_mcap_file(path)[1]
    except LogError:
        return False


def select_inputs(paths: list[Path]) -> tuple[list[LogInput], list[str]]:
    """The inputs to read, in the order given, and notes on the files counted once.

    Every chosen file is opened and classified here, before anything is written.
    """
    groups: dict[Path, list[Path]] = {}
    for p in paths:
        key = _original_of(Path(p)).resolve()
        group = groups.setdefault(key, [])
        if all(q.resolve() != Path(p).resolve() for q in group):
            group.append(Path(p))
    chosen: list[Path] = []
    notes: list[str] = []
    for group in groups.values():
        originals = [p for p in group if not p.name.endswith(RECOVERED_SUFFIX)]
        recovered = [p for p in group if p.name.endswith(RECOVERED_SUFFIX)]
        if originals and recovered:
            if _intact(originals[0]):
                chosen.append(originals[0])
                notes.append(f"{recovered[0].name}: the recovered copy of {originals[0].name}, which is intact; "
                             "counted once, from the original")
            else:
                chosen.append(recovered[0])
                notes.append(f"{originals[0].name}: cut short (no footer); read through its recovered copy "
                             f"{recovered[0].name}")
        elif originals:
            p = originals[0]
            twin = _recovered_of(p)
            if p.exists() and not _intact(p) and twin.exists() and _intact(twin):
                chosen.append(twin)
                notes.append(f"{p.name}: cut short (no footer); read through its recovered copy {twin.name}")
            else:
                chosen.append(p)
        else:
            chosen.append(recovered[0])
    return [classify(p) for p in chosen], notes
