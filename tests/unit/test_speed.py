"""Speed profiles: the paper's golden trapezoid (eq. 44-51), S-curve cases, and properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.errors import PlanningError
from fleet.speed import SCurve, SpeedProfile, Trapezoid

# ---------------------------------------------------------------- trapezoid: golden numbers


def test_trapezoid_paper_golden_numbers() -> None:
    p = Trapezoid(distance_m=5.0, cruise_mps=0.3, accel_mps2=1.5)
    assert p.t1 == pytest.approx(0.2, abs=1e-9)
    assert p.s1 == pytest.approx(0.03, abs=1e-9)
    assert p.s3 == pytest.approx(0.03, abs=1e-9)
    assert p.s2 == pytest.approx(4.94, abs=1e-9)
    assert p.t2 == pytest.approx(0.2 + 4.94 / 0.3, abs=1e-9)
    assert p.t2 == pytest.approx(16.6667, abs=1e-3)
    assert p.t3 == pytest.approx(16.8667, abs=1e-3)
    assert p.t3 == pytest.approx(0.4 + 4.94 / 0.3, abs=1e-9)
    assert p.duration_s == p.t3
    assert p.peak_mps == 0.3
    assert not p.triangular
    assert p.decel_mps2 == 1.5  # defaults to the acceleration
    assert p.t3 - p.t2 == pytest.approx(p.t1, abs=1e-12)  # eq. 45: t1 = t3 - t2


def test_trapezoid_samples_each_phase() -> None:
    p = Trapezoid(5.0, 0.3, 1.5)
    s, v, a = p.sample([0.0, 0.1, 0.2, 10.0, p.t3 - 0.1, p.t3, 20.0, -1.0])
    np.testing.assert_allclose(
        s, [0.0, 0.0075, 0.03, 0.03 + 0.3 * 9.8, 5.0 - 0.75 * 0.01, 5.0, 5.0, 0.0], atol=1e-9
    )
    np.testing.assert_allclose(v, [0.0, 0.15, 0.3, 0.3, 0.15, 0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(a, [1.5, 1.5, 0.0, 0.0, -1.5, 0.0, 0.0, 0.0], atol=1e-9)


def test_trapezoid_asymmetric_deceleration() -> None:
    p = Trapezoid(5.0, 0.3, accel_mps2=1.5, decel_mps2=0.5)
    assert p.t1 == pytest.approx(0.2, abs=1e-12)
    assert p.s3 == pytest.approx(0.09 / 1.0, abs=1e-12)  # v^2 / (2 d)
    assert p.t3 - p.t2 == pytest.approx(0.6, abs=1e-12)  # v / d
    assert p.s1 + p.s2 + p.s3 == pytest.approx(5.0, abs=1e-12)
    _, _, a = p.sample([p.t2 + 0.1])
    assert a[0] == pytest.approx(-0.5)


def test_trapezoid_triangular_when_distance_short() -> None:
    # threshold v1^2/(2a) + v1^2/(2d) = 0.06 m
    p = Trapezoid(0.05, 0.3, 1.5)
    assert p.triangular
    assert p.peak_mps == pytest.approx(math.sqrt(0.05 * 1.5), abs=1e-12)  # S = vp^2 / a
    assert p.t2 == p.t1
    assert p.s2 == 0.0
    assert p.t3 == pytest.approx(2.0 * p.peak_mps / 1.5, abs=1e-12)
    s, v, _ = p.sample([p.t1, p.t3])
    assert s[0] == pytest.approx(0.025, abs=1e-12)
    assert v[0] == pytest.approx(p.peak_mps, abs=1e-12)
    assert s[1] == 0.05
    # exactly at the threshold the profile just touches cruise
    q = Trapezoid(0.06, 0.3, 1.5)
    assert not q.triangular and q.peak_mps == 0.3 and q.s2 == pytest.approx(0.0, abs=1e-15)


def test_trapezoid_triangular_asymmetric_peak() -> None:
    p = Trapezoid(0.02, 0.3, accel_mps2=2.0, decel_mps2=1.0)
    vp = p.peak_mps
    assert vp * vp / 4.0 + vp * vp / 2.0 == pytest.approx(0.02, abs=1e-12)
    assert p.t3 == pytest.approx(vp / 2.0 + vp / 1.0, abs=1e-12)


def test_zero_distance_has_zero_duration() -> None:
    for prof in (Trapezoid(0.0, 0.3, 1.5), SCurve(0.0, 0.3, 1.5, 10.0)):
        assert prof.duration_s == 0.0
        s, v, a = prof.sample([-1.0, 0.0, 1.0])
        assert np.all(s == 0.0) and np.all(v == 0.0) and np.all(a == 0.0)


def test_outside_the_motion_is_rest() -> None:
    for prof in (Trapezoid(2.0, 0.5, 1.0), SCurve(2.0, 0.5, 1.0, 4.0)):
        s, v, a = prof.sample([-5.0, -1e-9, prof.duration_s, prof.duration_s + 3.0])
        np.testing.assert_array_equal(s, [0.0, 0.0, 2.0, 2.0])
        np.testing.assert_array_equal(v, 0.0)
        np.testing.assert_array_equal(a, 0.0)


def test_sample_keeps_the_shape_of_t() -> None:
    for prof in (Trapezoid(2.0, 0.5, 1.0), SCurve(2.0, 0.5, 1.0, 4.0)):
        assert isinstance(prof, SpeedProfile)
        for t in (1.0, [1.0, 2.0], np.ones((3, 2))):
            out = prof.sample(t)
            assert all(np.shape(o) == np.shape(t) for o in out)
        s, _, _ = prof.sample(1.0)
        assert float(s) > 0.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"cruise_mps": -1.0}, "cruise_mps: expected > 0, got -1.0"),
        ({"cruise_mps": 0.0}, "cruise_mps: expected > 0, got 0.0"),
        ({"accel_mps2": 0.0}, "accel_mps2: expected > 0"),
        ({"decel_mps2": -2.0}, "decel_mps2: expected > 0, got -2.0"),
        ({"distance_m": -0.1}, "distance_m: expected >= 0, got -0.1"),
        ({"distance_m": math.nan}, "distance_m: expected a finite number"),
        ({"cruise_mps": math.inf}, "cruise_mps: expected a finite number"),
        ({"accel_mps2": "fast"}, "accel_mps2: expected a number"),
    ],
)
def test_trapezoid_rejects_bad_parameters(kwargs: dict[str, object], message: str) -> None:
    params: dict[str, object] = {"distance_m": 5.0, "cruise_mps": 0.3, "accel_mps2": 1.5}
    params.update(kwargs)
    with pytest.raises(PlanningError) as err:
        Trapezoid(**params)  # type: ignore[arg-type]
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"jerk_mps3": 0.0}, "jerk_mps3: expected > 0, got 0.0"),
        ({"jerk_mps3": -math.inf}, "jerk_mps3: expected a finite number"),
        ({"cruise_mps": -1.0}, "cruise_mps: expected > 0, got -1.0"),
        ({"accel_mps2": math.nan}, "accel_mps2: expected a finite number"),
        ({"distance_m": -1.0}, "distance_m: expected >= 0, got -1.0"),
    ],
)
def test_scurve_rejects_bad_parameters(kwargs: dict[str, object], message: str) -> None:
    params: dict[str, object] = {
        "distance_m": 5.0,
        "cruise_mps": 0.3,
        "accel_mps2": 1.5,
        "jerk_mps3": 10.0,
    }
    params.update(kwargs)
    with pytest.raises(PlanningError) as err:
        SCurve(**params)  # type: ignore[arg-type]
    assert str(err.value).startswith(message)


# ---------------------------------------------------------------- S-curve: the four cases


def _dense(prof: SpeedProfile, n: int = 20001) -> tuple[np.ndarray, ...]:
    t = np.linspace(0.0, prof.duration_s, n)
    return (t, *prof.sample(t))


def _check_scurve(p: SCurve) -> None:
    t, s, v, a = _dense(p)
    dt = t[1] - t[0]
    assert s[-1] == p.distance_m
    assert np.all(np.diff(s) >= -1e-12)
    assert np.all(v >= 0.0) and np.all(v <= p.cruise_mps * (1 + 1e-12))
    assert np.all(np.abs(a) <= p.accel_mps2 * (1 + 1e-12))
    assert v.max() == pytest.approx(p.peak_mps, rel=1e-6)
    assert np.abs(a).max() == pytest.approx(p.peak_accel_mps2, abs=p.jerk_mps3 * dt)
    jerk = np.diff(a) / dt
    assert np.all(np.abs(jerk) <= p.jerk_mps3 * (1 + 1e-6))
    # continuity: no jump larger than the limits allow over one step
    assert np.abs(np.diff(v)).max() <= p.accel_mps2 * dt * (1 + 1e-6)
    assert np.abs(np.diff(a)).max() <= p.jerk_mps3 * dt * (1 + 1e-6)
    # v = ds/dt and a = dv/dt (central differences; s is C^2, v is C^1)
    np.testing.assert_allclose((s[2:] - s[:-2]) / (2 * dt), v[1:-1], atol=p.jerk_mps3 * dt**2)
    np.testing.assert_allclose((v[2:] - v[:-2]) / (2 * dt), a[1:-1], atol=p.jerk_mps3 * dt)
    # continuity at every knot, from the exact evaluation just either side of it
    tj, ta, tv = p.t_jerk_s, p.t_accel_s, p.t_cruise_s
    knots = np.cumsum([tj, ta, tj, tv, tj, ta, tj])[:-1]
    eps = 1e-9
    for lo, hi in zip(p.sample(knots - eps), p.sample(knots + eps), strict=True):
        np.testing.assert_allclose(lo, hi, atol=1e-7)


def test_scurve_full_seven_segments() -> None:
    # A^2/J = 0.225 < V: the acceleration limit is reached, and 5 m is long enough to cruise
    p = SCurve(5.0, 0.3, 1.5, 10.0)
    assert p.accel_limited and p.cruise_reached
    assert p.t_jerk_s == pytest.approx(0.15, abs=1e-12)
    assert p.t_accel_s == pytest.approx(0.05, abs=1e-12)
    # accelerating covers V * (2 Tj + Ta) / 2 = 0.0525 m, twice
    assert p.t_cruise_s == pytest.approx((5.0 - 0.105) / 0.3, abs=1e-12)
    assert p.duration_s == pytest.approx(0.7 + (5.0 - 0.105) / 0.3, abs=1e-12)
    # the S-curve is longer than the trapezoid by exactly A/J when both cruise
    assert p.duration_s - Trapezoid(5.0, 0.3, 1.5).duration_s == pytest.approx(0.15, abs=1e-12)
    s, v, a = p.sample([0.15, 0.2, 0.35, 1.0])
    np.testing.assert_allclose(a, [1.5, 1.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(v, [0.1125, 0.1875, 0.3, 0.3], atol=1e-12)  # J Tj^2/2, + A Ta
    np.testing.assert_allclose(s[0], 10.0 * 0.15**3 / 6.0, atol=1e-12)  # J t^3 / 6
    assert s[3] == pytest.approx(0.0525 + 0.3 * 0.65, abs=1e-12)
    _check_scurve(p)


def test_scurve_acceleration_limit_not_reached() -> None:
    p = SCurve(5.0, 0.3, 1.5, 5.0)  # A^2/J = 0.45 > V
    assert not p.accel_limited and p.cruise_reached
    assert p.t_accel_s == 0.0
    assert p.t_jerk_s == pytest.approx(math.sqrt(0.3 / 5.0), abs=1e-12)
    assert p.peak_accel_mps2 == pytest.approx(math.sqrt(0.3 * 5.0), abs=1e-12)
    _check_scurve(p)


def test_scurve_cruise_not_reached() -> None:
    p = SCurve(1.0, 3.0, 1.5, 10.0)
    assert p.accel_limited and not p.cruise_reached
    # v^2/A + v A/J = S
    assert p.peak_mps == pytest.approx((-0.225 + math.sqrt(0.225**2 + 6.0)) / 2.0, abs=1e-12)
    assert p.t_cruise_s == 0.0
    _check_scurve(p)


def test_scurve_neither_limit_reached() -> None:
    p = SCurve(0.01, 0.3, 1.5, 10.0)
    assert not p.accel_limited and not p.cruise_reached
    assert p.peak_mps == pytest.approx((0.01 * math.sqrt(10.0) / 2.0) ** (2.0 / 3.0), abs=1e-12)
    assert p.duration_s == pytest.approx(4.0 * math.sqrt(p.peak_mps / 10.0), abs=1e-12)
    _check_scurve(p)


def test_scurve_approaches_trapezoid_for_large_jerk() -> None:
    for distance in (5.0, 0.04):  # cruising, and triangular
        trap = Trapezoid(distance, 0.3, 1.5)
        durations = [SCurve(distance, 0.3, 1.5, j).duration_s for j in (10.0, 1e3, 1e6)]
        errors = [d - trap.duration_s for d in durations]
        assert errors[0] > errors[1] > errors[2] >= -1e-12
        assert errors[2] < 1e-5
        t = np.linspace(0.0, trap.duration_s, 501)
        np.testing.assert_allclose(
            SCurve(distance, 0.3, 1.5, 1e6).sample(t)[0], trap.sample(t)[0], atol=1e-6
        )


# ---------------------------------------------------------------- properties

distances = st.floats(0.0, 30.0, allow_nan=False)
speeds = st.floats(0.05, 3.0)
accels = st.floats(0.1, 5.0)
jerks = st.floats(0.5, 100.0)


def _check_profile(prof: SpeedProfile, cruise: float, accel: float) -> None:
    n = 4001
    t = np.linspace(-0.1, prof.duration_s + 0.1, n)
    s, v, a = prof.sample(t)
    assert s[-1] == prof.distance_m
    assert prof.sample(prof.duration_s)[0] == prof.distance_m
    assert np.all(v >= 0.0) and np.all(v <= cruise * (1 + 1e-12))
    assert np.all(np.abs(a) <= accel * (1 + 1e-12))
    assert np.all(np.diff(s) >= -1e-12)
    assert np.all((s >= 0.0) & (s <= prof.distance_m))
    # v ~ ds/dt: s is C^1 with |s''| <= accel, so the central difference is within accel * h
    h = 1e-4 * max(prof.duration_s, 1e-3)
    tc = np.linspace(0.0, prof.duration_s, 257)
    fd = (prof.sample(tc + h)[0] - prof.sample(tc - h)[0]) / (2 * h)
    np.testing.assert_allclose(fd, prof.sample(tc)[1], atol=accel * h + 1e-9)


@settings(max_examples=60, deadline=None)
@given(distances, speeds, accels, st.floats(0.1, 5.0))
def test_trapezoid_properties(distance: float, cruise: float, accel: float, decel: float) -> None:
    p = Trapezoid(distance, cruise, accel, decel)
    assert p.s1 + p.s2 + p.s3 == pytest.approx(distance, abs=1e-9)
    assert p.t1 <= p.t2 <= p.t3
    assert p.triangular == (p.peak_mps < cruise)
    _check_profile(p, cruise, max(accel, decel))


@settings(max_examples=60, deadline=None)
@given(distances, speeds, accels, jerks)
def test_scurve_properties(distance: float, cruise: float, accel: float, jerk: float) -> None:
    p = SCurve(distance, cruise, accel, jerk)
    _check_profile(p, cruise, accel)
    # never faster than the trapezoid with the same limits
    assert p.duration_s >= Trapezoid(distance, cruise, accel).duration_s - 1e-9
    t = np.linspace(0.0, p.duration_s, 2001)
    a = p.sample(t)[2]
    if p.duration_s > 0.0:
        assert np.all(np.abs(np.diff(a)) <= jerk * (t[1] - t[0]) * (1 + 1e-6) + 1e-12)
