"""The batch stepper (sitl/batch, docs/batch.md) against the scalar tick and the scalar campaign path."""

from __future__ import annotations

import dataclasses
import io
import math

import numpy as np
import pytest

from protocol.params import ParamStore, controller_index
from protocol.scenario import LoadEvent, Scenario, load_scenario
from sitl.studies.batch.draws import random_fleet, scalar_truth, step_reference
from sitl.studies.batch.flight import scenario_tape
from sitl.studies.batch.params import unsupported
from sitl.studies.batch.stepper import CHUNK_TICKS, BatchStepper, LoadSpec
from sitl.studies.campaign.execute import RowSink, run_local
from sitl.studies.campaign.runner import batch_rows, run_chunk, run_one
from sitl.studies.campaign.spec import RunSpec, expand_runs, parse_spec
from sitl.vehicle.rows import vehicle_constants

TICKS = 2500  # 2.5 s: every step of the reference, the loads on and off, yaw through +-180 deg


def test_block_draws_equal_successive_draws() -> None:
    """Sensors draws 1024 x 6 normals at a time; the batch draws a chunk at a time into a buffer:
    numpy's Generator gives the same numbers either way."""
    a = np.random.default_rng([5, 0]).standard_normal((1024, 6))
    g = np.random.default_rng([5, 0])
    parts = []
    for n in (CHUNK_TICKS, 100, 1024 - CHUNK_TICKS - 100):
        out = np.empty((n, 6))
        g.standard_normal(out=out)
        parts.append(out)
    assert np.array_equal(a, np.concatenate(parts))


@pytest.mark.parametrize("controller", ["pid", "cdrc", "rdcdrc"])
def test_batch_agrees_with_the_scalar_tick_at_every_tick(controller: str) -> None:
    rng = np.random.default_rng({"pid": 1, "cdrc": 2, "rdcdrc": 3}[controller])
    fleet = random_fleet(4, rng, TICKS, controller)
    ref = step_reference(TICKS)
    stepper = BatchStepper(fleet.constants, fleet.loads, record=range(4), record_ticks=TICKS)
    stepper.run(ref)
    moved = 0.0
    for v in range(4):
        truth = scalar_truth(fleet.params[v], fleet.constants[v].row, fleet.loads[v], ref)
        assert np.max(np.abs(stepper.records[v, :, 6:9] - truth)) <= 1e-6
        moved = max(moved, float(np.max(np.abs(truth[:, :2]))))
    assert moved > math.radians(5.0)  # the vehicles did fly the steps


def test_threads_and_chunking_do_not_change_the_numbers() -> None:
    fleet = random_fleet(5, np.random.default_rng(9), 700)
    ref = step_reference(700)
    one = BatchStepper(fleet.constants, fleet.loads, record=range(5), record_ticks=700)
    one.run(ref)
    two = BatchStepper(fleet.constants, fleet.loads, record=range(5), record_ticks=700, threads=2)
    two.run(ref[:300])  # a chunk boundary off the chunk size
    two.run(ref[300:])
    assert np.array_equal(one.records, two.records)
    assert np.array_equal(one.S, two.S)


@pytest.mark.parametrize("controller", ["pid", "cdrc", "rdcdrc"])
def test_the_ahead_of_time_kernel_is_the_jits_to_the_bit(controller: str) -> None:
    """One thread steps with the ahead-of-time module's step_chunk (no numba import), several with
    numba's JIT of the same source: every record and the final state rows equal to the bit."""
    import shutil

    from sitl.studies.batch.kernel import chunk_kernel

    if shutil.which("cc") is None:
        pytest.skip("no C compiler: the ahead-of-time module cannot be built here")
    assert not hasattr(chunk_kernel(), "py_func")  # the module's function, not a numba dispatcher
    assert hasattr(chunk_kernel(threads=2), "py_func") and hasattr(chunk_kernel(aot=False), "py_func")
    fleet = random_fleet(6, np.random.default_rng({"pid": 4, "cdrc": 5, "rdcdrc": 6}[controller]), 900, controller)
    ref = step_reference(900)
    flown = []
    for aot in (True, False):
        b = BatchStepper(fleet.constants, fleet.loads, record=range(6), record_ticks=900, aot=aot)
        b.run(ref[:CHUNK_TICKS + 7])  # a short last chunk too
        b.run(ref[CHUNK_TICKS + 7:])
        flown.append((b.records.copy(), b.S.copy()))
    assert np.array_equal(flown[0][0], flown[1][0]) and np.array_equal(flown[0][1], flown[1][1])
    assert float(np.max(np.abs(flown[0][0][:, :, 6:8]))) > math.radians(5.0)  # they flew the steps


def test_loads_sum_in_order_and_end() -> None:
    p = ParamStore()
    p.set("CTRL_TYPE", controller_index("rdcdrc"))
    loads = [LoadSpec(0.1, 0.0, 0.1, 50, 0.2), LoadSpec(0.2, 0.1, 0.0, 50, 0.0, (0.0, 0.0, 0.05))]
    c = vehicle_constants(p.as_dict())
    ref = np.zeros((600, 3))
    b = BatchStepper([c], [loads], record=[0], record_ticks=600)
    b.run(ref)
    truth = scalar_truth(p, c.row, loads, ref)
    assert np.array_equal(b.records[0, :, 6:9], truth)


def test_what_falls_back() -> None:
    ok = ParamStore().as_dict()
    assert unsupported(ok) is None
    for name, value in (("SIM_PEND_LEN", 0.3), ("LINK_LOSS_PCT", 10.0)):
        assert unsupported({**ok, name: value}) is not None
    assert isinstance(scenario_tape(load_scenario("paper-3"), 0.291), str)  # a gust
    tape = scenario_tape(load_scenario("paper-2"), 0.291)
    assert not isinstance(tape, str) and tape.n_ticks == 60_000 and len(tape.loads) == 2


def _short(name: str) -> Scenario:
    s = load_scenario(name)
    if name == "paper-2":  # the weights hung early, one for a while, one to the end
        return dataclasses.replace(s, duration_s=3.0, events=(LoadEvent(1.0, 0.1, 0.0, 0.1, 1.0),
                                                               LoadEvent(1.5, 0.2, 0.1, 0.0, 0.0)))
    return dataclasses.replace(s, duration_s=3.0)


SPEC = ('scenario = "paper-2"\ncontrollers = ["pid", "cdrc", "rdcdrc"]\npresets = ["paper", "tuned"]\n'
        'seeds = [1, 2]\n[vary]\nSIM_J_SCALE = [0.9, 1.3]\n')


def _csv(runs: list[RunSpec], scenario: Scenario, batch: bool, base: dict[str, float] | None = None,
         varied: tuple[str, ...] = ("SIM_J_SCALE",)) -> str:
    buf = io.StringIO()
    sink = RowSink(buf, list(varied), runs)
    outcome = run_local(runs, scenario, base or {}, 2, sink.add, batch=batch)
    sink.close()
    assert outcome.done == len(runs)
    return buf.getvalue()


@pytest.mark.parametrize("name", ["paper-1", "paper-2"])
def test_campaign_batch_path_gives_the_scalar_runs_csv(name: str) -> None:
    runs = expand_runs(parse_spec(SPEC, "<test>"))
    scenario = _short(name)
    assert len(batch_rows(runs[:2], scenario, {})) == 2  # the batch does fly them
    a = _csv(runs, scenario, batch=True).splitlines()
    b = _csv(runs, scenario, batch=False).splitlines()
    assert a[0] == b[0] and len(a) == len(b) == len(runs) + 1
    for la, lb in zip(a[1:], b[1:], strict=True):
        for x, y in zip(la.split(","), lb.split(","), strict=True):
            if x != y:
                assert abs(float(x) - float(y)) <= 1e-6, (x, y)


def test_a_rigs_imperfections_fly_in_the_batch_as_on_the_scalar_path() -> None:
    """The rig preset's imperfections and the hard plant's sensor latency (tests/test_compiled_tick.py
    holds them to the bit on one vehicle), with ESC delays of 0, 2 and 5 ticks in one batch (rows of
    three lengths): the batch flies them and gives the scalar path's runs.csv."""
    from test_compiled_tick import preset_values

    base = {**preset_values("rig"), "SIM_ATT_LAT": 2.0, "SIM_GYRO_LAT": 1.0}
    spec = ('scenario = "paper-2"\ncontrollers = ["pid", "rdcdrc"]\nseeds = [1]\n'
            '[vary]\nSIM_ESC_DELAY = [0, 2, 5]\n')
    runs = expand_runs(parse_spec(spec, "<test>"))
    scenario = _short("paper-2")
    assert len(batch_rows(runs, scenario, base)) == len(runs)  # the batch does fly them
    a = _csv(runs, scenario, True, base, ("SIM_ESC_DELAY",)).splitlines()
    b = _csv(runs, scenario, False, base, ("SIM_ESC_DELAY",)).splitlines()
    assert a[0] == b[0] and len(a) == len(b) == len(runs) + 1
    assert len({line.split(",")[5] for line in a[1:]}) == len(runs)  # each delay flies its own max error
    for la, lb in zip(a[1:], b[1:], strict=True):
        for x, y in zip(la.split(","), lb.split(","), strict=True):
            if x != y:
                assert abs(float(x) - float(y)) <= 1e-6, (x, y)


def test_unsupported_runs_fly_on_the_scalar_path() -> None:
    runs = expand_runs(parse_spec('scenario = "paper-2"\ncontrollers = ["pid"]\nseeds = [1]\n', "<t>"))
    scenario = _short("paper-2")
    base = {"SIM_PEND_LEN": 0.3}
    assert batch_rows(runs, scenario, base) == {}
    assert [r.cells() for r in run_chunk(runs, scenario, base)] == \
        [run_one(r, scenario, base).cells() for r in runs]


def test_a_diverging_run_is_the_scalar_row() -> None:
    """PID at its largest rate gains diverges on paper-1's first step (finite values: the rotors'
    limits bound the torque); the batch's row is the scalar path's, diverged = 1."""
    runs = expand_runs(parse_spec('scenario = "paper-1"\ncontrollers = ["pid"]\nseeds = [1]\n', "<t>"))
    scenario = dataclasses.replace(load_scenario("paper-1"), duration_s=2.0)
    base = {"MC_ROLLRATE_P": 1000.0, "MC_ROLL_P": 100.0}
    got = batch_rows(runs, scenario, base)
    ref = run_one(runs[0], scenario, base)
    assert ref.diverged and got[runs[0].run].cells() == ref.cells()
