"""The safety layer (fleet/safety.py), table-driven, the clock stepped explicitly."""

from __future__ import annotations

import math

import pytest

from fleet.errors import ConfigError
from fleet.kinematics import InputLimits
from fleet.safety import SafetyConfig, SafetyInputs, SafetyLayer

T = 0.05
LIM = InputLimits(-0.5, 0.5, -0.5, 0.5, accel_mps2=1.0, alpha_radps2=2.0)
CFG = SafetyConfig(period_s=T, stale_parent_s=3 * T, qp_hold_periods=1, separation_stop_m=0.5, separation_slow_m=0.8, slow_factor=0.3)
GO = dict(role="follower", proposed=(0.4, 0.1), parent_age_s=0.01, nearest_m=2.0)


def layer(moving: tuple[float, float] = (0.4, 0.1)) -> SafetyLayer:
    s = SafetyLayer(CFG, LIM)
    s.out = moving  # as if it had been driving at this command
    return s


# (case, inputs over the base GO, expected mode of the first period, expected faults, how the command moves)
CASES = [
    ("all good: the proposal passes", {}, "follower", set(), "proposal"),
    ("e-stop: zero at once", {"estop": True}, "estop", {"estop"}, "zero"),
    ("a latched base fault: zero", {"base_latched": True}, "stopped", set(), "zero"),
    ("a stop command: controlled stop", {"stopped": True}, "stopping", set(), "ramp"),
    ("no role: controlled stop, idle", {"role": "none", "proposed": None}, "idle", set(), "ramp"),
    ("own pose not good", {"pose_ok": False}, "stopping", {"pose_not_ok"}, "ramp"),
    ("parent pose stale", {"parent_age_s": 4 * T}, "stopping", {"stale_parent"}, "ramp"),
    ("no parent pose yet", {"parent_age_s": None}, "stopping", {"stale_parent"}, "ramp"),
    ("a leader has no parent", {"role": "leader", "parent_age_s": None}, "leader", set(), "proposal"),
    ("QP failed: hold one period", {"qp_ok": False}, "follower", {"qp_failed"}, "hold"),
    ("another robot too close: stop", {"nearest_m": 0.4}, "stopping", {"too_close"}, "ramp"),
    ("another robot near: slow", {"nearest_m": 0.7}, "follower", {"near"}, "slow"),
]


@pytest.mark.parametrize(("case", "over", "mode", "faults", "how"), CASES, ids=[c[0] for c in CASES])
def test_first_period(case: str, over: dict, mode: str, faults: set[str], how: str) -> None:
    s = layer()
    v = s.step(SafetyInputs(now_s=1.0, **(GO | over)))
    assert v.mode == mode and set(v.faults) == faults, case
    dv = LIM.accel_mps2 * T
    expect = {
        "proposal": (0.4, 0.1),
        "zero": (0.0, 0.0),
        "ramp": (0.4 - dv, 0.0),  # decelerating within the limit; w reaches 0 within alpha T
        "hold": (0.4, 0.1),
        "slow": (0.4 - dv, 0.1),  # towards 0.3 x 0.4 = 0.12, within the limit
    }[how]
    assert (v.v_mps, v.omega_radps) == pytest.approx(expect, abs=1e-12), case


@pytest.mark.parametrize("over", [{"stopped": True}, {"pose_ok": False}, {"parent_age_s": 1.0}, {"nearest_m": 0.3}])
def test_a_controlled_stop_reaches_zero_within_the_limits_and_stays(over: dict) -> None:
    s = layer((0.5, -0.5))
    prev = s.out
    for k in range(40):
        v = s.step(SafetyInputs(now_s=1.0 + k * T, **(GO | over)))
        assert abs(v.v_mps - prev[0]) <= LIM.accel_mps2 * T + 1e-12
        assert abs(v.omega_radps - prev[1]) <= LIM.alpha_radps2 * T + 1e-12
        assert abs(v.v_mps) <= abs(prev[0]) + 1e-12
        prev = (v.v_mps, v.omega_radps)
    assert prev == (0.0, 0.0) and v.mode == "stopped"
    assert math.ceil(0.5 / (LIM.accel_mps2 * T)) <= 40


def test_a_failed_qp_is_held_for_one_period_then_stopped_and_recovers() -> None:
    s = layer((0.4, 0.1))
    bad = SafetyInputs(now_s=1.0, qp_ok=False, **GO)
    v1 = s.step(bad)
    v2 = s.step(SafetyInputs(now_s=1.0 + T, qp_ok=False, **GO))
    assert (v1.v_mps, v1.mode) == (0.4, "follower")  # held
    assert v2.mode == "stopping" and v2.v_mps == pytest.approx(0.4 - LIM.accel_mps2 * T)
    ok = s.step(SafetyInputs(now_s=1.0 + 2 * T, **GO))
    assert ok.mode == "follower" and not ok.faults


def test_the_stop_lasts_only_while_the_reason_does() -> None:
    s = layer()
    for k in range(10):
        s.step(SafetyInputs(now_s=k * T, **(GO | {"parent_age_s": 1.0})))
    back = s.step(SafetyInputs(now_s=10 * T, **GO))
    assert back.mode == "follower" and (back.v_mps, back.omega_radps) == (0.4, 0.1)


def test_slowing_near_another_robot_converges_to_the_slow_speed() -> None:
    s = layer()
    for k in range(40):
        v = s.step(SafetyInputs(now_s=k * T, **(GO | {"nearest_m": 0.7})))
    assert v.v_mps == pytest.approx(0.3 * 0.4)


def test_separation_off_by_default() -> None:
    s = SafetyLayer(SafetyConfig(period_s=T, stale_parent_s=3 * T), LIM)
    v = s.step(SafetyInputs(now_s=0.0, **(GO | {"nearest_m": 0.01})))
    assert v.mode == "follower" and not v.faults


@pytest.mark.parametrize(
    ("kw", "field"),
    [({"period_s": 0.0}, "safety.period_s"), ({"qp_hold_periods": -1}, "safety.qp_hold_periods"),
     ({"separation_stop_m": 1.0, "separation_slow_m": 0.5}, "safety.separation_slow_m"), ({"slow_factor": 2.0}, "safety.slow_factor")],
)
def test_bad_config_names_the_field(kw: dict, field: str) -> None:
    base = dict(period_s=T, stale_parent_s=3 * T)
    with pytest.raises(ConfigError, match=field):
        SafetyConfig(**(base | kw))


def test_a_stop_brakes_at_the_configured_deceleration() -> None:
    s = SafetyLayer(SafetyConfig(period_s=T, stale_parent_s=3 * T, stop_decel_mps2=3.0, stop_alpha_radps2=6.0), LIM)
    s.out = (0.5, 0.5)
    n = 0
    while s.out != (0.0, 0.0):
        s.step(SafetyInputs(now_s=n * T, **(GO | {"pose_ok": False})))
        n += 1
    assert n == math.ceil(0.5 / (3.0 * T))  # 4 periods, not the 10 of the 1 m/s^2 accel limit
