"""Wire messages of the fleet runtime (DESIGN.md; STYLE.md 5).

Every message is a frozen, keyword-only msgspec Struct, encoded as a msgpack map by
:mod:`protocols.codec`. They are built to evolve:

- Unknown fields are ignored (no ``forbid_unknown_fields``), so an old agent reads a newer
  agent's messages; every field added after schema version 1 gets a default, so a new agent reads
  an old one's. Renaming or removing a field, or changing its type or unit, needs a new
  ``SCHEMA_VERSION``.
- Commands (``tag_field="type"``), supervisor requests (``"type"``) and plan parts (``"kind"``)
  are tagged unions, dispatched with ``match``.

Bounds: every number has a lower and an upper bound (``Meta``). With both, msgspec rejects NaN
(every comparison with NaN is false) and both infinities at decode time; see the tests. The
constructors do not check bounds (msgspec validates on decode only);
:func:`protocols.codec.encode` checks on the sending side too.

Frames and units: positions are in the fleet's local east-north plane, metres (x east, y north);
headings in radians, counter-clockwise from east; speeds in m/s and rad/s. Stamps are in
nanoseconds of the *sender's* monotonic clock: informative only, because two machines' monotonic
clocks are unrelated. Receivers measure staleness by arrival time on their own clock.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec

from protocols.keys import ID_PATTERN

__all__ = [
    "Message",
    "RobotId",
    "Quality",
    "Mode",
    "Role",
    "Pose",
    "Slot",
    "LinePath",
    "QuinticPath",
    "PolylinePath",
    "PlanPath",
    "TrapezoidSpeed",
    "SCurveSpeed",
    "PlanSpeed",
    "Plan",
    "AssignLeader",
    "AssignFollower",
    "ReplacePlan",
    "Stop",
    "Resume",
    "Release",
    "Command",
    "EStop",
    "ClockTick",
    "StepDone",
    "Status",
    "PlaceRequest",
    "RecoverRequest",
    "StopRequest",
    "EStopRequest",
    "ResumeRequest",
    "StatusRequest",
    "Request",
    "Reply",
]

# --- constrained scalars (both bounds on every number) -----------------------------------------

_I63 = 2**63 - 1

RobotId = Annotated[str, msgspec.Meta(pattern=ID_PATTERN)]
"""A robot's id; it is a Zenoh key chunk (see :mod:`protocols.keys`)."""

Count = Annotated[int, msgspec.Meta(ge=0, le=_I63)]
"""A sequence number, id, counter or stamp: 0 <= n < 2**63."""

StampNs = Annotated[int, msgspec.Meta(ge=0, le=_I63)]
"""Nanoseconds of the sender's monotonic clock (informative only)."""

Coord_m = Annotated[float, msgspec.Meta(ge=-1e7, le=1e7)]
"""A coordinate (or signed distance) in the local east-north plane, metres."""

Heading_rad = Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]
"""A heading, rad CCW from east; not wrapped (an integrated heading may run past +-pi)."""

Speed_mps = Annotated[float, msgspec.Meta(ge=-10.0, le=10.0)]
Rate_radps = Annotated[float, msgspec.Meta(ge=-10.0, le=10.0)]
SlotAngle_rad = Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)]
Length_m = Annotated[float, msgspec.Meta(gt=0.0, le=1e7)]
NonNegLength_m = Annotated[float, msgspec.Meta(ge=0.0, le=1e7)]
Radius_m = Annotated[float, msgspec.Meta(gt=0.0, le=1e3)]
Cruise_mps = Annotated[float, msgspec.Meta(gt=0.0, le=10.0)]
Accel_mps2 = Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]
Jerk_mps3 = Annotated[float, msgspec.Meta(gt=0.0, le=1e4)]
Delay_s = Annotated[float, msgspec.Meta(ge=0.0, le=86400.0)]
Period_s = Annotated[float, msgspec.Meta(gt=0.0, le=10.0)]
Age_s = Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]
ErrorComponent = Annotated[float, msgspec.Meta(ge=-1e7, le=1e7)]
Tick = Annotated[int, msgspec.Meta(ge=0, le=_I63)]
PoseTick = Annotated[int, msgspec.Meta(ge=-1, le=_I63)]

Point_m = tuple[Coord_m, Coord_m]
"""``(x_m, y_m)`` in the local east-north plane."""

Pose2D = tuple[Coord_m, Coord_m, Heading_rad]
"""``(x_m, y_m, theta_rad)`` in the local east-north plane."""

Sender = Annotated[str, msgspec.Meta(max_length=128)]
"""Who issued a command or an e-stop (``"supervisor"``, an operator's name, ...)."""

Reason = Annotated[str, msgspec.Meta(max_length=512)]
FaultCode = Annotated[str, msgspec.Meta(min_length=1, max_length=64)]
CommandName = Annotated[str, msgspec.Meta(min_length=1, max_length=64)]

Quality = Literal["sim", "rtk_fixed", "rtk_float", "dgps", "gps", "dead_reckoning", "none"]
"""Where a pose comes from, best first after ``"sim"`` (a simulated base: exact)."""

Mode = Literal["idle", "leader", "follower", "stopping", "stopped", "estop"]
Role = Literal["none", "leader", "follower"]


class Message(msgspec.Struct, frozen=True, kw_only=True):
    """Base of every wire message: frozen, keyword-only, tolerant of unknown fields."""


# --- poses and slots -----------------------------------------------------------------------------


class Pose(Message, frozen=True, kw_only=True):
    """A robot's own pose estimate and the velocities its base applied, every control period.

    ``(x_m, y_m)`` in the local east-north plane, ``theta_rad`` CCW from east. ``v_mps`` and
    ``omega_radps`` are the velocities the base applied over the last period: a follower's MPC
    needs its parent's (v, w). ``seq`` counts the robot's poses from 0; ``stamp_ns`` is the
    sender's monotonic clock (informative only). ``tick`` is the lock-step tick this pose
    belongs to, -1 in real time.
    """

    robot_id: RobotId
    seq: Count
    stamp_ns: StampNs
    x_m: Coord_m
    y_m: Coord_m
    theta_rad: Heading_rad
    v_mps: Speed_mps
    omega_radps: Rate_radps
    quality: Quality = "sim"
    tick: PoseTick = -1


class Slot(Message, frozen=True, kw_only=True):
    """A follower's desired place relative to its parent, ``(rho_d, psi_d, beta_d)``.

    In the parent's frame: ``x_f = x_p + rho cos(psi + theta_p)``,
    ``y_f = y_p + rho sin(psi + theta_p)``, ``beta = theta_p - theta_f`` (NOTES.md eq. 5, 8, 14).
    """

    rho_m: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)]
    psi_rad: SlotAngle_rad
    beta_rad: SlotAngle_rad


# --- plans: path and speed profile (tagged unions on "kind") ------------------------------------


class LinePath(Message, frozen=True, kw_only=True, tag_field="kind", tag="line"):
    """A straight line from the plan's start position to ``goal_xy`` (x_m, y_m, east-north)."""

    goal_xy: Point_m


class QuinticPath(Message, frozen=True, kw_only=True, tag_field="kind", tag="quintic"):
    """A quintic lane change along the start heading: ``lead_in_m`` straight, then ``length_m``
    along the heading while moving ``offset_m`` to the left (negative: right), then
    ``lead_out_m`` straight."""

    length_m: Length_m
    offset_m: Coord_m
    lead_in_m: NonNegLength_m = 0.0
    lead_out_m: NonNegLength_m = 0.0


class PolylinePath(Message, frozen=True, kw_only=True, tag_field="kind", tag="polyline"):
    """Straight segments through ``points`` (x_m, y_m, east-north; the plan's start position is
    the implicit first vertex), corners rounded to ``corner_radius_m``. 1 to 1000 points;
    geometric checks (distinct vertices) belong to the planner."""

    points: Annotated[list[Point_m], msgspec.Meta(min_length=1, max_length=1000)]
    corner_radius_m: Radius_m = 0.5


PlanPath = LinePath | QuinticPath | PolylinePath


class TrapezoidSpeed(Message, frozen=True, kw_only=True, tag_field="kind", tag="trapezoid"):
    """Trapezoidal speed along the path; ``decel_mps2`` None: same as ``accel_mps2``."""

    cruise_mps: Cruise_mps
    accel_mps2: Accel_mps2
    decel_mps2: Accel_mps2 | None = None


class SCurveSpeed(Message, frozen=True, kw_only=True, tag_field="kind", tag="scurve"):
    """Jerk-limited (S-curve) speed along the path."""

    cruise_mps: Cruise_mps
    accel_mps2: Accel_mps2
    jerk_mps3: Jerk_mps3


PlanSpeed = TrapezoidSpeed | SCurveSpeed


class Plan(Message, frozen=True, kw_only=True):
    """A leader's reference: ``path`` from ``start_pose`` (x_m, y_m, theta_rad; east-north, CCW
    from east) with ``speed``, starting ``start_delay_s`` after the leader receives it.
    ``plan_id`` identifies it in Status (a replacement carries a new id)."""

    plan_id: Count
    start_pose: Pose2D
    path: PlanPath
    speed: PlanSpeed
    start_delay_s: Delay_s = 0.0
    # resume the path this far along it (m of arc length from start_pose): a re-plan keeps the
    # original path and only changes the speed over what is left
    start_at_m: Annotated[float, msgspec.Meta(ge=0, le=1e7)] = 0.0


# --- commands to one robot (tagged union on "type") ---------------------------------------------


class _CommandBase(Message, frozen=True, kw_only=True, tag_field="type"):
    """Fields of every command: ``cmd_id`` (unique per issuer, for acknowledgement in Status and
    de-duplication) and who issued it."""

    cmd_id: Count
    issued_by: Sender = "supervisor"


class AssignLeader(_CommandBase, frozen=True, kw_only=True, tag="assign_leader"):
    """Become the leader and track ``plan`` with the leader MPC."""

    plan: Plan


class AssignFollower(_CommandBase, frozen=True, kw_only=True, tag="assign_follower"):
    """Become a follower keeping ``slot`` relative to robot ``parent_id``."""

    parent_id: RobotId
    slot: Slot


class ReplacePlan(_CommandBase, frozen=True, kw_only=True, tag="replace_plan"):
    """Leader re-planning (the join mechanism): track ``plan`` from now on; followers get
    nothing new."""

    plan: Plan


class Stop(_CommandBase, frozen=True, kw_only=True, tag="stop"):
    """Controlled stop within the limits; the robot then holds until Resume."""

    reason: Reason = ""


class Resume(_CommandBase, frozen=True, kw_only=True, tag="resume"):
    """Leave a controlled stop and carry on with the current role."""


class Release(_CommandBase, frozen=True, kw_only=True, tag="release"):
    """Drop the role and hold still."""


Command = AssignLeader | AssignFollower | ReplacePlan | Stop | Resume | Release


# --- fleet-wide ----------------------------------------------------------------------------------


class EStop(Message, frozen=True, kw_only=True):
    """Fleet-wide emergency stop, latching: ``engaged=True`` stops every robot until an explicit
    ``engaged=False`` (the release). ``stamp_ns``: the issuer's monotonic clock."""

    engaged: bool
    reason: Reason = ""
    issued_by: Sender
    stamp_ns: StampNs


MAX_LOCKSTEP_WINDOW = 32  # ticks a lock-step clock may send ahead of its slowest member


class ClockTick(Message, frozen=True, kw_only=True):
    """Lock-step simulation: step by ``period_s`` through tick ``tick`` (every tick after the
    last one stepped; a robot that has never stepped starts at ``tick``), sending a StepDone for
    each. The clock sends at most MAX_LOCKSTEP_WINDOW ticks ahead of its slowest member."""

    tick: Tick
    period_s: Period_s


class StepDone(Message, frozen=True, kw_only=True):
    """Robot ``robot_id`` has stepped tick ``tick`` (and published its pose for it)."""

    robot_id: RobotId
    tick: Tick


# upper edges of the buckets of Status.late_counts (us): 0.25 ms steps to 10 ms, then coarser
LATE_EDGES_US: tuple[float, ...] = (*(250.0 * i for i in range(1, 41)), 12500.0, 15000.0, 20000.0, 30000.0, 50000.0, 100000.0)


class Status(Message, frozen=True, kw_only=True):
    """What a robot is doing, a few times a second.

    ``error`` is the formation error ``(rho_m, psi_rad, beta_rad)`` of a follower or the tracking
    error ``(x_m, y_m, theta_rad)`` of a leader (east-north frame), None without a role.
    ``pose_age_s`` is the age of the parent's pose (receiver's clock) at the last control step,
    None without a parent pose. ``faults`` are short codes (``"stale_parent"``...);
    ``rejected_messages`` counts payloads dropped by the codec, ``overruns`` missed control
    deadlines, ``commands_received`` commands by type tag.
    """

    robot_id: RobotId
    mode: Mode
    role: Role
    parent_id: RobotId | None = None
    slot: Slot | None = None
    plan_id: Count | None = None
    error: tuple[ErrorComponent, ErrorComponent, ErrorComponent] | None = None
    pose_age_s: Age_s | None = None
    faults: Annotated[list[FaultCode], msgspec.Meta(max_length=64)] = []
    rejected_messages: Count = 0
    overruns: Count = 0
    commands_received: Annotated[dict[CommandName, Count], msgspec.Meta(max_length=64)] = {}
    stamp_ns: StampNs
    # the robot's own pose (east-north, m / rad) and the parent pose's one-way latency
    x_m: Annotated[float, msgspec.Meta(ge=-1e7, le=1e7)] | None = None
    y_m: Annotated[float, msgspec.Meta(ge=-1e7, le=1e7)] | None = None
    theta_rad: Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)] | None = None
    latency_p50_us: Annotated[float, msgspec.Meta(ge=0, le=1e9)] | None = None
    latency_p99_us: Annotated[float, msgspec.Meta(ge=0, le=1e9)] | None = None
    # loop health: periods run, control step time, lateness of period starts (real time), and
    # parent pose publication -> this robot's command ready (transport + step), all in us
    periods: Count = 0
    step_p50_us: Annotated[float, msgspec.Meta(ge=0, le=1e9)] | None = None
    step_p99_us: Annotated[float, msgspec.Meta(ge=0, le=1e9)] | None = None
    jitter_p99_us: Annotated[float, msgspec.Meta(ge=0, le=1e9)] | None = None
    # every period since start, counted by how late it started (buckets: LATE_EDGES_US, and one
    # above them): two statuses give the exact lateness distribution of the periods between
    late_counts: Annotated[list[Count], msgspec.Meta(max_length=64)] = []
    pose_to_command_p50_us: Annotated[float, msgspec.Meta(ge=0, le=1e9)] | None = None
    pose_to_command_p99_us: Annotated[float, msgspec.Meta(ge=0, le=1e9)] | None = None
    # where the own pose comes from (a robot on GNSS: the fix gate's verdict), the position's
    # standard deviation (m) and roles refused for want of a good fix, by command type
    quality: Quality = "sim"
    pose_std_m: Annotated[float, msgspec.Meta(ge=0, le=1e7)] | None = None
    commands_refused: Annotated[dict[CommandName, Count], msgspec.Meta(max_length=64)] = {}


# --- supervisor queries (tagged union on "type"; the tag is the verb of the queryable) --------


class PlaceRequest(Message, frozen=True, kw_only=True, tag_field="type", tag="place"):
    """Place the fleet: ``scenario_toml`` is the TOML text of a scenario file (the supervisor
    parses and validates it)."""

    scenario_toml: str


class RecoverRequest(Message, frozen=True, kw_only=True, tag_field="type", tag="recover"):
    """Drive the fleet back to the emergency lane in a column: ``scenario_toml`` is the recovery
    scenario (its leader plan and the column's slots)."""

    scenario_toml: str


class StopRequest(Message, frozen=True, kw_only=True, tag_field="type", tag="stop"):
    """Controlled stop of every robot."""


class EStopRequest(Message, frozen=True, kw_only=True, tag_field="type", tag="estop"):
    """Engage (or, with ``engaged=False``, release) the fleet-wide e-stop."""

    engaged: bool
    reason: Reason = ""


class ResumeRequest(Message, frozen=True, kw_only=True, tag_field="type", tag="resume"):
    """Resume after a stop."""


class StatusRequest(Message, frozen=True, kw_only=True, tag_field="type", tag="status"):
    """The supervisor's view of the fleet."""


Request = PlaceRequest | RecoverRequest | StopRequest | EStopRequest | ResumeRequest | StatusRequest


class Reply(Message, frozen=True, kw_only=True):
    """The supervisor's answer to any Request: ``ok``, a one-line ``message`` and free-form
    ``data`` (msgpack values; not validated beyond the payload cap: decode parts of it with
    ``msgspec.convert(data[...], type=Status)`` where a typed view is needed)."""

    ok: bool
    message: Annotated[str, msgspec.Meta(max_length=4096)]
    data: dict[str, Any] = {}
