"""Paths by arc length: endpoints, exact geometry, and heading/curvature by finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.optimize import brentq

from fleet.errors import PlanningError
from fleet.paths import LinePath, Path, PolylinePath, QuinticLaneChange


def _chord_length(path: Path, n: int = 20001) -> float:
    x, y, _, _ = path.sample(np.linspace(0.0, path.length_m, n))
    return float(np.sum(np.hypot(np.diff(x), np.diff(y))))


def _check_differential(path: Path, n: int, heading_tol: float, kappa_tol: float) -> None:
    """Chord direction ~ mid heading, heading increments ~ mean curvature, continuity."""
    s = np.linspace(0.0, path.length_m, n)
    ds = s[1] - s[0]
    x, y, h, k = path.sample(s)
    # every step moves by ds (arc length parameterisation) ...
    np.testing.assert_allclose(np.hypot(np.diff(x), np.diff(y)), ds, rtol=1e-6)
    # ... along the heading (chord direction is the heading at the midpoint, to O(ds^2))
    # (a step across a curvature jump dk is off by at most |dk| ds / 8)
    chord_dir = np.arctan2(np.diff(y), np.diff(x))
    mid_heading = 0.5 * (h[1:] + h[:-1])
    err = np.angle(np.exp(1j * (chord_dir - mid_heading)))
    assert np.all(np.abs(err) < heading_tol + np.abs(np.diff(k)) * ds / 8.0)
    # heading is continuous and its slope is the curvature
    dh = np.diff(h)
    assert np.abs(dh).max() < 1.1 * np.abs(k).max() * ds + 1e-12
    lo = np.minimum(k[1:], k[:-1]) - kappa_tol
    hi = np.maximum(k[1:], k[:-1]) + kappa_tol
    assert np.all((dh / ds >= lo) & (dh / ds <= hi))


# ---------------------------------------------------------------- LinePath


def test_line_path_is_eq_42_along_x() -> None:
    p = LinePath(start=(1.0, 2.0), goal=(6.0, 2.0))
    assert p.length_m == 5.0
    x, y, h, k = p.sample([0.0, 2.5, 5.0])
    np.testing.assert_allclose(x, [1.0, 3.5, 6.0])  # x = s + x0
    np.testing.assert_allclose(y, 2.0)  # y = y0
    np.testing.assert_array_equal(h, 0.0)
    np.testing.assert_array_equal(k, 0.0)


def test_line_path_any_direction_and_clipping() -> None:
    p = LinePath((0.0, 0.0), (-3.0, 4.0))
    assert p.length_m == 5.0
    x, y, h, k = p.sample([-1.0, 2.5, 5.0, 9.0])
    np.testing.assert_allclose(x, [0.0, -1.5, -3.0, -3.0], atol=1e-15)
    np.testing.assert_allclose(y, [0.0, 2.0, 4.0, 4.0], atol=1e-15)
    np.testing.assert_allclose(h, math.atan2(4.0, -3.0))
    assert _chord_length(p) == pytest.approx(5.0, abs=1e-12)
    assert isinstance(p, Path)


def test_line_path_zero_length_uses_given_heading() -> None:
    assert LinePath((1.0, 1.0), (1.0, 1.0)).sample(0.0)[2] == 0.0
    p = LinePath((1.0, 1.0), (1.0, 1.0), heading_rad=0.7)
    assert p.length_m == 0.0
    x, y, h, k = p.sample([0.0, 1.0])
    np.testing.assert_array_equal(x, 1.0)
    np.testing.assert_array_equal(y, 1.0)
    np.testing.assert_array_equal(h, 0.7)
    # when the line has a direction, that direction wins
    assert LinePath((0.0, 0.0), (0.0, 1.0), heading_rad=0.7).sample(0.5)[2] == pytest.approx(
        math.pi / 2
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (((math.nan, 0.0), (1.0, 0.0)), "start[0]: expected a finite number"),
        (((0.0, 0.0), (1.0, math.inf)), "goal[1]: expected a finite number"),
        (((0.0, 0.0, 0.0), (1.0, 0.0)), "start: expected an (x, y) pair"),
        (((0.0, 0.0), (0.0, 0.0), math.nan), "heading_rad: expected a finite number"),
    ],
)
def test_line_path_rejects_bad_parameters(args: tuple[object, ...], message: str) -> None:
    with pytest.raises(PlanningError, match=None) as err:
        LinePath(*args)  # type: ignore[arg-type]
    assert str(err.value).startswith(message)


# ---------------------------------------------------------------- QuinticLaneChange


def _true_quintic_point(L: float, h: float, sigma: float) -> tuple[float, float]:
    """Local (x, y) at arc length sigma along the quintic, by adaptive quadrature + root finding."""

    def dy(x: float) -> float:
        t = x / L
        return 30.0 * h / L * t * t * (1.0 - t) ** 2

    def arc(x: float) -> float:
        def ds(u: float) -> float:
            return math.sqrt(1.0 + dy(u) ** 2)

        return quad(ds, 0.0, x, epsabs=0.0, epsrel=1e-12, limit=200)[0]

    x = brentq(lambda u: arc(u) - sigma, 0.0, L, xtol=1e-14, rtol=1e-15)
    t = x / L
    return x, h * (10 * t**3 - 15 * t**4 + 6 * t**5)


def test_quintic_endpoints_and_shape() -> None:
    p = QuinticLaneChange(
        start=(1.0, 2.0), heading_rad=0.3, change_length_m=4.0, offset_m=1.0,
        lead_in_m=0.5, lead_out_m=0.7,
    )
    c, s_ = math.cos(0.3), math.sin(0.3)
    x, y, h, k = p.sample([0.0, p.length_m, p.length_m + 1.0])
    np.testing.assert_allclose(x[:2], [1.0, 1.0 + 5.2 * c - 1.0 * s_], atol=1e-12)
    np.testing.assert_allclose(y[:2], [2.0, 2.0 + 5.2 * s_ + 1.0 * c], atol=1e-12)
    np.testing.assert_allclose(h, 0.3, atol=1e-15)
    np.testing.assert_allclose(k, 0.0, atol=1e-15)
    # lead-in and lead-out are straight; the change in between turns left then right
    x, y, h, k = p.sample([0.25, 0.5 + p.change_arc_m + 0.35])
    np.testing.assert_allclose([x[0], y[0]], [1.0 + 0.25 * c, 2.0 + 0.25 * s_], atol=1e-12)
    np.testing.assert_allclose(k, 0.0, atol=1e-15)
    x_mid_lane = 0.5 + 4.0 + 0.35
    np.testing.assert_allclose(
        [x[1], y[1]], [1.0 + x_mid_lane * c - s_, 2.0 + x_mid_lane * s_ + c], atol=1e-9
    )
    _, _, _, k = p.sample(np.linspace(0.5, 0.5 + p.change_arc_m, 101))
    assert k[1] > 0.0 and k[-2] < 0.0
    assert p.length_m == pytest.approx(0.5 + p.change_arc_m + 0.7)
    assert p.change_arc_m > math.hypot(4.0, 1.0)  # longer than the chord, shorter than ...
    assert p.change_arc_m < 4.0 + 1.0  # ... the two legs


def test_quintic_positions_match_exact_arc_length() -> None:
    L, h = 3.0, -1.2
    p = QuinticLaneChange((0.0, 0.0), 0.0, L, h, lead_in_m=0.4)
    arc_exact = quad(
        lambda u: math.sqrt(1.0 + (30.0 * h / L * (u / L) ** 2 * (1 - u / L) ** 2) ** 2),
        0.0, L, epsabs=0.0, epsrel=1e-12, limit=200,
    )[0]
    assert p.change_arc_m == pytest.approx(arc_exact, abs=1e-12)
    for sigma in (0.0, 0.137, 0.9, 1.61803, 2.5, arc_exact - 1e-3, arc_exact):
        x_true, y_true = _true_quintic_point(L, h, sigma)
        x, y, heading, kappa = p.sample(0.4 + sigma)
        assert math.hypot(float(x) - 0.4 - x_true, float(y) - y_true) < 1e-6
        t = x_true / L
        dy = 30.0 * h / L * t * t * (1 - t) ** 2
        ddy = 60.0 * h / L**2 * t * (1 - t) * (1 - 2 * t)
        assert float(heading) == pytest.approx(math.atan(dy), abs=1e-9)
        assert float(kappa) == pytest.approx(ddy / (1 + dy * dy) ** 1.5, abs=1e-9)


def test_quintic_differential_geometry() -> None:
    p = QuinticLaneChange((2.0, -1.0), -2.5, 5.0, 2.0, lead_in_m=1.0, lead_out_m=1.0)
    _check_differential(p, 20001, heading_tol=1e-7, kappa_tol=1e-7)
    # curvature vs a central difference of heading, point by point
    s = np.linspace(0.01, p.length_m - 0.01, 997)
    e = 1e-5
    fd = (p.sample(s + e)[2] - p.sample(s - e)[2]) / (2 * e)
    np.testing.assert_allclose(fd, p.sample(s)[3], atol=1e-6)
    assert _chord_length(p) == pytest.approx(p.length_m, rel=1e-8)


def test_quintic_zero_offset_is_a_straight_line() -> None:
    p = QuinticLaneChange((0.0, 0.0), math.pi / 2, 4.0, 0.0, lead_out_m=1.0)
    assert p.length_m == pytest.approx(5.0, abs=1e-12)
    x, y, h, k = p.sample([0.0, 2.0, 5.0])
    np.testing.assert_allclose(x, 0.0, atol=1e-12)
    np.testing.assert_allclose(y, [0.0, 2.0, 5.0], atol=1e-12)
    np.testing.assert_array_equal(k, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"change_length_m": 0.0}, "change_length_m: expected > 0, got 0.0"),
        ({"change_length_m": -2.0}, "change_length_m: expected > 0, got -2.0"),
        ({"offset_m": math.nan}, "offset_m: expected a finite number"),
        ({"lead_in_m": -0.1}, "lead_in_m: expected >= 0, got -0.1"),
        ({"lead_out_m": math.inf}, "lead_out_m: expected a finite number"),
        ({"heading_rad": math.inf}, "heading_rad: expected a finite number"),
        ({"start": (0.0,)}, "start: expected an (x, y) pair"),
    ],
)
def test_quintic_rejects_bad_parameters(kwargs: dict[str, object], message: str) -> None:
    params: dict[str, object] = {
        "start": (0.0, 0.0), "heading_rad": 0.0, "change_length_m": 4.0, "offset_m": 1.0,
    }
    params.update(kwargs)
    with pytest.raises(PlanningError) as err:
        QuinticLaneChange(**params)  # type: ignore[arg-type]
    assert str(err.value).startswith(message)


# ---------------------------------------------------------------- PolylinePath


def test_polyline_left_corner_geometry() -> None:
    p = PolylinePath([(0.0, 0.0), (2.0, 0.0), (2.0, 2.0)], corner_radius_m=0.5)
    # tangent length R tan(45 deg) = 0.5: straights of 1.5 m, quarter arc of 0.25 pi m
    assert p.length_m == pytest.approx(3.0 + math.pi / 4.0, abs=1e-12)
    s = [0.0, 1.0, 1.5 + math.pi / 8.0, p.length_m, p.length_m + 1.0]
    x, y, h, k = p.sample(s)
    r = 0.5 / math.sqrt(2.0)  # arc centre (1.5, 0.5); its midpoint at -45 deg
    np.testing.assert_allclose(x, [0.0, 1.0, 1.5 + r, 2.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(y, [0.0, 0.0, 0.5 - r, 2.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(h, [0.0, 0.0, math.pi / 4.0, math.pi / 2.0, math.pi / 2.0])
    np.testing.assert_allclose(k, [0.0, 0.0, 2.0, 0.0, 0.0])
    _check_differential(p, 20001, heading_tol=1e-6, kappa_tol=1e-9)
    assert _chord_length(p) == pytest.approx(p.length_m, rel=1e-8)


def test_polyline_right_turns_have_negative_curvature_and_heading_unwraps() -> None:
    # a clockwise loop: three right turns of 90 deg
    pts = [(0.0, 0.0), (0.0, 3.0), (3.0, 3.0), (3.0, 0.0), (1.0, 0.0)]
    p = PolylinePath(pts, corner_radius_m=1.0)
    assert p.length_m == pytest.approx(3 + 3 + 3 + 2 - 6 * 1.0 + 3 * math.pi / 2.0, abs=1e-12)
    s = np.linspace(0.0, p.length_m, 30001)
    _, _, h, k = p.sample(s)
    assert set(np.round(np.unique(k), 12)) == {-1.0, 0.0}
    assert h[0] == pytest.approx(math.pi / 2.0)
    assert h[-1] == pytest.approx(math.pi / 2.0 - 3.0 * math.pi / 2.0)  # continuous, not wrapped
    _check_differential(p, 30001, heading_tol=1e-6, kappa_tol=1e-9)
    x, y, _, _ = p.sample(p.length_m)
    assert (float(x), float(y)) == pytest.approx((1.0, 0.0), abs=1e-12)


def test_polyline_fillets_may_meet_exactly() -> None:
    # an S-bend: two 90 deg turns whose tangent lengths (0.5 each) fill the 1 m middle segment
    p = PolylinePath([(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (4.0, 1.0)], corner_radius_m=0.5)
    assert p.length_m == pytest.approx(1.5 + math.pi / 2.0 + 1.5, abs=1e-12)
    _check_differential(p, 20001, heading_tol=1e-6, kappa_tol=1e-9)
    x, y, h, _ = p.sample(1.5 + math.pi / 4.0)  # where the two arcs meet
    assert (float(x), float(y), float(h)) == pytest.approx((2.0, 0.5, math.pi / 2.0), abs=1e-12)


def test_polyline_collinear_vertices_need_no_arc() -> None:
    p = PolylinePath([(0.0, 0.0), (1.0, 1.0), (3.0, 3.0)], corner_radius_m=0.2)
    assert p.length_m == pytest.approx(3.0 * math.sqrt(2.0), abs=1e-12)
    _, _, h, k = p.sample(np.linspace(0.0, p.length_m, 11))
    np.testing.assert_allclose(h, math.pi / 4.0)
    np.testing.assert_array_equal(k, 0.0)


def test_polyline_two_points_allows_zero_radius() -> None:
    p = PolylinePath([(1.0, 1.0), (4.0, 5.0)], corner_radius_m=0.0)
    assert p.length_m == 5.0
    x, y, h, k = p.sample(2.5)
    assert (float(x), float(y)) == pytest.approx((2.5, 3.0))
    assert float(k) == 0.0


@pytest.mark.parametrize(
    ("points", "radius", "message"),
    [
        ([(0.0, 0.0)], 0.5, "points: expected at least 2 points, got 1"),
        ([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)], 0.0, "corner_radius_m: expected > 0, got 0.0"),
        ([(0.0, 0.0), (1.0, 0.0)], -1.0, "corner_radius_m: expected >= 0, got -1.0"),
        ([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)], math.nan, "corner_radius_m: expected a finite"),
        ([(0.0, 0.0), (0.0, 0.0), (1.0, 1.0)], 0.5, "points[1]: coincides with points[0]"),
        ([(0.0, 0.0), (math.nan, 0.0)], 0.5, "points[1][0]: expected a finite number"),
        ([(0.0, 0.0), (1.0, 0.0), (0.0, 0.0)], 0.5, "points[1]: the path reverses"),
        ([(0.0, 0.0), (0.3, 0.0), (0.3, 2.0)], 0.5, "corner_radius_m: fillet at points[1] "),
        (  # the two fillets together need 1.0 m of a 0.8 m segment
            [(0.0, 0.0), (2.0, 0.0), (2.0, 0.8), (4.0, 0.8)], 0.5,
            "corner_radius_m: fillet at points[1] does not fit on segment points[1]-points[2]",
        ),
        (  # the last fillet is too big for the last segment
            [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (1.9, 2.0)], 0.5,
            "corner_radius_m: fillet at points[2] does not fit on segment points[2]-points[3]",
        ),
    ],
)
def test_polyline_rejects_bad_parameters(
    points: list[tuple[float, float]], radius: float, message: str
) -> None:
    with pytest.raises(PlanningError) as err:
        PolylinePath(points, radius)
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)


coords = st.floats(-10.0, 10.0, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(coords, coords), min_size=2, max_size=6), st.floats(0.01, 2.0))
def test_polyline_properties(points: list[tuple[float, float]], radius: float) -> None:
    try:
        p = PolylinePath(points, radius)
    except PlanningError:
        return  # coincident points, reversals and fillets that do not fit are rejected
    legs = float(np.sum(np.hypot(*np.diff(np.array(points), axis=0).T)))
    assert p.length_m <= legs + 1e-9  # fillets cut corners
    x, y, _, k = p.sample([0.0, p.length_m])
    assert (float(x[0]), float(y[0])) == pytest.approx(points[0], abs=1e-9)
    assert (float(x[1]), float(y[1])) == pytest.approx(points[-1], abs=1e-9)
    assert np.all(np.isin(np.round(p.sample(np.linspace(0, p.length_m, 101))[3] * radius, 9),
                          [-1.0, 0.0, 1.0]))
    if p.length_m > 0.0:
        # each chord of an arc is short of the arc by ds^3 k^2 / 24
        ds = p.length_m / 4000
        deficit = p.length_m - _chord_length(p, 4001)
        assert -1e-9 <= deficit <= p.length_m * ds**2 / radius**2 / 24.0 + 1e-9


def test_subpath_resumes_a_path_and_arc_length_of_finds_the_point() -> None:
    from fleet.paths import SubPath, arc_length_of

    q = QuinticLaneChange((0.0, 0.0), 0.0, 6.0, 1.5, lead_in_m=0.3, lead_out_m=3.0)
    sub = SubPath(q, 2.0)
    assert sub.length_m == pytest.approx(q.length_m - 2.0)
    for s in (0.0, 1.0, sub.length_m):
        np.testing.assert_allclose(np.array(sub.sample(s)), np.array(q.sample(s + 2.0)), atol=1e-12)
    x, y, _, _ = q.sample(3.7)
    assert arc_length_of(q, float(x), float(y), step_m=0.001) == pytest.approx(3.7, abs=2e-3)
    assert SubPath(q, 1e9).length_m == 0.0  # past the end: nothing left


def test_a_plan_resumed_along_its_path_starts_there() -> None:
    from fleet.planning import reference_from_plan
    from protocols import messages as m

    plan = m.Plan(plan_id=1, start_pose=(0.0, 0.0, 0.0), path=m.QuinticPath(length_m=6.0, offset_m=1.5, lead_in_m=0.3, lead_out_m=3.0),
                  speed=m.TrapezoidSpeed(cruise_mps=0.15, accel_mps2=1.5), start_at_m=2.0)
    ref = reference_from_plan(plan, 0.05)
    full = QuinticLaneChange((0.0, 0.0), 0.0, 6.0, 1.5, lead_in_m=0.3, lead_out_m=3.0)
    x, y, th, _ = full.sample(2.0)
    assert (ref.x[0], ref.y[0], ref.theta[0]) == pytest.approx((float(x), float(y), float(th)), abs=1e-9)
    assert ref.final_pose == pytest.approx(tuple(float(a) for a in full.sample(full.length_m)[:3]), abs=1e-9)
    assert ref.v.max() == pytest.approx(0.15)
