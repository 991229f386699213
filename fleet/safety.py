"""The agent's safety layer: a pure state machine between the controller and the base.

Every period it takes what the robot knows (its role, the controller's proposal and whether the
QP was solved, the parent pose's age, whether its own pose is good, the nearest other robot,
e-stop and stop latches, latched base faults) and returns the command the base gets, with the
mode and the faults that explain it. The time comes in with the inputs (the receiver's monotonic
clock, or the tick time): nothing here reads a clock or sleeps, so tests step time explicitly.

Rules, in order (the first that applies wins):
1. e-stop latched                          -> zero at once (the base's own stop)
2. a base fault latched (Passive, power cycle) -> zero (the base has stopped its motors)
3. a stop command                          -> controlled stop (stop category 1: decelerate at
                                              stop_decel (default: the accel limit), then zero)
4. no role                                 -> controlled stop, idle
5. own pose not good (fix gate, stale)     -> controlled stop
6. follower with a stale or missing parent pose -> controlled stop
7. QP not solved                           -> hold the last command for qp_hold_periods, then a
                                              controlled stop
8. another robot closer than stop_m        -> controlled stop; closer than slow_m -> the
                                              proposal's speed scaled by slow_factor (reached
                                              within the limits)
9. otherwise                               -> the controller's proposal
A stop for reasons 5-8 lasts only while the reason does; 1-3 latch until a Resume.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from fleet.errors import ConfigError
from fleet.kinematics import InputLimits


@dataclass(frozen=True)
class SafetyConfig:
    period_s: float
    stale_parent_s: float  # a parent pose older than this (receiver's clock) stops a follower
    qp_hold_periods: int = 1  # a failed QP: hold the last command this many periods, then stop
    separation_stop_m: float = 0.0  # centre distance below which the robot stops (0 = off)
    separation_slow_m: float = 0.0  # ... below which it slows (0 = off)
    slow_factor: float = 0.3
    others_stale_s: float = 0.5  # another robot's pose older than this is not counted
    stop_decel_mps2: float | None = None  # a controlled stop's deceleration (None: the accel limit)
    stop_alpha_radps2: float | None = None  # ... and angular one (None: the alpha limit)

    def __post_init__(self) -> None:
        for name in ("period_s", "stale_parent_s", "others_stale_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"safety.{name}: expected a finite number > 0, got {v!r}")
        if self.qp_hold_periods < 0:
            raise ConfigError(f"safety.qp_hold_periods: expected >= 0, got {self.qp_hold_periods}")
        if not (0 <= self.separation_stop_m and 0 <= self.separation_slow_m):
            raise ConfigError("safety.separation_*_m: expected >= 0")
        if self.separation_slow_m and self.separation_slow_m < self.separation_stop_m:
            raise ConfigError(
                f"safety.separation_slow_m: {self.separation_slow_m} < separation_stop_m {self.separation_stop_m}: slow before stopping"
            )
        for name in ("stop_decel_mps2", "stop_alpha_radps2"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ConfigError(f"safety.{name}: expected a finite number > 0, got {v!r}")
        if not (0.0 <= self.slow_factor <= 1.0):
            raise ConfigError(f"safety.slow_factor: expected 0..1, got {self.slow_factor}")


@dataclass(frozen=True)
class SafetyInputs:
    now_s: float
    role: str  # "none", "leader", "follower"
    proposed: tuple[float, float] | None = None  # the controller's (v, w); None if not run
    qp_ok: bool = True
    parent_age_s: float | None = None  # None: no parent pose yet
    pose_ok: bool = True
    nearest_m: float | None = None  # centre distance to the nearest other robot (fresh poses)
    estop: bool = False
    stopped: bool = False  # a Stop command holds
    base_latched: bool = False


@dataclass(frozen=True)
class Verdict:
    v_mps: float
    omega_radps: float
    mode: str  # idle, leader, follower, stopping, stopped, estop
    faults: frozenset[str] = field(default_factory=frozenset)
    controlled: bool = True  # False: the controller's proposal went to the base unchanged


class SafetyLayer:
    def __init__(self, cfg: SafetyConfig, limits: InputLimits) -> None:
        self.cfg = cfg
        self.limits = limits
        self.out = (0.0, 0.0)  # the command given last period
        self._qp_failed_run = 0

    def step(self, inp: SafetyInputs) -> Verdict:
        c = self.cfg
        if inp.estop:
            return self._give(0.0, 0.0, "estop", {"estop"})
        if inp.base_latched:
            return self._give(0.0, 0.0, "stopped", set())
        if inp.stopped:
            return self._ramp(set())
        if inp.role not in ("leader", "follower"):
            return self._ramp(set(), idle=True)
        if not inp.pose_ok:
            return self._ramp({"pose_not_ok"})
        if inp.role == "follower" and (inp.parent_age_s is None or inp.parent_age_s > c.stale_parent_s):
            return self._ramp({"stale_parent"})
        if inp.proposed is None:
            return self._ramp(set())
        if not inp.qp_ok:
            self._qp_failed_run += 1
            if self._qp_failed_run <= c.qp_hold_periods:
                return self._give(*self.out, inp.role, {"qp_failed"})
            return self._ramp({"qp_failed"})
        self._qp_failed_run = 0
        v, w = inp.proposed
        if inp.nearest_m is not None and c.separation_stop_m and inp.nearest_m < c.separation_stop_m:
            return self._ramp({"too_close"})
        if inp.nearest_m is not None and c.separation_slow_m and inp.nearest_m < c.separation_slow_m:
            v, w = self._towards(v * c.slow_factor, w)
            return self._give(v, w, inp.role, {"near"})
        return self._give(v, w, inp.role, set(), controlled=False)

    # ------------------------------------------------------------------ helpers
    def _give(self, v: float, w: float, mode: str, faults: set[str], controlled: bool = True) -> Verdict:
        self.out = (v, w)
        return Verdict(v, w, mode, frozenset(faults), controlled)

    def _towards(self, v_goal: float, w_goal: float, accel: float | None = None, alpha: float | None = None) -> tuple[float, float]:
        """From the last command towards (v_goal, w_goal), within the increment limits."""
        T = self.cfg.period_s
        a = self.limits.accel_mps2 if accel is None else accel
        al = self.limits.alpha_radps2 if alpha is None else alpha
        v0, w0 = self.out
        dv = a * T if math.isfinite(a) else math.inf
        dw = al * T if math.isfinite(al) else math.inf
        return v0 + max(-dv, min(dv, v_goal - v0)), w0 + max(-dw, min(dw, w_goal - w0))

    def _ramp(self, faults: set[str], idle: bool = False) -> Verdict:
        """A controlled stop (stop category 1): decelerate at the stop deceleration (the limits
        unless configured), then hold zero."""
        v, w = self._towards(0.0, 0.0, self.cfg.stop_decel_mps2, self.cfg.stop_alpha_radps2)
        moving = (v, w) != (0.0, 0.0)
        mode = "idle" if idle else "stopping" if moving else "stopped"
        return self._give(v, w, mode, faults)
