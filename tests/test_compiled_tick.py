"""The compiled tick (sitl/vehicle/compiled.py, docs/batch.md "The compiled tick"): the same
floats as the readable classes on every record field, through every hand-over between them."""

from __future__ import annotations

import logging
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from offline_runs import scenario_text
from pymavlink.dialects.v20 import common as mav
from tick_records import fields

from protocol.params import ParamStore
from sitl.vehicle import compiled as compiled_tick
from sitl.vehicle.failures import UNIT_GYRO, UNIT_MOTOR, FailureRequest
from sitl.vehicle.tick import Vehicle

GAIN_OF = {0: "MC_ROLL_P", 1: "CDRC_K1", 2: "RD_K1"}
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", autouse=True)
def warm() -> None:
    compiled_tick.warm_up()


def armed(ctrl: int, compiled: bool, **params: float) -> Vehicle:
    """A vehicle of law `ctrl` and these parameter values, just armed."""
    p = ParamStore()
    p.set("CTRL_TYPE", ctrl)
    for k, val in params.items():
        p.set(k, val)
    v = Vehicle(p, compiled=compiled)
    v.arm()
    return v


def fly(ctrl: int, compiled: bool, script: dict[int, object], n: int, **params: float) -> tuple[list, list[str]]:
    v = armed(ctrl, compiled, **params)
    recs, paths = [], []
    for k in range(n):
        action = script.get(k)
        if action is not None:
            action(v)  # type: ignore[operator]
        recs.append(fields(v.tick()))
        paths.append(v.tick_path)
    return recs, paths


def events(ctrl: int) -> dict[int, object]:
    return {
        100: lambda v: v.set_reference((math.radians(12.0), 0.0, 0.0)),
        400: lambda v: v.add_load(0.1, 0.0, 0.1, 1.0),
        900: lambda v: v.add_gust(0.6, 0.4, 2.0),
        1300: lambda v: v.set_param(GAIN_OF[ctrl], 4.0),
        1500: lambda v: v.set_thrust(v.thrust_N * 1.05),
        1700: lambda v: v.inject_failure(FailureRequest(UNIT_MOTOR, mav.FAILURE_TYPE_WRONG, 2)),
        1900: lambda v: v.inject_failure(FailureRequest(UNIT_MOTOR, mav.FAILURE_TYPE_OK, 2)),
        2100: lambda v: v.inject_failure(FailureRequest(UNIT_GYRO, mav.FAILURE_TYPE_STUCK, 1)),
        2200: lambda v: v.inject_failure(FailureRequest(UNIT_GYRO, mav.FAILURE_TYPE_OK, 1)),
        2250: lambda v: v.inject_failure(FailureRequest(UNIT_GYRO, mav.FAILURE_TYPE_GARBAGE, 1)),
        2320: lambda v: v.inject_failure(FailureRequest(UNIT_GYRO, mav.FAILURE_TYPE_DELAYED, 1)),
        2380: lambda v: v.inject_failure(FailureRequest(UNIT_MOTOR, mav.FAILURE_TYPE_OFF, 3)),
        2390: lambda v: v.inject_failure(FailureRequest(UNIT_MOTOR, mav.FAILURE_TYPE_OK, 3)),
        2395: lambda v: v.inject_failure(FailureRequest(UNIT_GYRO, mav.FAILURE_TYPE_OK, 1)),
        3000: lambda v: v.inject_failure(FailureRequest(UNIT_GYRO, mav.FAILURE_TYPE_DELAYED, 1)),
        2400: lambda v: v.reset(),
        2500: lambda v: v.set_reference((0.0, math.radians(-8.0), math.radians(179.0))),
        2800: lambda v: v.disarm(),
        2900: lambda v: v.arm(),
    }


@pytest.mark.parametrize("ctrl", [0, 1, 2])
def test_every_field_of_every_tick_is_the_classes_through_every_hand_over(ctrl: int) -> None:
    """Loads, a gust, a live gain, a thrust change, every motor and gyro failure injected and
    cleared (WRONG, OFF, STUCK, GARBAGE, DELAYED: each a hand-over out of and back into the
    compiled tick), a reset, a disarm and an arm: every record field equal to the bit, and the
    compiled tick flying every armed tick."""
    py, py_paths = fly(ctrl, False, events(ctrl), 3300)
    cp, cp_paths = fly(ctrl, True, events(ctrl), 3300)
    bad = [k for k, (a, b) in enumerate(zip(py, cp, strict=True)) if a != b]
    assert bad == [], (bad[:3], py[bad[0]] if bad else None, cp[bad[0]] if bad else None)
    assert set(py_paths) == {"python"}
    armed = [k for k in range(3300) if not 2800 <= k < 2900]  # disarmed from 2800 to 2900
    assert {cp_paths[k] for k in armed} == {"compiled"} and cp_paths[2850] == "python"
    moved = max(abs(r[6][0]) for r in cp)
    assert moved > math.radians(5.0)  # it flew the step


def test_rdcdrc_variable_gain_scale_is_modelled() -> None:
    script = {100: lambda v: v.set_reference((math.radians(8.0), 0.0, 0.0)), 500: lambda v: v.set_param("RD_KA", 0.0)}
    py, _ = fly(2, False, script, 1200, RD_KA=0.5)
    cp, paths = fly(2, True, script, 1200, RD_KA=0.5)
    assert py == cp and set(paths) == {"compiled"}


def preset_values(name: str) -> dict[str, float]:
    """presets/<name>.toml's values (rig: a rig's imperfections, every one on; hard-plant: latency,
    bias, rotor factors, swinging loads)."""
    import tomllib

    return {k: float(v) for k, v in tomllib.loads((REPO / "presets" / f"{name}.toml").read_text()).items()}


#: the plants of the presets: the rig, the hard plant (its loads swing: the Python tick flies those
#: ticks) and the hard plant without its swinging loads (sensor latency, gyro bias, rotor factors)
PLANTS = {
    "rig": lambda: preset_values("rig"),
    "hard": lambda: preset_values("hard-plant"),
    "hard-without-swing": lambda: {k: v for k, v in preset_values("hard-plant").items()
                                   if not k.startswith("SIM_PEND")},
}


@pytest.mark.parametrize("plant", sorted(PLANTS))
@pytest.mark.parametrize("ctrl", [0, 1, 2])
def test_the_hard_and_rig_plants_fly_compiled_to_the_bit_through_every_hand_over(ctrl: int, plant: str) -> None:
    """The rig preset (ESC delay and levels, slew limit and slower spin-down, gyro vibration, LSB
    and low-pass, the complementary filter, a gyro bias) and the hard plant's latency, bias,
    rotor factors and swinging loads: every record field of the hand-over script equal to the bit,
    so the delay lines, the rotors' angles and the filters' states are handed over both ways (at
    each failure injected, and on the hard plant around the ticks its load swings, which the
    Python tick flies)."""
    values = PLANTS[plant]()
    py, _ = fly(ctrl, False, events(ctrl), 3300, **values)
    cp, cp_paths = fly(ctrl, True, events(ctrl), 3300, **values)
    bad = [k for k, (a, b) in enumerate(zip(py, cp, strict=True)) if a != b]
    assert bad == [], (bad[:3], py[bad[0]] if bad else None, cp[bad[0]] if bad else None)
    assert cp_paths[0] == "compiled" and cp_paths[1750] == "compiled" and cp_paths[2350] == "compiled"
    assert cp_paths[-1] == "compiled"
    # the load hung at tick 400 for 1 s swings on the hard plant: the Python tick flies exactly those ticks
    swings = plant == "hard"
    assert cp_paths[399] == "compiled" and cp_paths[1400] == "compiled"
    assert {cp_paths[k] for k in range(400, 1400)} == ({"python"} if swings else {"compiled"})
    plain, _ = fly(ctrl, True, events(ctrl), 300)
    assert plain[200][3] != cp[200][3]  # the plant's gyro is not the plain one


def fly_runs(ctrl: int, script: dict[int, object], n: int, **params: float) -> tuple[list, list[int]]:
    """fly() through Vehicle.tick_run: runs of 1 to 13 ticks (never across a scripted action),
    tick() where the vehicle answers None; the records, and the lengths of the runs flown."""
    v = armed(ctrl, True, **params)
    recs: list = []
    runs: list[int] = []
    k = 0
    while k < n:
        action = script.get(k)
        if action is not None:
            action(v)  # type: ignore[operator]
        nxt = min([t for t in script if t > k] + [n])
        run = v.tick_run(min(nxt - k, 1 + k % 13))
        if run is None:
            recs.append(fields(v.tick()))
            k += 1
            continue
        recs.extend(fields(r) for r in compiled_tick.run_records(run))
        runs.append(len(run))
        k += len(run)
    return recs, runs


@pytest.mark.parametrize("plant", ["plain", *sorted(PLANTS)])
@pytest.mark.parametrize("ctrl", [0, 1, 2])
def test_a_run_of_ticks_in_one_call_is_tick_after_tick_to_the_bit(ctrl: int, plant: str) -> None:
    """The hand-over script flown in runs of compiled ticks (Vehicle.tick_run: what lockstep and
    the offline runner fly between setpoints): every record field equal to the bit to the Python
    tick's, the disturbances' torque included; the failures' events on the ticks after them, which
    tick() flies; the hard plant's swinging load flown tick by tick."""
    values = PLANTS[plant]() if plant != "plain" else {}
    py, _ = fly(ctrl, False, events(ctrl), 3300, **values)
    cp, runs = fly_runs(ctrl, events(ctrl), 3300, **values)
    bad = [k for k, (a, b) in enumerate(zip(py, cp, strict=True)) if a != b]
    assert bad == [], (bad[:3], py[bad[0]] if bad else None, cp[bad[0]] if bad else None)
    assert max(runs) >= 10 and sum(runs) > 2000, (max(runs), sum(runs))  # most ticks flew in runs
    assert any(r[9] != (0.0, 0.0, 0.0) for r in cp[400:1400])


@pytest.mark.parametrize("log_rate_hz", [1000, 250])
def test_the_offline_runner_logs_the_same_bytes_in_runs_as_tick_by_tick(tmp_path: Path, log_rate_hz: int) -> None:
    """The motor-failure scenario cut to 16 s (loads from 10 and 15 s, motor 1 at half thrust from
    10 s): flown in runs of compiled ticks (run_offline with on_run, what `sitl sim` does) and tick
    by tick (on_tick alone), the onboard log's bytes and the metrics' samples are the same, at the
    default rate and decimated."""
    from protocol.scenario import parse_scenario
    from sitl.onboard.log import OnboardLog
    from sitl.runners.offline import run_offline

    scenario = parse_scenario(scenario_text("motor-failure", 16.0), source="motor-failure.toml")
    out = []
    for runs in (True, False):
        path = tmp_path / f"{runs}.mcap"
        log = OnboardLog(path, {}, background=False, log_rate_hz=log_rate_hz)
        run = run_offline(scenario, "rdcdrc", on_tick=log.append, compiled=True,
                          on_run=log.append_run if runs else None)
        log.close()
        out.append((path.read_bytes(), run.eta_rad.tobytes(), run.eta_true_rad.tobytes(), run.eta_ref_rad.tobytes(),
                    run.u_D_rad_s2.tobytes(), run.saturated.tobytes(), run.steps, run.complete))
    assert out[0] == out[1]
    assert len(out[0][0]) > 100_000


def test_what_the_compiled_tick_does_not_model_flies_the_python_tick() -> None:
    _, paths = fly(2, True, {2: lambda v: v.add_load(0.1, 0.0, 0.1, 0.0)}, 5, SIM_PEND_LEN=0.3)
    assert paths == ["compiled", "compiled", "python", "python", "python"]  # the load swings from tick 2
    assert compiled_tick.eligible(ParamStore().as_dict(), object()) == "a plug-in law"  # type: ignore[arg-type]
    assert compiled_tick.eligible(ParamStore().as_dict(), Vehicle().controller) is None


def test_the_record_is_read_where_the_compiled_tick_writes_it() -> None:
    from sitl.numerics import layout

    assert {name: getattr(layout, name) for name in compiled_tick.OUT_POSITIONS} == compiled_tick.OUT_POSITIONS
    assert layout.OUT_WIDTH == layout.O_Q + 4


def test_a_vehicle_not_asked_for_it_keeps_the_python_tick() -> None:
    v = Vehicle()
    v.arm()
    v.tick()
    assert v.tick_path == "python"


def test_a_measurement_the_guard_holds_is_counted_the_same() -> None:
    """A non-finite state reaches the sensors as NaN: both ticks hold the last good values and
    count the same rejected measurements."""
    def poison(v: Vehicle) -> None:
        v._leave_compiled()  # put NaN rates into the body through the readable objects
        v.airframe.set_state(v.airframe.quaternion, (math.nan, 0.0, 0.0), normalise=False)
        v._enter_compiled()

    py, _ = fly(2, False, {50: poison}, 60)
    cp, _ = fly(2, True, {50: poison}, 60)
    assert [r[3] for r in py] == [r[3] for r in cp]  # sigma as the law saw it
    counts = []
    for compiled in (False, True):
        v = Vehicle(compiled=compiled)
        v.arm()
        for k in range(60):
            if k == 50:
                poison(v)
            v.tick()
        counts.append(v.rejected_measurements)
    assert counts[0] == counts[1] > 0


def run_sitl(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sitl", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def test_sitl_sim_gives_the_same_document_and_log_bytes_on_either_tick(tmp_path: Path) -> None:
    """paper-3 cut to 12 s (the gust at 10 s), three controllers: `--tick compiled` and
    `--tick python` print the same JSON document and write the same onboard logs, byte for byte."""
    scen = tmp_path / "paper-3-cut.toml"
    scen.write_text(scenario_text("paper-3", 12.0))
    docs, logs = [], []
    for tick in ("python", "compiled"):
        proc = run_sitl("sim", "--scenario", str(scen), "--compare", "--workers", "1", "--json", "--tick", tick,
                        "--log-dir", str(tmp_path / tick), cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        docs.append(proc.stdout)
        named = re.findall(r"onboard log: (\S+)$", proc.stderr, re.M)
        assert len(named) == 3, proc.stderr
        logs.append([Path(p).read_bytes() for p in named])
    assert docs[0] == docs[1]
    assert logs[0] == logs[1]


@pytest.mark.parametrize("cmd", [["sim", "--scenario", "paper-1", "--no-log"],
                                 ["--listen", "127.0.0.1:0", "--duration", "0.1", "--no-log"]])
def test_a_bad_tick_in_the_environment_is_refused_in_one_line(tmp_path: Path, cmd: list[str]) -> None:
    proc = subprocess.run([sys.executable, "-m", "sitl", *cmd], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, env=dict(os.environ, RDCDRC_TICK="numba"))
    assert proc.returncode == 2, proc.stderr
    assert "RDCDRC_TICK='numba'" in proc.stderr and "compiled or python" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_the_entry_points_load_the_ahead_of_time_tick_without_numba(tmp_path: Path) -> None:
    """`compiled_from_args` (what `sitl` and `sitl sim` call) loads the ahead-of-time module:
    numba is not imported, and the tick flies compiled."""
    if shutil.which("cc") is None:
        pytest.skip("no C compiler: the ahead-of-time module cannot be built here")
    probe = (
        "import argparse, sys\n"
        "from sitl.options import compiled_from_args\n"
        "assert compiled_from_args(argparse.Namespace(tick=None))\n"
        "from sitl.vehicle import compiled\n"
        "print('numba' in sys.modules, compiled.tick_source())\n"
        "from protocol.params import ParamStore\n"
        "from sitl.vehicle.tick import Vehicle\n"
        "v = Vehicle(ParamStore(), compiled=True)\n"
        "v.arm()\n"
        "v.tick()\n"
        "print(v.tick_path)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "RDCDRC_TICK"}  # the default tick, whatever the caller's
    proc = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=300,
                          env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split("\n")[:2] == ["False aot", "compiled"], proc.stdout


def test_the_jit_warm_up_of_the_entry_points_skips_numbas_linear_algebra() -> None:
    """Where the JIT flies the tick (`aot=False` here, as where no module can be built), the entry
    points' `blas=False` loads it with numba's BLAS registry left out: scipy.linalg is not imported
    for it, yet imports as usual after; a library caller's `warm_up()` keeps numba's linear algebra."""
    probe = (
        "import sys\n"
        "from sitl.vehicle import compiled\n"
        "compiled.warm_up(blas=False, aot=False)\n"
        "print('scipy.linalg' in sys.modules, 'scipy.linalg' in sys.modules and sys.modules['scipy.linalg'] is None)\n"
        "import numba.np.arraymath as am\n"
        "print(am._HAVE_BLAS)\n"
        "import scipy.linalg\n"
        "print(scipy.linalg.__name__, compiled.tick_source())\n"
    )
    proc = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split("\n")[:3] == ["False False", "False", "scipy.linalg jit"], proc.stdout
    library = ("from sitl.vehicle import compiled\ncompiled.warm_up(aot=False)\n"
               "import numba.np.arraymath as am\nprint(am._HAVE_BLAS)\n")
    proc = subprocess.run([sys.executable, "-c", library], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "True", proc.stdout


@pytest.mark.parametrize("ctrl", [0, 1, 2])
def test_the_ahead_of_time_tick_is_the_jits_to_the_bit(ctrl: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The same hand-overs as above, flown by the ahead-of-time module and by numba's JIT of the
    same source: every record field equal to the bit."""
    from sitl.numerics import aot
    from sitl.numerics.jit import compiled
    from sitl.numerics.tick_fns import vehicle_tick

    if shutil.which("cc") is None:
        pytest.skip("no C compiler: the ahead-of-time module cannot be built here")
    ahead = aot.load()
    assert ahead is not None and compiled_tick.tick_source() == "aot"
    flown = []
    for fn in (ahead, compiled(vehicle_tick)):
        monkeypatch.setitem(compiled_tick._state, "tick", fn)
        recs, paths = fly(ctrl, True, events(ctrl), 3300)
        flown.append(recs)
        assert paths[0] == paths[-1] == "compiled"
    bad = [k for k, (a, b) in enumerate(zip(*flown, strict=True)) if a != b]
    assert bad == [], (bad[:3], flown[0][bad[0]] if bad else None, flown[1][bad[0]] if bad else None)


def test_the_ahead_of_time_module_is_one_per_version_of_the_numerics(monkeypatch: pytest.MonkeyPatch) -> None:
    """Its name follows the numerics' sources (a changed law is a new module, built on first use)."""
    from sitl.numerics import aot

    first = aot.module_name()
    assert aot.module_path().name.startswith(first + ".")
    aot.module_name.cache_clear()
    monkeypatch.setattr(aot, "numerics_digest", lambda: "0" * 64)
    try:
        other = aot.module_name()
    finally:
        aot.module_name.cache_clear()
    assert other != first and other.startswith("_rdcdrc_tick_") and first.startswith("_rdcdrc_tick_")


def test_a_folder_it_cannot_write_leaves_the_jit_and_says_why(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                               caplog: pytest.LogCaptureFixture) -> None:
    from sitl.numerics import aot

    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setattr(aot, "cache_folder", lambda: blocker / "cache")
    monkeypatch.setattr(aot, "_loaded", {})
    with caplog.at_level(logging.INFO, logger="sitl.numerics.aot"):
        assert aot.load() is None
    assert "numba's JIT flies it" in caplog.text and str(blocker) in caplog.text
    assert aot.load(build="no") is None


def test_without_a_compiler_the_jit_flies_and_nothing_is_built(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                caplog: pytest.LogCaptureFixture) -> None:
    from sitl.numerics import aot

    monkeypatch.setattr(aot, "cache_folder", lambda: tmp_path)
    monkeypatch.setattr(aot, "_loaded", {})
    monkeypatch.setenv("CC", "no-such-c-compiler-here")
    with caplog.at_level(logging.INFO, logger="sitl.numerics.aot"):
        assert aot.load() is None
    assert "no C compiler" in caplog.text
    assert list(tmp_path.iterdir()) == []  # no lock, no marker, no module


def test_a_build_that_failed_is_not_tried_again_by_every_process(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                  caplog: pytest.LogCaptureFixture) -> None:
    """The marker a failed build leaves says why; load() reads it and goes to the JIT without
    building (the next version of the numerics, or deleting the marker, tries again)."""
    from sitl.numerics import aot

    monkeypatch.setattr(aot, "cache_folder", lambda: tmp_path)
    monkeypatch.setattr(aot, "_loaded", {})
    marker = tmp_path / f"{aot.module_name()}.failed"
    marker.write_text("gcc: error: something the compiler said\n")

    def must_not_build(path: Path) -> str | None:
        raise AssertionError(f"a build was started for {path}")

    monkeypatch.setattr(aot, "_run_builder", must_not_build)
    monkeypatch.setattr(aot, "_start_builder", must_not_build)
    for mode in ("background", "wait"):
        with caplog.at_level(logging.INFO, logger="sitl.numerics.aot"):
            assert aot.load(build=mode) is None
    assert "something the compiler said" in caplog.text and str(marker) in caplog.text
    with pytest.raises(ValueError, match="one of wait, background, no"):
        aot.load(build="maybe")


def test_a_missing_module_is_built_in_a_detached_child_at_the_lowest_priority(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    """By default the process that misses the module does not wait for its build: it starts the
    builder (`python -m sitl.numerics.aot --build PATH --nice`) in a session of its own and flies
    the JIT. The child here is the builder's command line with its last step replaced by a probe
    that reports where and how it runs (the real build: tests/conftest.py, on a fresh checkout)."""
    from sitl.numerics import aot

    monkeypatch.setattr(aot, "cache_folder", lambda: tmp_path)
    monkeypatch.setattr(aot, "_loaded", {})
    report = tmp_path / "probe.txt"
    cmd, env = aot._builder_command(aot.module_path(), background=True)
    assert cmd[1:5] == ["-m", "sitl.numerics.aot", "--build", str(aot.module_path())] and cmd[-1] == "--nice"
    probe = ("import os, sys, pathlib\n"
             "from sitl.numerics import aot\n"
             "if '--nice' in sys.argv: os.nice(19)\n"
             f"pathlib.Path({str(report)!r}).write_text(f'{{os.getsid(0)}} {{os.nice(0)}} {{aot.module_name()}}')\n")
    monkeypatch.setattr(aot, "_builder_command", lambda path, background: (
        [sys.executable, "-c", probe, *(["--nice"] if background else [])], env))
    with caplog.at_level(logging.INFO, logger="sitl.numerics.aot"):
        assert aot.load() is None  # not waited for
    assert "in the background" in caplog.text
    from waits import wait_until

    assert wait_until(lambda: report.exists() and report.read_text().count(" ") == 2, 60.0)
    sid, nice, name = report.read_text().split()
    assert int(sid) != os.getsid(0) and int(nice) == 19 and name == aot.module_name()


def test_a_build_under_way_is_not_started_twice(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                 caplog: pytest.LogCaptureFixture) -> None:
    """While another process holds the build lock, a process that misses the module flies the JIT
    and starts no second builder."""
    import fcntl

    from sitl.numerics import aot

    monkeypatch.setattr(aot, "cache_folder", lambda: tmp_path)
    monkeypatch.setattr(aot, "_loaded", {})
    monkeypatch.setattr(aot, "_builder_command", lambda path, background: pytest.fail("a second builder started"))
    holder = subprocess.Popen([sys.executable, "-c", (
        "import fcntl, sys, time\n"
        f"f = open({str(tmp_path / (aot.module_name() + '.lock'))!r}, 'a+b')\n"
        "fcntl.flock(f.fileno(), fcntl.LOCK_EX)\n"
        "print('held', flush=True)\n"
        "sys.stdin.read()\n")], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with caplog.at_level(logging.INFO, logger="sitl.numerics.aot"):
            assert aot.load() is None
        assert "being built by another process" in caplog.text
    finally:
        assert holder.stdin is not None
        holder.stdin.close()
        holder.wait(30)
    with open(tmp_path / f"{aot.module_name()}.lock", "a+b") as f:  # released with its holder
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)


def test_a_bad_aot_switch_in_the_environment_is_refused_in_one_line(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "sitl", "sim", "--scenario", "paper-1", "--no-log"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120,
                          env={**{k: v for k, v in os.environ.items() if k != "RDCDRC_TICK"}, "RDCDRC_AOT": "maybe"})
    assert proc.returncode == 2, proc.stderr
    assert "RDCDRC_AOT='maybe'" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
