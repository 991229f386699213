"""Leader motion planning: a path spec and a speed spec become a sampled reference (eq. 42-51).

The specs are the scenario's Structs (fleet.scenario); the same function turns a supervisor's
plan message into the reference a leader tracks.
"""

from __future__ import annotations

import math

from fleet.errors import PlanningError
from fleet.paths import LinePath, Path, PolylinePath, QuinticLaneChange, SubPath
from fleet.reference import ReferenceTrajectory
from fleet.scenario import (
    Leader,
    LineSpec,
    PathSpec,
    PolylineSpec,
    QuinticSpec,
    SCurveSpec,
    SpeedSpec,
    TrapezoidSpec,
)
from fleet.speed import SCurve, SpeedProfile, Trapezoid
from protocols import messages as wire


def build_path(start: tuple[float, float, float], spec: PathSpec) -> Path:
    """The leader's path from its start pose (x, y, heading)."""
    x0, y0, th0 = start
    match spec:
        case LineSpec(goal=goal):
            return LinePath(start=(x0, y0), goal=(float(goal[0]), float(goal[1])), heading_rad=th0)
        case QuinticSpec():
            return QuinticLaneChange(
                start=(x0, y0),
                heading_rad=th0,
                change_length_m=spec.length_m,
                offset_m=spec.offset_m,
                lead_in_m=spec.lead_in_m,
                lead_out_m=spec.lead_out_m,
            )
        case PolylineSpec():
            pts = [(x0, y0)] + [(float(p[0]), float(p[1])) for p in spec.points]
            return PolylinePath(points=pts, corner_radius_m=spec.corner_radius_m)
    raise TypeError(f"unknown path spec {type(spec).__name__}")


def path_end(start: tuple[float, float, float], spec: PathSpec) -> tuple[float, float, float]:
    """Where a leader's path from start ends: (x, y, heading)."""
    p = build_path(start, spec)
    x, y, h, _ = p.sample([p.length_m])
    return float(x[0]), float(y[0]), float(h[0])


def build_profile(distance_m: float, spec: SpeedSpec) -> SpeedProfile:
    """The speed profile that covers distance_m (eq. 44-51, or jerk-limited)."""
    match spec:
        case TrapezoidSpec():
            return Trapezoid(
                distance_m=distance_m,
                cruise_mps=spec.cruise_mps,
                accel_mps2=spec.accel_mps2,
                decel_mps2=spec.decel_mps2,
            )
        case SCurveSpec():
            return SCurve(
                distance_m=distance_m,
                cruise_mps=spec.cruise_mps,
                accel_mps2=spec.accel_mps2,
                jerk_mps3=spec.jerk_mps3,
            )
    raise TypeError(f"unknown speed spec {type(spec).__name__}")


def plan_reference(
    start: tuple[float, float, float],
    path: PathSpec,
    speed: SpeedSpec,
    period_s: float,
    start_s: float = 0.0,
) -> ReferenceTrajectory:
    """Path x speed profile, sampled at the control period."""
    p = build_path(start, path)
    return ReferenceTrajectory.plan(p, build_profile(p.length_m, speed), period_s, start_s=start_s)


def reference_from_plan(plan: wire.Plan, period_s: float) -> ReferenceTrajectory:
    """A leader plan as it arrives over the wire (protocols.messages.Plan) -> its reference."""
    match plan.path:
        case wire.LinePath(goal_xy=goal):
            path: PathSpec = LineSpec(goal=(float(goal[0]), float(goal[1])))
        case wire.QuinticPath():
            q = plan.path
            path = QuinticSpec(length_m=q.length_m, offset_m=q.offset_m, lead_in_m=q.lead_in_m, lead_out_m=q.lead_out_m)
        case wire.PolylinePath():
            pl = plan.path
            path = PolylineSpec(points=[(float(a), float(b)) for a, b in pl.points], corner_radius_m=pl.corner_radius_m)
        case _:
            raise TypeError(f"unknown path {type(plan.path).__name__}")
    match plan.speed:
        case wire.TrapezoidSpeed():
            sp = plan.speed
            speed: SpeedSpec = TrapezoidSpec(cruise_mps=sp.cruise_mps, accel_mps2=sp.accel_mps2, decel_mps2=sp.decel_mps2)
        case wire.SCurveSpeed():
            sc = plan.speed
            speed = SCurveSpec(cruise_mps=sc.cruise_mps, accel_mps2=sc.accel_mps2, jerk_mps3=sc.jerk_mps3)
        case _:
            raise TypeError(f"unknown speed {type(plan.speed).__name__}")
    start = tuple(float(a) for a in plan.start_pose)
    p = build_path(start, path)  # type: ignore[arg-type]
    if plan.start_at_m > 0.0:
        p = SubPath(p, plan.start_at_m)
    return ReferenceTrajectory.plan(p, build_profile(p.length_m, speed), period_s, start_s=plan.start_delay_s)


def plan_from_scenario_leader(leader: Leader, plan_id: int = 0) -> wire.Plan:
    """The wire plan of a scenario's leader (the inverse of reference_from_plan's conversion)."""
    match leader.path:
        case LineSpec(goal=goal):
            path: object = wire.LinePath(goal_xy=(float(goal[0]), float(goal[1])))
        case QuinticSpec():
            q = leader.path
            path = wire.QuinticPath(length_m=q.length_m, offset_m=q.offset_m, lead_in_m=q.lead_in_m, lead_out_m=q.lead_out_m)
        case PolylineSpec():
            pl = leader.path
            path = wire.PolylinePath(points=[(float(a), float(b)) for a, b in pl.points], corner_radius_m=pl.corner_radius_m)
    match leader.speed:
        case TrapezoidSpec():
            sp = leader.speed
            speed: object = wire.TrapezoidSpeed(cruise_mps=sp.cruise_mps, accel_mps2=sp.accel_mps2, decel_mps2=sp.decel_mps2)
        case SCurveSpec():
            sc = leader.speed
            speed = wire.SCurveSpeed(cruise_mps=sc.cruise_mps, accel_mps2=sc.accel_mps2, jerk_mps3=sc.jerk_mps3)
    return wire.Plan(
        plan_id=plan_id,
        start_pose=tuple(float(a) for a in leader.pose),
        path=path,
        speed=speed,
        start_delay_s=leader.start_s,
    )


# the largest |y''| of the quintic lane change y = h s(x / L): 10 / sqrt(3) h / L^2
_QUINTIC_PEAK = 10.0 / math.sqrt(3.0)


def approach_path(
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    max_curvature_per_m: float,
    max_heading_error_rad: float = 0.5,
    min_length_m: float = 0.5,
) -> wire.QuinticPath:
    """A robot's own drive into a slot of a formation that stands still: a quintic lane change
    along the goal heading, from `start`'s position to `goal` (the plan's start pose is then
    (start x, start y, goal heading)). It needs the robot behind its slot, facing roughly its
    way, with room to move sideways within `max_curvature_per_m`; otherwise PlanningError says
    which of the three fails, with the numbers."""
    x0, y0, th0 = start
    xg, yg, thg = goal
    dx, dy = xg - x0, yg - y0
    c, s = math.cos(thg), math.sin(thg)
    ahead, left = dx * c + dy * s, -dx * s + dy * c
    dth = math.atan2(math.sin(th0 - thg), math.cos(th0 - thg))
    if abs(dth) > max_heading_error_rad:
        raise PlanningError(
            f"heading: {math.degrees(th0):.0f} deg differs from its slot's {math.degrees(thg):.0f} deg by more than "
            f"{math.degrees(max_heading_error_rad):.0f} deg (it must face the formation's way)"
        )
    if ahead < min_length_m:
        raise PlanningError(f"position: its slot is {ahead:.2f} m ahead of it, at least {min_length_m:g} m needed (it must start behind its slot)")
    need = math.sqrt(_QUINTIC_PEAK * abs(left) / max_curvature_per_m) if max_curvature_per_m > 0 else math.inf
    if ahead < need:
        raise PlanningError(
            f"position: {abs(left):.2f} m to the side over {ahead:.2f} m ahead turns tighter than the limits allow "
            f"(needs {need:.2f} m ahead)"
        )
    return wire.QuinticPath(length_m=ahead, offset_m=left)
