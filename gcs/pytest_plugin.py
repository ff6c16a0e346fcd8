"""The pytest plugin of rdcdrc (entry point `rdcdrc` in `pytest11`): a `vehicle` fixture.

    def test_step_is_tracked(vehicle):                 # an embedded lockstep SITL, RDCDRC, paper gains
        vehicle.arm()
        vehicle.fly_setpoints(lambda t_s: (0.1, 0.0, 0.0), duration_s=1.0)
        ...

    @pytest.mark.rdcdrc_vehicle(controller="pid", seed=3, params={"SIM_MASS": 1.1})
    def test_with_pid(vehicle): ...

The fixture is `gcs.script.vehicle(**options)` for one test, its logs (the flights' GCS
recordings and the SITL's onboard log) in the test's tmp_path under `vehicle/`. Options
come from the `rdcdrc_vehicle` marker (any keyword of gcs.script.vehicle); `--rdcdrc-connect
CONN` flies every such test against a running SITL instead of an embedded one. See
docs/scripting.md. The import of gcs.script (pymavlink, numpy) waits for the first use.

A test using the fixture that fails says where its recordings were kept: a section
"rdcdrc vehicle" of its failure report names the folder and the .mcap files in it (and the
test's `user_properties` hold ("rdcdrc_recordings", folder), for --junitxml).
"""

from __future__ import annotations

from collections.abc import Generator, Iterator
from pathlib import Path
from typing import Any

import pytest

MARKER = "rdcdrc_vehicle"
#: the user property (and the stash key below) naming the folder of a test's recordings
RECORDINGS_PROPERTY = "rdcdrc_recordings"
_RECORDINGS = pytest.StashKey[Path]()


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("rdcdrc", "rdcdrc scripted vehicle")
    group.addoption("--rdcdrc-connect", default=None, metavar="CONN",
                    help="the `vehicle` fixture connects to this running SITL (pymavlink connection string) "
                         "instead of starting an embedded lockstep one")
    group.addoption("--rdcdrc-realtime", action="store_true", default=False,
                    help="the `vehicle` fixture's embedded SITL runs in real time, not lockstep")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{MARKER}(**options): options of the `vehicle` fixture "
                                       "(keywords of gcs.script.vehicle: controller, preset, seed, params, ...)")


def vehicle_options(request: pytest.FixtureRequest) -> dict[str, Any]:
    """The keywords the fixture passes to gcs.script.vehicle: the command line's, then the marker's."""
    opts: dict[str, Any] = {}
    connect = request.config.getoption("--rdcdrc-connect", default=None)
    if connect:
        opts["connect"] = connect
    if request.config.getoption("--rdcdrc-realtime", default=False):
        opts["lockstep"] = False
    for mark in reversed(list(request.node.iter_markers(MARKER))):  # the closest marker wins
        if mark.args:
            raise pytest.UsageError(f"@pytest.mark.{MARKER} takes keywords only (gcs.script.vehicle's), "
                                    f"got positional {mark.args!r}")
        opts.update(mark.kwargs)
    return opts


@pytest.fixture
def vehicle(request: pytest.FixtureRequest, tmp_path: Any) -> Iterator[Any]:
    """A gcs.script.ScriptedVehicle for this test (see the module docstring); stopped afterwards."""
    from gcs import script

    opts = vehicle_options(request)
    opts.setdefault("log_dir", tmp_path / "vehicle")
    folder = Path(opts["log_dir"])
    request.node.stash[_RECORDINGS] = folder
    request.node.user_properties.append((RECORDINGS_PROPERTY, str(folder)))
    with script.vehicle(**opts) as v:
        yield v


def recordings_text(folder: Path) -> str:
    """Where a failed test's recordings are: the folder, and the .mcap files in it (newest last)."""
    try:
        files = sorted(folder.glob("*.mcap"), key=lambda p: (p.stat().st_mtime_ns, p.name))
    except OSError:
        files = []
    lines = [f"recordings of the vehicle fixture kept in {folder}"]
    lines += [f"  {p.name} ({p.stat().st_size} bytes)" for p in files if p.exists()]
    if not files:
        lines.append("  (no .mcap file written yet)")
    return "\n".join(lines)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Generator[None, Any, None]:
    """A failing test that used the `vehicle` fixture: its report gains a section naming its recordings."""
    outcome = yield
    report: pytest.TestReport = outcome.get_result()
    folder = item.stash.get(_RECORDINGS, None)
    if folder is not None and report.failed:
        report.sections.append(("rdcdrc vehicle", recordings_text(folder)))
