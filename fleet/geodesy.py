"""WGS-84 geodetic <-> the fleet's local east-north-up plane (exact, via pymap3d).

The fleet works in a local tangent plane at a fixed origin (the RTK base station or the work
zone's reference point): ``x`` east, ``y`` north, ``z`` up, metres, on the WGS-84 ellipsoid. Heights
are ellipsoidal (what a receiver's GGA gives as altitude + geoid separation), not above sea level.

Headings: a receiver reports a *true* heading, degrees clockwise from true north at the antenna.
The fleet's heading is radians counter-clockwise from the frame's east axis. At the origin the two
are related by ``theta = pi/2 - radians(true_deg)``; away from it, true north at the antenna is
turned against the frame's north by the meridian convergence (about ``dlon * sin(lat)``: 1.6e-4 rad
1 km east of the origin at 45 deg). :meth:`LocalFrame.heading_to_frame` applies it exactly.

Pure: no I/O, no clock.
"""

from __future__ import annotations

import math

import pymap3d

from fleet.errors import ConfigError

__all__ = ["WGS84", "LocalFrame", "true_heading_to_ccw_east", "wrap_pi"]

WGS84 = pymap3d.Ellipsoid.from_name("wgs84")
"""The WGS-84 ellipsoid (a = 6378137 m, f = 1/298.257223563)."""


def wrap_pi(angle_rad: float) -> float:
    """An angle in (-pi, pi]."""
    a = math.fmod(angle_rad, 2.0 * math.pi)
    if a <= -math.pi:
        a += 2.0 * math.pi
    elif a > math.pi:
        a -= 2.0 * math.pi
    return a


def true_heading_to_ccw_east(true_deg: float) -> float:
    """A true heading (deg clockwise from north) as rad counter-clockwise from east, in (-pi, pi].

    ``theta = pi/2 - radians(true_deg)``: 90 deg (facing east) -> 0; 0 deg (north) -> pi/2.
    """
    return wrap_pi(math.pi / 2.0 - math.radians(true_deg))


def _check(name: str, value: float, lo: float, hi: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{name}: expected a number, got {value!r}") from err
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ConfigError(f"{name}: expected a finite number in [{lo:g}, {hi:g}], got {value!r}")
    return v


class LocalFrame:
    """A local east-north-up frame at a WGS-84 origin ``(lat0_deg, lon0_deg, h0_m)``.

    ``h0_m`` is the origin's ellipsoidal height. The conversions are exact (pymap3d's
    geodetic2enu / enu2geodetic on WGS-84), valid anywhere, and most useful within a few km.
    """

    def __init__(self, lat0_deg: float, lon0_deg: float, h0_m: float = 0.0) -> None:
        self.lat0_deg = _check("lat0_deg", lat0_deg, -90.0, 90.0)
        self.lon0_deg = _check("lon0_deg", lon0_deg, -180.0, 180.0)
        self.h0_m = _check("h0_m", h0_m, -11000.0, 100000.0)
        # the frame's east / north / up unit vectors in ECEF, for heading_to_frame
        self._basis = _enu_basis(math.radians(self.lat0_deg), math.radians(self.lon0_deg))

    def __repr__(self) -> str:
        return f"LocalFrame({self.lat0_deg!r}, {self.lon0_deg!r}, {self.h0_m!r})"

    def to_enu(self, lat_deg: float, lon_deg: float, h_m: float) -> tuple[float, float, float]:
        """``(e_m, n_m, u_m)`` of a geodetic point (ellipsoidal height ``h_m``)."""
        e, n, u = pymap3d.geodetic2enu(
            lat_deg, lon_deg, h_m, self.lat0_deg, self.lon0_deg, self.h0_m, ell=WGS84, deg=True
        )
        return float(e), float(n), float(u)

    def to_geodetic(self, e_m: float, n_m: float, u_m: float = 0.0) -> tuple[float, float, float]:
        """``(lat_deg, lon_deg, h_m)`` of a point of the frame."""
        lat, lon, h = pymap3d.enu2geodetic(
            e_m, n_m, u_m, self.lat0_deg, self.lon0_deg, self.h0_m, ell=WGS84, deg=True
        )
        return float(lat), float(lon), float(h)

    def heading_to_frame(self, true_deg: float, lat_deg: float, lon_deg: float) -> float:
        """A true heading measured at ``(lat_deg, lon_deg)`` as rad CCW from the frame's east.

        The horizontal direction ``d = sin(h) east_p + cos(h) north_p`` at the point, expressed in
        the origin's frame and projected on its east-north plane: ``theta = atan2(d.n0, d.e0)``.
        """
        e_p, n_p, _ = _enu_basis(math.radians(lat_deg), math.radians(lon_deg))
        h = math.radians(true_deg)
        s, c = math.sin(h), math.cos(h)
        d = (s * e_p[0] + c * n_p[0], s * e_p[1] + c * n_p[1], s * e_p[2] + c * n_p[2])
        e0, n0, _ = self._basis
        return math.atan2(_dot(d, n0), _dot(d, e0))

    def frame_to_true_heading(self, theta_rad: float, lat_deg: float, lon_deg: float) -> float:
        """Inverse of :meth:`heading_to_frame` (true heading in degrees, [0, 360)), up to the
        second order in the tilt between the two tangent planes: ~1e-8 rad 1 km from the origin."""
        e0, n0, _ = self._basis
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        d = (c * e0[0] + s * n0[0], c * e0[1] + s * n0[1], c * e0[2] + s * n0[2])
        e_p, n_p, _ = _enu_basis(math.radians(lat_deg), math.radians(lon_deg))
        return math.degrees(math.atan2(_dot(d, e_p), _dot(d, n_p))) % 360.0


def _enu_basis(lat: float, lon: float) -> tuple[tuple[float, float, float], ...]:
    """East, north, up unit vectors (ECEF) of the tangent plane at geodetic (lat, lon) in rad."""
    sl, cl = math.sin(lat), math.cos(lat)
    so, co = math.sin(lon), math.cos(lon)
    east = (-so, co, 0.0)
    north = (-sl * co, -sl * so, cl)
    up = (cl * co, cl * so, sl)
    return east, north, up


def _dot(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
