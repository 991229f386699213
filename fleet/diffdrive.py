"""Differential drive: body velocities <-> wheel speeds, and wheel-travel odometry (pure).

Frames and signs: the body moves along its heading theta (CCW from +x); omega > 0 turns left
(counter-clockwise), which spins the right wheel faster than the left.

    v_right = v + w L / 2,   v_left = v - w L / 2          (L: wheelbase, centre to centre)
    v = (v_left + v_right) / 2,   w = (v_right - v_left) / L

Saturation keeps the curvature. A wheel over its limit makes the whole command too fast for the
base; clipping that wheel alone would change w / v and the robot would leave the path it was asked
to follow. So both wheel speeds are scaled by the same factor s = wheel_max / max(|v_l|, |v_r|)
(0 < s < 1): the body then drives the same arc (curvature k = w / v unchanged), only slower. A
spin in place (v = 0) stays a spin in place; a straight line stays straight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fleet.errors import ConfigError
from fleet.kinematics import step

Pose = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class DiffDrive:
    """The geometry and the wheel speed limit of a differential-drive base.

    Defaults are the iRobot Create 2 (DEVICES.md): wheelbase 235 mm, top wheel speed 0.5 m/s.
    """

    wheelbase_m: float = 0.235
    wheel_max_mps: float = 0.5

    def __post_init__(self) -> None:
        for name in ("wheelbase_m", "wheel_max_mps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"diffdrive.{name}: expected a number, got {value!r}")
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"diffdrive.{name}: expected a finite number > 0, got {value!r}")

    def to_wheels(self, v_mps: float, omega_radps: float) -> tuple[float, float]:
        """(left_mps, right_mps) for a body command, scaled together into +-wheel_max_mps.

        A command that is not a finite number is never a command: it becomes (0, 0), stop.
        """
        if not (math.isfinite(v_mps) and math.isfinite(omega_radps)):
            return 0.0, 0.0
        half = 0.5 * omega_radps * self.wheelbase_m
        right = v_mps + half  # v_r = v + w L/2
        left = v_mps - half  # v_l = v - w L/2
        biggest = max(abs(left), abs(right))
        if biggest > self.wheel_max_mps:
            s = self.wheel_max_mps / biggest  # one factor for both wheels: w / v is kept
            left, right = left * s, right * s
        return left, right

    def from_wheels(self, left_mps: float, right_mps: float) -> tuple[float, float]:
        """(v_mps, omega_radps) of the body for the wheel speeds given."""
        # v = (v_l + v_r) / 2;  w = (v_r - v_l) / L
        return 0.5 * (left_mps + right_mps), (right_mps - left_mps) / self.wheelbase_m

    def odometry_step(self, pose: Pose, d_left_m: float, d_right_m: float) -> Pose:
        """The pose after the wheels travelled (d_left_m, d_right_m), taken as one exact arc.

        Constant wheel speeds over an interval drive a circular arc of length d = (d_l + d_r) / 2
        turning by dth = (d_r - d_l) / L, whatever the interval's length: the exact
        zero-order-hold step with v = d, w = dth over T = 1.
        """
        d = 0.5 * (d_left_m + d_right_m)
        dth = (d_right_m - d_left_m) / self.wheelbase_m
        return step(pose[0], pose[1], pose[2], d, dth, 1.0)
