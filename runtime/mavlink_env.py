"""pymavlink's `mavutil` without its changes to the environment.

`pymavlink.mavutil` reads its MAVLink version and dialect from environment variables and
writes them: importing it sets `MAVLINK_DIALECT` (to "all" when absent), and a MAVLink 2
connection is chosen by `MAVLINK20` being set when the connection is made. A library that
leaves its process as it found it sets them only for those two moments and puts back what
was there (docs/architecture.md, "Timing and threads"):

- `mavutil()`: the module, imported (once) inside `mavlink2_environment()`;
- `mavlink2_environment()`: MAVLINK20=1 and MAVLINK_DIALECT=common inside the block, the
  previous values (or their absence) after it. Blocks of this process are serialised; another
  thread reading the environment meanwhile sees the two values, so keep the block short.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Iterator
from types import ModuleType

from runtime.imports import skipped_import

__all__ = ["MAVLINK2_ENVIRONMENT", "mavlink2_environment", "mavutil"]

#: what pymavlink's mavutil reads to pick MAVLink 2 and the common dialect
MAVLINK2_ENVIRONMENT = {"MAVLINK20": "1", "MAVLINK_DIALECT": "common"}

_lock = threading.RLock()


@contextlib.contextmanager
def mavlink2_environment() -> Iterator[None]:
    """MAVLINK2_ENVIRONMENT in os.environ inside the block; afterwards each variable as it was."""
    with _lock:
        saved = {name: os.environ.get(name) for name in MAVLINK2_ENVIRONMENT}
        os.environ.update(MAVLINK2_ENVIRONMENT)
        try:
            yield
        finally:
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value


#: what mavutil imports for PyInstaller's sake and never uses (MAVLink 1, every dialect: about 55 ms)
_UNUSED_BY_MAVUTIL = "pymavlink.dialects.v10.all"


def mavutil() -> ModuleType:
    """pymavlink.mavutil, imported inside mavlink2_environment() the first time.

    mavutil's import also imports the MAVLink 1 "all" dialect, inside a try that lets it be
    missing, only so PyInstaller bundles it: skipped for that import (runtime.imports), a later
    import imports it as usual."""
    module = sys.modules.get("pymavlink.mavutil")
    if module is not None:
        return module
    with skipped_import(_UNUSED_BY_MAVUTIL), mavlink2_environment():
        import pymavlink.mavutil
    imported: ModuleType = pymavlink.mavutil
    return imported
