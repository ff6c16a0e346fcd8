"""A stop request that a signal handler may set (docs/architecture.md, "Timing and threads").

`threading.Event.set()` takes the event's lock; a signal handler that calls it runs on the
main thread between two bytecodes, possibly while that thread is already inside `set()`
(a second SIGTERM, or SIGINT then SIGTERM) or inside `wait()`, and then waits for ever on a
lock its own thread holds. `StopFlag` is a plain attribute, written and read under the GIL:
setting it never blocks, so it is safe in a handler, and the loops that poll it see it on
their next pass.
"""

from __future__ import annotations


class StopFlag:
    """set() from anywhere (a signal handler included); is_set() in the loops that stop on it."""

    __slots__ = ("_requested",)

    def __init__(self) -> None:
        self._requested = False

    def set(self) -> None:
        self._requested = True

    def is_set(self) -> bool:
        return self._requested
