"""Session-wide fixtures. `offline_flight`: offline flights cached for the whole run, so the
closed-loop and regression tests share a flight instead of flying it twice. Imports stay
inside the fixture, so a test that does not use it does not load the simulator."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest


@pytest.fixture(scope="session")
def offline_flight() -> Callable[..., Any]:
    """fly(name, controller, preset="paper", seed=1, duration_s=None) -> offline_runs.OfflineFlight, cached."""
    from offline_runs import fly_offline

    cache: dict[tuple, Any] = {}

    def fly(name: str, controller: str, preset: str = "paper", seed: int = 1, duration_s: float | None = None):
        key = (name, controller, preset, seed, duration_s)
        if key not in cache:
            cache[key] = fly_offline(name, controller, preset, seed, duration_s)
        return cache[key]

    return fly
