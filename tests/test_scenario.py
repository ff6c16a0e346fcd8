"""protocol.scenario: tagged segment and event types, what an event means, and refused faults."""

from __future__ import annotations

import math

import pytest

from protocol.link import CMD_SIM_GUST, CMD_SIM_LOAD, CMD_SIM_RESET
from protocol.scenario import (
    ClearEvent,
    CommandAction,
    CsvSegment,
    Event,
    FailureEvent,
    GustEvent,
    LinkEvent,
    LoadEvent,
    ParamAction,
    RampSegment,
    ResetEvent,
    Scenario,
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
    assert builtin_scenario_names() == ["motor-failure", "paper-1", "paper-2", "paper-3"]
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
    # failure events: unit, type of that unit, instance in range
    ('[[event]]\nat_s = 1.0\nkind = "failure"\nunit = "baro"\ntype = "off"\n', 6, "unit",
     "'baro' is not one of motor, gyro"),
    ('[[event]]\nat_s = 1.0\nkind = "failure"\nunit = "motor"\ntype = "stuck"\n', 7, "type",
     "'stuck' is not a failure of a motor; valid: ok, off, wrong"),
    ('[[event]]\nat_s = 1.0\nkind = "failure"\nunit = "gyro"\ntype = "wrong"\n', 7, "type",
     "valid: ok, stuck, garbage, delayed"),
    ('[[event]]\nat_s = 1.0\nkind = "failure"\nunit = "motor"\ntype = "off"\ninstance = 5\n', 8, "instance",
     "5 must be a whole number from 0 (all) to 4"),
    ('[[event]]\nat_s = 1.0\nkind = "failure"\nunit = "motor"\ntype = "off"\ninstance = 1.0\n', 8, "instance",
     "must be a whole number"),
    ('[[event]]\nat_s = 1.0\nkind = "failure"\nunit = "motor"\ntype = "off"\nmotor = 1\n', 8, "motor",
     "unknown field of a failure event; valid: at_s, kind, unit, type, instance"),
    # link events: LINK_* keys of the table only, each validated as a PARAM_SET would be
    ('[[event]]\nat_s = 1.0\nkind = "link"\nLINK_LOSS = 30\n', 6, "LINK_LOSS",
     "unknown field of a link event; valid: at_s, kind, profile, LINK_LAT_MS"),
    ('[[event]]\nat_s = 1.0\nkind = "link"\nLINK_LOSS_PCT = 130\n', 6, "LINK_LOSS_PCT",
     "130 is out of range; valid range [0, 100]"),
    ('[[event]]\nat_s = 1.0\nkind = "link"\nLINK_BAUD = "fast"\n', 6, "LINK_BAUD", "expected a number"),
    ('[[event]]\nat_s = 1.0\nkind = "link"\nprofile = "carrier-pigeon"\n', 6, "profile",
     "'carrier-pigeon' is not one of perfect, wifi, sik-57k"),
    ('[[event]]\nat_s = 1.0\nkind = "link"\n', 3, "profile", "a link event needs a profile or LINK_* values"),
    ('[[event]]\nat_s = 1.0\nkind = "link"\nSIM_MASS = 1.0\n', 6, "SIM_MASS", "unknown field of a link event"),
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


def test_a_failure_event_is_the_enable_then_mav_cmd_inject_failure():
    text = BASE + ('[[event]]\nat_s = 10.0\nkind = "failure"\nunit = "motor"\ntype = "wrong"\ninstance = 1\n'
                   '[[event]]\nat_s = 12.0\nkind = "failure"\nunit = "gyro"\ntype = "delayed"\n')
    motor, gyro = parse_scenario(text).events
    assert motor == FailureEvent(10.0, unit="motor", type="wrong", instance=1)
    # MAVLink's numbers (common.xml): INJECT_FAILURE 420, SYSTEM_MOTOR 101, WRONG 4; SENSOR_GYRO 0, DELAYED 6
    assert motor.command() == (420, (101.0, 4.0, 1.0, 0.0, 0.0, 0.0, 0.0))
    assert motor.actions() == (ParamAction("SYS_FAILURE_EN", 1.0),
                               CommandAction(420, (101.0, 4.0, 1.0, 0.0, 0.0, 0.0, 0.0)))
    assert gyro.command() == (420, (0.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0))  # instance defaults to 0 = all
    assert event_tick(motor) == 10_000
    with pytest.raises(ValueError, match="failure type 'garbage' of a motor"):
        FailureEvent(1.0, unit="motor", type="garbage")


def test_a_link_event_is_parameter_sets_a_profile_then_the_values_given():
    text = BASE + '[[event]]\nat_s = 5.0\nkind = "link"\nprofile = "sik-57k"\nLINK_LOSS_PCT = 30\n'
    (ev,) = parse_scenario(text).events
    assert isinstance(ev, LinkEvent) and ev.profile == "sik-57k"
    # the profile's values (protocol.link_profiles), LINK_LOSS_PCT overridden, in the table's order
    assert ev.actions() == (ParamAction("LINK_LAT_MS", 10.0), ParamAction("LINK_JIT_MS", 2.0),
                            ParamAction("LINK_REORDER", 0.0), ParamAction("LINK_LOSS_PCT", 30.0),
                            ParamAction("LINK_BURST", 3.0), ParamAction("LINK_BAUD", 57600.0),
                            ParamAction("LINK_QUEUE", 16.0), ParamAction("LINK_HALF_DUPLEX", 1.0))
    (only,) = parse_scenario(BASE + '[[event]]\nat_s = 5.0\nkind = "link"\nLINK_SEED = 7\n').events
    assert only.actions() == (ParamAction("LINK_SEED", 7.0),)
    with pytest.raises(TypeError, match="use actions"):
        only.command()
    # a disturbance's actions are its one command
    assert ClearEvent(1.0).actions() == (CommandAction(CMD_SIM_LOAD, (0.0,) * 7),)


def test_the_shipped_motor_failure_scenario_is_paper_2_with_motor_1_at_half_thrust_from_10_s():
    scen = load_scenario("motor-failure")
    paper = load_scenario("paper-2")
    loads = [e for e in scen.events if isinstance(e, LoadEvent)]
    assert loads == list(paper.events) and scen.duration_s == paper.duration_s
    (fail,) = [e for e in scen.events if isinstance(e, FailureEvent)]
    assert (fail.at_s, fail.unit, fail.type, fail.instance) == (10.0, "motor", "wrong", 1)


# --- event ranges: the vehicle's own limits, checked in the file --------------------------------

_LOAD = '[[event]]\nat_s = 1.0\nkind = "load"\n'
_GUST = '[[event]]\nat_s = 1.0\nkind = "gust"\npeak1_N = 1.0\npeak2_N = 1.0\n'


@pytest.mark.parametrize("body, fieldname, why", [
    (_LOAD + "mass_kg = 20.0\n", "mass_kg", "20 is out of range; the vehicle takes [0, 10]"),
    (_LOAD + "mass_kg = -0.5\n", "mass_kg", "-0.5 is out of range; the vehicle takes [0, 10]"),
    (_LOAD + "mass_kg = 0.1\nx_m = 16\n", "x_m", "16 is out of range; the vehicle takes [-2, 2]"),
    (_LOAD + "mass_kg = 0.1\ny_m = -2.5\n", "y_m", "-2.5 is out of range; the vehicle takes [-2, 2]"),
    (_LOAD + "mass_kg = 0.1\nduration_s = 1e9\n", "duration_s",
     "1e+09 is out of range; the vehicle takes [0, 86400]"),
    (_LOAD + "torque_Nm = [0.0, -10.5, 0.0]\n", "torque_Nm",
     "-10.5 is out of range; the vehicle takes [-10, 10] per axis"),
    (_GUST.replace("peak1_N = 1.0", "peak1_N = 50.5"), "peak1_N", "50.5 is out of range; the vehicle takes [0, 50]"),
    (_GUST.replace("peak2_N = 1.0", "peak2_N = 1e3"), "peak2_N", "1000 is out of range; the vehicle takes [0, 50]"),
    (_GUST + "decay_s = 601\n", "decay_s", "601 is out of range; the vehicle takes (0, 600]"),
    (_GUST + "decay_s = 0\n", "decay_s", "0 is out of range; the vehicle takes (0, 600]"),
    ('[[event]]\nat_s = 1.0\nkind = "failure"\nunit = "gyro"\ntype = "stuck"\ninstance = 2\n', "instance",
     "2 must be a whole number from 0 (all) to 1"),
])
def test_every_event_field_outside_the_vehicles_range_is_refused_with_its_line(body, fieldname, why):
    text = BASE + body
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, "r.toml")
    line = max(i for i, t in enumerate(text.splitlines(), 1) if t.startswith(f"{fieldname} ="))  # the event's
    assert str(ei.value) == f"r.toml:{line}: field '{fieldname}': {why}"


def test_the_file_check_and_the_vehicle_share_one_limit():
    """At each limit the file is accepted and the vehicle flies the event without a refusal; just
    beyond it (an event built in code, which skips the file check) the vehicle refuses it with its
    own words, which the campaign then marks as a failed row."""
    from protocol.scenario import (
        MAX_DURATION_S,
        MAX_GUST_DECAY_S,
        MAX_GUST_N,
        MAX_LOAD_ARM_M,
        MAX_LOAD_KG,
        MAX_LOAD_TORQUE_NM,
    )
    from sitl.link import handler
    from sitl.runners.offline import run_offline
    from sitl.studies.campaign.runner import refusals

    assert (handler.MAX_LOAD_KG, handler.MAX_GUST_N) == (MAX_LOAD_KG, MAX_GUST_N)
    edge = parse_scenario(BASE.replace("30.0", "0.3") + _LOAD.replace("1.0", "0.1") +
                          f"mass_kg = {MAX_LOAD_KG}\nx_m = {-MAX_LOAD_ARM_M}\ny_m = {MAX_LOAD_ARM_M}\n"
                          f"duration_s = {MAX_DURATION_S}\ntorque_Nm = [{MAX_LOAD_TORQUE_NM}, 0.0, 0.0]\n"
                          + _GUST.replace("1.0", "0.1", 1).replace("peak1_N = 1.0", f"peak1_N = {MAX_GUST_N}")
                          + f"decay_s = {MAX_GUST_DECAY_S}\n", "edge.toml")
    flight = run_offline(edge, "pid")
    assert refusals(flight.notes) == ()
    beyond = Scenario("beyond", "", 0.3, (), (LoadEvent(0.1, mass_kg=MAX_LOAD_KG * 2),
                                              GustEvent(0.2, peak1_N=MAX_GUST_N + 1, peak2_N=0.0)))
    flight = run_offline(beyond, "pid")
    said = (f"load refused: mass {MAX_LOAD_KG * 2:g} kg must be in [0, {MAX_LOAD_KG:g}], duration 0 s in "
            f"[0, {MAX_DURATION_S:g}]",
            f"gust refused: peaks must be in [0, {MAX_GUST_N:g}] N, decay in (0, {MAX_GUST_DECAY_S:g}] s")
    notes = refusals(flight.notes)
    assert len(notes) == 2  # each as the first STATUSTEXT of its text (50 characters) says it
    assert all(len(n) >= 40 and text.startswith(n) for n, text in zip(notes, said)), notes
