"""Unicycle kinematics (eq. 1-4): the exact ZOH step against ground truth, rollout, angle wrapping,
input limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.errors import ConfigError
from fleet.kinematics import InputLimits, rollout, step, wrap_angle, wrap_angles

# ---------------------------------------------------------------- ground truth


def _rk4_step_pose(x: float, y: float, th: float, v: float, w: float, period_s: float, dt: float = 1e-3):
    """Integrate x' = v cos th, y' = v sin th, th' = w with classic RK4 at <= dt over period_s."""
    n = max(1, math.ceil(period_s / dt))
    h = period_s / n

    def f(_x: float, _y: float, t: float) -> tuple[float, float, float]:
        return v * math.cos(t), v * math.sin(t), w

    for _ in range(n):
        k1 = f(x, y, th)
        k2 = f(x + 0.5 * h * k1[0], y + 0.5 * h * k1[1], th + 0.5 * h * k1[2])
        k3 = f(x + 0.5 * h * k2[0], y + 0.5 * h * k2[1], th + 0.5 * h * k2[2])
        k4 = f(x + h * k3[0], y + h * k3[1], th + h * k3[2])
        x += h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        y += h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        th += h / 6.0 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
    return x, y, th


def _closed_form(x: float, y: float, th: float, v: float, w: float, period_s: float):
    """The (v/w) form of NOTES.md; well conditioned for |w T| not small."""
    th1 = th + w * period_s
    return x + v / w * (math.sin(th1) - math.sin(th)), y - v / w * (math.cos(th1) - math.cos(th)), th1


coord = st.floats(-50.0, 50.0)
heading = st.floats(-10.0, 10.0)
speed = st.floats(-2.0, 2.0)
period = st.floats(1e-3, 0.5)
# zero, tiny, around the series threshold |w T / 2| = 1e-6, and ordinary turn rates
small_turn = st.sampled_from([0.0, -0.0, 1e-12, -1e-12, 1e-9, -3e-7, 2e-6, -2e-5, 4.1e-6])
turn = st.one_of(small_turn, st.floats(-10.0, 10.0))


@settings(max_examples=150, deadline=None)
@given(x=coord, y=coord, th=heading, v=speed, w=turn, T=period)
def test_step_matches_rk4_ground_truth(x, y, th, v, w, T) -> None:
    got = step(x, y, th, v, w, T)
    want = _rk4_step_pose(x, y, th, v, w, T)
    # RK4 at 1 ms: local error ~ |v| dt (w dt)^4 / 120 -> < 1e-10 over one period for |w| <= 10
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(
    x=coord,
    y=coord,
    th=heading,
    v=speed,
    w=st.one_of(st.floats(1e-2, 1e4), st.floats(-1e4, -1e-2)),
    T=period,
)
def test_step_matches_closed_form_for_large_turn_rates(x, y, th, v, w, T) -> None:
    got = step(x, y, th, v, w, T)
    want = _closed_form(x, y, th, v, w, T)
    scale = 1.0 + abs(x) + abs(y) + abs(th) + abs(w * T) + abs(v / w)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * scale)


def test_step_golden_values() -> None:
    # quarter circle of radius 1 (v = 1, w = 1, T = pi/2) from the origin heading +x ends at (1, 1, pi/2)
    np.testing.assert_allclose(step(0.0, 0.0, 0.0, 1.0, 1.0, math.pi / 2), (1.0, 1.0, math.pi / 2), atol=1e-15)
    # straight line heading +y
    np.testing.assert_allclose(step(1.0, 2.0, math.pi / 2, 0.3, 0.0, 0.05), (1.0, 2.015, math.pi / 2), atol=1e-15)
    # turning on the spot
    assert step(1.0, 2.0, 0.5, 0.0, -2.0, 0.1) == (1.0, 2.0, 0.5 - 0.2)
    # tiny w: first-order correction y ~ v w T^2 / 2
    x, y, th = step(0.0, 0.0, 0.0, 1.0, 1e-12, 1.0)
    assert x == pytest.approx(1.0, abs=1e-15) and y == pytest.approx(0.5e-12, rel=1e-9) and th == 1e-12


@pytest.mark.parametrize("T", [0.05, 1.0])
def test_step_continuous_across_series_threshold(T: float) -> None:
    """|w T / 2| = 1e-6 switches between series and sin(h)/h; both sides agree with ground truth."""
    for w in (2e-6 / T * (1 - 1e-9), 2e-6 / T * (1 + 1e-9)):
        got = step(0.1, -0.2, 1.0, 1.5, w, T)
        want = _rk4_step_pose(0.1, -0.2, 1.0, 1.5, w, T)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


# ---------------------------------------------------------------- rollout


@settings(max_examples=100, deadline=None)
@given(
    x=st.floats(-10, 10),
    y=st.floats(-10, 10),
    th=st.floats(-4, 4),
    T=st.floats(1e-3, 0.2),
    inputs=st.lists(
        st.tuples(speed, st.one_of(small_turn, st.floats(-20.0, 20.0))), min_size=0, max_size=60
    ),
)
def test_rollout_equals_repeated_step(x, y, th, T, inputs) -> None:
    v = np.array([a for a, _ in inputs], dtype=float)
    w = np.array([b for _, b in inputs], dtype=float)
    xs, ys, ths = rollout(x, y, th, v, w, T)
    assert xs.shape == ys.shape == ths.shape == (len(inputs) + 1,)
    pose = (x, y, th)
    want = [pose]
    for vi, wi in inputs:
        pose = step(*pose, vi, wi, T)
        want.append(pose)
    want_a = np.array(want)
    np.testing.assert_allclose(xs, want_a[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ys, want_a[:, 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ths, want_a[:, 2], rtol=0, atol=1e-12)
    assert (xs[0], ys[0], ths[0]) == (x, y, th)


# ---------------------------------------------------------------- angle wrapping

angles = st.one_of(
    st.floats(-1e3, 1e3),
    st.floats(-1e6, 1e6),
    st.sampled_from([0.0, -0.0, math.pi, -math.pi, 2 * math.pi, -2 * math.pi, 3 * math.pi, 1e-300]),
)


def _assert_same_angle_mod_2pi(a: float, r: float) -> None:
    k = (a - r) / (2 * math.pi)
    assert abs(k - round(k)) <= 1e-15 * (1 + abs(a)) + 1e-15, (a, r)


@settings(max_examples=300, deadline=None)
@given(a=angles)
def test_wrap_angle_lands_in_half_open_interval_and_preserves_angle(a: float) -> None:
    r = wrap_angle(a)
    assert -math.pi <= r < math.pi, (a, r)
    _assert_same_angle_mod_2pi(a, r)
    # wrapping a wrapped angle changes it by rounding only (or maps pi - 1 ulp to -pi)
    _assert_same_angle_mod_2pi(r, wrap_angle(r))


@settings(max_examples=100, deadline=None)
@given(a=st.lists(angles, min_size=0, max_size=30))
def test_wrap_angles_vectorised_matches_scalar(a: list[float]) -> None:
    arr = np.array(a, dtype=float)
    r = wrap_angles(arr)
    assert r.shape == arr.shape
    assert np.all(r >= -math.pi) and np.all(r < math.pi)
    for ai, ri in zip(a, r):
        _assert_same_angle_mod_2pi(ai, float(ri))
        assert float(ri) == pytest.approx(wrap_angle(ai), abs=1e-12)


def test_wrap_angle_golden_values() -> None:
    assert wrap_angle(math.pi) == -math.pi  # pi maps to -pi: the interval is [-pi, pi)
    assert wrap_angle(-math.pi) == -math.pi
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2, abs=1e-15)
    assert wrap_angle(7.0) == pytest.approx(7.0 - 2 * math.pi, abs=1e-15)
    assert wrap_angle(-7.0) == pytest.approx(-7.0 + 2 * math.pi, abs=1e-15)
    assert wrap_angle(0.5) == pytest.approx(0.5, abs=1e-16)
    np.testing.assert_allclose(wrap_angles(np.array([math.pi, 7.0, -0.5])), [-math.pi, 7.0 - 2 * math.pi, -0.5], atol=1e-15)


_BELOW_MINUS_PI = float(np.nextafter(-math.pi, -math.inf))  # -3.1415926535897936


def test_wrap_angle_just_below_minus_pi() -> None:
    r = wrap_angle(_BELOW_MINUS_PI)
    rv = float(wrap_angles(np.array([_BELOW_MINUS_PI]))[0])
    assert -math.pi <= r < math.pi, r
    assert -math.pi <= rv < math.pi, rv


# ---------------------------------------------------------------- input limits


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(v_min=0.0, v_max=0.5, w_min=-0.5, w_max=0.5),
        dict(v_min=0.1, v_max=0.5, w_min=-0.5, w_max=0.5),
        dict(v_min=-0.5, v_max=0.0, w_min=-0.5, w_max=0.5),
        dict(v_min=0.5, v_max=-0.5, w_min=-0.5, w_max=0.5),
        dict(v_min=-0.5, v_max=0.5, w_min=0.0, w_max=0.5),
        dict(v_min=-0.5, v_max=0.5, w_min=-0.5, w_max=0.0),
        dict(v_min=-0.5, v_max=0.5, w_min=-0.5, w_max=-0.1),
        dict(v_min=math.nan, v_max=0.5, w_min=-0.5, w_max=0.5),
        dict(v_min=-0.5, v_max=0.5, w_min=-0.5, w_max=math.nan),
        dict(v_min=-0.5, v_max=0.5, w_min=-0.5, w_max=0.5, accel_mps2=0.0),
        dict(v_min=-0.5, v_max=0.5, w_min=-0.5, w_max=0.5, accel_mps2=-1.0),
        dict(v_min=-0.5, v_max=0.5, w_min=-0.5, w_max=0.5, alpha_radps2=0.0),
        dict(v_min=-0.5, v_max=0.5, w_min=-0.5, w_max=0.5, alpha_radps2=math.nan),
    ],
)
def test_input_limits_rejects_bad_boxes(kwargs) -> None:
    with pytest.raises(ConfigError):
        InputLimits(**kwargs)


def test_input_limits_accessors() -> None:
    lim = InputLimits(-0.3, 0.5, -1.0, 0.7, accel_mps2=1.5)
    np.testing.assert_array_equal(lim.lower, [-0.3, -1.0])
    np.testing.assert_array_equal(lim.upper, [0.5, 0.7])
    assert lim.alpha_radps2 == math.inf
    assert lim.clip(1.0, -2.0) == (0.5, -1.0)
    assert lim.clip(-1.0, 2.0) == (-0.3, 0.7)
    assert lim.clip(0.1, 0.2) == (0.1, 0.2)


@st.composite
def boxes(draw) -> InputLimits:
    return InputLimits(
        v_min=-draw(st.floats(1e-6, 10.0)),
        v_max=draw(st.floats(1e-6, 10.0)),
        w_min=-draw(st.floats(1e-6, 10.0)),
        w_max=draw(st.floats(1e-6, 10.0)),
    )


cmd = st.floats(allow_nan=False, allow_infinity=True)


@settings(max_examples=300, deadline=None)
@given(lim=boxes(), v=cmd, w=cmd)
def test_clip_never_leaves_the_box(lim: InputLimits, v: float, w: float) -> None:
    cv, cw = lim.clip(v, w)
    assert lim.v_min <= cv <= lim.v_max
    assert lim.w_min <= cw <= lim.w_max
    assert not lim.exceeds(cv, cw, tol=0.0)
    assert lim.clip(cv, cw) == (cv, cw)  # idempotent
    inside = lim.v_min <= v <= lim.v_max and lim.w_min <= w <= lim.w_max
    assert ((cv, cw) == (v, w)) == inside  # identity exactly inside the box
    assert lim.exceeds(v, w, tol=0.0) == (not inside)
