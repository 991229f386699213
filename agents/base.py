"""Robot bases behind one small interface (STYLE.md 3): the agent runs unchanged on any of them.

A base takes a (v, w) command, reports the pose it believes it is at and the (v, w) it applied over
the last period. The simulated base integrates the exact unicycle step; serial bases (iRobot
Create 2 with GNSS) come later behind the same Protocol.
"""

from __future__ import annotations

from typing import Protocol

from fleet.kinematics import InputLimits, step


class Base(Protocol):
    def sense(self, now_s: float) -> None:
        """Read the devices for this period (odometry, fixes) before pose() is asked."""
        ...

    def quality(self) -> str:
        """Where the pose comes from (protocols.messages.Quality)."""
        ...

    def pose_ok(self, now_s: float) -> bool:
        """Is the pose good enough to move on (fix gate passed, base healthy)?"""
        ...

    def faults(self) -> set[str]:
        """What the devices report wrong now (a port lost, the base fell to Passive, ...)."""
        ...

    def rearm(self) -> None:
        """After an operator's Resume of a latched base fault: make the base drivable again."""
        ...

    def pose_std_m(self) -> float | None:
        """The own position's standard deviation, None where exact."""
        ...

    def pose(self) -> tuple[float, float, float]:
        """(x_m, y_m, theta_rad) in the fleet's local east-north plane."""
        ...

    def applied(self) -> tuple[float, float]:
        """(v_mps, omega_radps) applied over the last period."""
        ...

    def command(self, v_mps: float, omega_radps: float) -> None:
        """The command for the next period (saturated into the base's limits)."""
        ...

    def advance(self, dt_s: float) -> None:
        """Let dt_s of time pass (a simulated base moves; a real one has nothing to do)."""
        ...

    def close(self) -> None: ...


class SimBase:
    """A perfect simulated base: exact zero-order-hold unicycle, commands saturated to the box."""

    def __init__(self, pose: tuple[float, float, float], limits: InputLimits) -> None:
        self._pose = (float(pose[0]), float(pose[1]), float(pose[2]))
        self._limits = limits
        self._cmd = (0.0, 0.0)
        self._applied = (0.0, 0.0)

    def sense(self, now_s: float) -> None:
        """Nothing to read: the simulated base knows its pose exactly."""

    def quality(self) -> str:
        return "sim"

    def pose_ok(self, now_s: float) -> bool:
        return True

    def faults(self) -> set[str]:
        return set()

    def rearm(self) -> None:
        """Nothing to re-arm."""

    def pose_std_m(self) -> float | None:
        return None

    def pose(self) -> tuple[float, float, float]:
        return self._pose

    def applied(self) -> tuple[float, float]:
        return self._applied

    def command(self, v_mps: float, omega_radps: float) -> None:
        self._cmd = self._limits.clip(v_mps, omega_radps)

    def advance(self, dt_s: float) -> None:
        v, w = self._cmd
        self._pose = step(*self._pose, v, w, dt_s)
        self._applied = (v, w)

    def close(self) -> None:
        self._cmd = (0.0, 0.0)
