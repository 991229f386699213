"""Speed profiles along a path: distance s(t), speed v(t) and acceleration a(t), rest to rest.

Implements the leader's velocity planning of the paper (section 3.2):

- :class:`Trapezoid` -- the trapezoidal profile of eq. 44-51 (accelerate at ``a_max`` to the cruise
  speed ``v1``, cruise, decelerate to rest), generalised to a deceleration that may differ from the
  acceleration, and with the triangular reduction when the distance is too short to reach ``v1``.
- :class:`SCurve` -- the jerk-limited "seven-polynomial S-shaped" profile the paper names but does
  not write out: seven constant-jerk pieces, with the reduced cases (acceleration limit not
  reached, cruise speed not reached, or both) solved in closed form.

Every profile is a frozen dataclass with the shape of :class:`SpeedProfile`. ``sample(t)`` is
vectorised and evaluates the exact piecewise polynomials (no numeric integration). Before ``t = 0``
the robot is at rest at ``s = 0``; from ``t = duration_s`` on it is at rest at ``s = distance_m``.
Inside, phases are half-open intervals ``[t_i, t_(i+1))``.

Pure math: numpy only, no I/O. Invalid parameters raise :class:`fleet.errors.PlanningError` with a
one-line message naming the parameter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from fleet.checks import nonnegative


__all__ = ["SpeedProfile", "Trapezoid", "SCurve"]

FloatArray = npt.NDArray[np.float64]


@runtime_checkable
class SpeedProfile(Protocol):
    """A rest-to-rest motion along a path: s(t) in [0, distance_m] over [0, duration_s]."""

    @property
    def distance_m(self) -> float:
        """Total distance travelled (m)."""
        ...

    @property
    def duration_s(self) -> float:
        """Time from leaving rest to arriving at rest (s)."""
        ...

    def sample(self, t: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(s, v, a) at times ``t`` (s); arrays of the shape of ``t``."""
        ...


def _at_rest_outside(
    t: FloatArray, duration_s: float, distance_m: float, s: FloatArray, v: FloatArray, a: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Overwrite samples before 0 (rest at 0) and from ``duration_s`` on (rest at the end)."""
    before = t < 0.0
    after = t >= duration_s
    s = np.where(before, 0.0, np.where(after, distance_m, s))
    v = np.where(before | after, 0.0, v)
    a = np.where(before | after, 0.0, a)
    return s, v, a


@dataclass(frozen=True)
class Trapezoid:
    """Trapezoidal speed profile from rest to rest (eq. 44-51).

    Accelerate at ``accel_mps2`` to ``cruise_mps`` (the paper's ``v1``), cruise, decelerate at
    ``decel_mps2`` (default: ``accel_mps2``, the paper's symmetric case) to rest after
    ``distance_m``. When ``distance_m < v1^2/(2a) + v1^2/(2d)`` cruise is never reached: the
    profile is triangular, ``peak_mps < cruise_mps`` and ``t2 == t1``.

    Derived (read-only): ``t1, t2, t3`` end of acceleration, of cruise, of motion (s);
    ``s1, s2, s3`` lengths of the three phases (m); ``peak_mps``; ``triangular``.
    """

    distance_m: float
    cruise_mps: float
    accel_mps2: float
    decel_mps2: float | None = None

    t1: float = field(init=False, repr=False, compare=False)
    t2: float = field(init=False, repr=False, compare=False)
    t3: float = field(init=False, repr=False, compare=False)
    s1: float = field(init=False, repr=False, compare=False)
    s2: float = field(init=False, repr=False, compare=False)
    s3: float = field(init=False, repr=False, compare=False)
    peak_mps: float = field(init=False, repr=False, compare=False)
    triangular: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        S = nonnegative("distance_m", self.distance_m, strict=False)
        v1 = nonnegative("cruise_mps", self.cruise_mps, strict=True)
        a = nonnegative("accel_mps2", self.accel_mps2, strict=True)
        d = a if self.decel_mps2 is None else nonnegative("decel_mps2", self.decel_mps2, strict=True)

        # Triangular when S < v1^2/(2a) + v1^2/(2d): the peak reachable on S,
        # S = vp^2/(2a) + vp^2/(2d)  =>  vp = sqrt(2 S a d / (a + d)), is below v1.
        # (Compared as speeds, so that rounding can never put the peak above v1.)
        vp = math.sqrt(2.0 * S * a * d / (a + d))
        triangular = vp < v1
        vp = min(vp, v1)
        t1 = vp / a  # eq. 46: t1 = v1 / a_max
        s1 = 0.5 * a * t1 * t1  # eq. 48: S1 = 0.5 a_max t1^2
        s3 = vp * vp / (2.0 * d)  # eq. 50: S3 = v1^2 / (2 a_max)
        s2 = 0.0 if triangular else max(S - s1 - s3, 0.0)  # eq. 51: S = S1 + S2 + S3
        t2 = t1 + (s2 / vp if s2 > 0.0 else 0.0)  # eq. 49: S2 = v1 (t2 - t1)
        t3 = t2 + vp / d  # eq. 47: t3 = v2 / a_max + t2 (eq. 45, t1 = t3 - t2, when d = a)

        for name, value in (
            ("distance_m", S),
            ("cruise_mps", v1),
            ("accel_mps2", a),
            ("decel_mps2", d),
            ("t1", t1),
            ("t2", t2),
            ("t3", t3),
            ("s1", s1),
            ("s2", s2),
            ("s3", s3),
            ("peak_mps", vp),
            ("triangular", triangular),
        ):
            object.__setattr__(self, name, value)

    @property
    def duration_s(self) -> float:
        """Total time, ``t3`` (s)."""
        return self.t3

    def sample(self, t: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(s, v, a) at times ``t`` (eq. 44 and its integral)."""
        t = np.asarray(t, dtype=float)
        a, d = self.accel_mps2, float(self.decel_mps2)  # type: ignore[arg-type]
        vp, t1, t2, t3 = self.peak_mps, self.t1, self.t2, self.t3
        accel = t < t1
        cruise = (t >= t1) & (t < t2)
        tau = t3 - t  # time left, for the deceleration phase written from the end
        s = np.select(
            [accel, cruise],
            [
                0.5 * a * t * t,  # s = a t^2 / 2
                self.s1 + vp * (t - t1),  # s = S1 + v1 (t - t1)
            ],
            self.distance_m - 0.5 * d * tau * tau,  # s = S - d (t3 - t)^2 / 2
        )
        v = np.select([accel, cruise], [a * t, np.full_like(t, vp)], d * tau)  # eq. 44
        acc = np.select([accel, cruise], [np.full_like(t, a), np.zeros_like(t)], -d)
        return _at_rest_outside(t, t3, self.distance_m, s, v, acc)


@dataclass(frozen=True)
class SCurve:
    """Jerk-limited (seven constant-jerk pieces) speed profile from rest to rest.

    Pieces, with jerk ``+J, 0, -J, 0, -J, 0, +J`` and durations
    ``Tj, Ta, Tj, Tv, Tj, Ta, Tj``: jerk up to the peak acceleration, hold it, jerk down to the peak
    speed, cruise, and the mirror image to rest. Reduced cases, all in closed form:

    - acceleration limit not reached (``v J < A^2``): ``Ta = 0``, peak acceleration ``sqrt(v J)``;
    - cruise not reached (short distance): ``Tv = 0``, peak speed ``v_p < cruise_mps`` solving
      ``v_p * T_acc(v_p) = S`` (distance of a rest-to-``v_p``-to-rest move);
    - both.

    Derived (read-only): ``t_jerk_s`` (Tj), ``t_accel_s`` (Ta), ``t_cruise_s`` (Tv), ``peak_mps``,
    ``peak_accel_mps2``, ``accel_limited`` (peak acceleration == ``accel_mps2``),
    ``cruise_reached`` (peak speed == ``cruise_mps``).
    """

    distance_m: float
    cruise_mps: float
    accel_mps2: float
    jerk_mps3: float

    t_jerk_s: float = field(init=False, repr=False, compare=False)
    t_accel_s: float = field(init=False, repr=False, compare=False)
    t_cruise_s: float = field(init=False, repr=False, compare=False)
    peak_mps: float = field(init=False, repr=False, compare=False)
    peak_accel_mps2: float = field(init=False, repr=False, compare=False)
    accel_limited: bool = field(init=False, repr=False, compare=False)
    cruise_reached: bool = field(init=False, repr=False, compare=False)
    _knots: tuple[float, float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        S = nonnegative("distance_m", self.distance_m, strict=False)
        V = nonnegative("cruise_mps", self.cruise_mps, strict=True)
        A = nonnegative("accel_mps2", self.accel_mps2, strict=True)
        J = nonnegative("jerk_mps3", self.jerk_mps3, strict=True)
        v_knee = A * A / J  # smallest speed change that reaches the acceleration limit

        def accel_time(v: float) -> float:
            """Time to go from rest to v (jerk up, [hold], jerk down)."""
            return v / A + A / J if v >= v_knee else 2.0 * math.sqrt(v / J)

        # From rest to v and back to rest covers v * accel_time(v): the speed curve of each half
        # is point-symmetric about its midpoint, so its mean speed is v / 2.
        if S >= V * accel_time(V):
            vp, cruise_reached = V, True
        elif S * S * J >= 4.0 * v_knee**3:
            # v^2/A + v A/J = S  =>  v = (-A^2/J + sqrt(A^4/J^2 + 4 S A)) / 2
            vp = 0.5 * (-v_knee + math.sqrt(v_knee * v_knee + 4.0 * S * A))
            cruise_reached = False
        else:
            # 2 v^(3/2) / sqrt(J) = S  =>  v = (S sqrt(J) / 2)^(2/3)
            vp = (0.5 * S * math.sqrt(J)) ** (2.0 / 3.0)
            cruise_reached = False

        vp = min(vp, V)  # (only rounding could put it above)
        accel_limited = vp >= v_knee
        if accel_limited:
            tj, ta, ap = A / J, max(vp / A - A / J, 0.0), A  # Tj = A/J, Ta = v/A - A/J
        else:
            tj = math.sqrt(vp / J)  # v = J Tj^2
            ta, ap = 0.0, min(J * tj, A)
        t_acc = 2.0 * tj + ta
        tv = (S - vp * t_acc) / vp if cruise_reached else 0.0
        for name, value in (
            ("distance_m", S),
            ("cruise_mps", V),
            ("accel_mps2", A),
            ("jerk_mps3", J),
            ("t_jerk_s", tj),
            ("t_accel_s", ta),
            ("t_cruise_s", max(tv, 0.0)),
            ("peak_mps", vp),
            ("peak_accel_mps2", ap),
            ("accel_limited", accel_limited),
            ("cruise_reached", cruise_reached),
            ("_knots", (tj, tj + ta, t_acc, 0.5 * vp * t_acc)),
        ):
            object.__setattr__(self, name, value)

    @property
    def duration_s(self) -> float:
        """Total time ``4 Tj + 2 Ta + Tv`` (s)."""
        return 2.0 * (2.0 * self.t_jerk_s + self.t_accel_s) + self.t_cruise_s

    def _first_half(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(s, v, a) for 0 <= t <= duration/2: the three jerk pieces from rest, then cruise."""
        J, ap, vp = self.jerk_mps3, self.peak_accel_mps2, self.peak_mps
        k1, k2, k3, s_acc = self._knots  # ends of jerk-up, hold, jerk-down; distance to reach vp
        # state at k1 (end of jerk-up): a = J k1, v = J k1^2/2, s = J k1^3/6
        v1, s1 = 0.5 * J * k1 * k1, J * k1**3 / 6.0
        u = t - k1  # time into the hold piece
        # state at k2 (end of hold): v = v1 + ap (k2 - k1), s = s1 + v1 h + ap h^2/2
        h = k2 - k1
        v2, s2 = v1 + ap * h, s1 + v1 * h + 0.5 * ap * h * h
        w = t - k2  # time into the jerk-down piece
        r = k3 - t  # time left in the jerk-down piece (it ends at rest acceleration, speed vp)
        pieces = [t < k1, t < k2, t < k3]
        s = np.select(
            pieces,
            [
                J * t**3 / 6.0,  # s = J t^3 / 6
                s1 + v1 * u + 0.5 * ap * u * u,  # s = s1 + v1 u + ap u^2/2
                s2 + v2 * w + 0.5 * ap * w * w - J * w**3 / 6.0,  # + a2 w^2/2 - J w^3/6
            ],
            s_acc + vp * (t - k3),  # cruise: s = s_acc + vp (t - k3)
        )
        v = np.select(
            pieces,
            [0.5 * J * t * t, v1 + ap * u, vp - 0.5 * J * r * r],  # v = vp - J (k3 - t)^2 / 2
            vp,
        )
        a = np.select(pieces, [J * t, np.full_like(t, ap), J * r], 0.0)  # a = J (k3 - t)
        return s, v, a

    def sample(self, t: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(s, v, a) at times ``t``; the second half is the mirror image of the first.

        The profile is symmetric: s(t) = S - s(T - t), v(t) = v(T - t), a(t) = -a(T - t), which
        makes s(T) == S and v >= 0 exact.
        """
        t = np.asarray(t, dtype=float)
        T = self.duration_s
        first = t <= 0.5 * T
        s_f, v_f, a_f = self._first_half(np.where(first, t, T - t))
        s = np.where(first, s_f, self.distance_m - s_f)
        a = np.where(first, a_f, -a_f)
        return _at_rest_outside(t, T, self.distance_m, s, v_f, a)
