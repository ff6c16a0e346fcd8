"""Reading the MCAP logs from the GCS side: logio.reader and logio.columns (re-exported here,
see there for the functions and their errors) plus the typed ``/gcs/events`` reader.

``read_events`` gives (log_time_ns, event) with every event a gcs.events dataclass; a
record that is not one of the kinds (an older recording's free-form event, a damaged
one) is skipped and counted, never guessed (docs/architecture.md, "The logs").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from gcs.events import EventDecodeError, GcsEventBase, from_json
from logio.columns import ColumnsRead, read_columns, read_columns_detailed, read_series
from logio.reader import LogFile, LogReader, channel_counts, check_mcap_file, iter_messages, open_log, read_metadata
from logio.schema import schema_errors
from protocol.logschema import EVENTS_TOPIC

__all__ = ["ColumnsRead", "EventsRead", "LogFile", "LogReader", "channel_counts", "check_mcap_file",
           "iter_messages", "open_log", "read_columns", "read_columns_detailed", "read_events",
           "read_events_detailed", "read_metadata", "read_series", "schema_errors"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class EventsRead:
    """The typed events of a recording and how many /gcs/events records did not decode."""

    events: list[tuple[int, GcsEventBase]]
    undecodable: int


def read_events_detailed(source: str | Path | LogReader) -> EventsRead:
    """Every /gcs/events record as (log_time_ns, typed event), in log-time order."""
    events: list[tuple[int, GcsEventBase]] = []
    bad = 0
    for _, log_time, _, payload in iter_messages(source, EVENTS_TOPIC):
        try:
            events.append((log_time, from_json(payload)))
        except EventDecodeError:
            bad += 1
    return EventsRead(events, bad)


def read_events(source: str | Path | LogReader) -> list[tuple[int, GcsEventBase]]:
    """(log_time_ns, typed event) of every decodable /gcs/events record; the others are
    skipped (counted in read_events_detailed, and logged)."""
    got = read_events_detailed(source)
    if got.undecodable:
        logger.warning("%d /gcs/events record(s) are not a known event kind: skipped", got.undecodable)
    return got.events
