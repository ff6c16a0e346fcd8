"""The suite's one polling helper (no tests here): wait on a condition, never for a fixed time.

Every test that waits for something waits here, with a generous timeout (the machine may be
loaded: slow is never wrong, only a hang fails). tests/test_suite_rules.py counts the other
`time.sleep` calls of the suite: each is the behaviour under test (a silence, a stream's rate).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def wait_until(pred: Callable[[], object], timeout_s: float, poll_s: float = 0.02) -> bool:
    """pred() became truthy within timeout_s (checked once more at the deadline)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)  # sleep-ok: the poll interval of the suite's one polling helper
    return bool(pred())


def wait_for(what: str, value: Callable[[], T | None], timeout_s: float, poll_s: float = 0.02) -> T:
    """value()'s first truthy result within timeout_s; else AssertionError naming `what`."""
    got: list[T] = []

    def ready() -> bool:
        v = value()
        if v:
            got.append(v)
        return bool(v)

    if not wait_until(ready, timeout_s, poll_s):
        raise AssertionError(f"{what}: not within {timeout_s:g} s")
    return got[0]
