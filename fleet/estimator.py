"""Pose estimation: wheel odometry fused with gated GNSS fixes (an extended Kalman filter).

The state is the robot's pose ``(x_m, y_m, theta_rad)`` in the fleet's local east-north plane.
Odometry (wheel travel since the last call) predicts at every control period; a gated fix
(1-10 Hz) corrects the position, a heading (dual antenna, or course over ground while moving)
corrects theta. So the agent has a pose at every period between fixes, and says how good it is.

Pure: no I/O, no clock of its own; the caller passes what the devices measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleet.errors import ConfigError
from fleet.kinematics import step, wrap_angle


@dataclass(frozen=True)
class EstimatorParams:
    """Noise model. Odometry: each wheel's travel error grows as ``wheel_noise_frac`` of its
    travel (slip, quantisation), plus ``heading_walk_rad`` per metre of travel; fixes and
    headings carry their own standard deviations. ``gate_sigma`` rejects a fix whose innovation
    is further than that many standard deviations away (a multipath jump), up to
    ``max_rejected_in_row`` times: then the filter trusts the fix and re-initialises (its own
    estimate is what has gone wrong)."""

    wheelbase_m: float = 0.235
    wheel_noise_frac: float = 0.02
    heading_walk_rad: float = 0.01
    initial_heading_std_rad: float = math.pi
    gate_sigma: float = 5.0
    max_rejected_in_row: int = 5

    def __post_init__(self) -> None:
        for name in ("wheelbase_m", "wheel_noise_frac", "heading_walk_rad", "initial_heading_std_rad", "gate_sigma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"estimator.{name}: expected a finite number > 0, got {v!r}")
        if self.max_rejected_in_row < 1:
            raise ConfigError(f"estimator.max_rejected_in_row: expected >= 1, got {self.max_rejected_in_row}")


class PoseEstimator:
    """EKF on (x, y, theta). ``ready`` once it has a position fix; ``heading_known`` once theta
    comes from a measurement (or from a configured start heading)."""

    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.p = params or EstimatorParams()
        self.x = np.zeros(3)
        self.P = np.diag([1e6, 1e6, self.p.initial_heading_std_rad**2])
        self.ready = False
        self.heading_known = False
        self.fixes_used = 0
        self.fixes_rejected = 0
        self._rejected_in_row = 0

    # ------------------------------------------------------------------ state
    def pose(self) -> tuple[float, float, float]:
        return float(self.x[0]), float(self.x[1]), wrap_angle(float(self.x[2]))

    def position_std_m(self) -> float:
        """The larger standard deviation of the position (the major axis of its ellipse)."""
        return math.sqrt(max(0.0, float(np.linalg.eigvalsh(self.P[:2, :2])[-1])))

    def heading_std_rad(self) -> float:
        return math.sqrt(max(0.0, float(self.P[2, 2])))

    def set_heading(self, theta_rad: float, std_rad: float) -> None:
        """A known start heading (e.g. the staging column faces along the road)."""
        self.x[2] = theta_rad
        self.P[2, :] = 0.0
        self.P[:, 2] = 0.0
        self.P[2, 2] = std_rad**2
        self.heading_known = True

    # ------------------------------------------------------------------ predict
    def predict(self, d_left_m: float, d_right_m: float) -> None:
        """Wheel travel since the last call -> the exact arc; covariance through its Jacobian.

        ds = (dl + dr)/2, dth = (dr - dl)/L; x+ = x + ds cos(th + dth/2), y+ = y + ds sin(...)
        (the chord form of fleet.kinematics.step with v = ds, w = dth, T = 1)."""
        L = self.p.wheelbase_m
        ds, dth = 0.5 * (d_left_m + d_right_m), (d_right_m - d_left_m) / L
        th = float(self.x[2])
        x1, y1, th1 = step(float(self.x[0]), float(self.x[1]), th, ds, dth, 1.0)
        mid = th + 0.5 * dth
        # F = d(x+)/d(x): the chord's direction moves with theta
        F = np.array([[1.0, 0.0, -(y1 - self.x[1])], [0.0, 1.0, x1 - self.x[0]], [0.0, 0.0, 1.0]])
        # wheel noise: var(dl), var(dr) proportional to the travel; mapped through d(x+)/d(dl, dr)
        k = self.p.wheel_noise_frac
        var_l, var_r = (k * abs(d_left_m)) ** 2 + 1e-12, (k * abs(d_right_m)) ** 2 + 1e-12
        c, s = math.cos(mid), math.sin(mid)
        G = np.array([[0.5 * c, 0.5 * c], [0.5 * s, 0.5 * s], [-1.0 / L, 1.0 / L]])
        Q = G @ np.diag([var_l, var_r]) @ G.T
        Q[2, 2] += (self.p.heading_walk_rad**2) * abs(ds)
        self.x = np.array([x1, y1, th1])
        self.P = F @ self.P @ F.T + Q

    # ------------------------------------------------------------------ corrections
    def update_position(self, e_m: float, n_m: float, std_m: float) -> bool:
        """A gated fix. The first one initialises the position. Returns whether it was used."""
        if not (math.isfinite(e_m) and math.isfinite(n_m) and math.isfinite(std_m) and std_m > 0):
            return False
        if not self.ready:
            self.x[0], self.x[1] = e_m, n_m
            self.P[:2, :] = 0.0
            self.P[:, :2] = 0.0
            self.P[0, 0] = self.P[1, 1] = std_m**2
            self.ready = True
            self.fixes_used += 1
            return True
        H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        y = np.array([e_m - self.x[0], n_m - self.x[1]])
        S = H @ self.P @ H.T + np.eye(2) * std_m**2
        d2 = float(y @ np.linalg.solve(S, y))
        if d2 > self.p.gate_sigma**2:
            self.fixes_rejected += 1
            self._rejected_in_row += 1
            if self._rejected_in_row >= self.p.max_rejected_in_row:
                self.ready = False  # consistently elsewhere: our estimate is the one that is wrong
                self._rejected_in_row = 0
                return self.update_position(e_m, n_m, std_m)
            return False
        self._rejected_in_row = 0
        self._correct(H, y, S)
        self.fixes_used += 1
        return True

    def update_heading(self, theta_rad: float, std_rad: float) -> bool:
        """A measured heading (CCW from east). Without a known heading, it sets it."""
        if not (math.isfinite(theta_rad) and math.isfinite(std_rad) and std_rad > 0):
            return False
        if not self.heading_known:
            self.set_heading(theta_rad, std_rad)
            return True
        H = np.array([[0.0, 0.0, 1.0]])
        y = np.array([wrap_angle(theta_rad - float(self.x[2]))])
        S = H @ self.P @ H.T + std_rad**2
        if float(y @ np.linalg.solve(S, y)) > self.p.gate_sigma**2:
            return False
        self._correct(H, y, S)
        return True

    def _correct(self, H: np.ndarray, y: np.ndarray, S: np.ndarray) -> None:
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ y
        I_KH = np.eye(3) - K @ H
        # Joseph form keeps P symmetric and positive under rounding
        R = S - H @ self.P @ H.T
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T
