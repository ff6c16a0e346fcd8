"""gcs.flights: one flight per arming to disarming, from a real lockstep recording and onboard log.

The inputs are made the way the system makes them: an embedded SITL process in lockstep
(writing its onboard log) and a GcsSession on 127.0.0.1 recording into one MCAP file,
flying the shipped paper-1 to its end and then paper-2, cut short by an abort.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from gcs.embedded import EmbeddedSitl
from gcs.engine.player import FlightInfo, FlightState
from gcs.engine.session import GcsSession, SessionConfig
from gcs.flights import flight_result
from gcs.report.onboard import flights_from_onboard
from gcs.report.recording import flights_from_recording
from protocol.results import FlightSeries, flight_metrics, results_document
from protocol.scenario import load_scenario

CUT_AT_S = 3.0


@pytest.fixture(scope="module")
def two_flights(tmp_path_factory):
    """(recording, onboard logs): paper-1 flown to its end, then paper-2 aborted after CUT_AT_S."""
    d = tmp_path_factory.mktemp("two-flights")
    rec_path = d / "gcs-two.mcap"
    sitl_dir = d / "sitl"
    with EmbeddedSitl(lockstep=True, log_dir=sitl_dir) as sitl:
        with GcsSession(SessionConfig(connection=sitl.connection_string, lockstep=True)) as session:
            session.start_recording(rec_path, {"tool": "tests/test_flights.py"})
            assert session.wait_vehicle(10.0)
            session.fetch_params()
            assert session.set_param("CTRL_TYPE", 2).result(10.0).accepted
            first = session.fly(load_scenario("paper-1"), FlightInfo(controller="rdcdrc", preset="paper"))
            assert first.wait(120.0)
            progress = session.wait_flight(10.0)
            assert progress is not None and progress.state is FlightState.DONE, progress
            second = session.fly(load_scenario("paper-2"), FlightInfo(controller="rdcdrc", preset="paper"))
            deadline = time.monotonic() + 120.0
            while not second.wait(0.002) and time.monotonic() < deadline:
                if second.progress().scenario_time_s >= CUT_AT_S:
                    second.abort("cut short by the test")
                    break
            assert second.wait(60.0)
            session.wait_flight(10.0)
            assert second.progress().state is FlightState.FAILED
            stats = session.stop_recording()
            assert not (stats or {}).get("error")
    onboard = sorted(sitl_dir.glob("sitl-*.mcap"))
    assert len(onboard) == 1
    return rec_path, onboard[0]


@pytest.fixture(scope="module")
def onboard_flights(two_flights):
    """flights_from_onboard of the onboard log, read once for the tests that only look at it."""
    return flights_from_onboard(two_flights[1])


def test_each_flight_is_its_own_run_named_after_its_scenario(two_flights):
    rec, _ = two_flights
    first, second = flights_from_recording(rec)
    assert (first.scenario, first.controller, first.preset) == ("paper-1", "rdcdrc", "paper")
    assert (second.scenario, second.controller) == ("paper-2", "rdcdrc")
    assert first.complete and first.armed_s == pytest.approx(60.0)
    assert not second.complete and CUT_AT_S <= second.armed_s < 10.0
    assert any("cut short" in n for n in second.notes)
    assert first.lockstep and second.arm_ns > first.end_ns
    # each flight's telemetry lies in its own window: paper-2's load at 10 s never reached
    assert first.telemetry.samples == pytest.approx(60_000 / 66, abs=1.5)
    assert second.telemetry.samples == pytest.approx(second.armed_s * 1000 / 66, abs=1.5)
    names = [flight_result(f).name for f in (first, second)]
    assert names == ["paper-1-rdcdrc", "paper-2-rdcdrc"]


def test_the_held_setpoint_is_what_the_vehicle_used(two_flights, onboard_flights):
    """The recording's reference (the setpoints sent, held from arrival) equals the eta_ref
    the controller logged at the same ticks, bit for bit; the attitudes agree to float32."""
    rec, _ = two_flights
    recorded = flights_from_recording(rec)
    on_flights = onboard_flights
    assert len(on_flights) == 2
    for fl, on in zip(recorded, on_flights):
        tel, onb = fl.telemetry, on.onboard
        assert on.arm_ns == fl.arm_ns  # lockstep: the same vehicle clock
        ticks = np.rint(tel.t_s * 1000).astype(int)
        assert ticks.max() < onb.samples
        np.testing.assert_array_equal(tel.eta_ref_rad, onb.eta_ref_rad[ticks])
        np.testing.assert_allclose(tel.eta_rad, onb.eta_rad[ticks], rtol=0, atol=1e-6)


def test_metrics_are_flight_metrics_on_the_flights_samples(two_flights):
    rec, _ = two_flights
    for fl in flights_from_recording(rec):
        tel = fl.telemetry
        series = FlightSeries(tel.t_s, tel.eta_rad, tel.eta_ref_rad, u_D_rad_s2=tel.u_D_rad_s2,
                              step_reference=fl.scenario == "paper-1")
        res = flight_result(fl)
        assert res.source == "telemetry" and res.metrics == flight_metrics(series)
        assert res.metrics.skipped_nonfinite == 0
        assert ("settling_s" in res.metrics.values) == (fl.scenario == "paper-1")  # steps only in paper-1


def test_report_pairs_each_flight_with_its_onboard_stretch(two_flights, tmp_path):
    from gcs.report import build_report, report_runs

    rec, onboard = two_flights
    # the onboard log first: order plays no part; no figures: none is looked at here (tests/test_report.py)
    result = build_report([onboard, rec], tmp_path / "out", figures=False)
    assert [r.label for r in result.runs] == ["paper-1-rdcdrc", "paper-2-rdcdrc"]
    first, second = result.runs
    assert first.complete and not second.complete
    assert first.recording == rec and first.onboard == onboard and second.onboard == onboard
    assert first.results["onboard"].metrics.samples == 60_000
    assert second.results["onboard"].metrics.samples == pytest.approx(second.armed_s * 1000, abs=1)
    md = result.report.read_text()
    assert "no (cut short" in md and "**no, cut short**" in md
    # one comparison neither: each scenario was flown once
    assert result.compared == ()
    # --json: what gcs fly prints from the same recording, then the onboard runs
    doc = json.loads(results_document(report_runs([rec], onboard=[onboard])))
    tel = [r for r in doc["runs"] if r["source"] == "telemetry"]
    assert tel == json.loads(results_document([flight_result(f) for f in flights_from_recording(rec)]))["runs"]
    assert [r["complete"] for r in tel] == [True, False]
    assert {r["source"] for r in doc["runs"]} == {"telemetry", "onboard"}
    # `gcs report --out --json` prints the report's own runs (the files read once): the same document
    from gcs.report.runs import run_results

    assert json.loads(results_document(run_results(result.runs))) == doc


def test_the_onboard_flights_without_truth_have_the_controllers_metrics(two_flights, onboard_flights):
    """flights_from_onboard(truth=False) (what `gcs fly` reads for its table's onboard figure): the
    same flights and the same metrics of the estimate, none of the true attitude."""
    from gcs.flights import SOURCE_ONBOARD
    from protocol.results import MAX_ABS_ERROR_DEG, MAX_ABS_ERROR_TRUE_DEG, RMS_ERROR_DEG

    _, onboard = two_flights
    full = onboard_flights
    light = flights_from_onboard(onboard, truth=False)
    assert [(f.scenario, f.arm_ns, f.end_ns, f.complete) for f in light] == \
        [(f.scenario, f.arm_ns, f.end_ns, f.complete) for f in full]
    for a, b in zip(full, light, strict=True):
        ma, mb = flight_result(a, SOURCE_ONBOARD).metrics, flight_result(b, SOURCE_ONBOARD).metrics
        for name in (MAX_ABS_ERROR_DEG, RMS_ERROR_DEG):
            assert mb.get(name).as_tuple() == ma.get(name).as_tuple(), name
        assert ma.get(MAX_ABS_ERROR_TRUE_DEG) is not None
        got = mb.get(MAX_ABS_ERROR_TRUE_DEG)
        assert got is None or all(v is None for v in got.as_tuple())
        assert b.onboard is not None and b.onboard.eta_true_rad is None and "omega" not in b.onboard.traces
