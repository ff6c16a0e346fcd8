"""An import that a dependency makes for nothing, skipped without changing the process.

`skipped_import(name)`: inside the block, the module `name` is marked missing in `sys.modules`
(the import system's "not here"), so an import of it (or of anything under it) raises
ImportError at once; a dependency that imports it inside a try goes on without it. After the
block the mark is taken away, so a later import imports the module as usual. A process that has
the module already is left as it is. Used where the import is a dependency's, costs tens to
hundreds of milliseconds and is never used (docs/architecture.md, "Timing and threads").
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

__all__ = ["skipped_import"]


@contextlib.contextmanager
def skipped_import(name: str) -> Iterator[None]:
    """`name` missing for the imports made inside the block (unless this process has it already)."""
    if name in sys.modules:
        yield
        return
    sys.modules[name] = None  # type: ignore[assignment]  # the import system's "not here"
    try:
        yield
    finally:
        if name in sys.modules and sys.modules[name] is None:
            del sys.modules[name]
