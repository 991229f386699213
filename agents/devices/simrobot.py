"""The simulated robot behind the device emulators: the ground truth they all report from.

One differential-drive body, stepped by the Create 2 emulator (which owns the wheels) and read by
the GNSS emulator (which reports where it is). Thread-safe: each emulator runs its own thread.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque

from fleet.diffdrive import DiffDrive
from fleet.kinematics import step


class SimRobot:
    """Truth: pose (x_m, y_m, theta_rad) in the local east-north plane, wheel speeds, wheel travel."""

    def __init__(self, pose: tuple[float, float, float] = (0.0, 0.0, 0.0), wheelbase_m: float = 0.235) -> None:
        self._lock = threading.Lock()
        self._pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        self.wheelbase_m = wheelbase_m
        self._diff = DiffDrive(wheelbase_m=wheelbase_m, wheel_max_mps=1e9)  # the body does not clip
        self._wheels = (0.0, 0.0)  # (left_mps, right_mps) now applied
        self._travel = (0.0, 0.0)  # cumulative (left_m, right_m), signed
        self.t_s = 0.0
        #: every change of the wheel speeds: (monotonic s, left_mps, right_mps), bounded
        self.wheel_log: deque[tuple[float, float, float]] = deque(maxlen=200_000)

    def set_wheels(self, left_mps: float, right_mps: float) -> None:
        with self._lock:
            new = (float(left_mps), float(right_mps))
            if new != self._wheels:
                self.wheel_log.append((time.monotonic(), *new))
            self._wheels = new

    def wheels(self) -> tuple[float, float]:
        with self._lock:
            return self._wheels

    def advance(self, dt_s: float) -> None:
        """Exact zero-order-hold step of the unicycle the wheels make (v = (l+r)/2, w = (r-l)/L)."""
        with self._lock:
            vl, vr = self._wheels
            v, w = self._diff.from_wheels(vl, vr)
            self._pose = step(*self._pose, v, w, dt_s)
            self._travel = (self._travel[0] + vl * dt_s, self._travel[1] + vr * dt_s)
            self.t_s += dt_s

    def pose(self) -> tuple[float, float, float]:
        with self._lock:
            return self._pose

    def velocity(self) -> tuple[float, float]:
        """(v_mps, omega_radps) of the body now."""
        with self._lock:
            vl, vr = self._wheels
        return self._diff.from_wheels(vl, vr)

    def travel(self) -> tuple[float, float]:
        with self._lock:
            return self._travel

    def speed_over_ground(self) -> tuple[float, float]:
        """(speed_mps >= 0, course_rad CCW from east): what a receiver's RMC/VTG would see."""
        v, _ = self.velocity()
        th = self.pose()[2]
        return abs(v), th if v >= 0 else math.atan2(-math.sin(th), -math.cos(th))
