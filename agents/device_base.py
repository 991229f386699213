"""A real robot behind the agent's Base interface: the Create 2 driver for the wheels, the GNSS
driver for fixes, and the pose estimator (fleet/estimator.py) that fuses them.

Each period the agent calls ``sense(now_s)`` first: the wheel travel since the last period
predicts, a new gated fix (and heading) corrects. ``pose_ok(now_s)`` says whether the pose is
good enough to move on (the fix gate passes and the base is healthy); the agent stops when it
is not, and refuses a placement that would start without it.
"""

from __future__ import annotations

import math
from typing import Any

from agents.devices.create2 import Create2Driver
from agents.devices.gnss import GnssDriver
from fleet.diffdrive import DiffDrive
from fleet.estimator import EstimatorParams, PoseEstimator
from fleet.kinematics import InputLimits


class DeviceBase:
    def __init__(
        self,
        driver: Create2Driver,
        gnss: GnssDriver | None,
        limits: InputLimits,
        diff: DiffDrive,
        start_pose: tuple[float, float, float],
        heading_std_rad: float = math.radians(10.0),
        heading_from_start: bool = False,
        params: EstimatorParams | None = None,
    ) -> None:
        self.driver = driver
        self.gnss = gnss
        self.limits = limits
        self.diff = diff
        self.est = PoseEstimator(params or EstimatorParams(wheelbase_m=diff.wheelbase_m))
        self._odo: tuple[float, float] | None = None
        self._gnss_seq = -1
        self._gate_ok = False
        self._quality = "none"
        self._applied = (0.0, 0.0)
        # the OI rebooted under us (a brownout, a power cycle): latched until an operator's
        # Resume re-arms the base; the agent never resumes a placement on its own after it
        self._power_cycles_seen = 0
        self._power_cycled = False
        if gnss is None:
            # odometry alone: the configured start pose is the truth we start from
            self.est.update_position(start_pose[0], start_pose[1], 0.01)
            self.est.set_heading(start_pose[2], heading_std_rad)
            self._quality = "dead_reckoning"
        else:
            # the staging column's heading seeds theta until a measured heading arrives
            self.est.set_heading(start_pose[2], heading_std_rad)
            # with a dual-antenna heading, wait for it; with heading from motion, the staging
            # pose's heading is what we start from (corrected once the robot moves)
            self.est.heading_known = heading_from_start

    # ------------------------------------------------------------------ the period
    def sense(self, now_s: float) -> None:
        if self.driver.silent_resyncs > self._power_cycles_seen:  # the OI rebooted since last period
            self._power_cycles_seen = self.driver.silent_resyncs
            self._power_cycled = True
        odo = self.driver.odometry()
        if odo is not None:
            _, left, right = odo
            if self._odo is not None:
                self.est.predict(left - self._odo[0], right - self._odo[1])
            self._odo = (left, right)
        speeds = self.driver.wheel_speeds()
        self._applied = (0.0, 0.0) if speeds is None else self.diff.from_wheels(*speeds)
        if self.gnss is None:
            return
        gate = self.gnss.gate(now_s)
        self._gate_ok = bool(gate.ok)
        self._quality = gate.quality if gate.ok else "dead_reckoning" if self.est.ready else "none"
        s = self.gnss.latest()
        if s is None or s.seq == self._gnss_seq or not gate.ok:
            return
        self._gnss_seq = s.seq
        self.est.update_position(s.east_m, s.north_m, max(s.std_m, 1e-3))
        if s.heading_rad is not None:
            self.est.update_heading(s.heading_rad, max(s.heading_std_rad, 1e-3))

    def pose(self) -> tuple[float, float, float]:
        return self.est.pose()

    def applied(self) -> tuple[float, float]:
        return self._applied

    def quality(self) -> str:
        return self._quality

    def pose_ok(self, now_s: float) -> bool:
        del now_s
        if self.gnss is None:
            return self.est.ready and not self.faults()
        return self._gate_ok and self.est.ready and self.est.heading_known and not self.faults()

    def faults(self) -> set[str]:
        out = set(self.driver.faults) | ({"power_cycle"} if self._power_cycled else set())
        if self.gnss is not None:
            out |= {f"gnss_{f}" for f in self.gnss.faults}
        return out

    def rearm(self) -> None:
        self._power_cycled = False
        self.driver.rearm()

    def pose_std_m(self) -> float | None:
        return self.est.position_std_m() if self.est.ready else None

    def info(self) -> dict[str, Any]:
        return {"fixes_used": self.est.fixes_used, "fixes_rejected": self.est.fixes_rejected}

    def command(self, v_mps: float, omega_radps: float) -> None:
        v, w = self.limits.clip(v_mps, omega_radps)
        self.driver.drive(v, w)

    def advance(self, dt_s: float) -> None:
        """A real base moves on its own time."""

    def close(self) -> None:
        try:
            self.driver.close()
        finally:
            if self.gnss is not None:
                self.gnss.close()
