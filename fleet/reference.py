"""The leader's sampled reference trajectory: a path driven by a speed profile.

Combines the path of eq. 42/43 (or any :class:`fleet.paths.Path`) with the speed profile of
eq. 44-51 (or any :class:`fleet.speed.SpeedProfile`) into the reference states and inputs that the
leader's LTV-MPC tracks, sampled every control period T:

    t_k = k T,  s_k = s(t_k - start_s),  (x_r, y_r, theta_r, kappa)_k = path(s_k),
    v_r,k = v(t_k - start_s),  w_r,k = v_r,k kappa_k.

Beyond the last sample the reference holds the final pose with v_r = w_r = 0, which is what the
MPC's prediction window sees near the end of a plan.

Pure math: numpy only, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fleet.checks import finite, nonnegative
from fleet.errors import PlanningError
from fleet.paths import Path
from fleet.speed import SpeedProfile

__all__ = ["ReferenceTrajectory"]

FloatArray = npt.NDArray[np.float64]
Pose = tuple[float, float, float]
State = tuple[float, float, float, float, float]


_ARRAYS = ("t", "s", "x", "y", "theta", "v", "omega", "kappa")


@dataclass(frozen=True, eq=False)
class ReferenceTrajectory:
    """Reference samples k = 0 .. n-1 at t_k = k period_s (world frame; SI units).

    ``t`` (s), ``s`` arc length (m), ``x, y`` (m), ``theta`` heading (rad), ``v`` (m/s),
    ``omega`` (rad/s), ``kappa`` path curvature (1/m); all read-only, all of length n >= 1.
    Compared by identity (the fields are arrays).
    """

    period_s: float
    t: FloatArray
    s: FloatArray
    x: FloatArray
    y: FloatArray
    theta: FloatArray
    v: FloatArray
    omega: FloatArray
    kappa: FloatArray
    _table: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "period_s", nonnegative("period_s", self.period_s, strict=True))
        n = None
        for name in _ARRAYS:
            arr = np.array(getattr(self, name), dtype=float)  # a copy, so freezing it is safe
            if arr.ndim != 1:
                raise PlanningError(f"{name}: expected a 1-D array, got shape {arr.shape}")
            if n is None:
                n = arr.shape[0]
                if n < 1:
                    raise PlanningError(f"{name}: expected at least 1 sample, got 0")
            elif arr.shape[0] != n:
                raise PlanningError(f"{name}: expected {n} samples (as t), got {arr.shape[0]}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        # rows 0..n-1: (x, y, theta, v, omega); row n: final pose at rest (v = w = 0)
        table = np.empty((len(self.t) + 1, 5))
        table[:-1] = np.column_stack((self.x, self.y, self.theta, self.v, self.omega))
        table[-1] = (self.x[-1], self.y[-1], self.theta[-1], 0.0, 0.0)
        table.setflags(write=False)
        object.__setattr__(self, "_table", table)

    @classmethod
    def plan(
        cls,
        path: Path,
        profile: SpeedProfile,
        period_s: float,
        start_s: float = 0.0,
        *,
        length_tolerance_m: float = 1e-6,
    ) -> ReferenceTrajectory:
        """Sample ``profile`` along ``path`` every ``period_s``, starting to move at ``start_s``.

        Samples k = 0 .. K with K = ceil((start_s + duration) / period_s), so the last sample is
        at or after the arrival (at rest on the path end). Before ``start_s`` the robot waits at
        the path start with v = 0. ``path.length_m`` and ``profile.distance_m`` must agree to
        ``length_tolerance_m``.
        """
        period = nonnegative("period_s", period_s, strict=True)
        delay = nonnegative("start_s", start_s, strict=False)
        tol = nonnegative("length_tolerance_m", length_tolerance_m, strict=False)
        if not abs(path.length_m - profile.distance_m) <= tol:
            raise PlanningError(
                f"profile.distance_m: expected path.length_m = {path.length_m:.9g} "
                f"(within {tol:g} m), got {profile.distance_m:.9g}"
            )
        end_s = delay + profile.duration_s
        last = math.ceil(end_s / period)
        if last * period < end_s:  # ceil of a rounded quotient can fall one ulp short
            last += 1
        t = np.arange(last + 1) * period  # t_k = k T
        s, v, _ = profile.sample(t - delay)  # zero before start_s: waiting at the path start
        x, y, theta, kappa = path.sample(s)
        omega = v * kappa  # w_r = v_r kappa
        return cls(period, t, s, x, y, theta, v, omega, kappa)

    @classmethod
    def hold(cls, pose: Sequence[float], period_s: float, n: int = 1) -> ReferenceTrajectory:
        """``n`` samples standing still at ``pose`` = (x, y, theta) (a leader with no plan)."""
        if len(pose) != 3:
            raise PlanningError(f"pose: expected (x, y, theta), got {len(pose)} values")
        x, y, theta = (finite(f"pose[{i}]", p) for i, p in enumerate(pose))
        period = nonnegative("period_s", period_s, strict=True)
        if int(n) != n or n < 1:
            raise PlanningError(f"n: expected an integer >= 1, got {n}")
        zeros = np.zeros(int(n))
        return cls(
            period, np.arange(int(n)) * period, zeros, zeros + x, zeros + y, zeros + theta,
            zeros, zeros, zeros,
        )

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration_s(self) -> float:
        """Time of the last sample, t_(n-1) (s)."""
        return float(self.t[-1])

    @property
    def final_pose(self) -> Pose:
        """(x, y, theta) of the last sample."""
        return (float(self.x[-1]), float(self.y[-1]), float(self.theta[-1]))

    def at(self, k: int) -> State:
        """(x, y, theta, v, omega) at step k (k < 0: sample 0; k >= n: final pose at rest)."""
        x, y, theta, v, omega = self._table[min(max(int(k), 0), len(self.t))].tolist()
        return (x, y, theta, v, omega)

    def window(self, k: int, n: int) -> FloatArray:
        """Rows (x, y, theta, v, omega) for steps k .. k+n-1, clamped like :meth:`at`; (n, 5)."""
        if n < 0:
            raise PlanningError(f"n: expected >= 0, got {n}")
        if 0 <= k and k + n <= len(self.t):  # inside the plan: a (read-only) view, no copy
            return self._table[k : k + n]
        return np.take(self._table, np.clip(np.arange(k, k + n), 0, len(self.t)), axis=0)
