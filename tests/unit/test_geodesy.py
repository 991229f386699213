"""fleet.geodesy against WGS-84 formulas derived by hand here (not pymap3d's own code)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.errors import ConfigError
from fleet.geodesy import LocalFrame, true_heading_to_ccw_east, wrap_pi

A = 6378137.0  # WGS-84 semi-major axis, m
F = 1.0 / 298.257223563  # flattening
E2 = F * (2.0 - F)  # first eccentricity squared


def ecef(lat_deg: float, lon_deg: float, h_m: float) -> tuple[float, float, float]:
    """Geodetic -> ECEF: N = a / sqrt(1 - e^2 sin^2 phi), x = (N+h) cos phi cos lam, ..."""
    phi, lam = math.radians(lat_deg), math.radians(lon_deg)
    n = A / math.sqrt(1.0 - E2 * math.sin(phi) ** 2)
    return (
        (n + h_m) * math.cos(phi) * math.cos(lam),
        (n + h_m) * math.cos(phi) * math.sin(lam),
        (n * (1.0 - E2) + h_m) * math.sin(phi),
    )


def enu_by_hand(lat: float, lon: float, h: float, lat0: float, lon0: float, h0: float) -> tuple[float, float, float]:
    """ENU = R(phi0, lam0) (P - P0), rows east = (-sin lam, cos lam, 0), north, up."""
    x, y, z = ecef(lat, lon, h)
    x0, y0, z0 = ecef(lat0, lon0, h0)
    dx, dy, dz = x - x0, y - y0, z - z0
    p, l = math.radians(lat0), math.radians(lon0)
    e = -math.sin(l) * dx + math.cos(l) * dy
    n = -math.sin(p) * math.cos(l) * dx - math.sin(p) * math.sin(l) * dy + math.cos(p) * dz
    u = math.cos(p) * math.cos(l) * dx + math.cos(p) * math.sin(l) * dy + math.sin(p) * dz
    return e, n, u


ORIGINS = [(48.1173, 11.516667, 592.3), (45.0, 7.0, 300.0), (-33.8688, 151.2093, 20.0), (40.7128, -74.006, -30.0), (0.0, 0.0, 0.0)]
OFFSETS = [(1e-5, 0.0, 0.0), (0.0, 1e-5, 0.0), (0.003, -0.004, 12.5), (-0.05, 0.04, -3.0), (0.0, 0.0, 100.0)]


@pytest.mark.parametrize("origin", ORIGINS)
@pytest.mark.parametrize("offset", OFFSETS)
def test_to_enu_matches_hand_derived_ecef_rotation(origin: tuple[float, float, float], offset: tuple[float, float, float]) -> None:
    lat0, lon0, h0 = origin
    lat, lon, h = lat0 + offset[0], lon0 + offset[1], h0 + offset[2]
    got = LocalFrame(lat0, lon0, h0).to_enu(lat, lon, h)
    want = enu_by_hand(lat, lon, h, lat0, lon0, h0)
    assert got == pytest.approx(want, abs=1e-6)


def test_equator_closed_form() -> None:
    # on the equator at h = 0: ECEF (a cos lam, a sin lam, 0); from (0, 0, 0): e = a sin lam, u = a (cos lam - 1)
    lam = 0.001
    e, n, u = LocalFrame(0.0, 0.0, 0.0).to_enu(0.0, lam, 0.0)
    r = math.radians(lam)
    assert e == pytest.approx(A * math.sin(r), abs=1e-7)
    assert n == pytest.approx(0.0, abs=1e-7)
    assert u == pytest.approx(A * (math.cos(r) - 1.0), abs=1e-7)


def test_1e5_deg_of_latitude_at_45_is_1_11_m_north() -> None:
    frame = LocalFrame(45.0, 7.0, 0.0)
    e, n, u = frame.to_enu(45.0 + 1e-5, 7.0, 0.0)
    # meridian radius of curvature M = a (1 - e^2) / (1 - e^2 sin^2 phi)^1.5 = 6 367 381.8 m at 45 deg
    m = A * (1 - E2) / (1 - E2 * math.sin(math.radians(45.0)) ** 2) ** 1.5
    assert n == pytest.approx(m * math.radians(1e-5), rel=1e-6)
    assert n == pytest.approx(1.111, abs=0.001)
    assert abs(e) < 1e-9 and abs(u) < 1e-6


def test_origin_maps_to_zero() -> None:
    frame = LocalFrame(48.1173, 11.516667, 592.3)
    assert frame.to_enu(48.1173, 11.516667, 592.3) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    lat0=st.floats(-80.0, 80.0),
    lon0=st.floats(-179.0, 179.0),
    h0=st.floats(-100.0, 3000.0),
    e=st.floats(-10000.0, 10000.0),
    n=st.floats(-10000.0, 10000.0),
    u=st.floats(-100.0, 100.0),
)
def test_round_trip_below_1_mm(lat0: float, lon0: float, h0: float, e: float, n: float, u: float) -> None:
    frame = LocalFrame(lat0, lon0, h0)
    back = frame.to_enu(*frame.to_geodetic(e, n, u))
    assert math.dist(back, (e, n, u)) < 1e-3


@pytest.mark.parametrize(
    "args, field",
    [((91.0, 0.0, 0.0), "lat0_deg"), ((math.nan, 0.0, 0.0), "lat0_deg"), ((0.0, 181.0, 0.0), "lon0_deg"),
     ((0.0, math.inf, 0.0), "lon0_deg"), ((0.0, 0.0, 1e9), "h0_m"), ((0.0, 0.0, "high"), "h0_m")],
)
def test_origin_is_validated(args: tuple, field: str) -> None:
    with pytest.raises(ConfigError, match=rf"^{field}: "):
        LocalFrame(*args)


@pytest.mark.parametrize(
    "true_deg, theta",
    [(90.0, 0.0), (0.0, math.pi / 2), (180.0, -math.pi / 2), (270.0, math.pi), (45.0, math.pi / 4), (359.0, math.pi / 2 + math.radians(1.0))],
)
def test_true_heading_to_ccw_from_east(true_deg: float, theta: float) -> None:
    # HDT 90 deg true faces east = 0 rad; 0 deg true faces north = pi/2
    assert true_heading_to_ccw_east(true_deg) == pytest.approx(theta, abs=1e-12)


def test_heading_to_frame_at_origin_is_the_plain_conversion() -> None:
    frame = LocalFrame(45.0, 7.0, 0.0)
    for deg in (0.0, 33.0, 90.0, 181.0, 300.0):
        assert wrap_pi(frame.heading_to_frame(deg, 45.0, 7.0) - true_heading_to_ccw_east(deg)) == pytest.approx(0.0, abs=1e-12)


def test_heading_away_from_origin_includes_meridian_convergence() -> None:
    # 1 km east at 45 deg: true north there is turned by ~dlon sin(lat) against the frame's north
    frame = LocalFrame(45.0, 7.0, 0.0)
    lat, lon, _ = frame.to_geodetic(1000.0, 0.0, 0.0)
    gamma = math.radians(lon - 7.0) * math.sin(math.radians(45.0))
    theta = frame.heading_to_frame(0.0, lat, lon)  # facing true north at the point
    assert theta - math.pi / 2 == pytest.approx(gamma, rel=0.01)
    assert gamma == pytest.approx(1.6e-4, rel=0.05)
    # and back
    for deg in (0.0, 10.0, 95.0, 270.0):
        # both project onto a tangent plane (the other end's): inverse up to O(tilt^2), ~1e-8 rad at 1 km
        assert frame.frame_to_true_heading(frame.heading_to_frame(deg, lat, lon), lat, lon) == pytest.approx(deg, abs=1e-6)


def test_wrap_pi() -> None:
    assert wrap_pi(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_pi(-3.0) == pytest.approx(-3.0)
