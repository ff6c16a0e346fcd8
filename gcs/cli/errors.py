"""`gcs`'s exit codes and the errors its commands end with (gcs.cli.main reports each in one line)."""

from __future__ import annotations

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """Bad input: reported on stderr in one line with exit code 2."""


class FlightFailed(Exception):
    """The vehicle or the flight failed: reported on stderr with exit code 1."""


class FlightCutShort(FlightFailed):
    """A flight that armed and then failed (the vehicle stopped answering, ...): its table from
    the recording is still shown, marked not complete, and then the one line, exit code 1."""
