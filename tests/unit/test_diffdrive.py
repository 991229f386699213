"""Differential drive: wheel speeds from (v, w) and back, saturation that keeps the curvature,
wheel-travel odometry against the exact arc."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleet.diffdrive import DiffDrive
from fleet.errors import ConfigError

DD = DiffDrive()
speeds = st.floats(-3.0, 3.0, allow_nan=False)
rates = st.floats(-20.0, 20.0, allow_nan=False)


def test_defaults_are_the_create2() -> None:
    assert DD.wheelbase_m == 0.235
    assert DD.wheel_max_mps == 0.5


@pytest.mark.parametrize("field", ["wheelbase_m", "wheel_max_mps"])
@pytest.mark.parametrize("bad", [0.0, -0.1, math.nan, math.inf, True, "0.2"])
def test_bad_parameters_name_the_field(field: str, bad: object) -> None:
    with pytest.raises(ConfigError, match=f"diffdrive.{field}"):
        DiffDrive(**{field: bad})  # type: ignore[arg-type]


def test_to_wheels_formula() -> None:
    # v_r = v + w L/2, v_l = v - w L/2
    left, right = DD.to_wheels(0.2, 1.0)
    assert right == pytest.approx(0.2 + 0.1175)
    assert left == pytest.approx(0.2 - 0.1175)
    # turning left (w > 0) spins the right wheel faster
    assert right > left


@given(speeds, rates)
def test_round_trip_when_not_saturated(v: float, w: float) -> None:
    left, right = DD.to_wheels(v, w)
    if max(abs(v + 0.5 * w * DD.wheelbase_m), abs(v - 0.5 * w * DD.wheelbase_m)) <= DD.wheel_max_mps:
        v2, w2 = DD.from_wheels(left, right)
        assert v2 == pytest.approx(v, abs=1e-12)
        assert w2 == pytest.approx(w, abs=1e-10)


@given(speeds, rates)
def test_saturation_keeps_the_curvature(v: float, w: float) -> None:
    left, right = DD.to_wheels(v, w)
    assert max(abs(left), abs(right)) <= DD.wheel_max_mps * (1 + 1e-12)
    v2, w2 = DD.from_wheels(left, right)
    raw_l, raw_r = v - 0.5 * w * DD.wheelbase_m, v + 0.5 * w * DD.wheelbase_m
    biggest = max(abs(raw_l), abs(raw_r))
    if biggest > DD.wheel_max_mps:
        # one wheel exactly at the limit; both scaled by the same factor s in (0, 1)
        assert max(abs(left), abs(right)) == pytest.approx(DD.wheel_max_mps)
        s = DD.wheel_max_mps / biggest
        assert v2 == pytest.approx(s * v, abs=1e-12)
        assert w2 == pytest.approx(s * w, abs=1e-10)
        # same arc: v2 * w == w2 * v (the curvature w / v is unchanged), same direction
        assert v2 * w == pytest.approx(w2 * v, abs=1e-9)
        assert v2 * v >= 0.0 and w2 * w >= 0.0
    else:
        assert (left, right) == (raw_l, raw_r)


def test_saturation_examples() -> None:
    # straight too fast: both wheels at the limit, still straight
    assert DD.to_wheels(2.0, 0.0) == (0.5, 0.5)
    # spin too fast: still a spin in place
    left, right = DD.to_wheels(0.0, 10.0)
    assert (left, right) == (pytest.approx(-0.5), pytest.approx(0.5))
    # wheels (0.215, 0.685): clipping the fast wheel alone would give (0.215, 0.5), w/v 3.39;
    # scaling both keeps w/v = 2 / 0.45
    left, right = DD.to_wheels(0.45, 2.0)
    v, w = DD.from_wheels(left, right)
    assert w / v == pytest.approx(2.0 / 0.45)
    assert right == pytest.approx(0.5)
    assert left == pytest.approx(0.215 * 0.5 / 0.685)


def test_non_finite_command_is_stop() -> None:
    assert DD.to_wheels(math.nan, 0.1) == (0.0, 0.0)
    assert DD.to_wheels(0.1, math.inf) == (0.0, 0.0)


def _arc(pose: tuple[float, float, float], vl: float, vr: float, t: float, L: float) -> tuple[float, float, float]:
    """Closed-form motion of constant wheel speeds over t: a circle of radius v/w (or a line)."""
    x, y, th = pose
    v, w = 0.5 * (vl + vr), (vr - vl) / L
    if w == 0.0:
        return x + v * t * math.cos(th), y + v * t * math.sin(th), th
    th1 = th + w * t
    return x + v / w * (math.sin(th1) - math.sin(th)), y - v / w * (math.cos(th1) - math.cos(th)), th1


@given(
    st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-math.pi, math.pi)),
    st.floats(-0.5, 0.5),
    st.floats(-0.5, 0.5),
    st.floats(0.001, 2.0),
)
def test_odometry_step_is_the_exact_arc(pose: tuple[float, float, float], vl: float, vr: float, t: float) -> None:
    if abs(vr - vl) < 1e-3:  # the closed form is ill-conditioned near straight: its own test below
        vr = vl
    got = DD.odometry_step(pose, vl * t, vr * t)
    want = _arc(pose, vl, vr, t, DD.wheelbase_m)
    assert got[0] == pytest.approx(want[0], abs=1e-9)
    assert got[1] == pytest.approx(want[1], abs=1e-9)
    assert got[2] == pytest.approx(want[2], abs=1e-12)


def test_odometry_straight_and_spin() -> None:
    x, y, th = DD.odometry_step((1.0, 2.0, math.pi / 2), 0.3, 0.3)
    assert (x, y, th) == (pytest.approx(1.0), pytest.approx(2.3), pytest.approx(math.pi / 2))
    x, y, th = DD.odometry_step((1.0, 2.0, 0.0), -0.1, 0.1)
    assert (x, y) == (pytest.approx(1.0), pytest.approx(2.0))
    assert th == pytest.approx(0.2 / DD.wheelbase_m)


def test_odometry_steps_compose() -> None:
    """Constant wheel speeds: many short exact arcs land where one long arc does."""
    pose = (0.0, 0.0, 0.3)
    for _ in range(100):
        pose = DD.odometry_step(pose, 0.002, 0.003)
    one = DD.odometry_step((0.0, 0.0, 0.3), 0.2, 0.3)
    assert pose == pytest.approx(one, abs=1e-12)
