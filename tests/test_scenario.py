"""protocol.scenario: tagged segment and event types, what an event means, and refused faults."""

from __future__ import annotations

import math

import pytest

from protocol.link import CMD_SIM_GUST, CMD_SIM_LOAD, CMD_SIM_RESET
from protocol.scenario import (
    ClearEvent,
    CsvSegment,
    Event,
    GustEvent,
    LoadEvent,
    RampSegment,
    ResetEvent,
    ScenarioError,
    SineSegment,
    StepSegment,
    builtin_scenario_names,
    event_tick,
    load_scenario,
    parse_scenario,
)

ALL_KINDS = """
name = "kinds"
duration_s = 10.0
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 1.0
end_s = 2.0
value_deg = 5.0
[[setpoint]]
axis = "pitch"
kind = "ramp"
start_s = 0.0
end_s = 4.0
from_deg = 0.0
to_deg = 8.0
[[setpoint]]
axis = "yaw"
kind = "sine"
amplitude_deg = 2.0
freq_hz = 0.5
[[setpoint]]
axis = "roll"
kind = "csv"
start_s = 5.0
end_s = 9.0
data = "t_s,value_deg\\n0,0\\n2,4\\n"
[[event]]
at_s = 6.0
kind = "reset"
[[event]]
at_s = 2.5
kind = "gust"
peak1_N = 0.6
peak2_N = 0.4
[[event]]
at_s = 1.0
kind = "load"
mass_kg = 0.1
y_m = 0.1
duration_s = 3.0
torque_Nm = [0.0, 0.0, 0.01]
[[event]]
at_s = 4.0
kind = "clear"
"""


def test_each_kind_parses_to_its_own_type_with_units_in_the_names():
    sc = parse_scenario(ALL_KINDS, "kinds.toml")
    assert [type(s) for s in sc.segments] == [StepSegment, RampSegment, SineSegment, CsvSegment]
    assert [s.kind for s in sc.segments] == ["step", "ramp", "sine", "csv"]
    # events come sorted by time, each its own type
    assert [type(e) for e in sc.events] == [LoadEvent, GustEvent, ClearEvent, ResetEvent]
    assert all(isinstance(e, Event) for e in sc.events)
    assert sc.reference_rad(1.5)[0] == pytest.approx(math.radians(5.0))
    assert sc.reference_rad(2.0)[1] == pytest.approx(math.radians(4.0))
    assert sc.reference_rad(6.0)[0] == pytest.approx(math.radians(2.0))  # csv halfway
    assert sc.n_ticks == 10_000 and not sc.step_reference
    assert load_scenario("paper-1").step_reference and not load_scenario("paper-2").step_reference


def test_an_event_says_what_it_means_as_one_mavlink_command():
    load, gust, clear, reset = parse_scenario(ALL_KINDS).events
    assert load.command() == (CMD_SIM_LOAD, (0.1, 0.0, 0.1, 3.0, 0.0, 0.0, 0.01))
    assert gust.command() == (CMD_SIM_GUST, (0.6, 0.4, 2.0, 0.0, 0.0, 0.0, 0.0))  # decay defaults to 2 s
    assert clear.command() == (CMD_SIM_LOAD, (0.0,) * 7)  # a load with every param zero clears them all
    assert reset.command() == (CMD_SIM_RESET, (0.0,) * 7)
    assert [event_tick(e) for e in (load, gust, clear, reset)] == [1000, 2500, 4000, 6000]


def test_shipped_scenarios_mean_what_the_paper_says():
    assert builtin_scenario_names() == ["paper-1", "paper-2", "paper-3"]
    w1, w2 = load_scenario("paper-2").events
    assert w1.command() == (CMD_SIM_LOAD, (0.1, 0.0, 0.1, 10.0, 0.0, 0.0, 0.0)) and w1.at_s == 10.0
    assert w2.command() == (CMD_SIM_LOAD, (0.2, 0.1, 0.0, 10.0, 0.0, 0.0, 0.0)) and w2.at_s == 15.0
    (gust,) = load_scenario("paper-3").events
    assert gust.command() == (CMD_SIM_GUST, (0.6, 0.4, 2.0, 0.0, 0.0, 0.0, 0.0))


def test_the_legacy_event_call_builds_the_tagged_type():
    e = Event(0.0, "load", mass_kg=0.2, x_m=0.1)
    assert e == LoadEvent(0.0, mass_kg=0.2, x_m=0.1)
    assert Event(1.0, "clear") == ClearEvent(1.0)
    with pytest.raises(ValueError, match="unknown event kind 'wind'"):
        Event(0.0, "wind")


BASE = 'name = "x"\nduration_s = 30.0\n'


@pytest.mark.parametrize("body, where, fieldname, why", [
    # a misspelt key of a load: refused, not ignored (the weight would hang for ever)
    ('[[event]]\nat_s = 10.0\nkind = "load"\nmass_kg = 0.1\nduraton_s = 10.0\n', 7, "duraton_s",
     "unknown field of a load event; valid: at_s, kind, mass_kg, x_m, y_m, duration_s, torque_Nm"),
    ('[[event]]\nat_s = 1.0\nkind = "gust"\npeak1_N = 0.6\npeak2_N = 0.4\nmass_kg = 1.0\n', 8, "mass_kg",
     "unknown field of a gust event"),
    ('[[event]]\nat_s = 1.0\nkind = "clear"\ny_m = 0.1\n', 6, "y_m", "unknown field of a clear event"),
    ('[[setpoint]]\naxis = "roll"\nkind = "step"\nvalu_deg = 5.0\n', 6, "valu_deg",
     "unknown field of a step setpoint; valid: axis, kind, start_s, end_s, value_deg"),
    ('durration = 3\n', 3, "durration", "unknown field of a scenario"),
    ('[[setpoint]]\naxis = "roll"\nkind = "sinus"\n', 5, "kind", "'sinus' is not one of step, ramp, sine, csv"),
    ('[[event]]\nat_s = 1.0\nkind = "wind"\n', 5, "kind", "'wind' is not one of load, gust, clear, reset"),
    ('[[event]]\nat_s = 1.0\nkind = "gust"\npeak1_N = "big"\npeak2_N = 0.4\n', 6, "peak1_N", "expected a number"),
    ('[[event]]\nat_s = 1.0\nkind = "load"\ntorque_Nm = [1, 2]\n', 6, "torque_Nm", "expected 3 finite numbers"),
])
def test_faults_are_refused_with_file_line_and_field(body, where, fieldname, why):
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(BASE + body, "bad1.toml")
    msg = str(ei.value)
    assert msg.startswith(f"bad1.toml:{where}: field '{fieldname}': ")
    assert why in msg


def test_an_event_after_the_end_is_located_in_file_order():
    text = BASE + ('[[event]]\nat_s = 40.0\nkind = "clear"\n'   # line 3: after the end
                   '[[event]]\nat_s = 1.0\nkind = "clear"\n')
    with pytest.raises(ScenarioError, match=r"^s.toml:4: field 'at_s': 40.0 is after the end"):
        parse_scenario(text, "s.toml")


def test_a_scenario_file_fault_names_the_file(tmp_path):
    p = tmp_path / "w.toml"
    p.write_text(BASE + '[[event]]\nat_s = 1.0\nkind = "load"\nmass = 0.1\n')
    with pytest.raises(ScenarioError, match=rf"^{p}:6: field 'mass': unknown field"):
        load_scenario(str(p))
