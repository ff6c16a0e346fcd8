"""Session-wide fixtures. `offline_flight`: offline flights cached for the whole run, so the
closed-loop and regression tests share a flight instead of flying it twice, and flown side by
side ahead of a module's cases by `prefetch` (offline_runs.OfflineFlights). Imports stay inside
the fixture, so a test that does not use it does not load the simulator."""

from __future__ import annotations

from typing import Any

import pytest


@pytest.fixture(scope="session")
def offline_flight() -> Any:
    from offline_runs import OfflineFlights

    return OfflineFlights()
