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


class TwoStageStop:
    """Stop requests that come in two stages (docs/campaigns.md, "Running"): the first asks to
    stop once the work in hand is done (`soft`), a second one, or one made with now=True
    (SIGTERM), to stop at once (`now`). Like StopFlag, safe to call from a signal handler."""

    __slots__ = ("_count", "_now", "reason")

    def __init__(self) -> None:
        self._count = 0
        self._now = False
        #: what asked first ("" = nothing yet): e.g. "Ctrl-C", "SIGTERM", "a write error"
        self.reason = ""

    def request(self, reason: str, now: bool = False) -> int:
        """One more request; returns how many there have been."""
        self._count += 1
        self._now = self._now or now
        if not self.reason:
            self.reason = reason
        return self._count

    @property
    def soft(self) -> bool:
        return self._count >= 1

    @property
    def now(self) -> bool:
        return self._now or self._count >= 2
