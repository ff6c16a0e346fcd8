"""Scenarios as text: a Scenario (protocol.scenario_model) written back as the scenario
file that protocol.scenario parses into it (docs/scenarios.md). Pure: text out, no file.

A Scenario built in code is recorded with this text (the recording's `scenario_toml`), so
`gcs report` can rebuild it: it parses back to the same events and the same reference
(floats as their repr, angles in degrees as the format has them, a csv segment's samples
inline as `data`).
"""

from __future__ import annotations

import json
import math

from protocol.scenario_model import (
    AXES,
    CsvSegment,
    FailureEvent,
    GustEvent,
    LinkEvent,
    LoadEvent,
    RampSegment,
    Scenario,
    SineSegment,
    StepSegment,
)

__all__ = ["scenario_toml"]


def _toml_str(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)


def _num(x: float) -> str:
    return repr(float(x))


def scenario_toml(scenario: Scenario) -> str:
    """The scenario file (TOML, docs/scenarios.md) that parses back to `scenario`; angles in
    degrees as the format has them (a csv segment's samples inline as `data`)."""
    lines = [f"name = {_toml_str(scenario.name)}", f"title = {_toml_str(scenario.title)}",
             f"duration_s = {_num(scenario.duration_s)}"]
    if scenario.paper_table:
        lines.append(f"paper_table = {_toml_str(scenario.paper_table)}")
    deg = math.degrees
    for seg in scenario.segments:
        lines += ["", "[[setpoint]]", f'axis = "{AXES[seg.axis]}"', f'kind = "{seg.kind}"',
                  f"start_s = {_num(seg.start_s)}", f"end_s = {_num(seg.end_s)}"]
        if isinstance(seg, StepSegment):
            lines.append(f"value_deg = {_num(deg(seg.value_rad))}")
        elif isinstance(seg, RampSegment):
            lines += [f"from_deg = {_num(deg(seg.from_rad))}", f"to_deg = {_num(deg(seg.to_rad))}"]
        elif isinstance(seg, SineSegment):
            lines += [f"amplitude_deg = {_num(deg(seg.amplitude_rad))}", f"freq_hz = {_num(seg.freq_hz)}",
                      f"phase_deg = {_num(deg(seg.phase_rad))}"]
        elif isinstance(seg, CsvSegment):
            rows = "\n".join(f"{_num(t)},{_num(deg(v))}" for t, v in zip(seg.t_s, seg.value_rad))
            lines.append(f'data = """\n{rows}\n"""')
    for ev in scenario.events:
        lines += ["", "[[event]]", f"at_s = {_num(ev.at_s)}", f'kind = "{ev.kind}"']
        if isinstance(ev, LoadEvent):
            t = ev.torque_Nm
            lines += [f"mass_kg = {_num(ev.mass_kg)}", f"x_m = {_num(ev.x_m)}", f"y_m = {_num(ev.y_m)}",
                      f"duration_s = {_num(ev.duration_s)}", f"torque_Nm = [{_num(t[0])}, {_num(t[1])}, {_num(t[2])}]"]
        elif isinstance(ev, GustEvent):
            lines += [f"peak1_N = {_num(ev.peak1_N)}", f"peak2_N = {_num(ev.peak2_N)}",
                      f"decay_s = {_num(ev.decay_s)}"]
        elif isinstance(ev, FailureEvent):
            lines += [f"unit = {_toml_str(ev.unit)}", f"type = {_toml_str(ev.type)}", f"instance = {ev.instance}"]
        elif isinstance(ev, LinkEvent):
            if ev.profile:
                lines.append(f"profile = {_toml_str(ev.profile)}")
            lines += [f"{name} = {_num(value)}" for name, value in ev.values]
    if scenario.paper_max_error_deg:
        lines += ["", "[paper_max_error_deg]"]
        for ctrl, vals in scenario.paper_max_error_deg.items():
            lines.append(f"{ctrl} = [{', '.join(_num(x) for x in vals)}]")
    return "\n".join(lines) + "\n"
