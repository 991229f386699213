"""Planar paths parameterised by arc length: position, heading and signed curvature of s.

Implements the leader's path planning of the paper (section 3.1):

- :class:`LinePath` -- the straight placement and recovery paths of eq. 42 (``x = s + x0,
  y = y0``, from P) and eq. 43 (``x = s + x1, y = y1``, from E), generalised to any direction.
- :class:`QuinticLaneChange` -- the "fifth-order polynomial curve" the paper names, read as a lane
  change ``y(x) = h (10 t^3 - 15 t^4 + 6 t^5)``, ``t = x / L`` (NOTES.md, "Planning"), with
  optional straight lead-in and lead-out, driven by arc length.
- :class:`PolylinePath` -- not in the paper: straight segments joined by circular fillets, for
  work zones with corners.

Conventions: s in [0, length_m] (samples outside are clipped onto the ends); heading (rad) is the
tangent direction, continuous along the path (not wrapped); curvature (1/m) is d heading / ds,
positive when turning left. World frame x, y in metres.

Pure math: numpy only, no I/O. Invalid parameters raise :class:`fleet.errors.PlanningError` with a
one-line message naming the parameter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from fleet.checks import finite, nonnegative
from fleet.errors import PlanningError

__all__ = ["Path", "LinePath", "QuinticLaneChange", "PolylinePath"]

FloatArray = npt.NDArray[np.float64]
PathSample = tuple[FloatArray, FloatArray, FloatArray, FloatArray]


@runtime_checkable
class Path(Protocol):
    """A planar curve parameterised by arc length s in [0, length_m]."""

    @property
    def length_m(self) -> float:
        """Total arc length (m)."""
        ...

    def sample(self, s: npt.ArrayLike) -> PathSample:
        """(x, y, heading, curvature) at arc lengths ``s`` (clipped into [0, length_m])."""
        ...


def _point(name: str, value: Sequence[float]) -> tuple[float, float]:
    try:
        n = len(value)
    except TypeError as err:
        raise PlanningError(f"{name}: expected an (x, y) pair, got {value!r}") from err
    if n != 2:
        raise PlanningError(f"{name}: expected an (x, y) pair, got {n} values")
    return (finite(f"{name}[0]", value[0]), finite(f"{name}[1]", value[1]))


def _rotate(
    origin: tuple[float, float], heading_rad: float, x: FloatArray, y: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Local (x along heading_rad, y to its left) to world coordinates."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return origin[0] + c * x - s * y, origin[1] + s * x + c * y


@dataclass(frozen=True)
class LinePath:
    """Straight line from ``start`` to ``goal`` (eq. 42/43): p(s) = start + s (cos h, sin h).

    ``heading_rad`` is used only when ``start == goal`` (a zero-length path has no direction of
    its own; default 0); otherwise the heading is the direction from start to goal.
    """

    start: tuple[float, float]
    goal: tuple[float, float]
    heading_rad: float | None = None

    length_m: float = field(init=False, repr=False, compare=False)
    direction_rad: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        start = _point("start", self.start)
        goal = _point("goal", self.goal)
        dx, dy = goal[0] - start[0], goal[1] - start[1]
        length = math.hypot(dx, dy)
        if length > 0.0:
            direction = math.atan2(dy, dx)
        elif self.heading_rad is not None:
            direction = finite("heading_rad", self.heading_rad)
        else:
            direction = 0.0
        if self.heading_rad is not None:
            object.__setattr__(self, "heading_rad", finite("heading_rad", self.heading_rad))
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "goal", goal)
        object.__setattr__(self, "length_m", length)
        object.__setattr__(self, "direction_rad", direction)

    def sample(self, s: npt.ArrayLike) -> PathSample:
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length_m)
        x, y = _rotate(self.start, self.direction_rad, s, np.zeros_like(s))  # x = s + x0, y = y0
        heading = np.full_like(s, self.direction_rad)
        return np.asarray(x), np.asarray(y), heading, np.zeros_like(s)


def _quintic(
    x: FloatArray, L: float, h: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """y, y', y'' of y(x) = h (10 t^3 - 15 t^4 + 6 t^5), t = x / L."""
    t = x / L
    y = h * t**3 * (10.0 - 15.0 * t + 6.0 * t * t)  # y = h (10 t^3 - 15 t^4 + 6 t^5)
    dy = 30.0 * h / L * t * t * (1.0 - t) ** 2  # y' = 30 h/L t^2 (1 - t)^2
    ddy = 60.0 * h / (L * L) * t * (1.0 - t) * (1.0 - 2.0 * t)  # y'' = 60 h/L^2 t (1-t)(1-2t)
    return y, dy, ddy


@dataclass(frozen=True)
class QuinticLaneChange:
    """Lane change by a quintic, with straight lead-in and lead-out, driven by arc length.

    Local frame: origin ``start``, x axis along ``heading_rad``, y to its left. The path runs
    straight for ``lead_in_m``, then follows ``y = offset_m (10 t^3 - 15 t^4 + 6 t^5)``,
    ``t = (x - lead_in_m) / change_length_m`` over the longitudinal distance ``change_length_m``
    (the paper's L), then runs straight for ``lead_out_m`` at ``y = offset_m``. Positive offset is
    to the left. ``length_m`` is the total *arc* length (longer than the longitudinal extent).

    Arc length is inverted once, at construction: a table of x at 4001 nodes, its cumulative arc
    length (5-point Gauss-Legendre per interval, exact to rounding), and a cubic Hermite
    interpolant of x(s) using dx/ds = 1 / sqrt(1 + y'^2). y, heading and curvature are then
    evaluated analytically at x(s).
    """

    start: tuple[float, float]
    heading_rad: float
    change_length_m: float
    offset_m: float
    lead_in_m: float = 0.0
    lead_out_m: float = 0.0

    length_m: float = field(init=False, repr=False, compare=False)
    change_arc_m: float = field(init=False, repr=False, compare=False)
    _s_nodes: FloatArray = field(init=False, repr=False, compare=False)
    _x_nodes: FloatArray = field(init=False, repr=False, compare=False)
    _dxds_nodes: FloatArray = field(init=False, repr=False, compare=False)

    _NODES = 4001  # table size: Hermite interpolation error ~ (L/4000)^4, far below 1e-9 m
    _GAUSS_POINTS = 5

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _point("start", self.start))
        object.__setattr__(self, "heading_rad", finite("heading_rad", self.heading_rad))
        L = nonnegative("change_length_m", self.change_length_m, strict=True)
        h = finite("offset_m", self.offset_m)
        object.__setattr__(self, "change_length_m", L)
        object.__setattr__(self, "offset_m", h)
        object.__setattr__(self, "lead_in_m", nonnegative("lead_in_m", self.lead_in_m))
        object.__setattr__(self, "lead_out_m", nonnegative("lead_out_m", self.lead_out_m))

        x_nodes = np.linspace(0.0, L, self._NODES)
        # ds/dx = sqrt(1 + y'^2); integrate it on each interval by Gauss-Legendre
        g, wts = np.polynomial.legendre.leggauss(self._GAUSS_POINTS)
        half = 0.5 * np.diff(x_nodes)
        mid = 0.5 * (x_nodes[:-1] + x_nodes[1:])
        xg = mid[:, None] + half[:, None] * g[None, :]
        dyg = _quintic(xg, L, h)[1]
        pieces = half * (np.sqrt(1.0 + dyg * dyg) @ wts)
        s_nodes = np.concatenate(([0.0], np.cumsum(pieces)))
        dy_nodes = _quintic(x_nodes, L, h)[1]
        dxds = 1.0 / np.sqrt(1.0 + dy_nodes * dy_nodes)  # dx/ds = 1 / sqrt(1 + y'^2)
        for arr in (s_nodes, x_nodes, dxds):
            arr.setflags(write=False)
        object.__setattr__(self, "_s_nodes", s_nodes)
        object.__setattr__(self, "_x_nodes", x_nodes)
        object.__setattr__(self, "_dxds_nodes", dxds)
        object.__setattr__(self, "change_arc_m", float(s_nodes[-1]))
        object.__setattr__(
            self, "length_m", self.lead_in_m + float(s_nodes[-1]) + self.lead_out_m
        )

    def _x_of_s(self, sigma: FloatArray) -> FloatArray:
        """Longitudinal x in the quintic piece at arc length sigma in [0, change_arc_m]."""
        sn, xn, mn = self._s_nodes, self._x_nodes, self._dxds_nodes
        i = np.clip(np.searchsorted(sn, sigma, side="right") - 1, 0, len(sn) - 2)
        ds = sn[i + 1] - sn[i]
        u = (sigma - sn[i]) / ds
        u2, u3 = u * u, u * u * u
        # cubic Hermite basis on [s_i, s_i+1] with slopes dx/ds at both ends
        return (
            (2.0 * u3 - 3.0 * u2 + 1.0) * xn[i]
            + (u3 - 2.0 * u2 + u) * ds * mn[i]
            + (-2.0 * u3 + 3.0 * u2) * xn[i + 1]
            + (u3 - u2) * ds * mn[i + 1]
        )

    def sample(self, s: npt.ArrayLike) -> PathSample:
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length_m)
        L, h, s_in, s_arc = self.change_length_m, self.offset_m, self.lead_in_m, self.change_arc_m
        sigma = np.clip(s - s_in, 0.0, s_arc)
        xq = np.clip(self._x_of_s(sigma), 0.0, L)
        yq, dy, ddy = _quintic(xq, L, h)
        # before the change: (s, 0); after it: (lead_in + L + (s - lead_in - arc), h)
        x_local = np.where(s < s_in, s, s_in + xq + np.maximum(s - s_in - s_arc, 0.0))
        y_local = np.where(s < s_in, 0.0, yq)
        heading_local = np.arctan(dy)  # heading = atan2(y', 1); y' = 0 on the straights
        kappa = ddy / (1.0 + dy * dy) ** 1.5  # kappa = y'' / (1 + y'^2)^(3/2)
        x, y = _rotate(self.start, self.heading_rad, x_local, y_local)
        heading = self.heading_rad + heading_local
        return np.asarray(x), np.asarray(y), np.asarray(heading), np.asarray(kappa)


@dataclass(frozen=True)
class PolylinePath:
    """Straight segments through ``points``, each interior corner rounded by a circular fillet.

    At interior vertex i, turning by phi_i (signed, left positive), the fillet of radius
    R = ``corner_radius_m`` is tangent to both segments at distance T_i = R tan(|phi_i|/2) from the
    vertex, and has curvature sign(phi_i)/R over arc length R |phi_i|. Heading is continuous and
    curvature piecewise constant. Collinear vertices get no fillet. The fillets at both ends of a
    segment must fit on it together (T_i + T_(i+1) <= segment length); a 180-degree reversal is
    rejected. ``corner_radius_m`` must be > 0 when there are interior vertices.
    """

    points: Sequence[tuple[float, float]]
    corner_radius_m: float

    length_m: float = field(init=False, repr=False, compare=False)
    _s0: FloatArray = field(init=False, repr=False, compare=False)
    _x0: FloatArray = field(init=False, repr=False, compare=False)
    _y0: FloatArray = field(init=False, repr=False, compare=False)
    _h0: FloatArray = field(init=False, repr=False, compare=False)
    _kappa: FloatArray = field(init=False, repr=False, compare=False)

    _COLLINEAR_RAD = 1e-12  # |turn| below this: no fillet
    _REVERSAL_RAD = 1e-9  # |turn| within this of pi: rejected

    def __post_init__(self) -> None:
        try:
            n = len(self.points)
        except TypeError as err:
            raise PlanningError(
                f"points: expected a sequence of (x, y), got {self.points!r}"
            ) from err
        if n < 2:
            raise PlanningError(f"points: expected at least 2 points, got {n}")
        pts = tuple(_point(f"points[{i}]", p) for i, p in enumerate(self.points))
        object.__setattr__(self, "points", pts)
        R = nonnegative("corner_radius_m", self.corner_radius_m, strict=n > 2)
        object.__setattr__(self, "corner_radius_m", R)

        P = np.array(pts)
        d = np.diff(P, axis=0)
        seg_len = np.hypot(d[:, 0], d[:, 1])
        for j, length in enumerate(seg_len):
            if length == 0.0:
                raise PlanningError(f"points[{j + 1}]: coincides with points[{j}]")
        u = d / seg_len[:, None]
        # turn at interior vertex i (segments i-1 -> i): phi = atan2(u_in x u_out, u_in . u_out)
        cross = u[:-1, 0] * u[1:, 1] - u[:-1, 1] * u[1:, 0]
        dot = np.sum(u[:-1] * u[1:], axis=1)
        phi = np.arctan2(cross, dot)
        phi = np.where(np.abs(phi) < self._COLLINEAR_RAD, 0.0, phi)
        for i, turn in enumerate(phi, start=1):
            if abs(turn) > math.pi - self._REVERSAL_RAD:
                raise PlanningError(f"points[{i}]: the path reverses (180-degree turn)")
        # T = R tan(|phi|/2) at interior vertices, 0 at both ends
        tangent = np.concatenate(([0.0], R * np.tan(0.5 * np.abs(phi)), [0.0]))
        straight = seg_len - tangent[:-1] - tangent[1:]
        tol = 1e-12 * max(1.0, float(seg_len.max()))
        for j, left in enumerate(straight):
            if left < -tol:
                i = j if tangent[j] > 0.0 else j + 1  # name a vertex whose fillet uses segment j
                raise PlanningError(
                    f"corner_radius_m: fillet at points[{i}] does not fit on segment "
                    f"points[{j}]-points[{j + 1}] ({seg_len[j]:.6g} m long, fillets need "
                    f"{tangent[j] + tangent[j + 1]:.6g} m)"
                )
        straight = np.maximum(straight, 0.0)

        # pieces: straight j, fillet at vertex j+1, straight j+1, ...: (s0, x0, y0, h0, kappa)
        pieces: list[tuple[float, float, float, float, float]] = []
        s = 0.0
        heading = math.atan2(u[0, 1], u[0, 0])
        for j in range(n - 1):
            x0, y0 = P[j] + tangent[j] * u[j]  # the straight starts where fillet j ends
            pieces.append((s, x0, y0, heading, 0.0))
            s += straight[j]
            if j < n - 2 and phi[j] != 0.0:
                x0, y0 = P[j + 1] - tangent[j + 1] * u[j]  # fillet starts T before the vertex
                pieces.append((s, x0, y0, heading, math.copysign(1.0 / R, phi[j])))
                s += R * abs(phi[j])  # arc length R |phi|
            if j < n - 2:
                heading += phi[j]  # heading stays continuous (unwrapped)
        table = np.array(pieces, dtype=float)
        for col, name in enumerate(("_s0", "_x0", "_y0", "_h0", "_kappa")):
            arr = np.ascontiguousarray(table[:, col])
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "length_m", float(s))

    def sample(self, s: npt.ArrayLike) -> PathSample:
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length_m)
        i = np.clip(np.searchsorted(self._s0, s, side="right") - 1, 0, len(self._s0) - 1)
        sigma = s - self._s0[i]
        k = self._kappa[i]
        half_turn = 0.5 * k * sigma
        # chord = 2 sin(k sigma/2) / k, written with sinc so that it is sigma when k = 0
        chord = sigma * np.sinc(half_turn / math.pi)
        mid_heading = self._h0[i] + half_turn  # the chord points along the mid-arc heading
        x = self._x0[i] + chord * np.cos(mid_heading)
        y = self._y0[i] + chord * np.sin(mid_heading)
        heading = self._h0[i] + k * sigma  # heading = h0 + kappa sigma
        return np.asarray(x), np.asarray(y), np.asarray(heading), np.asarray(k)


@dataclass(frozen=True)
class SubPath:
    """The part of ``path`` from arc length ``start_m`` to its end, itself by arc length."""

    path: Path
    start_m: float

    def __post_init__(self) -> None:
        s0 = nonnegative("start_m", self.start_m)
        object.__setattr__(self, "start_m", min(s0, self.path.length_m))

    @property
    def length_m(self) -> float:
        return self.path.length_m - self.start_m

    def sample(self, s: npt.ArrayLike) -> PathSample:
        return self.path.sample(np.clip(np.asarray(s, dtype=float), 0.0, self.length_m) + self.start_m)


def arc_length_of(path: Path, x: float, y: float, step_m: float = 0.01) -> float:
    """The arc length of the point of ``path`` nearest to (x, y), to about step_m."""
    n = max(2, int(math.ceil(path.length_m / step_m)) + 1)
    s = np.linspace(0.0, path.length_m, n)
    px, py, _, _ = path.sample(s)
    return float(s[int(np.argmin((px - x) ** 2 + (py - y) ** 2))])
