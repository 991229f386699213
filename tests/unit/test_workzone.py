"""Work-zone planner: the standards' numbers against the reference's golden table, the layout's
cones against its rules (property tests), one-line errors for every kind of bad file, and the
scenarios it makes: every slot lands on its cone when the leader is at its target (geometry),
and in the simulator (slow)."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents import plan_cmd
from fleet import standards as std
from fleet.errors import ConfigError, PlanningError
from fleet.formation import Slot, desired_pose
from fleet.planning import build_path
from fleet.scenario import PolylineSpec, QuinticSpec, Scenario, load_scenario, parse_scenario
from fleet.workzone import (
    Layout,
    Motion,
    cone_errors,
    formation,
    layout_scenarios,
    load_zone,
    parse_zone,
    plan_zone,
    scenario_toml,
    tuned_mpc,
)

ZONES = Path(__file__).resolve().parents[2] / "deploy" / "zones"

# --- the golden table: WORKZONE.md (California Table 6H-4), W = 12 ft --------------------------

SPEEDS = (20, 25, 30, 35, 40, 45, 50, 55, 60, 65, 70, 75)
GOLDEN = {
    "merging": (80, 125, 180, 245, 320, 540, 600, 660, 720, 780, 840, 900),
    "shifting": (40, 63, 90, 123, 160, 270, 300, 330, 360, 390, 420, 450),
    "shoulder": (27, 42, 60, 82, 107, 180, 200, 220, 240, 260, 280, 300),
}


@pytest.mark.parametrize("kind", sorted(GOLDEN))
@pytest.mark.parametrize("i", range(len(SPEEDS)))
def test_taper_lengths_match_the_golden_table(kind: str, i: int) -> None:
    S = SPEEDS[i]
    r = std.taper_length_ft(12.0, S, kind)  # type: ignore[arg-type]
    assert std.whole_feet_up(r.value) == GOLDEN[kind][i]
    assert "MUTCD Table 6C-4" in r.rule
    assert ("W S^2/60" in r.rule) == (S <= 40)
    if kind != "merging":
        assert "Table 6C-3" in r.rule


def test_merging_taper_formula_values_exactly() -> None:
    assert std.taper_length_ft(12.0, 40).value == pytest.approx(12 * 40**2 / 60, rel=1e-15)
    assert std.taper_length_ft(12.0, 55).value == pytest.approx(660.0, rel=1e-15)
    # the planner's zone takes the metre width of a 12 ft lane and gets the same 660 ft
    assert std.taper_length(3.6576, 55, "mph", "merging").value == pytest.approx(660 * std.M_PER_FT, rel=1e-12)


def test_the_speeds_the_table_skips_take_the_high_branch() -> None:
    for S in (41, 42, 43, 44, 40.5):
        r = std.taper_length_ft(12.0, S)
        assert r.value == pytest.approx(12.0 * S)  # L = W S
        assert "41-44 mph" in r.rule and "longer taper" in r.rule
        assert r.value > 12.0 * S * S / 60.0  # the longer (conservative) of the two
    for S in (61, 65, 69):
        r = std.taper_length_m(3.6, S)
        assert r.value == pytest.approx(3.6 * S / 1.6)
        assert "61-69 km/h" in r.rule
    assert "41-44" not in std.taper_length_ft(12.0, 45).rule


def test_metric_formulas() -> None:
    assert std.taper_length_m(3.6, 50).value == pytest.approx(3.6 * 50**2 / 155)
    assert std.taper_length_m(3.6, 60).value == pytest.approx(3.6 * 60**2 / 155)
    assert std.taper_length_m(3.6, 70).value == pytest.approx(3.6 * 70 / 1.6)
    assert std.taper_length_m(3.6, 100).value == pytest.approx(225.0)
    assert std.taper_length_m(3.6, 100, "shifting").value == pytest.approx(112.5)
    assert std.taper_length_m(3.6, 100, "shoulder").value == pytest.approx(75.0)
    assert "MUTCD 2003 metric Table 6C-4" in std.taper_length_m(3.6, 50).rule


@pytest.mark.parametrize("kmh", [30, 40, 50, 80, 100, 110])
def test_metric_and_us_formulas_agree_at_the_same_speed(kmh: float) -> None:
    """The 2003 metric constants (155, 1.6) are the US ones (60, 1) converted and rounded."""
    W = 3.6576  # 12 ft
    us = std.taper_length(W, kmh / std.KMH_PER_MPH, "mph", "merging").value
    metric = std.taper_length(W, kmh, "kmh", "merging").value
    assert metric == pytest.approx(us, rel=0.01)


widths = st.floats(0.5, 40.0)
mph = st.floats(1.0, 90.0)


@given(W=widths, S=mph, dW=st.floats(1e-9, 1e-3), kind=st.sampled_from(["merging", "shifting", "shoulder"]))
def test_taper_length_is_continuous_and_linear_in_w(W: float, S: float, dW: float, kind: str) -> None:
    a = std.taper_length_ft(W, S, kind).value  # type: ignore[arg-type]
    b = std.taper_length_ft(W + dW, S, kind).value  # type: ignore[arg-type]
    slope = S if S > 40 else S * S / 60.0  # dL/dW, times the taper factor <= 1
    assert 0.0 < b - a <= slope * dW * (1 + 1e-6) + 1e-9
    assert a / W == pytest.approx(b / (W + dW), rel=1e-9)


@given(W=widths, S1=mph, S2=mph)
def test_taper_length_is_monotone_in_s_within_each_branch(W: float, S1: float, S2: float) -> None:
    lo, hi = sorted((S1, S2))
    if lo == hi or (lo <= 40.0 < hi):
        return
    assert std.taper_length_ft(W, lo).value < std.taper_length_ft(W, hi).value


@given(W=st.floats(0.2, 12.0), S1=st.floats(1.0, 150.0), S2=st.floats(1.0, 150.0))
def test_metric_taper_length_is_monotone_in_s_within_each_branch(W: float, S1: float, S2: float) -> None:
    lo, hi = sorted((S1, S2))
    if lo == hi or (lo <= 60.0 < hi):
        return
    assert std.taper_length_m(W, lo).value < std.taper_length_m(W, hi).value


def test_spacing_rules_and_tables() -> None:
    assert std.taper_spacing_max(55, "mph").value == pytest.approx(55 * std.M_PER_FT)
    assert std.tangent_spacing_max(55, "mph").value == pytest.approx(110 * std.M_PER_FT)
    # km/h converted to mph: 88.5139 km/h is 55 mph
    assert std.taper_spacing_max(55 * std.KMH_PER_MPH, "kmh").value == pytest.approx(55 * std.M_PER_FT)
    a, b, c = std.advance_warning("freeway", 55, "mph")
    assert (a.value, b.value, c.value) == pytest.approx((1000 * std.M_PER_FT, 1500 * std.M_PER_FT, 2640 * std.M_PER_FT))
    assert std.advance_warning("urban", 25, "mph")[0].value == pytest.approx(100 * std.M_PER_FT)
    assert std.advance_warning("urban", 35, "mph")[0].value == pytest.approx(250 * std.M_PER_FT)
    assert std.advance_warning("urban", 45, "mph")[0].value == pytest.approx(350 * std.M_PER_FT)
    assert std.advance_warning("rural", 45, "mph")[2].value == pytest.approx(500 * std.M_PER_FT)
    assert std.buffer_length(55, "mph").value == pytest.approx(495 * std.M_PER_FT)
    assert std.buffer_length(57, "mph").value == pytest.approx(570 * std.M_PER_FT)  # next row up
    assert "next row up" in std.buffer_length(57, "mph").rule
    with pytest.raises(PlanningError, match="standard.buffer_m"):
        std.buffer_length(80, "mph")
    assert std.jtg_buffer_m(60, False).value == 80.0
    assert std.jtg_buffer_m(60, True).value == 100.0
    assert std.jtg_buffer_m(65, False).value == 100.0  # next row up: 70 km/h
    assert std.jtg_buffer_m(10, False).value == 40.0
    assert std.speed_steps_kmh(100, 60) == [80.0, 60.0]
    assert std.speed_steps_kmh(120, 60) == [100.0, 80.0, 60.0]
    assert std.speed_steps_kmh(60, 60) == []
    for a_, b_ in ((115, 40), (100, 45), (80, 70)):
        steps = [a_, *std.speed_steps_kmh(a_, b_)]
        assert steps[-1] == b_ and all(0 < x - y <= 20 for x, y in zip(steps, steps[1:]))


# --- a zone file to edit ------------------------------------------------------------------------

ZONE = """\
name = "t"
speed_limit = 55
speed_unit = "mph"
[road]
lanes = 2
lane_width_m = 3.6576
shoulder_width_m = 3.048
geometry = { kind = "straight", origin = [0.0, 0.0], heading_deg = 0.0, length_m = 3000.0 }
[closure]
side = "right"
start_m = 2000.0
length_m = 200.0
[standard]
kind = "mutcd"
road_type = "freeway"
[robots]
count = 30
radius_m = 0.23
[staging]
travel_m = 100.0
"""


def edit(old: str, new: str, text: str = ZONE) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def test_the_reference_example_plans_as_the_reference_says() -> None:
    lay = plan_zone(parse_zone(ZONE))
    names = [p.name for p in lay.parts]
    assert names == [
        "advance warning area", "transition area (merging taper)", "buffer space", "work space",
        "termination area (downstream taper)",
    ]
    taper = lay.parts[1]
    assert taper.length.value / std.M_PER_FT == pytest.approx(660.0)
    assert "L = W S for S >= 45 mph" in taper.length.rule
    assert taper.cones == 13  # W + 1 for a 12 ft lane at S >= 45 mph (WORKZONE.md)
    assert lay.parts[2].length.value / std.M_PER_FT == pytest.approx(495.0)
    assert lay.parts[4].length.value / std.M_PER_FT == pytest.approx(100.0)
    assert [g.label for g in lay.signs] == ["sign A", "sign B", "sign C"]
    assert lay.robots_needed == 26 == len({(c.x_m, c.y_m) for c in lay.cones})
    # the taper runs from the right edge line to the lane line; the tangent stays on the lane line
    assert lay.cones[0].d_m == pytest.approx(-3.6576) and taper.start_m == pytest.approx(2000 - 201.168 - 150.876)
    assert all(c.d_m == pytest.approx(0.0) for c in lay.cones[12:24])
    assert lay.leader_cone.robot_id == "tcr-1" and lay.cones[0].robot_id == "tcr-26"
    json.dumps(lay.to_dict())  # plain JSON types


def test_left_closure_and_shoulder_closure_mirror_and_narrow() -> None:
    left = plan_zone(parse_zone(edit('side = "right"', 'side = "left"')))
    right = plan_zone(parse_zone(ZONE))
    assert [c.d_m for c in left.cones] == pytest.approx([-c.d_m for c in right.cones])
    sh = plan_zone(parse_zone(edit('side = "right"', 'side = "right"\nkind = "shoulder"')))
    taper = sh.parts[1]
    assert "shoulder" in taper.name and "L/3" in taper.length.rule
    assert taper.length.value == pytest.approx(3.048 * 55 / 3.0)  # W = shoulder width, L/3
    assert sh.cones[0].d_m == pytest.approx(-3.6576 - 3.048) and sh.cones[12].d_m == pytest.approx(-3.6576)


def test_agency_overrides_tighten_the_spacing_and_set_the_buffer() -> None:
    z = edit('road_type = "freeway"', 'road_type = "freeway"\nmax_taper_spacing_m = 12.192\nbuffer_m = 100.0\ndownstream_taper_m = 15.24')
    lay = plan_zone(parse_zone(z))
    taper, buffer, _, down = lay.parts[1:]
    assert taper.max_spacing.value == 12.192 and "agency override" in taper.max_spacing.rule
    assert taper.intervals == math.ceil(201.168 / 12.192 - 1e-9)
    assert buffer.length.value == 100.0 and "agency override" in buffer.length.rule
    assert down.length.value == 15.24


def test_metric_mutcd_and_urban_signs() -> None:
    z = edit('speed_unit = "mph"', 'speed_unit = "kmh"').replace("speed_limit = 55", "speed_limit = 50")
    z = z.replace('road_type = "freeway"', 'road_type = "urban"')
    lay = plan_zone(parse_zone(z))
    assert lay.parts[1].length.value == pytest.approx(3.6576 * 50**2 / 155)
    assert "metric" in lay.parts[1].length.rule
    assert lay.signs[0].position.value == pytest.approx(250 * std.M_PER_FT)  # 50 km/h = 31 mph: urban 25-40
    assert lay.display_unit == "m"


# --- property tests: cone counts and spacing ----------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    speed=st.integers(20, 75),
    lane=st.floats(2.7, 4.2),
    length=st.floats(5.0, 800.0),
    taper_override=st.one_of(st.none(), st.floats(0.2, 1.0)),
    tangent_override=st.one_of(st.none(), st.floats(0.2, 1.0)),
)
def test_cone_counts_follow_length_over_spacing(
    speed: int, lane: float, length: float, taper_override: float | None, tangent_override: float | None
) -> None:
    z = edit("speed_limit = 55", f"speed_limit = {speed}")
    z = edit("lane_width_m = 3.6576", f"lane_width_m = {lane!r}", z)
    z = edit("length_m = 200.0", f"length_m = {length!r}", z)
    z = edit("count = 30", "count = 1000", z)
    z = edit("start_m = 2000.0", "start_m = 1000.0", z)
    extra = ""
    if taper_override is not None:
        extra += f"\nmax_taper_spacing_m = {taper_override * speed * std.M_PER_FT!r}"
    if tangent_override is not None:
        extra += f"\nmax_tangent_spacing_m = {tangent_override * 2 * speed * std.M_PER_FT!r}"
    z = edit('road_type = "freeway"', 'road_type = "freeway"' + extra, z)
    lay = plan_zone(parse_zone(z))
    coned = [p for p in lay.parts if p.kind in ("taper", "tangent")]
    rule_max = {"taper": speed * std.M_PER_FT, "tangent": 2 * speed * std.M_PER_FT}
    for p in coned:
        assert p.cones == p.intervals + 1 == math.ceil(p.length.value / p.max_spacing.value - 1e-9) + 1
        assert p.spacing_m <= p.max_spacing.value * (1 + 1e-12)
        assert p.max_spacing.value <= rule_max[p.kind] * (1 + 1e-12)  # never above the rule
        # fewest intervals: one fewer would break the rule
        assert p.length.value / max(1, p.intervals - 1) > p.max_spacing.value * (1 - 1e-9) or p.intervals == 1
        run = lay.cones[p.first_cone : p.first_cone + p.cones]
        gaps = [b.s_m - a.s_m for a, b in zip(run, run[1:])]
        assert max(gaps) <= p.max_spacing.value * lay.scale * (1 + 1e-9)
        assert run[0].part == p.name or p.first_cone > 0  # a shared first cone belongs upstream
    assert lay.robots_needed == sum(p.cones for p in coned) - (len(coned) - 1)
    assert lay.robots_needed <= lay.robots_available
    s = [c.s_m for c in lay.cones]
    assert s == sorted(s)


@settings(max_examples=25, deadline=None)
@given(count=st.integers(1, 40), speed=st.integers(20, 75))
def test_never_more_cones_than_robots(count: int, speed: int) -> None:
    z = edit("count = 30", f"count = {count}", edit("speed_limit = 55", f"speed_limit = {speed}"))
    z = edit("start_m = 2000.0", "start_m = 1500.0", z)
    try:
        lay = plan_zone(parse_zone(z))
    except PlanningError as err:
        msg = str(err)
        needed = int(msg.split("needs ")[1].split()[0])
        assert needed > count and f"{count} available" in msg and "\n" not in msg
        z_all = edit("count = 30", "count = 1000", edit("speed_limit = 55", f"speed_limit = {speed}"))
        assert plan_zone(parse_zone(edit("start_m = 2000.0", "start_m = 1500.0", z_all))).robots_needed == needed
    else:
        assert lay.robots_needed <= count


# --- one-line errors naming the field -----------------------------------------------------------

BAD_FILES = [
    (edit("lanes = 2", "lanez = 2"), "zone.road: unknown field `lanez`"),
    (edit('speed_unit = "mph"', 'speed_unit = "knots"'), "zone.speed_unit: invalid enum value 'knots' (expected one of 'mph', 'kmh')"),
    (edit('kind = "mutcd"', 'kind = "iso"'), "zone.standard.kind: invalid value 'iso' (expected one of 'mutcd', 'gb5768', 'custom')"),
    (edit('road_type = "freeway"', 'road_type = "motorway"'), "zone.standard.road_type: invalid enum value 'motorway' (expected one of 'urban', 'rural', 'freeway')"),
    (edit('side = "right"', 'side = "up"'), "zone.closure.side: invalid enum value 'up' (expected one of 'right', 'left')"),
    (edit('kind = "straight"', 'kind = "spiral"'), "zone.road.geometry.kind: invalid value 'spiral' (expected one of 'straight', 'polyline')"),
    (edit("lane_width_m = 3.6576", "lane_width_m = 0.5"), "zone.road.lane_width_m: expected float >= 1.5"),
    (edit("lane_width_m = 3.6576", "lane_width_m = nan"), "zone.road.lane_width_m"),
    (edit("length_m = 200.0", "length_m = inf"), "zone.closure.length_m"),
    (edit("length_m = 200.0", "length_m = -5.0"), "zone.closure.length_m: expected float > 0"),
    (edit("length_m = 200.0\n", ""), "zone.closure: missing required field `length_m`"),
    (edit("lanes = 2", "lanes = 1"), "zone.closure.lanes: closes 1 of 1 lanes: at least one lane must stay open"),
    (edit("speed_limit = 55", "speed_limit = 200"), "zone.speed_limit: expected <= 90 mph"),
    (edit("speed_limit = 55", "speed_limit = 0"), "zone.speed_limit: expected float > 0"),
    (edit("count = 30", "count = 0"), "zone.robots.count: expected int >= 1"),
    (edit("radius_m = 0.23", "radius_m = 0.0"), "zone.robots.radius_m: expected float > 0"),
    (edit('name = "t"', 'name = "Bad Name"'), "zone.name: expected str of 1-56 lower-case letters"),
    (edit("[robots]", '[robots]\nid_prefix = "a/"'), "zone.robots.id_prefix: expected str of 1-32 letters, digits, '-' or '_'"),
    (edit('name = "t"', "scale = 2.0\nname = \"t\""), "zone.scale: expected float <= 1"),
    (edit('name = "t"', "scale = 0.0\nname = \"t\""), "zone.scale: expected float > 0"),
    (edit('road_type = "freeway"', 'road_type = "freeway"\nmax_taper_spacing_m = 30.0'), "zone.standard.max_taper_spacing_m: 30.0 m is wider than the MUTCD's"),
    (edit('road_type = "freeway"', 'road_type = "freeway"\nmax_tangent_spacing_m = 40.0'), "zone.standard.max_tangent_spacing_m"),
    (edit('road_type = "freeway"', 'road_type = "freeway"\ndownstream_taper_m = 60.0'), "zone.standard.downstream_taper_m: expected 15.24-30.48 m (MUTCD Table 6C-3: 50-100 ft)"),
    (edit('road_type = "freeway"', 'road_type = "freeway"\nwarning_m = 5.0'), "zone.standard: unknown field `warning_m`"),
    (edit("travel_m = 100.0", "travel_m = 100.0\noffset_m = 5.0"), "zone.staging.offset_m: expected <= the right shoulder's width"),
    (edit("travel_m = 100.0", "travel_m = 100.0\nchange_m = 10.0"), "zone.staging.change_m: only with leader = \"in-column\""),
    (edit("travel_m = 100.0", 'travel_m = 100.0\nleader = "in-column"\nchange_m = 99.0'), "zone.staging.change_m: expected <= travel_m - lead-in"),
    (edit("travel_m = 100.0", 'travel_m = 100.0\nleader = "ahead"'), "zone.staging.leader: invalid enum value 'ahead' (expected one of 'in-line', 'in-column')"),
    (edit('side = "right"', 'side = "right"\nkind = "shoulder"\nlanes = 2').replace("lanes = 2\n[road]", "[road]"), "zone.closure.lanes: a shoulder closure closes the shoulder only"),
    (edit('side = "right"', 'side = "right"\nkind = "shoulder"').replace("shoulder_width_m = 3.048", "shoulder_width_m = 0.0"), "zone.road.shoulder_width_m: a shoulder closure needs a right shoulder"),
    (edit("[robots]", "[motion]\nperiod_s = 2.0\n[robots]"), "zone.motion.period_s: expected float <= 1"),
    (edit("[robots]", '[motion]\nspeed = { kind = "trapezoid", cruise_mps = 0.3 }\n[robots]'), "zone.motion.speed: missing required field `accel_mps2`"),
    (edit("[robots]", '[motion]\nspeed = { kind = "trapezoid", cruise_mps = 0.8, accel_mps2 = 0.5 }\n[robots]'), "zone.motion.speed.cruise_mps: expected <= limits.v_mps max (0.5), got 0.8"),
    ("name = [", "invalid TOML"),
]


@pytest.mark.parametrize("text, expected", BAD_FILES, ids=[e for _, e in BAD_FILES])
def test_each_bad_file_gives_one_line_naming_the_field(text: str, expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_zone(text, "zone.toml")
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("zone.toml: ")
    if "(expected one of " in expected:  # the choices, in whatever order msgspec keeps them
        head, choices = expected.split(" (expected one of ")
        got_head, got_choices = msg.split(" (expected one of ")
        assert head in got_head, msg
        assert sorted(choices.rstrip(")").split(", ")) == sorted(got_choices.rstrip(")").split(", ")), msg
    else:
        assert expected in msg, msg


def test_gb5768_file_errors() -> None:
    gb = (ZONES / "g-100kmh-right-lane-gb5768.toml").read_text()
    cases = [
        (gb.replace('speed_unit = "kmh"', 'speed_unit = "mph"').replace("speed_limit = 100", "speed_limit = 60"), "zone.speed_unit: gb5768 speed limits are in km/h"),
        (gb.replace("work_speed_kmh = 60", "work_speed_kmh = 120"), "zone.standard.work_speed_kmh: expected <= speed_limit"),
        (gb.replace("max_taper_spacing_m = 15.0\n", ""), "zone.standard: missing required field `max_taper_spacing_m`"),
    ]
    for text, expected in cases:
        with pytest.raises(ConfigError) as info:
            parse_zone(text, "gb.toml")
        assert expected in str(info.value) and "\n" not in str(info.value)


def test_load_zone_reports_an_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"nothing\.toml: cannot read"):
        load_zone(tmp_path / "nothing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"name = \"\xff\"")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_zone(bad)


# --- planning errors: what is needed ------------------------------------------------------------


def plan_error(text: str) -> str:
    with pytest.raises(PlanningError) as info:
        plan_zone(parse_zone(text))
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def test_too_few_robots_says_how_many_are_needed() -> None:
    assert plan_error(edit("count = 30", "count = 12")) == "robots.count: the layout needs 26 robots (one per cone), 12 available"


def test_impossible_geometry() -> None:
    msg = plan_error(edit("start_m = 2000.0", "start_m = 300.0"))
    assert msg.startswith("closure.start_m:") and "352.0 m of road before the work space" in msg and "taper is longer" in msg
    msg = plan_error(edit("length_m = 3000.0", "length_m = 2100.0"))
    assert msg.startswith("closure.length_m:") and "past the road's end at 2100.0 m" in msg
    msg = plan_error(edit("travel_m = 100.0", "travel_m = 1800.0"))
    assert msg.startswith("staging.travel_m:") and "before the road's start" in msg
    msg = plan_error(edit("length_m = 3000.0", "length_m = 2260.0"))
    assert msg.startswith("staging.travel_m:") and "recovery drives 100.0 m past the last cone" in msg
    poly = edit(
        'geometry = { kind = "straight", origin = [0.0, 0.0], heading_deg = 0.0, length_m = 3000.0 }',
        'geometry = { kind = "polyline", points = [[0.0, 0.0], [2100.0, 0.0], [2900.0, 300.0]], corner_radius_m = 5.0 }',
    )
    assert plan_error(poly).startswith("road.geometry.corner_radius_m: 5 m must exceed the road's half width")


def test_cones_closer_than_a_robot() -> None:
    msg = plan_error(edit('name = "t"', 'name = "t"\nscale = 0.02'))
    assert msg.startswith("cone spacing 0.307 m (termination area (downstream taper)) < robot footprint 0.56 m")
    assert msg.endswith("raise scale or the spacing")
    plan_zone(parse_zone(edit('name = "t"', 'name = "t"\nscale = 0.04')))  # 0.61 m: fits


def test_gb5768_zones_in_order_with_configurable_lengths() -> None:
    lay = plan_zone(load_zone(ZONES / "g-100kmh-right-lane-gb5768.toml"))
    assert [p.name for p in lay.parts] == list(std.GB5768_ZONES)
    assert lay.parts[2].length.value == 80.0 and "JTG H30-2015" in lay.parts[2].length.rule
    assert "CONFIGURABLE" in lay.parts[1].length.rule and lay.parts[5].kind == "area"
    assert [g.label for g in lay.signs] == ["speed limit 60 km/h", "speed limit 80 km/h", "work zone ahead"]
    gb = (ZONES / "g-100kmh-right-lane-gb5768.toml").read_text()
    msg = plan_error(gb.replace("downstream_transition_m = 30.0", "downstream_transition_m = 2.0"))
    assert msg.startswith("standard.downstream_transition_m:") and "width reduction" in msg
    msg = plan_error(gb.replace("work_speed_kmh = 60", "work_speed_kmh = 40").replace("warning_m = 1000.0", "warning_m = 300.0"))
    assert msg.startswith("standard.warning_m:") and "3 speed-limit steps" in msg
    shoulder = plan_zone(parse_zone(gb.replace('side = "right"', 'side = "right"\nkind = "shoulder"')))
    assert shoulder.parts[1].length.value == pytest.approx(234.375 / 3.0)


# --- the formation and the scenarios ------------------------------------------------------------


def end_pose(sc: Scenario) -> tuple[float, float, float]:
    p = build_path(tuple(sc.leader.pose), sc.leader.path)
    x, y, h, _ = p.sample([p.length_m])
    return float(x[0]), float(y[0]), float(h[0])


def check_scenarios(lay: Layout, place: Scenario, recover: Scenario, tol: float = 1e-9) -> None:
    # they are real scenarios: TOML out and back gives the same Struct
    for sc in (place, recover):
        assert parse_scenario(scenario_toml(sc)) == sc
        assert all(f.parent == sc.leader.id for f in sc.followers)  # a star
    cone = {c.robot_id: c for c in lay.cones}
    # placement: the leader's path ends on its cone; then every slot is its robot's cone
    end = end_pose(place)
    lc = lay.leader_cone
    assert place.leader.id == lc.robot_id
    assert math.hypot(end[0] - lc.x_m, end[1] - lc.y_m) < tol
    assert abs(end[2] - lc.heading_rad) < 1e-6
    for f in place.followers:
        x, y, th = desired_pose(end, Slot(f.slot.rho_m, f.slot.psi_rad, f.slot.beta_rad))
        assert math.hypot(x - cone[f.id].x_m, y - cone[f.id].y_m) < tol, f.id
    assert {place.leader.id, *(f.id for f in place.followers)} == set(cone)
    # the robots start in the staging column, the leader at its head
    start = dict(lay.staging)
    assert tuple(place.leader.pose) == start[place.leader.id]
    assert all(tuple(f.pose) == start[f.id] for f in place.followers)
    # recovery starts where the placement ends: the leader at its path's end, the others on their cones
    assert tuple(recover.leader.pose) == end
    for f in recover.followers:
        assert math.hypot(f.pose[0] - cone[f.id].x_m, f.pose[1] - cone[f.id].y_m) < tol


def test_scenarios_of_the_real_size_example_put_every_robot_on_its_cone() -> None:
    lay = plan_zone(parse_zone(ZONE))
    place, recover = layout_scenarios(lay)
    check_scenarios(lay, place, recover)
    assert isinstance(place.leader.path, PolylineSpec) and len(place.leader.path.points) == 1  # straight, in line
    # recovery ends as the start column, travel_m x 2 further down the road
    rend = end_pose(recover)
    col = dict(lay.staging)
    assert rend[0] - col[recover.leader.id][0] == pytest.approx(200.0)
    for f in recover.followers:
        x, y, _ = desired_pose(rend, Slot(f.slot.rho_m, f.slot.psi_rad, f.slot.beta_rad))
        assert (x - col[f.id][0], y - col[f.id][1]) == pytest.approx((200.0, 0.0), abs=1e-9)
    assert place.mpc == tuned_mpc(max(f.slot.rho_m for f in place.followers))


def test_formation_is_a_star_behind_the_leader() -> None:
    lay = plan_zone(parse_zone(ZONE))
    form = formation(lay)
    assert form.leader_id == "tcr-1" and form.targets[0].role == "leader"
    for t in form.targets[1:]:
        assert t.along_m < 0.0  # every follower behind the leader
        assert math.pi / 2 < t.slot[1] < 3 * math.pi / 2 and t.slot[2] == 0.0
        assert t.slot[0] == pytest.approx(math.hypot(t.along_m, t.left_m))


@pytest.mark.parametrize(
    "change",
    [
        ("travel_m = 100.0", 'travel_m = 100.0\nleader = "in-column"\nchange_m = 40.0'),
        ("travel_m = 100.0", "travel_m = 100.0\ngap_m = 2.0"),
        ('side = "right"', 'side = "left"'),
        ('name = "t"', 'name = "t"\nscale = 0.05'),
        ("heading_deg = 0.0", "heading_deg = 123.0"),
        ('geometry = { kind = "straight", origin = [0.0, 0.0], heading_deg = 0.0, length_m = 3000.0 }',
         'geometry = { kind = "polyline", points = [[0.0, 0.0], [1200.0, 0.0], [2000.0, 300.0], [3200.0, 300.0]], corner_radius_m = 400.0 }'),
    ],
    ids=["in-column leader", "uniform gap", "left", "scaled", "heading", "polyline road"],
)
def test_scenario_variants_put_every_robot_on_its_cone(change: tuple[str, str]) -> None:
    lay = plan_zone(parse_zone(edit(*change)))
    place, recover = layout_scenarios(lay)
    check_scenarios(lay, place, recover, tol=1e-6)
    if "in-column" in change[1]:
        assert isinstance(place.leader.path, QuinticSpec) and place.leader.path.offset_m == pytest.approx(3.048 / 2)
    if "gap_m" in change[1]:
        xs = [p[0] for _, p in lay.staging]
        assert [a - b for a, b in zip(xs, xs[1:])] == pytest.approx([2.0] * (len(xs) - 1))


def test_polyline_road_follows_the_bends() -> None:
    text = edit(
        'geometry = { kind = "straight", origin = [0.0, 0.0], heading_deg = 0.0, length_m = 3000.0 }',
        'geometry = { kind = "polyline", points = [[0.0, 0.0], [1900.0, 0.0], [2300.0, 300.0], [3200.0, 300.0]], corner_radius_m = 500.0 }',
    )
    lay = plan_zone(parse_zone(text))
    assert any("turns" in n for n in lay.notes)
    headings = {round(c.heading_rad, 6) for c in lay.cones}
    assert len(headings) > 2  # the cones stand along the curve
    # every cone lies at its d from the centreline: check against the path's own normal
    for c in lay.cones:
        x, y, h = lay.world(c.s_m, 0.0)
        assert (c.x_m - x) * math.cos(h) + (c.y_m - y) * math.sin(h) == pytest.approx(0.0, abs=1e-6)
        assert -(c.x_m - x) * math.sin(h) + (c.y_m - y) * math.cos(h) == pytest.approx(c.d_m, abs=1e-6)


def test_base_settings_from_a_scenario_or_a_motion() -> None:
    lay = plan_zone(parse_zone(ZONE))
    base = load_scenario("demo-place")
    place, recover = layout_scenarios(lay, base)
    assert place.mpc.q == base.mpc.q and place.limits == base.limits and place.leader.speed == base.leader.speed
    m = Motion(period_s=0.1, mpc=base.mpc)
    place, _ = layout_scenarios(lay, m)
    assert place.period_s == 0.1
    assert place.duration_s == pytest.approx(round(place.duration_s / 0.1) * 0.1)


def test_shipped_zone_files_plan_and_make_scenarios() -> None:
    files = sorted(ZONES.glob("*.toml"))
    assert {f.name for f in files} >= {"i-55mph-right-lane.toml", "demo-55mph-scaled.toml", "g-100kmh-right-lane-gb5768.toml"}
    for f in files:
        lay = plan_zone(load_zone(f))
        place, recover = layout_scenarios(lay)
        check_scenarios(lay, place, recover, tol=1e-6)
    demo = plan_zone(load_zone(ZONES / "demo-55mph-scaled.toml"))
    assert 5 <= demo.robots_needed <= 8 and demo.scale == 0.05


def test_too_long_a_run_is_refused() -> None:
    z = edit("travel_m = 100.0", "travel_m = 1500.0", edit("length_m = 3000.0", "length_m = 4000.0"))
    z = edit("[robots]", '[motion]\nspeed = { kind = "trapezoid", cruise_mps = 0.1, accel_mps2 = 0.5 }\n[robots]', z)
    with pytest.raises(PlanningError, match="over the scenarios' 3600 s"):
        layout_scenarios(plan_zone(parse_zone(z)))


# --- tcr plan (in process) ----------------------------------------------------------------------


def test_plan_command_prints_the_rules_and_writes_json_svg(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    zone = tmp_path / "z.toml"
    zone.write_text(ZONE)
    out_json, out_svg = tmp_path / "z.json", tmp_path / "z.svg"
    assert plan_cmd.main([str(zone), "--json", str(out_json), "--svg", str(out_svg), "--scenarios", str(tmp_path / "sc")]) == 0
    text = capsys.readouterr().out
    assert "MUTCD Table 6C-4: L = W S for S >= 45 mph, W = 12 ft, S = 55 mph" in text
    assert "660 ft (201.2 m)" in text and "robots needed 26" in text
    data = json.loads(out_json.read_text())
    assert data["robots_needed"] == 26 and len(data["cones"]) == 26
    assert [p["name"] for p in data["parts"]][1] == "transition area (merging taper)"
    assert data["parts"][1]["length"]["rule"].startswith("MUTCD Table 6C-4")
    root = ET.fromstring(out_svg.read_text())
    circles = root.findall("{http://www.w3.org/2000/svg}circle")
    assert len(circles) == 26 + 26 + 3  # cones, staging column, signs
    place = load_scenario(tmp_path / "sc" / "t-place.toml")
    assert len(place.followers) == 25


def test_plan_command_png(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    zone = tmp_path / "z.toml"
    zone.write_text(ZONE)
    out = tmp_path / "z.png"
    assert plan_cmd.main([str(zone), "--png", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "text, expected",
    [
        (edit("lanes = 2", "lanez = 2"), "tcr plan: error: z.toml: zone.road: unknown field `lanez`"),
        (edit("count = 30", "count = 12"), "tcr plan: error: robots.count: the layout needs 26 robots (one per cone), 12 available"),
    ],
)
def test_plan_command_errors_are_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, text: str, expected: str
) -> None:
    monkeypatch.chdir(tmp_path)
    Path("z.toml").write_text(text)
    assert plan_cmd.main(["z.toml", "--json", "out.json"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == expected
    assert not Path("out.json").exists()  # nothing half-written


def test_plan_command_missing_file(capsys: pytest.CaptureFixture[str]) -> None:
    assert plan_cmd.main(["/nonexistent/z.toml"]) == 2
    assert capsys.readouterr().err.strip().startswith("tcr plan: error: /nonexistent/z.toml: cannot read")


# --- the key validation: the scaled demo in the simulator ---------------------------------------


@pytest.mark.slow
def test_simulated_demo_placement_puts_every_cone_within_5_cm() -> None:
    from fleet.sim import simulate

    lay = plan_zone(load_zone(ZONES / "demo-55mph-scaled.toml"))
    place, recover = layout_scenarios(lay)
    res = simulate(place)
    final = {r.id: tuple(r.pose[-1]) for r in res.robots}
    errors = cone_errors(lay, final)
    assert len(errors) == lay.robots_needed
    assert max(errors.values()) < 0.05, errors
    assert all(r.ok.all() for r in res.robots)  # every QP solved
    # recovery: back to the column, every robot within 5 cm of its place behind the leader
    res = simulate(recover)
    end = res.reference.final_pose
    for f in recover.followers:
        x, y, _ = desired_pose(end, Slot(f.slot.rho_m, f.slot.psi_rad, f.slot.beta_rad))
        p = res.robot(f.id).pose[-1]
        assert math.hypot(p[0] - x, p[1] - y) < 0.05, f.id


def test_plan_command_png_without_matplotlib_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import sys

    for name in ("matplotlib", "matplotlib.backends.backend_agg", "matplotlib.figure"):
        monkeypatch.setitem(sys.modules, name, None)  # import raises ImportError
    zone = tmp_path / "z.toml"
    zone.write_text(ZONE)
    assert plan_cmd.main([str(zone), "--png", str(tmp_path / "z.png")]) == 2
    assert capsys.readouterr().err.strip() == "tcr plan: error: " + plan_cmd._NO_MATPLOTLIB
    assert not (tmp_path / "z.png").exists()


# --- the runtime takes a work-zone file where it takes a scenario ------------------------------


def test_tcr_place_and_recover_accept_a_zone_file() -> None:
    import argparse

    from agents.request_cmd import request_for
    from fleet.scenario import parse_scenario
    from protocols import messages as msg

    zone = ZONES / "demo-55mph-scaled.toml"
    place = request_for("place", argparse.Namespace(scenario=str(zone)))
    recover = request_for("recover", argparse.Namespace(scenario=str(zone)))
    assert isinstance(place, msg.PlaceRequest) and isinstance(recover, msg.RecoverRequest)
    sp, sr = parse_scenario(place.scenario_toml), parse_scenario(recover.scenario_toml)
    assert sp.name == "demo-55mph-scaled-place" and sr.name == "demo-55mph-scaled-recover"
    layout = plan_zone(load_zone(zone))
    assert len(sp.robot_ids) == layout.robots_needed


def test_the_demo_joiner_of_a_zone_takes_the_next_id_behind_the_column() -> None:
    from agents.demo import plan_zone_scenarios
    from fleet.scenario import parse_scenario

    place_text, _, joiner, pose = plan_zone_scenarios(ZONES / "demo-55mph-scaled.toml")
    sc = parse_scenario(place_text)
    assert joiner == f"tcr-{len(sc.robot_ids) + 1}" and joiner not in sc.robot_ids
    jx = float(pose.split(",")[0])
    assert jx < min(f.pose[0] for f in sc.followers)  # behind the last robot of the column
