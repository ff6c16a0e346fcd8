"""The log tools' exceptions, as the GCS code imports them: logio.errors is the one tree
(docs/architecture.md, "The logs"); this module only re-exports it."""

from __future__ import annotations

from logio.errors import (
    DamagedLogError,
    LogError,
    LogNotFoundError,
    NotMcapError,
    TlogFormatError,
    TruncatedLogError,
)

__all__ = ["DamagedLogError", "LogError", "LogNotFoundError", "NotMcapError", "TlogFormatError",
           "TruncatedLogError"]
