"""What one robot agent decides each period, without any I/O (the Zenoh wiring is agents/agent.py).

Inputs arrive from subscriber callbacks, which only store them (the newest parent pose with its
arrival time on the receiver's monotonic clock; commands and e-stops in a queue). The control
loop calls `step(now_s)` once per period: it applies queued commands, checks the parent pose's
age, runs the leader MPC on the plan or the follower MPC on the slot, and returns the command for
the base. Nothing here solves inside a callback, sleeps or reads a clock of its own.

Modes: idle (no role: hold still), leader, follower, stopping (a controlled stop within the
limits: stale parent, Stop command, or no role), stopped, estop (latched: zero until Resume).
"""

from __future__ import annotations

import threading
from collections import Counter, deque
from dataclasses import dataclass, field

from fleet.controllers import Command as CtlCommand
from fleet.controllers import ControllerParams, FollowerController, LeaderController
from fleet.formation import Slot, formation_error, formation_state
from fleet.kinematics import InputLimits, wrap_angle
from fleet.planning import reference_from_plan
from fleet.reference import ReferenceTrajectory
from fleet.safety import SafetyConfig, SafetyInputs, SafetyLayer
from protocols import messages as m

#: base faults that latch a stop until a Resume: the Create 2 fell back to Passive (a wheel drop,
#: a cliff, the charger), so its motors are off and it ignores drive commands
LATCHING = frozenset({"passive", "wheel_drop", "power_cycle"})


@dataclass(frozen=True)
class AgentConfig:
    robot_id: str
    leader_params: ControllerParams
    follower_params: ControllerParams
    stale_after_s: float = 0.15  # 3 periods at 20 Hz: older parent poses stop the follower
    safety: SafetyConfig | None = None  # None: defaults (separation guard off)

    @property
    def period_s(self) -> float:
        return self.leader_params.period_s

    @property
    def limits(self) -> InputLimits:
        return self.leader_params.limits


@dataclass
class _Parent:
    pose: m.Pose | None = None
    arrival_s: float = float("-inf")


@dataclass
class StepReport:
    """What the last step did, for the status message and the tests."""

    mode: str
    v_mps: float
    omega_radps: float
    error: tuple[float, float, float] | None = None
    parent_age_s: float | None = None
    ctl: CtlCommand | None = field(default=None, repr=False)


class AgentCore:
    def __init__(self, cfg: AgentConfig) -> None:
        self.cfg = cfg
        self._inbox: deque[m.Command | m.EStop] = deque()
        self._lock = threading.Lock()
        self._parent = _Parent()
        self.role = "none"
        self.parent_id: str | None = None
        self.slot: Slot | None = None
        self.plan_id: int | None = None
        self._ref: ReferenceTrajectory | None = None
        self._k = 0  # control steps since the plan began
        self._leader: LeaderController | None = None
        self._follower: FollowerController | None = None
        self.stopped_by_command = False
        self.estop = False
        self.commands_received: Counter[str] = Counter()
        self.faults: set[str] = set()
        self.commands_refused: Counter[str] = Counter()
        self.pose_ok = True  # the base's pose is good enough to move on (fix gate, healthy base)
        self.base_fault: str | None = None  # a base fault latched until a Resume (e.g. Passive)
        self.last = StepReport("idle", 0.0, 0.0)
        self.safety = SafetyLayer(cfg.safety or SafetyConfig(cfg.period_s, cfg.stale_after_s), cfg.limits)
        self.transient: frozenset[str] = frozenset()

    # ------------------------------------------------------------------ inputs (any thread)
    def on_parent_pose(self, pose: m.Pose, arrival_s: float) -> bool:
        """Keep the newest pose of the current parent (called from the subscriber callback).
        Returns whether it was kept (a replayed or reordered pose is not)."""
        if pose.robot_id != self.parent_id:
            return False
        with self._lock:
            cur, cur_arrival = self._parent.pose, self._parent.arrival_s
            # newer by tick in lock-step (both ticks >= 0), by sequence in real time; or the one
            # we hold has gone stale, e.g. because the parent restarted and counts from 1 again
            if cur is not None and pose.tick >= 0 and cur.tick >= 0:
                newer = pose.tick > cur.tick or (pose.tick == cur.tick and pose.seq > cur.seq)
            else:
                newer = cur is None or pose.seq > cur.seq
            if newer or arrival_s - cur_arrival > self.cfg.stale_after_s:
                self._parent = _Parent(pose, arrival_s)
                return True
            return False

    def on_parent_lost(self, robot_id: str) -> None:
        """The parent's liveliness token went away (its process died): forget its pose, so
        the next period stops (a stale parent) instead of waiting for the pose to age."""
        if robot_id != self.parent_id:
            return
        with self._lock:
            self._parent = _Parent()

    def parent_pose(self) -> tuple[m.Pose | None, float]:
        with self._lock:
            return self._parent.pose, self._parent.arrival_s

    def on_command(self, cmd: m.Command | m.EStop) -> None:
        """Queue a command for the next step; counted on arrival (what this robot received)."""
        self.commands_received[type(cmd).__name__] += 1
        self._inbox.append(cmd)

    # ------------------------------------------------------------------ the period
    def step(
        self,
        now_s: float,
        pose: tuple[float, float, float],
        applied: tuple[float, float],
        pose_ok: bool = True,
        base_faults: frozenset[str] | set[str] = frozenset(),
        nearest_m: float | None = None,
    ) -> StepReport:
        """One control period at time now_s (the receiver's monotonic clock, or the tick time).

        The controller proposes; the safety layer (fleet/safety.py) decides what the base gets.
        pose_ok: the own pose is good enough to move on (a robot on GNSS: the fix gate passes);
        a placement that has not started is refused without it. base_faults in LATCHING (the
        base fell back to Passive, or was power-cycled) latch a stop until Resume. nearest_m:
        the centre distance to the nearest other robot (from their fresh poses), None if unknown."""
        self.pose_ok = pose_ok
        latched = base_faults & LATCHING
        if latched and self.base_fault is None:
            self.base_fault = sorted(latched)[0]
            self.faults.add(f"base_{self.base_fault}")
        self.apply_pending()
        ctl: CtlCommand | None = None
        err: tuple[float, float, float] | None = None
        age: float | None = None
        ppose, arrival = self.parent_pose()
        if self.role == "follower" and ppose is not None:
            age = max(0.0, now_s - arrival)  # the pose may have arrived after now_s was read
        runs = (
            not self.estop and self.base_fault is None and not self.stopped_by_command and pose_ok
            and (self.role == "leader" or (age is not None and age <= self.cfg.stale_after_s))
        )
        if runs and self.role == "leader" and self._ref is not None and self._leader is not None:
            window = self._ref.window(self._k, self._leader.params.horizon + 1)
            ctl = self._leader.step(pose, window, applied)
            self._k += 1  # the reference advances only while the leader is under control
            xr, yr, thr, _, _ = self._ref.at(self._k - 1)
            err = (pose[0] - xr, pose[1] - yr, wrap_angle(pose[2] - thr))
        elif runs and self.role == "follower" and self._follower is not None and self.slot is not None and ppose is not None:
            par = (ppose.x_m, ppose.y_m, ppose.theta_rad)
            ctl = self._follower.step(pose, par, (ppose.v_mps, ppose.omega_radps), applied)
            err = formation_error(formation_state(par, pose), self.slot)
        verdict = self.safety.step(SafetyInputs(
            now_s=now_s,
            role=self.role if self.role in ("leader", "follower") and (self._leader or self._follower) else "none",
            proposed=None if ctl is None else (ctl.v_mps, ctl.omega_radps),
            qp_ok=True if ctl is None else bool(ctl.result.ok),
            parent_age_s=age,
            pose_ok=pose_ok,
            nearest_m=nearest_m,
            estop=self.estop,
            stopped=self.stopped_by_command,
            base_latched=self.base_fault is not None,
        ))
        self.transient = verdict.faults
        self.last = StepReport(verdict.mode, verdict.v_mps, verdict.omega_radps, err, age, ctl)
        return self.last

    def all_faults(self) -> set[str]:
        """Latched and bookkeeping faults, and the ones that explain this period's command."""
        return self.faults | self.transient

    # ------------------------------------------------------------------ commands
    def apply_pending(self) -> None:
        """Apply queued commands (on the loop thread: at a step, or between lock-step ticks)."""
        while self._inbox:
            self._apply(self._inbox.popleft())

    def _apply(self, cmd: m.Command | m.EStop) -> None:
        match cmd:
            case m.EStop(engaged=engaged):
                self.estop = self.estop or engaged  # latching: only Resume releases it
            case m.Resume():
                self.estop = False
                self.stopped_by_command = False
                self.faults.discard("estop")
                if self.base_fault is not None:
                    self.faults.discard(f"base_{self.base_fault}")
                    self.base_fault = None
            case m.Stop():
                self.stopped_by_command = True
            case m.Release():
                self._set_role("none")
            case m.AssignLeader() | m.AssignFollower() if not self.pose_ok:
                # never start a placement without a good own pose (a fix through the gate)
                self.commands_refused[type(cmd).__name__] += 1
                self.faults.add("refused_no_fix")
            case m.AssignLeader(plan=plan) | m.ReplacePlan(plan=plan):
                self.faults.discard("refused_no_fix")
                if self.role != "leader" or self._leader is None:
                    self._set_role("leader")
                    self._leader = LeaderController(self.cfg.leader_params)
                self._ref = reference_from_plan(plan, self.cfg.period_s)
                self.plan_id = plan.plan_id
                self._k = 0
            case m.AssignFollower(parent_id=parent, slot=s):
                self.faults.discard("refused_no_fix")
                slot = Slot(s.rho_m, s.psi_rad, s.beta_rad)
                if self.role == "follower" and self._follower is not None and self.parent_id == parent:
                    self._follower.set_slot(slot)
                else:
                    self._set_role("follower")
                    self._follower = FollowerController(self.cfg.follower_params, slot)
                    with self._lock:
                        self._parent = _Parent()
                self.parent_id = parent
                self.slot = slot
            case _:
                self.faults.add("unknown_command")

    def _set_role(self, role: str) -> None:
        self.role = role
        self._leader = None
        self._follower = None
        self._ref = None
        self.plan_id = None
        self.parent_id = None
        self.slot = None
