"""Helpers for the TUI's tests and benchmark: a SITL child (gcs.embedded, the one launcher) and
waiting in Pilot on real conditions."""

from __future__ import annotations

import asyncio
import functools
import os
import time

from gcs.embedded import EmbeddedSitl


def start_sitl(lockstep: bool = True, extra: tuple[str, ...] = (), timeout_s: float = 20.0) -> EmbeddedSitl:
    """A started SITL child (`python -m sitl --listen 127.0.0.1:0 --no-log [--lockstep]`); stop() it."""
    return EmbeddedSitl(lockstep=lockstep, log_dir=None, extra_args=extra, start_timeout_s=timeout_s).start()


async def wait_for(pilot, predicate, timeout_s: float = 10.0, step_s: float = 0.05, what: str = "condition") -> float:
    """Let the app run until predicate() is true; returns the seconds it took (AssertionError on timeout)."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        await pilot.pause(step_s)
    if os.environ.get("TUI_TEST_TIMING"):
        print(f"[wait_for] {what}: {time.monotonic() - t0:.2f} s", flush=True)
    return time.monotonic() - t0


async def settle(pilot, seconds: float) -> None:
    await asyncio.sleep(seconds)
    await pilot.pause()


def async_test(fn):
    """Run an async test function with asyncio.run (no pytest plugin needed); fixtures still apply."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        return asyncio.run(fn(*args, **kwargs))

    return wrapper
