"""Reference trajectory = path x speed profile, sampled every control period."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.errors import PlanningError
from fleet.paths import LinePath, PolylinePath, QuinticLaneChange
from fleet.reference import ReferenceTrajectory
from fleet.speed import SCurve, Trapezoid

T = 0.05


def test_trapezoid_on_the_paper_line_samples_x_equals_s() -> None:
    path = LinePath((0.0, 0.0), (5.0, 0.0))
    prof = Trapezoid(5.0, 0.3, 1.5)
    ref = ReferenceTrajectory.plan(path, prof, T)
    # k = 0 .. ceil(16.8667 / 0.05) = 338
    assert len(ref) == 339
    np.testing.assert_allclose(ref.t, np.arange(339) * T, atol=1e-12)
    s, v, _ = prof.sample(ref.t)
    np.testing.assert_allclose(ref.x, s, atol=1e-12)  # x = s + x0 (eq. 42)
    np.testing.assert_array_equal(ref.s, s)
    np.testing.assert_array_equal(ref.v, v)
    np.testing.assert_array_equal(ref.y, 0.0)
    np.testing.assert_array_equal(ref.theta, 0.0)
    np.testing.assert_array_equal(ref.omega, 0.0)
    np.testing.assert_array_equal(ref.kappa, 0.0)
    # golden samples: 0.1 s into the acceleration, cruising at 10 s
    assert ref.x[2] == pytest.approx(0.0075, abs=1e-12) and ref.v[2] == pytest.approx(0.15)
    assert ref.x[200] == pytest.approx(0.03 + 0.3 * 9.8, abs=1e-9) and ref.v[200] == 0.3
    assert ref.final_pose == (5.0, 0.0, 0.0)
    assert ref.v[-1] == 0.0
    assert ref.duration_s == pytest.approx(338 * T)
    assert ref.period_s == T


def test_omega_is_v_times_kappa_on_a_quintic() -> None:
    path = QuinticLaneChange((1.0, -1.0), 0.4, 3.0, 1.5, lead_in_m=0.5, lead_out_m=0.5)
    prof = SCurve(path.length_m, 0.5, 1.0, 5.0)
    ref = ReferenceTrajectory.plan(path, prof, T)
    np.testing.assert_allclose(ref.omega, ref.v * ref.kappa, rtol=0, atol=1e-15)  # w = v kappa
    assert np.abs(ref.omega).max() > 0.1  # the test sees a real turn
    x, y, th, k = path.sample(ref.s)
    np.testing.assert_array_equal(ref.x, x)
    np.testing.assert_array_equal(ref.theta, th)
    np.testing.assert_array_equal(ref.kappa, k)
    # the pose moves at speed v along theta: (x_k+1 - x_k) / T ~ v cos(theta) at the midpoint
    vx_fd = np.diff(ref.x) / T
    v_mid = 0.5 * (ref.v[1:] + ref.v[:-1])
    th_mid = 0.5 * (ref.theta[1:] + ref.theta[:-1])
    np.testing.assert_allclose(vx_fd, v_mid * np.cos(th_mid), atol=5e-3)
    # theta' = omega
    np.testing.assert_allclose(
        np.diff(ref.theta) / T, 0.5 * (ref.omega[1:] + ref.omega[:-1]), atol=2e-2
    )
    end = path.sample(path.length_m)
    assert ref.final_pose == pytest.approx((float(end[0]), float(end[1]), float(end[2])))


def test_window_beyond_the_end_holds_the_final_pose_at_rest() -> None:
    path = PolylinePath([(0.0, 0.0), (2.0, 0.0), (2.0, 2.0)], corner_radius_m=0.5)
    ref = ReferenceTrajectory.plan(path, Trapezoid(path.length_m, 0.5, 1.0), T)
    n = len(ref)
    w = ref.window(n - 3, 10)
    assert w.shape == (10, 5)
    for j in range(3):
        row = [ref.x[n - 3 + j], ref.y[n - 3 + j], ref.theta[n - 3 + j],
               ref.v[n - 3 + j], ref.omega[n - 3 + j]]
        np.testing.assert_array_equal(w[j], row)
    final = [2.0, 2.0, math.pi / 2.0, 0.0, 0.0]
    np.testing.assert_allclose(w[3:], np.tile(final, (7, 1)), atol=1e-12)
    assert ref.at(n + 100) == pytest.approx(tuple(final), abs=1e-12)
    # before the start: the first sample
    w = ref.window(-2, 4)
    np.testing.assert_array_equal(w[0], w[2])
    np.testing.assert_array_equal(w[1], w[2])
    np.testing.assert_array_equal(w[3], ref.window(1, 1)[0])
    assert ref.at(-5) == ref.at(0)
    assert ref.window(5, 0).shape == (0, 5)
    # the window is a copy: callers may scribble on it
    w[:] = 99.0
    assert ref.at(0)[0] == 0.0


def test_window_matches_at_everywhere() -> None:
    path = QuinticLaneChange((0.0, 0.0), 0.0, 2.0, 0.5)
    ref = ReferenceTrajectory.plan(path, Trapezoid(path.length_m, 0.4, 1.0), T)
    w = ref.window(-3, len(ref) + 6)
    for j, row in enumerate(w):
        assert tuple(row) == ref.at(j - 3)
    assert all(isinstance(value, float) for value in ref.at(4))
    mid = ref.at(len(ref) // 2)
    assert mid[3] > 0.0 and mid[4] == pytest.approx(mid[3] * ref.kappa[len(ref) // 2])


def test_a_final_sample_still_moving_is_held_at_rest_beyond_the_end() -> None:
    t = np.arange(3) * T
    ones = np.ones(3)
    ref = ReferenceTrajectory(T, t, t, t, 0 * t, 0 * t, 0.7 * ones, 0.2 * ones, ones)
    assert ref.at(2) == pytest.approx((0.1, 0.0, 0.0, 0.7, 0.2))
    assert ref.at(3) == pytest.approx((0.1, 0.0, 0.0, 0.0, 0.0))


def test_start_delay_waits_at_the_path_start() -> None:
    path = LinePath((1.0, 2.0), (1.0, 4.0))
    prof = Trapezoid(2.0, 0.5, 1.0)
    ref = ReferenceTrajectory.plan(path, prof, T, start_s=1.0)
    assert len(ref) == math.ceil((1.0 + prof.duration_s) / T) + 1
    waiting = ref.t < 1.0
    assert waiting.sum() == 20
    np.testing.assert_array_equal(ref.v[waiting], 0.0)
    np.testing.assert_array_equal(ref.x[waiting], 1.0)
    np.testing.assert_array_equal(ref.y[waiting], 2.0)
    np.testing.assert_allclose(ref.theta[waiting], math.pi / 2.0)
    # then the profile, shifted by the delay
    s, v, _ = prof.sample(ref.t - 1.0)
    np.testing.assert_allclose(ref.y, 2.0 + s, atol=1e-12)
    np.testing.assert_allclose(ref.v, v, atol=1e-12)
    assert ref.v[22] == pytest.approx(0.1)  # 0.1 s after the start at 1 m/s^2
    assert ref.final_pose == pytest.approx((1.0, 4.0, math.pi / 2.0))


def test_zero_length_plan_is_one_sample() -> None:
    path = LinePath((3.0, 1.0), (3.0, 1.0), heading_rad=0.5)
    ref = ReferenceTrajectory.plan(path, Trapezoid(0.0, 0.3, 1.5), T)
    assert len(ref) == 1
    assert ref.at(0) == (3.0, 1.0, 0.5, 0.0, 0.0)


def test_hold_stands_still() -> None:
    ref = ReferenceTrajectory.hold((1.0, -2.0, 0.3), T, n=4)
    assert len(ref) == 4
    np.testing.assert_allclose(ref.t, [0.0, 0.05, 0.1, 0.15])
    np.testing.assert_allclose(ref.window(0, 6), np.tile([1.0, -2.0, 0.3, 0.0, 0.0], (6, 1)))
    assert ref.final_pose == (1.0, -2.0, 0.3)
    assert len(ReferenceTrajectory.hold((0.0, 0.0, 0.0), T)) == 1


def test_arrays_are_read_only_copies() -> None:
    x = np.zeros(2)
    ref = ReferenceTrajectory(T, x, x, x, x, x, x, x, x)
    x[0] = 5.0
    assert ref.x[0] == 0.0
    with pytest.raises(ValueError):
        ref.x[0] = 1.0


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda: ReferenceTrajectory.plan(
                LinePath((0.0, 0.0), (5.0, 0.0)), Trapezoid(4.0, 0.3, 1.5), T
            ),
            "profile.distance_m: expected path.length_m = 5",
        ),
        (
            lambda: ReferenceTrajectory.plan(
                LinePath((0.0, 0.0), (5.0, 0.0)), Trapezoid(5.0, 0.3, 1.5), 0.0
            ),
            "period_s: expected > 0, got 0.0",
        ),
        (
            lambda: ReferenceTrajectory.plan(
                LinePath((0.0, 0.0), (5.0, 0.0)), Trapezoid(5.0, 0.3, 1.5), T, start_s=math.nan
            ),
            "start_s: expected a finite number",
        ),
        (
            lambda: ReferenceTrajectory.plan(
                LinePath((0.0, 0.0), (5.0, 0.0)), Trapezoid(5.0, 0.3, 1.5), T, start_s=-1.0
            ),
            "start_s: expected >= 0, got -1.0",
        ),
        (lambda: ReferenceTrajectory.hold((0.0, 0.0), T), "pose: expected (x, y, theta)"),
        (lambda: ReferenceTrajectory.hold((0.0, math.inf, 0.0), T), "pose[1]: expected a finite"),
        (lambda: ReferenceTrajectory.hold((0.0, 0.0, 0.0), T, n=0), "n: expected an integer >= 1"),
        (lambda: ReferenceTrajectory.hold((0.0, 0.0, 0.0), -T), "period_s: expected > 0"),
        (lambda: ReferenceTrajectory.hold((0.0, 0.0, 0.0), T).window(0, -1), "n: expected >= 0"),
        (
            lambda: ReferenceTrajectory(T, *([np.zeros(3)] * 7), np.zeros(2)),
            "kappa: expected 3 samples (as t), got 2",
        ),
    ],
)
def test_rejects_bad_parameters(call: object, message: str) -> None:
    with pytest.raises(PlanningError) as err:
        call()  # type: ignore[operator]
    assert str(err.value).startswith(message)


def test_length_tolerance_is_1e_6() -> None:
    path = LinePath((0.0, 0.0), (5.0, 0.0))
    ReferenceTrajectory.plan(path, Trapezoid(5.0 + 9e-7, 0.3, 1.5), T)
    with pytest.raises(PlanningError):
        ReferenceTrajectory.plan(path, Trapezoid(5.0 + 2e-6, 0.3, 1.5), T)
