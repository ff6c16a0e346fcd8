"""Session-wide fixtures. `offline_flight`: offline flights cached for the whole run, so the
closed-loop and regression tests share a flight instead of flying it twice; `prefetch` flies
the flights a module is about to ask for side by side, one process per core (each flight is a
pure function of its inputs, so where it flew does not change it). Imports stay inside the
fixture, so a test that does not use it does not load the simulator."""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import Any

import pytest

#: (scenario, controller, preset, seed, duration_s or None)
FlightKey = tuple[str, str, str, int, float | None]


def _fly_key(key: FlightKey) -> Any:
    from offline_runs import fly_offline

    return fly_offline(*key)


class OfflineFlights:
    """fly(name, controller, preset="paper", seed=1, duration_s=None) -> offline_runs.OfflineFlight, cached."""

    def __init__(self) -> None:
        self._cache: dict[FlightKey, Any] = {}

    def __call__(self, name: str, controller: str, preset: str = "paper", seed: int = 1,
                 duration_s: float | None = None) -> Any:
        key = (name, controller, preset, seed, duration_s)
        if key not in self._cache:
            self._cache[key] = _fly_key(key)
        return self._cache[key]

    def prefetch(self, keys: Iterable[FlightKey]) -> None:
        """Fly the keys not cached yet, in spawned worker processes (spawn: this process has
        threads of earlier tests, which a fork would copy mid-state)."""
        import concurrent.futures as cf
        import multiprocessing as mp

        todo = list(dict.fromkeys(k for k in keys if k not in self._cache))
        workers = min(len(todo), os.cpu_count() or 1)
        if workers < 2:
            return  # one flight (or one core): flown when asked for
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            for key, flight in zip(todo, pool.map(_fly_key, todo)):
                self._cache[key] = flight


@pytest.fixture(scope="session")
def offline_flight() -> OfflineFlights:
    return OfflineFlights()


def selected_params(request: pytest.FixtureRequest, test_name: str) -> list[dict[str, Any]]:
    """The parameters of the selected (collected, not deselected) cases of `test_name` in the
    requesting module: what a module's prefetch fixture flies ahead."""
    return [item.callspec.params for item in request.session.items
            if getattr(item, "module", None) is request.module and getattr(item, "originalname", None) == test_name
            and hasattr(item, "callspec")]
