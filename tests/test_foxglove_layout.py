"""The Foxglove layouts in docs/foxglove/: every message path names a topic and field that exist
in a real recording (GCS recording for rdcdrc-layout.json, onboard log for
rdcdrc-onboard-layout.json), and evaluated on that recording each plotted path gives the
numbers it is labelled with (the roll reference reaches the scenario's 10 deg step, the true
torque is the hung load's m g y)."""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from gcs_procs import REPO, run_gcs

from logio.reader import iter_messages, open_log

LAYOUT = REPO / "docs" / "foxglove" / "rdcdrc-layout.json"
ONBOARD_LAYOUT = REPO / "docs" / "foxglove" / "rdcdrc-onboard-layout.json"
SCENARIO = """
name = "layout-check"
title = "Layout check: a 10 deg roll step and a 0.1 kg load at y = 0.1 m"
duration_s = 3.0
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 0.3
end_s = 2.8
value_deg = 10.0
[[event]]
at_s = 1.0
kind = "load"
mass_kg = 0.1
x_m = 0.0
y_m = 0.1
duration_s = 1.5
"""
LOAD_TORQUE_NM = 0.1 * 9.81 * 0.1  # m g y: the hung load's torque about x
# FoxQL functions the layouts use, and what they do to a number
FUNCTIONS = {"degrees": lambda v, a: math.degrees(v), "asin": lambda v, a: math.asin(v),
             "mul": lambda v, a: v * a[0], "abs": lambda v, a: abs(v), "negative": lambda v, a: -v}


@dataclass(frozen=True)
class MessagePath:
    topic: str
    filters: tuple[tuple[str, Any], ...]  # (field, value) of {field==value}
    steps: tuple[str | int, ...]  # field names and array indices
    functions: tuple[tuple[str, tuple[float, ...]], ...]


_TOKEN = re.compile(r'\{(?P<ffield>\w+)==(?P<fvalue>"[^"]*"|-?[\d.]+)\}|\.@(?P<func>\w+)(?:\((?P<args>[^)]*)\))?'
                    r'|\.(?P<field>\w+)|\[(?P<index>\d+)\]')


def parse_path(text: str) -> MessagePath:
    m = re.match(r"/[\w/]+", text)
    assert m, f"{text}: does not start with a topic"
    topic, rest, at = m.group(0), text[m.end():], 0
    filters: list[tuple[str, Any]] = []
    steps: list[str | int] = []
    functions: list[tuple[str, tuple[float, ...]]] = []
    while at < len(rest):
        t = _TOKEN.match(rest, at)
        assert t, f"{text}: cannot parse {rest[at:]!r}"
        at = t.end()
        if t.group("ffield"):
            assert not steps and not functions, f"{text}: a filter after a field"
            filters.append((t.group("ffield"), json.loads(t.group("fvalue"))))
        elif t.group("func"):
            args = tuple(float(a) for a in (t.group("args") or "").split(",") if a.strip())
            functions.append((t.group("func"), args))
        else:
            assert not functions, f"{text}: a field after a function"
            steps.append(t.group("field") if t.group("field") else int(t.group("index")))
    return MessagePath(topic, tuple(filters), tuple(steps), tuple(functions))


def layout_paths(layout: dict[str, Any]) -> list[tuple[str, str]]:
    """(panel id, message path) of every panel's paths."""
    out = []
    for pid, cfg in layout["configById"].items():
        for entry in cfg.get("paths", []):
            out.append((pid, entry["value"]))
        if "topicPath" in cfg:
            out.append((pid, cfg["topicPath"]))
    return out


def leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
    return leaves(node["first"]) + leaves(node["second"])


def schema_of(log_path: Path) -> dict[str, dict[str, Any]]:
    with open_log(log_path) as log:
        assert log.summary is not None
        return {ch.topic: json.loads(log.summary.schemas[ch.schema_id].data)
                for ch in log.summary.channels.values() if ch.schema_id}


def walk_schema(path: MessagePath, schema: dict[str, Any], text: str) -> dict[str, Any]:
    props = schema.get("properties", {})
    for field, _value in path.filters:
        assert field in props, f"{text}: filter field {field!r} is not a field of {path.topic}"
    node = schema
    for step in path.steps:
        if isinstance(step, int):
            assert node.get("type") == "array", f"{text}: [{step}] on a field that is not an array"
            assert step < node.get("minItems", 0), f"{text}: index {step} beyond the array's {node.get('minItems')}"
            node = node["items"]
        else:
            fields = sorted(node.get("properties", {}))
            assert step in fields, f"{text}: {step!r} is not a field ({fields})"
            node = node["properties"][step]
    return node


def evaluate(path: MessagePath, payload: dict[str, Any]) -> Any:
    """The value Foxglove plots for one message (None: filtered out)."""
    if any(payload.get(f) != v for f, v in path.filters):
        return None
    value: Any = payload
    for step in path.steps:
        value = value[step]
    for name, args in path.functions:
        value = FUNCTIONS[name](value, args)
    return value


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("foxlayout")
    (d / "s.toml").write_text(SCENARIO)
    rec = d / "gcs.mcap"
    res = run_gcs("fly", "--lockstep", "--scenario", str(d / "s.toml"), "--record", str(rec), "--log-dir", str(d),
                  "--no-progress", cwd=REPO)
    assert res.returncode == 0, res.stderr
    onboard = sorted(d.glob("sitl-*.mcap"))
    assert len(onboard) == 1, list(d.iterdir())
    return rec, onboard[0]


def series(log_path: Path, paths: list[MessagePath]) -> dict[MessagePath, list[float]]:
    wanted = {p.topic for p in paths}
    out: dict[MessagePath, list[float]] = {p: [] for p in paths}
    for topic, _lt, _pt, payload in iter_messages(log_path, sorted(wanted)):
        assert isinstance(payload, dict)
        for p in paths:
            if p.topic == topic:
                v = evaluate(p, payload)
                if v is not None:
                    out[p].append(v)
    return out


def labelled(layout: dict[str, Any]) -> dict[str, MessagePath]:
    return {e["label"]: parse_path(e["value"]) for cfg in layout["configById"].values() for e in cfg.get("paths", [])}


@pytest.mark.parametrize("layout_file", [LAYOUT, ONBOARD_LAYOUT], ids=["gcs", "onboard"])
def test_layout_is_well_formed(layout_file: Path) -> None:
    layout = json.loads(layout_file.read_text())
    assert set(layout) >= {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"}
    ids = leaves(layout["layout"])
    assert sorted(ids) == sorted(layout["configById"]), "every panel placed once, none missing"
    for pid, cfg in layout["configById"].items():
        assert pid.split("!")[0] in ("Plot", "RawMessages", "Parameters"), pid
        for entry in cfg.get("paths", []):
            assert entry["timestampMethod"] == "receiveTime" and entry["enabled"] and entry["label"]
        assert cfg.get("foxglovePanelTitle"), pid


@pytest.mark.parametrize("which", ["gcs", "onboard"])
def test_every_path_names_a_topic_and_field_of_a_real_recording(which: str, logs: tuple[Path, Path]) -> None:
    log_path = logs[0] if which == "gcs" else logs[1]
    layout = json.loads((LAYOUT if which == "gcs" else ONBOARD_LAYOUT).read_text())
    schemas = schema_of(log_path)
    parsed: list[tuple[str, str, MessagePath]] = []
    for pid, text in layout_paths(layout):
        path = parse_path(text)
        assert path.topic in schemas, f"{pid}: {text}: no topic {path.topic} in the recording"
        leaf = walk_schema(path, schemas[path.topic], text)
        for name, _args in path.functions:
            assert name in FUNCTIONS, f"{text}: unknown function @{name}"
        if pid.startswith("Plot!"):
            assert leaf.get("type") in ("number", "integer"), f"{text}: plots {leaf.get('type')}, not a number"
        parsed.append((pid, text, path))
    got = series(log_path, [p for _pid, _t, p in parsed])
    for pid, text, path in parsed:
        values = got[path]
        assert values, f"{pid}: {text}: no message of the recording matches (filter {path.filters})"
        if pid.startswith("Plot!"):
            assert all(math.isfinite(v) for v in values), f"{text}: non-finite values"


def test_the_gcs_layout_plots_what_its_labels_say(logs: tuple[Path, Path]) -> None:
    layout = json.loads(LAYOUT.read_text())
    by_label = labelled(layout)
    got = series(logs[0], list(by_label.values()))
    # the reference of the roll step: 10 deg sent, the TD output reaching it
    assert max(got[by_label["setpoint roll (sent)"]]) == pytest.approx(10.0, abs=1e-3)
    assert max(got[by_label["η_r1 roll (TD output, ATTITUDE_TARGET)"]]) == pytest.approx(10.0, abs=0.05)
    assert 8.0 < max(got[by_label["roll (ATTITUDE)"]]) < 20.0  # degrees (the step, and the load's push)
    assert max(abs(v) for v in got[by_label["setpoint pitch (sent)"]]) < 1e-6
    # the true torque: the 0.1 kg load at y = 0.1 m
    assert max(abs(v) for v in got[by_label["torque roll"]]) == pytest.approx(LOAD_TORQUE_NM, rel=0.02)
    assert max(abs(v) for v in got[by_label["u_D roll"]]) > 0
    assert max(abs(v) for v in got[by_label["f̂_v roll"]]) > 0


def test_the_onboard_layout_plots_what_its_labels_say(logs: tuple[Path, Path]) -> None:
    layout = json.loads(ONBOARD_LAYOUT.read_text())
    by_label = labelled(layout)
    got = series(logs[1], list(by_label.values()))
    assert max(got[by_label["setpoint roll"]]) == pytest.approx(10.0, abs=1e-6)
    assert max(got[by_label["η_r1 roll (TD output)"]]) == pytest.approx(10.0, abs=0.05)
    assert max(abs(v) for v in got[by_label["torque roll"]]) == pytest.approx(LOAD_TORQUE_NM, rel=0.02)
    assert len(got[by_label["u_D roll"]]) >= 3000  # every 1 ms tick of the 3 s flight
