"""The one exception tree of the log tools (reading, recovering, tlog import/export).

Writers (logio.writer, the GCS recorder, the onboard log) never raise these into their
caller's loop: they report write failures through an ``error`` attribute and a callback.
"""

from __future__ import annotations


class LogError(Exception):
    """Root of every error the log tools raise."""


class LogNotFoundError(LogError, FileNotFoundError):
    """The log file does not exist (also a FileNotFoundError, for callers that catch OSError)."""


class NotMcapError(LogError):
    """The file is not MCAP (wrong magic bytes at its start)."""


class TruncatedLogError(LogError):
    """The MCAP file ends early (a killed writer): no footer/summary, or nothing complete.

    The message says how to recover: ``gcs recover LOG.mcap`` (logio.recover.recover)
    rebuilds a valid indexed ``LOG.recovered.mcap`` from every whole chunk.
    """


class DamagedLogError(LogError):
    """A record inside an indexed MCAP file does not parse (bad bytes, bad CRC)."""


class TlogFormatError(LogError):
    """A tlog that is not a sequence of (8-byte big-endian timestamp, MAVLink frame)."""


def recover_hint(path: object) -> str:
    """The advice every truncation message ends with."""
    return f"`gcs recover {path}` rebuilds an indexed copy from every whole chunk"
