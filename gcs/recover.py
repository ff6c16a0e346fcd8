"""``gcs recover LOG.mcap``: logio.recover, as the GCS code imports it (see there)."""

from __future__ import annotations

from logio.recover import RecoverResult, recover, recovered_path

__all__ = ["RecoverResult", "recover", "recovered_path"]
