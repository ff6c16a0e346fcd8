"""Controllers as plug-ins: the registry, the parameter table it feeds, the contract every
registered law keeps, and an outside PD law flown end to end with no edit to this repository.

The PD plug-in is written into a temporary folder as a real installed-looking package
(module + *.dist-info with METADATA and entry_points.txt in the rdcdrc.controllers
group) and put on PYTHONPATH of real `gcs` and `sitl` subprocesses.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import os
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import orjson
import pytest
from mcap.reader import make_reader
from offline_runs import scenario_text

from gcs.events import Armed, ScenarioEnded, from_json
from gcs.params_cache import decode_param_value
from protocol import params
from protocol.builtin_controllers import BUILTINS, CDRC, PID, RDCDRC
from protocol.controllers import ControllerError, ControllerSpec, build_registry, controller, controllers
from protocol.params import ParamError, ParamStore, build_table, param
from sitl.control.base import ControlOutput
from sitl.control.factory import REQUIRED_METHODS, law_class, make_controller

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
DT = 0.001


def _spec(**kw) -> ControllerSpec:
    base = dict(name="pd", ctrl_type=3, title="PD", color="#9467bd", law="rdcdrc_pd.law:PdController",
                params=(param("PD_KP", 400.0, 0.0, 1e4, "1/s^2", "PD angle gain", "pd"),))
    base.update(kw)
    return ControllerSpec(**base)


def _flat(out: ControlOutput) -> list[float]:
    return [v for name in ControlOutput.__slots__ for v in getattr(out, name)]


# --------------------------------------------------------------------------- the registry


def test_builtins_are_registered_in_ctrl_type_order_with_the_link_values():
    specs = controllers()
    assert specs[:3] == (PID, CDRC, RDCDRC)
    assert [(c.name, c.ctrl_type, c.title) for c in specs[:3]] == [
        ("pid", 0, "PID"), ("cdrc", 1, "CDRC"), ("rdcdrc", 2, "RDCDRC")]
    assert [c.ctrl_type for c in specs] == sorted(c.ctrl_type for c in specs)
    assert controller("RDCDRC ") is RDCDRC and controller(2) is RDCDRC and controller(2.0) is RDCDRC
    assert params.CONTROLLER_NAMES[:3] == ("pid", "cdrc", "rdcdrc")
    assert params.controller_index("cdrc") == 1 and params.controller_name(0.0) == "pid"


def test_unknown_controller_errors_name_the_valid_ones():
    with pytest.raises(ControllerError, match=r"unknown controller 'lqr'; valid: pid, cdrc, rdcdrc"):
        controller("lqr")
    for bad in (99, 1.5, -1, True):
        with pytest.raises(ControllerError, match=r"valid: 0 pid, 1 cdrc, 2 rdcdrc"):
            controller(bad)
    # The CLIs and the vehicle already refuse ParamError with one line: a ControllerError is one.
    with pytest.raises(ParamError):
        params.controller_index("lqr")


def test_build_registry_orders_dedupes_and_refuses_clashes():
    pd = _spec()
    assert build_registry([pd, RDCDRC, PID, pd]) == (PID, RDCDRC, pd)  # one spec seen twice counts once
    with pytest.raises(ControllerError, match=r"two controllers are named 'pd'"):
        build_registry([pd, _spec(ctrl_type=4)])
    with pytest.raises(ControllerError, match=r"'rdcdrc' and 'pd' both claim CTRL_TYPE 2"):
        build_registry([RDCDRC, _spec(ctrl_type=2)])
    with pytest.raises(ControllerError, match=r"is not a protocol.controllers.ControllerSpec"):
        build_registry([PID, "cdrc"])


@pytest.mark.parametrize("bad, match", [
    ({"name": "PD"}, "lower-case identifier"),
    ({"name": "p d"}, "lower-case identifier"),
    ({"ctrl_type": -1}, "ctrl_type"),
    ({"ctrl_type": True}, "ctrl_type"),
    ({"ctrl_type": 2.0}, "ctrl_type"),
    ({"color": "purple"}, "#rrggbb"),
    ({"law": "rdcdrc_pd.law.PdController"}, "package.module:ClassName"),
    ({"title": ""}, "title"),
    ({"params": [param("PD_KP", 1.0, 0.0, 2.0, "", "x")]}, "tuple"),
    ({"params": (param("PD_KP", 1.0, 0.0, 2.0, "", "x"), param("PD_KP", 1.0, 0.0, 2.0, "", "y"))}, "twice"),
])
def test_spec_refuses_malformed_fields(bad, match):
    with pytest.raises(ControllerError, match=match):
        _spec(**bad)


def test_param_spec_refuses_long_names_and_defaults_out_of_range():
    with pytest.raises(ParamError, match="1 to 16"):
        param("PD_THIS_IS_TOO_LONG", 1.0, 0.0, 2.0, "", "x")
    with pytest.raises(ParamError, match="out of range"):
        param("PD_KP", 5.0, 0.0, 2.0, "", "x")
    with pytest.raises(ParamError, match="out of range"):
        param("PD_KP", 1.0, 0.0, 2.0, "", "x", tuned=3.0)


def test_pyproject_declares_each_builtin_as_an_entry_point():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    table = project["entry-points"]["rdcdrc.controllers"]
    loaded = {}
    for name, target in table.items():
        module, _, attr = target.partition(":")
        loaded[name] = getattr(importlib.import_module(module), attr)
    assert loaded == {c.name: c for c in BUILTINS}


def test_the_builtin_specs_import_no_flight_code():
    # A ground station loads the registry and the whole parameter table without importing sitl.
    code = ("import sys; from protocol import controllers, params; controllers.controllers(); "
            "params.ParamStore(); print(sorted(m for m in sys.modules if m == 'sitl' or m.startswith('sitl.')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


# --------------------------------------------------------------------------- the one table


def test_table_is_core_plus_each_laws_params_and_plugins_never_move_builtin_indices():
    builtin = build_table(BUILTINS)
    assert builtin == params.PARAM_SPECS[:len(builtin)]
    names = [s.name for s in builtin]
    assert names[:5] == ["CTRL_TYPE", "CTRL_PRESET", "TD_H", "TD_H0", "TD_R0"]
    for c in BUILTINS:
        assert set(c.param_names) <= set(names)
    pd = _spec(ctrl_type=7)
    with_pd = build_table(build_registry([*BUILTINS, pd]))
    assert [s.name for s in with_pd[1:len(builtin)]] == names[1:]  # every built-in row keeps its index
    assert with_pd[-1].name == "PD_KP"
    ctrl = with_pd[0]
    assert ctrl.description == "Attitude controller: 0 PID, 1 CDRC, 2 RDCDRC, 7 PD"
    assert (ctrl.minimum, ctrl.maximum, ctrl.default) == (0.0, 7.0, 2.0)
    assert ctrl.validate(7) == 7.0
    with pytest.raises(ParamError, match=r"not one of 0, 1, 2, 7"):
        ctrl.validate(5)
    # A law may not take a core row, nor another law's row.
    with pytest.raises(ParamError, match=r"declares TD_H, a core parameter"):
        build_table(build_registry([*BUILTINS, _spec(params=(param("TD_H", 0.005, 0.001, 0.1, "s", "x"),))]))
    with pytest.raises(ParamError, match=r"RD_K1, already declared by 'rdcdrc'"):
        build_table(build_registry([*BUILTINS, _spec(params=(param("RD_K1", 3.0, 0.0, 100.0, "1/s", "x"),))]))


def test_presets_are_read_from_the_laws_rows():
    presets = params.PRESETS
    tuned_rows = {r.name: r.preset("tuned") for r in (*PID.params, *CDRC.params)}  # presets/tuned-*.toml
    assert presets["tuned"]["MC_ROLL_P"] == tuned_rows["MC_ROLL_P"]
    assert presets["tuned"]["CDRC_K2"] == tuned_rows["CDRC_K2"]
    assert presets["paper"]["MC_YAWRATE_P"] == 12.0
    assert not any(name.startswith("RD_") for p in presets.values() for name in p)  # RDCDRC has no preset
    store = ParamStore()
    store.set("CTRL_PRESET", 1)
    assert store["MC_PITCHRATE_I"] == tuned_rows["MC_PITCHRATE_I"] and store["CDRC_ZETA"] == tuned_rows["CDRC_ZETA"]
    assert store["RD_K2"] == 2.5
    assert params.is_gain_param("CDRC_K2") and params.is_gain_param("TD_R0")
    assert not params.is_gain_param("SIM_MASS") and not params.is_gain_param("CTRL_TYPE")


# --------------------------------------------------------------------------- every law's contract


def _inputs(k: int):
    """A deterministic, busy input sequence: references, measurements and saturation flags."""
    ref = (0.2 * math.sin(0.01 * k), -0.15 * math.cos(0.007 * k), 3.1 * math.sin(0.003 * k))
    eta = (0.1 * math.sin(0.02 * k), 0.05 * math.cos(0.013 * k), -3.1 * math.cos(0.004 * k))
    sigma = (0.5 * math.cos(0.02 * k), -0.4 * math.sin(0.011 * k), 0.3 * math.sin(0.05 * k))
    return ref, eta, sigma, k % 5 == 0, (k % 7 == 0, False, k % 3 == 0)


def _run(c, ticks: int) -> list[list[float]]:
    return [_flat(c.update(*_inputs(k))) for k in range(ticks)]


@pytest.mark.parametrize("spec", controllers(), ids=lambda c: c.name)
def test_every_registered_law_keeps_the_attitude_controller_contract(spec):
    cls = law_class(spec)
    assert all(callable(getattr(cls, m)) for m in REQUIRED_METHODS)
    for name in spec.param_names:  # its parameters are rows of the one table, and live gains
        assert params.spec(name).name == name and params.is_gain_param(name)
    defaults = ParamStore().as_dict()
    c = make_controller(spec.ctrl_type, defaults, dt_s=DT)
    assert type(c) is cls
    first = _run(c, 400)
    assert all(math.isfinite(v) for row in first for v in row)
    assert all(len(row) == 30 for row in first)
    # reset zeroes every state: the same inputs then give the same outputs as a new controller,
    # and at rest on a zero reference the output is all zeros.
    c.reset()
    assert _run(c, 400) == first
    c.reset()
    assert _flat(c.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)) == [0.0] * 30
    # set_params with unchanged values changes nothing; the controller built by name is the same law.
    c.reset()
    _run(c, 50)
    c.set_params(defaults)
    fresh = make_controller(spec.name, defaults, dt_s=DT)
    _run(fresh, 50)
    assert _flat(c.update(*_inputs(50))) == _flat(fresh.update(*_inputs(50)))


def test_factory_errors_name_the_problem():
    with pytest.raises(ControllerError, match="valid: 0 pid"):
        make_controller(42, {})
    with pytest.raises(ControllerError, match="does not import"):
        law_class(_spec(law="no_such_module_here:PdController"))
    with pytest.raises(ControllerError, match="has no class 'Nope'"):
        law_class(_spec(law="sitl.control.pid:Nope"))
    with pytest.raises(ControllerError, match="lacks from_params, set_params, reset, update"):
        law_class(_spec(law="protocol.controllers:ControllerSpec"))
    with pytest.raises(ControllerError, match="lacks set_params, reset, update"):
        law_class(_spec(law="sitl.control.td:TdGains"))


# --------------------------------------------------------------------------- an outside PD law

PD_SPEC = '''
"""A plain PD attitude law as an outside package: the spec (imports no flight code)."""
from protocol.controllers import ControllerSpec
from protocol.params import param

SPEC = ControllerSpec(
    name="pd", ctrl_type=3, title="PD", color="#9467bd", law="rdcdrc_pd.law:PdController",
    params=(param("PD_KP", 400.0, 0.0, 10000.0, "1/s^2", "PD angle gain", "pd", min_exclusive=True),
            param("PD_KD", 40.0, 0.0, 1000.0, "1/s", "PD rate gain", "pd")),
    description="plain PD on the TD's reference",
)
'''

PD_LAW = '''
"""u_D = xi + KD (eta_r2 - sigma) + KP (eta_r1 - eta), yaw error wrapped."""
from dataclasses import dataclass

from protocol.mapping import wrap_pi
from sitl.control.base import ControlOutput, TdLaw
from sitl.control.td import TdGains, read_param
from sitl.numerics.vectors import NO_SATURATION, ZERO3


@dataclass(frozen=True, slots=True)
class PdGains:
    kp: float
    kd: float
    td: TdGains

    @classmethod
    def from_params(cls, values):
        return cls(read_param(values, "PD_KP"), read_param(values, "PD_KD"), TdGains.from_params(values))


class PdController(TdLaw[PdGains]):
    Gains = PdGains
    __slots__ = ()

    def update(self, eta_ref, eta, sigma, td_due, saturated=NO_SATURATION):
        r1, r2, xi = self._td.tick(eta_ref, td_due, self.dt_s)
        kp, kd = self._gains.kp, self._gains.kd
        e = (r1[0] - eta[0], r1[1] - eta[1], wrap_pi(r1[2] - eta[2]))
        u = tuple(xi[i] + kd * (r2[i] - sigma[i]) + kp * e[i] for i in range(3))
        return ControlOutput(r1, r2, xi, r2, u, u, ZERO3, ZERO3, ZERO3, ZERO3)
'''


def _write_plugin(root: Path, dist: str, package: str, files: dict[str, str], entry_points: str) -> None:
    (root / package).mkdir(parents=True)
    for name, text in files.items():
        (root / package / name).write_text(textwrap.dedent(text))
    info = root / f"{dist}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(entry_points)


@pytest.fixture(scope="module")
def pd_env(tmp_path_factory):
    """An environment for subprocesses with the PD plug-in installed on PYTHONPATH."""
    root = tmp_path_factory.mktemp("pdplugin")
    _write_plugin(root / "site", "rdcdrc_pd", "rdcdrc_pd", {"__init__.py": PD_SPEC, "law.py": PD_LAW},
                  "[rdcdrc.controllers]\npd = rdcdrc_pd:SPEC\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root / "site"), str(REPO)])
    return root, env


def _messages(path: Path, topics: list[str]):
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=topics):
            yield channel.topic, orjson.loads(message.data)


def _event(obj: dict):
    """A typed /gcs/events record (the fields flat beside kind and text, or under 'data')."""
    return from_json({**obj.get("data", {}), **{k: v for k, v in obj.items() if k != "data"}})


def test_plugin_is_registered_with_its_parameters_and_the_gcs_side_imports_no_law(pd_env):
    root, env = pd_env
    code = ("import sys, json; from protocol import controllers, params; "
            "print(json.dumps({'names': [c.name for c in controllers.controllers()], "
            "'ctrl': params.controller_index('pd'), 'last': [s.name for s in params.PARAM_SPECS[-2:]], "
            "'desc': params.PARAMS['CTRL_TYPE'].description, "
            "'law_imported': 'rdcdrc_pd.law' in sys.modules or 'sitl' in sys.modules}))")
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    got = orjson.loads(out.stdout)
    assert got == {"names": ["pid", "cdrc", "rdcdrc", "pd"], "ctrl": 3, "last": ["PD_KP", "PD_KD"],
                   "desc": "Attitude controller: 0 PID, 1 CDRC, 2 RDCDRC, 3 PD", "law_imported": False}


def test_a_plugin_claiming_a_taken_ctrl_type_is_refused_by_name(pd_env, tmp_path):
    _, env = pd_env
    _write_plugin(tmp_path, "rdcdrc_clash", "rdcdrc_clash",
                  {"__init__.py": PD_SPEC.replace('name="pd", ctrl_type=3', 'name="clash", ctrl_type=2')},
                  "[rdcdrc.controllers]\nclash = rdcdrc_clash:SPEC\n")
    env = dict(env, PYTHONPATH=os.pathsep.join([str(tmp_path), env["PYTHONPATH"]]))
    code = "from protocol.controllers import controllers; controllers()"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert "controllers 'rdcdrc' and 'clash' both claim CTRL_TYPE 2" in out.stderr


def test_builtins_listed_again_by_installed_metadata_count_once(tmp_path):
    # After `pip install -e .` the project's own metadata lists the built-ins: the same specs.
    info = tmp_path / "rdcdrc_again-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: rdcdrc_again\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[rdcdrc.controllers]\n" + "".join(
        f"{c.name} = protocol.builtin_controllers:{c.name.upper()}\n" for c in BUILTINS))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(REPO)]))
    code = "from protocol.controllers import controllers; print(' '.join(c.name for c in controllers()))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["pid", "cdrc", "rdcdrc"]


def test_plugin_flies_paper_1_through_gcs_fly_lockstep(pd_env):
    root, env = pd_env
    logs = root / "fly"
    # paper-1 cut to 12 s (its first step at 10 s): what is checked here is whose law flew, not how well
    (root / "paper-1-12s.toml").write_text(scenario_text("paper-1", 12.0))
    proc = subprocess.run(
        [str(VENV_BIN / "gcs"), "--log-dir", str(logs), "fly", "--scenario", "paper-1-12s.toml", "--controller", "pd",
         "--lockstep", "--no-progress", "--sitl-log-dir", str(logs / "sitl")],
        cwd=root, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (recording,) = sorted(logs.glob("gcs-*.mcap"))
    ctrl_types, events = [], []
    for topic, obj in _messages(recording, ["/mavlink/rx/PARAM_VALUE", "/gcs/events"]):
        if topic == "/gcs/events":
            events.append(_event(obj))
        elif obj["param_id"] == "CTRL_TYPE":
            ctrl_types.append(decode_param_value(obj["param_value"], obj["param_type"]))  # integers bytewise
    assert ctrl_types[-1] == 3.0  # the vehicle reported the PD's CTRL_TYPE
    armed = [e for e in events if isinstance(e, Armed)]
    ended = [e for e in events if isinstance(e, ScenarioEnded)]
    assert len(armed) == 1 and armed[0].lockstep
    assert len(ended) == 1 and ended[0].ok and ended[0].scenario_time_s == pytest.approx(12.0, abs=0.01)
    # The vehicle flew the PD law on every tick of its onboard log.
    (onboard,) = sorted((logs / "sitl").glob("sitl-*.mcap"))
    ctrls = {obj["ctrl"] for _, obj in _messages(onboard, ["/fc/control"])}
    assert ctrls == {3}


def test_plugin_tracks_paper_1_steps_in_sitl_sim(pd_env):
    root, env = pd_env
    logs = root / "sim"
    # paper-1 cut to 40 s: every step edge of every axis (the last, yaw's to -10 deg, at 35 s)
    (root / "paper-1-40s.toml").write_text(scenario_text("paper-1", 40.0))
    proc = subprocess.run([str(VENV_BIN / "sitl"), "sim", "--scenario", "paper-1-40s.toml", "--controller", "pd",
                           "--log-dir", str(logs)], cwd=root, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (onboard,) = sorted(logs.glob("sitl-*.mcap"))
    rows = [obj for _, obj in _messages(onboard, ["/fc/control"])]
    assert {r["ctrl"] for r in rows} == {3}
    by_ms = {round(r["t_ns"] / 1e6): r for r in rows}
    # 4.9 s after each step edge of paper-1 (edges every 5 s from 10 s to 35 s in the first 40 s) the
    # attitude is within 3 deg of the reference on every axis: the law closes the loop (mechanism only).
    for t_ms in range(14_900, 40_000, 5_000):
        r = by_ms[t_ms]
        errors = [math.degrees(math.remainder(a - b, 2 * math.pi)) for a, b in zip(r["eta"], r["eta_ref"])]
        assert max(abs(e) for e in errors) < 3.0, (t_ms, errors)
    # And the reference did step: the log holds +-10 deg references on each axis.
    for axis in range(3):
        seen = {round(math.degrees(r["eta_ref"][axis])) for r in rows}
        assert {-10, 10} <= seen, (axis, seen)


def test_shared_td_gains_are_one_dataclass_in_every_builtin_law():
    from sitl.control.td import TdGains

    for spec in BUILTINS:
        gains_cls = law_class(spec).Gains
        fields = {f.name: f.type for f in dataclasses.fields(gains_cls)}
        assert fields["td"] in (TdGains, "TdGains")
        assert not {"r0", "h0", "h"} & set(fields)
