"""Scenario files: the paper's example loads, shipped files load, and each kind of mistake fails
with one line naming the field at fault."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import pytest

from fleet import scenario as sc
from fleet.errors import ConfigError
from fleet.scenario import (
    LineSpec,
    Scenario,
    TrapezoidSpec,
    load_scenario,
    parse_scenario,
    shipped_scenarios,
)

# The paper's Case 1 exactly as the brief gives it (no description line).
EXAMPLE = """\
name = "paper-case1"
duration_s = 30.0
period_s = 0.05
robot_radius_m = 0.0
[limits]
v_mps = [-0.3, 0.3]
omega_radps = [-0.3, 0.3]
[mpc]
horizon = 40
control_horizon = 15
q = [1.0, 10.0, 0.1]
r = [1.0, 1.0]
slack_weight = 10.0
linearization = "paper"
[leader]
id = "tcr-1"
pose = [0.0, 0.0, 0.0]
path = { kind = "line", goal = [5.0, 0.0] }
speed = { kind = "trapezoid", cruise_mps = 0.3, accel_mps2 = 1.5 }
[[followers]]
id = "tcr-2"
pose = [0.5, 0.0, 0.0]
parent = "tcr-1"
slot = { rho_m = 1.0, psi_rad = 4.18879, beta_rad = 0.0 }
[[followers]]
id = "tcr-3"
pose = [1.0, 0.0, 0.0]
parent = "tcr-1"
slot = { rho_m = 2.0, psi_rad = 4.18879, beta_rad = 0.0 }
"""

SLOT3 = "slot = { rho_m = 2.0, psi_rad = 4.18879, beta_rad = 0.0 }"
LINE = 'path = { kind = "line", goal = [5.0, 0.0] }'


def edit(old: str, new: str, text: str = EXAMPLE) -> str:
    """The example with exactly one occurrence of ``old`` replaced by ``new``."""
    assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times in the example"
    return text.replace(old, new)


def config_error(text: str) -> str:
    with pytest.raises(ConfigError) as info:
        parse_scenario(text, "case.toml")
    message = str(info.value)
    assert "\n" not in message and "\r" not in message, message
    assert info.value.__cause__ is not None, "ConfigError must be raised from the library error"
    return message


# --- the example and the shipped files ----------------------------------------------------------


def test_example_loads_with_its_values() -> None:
    s = parse_scenario(EXAMPLE)
    assert s.name == "paper-case1"
    assert s.description == ""
    assert (s.duration_s, s.period_s, s.robot_radius_m) == (30.0, 0.05, 0.0)
    assert s.steps == 600
    assert s.limits.v_mps == (-0.3, 0.3) and s.limits.omega_radps == (-0.3, 0.3)
    assert (s.limits.accel_mps2, s.limits.alpha_radps2) == (1.5, 3.0)
    m = s.mpc
    assert (m.horizon, m.control_horizon) == (40, 15)
    assert m.q == (1.0, 10.0, 0.1) and m.r == (1.0, 1.0) and m.slack_weight == 10.0
    assert m.linearization == "paper"
    assert m.leader_q is None and m.leader_q_effective == m.q
    assert m.leader_r is None and m.leader_r_effective == m.r
    assert m.min_separation_m == 0.0
    assert m.solver == sc.SolverConfig(eps_abs=1e-4, eps_rel=1e-4, max_iter=4000, polish=False)
    assert m.terminal_weight == 1.0
    assert s.leader.id == "tcr-1" and s.leader.pose == (0.0, 0.0, 0.0)
    assert s.leader.path == LineSpec(goal=(5.0, 0.0))
    assert s.leader.speed == TrapezoidSpec(cruise_mps=0.3, accel_mps2=1.5, decel_mps2=None)
    assert s.leader.start_s == 0.0
    assert s.robot_ids == ("tcr-1", "tcr-2", "tcr-3")
    f3 = s.follower("tcr-3")
    assert f3.pose == (1.0, 0.0, 0.0) and f3.parent == "tcr-1"
    assert (f3.slot.rho_m, f3.slot.psi_rad, f3.slot.beta_rad) == (2.0, 4.18879, 0.0)
    assert math.isclose(s.follower("tcr-2").slot.psi_rad, 4 * math.pi / 3, abs_tol=1e-5)
    assert s.noise == sc.Noise(position_m=0.0, heading_rad=0.0, seed=0)
    assert s.actuator_delay_steps == 0
    with pytest.raises(KeyError):
        s.follower("tcr-1")  # the leader is not a follower


def test_example_is_frozen() -> None:
    s = parse_scenario(EXAMPLE)
    with pytest.raises(AttributeError):
        s.name = "other"  # type: ignore[misc]


def test_shipped_case1_is_the_example_plus_a_description() -> None:
    shipped = load_scenario("paper-case1")
    assert shipped.description
    assert msgspec.structs.replace(shipped, description="") == parse_scenario(EXAMPLE)


def test_shipped_case2_values() -> None:
    s = load_scenario("paper-case2")
    assert s.leader.pose == (5.0, 0.0, 0.0) and s.leader.path == LineSpec(goal=(10.0, 0.0))
    assert [f.pose for f in s.followers] == [(4.5, 0.85, 0.0), (3.59, 1.38, 0.0)]
    assert [f.slot.rho_m for f in s.followers] == [0.1, 0.2]
    assert all(math.isclose(f.slot.psi_rad, math.pi, abs_tol=1e-12) for f in s.followers)
    assert s.robot_radius_m == 0.0 and s.mpc.linearization == "paper"
    case1 = load_scenario("paper-case1")
    assert (s.limits, s.mpc, s.duration_s, s.period_s) == (
        case1.limits,
        case1.mpc,
        case1.duration_s,
        case1.period_s,
    )


def test_shipped_list_is_sorted_and_has_the_paper_cases() -> None:
    names = [name for name, _ in shipped_scenarios()]
    assert names == sorted(names)
    assert {"paper-case1", "paper-case2"} <= set(names)


@pytest.mark.parametrize("name", [name for name, _ in shipped_scenarios()])
def test_every_shipped_scenario_loads(name: str) -> None:
    s = load_scenario(name)
    assert s.name == name, "a shipped file's `name` must equal its file name"
    assert s.description, "a shipped scenario needs a description"
    assert "\n" not in s.description


def test_load_from_a_path(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(EXAMPLE)
    assert load_scenario(path) == parse_scenario(EXAMPLE)
    assert load_scenario(str(path)) == parse_scenario(EXAMPLE)


def test_bytes_are_accepted() -> None:
    assert parse_scenario(EXAMPLE.encode()) == parse_scenario(EXAMPLE)


def test_every_struct_is_strict_and_frozen() -> None:
    structs = [
        v for v in vars(sc).values() if isinstance(v, type) and issubclass(v, msgspec.Struct)
    ]
    assert Scenario in structs and len(structs) > 10
    for cls in structs:
        config = cls.__struct_config__
        assert config.frozen and config.forbid_unknown_fields, cls


# --- malformed scenarios ------------------------------------------------------------------------

MALFORMED = {
    "negative rho": (
        edit(SLOT3, SLOT3.replace("rho_m = 2.0", "rho_m = -2.0")),
        "case.toml: scenario.followers[1].slot.rho_m: expected float > 0.0",
    ),
    "nan in a bounded float": (
        edit(SLOT3, SLOT3.replace("rho_m = 2.0", "rho_m = nan")),
        "case.toml: scenario.followers[1].slot.rho_m: expected float > 0.0",
    ),
    "nan in an unbounded float": (
        edit(SLOT3, SLOT3.replace("psi_rad = 4.18879", "psi_rad = nan")),
        "case.toml: scenario.followers[1].slot.psi_rad: expected finite float, got nan",
    ),
    "inf in a float bounded below only": (
        edit("slack_weight = 10.0", "slack_weight = inf"),
        "case.toml: scenario.mpc.slack_weight: expected finite float, got inf",
    ),
    "-inf in a limit tuple": (
        edit("v_mps = [-0.3, 0.3]", "v_mps = [-inf, 0.3]"),
        "case.toml: scenario.limits.v_mps[0]: expected finite float, got -inf",
    ),
    "inf in a position": (
        edit("goal = [5.0, 0.0]", "goal = [+inf, 0.0]"),
        "case.toml: scenario.leader.path.goal[0]: expected float <= 1000000.0",
    ),
    "string for a number": (
        edit("duration_s = 30.0", 'duration_s = "30"'),
        "case.toml: scenario.duration_s: expected float, got str",
    ),
    "float for an int": (
        edit("horizon = 40", "horizon = 40.0"),
        "case.toml: scenario.mpc.horizon: expected int, got float",
    ),
    "tuple of the wrong length": (
        edit('pose = [0.0, 0.0, 0.0]\npath', 'pose = [0.0, 0.0]\npath'),
        "case.toml: scenario.leader.pose: expected array of length 3, got 2",
    ),
    "unknown field at top level": (
        edit("period_s = 0.05", "period_S = 0.05\nperiod_s = 0.05"),
        "case.toml: scenario: unknown field `period_S`",
    ),
    "unknown field nested": (
        edit("horizon = 40", "horizn = 40"),
        "case.toml: scenario.mpc: unknown field `horizn`",
    ),
    "unknown field in a tagged union": (
        edit(LINE, 'path = { kind = "line", goal = [5.0, 0.0], goall = [1.0, 0.0] }'),
        "case.toml: scenario.leader.path: unknown field `goall`",
    ),
    "missing required field": (
        edit("pose = [0.0, 0.0, 0.0]\n", ""),
        "case.toml: scenario.leader: missing required field `pose`",
    ),
    "unknown path kind": (
        edit(LINE, 'path = { kind = "spline", goal = [5.0, 0.0] }'),
        "case.toml: scenario.leader.path.kind: invalid value 'spline'"
        " (expected one of 'line', 'quintic', 'polyline')",
    ),
    "bad linearization name": (
        edit('linearization = "paper"', 'linearization = "papers"'),
        "case.toml: scenario.mpc.linearization: invalid enum value 'papers'"
        " (expected one of 'measured', 'paper', 'reference', 'trajectory')",
    ),
    "control_horizon > horizon": (
        edit("control_horizon = 15", "control_horizon = 41"),
        "case.toml: scenario.mpc.control_horizon: expected <= horizon (40), got 41",
    ),
    "v limits without a negative minimum": (
        edit("v_mps = [-0.3, 0.3]", "v_mps = [0.1, 0.3]"),
        "case.toml: scenario.limits.v_mps: expected min < 0 < max, got [0.1, 0.3]",
    ),
    "omega limits without a positive maximum": (
        edit("omega_radps = [-0.3, 0.3]", "omega_radps = [-0.3, 0.0]"),
        "case.toml: scenario.limits.omega_radps: expected min < 0 < max, got [-0.3, 0.0]",
    ),
    "duplicate robot ids": (
        edit('id = "tcr-3"', 'id = "tcr-2"'),
        "case.toml: scenario.followers[1].id: duplicate robot id 'tcr-2' (also followers[0])",
    ),
    "follower with the leader's id": (
        edit('id = "tcr-3"', 'id = "tcr-1"'),
        "case.toml: scenario.followers[1].id: duplicate robot id 'tcr-1' (also leader)",
    ),
    "parent that does not exist": (
        edit('parent = "tcr-1"\nslot = { rho_m = 2.0', 'parent = "tcr-9"\nslot = { rho_m = 2.0'),
        "case.toml: scenario.followers[1].parent: unknown robot 'tcr-9'"
        " (known: 'tcr-1', 'tcr-2', 'tcr-3')",
    ),
    "parent cycle": (
        edit(
            'parent = "tcr-1"\nslot = { rho_m = 2.0',
            'parent = "tcr-2"\nslot = { rho_m = 2.0',
            edit(
                'parent = "tcr-1"\nslot = { rho_m = 1.0',
                'parent = "tcr-3"\nslot = { rho_m = 1.0',
            ),
        ),
        "case.toml: scenario.followers[0].parent: parent cycle tcr-2 -> tcr-3 -> tcr-2",
    ),
    "own parent": (
        edit('parent = "tcr-1"\nslot = { rho_m = 2.0', 'parent = "tcr-3"\nslot = { rho_m = 2.0'),
        "case.toml: scenario.followers[1].parent: parent cycle tcr-3 -> tcr-3",
    ),
    "robot id with a slash": (
        edit('id = "tcr-3"', 'id = "tcr/3"'),
        "case.toml: scenario.followers[1].id: expected str of 1-64 letters, digits, '-' or '_'",
    ),
    "robot id with a star": (
        edit('id = "tcr-1"', 'id = "tcr-*"'),
        "case.toml: scenario.leader.id: expected str of 1-64 letters, digits, '-' or '_'",
    ),
    "bad scenario name": (
        edit('name = "paper-case1"', 'name = "Paper Case 1"'),
        "case.toml: scenario.name: expected str of 1-64 lower-case letters, digits, '.', '-' or '_', starting with a letter or digit",
    ),
    "cruise above the v limit": (
        edit("cruise_mps = 0.3", "cruise_mps = 0.5"),
        "case.toml: scenario.leader.speed.cruise_mps: expected <= limits.v_mps max (0.3),"
        " got 0.5",
    ),
    "duration shorter than one period": (
        edit("duration_s = 30.0", "duration_s = 0.01"),
        "case.toml: scenario.duration_s: expected >= period_s (0.05), got 0.01",
    ),
    "separation bound inside a slot": (
        edit("slack_weight = 10.0", "slack_weight = 10.0\nmin_separation_m = 1.5"),
        "case.toml: scenario.mpc.min_separation_m: expected <= the smallest slot rho_m"
        " (1.0, followers[0]), got 1.5",
    ),
    "empty polyline": (
        edit(LINE, 'path = { kind = "polyline", points = [] }'),
        "case.toml: scenario.leader.path.points: expected array of length >= 1",
    ),
    "polyline starting at the leader": (
        edit(LINE, 'path = { kind = "polyline", points = [[0.0, 0.0], [5.0, 0.0]] }'),
        "case.toml: scenario.leader.path.points[0]: expected a vertex distinct from the"
        " leader's start position",
    ),
    "negative noise seed": (
        EXAMPLE + "[noise]\nseed = -1\n",
        "case.toml: scenario.noise.seed: expected int >= 0",
    ),
    "bad TOML syntax": (
        edit("horizon = 40", "horizon = = 40"),
        "case.toml: invalid TOML: Invalid value (at line 9, column 11)",
    ),
    "duplicate TOML key": (
        edit("period_s = 0.05", "period_s = 0.05\nperiod_s = 0.1"),
        "case.toml: invalid TOML: Cannot overwrite a value (at line 4, column 15)",
    ),
}


@pytest.mark.parametrize(("text", "expected"), MALFORMED.values(), ids=list(MALFORMED))
def test_malformed_scenario_fails_with_one_line(text: str, expected: str) -> None:
    assert config_error(text) == expected


def test_msgspec_reports_post_init_errors_with_the_path() -> None:
    """The ValidationError msgspec makes of a __post_init__ ValueError carries the Struct's path
    and keeps the original as its cause; the loader relies on both."""
    text = edit("v_mps = [-0.3, 0.3]", "v_mps = [0.1, 0.3]")
    with pytest.raises(msgspec.ValidationError) as info:
        msgspec.toml.decode(text, type=Scenario)
    assert str(info.value).endswith(" - at `$.limits`")
    assert isinstance(info.value.__cause__, ValueError)


def test_meta_bounds_reject_nan_but_not_inf() -> None:
    """Why every Struct checks its own floats: in msgspec 0.23 a lower bound stops NaN, not +inf."""

    class Bounded(msgspec.Struct):
        x: sc.Positive

    with pytest.raises(msgspec.ValidationError):
        msgspec.toml.decode("x = nan", type=Bounded)
    assert msgspec.toml.decode("x = inf", type=Bounded).x == math.inf


def test_not_utf8() -> None:
    with pytest.raises(ConfigError) as info:
        parse_scenario(b'name = "\xff"', "case.toml")
    assert str(info.value) == "case.toml: invalid TOML: not UTF-8 (byte 8 is 0xff)"
    assert isinstance(info.value.__cause__, UnicodeDecodeError)


def test_unreadable_file(tmp_path: Path) -> None:
    folder = tmp_path / "folder.toml"
    folder.mkdir()  # a directory cannot be read as a file, even by root
    with pytest.raises(ConfigError) as info:
        load_scenario(folder)
    assert str(info.value) == f"{folder}: cannot read: Is a directory"
    assert isinstance(info.value.__cause__, OSError)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError) as info:
        load_scenario(str(path))
    assert str(info.value) == f"{path}: cannot read: No such file or directory"


def test_file_errors_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(edit("horizon = 40", "horizn = 40"))
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert str(info.value) == f"{path}: scenario.mpc: unknown field `horizn`"


def test_unknown_shipped_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario("paper-case9")
    message = str(info.value)
    assert message.startswith("paper-case9: not a file and not a shipped scenario (shipped: ")
    assert "paper-case1" in message and "paper-case2" in message
    assert "\n" not in message
