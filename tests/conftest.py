"""Session-wide fixtures. `offline_flight`: offline flights cached for the whole run, so the
closed-loop and regression tests share a flight instead of flying it twice, and flown side by
side ahead of a module's cases by `prefetch` (offline_runs.OfflineFlights). Imports stay inside
the fixture, so a test that does not use it does not load the simulator.

The suite runs many real-time vehicles at once on two cores, so the SITLs it starts (its own and
those the README's commands start) sleep to their deadlines instead of spinning the last 200 us
of each millisecond: `RDCDRC_SPIN_US=0` (runtime.realtime.SPIN_ENV) unless the caller set it.
No test asserts timing; the benchmarks keep the default spin."""

from __future__ import annotations

import os
import signal
import sys
from typing import Any

import pytest


def pytest_configure(config: pytest.Config) -> None:
    from runtime.blas import BLAS_THREADS_ENV
    from runtime.realtime import SPIN_ENV

    os.environ.setdefault(SPIN_ENV, "0")
    # the workers and every process they start load numpy with one OpenBLAS thread, as the
    # entry points do (runtime/blas.py): 0.1 s of CPU less at each start
    os.environ.setdefault(BLAS_THREADS_ENV, "1")
    # A machine that sets PYTHONDONTWRITEBYTECODE makes every process the suite starts (SITLs,
    # ground stations, workers) compile the project's sources again: 0.14 s of CPU a SITL start
    # (0.41 s -> 0.27 s). The suite's processes keep the bytecode, in the usual
    # __pycache__ folders (ignored by git).
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    sys.dont_write_bytecode = False
    # Started in the background by a shell without job control (`pytest ... &`, nohup), the run
    # inherits SIGINT ignored, and so would every process it starts: the tests that press Ctrl-C
    # (SIGINT to a child's process group) would see it ignored. A caught SIGINT is reset to the
    # default on exec, so the children start as a terminal's would.
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    # The compiled tick (sitl/vehicle/compiled.py) is built once on a fresh checkout (the
    # ahead-of-time module, about 14 s of CPU, sitl/numerics/aot.py) and kept beside its sources:
    # built here, in the run's first process, so the SITLs the workers start load it instead of
    # waiting on one another's build.
    if not hasattr(config, "workerinput"):
        from sitl.vehicle import compiled as compiled_tick

        if compiled_tick.available() is None:
            compiled_tick.warm_up(build="wait")


@pytest.fixture(scope="session")
def offline_flight() -> Any:
    from offline_runs import OfflineFlights

    return OfflineFlights()
