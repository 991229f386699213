"""The as-placed record of a placement: where each cone (robot) was meant to stand, where it
stands, how far off, when it settled and how good its fix was then.

Targets come from the placement itself: the leader's target is the end of its planned path; a
follower's is its slot applied to its parent's target (a star or a chain). ``PlacementWatch`` is
fed the robots' poses as they arrive (pure: the caller passes the time) and says when the
placement is complete: every robot within ``tol_m`` of its target, holding for ``hold_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from fleet.formation import Slot, desired_pose
from fleet.planning import path_end
from fleet.scenario import Scenario

#: a cone stands where it should when its centre is within this of the target (m)
DEFAULT_TOL_M = 0.05


def targets(sc: Scenario, leader_start: tuple[float, float, float] | None = None) -> dict[str, tuple[float, float, float]]:
    """Each robot's final pose (x_m, y_m, theta_rad) when the placement is done."""
    ld = sc.leader
    out = {ld.id: path_end(leader_start or tuple(ld.pose), ld.path)}
    pending = list(sc.followers)
    while pending:  # parents before children (the scenario's tree is checked acyclic)
        left = []
        for f in pending:
            if f.parent in out:
                out[f.id] = desired_pose(out[f.parent], Slot(f.slot.rho_m, f.slot.psi_rad, f.slot.beta_rad))
            else:
                left.append(f)
        if len(left) == len(pending):
            raise ValueError(f"followers without a placed parent: {', '.join(f.id for f in left)}")
        pending = left
    return out


@dataclass
class ConeRecord:
    robot_id: str
    role: str
    planned: tuple[float, float]
    achieved: tuple[float, float] | None = None
    settled_s: float | None = None  # since the placement began
    quality_at_settle: str | None = None
    _inside_since: float | None = field(default=None, repr=False)

    @property
    def deviation_m(self) -> float | None:
        if self.achieved is None:
            return None
        return math.hypot(self.achieved[0] - self.planned[0], self.achieved[1] - self.planned[1])


class PlacementWatch:
    def __init__(
        self,
        name: str,
        planned: dict[str, tuple[float, float, float]],
        leader: str,
        t0_s: float,
        tol_m: float = DEFAULT_TOL_M,
        hold_s: float = 3.0,
    ) -> None:
        self.name = name
        self.t0_s = t0_s
        self.tol_m = tol_m
        self.hold_s = hold_s
        self.cones = {
            rid: ConeRecord(rid, "leader" if rid == leader else "follower", (p[0], p[1])) for rid, p in planned.items()
        }
        self.completed_s: float | None = None

    def add_cone(self, rid: str, role: str, planned: tuple[float, float, float]) -> None:
        """A robot that joined the placement: its cone joins the record (not yet complete)."""
        self.cones[rid] = ConeRecord(rid, role, (planned[0], planned[1]))
        self.completed_s = None

    def add(self, rid: str, t_s: float, x_m: float, y_m: float, quality: str) -> None:
        c = self.cones.get(rid)
        if c is None:
            return
        c.achieved = (x_m, y_m)
        inside = (c.deviation_m or 0.0) <= self.tol_m
        if not inside:
            c._inside_since, c.settled_s, c.quality_at_settle = None, None, None
        elif c._inside_since is None:
            c._inside_since = t_s
            c.settled_s = t_s - self.t0_s  # the time it settled (cleared again if it leaves)
            c.quality_at_settle = quality

    def complete(self, now_s: float) -> bool:
        """Every cone inside its tolerance for hold_s; latches the completion time."""
        if self.completed_s is None and all(
            c._inside_since is not None and now_s - c._inside_since >= self.hold_s for c in self.cones.values()
        ):
            self.completed_s = now_s - self.t0_s
        return self.completed_s is not None

    def rows(self) -> list[dict[str, object]]:
        out: list[dict[str, object]] = []
        for i, c in enumerate(self.cones.values(), start=1):
            out.append({
                "cone": i,
                "robot_id": c.robot_id,
                "role": c.role,
                "planned_x_m": round(c.planned[0], 4),
                "planned_y_m": round(c.planned[1], 4),
                "achieved_x_m": None if c.achieved is None else round(c.achieved[0], 4),
                "achieved_y_m": None if c.achieved is None else round(c.achieved[1], 4),
                "deviation_m": None if c.deviation_m is None else round(c.deviation_m, 4),
                "settled_s": None if c.settled_s is None else round(c.settled_s, 2),
                "fix_quality": c.quality_at_settle,
            })
        return out
