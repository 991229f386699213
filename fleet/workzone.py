"""Work-zone layout planner: "close the right lane of a 55 mph road for 200 m" -> cone positions,
robot slots and the leader's plans (shared/reference/WORKZONE.md; numbers from fleet.standards).

A zone file is TOML decoded into the strict Structs below (one-line errors naming the field, like
scenario files)::

    zone.toml: zone.closure.lanes: closes 2 of 2 lanes: at least one lane must stay open

Three steps, all pure (only :func:`load_zone` reads a file):

1. :func:`plan_zone` ``(zone) -> Layout``: the zones in their standard's order with their lengths,
   the cones of each coned zone (spacing <= the standard's maximum), the signs of the warning area
   (reported, not coned), and where the robots wait (the staging column). Every number carries the
   rule it came from. Too few robots, a zone that does not fit on the road, or cones closer than
   a robot's footprint raise one :class:`PlanningError` saying what is needed.
2. :func:`formation` ``(layout) -> Formation``: each cone is one robot's target. The leader is the
   robot of the *last* (downstream-most) cone, the end of the downstream taper: it heads the
   column, every other robot's slot is behind it (psi near pi, as in the paper's placement), the
   column's order is the cones' order and no robot ever overtakes another.
3. :func:`layout_scenarios` ``(layout, base) -> (placement, recovery)``: real
   :class:`fleet.scenario.Scenario` objects for the simulator and the supervisor.

Frames and units
----------------
Road frame: ``s`` along the centreline (m, in the direction of travel, 0 at the road's start),
``d`` to its left (m). The road carries ``road.lanes`` lanes in the direction of travel (right-hand
traffic), lane edges at ``d = +-lanes * lane_width / 2``, a shoulder (the emergency lane) beyond
each edge. World frame: x east, y north, headings counter-clockwise from +x, as in scenarios.

``scale`` (default 1) shrinks every length of the zone file (road, lanes, shoulders, closure,
standard and agency lengths, staging) *and the world coordinates* (about the world origin) for a
model fleet: the layout is planned at full size (the standards' formulas take the real lane width
and speed) and every position is then multiplied by ``scale``. The robots' own numbers
(``robots.radius_m``, ``robots.margin_m``) and their motion (``[motion]``: speeds, limits, MPC,
times) are never scaled. Consequence: the cone *count* does not depend on the scale (a 55 mph
lane closure needs 13 taper cones at any scale); the scale only decides whether the cones are far
enough apart for the robots (``2 radius + margin``) and how far the robots drive.

Placement and recovery (decisions)
----------------------------------
- The robots wait in a column in the emergency lane (``[staging]``: by default on the closure
  side, at the middle of its shoulder). By default the column keeps the cones' along-road
  spacing, ``travel_m`` upstream of the cones: each follower starts level with its slot and only
  has to move sideways. ``staging.gap_m`` gives a uniform column instead.
- The leader (the robot of the last cone, which stands on the edge line) waits at the head of
  the column *in line with its cone* and drives straight to it (``staging.leader = "in-line"``).
  The followers' slots are rigid in the leader's frame, so any turn of the leader swings a
  follower rho metres behind it sideways by rho x the heading change: a lane-changing leader
  (``"in-column"``, a quintic from the shoulder to the edge line) swung the i-55 example's
  followers up to 27.9 m across the road in fleet.sim, the 1/20 demo's up to 0.31 m off their
  slots. When the leader stops, every slot is exactly its cone.
- Recovery is the reverse: from the cones the leader drives ``travel_m`` further downstream, and
  every follower's slot is its place in the start column relative to the leader, so the fleet
  ends as the same column ``travel_m`` downstream of the cones.
- One psi weight serves every follower of the star, and a follower rho metres behind sees a
  lateral error e as a psi error e / rho: the default MPC (:func:`tuned_mpc`) scales the psi
  weight with the farthest follower's rho^2.
- On a curved (polyline) road the leader's path is a polyline through the road-frame target
  line; the formation is still rigid in the leader's frame, so it only matches the cones when the
  leader is at its final pose, and it settles only if the last ``travel_m`` of the leader's path
  are nearly straight (the layout notes the road's heading change over that stretch).
- Every cone robot ends facing the leader's final heading (beta = 0): a unicycle that moves
  with the formation must face the way it moves.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Annotated, Any, Literal

import msgspec
import msgspec.inspect
import numpy as np

from fleet import standards as std
from fleet.errors import ConfigError, PlanningError
from fleet.paths import LinePath, Path, PolylinePath
from fleet.formation import Slot as GeoSlot
from fleet.formation import desired_pose
from fleet.planning import build_path, build_profile, path_end
from fleet.scenario import (
    Limits,
    MpcConfig,
    Noise,
    PolylineSpec,
    QuinticSpec,
    Scenario,
    SpeedSpec,
    TrapezoidSpec,
    _Config,
    _FieldError,
    decode_toml,
    parse_scenario,
    read_config,
)
from fleet.standards import M_PER_FT, Ruled

__all__ = [
    "Zone",
    "Road",
    "StraightRoad",
    "PolylineRoad",
    "Closure",
    "Mutcd",
    "Gb5768",
    "Custom",
    "Robots",
    "Staging",
    "Motion",
    "Part",
    "Cone",
    "Sign",
    "Layout",
    "Target",
    "Formation",
    "parse_zone",
    "load_zone",
    "plan_zone",
    "formation",
    "layout_scenarios",
    "tuned_mpc",
    "scenario_toml",
    "cone_errors",
]

Positive = Annotated[float, msgspec.Meta(gt=0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0)]
Length_m = Annotated[float, msgspec.Meta(gt=0, le=1e6)]
Coordinate_m = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]
Point = tuple[Coordinate_m, Coordinate_m]
Side = Literal["right", "left"]
SpeedUnit = Literal["mph", "kmh"]

_ZONE_NAME_RE = r"\A[a-z0-9][a-z0-9_.-]{0,55}\Z"
_ID_PREFIX_RE = r"\A[A-Za-z0-9_-]{1,32}\Z"
ZoneName = Annotated[str, msgspec.Meta(pattern=_ZONE_NAME_RE)]
"""Like a scenario name, 8 characters shorter: the scenarios are ``<name>-place`` and
``<name>-recover``."""

IdPrefix = Annotated[str, msgspec.Meta(pattern=_ID_PREFIX_RE)]

#: highest posted speed accepted, per unit (the tables stop well below)
_MAX_SPEED = {"mph": 90.0, "kmh": 150.0}


# --- the zone file ------------------------------------------------------------------------------


class StraightRoad(_Config, tag_field="kind", tag="straight", kw_only=True):
    """A straight centreline from ``origin`` (x, y, full-size m) along ``heading_deg``
    (counter-clockwise from +x, east) for ``length_m``."""

    origin: Point = (0.0, 0.0)
    heading_deg: Annotated[float, msgspec.Meta(ge=-360, le=360)] = 0.0
    length_m: Length_m


class PolylineRoad(_Config, tag_field="kind", tag="polyline", kw_only=True):
    """A centreline through ``points`` (x, y, full-size m), straights joined by circular arcs of
    ``corner_radius_m`` (fleet.paths.PolylinePath): a road of straights and arcs."""

    points: Annotated[list[Point], msgspec.Meta(min_length=2)]
    corner_radius_m: Positive = 300.0


RoadGeometry = StraightRoad | PolylineRoad


class Road(_Config, kw_only=True):
    """The carriageway: ``lanes`` lanes in the direction of travel, each ``lane_width_m`` wide,
    a shoulder (emergency lane) on each side (``left_shoulder_width_m`` None: same as the right)."""

    lanes: Annotated[int, msgspec.Meta(ge=1, le=8)]
    lane_width_m: Annotated[float, msgspec.Meta(ge=1.5, le=6.0)]
    shoulder_width_m: Annotated[float, msgspec.Meta(ge=0, le=10)] = 3.0
    left_shoulder_width_m: Annotated[float, msgspec.Meta(ge=0, le=10)] | None = None
    geometry: RoadGeometry

    def shoulder(self, side: Side) -> float:
        """Shoulder width (m) on that side."""
        if side == "left" and self.left_shoulder_width_m is not None:
            return self.left_shoulder_width_m
        return self.shoulder_width_m


class Closure(_Config, kw_only=True):
    """What is closed: ``lanes`` lanes counted from ``side`` (``kind = "lane"``), or the shoulder
    on that side (``kind = "shoulder"``); the work space starts ``start_m`` along the road and is
    ``length_m`` long (full-size m)."""

    side: Side = "right"
    kind: Literal["lane", "shoulder"] = "lane"
    lanes: Annotated[int, msgspec.Meta(ge=1, le=7)] = 1
    start_m: Annotated[float, msgspec.Meta(ge=0, le=1e6)]
    length_m: Length_m


class Mutcd(_Config, tag_field="kind", tag="mutcd", kw_only=True):
    """MUTCD Part 6 (US formulas with a mph speed, the 2003 metric formulas with km/h).

    ``road_type`` picks the row of Table 6C-1 (advance warning signs). The other fields are
    agency overrides (full-size m; None: the MUTCD value): spacings may only be closer than the
    MUTCD's (use ``kind = "custom"`` to space wider), ``downstream_taper_m`` must lie in MUTCD's
    50-100 ft, ``buffer_m`` replaces Table 6C-2.
    """

    road_type: std.RoadType
    max_taper_spacing_m: Positive | None = None
    max_tangent_spacing_m: Positive | None = None
    buffer_m: NonNegative | None = None
    downstream_taper_m: Positive | None = None


class Gb5768(_Config, tag_field="kind", tag="gb5768", kw_only=True):
    """GB 5768.4-2017 (zone order, speed steps, shoulder 1/3) with JTG H30-2015 4.0.6 (buffer).

    CONFIGURABLE: GB 5768.4 Tables 1-4 (zone lengths) and the device spacing were not available,
    so every zone length and both spacings come from this section (full-size m).
    ``upstream_transition_m`` is the lane-closure value; a shoulder closure uses a third of it.
    ``buffer_m`` None: the JTG minimum at ``work_speed_kmh`` (``steep_downgrade``: > 3 %).
    """

    work_speed_kmh: Annotated[float, msgspec.Meta(gt=0, le=150)]
    warning_m: Positive
    upstream_transition_m: Positive
    downstream_transition_m: Positive
    termination_m: NonNegative = 0.0
    max_taper_spacing_m: Positive
    max_tangent_spacing_m: Positive
    buffer_m: NonNegative | None = None
    steep_downgrade: bool = False
    speed_step_kmh: Annotated[float, msgspec.Meta(gt=0, le=20)] = 20.0
    speed_sign_spacing_m: Positive = 200.0


class Custom(_Config, tag_field="kind", tag="custom", kw_only=True):
    """Every length given (full-size m), no standard applied: the rule of each number is
    "custom: the zone file". ``advance_warning_m`` (0: none) is reported, not coned."""

    taper_m: Positive
    buffer_m: NonNegative
    downstream_taper_m: Positive
    max_taper_spacing_m: Positive
    max_tangent_spacing_m: Positive
    advance_warning_m: NonNegative = 0.0


StandardSpec = Mutcd | Gb5768 | Custom


class Robots(_Config, kw_only=True):
    """The fleet: ``count`` robots available, footprint radius (m, not scaled), the clearance
    ``margin_m`` added to ``2 radius`` for the closest cone spacing allowed, ids
    ``<id_prefix>1 .. <id_prefix>N`` (1 = the leader, then upstream)."""

    count: Annotated[int, msgspec.Meta(ge=1, le=1000)]
    radius_m: Annotated[float, msgspec.Meta(gt=0, le=2)]
    margin_m: Annotated[float, msgspec.Meta(ge=0, le=5)] = 0.1
    id_prefix: IdPrefix = "tcr-"


class Staging(_Config, kw_only=True):
    """Where the robots wait and how the leader drives in (full-size m, scaled).

    ``side`` None: the closure's side. ``offset_m``: the followers' column's distance from the
    edge of the travelled way into the shoulder (None: the middle of the shoulder).
    ``travel_m``: how far the leader drives along the road to its cone (and on, at recovery).
    ``gap_m`` None: the column keeps the cones' along-road spacing; else a uniform gap.

    ``leader``: ``"in-line"`` (default) the leader waits at the head of the column in line with
    its own cone (the last cone of the downstream taper, on the edge line) and drives straight to
    it, so the rigid formation never swings; ``"in-column"``: the leader waits in the column too
    and changes lanes on a quintic of ``change_m`` (None: a third of ``travel_m``, after a
    ``travel_m / 20`` lead-in), which swings every follower sideways by rho x its heading (27.9 m
    at full size for the i-55 example, 0.31 m at the 1/20 demo: measured with fleet.sim).
    """

    side: Side | None = None
    offset_m: NonNegative | None = None
    travel_m: Positive = 300.0
    gap_m: Positive | None = None
    leader: Literal["in-line", "in-column"] = "in-line"
    change_m: Positive | None = None


class Motion(_Config, kw_only=True):
    """The robots' motion in the generated scenarios (never scaled): control period, the
    leader's speed profile, how long to run on after the leader stops, limits, MPC tuning
    (``mpc`` None: :func:`tuned_mpc` for the formation's extent)."""

    period_s: Annotated[float, msgspec.Meta(gt=0, le=1)] = 0.05
    speed: SpeedSpec = TrapezoidSpec(cruise_mps=0.3, accel_mps2=0.5)
    settle_s: Annotated[float, msgspec.Meta(ge=0, le=600)] = 10.0
    limits: Limits = Limits(v_mps=(-0.5, 0.5), omega_radps=(-0.5, 0.5))
    mpc: MpcConfig | None = None
    noise: Noise = Noise()
    actuator_delay_steps: Annotated[int, msgspec.Meta(ge=0, le=100)] = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        v_max = self.limits.v_mps[1]
        if self.speed.cruise_mps > v_max:
            raise _FieldError("speed.cruise_mps", f"expected <= limits.v_mps max ({v_max!r}), got {self.speed.cruise_mps!r}")


class Zone(_Config, kw_only=True):
    """A work-zone file: the road, the closure, the standard, the robots (module docstring)."""

    name: ZoneName
    description: str = ""
    scale: Annotated[float, msgspec.Meta(gt=0, le=1)] = 1.0
    speed_limit: Positive
    speed_unit: SpeedUnit
    road: Road
    closure: Closure
    standard: StandardSpec
    robots: Robots
    staging: Staging = Staging()
    motion: Motion = Motion()

    def __post_init__(self) -> None:
        super().__post_init__()
        top = _MAX_SPEED[self.speed_unit]
        if self.speed_limit > top:
            raise _FieldError("speed_limit", f"expected <= {top:g} {self.speed_unit}, got {self.speed_limit!r}")
        c, r = self.closure, self.road
        if c.kind == "lane" and c.lanes >= r.lanes:
            raise _FieldError(
                "closure.lanes",
                f"closes {c.lanes} of {r.lanes} lanes: at least one lane must stay open (the closure is as wide as the road)",
            )
        if c.kind == "shoulder":
            if c.lanes != 1:
                raise _FieldError("closure.lanes", f"a shoulder closure closes the shoulder only, got lanes = {c.lanes}")
            if r.shoulder(c.side) <= 0.0:
                field_ = "road.left_shoulder_width_m" if c.side == "left" and r.left_shoulder_width_m is not None else "road.shoulder_width_m"
                raise _FieldError(field_, f"a shoulder closure needs a {c.side} shoulder wider than 0")
        st = self.staging
        side = st.side or c.side
        if st.offset_m is not None and st.offset_m > r.shoulder(side):
            raise _FieldError(
                "staging.offset_m", f"expected <= the {side} shoulder's width ({r.shoulder(side)!r} m), got {st.offset_m!r}"
            )
        if st.change_m is not None and st.leader == "in-line":
            raise _FieldError("staging.change_m", 'only with leader = "in-column" (an in-line leader drives straight)')
        if st.change_m is not None and st.change_m + st.travel_m / 20.0 > st.travel_m:
            raise _FieldError(
                "staging.change_m",
                f"expected <= travel_m - lead-in ({st.travel_m * 0.95:.6g} m), got {st.change_m!r}",
            )
        s = self.standard
        if isinstance(s, Gb5768):
            if self.speed_unit != "kmh":
                raise _FieldError("speed_unit", "gb5768 speed limits are in km/h: expected 'kmh'")
            if s.work_speed_kmh > self.speed_limit:
                raise _FieldError(
                    "standard.work_speed_kmh", f"expected <= speed_limit ({self.speed_limit!r} km/h), got {s.work_speed_kmh!r}"
                )
        if isinstance(s, Mutcd):
            for name, rule in (
                ("max_taper_spacing_m", std.taper_spacing_max(self.speed_limit, self.speed_unit)),
                ("max_tangent_spacing_m", std.tangent_spacing_max(self.speed_limit, self.speed_unit)),
            ):
                given = getattr(s, name)
                if given is not None and given > rule.value * (1 + 1e-12):
                    raise _FieldError(
                        f"standard.{name}",
                        f"{given!r} m is wider than the MUTCD's {rule.value:.6g} m ({rule.rule}); "
                        'agencies may only space closer (use kind = "custom" to space wider)',
                    )
            lo, hi = std.DOWNSTREAM_TAPER_FT
            if s.downstream_taper_m is not None and not lo * M_PER_FT - 1e-9 <= s.downstream_taper_m <= hi * M_PER_FT + 1e-9:
                raise _FieldError(
                    "standard.downstream_taper_m",
                    f"expected {lo * M_PER_FT:.4g}-{hi * M_PER_FT:.4g} m (MUTCD Table 6C-3: {lo:g}-{hi:g} ft), got {s.downstream_taper_m!r}",
                )


# --- loading ------------------------------------------------------------------------------------


def _choices_at(path: str) -> tuple[Any, ...] | None:
    """The allowed values of the Literal or union tag at a msgspec path in a Zone (``$.a.b``)."""
    info: Any = msgspec.inspect.type_info(Zone)
    for part in path[2:].split(".") if path.startswith("$.") else []:
        name, _, rest = part.partition("[")
        if isinstance(info, msgspec.inspect.UnionType):
            members = [t for t in info.types if isinstance(t, msgspec.inspect.StructType)]
            if members and all(m.tag_field == name for m in members):
                return tuple(m.tag for m in members)
            others = [t for t in info.types if not isinstance(t, msgspec.inspect.NoneType)]
            if len(others) == 1:
                info = others[0]
            else:
                members = [m for m in members if any(f.encode_name == name for f in m.fields)]
                if not members:
                    return None
                info = members[0]
        if not isinstance(info, msgspec.inspect.StructType):
            return None
        fields = [f for f in info.fields if f.encode_name == name]
        if not fields:
            return None
        info = fields[0].type
        if rest:
            return None  # inside a list or tuple: no Literal fields there
    if isinstance(info, msgspec.inspect.UnionType):
        lits = [t for t in info.types if isinstance(t, msgspec.inspect.LiteralType)]
        if len(lits) == 1:
            info = lits[0]
    if isinstance(info, msgspec.inspect.LiteralType):
        return tuple(info.values)
    return None


#: this module's patterns as people read them (fleet.scenario words its own)
_PATTERN_WORDS = {
    _ZONE_NAME_RE: "of 1-56 lower-case letters, digits, '.', '-' or '_', starting with a letter or digit",
    _ID_PREFIX_RE: "of 1-32 letters, digits, '-' or '_'",
}


def parse_zone(data: str | bytes, source: str = "<zone>") -> Zone:
    """Decode and validate a zone file; errors read ``<source>: zone.<path>: <problem>``."""
    try:
        return decode_toml(data, Zone, source, "zone")
    except ConfigError as err:
        cause = err.__cause__
        text = str(err)
        for pattern, words in _PATTERN_WORDS.items():
            if f"matching regex {pattern!r}" in text:
                raise ConfigError(text.replace(f"matching regex {pattern!r}", words)) from cause
        if isinstance(cause, msgspec.ValidationError) and "(expected one of" not in text:
            message = str(cause)
            if message.startswith("Invalid") and " - at `" in message:
                choices = _choices_at(message.rsplit(" - at `", 1)[1].rstrip("`"))
                if choices:
                    raise ConfigError(text + " (expected one of " + ", ".join(repr(c) for c in choices) + ")") from cause
        raise


def load_zone(path: str | os.PathLike[str]) -> Zone:
    """Read and validate a zone file; ConfigError (one line) if it cannot be read or is invalid."""
    return parse_zone(read_config(os.fspath(path), FsPath(path)), os.fspath(path))


# --- the layout ---------------------------------------------------------------------------------

PartKind = Literal["signs", "taper", "tangent", "area"]


@dataclass(frozen=True)
class Part:
    """One zone of the layout, upstream to downstream.

    ``start_m`` (the road's ``s`` of its upstream end) and ``length`` are full size (m);
    ``kind``: ``"signs"`` (warning area: signs reported, not coned), ``"taper"`` / ``"tangent"``
    (coned), ``"area"`` (neither). Coned parts: ``max_spacing`` (the rule), ``spacing_m``
    (= length / intervals, full size), ``cones`` = intervals + 1 including both ends (each end
    shared with the neighbouring coned part), ``cone_rule`` how the count came about,
    ``first_cone`` the index of its upstream end in :attr:`Layout.cones`.
    """

    name: str
    kind: PartKind
    start_m: float
    length: Ruled
    max_spacing: Ruled | None = None
    spacing_m: float | None = None
    intervals: int = 0
    cones: int = 0
    cone_rule: str = ""
    first_cone: int | None = None

    @property
    def end_m(self) -> float:
        return self.start_m + self.length.value


@dataclass(frozen=True)
class Cone:
    """One cone (= one robot's target). ``s_m``, ``d_m``: road frame; ``x_m``, ``y_m``: world;
    ``heading_rad``: the road's direction there; all model size (x scale)."""

    index: int
    part: str
    s_m: float
    d_m: float
    x_m: float
    y_m: float
    heading_rad: float
    robot_id: str


@dataclass(frozen=True)
class Sign:
    """A sign of the warning area (not coned): ``s_m`` full size; ``x_m``, ``y_m`` model size;
    ``position`` its distance upstream of the next item downstream, with its rule."""

    label: str
    s_m: float
    x_m: float
    y_m: float
    position: Ruled


@dataclass(frozen=True)
class Layout:
    """A planned work zone. Full-size numbers in :attr:`parts` (m), model-size positions in
    :attr:`cones`, :attr:`signs`, :attr:`staging` (world m)."""

    zone: Zone
    standard: str
    parts: tuple[Part, ...]
    cones: tuple[Cone, ...]
    signs: tuple[Sign, ...]
    staging: tuple[tuple[str, tuple[float, float, float]], ...]
    """``(robot_id, (x, y, heading))`` of the placement's start column, leader first (model)."""
    footprint_m: float
    min_spacing_m: float
    notes: tuple[str, ...]
    centreline: Path = field(repr=False, compare=False)
    """Full-size centreline (s -> x, y, heading)."""
    lane_edges_m: tuple[float, ...] = ()
    """Road-frame ``d`` (full size) of every lane edge, right to left."""
    shoulder_m: tuple[float, float] = (0.0, 0.0)
    """(right, left) shoulder widths, full size."""
    closed_m: tuple[float, float] = (0.0, 0.0)
    """Road-frame ``d`` (full size) of the closed strip's outer and inner edge."""
    staging_d_m: float = 0.0
    """Road-frame ``d`` of the followers' staging column (full size)."""
    leader_start_d_m: float = 0.0
    """Road-frame ``d`` where the leader waits (full size): its cone's for an in-line leader."""
    staging_sd: tuple[tuple[str, float, float], ...] = ()
    """``(robot_id, s, d)`` of the start column in the road frame (model size), leader first."""

    @property
    def scale(self) -> float:
        return self.zone.scale

    @property
    def robots_needed(self) -> int:
        return len(self.cones)

    @property
    def robots_available(self) -> int:
        return self.zone.robots.count

    @property
    def leader_cone(self) -> Cone:
        """The downstream-most cone: the leader's target (module docstring)."""
        return self.cones[-1]

    @property
    def display_unit(self) -> Literal["ft", "m"]:
        """ft for a MUTCD zone in mph, m otherwise."""
        return "ft" if self.standard == "mutcd" and self.zone.speed_unit == "mph" else "m"

    def world(self, s_m: float, d_m: float) -> tuple[float, float, float]:
        """Model-size world (x, y, road heading) of a full-size road-frame point."""
        return _world(self.centreline, self.zone.scale, s_m, d_m)

    def to_dict(self) -> dict[str, Any]:
        """Everything `tcr plan --json` writes (plain JSON types)."""

        def ruled(r: Ruled | None) -> dict[str, Any] | None:
            return None if r is None else {"value_m": r.value, "model_m": r.value * self.scale, "rule": r.rule}

        return {
            "zone": self.zone.name,
            "description": self.zone.description,
            "standard": self.standard,
            "speed_limit": self.zone.speed_limit,
            "speed_unit": self.zone.speed_unit,
            "scale": self.scale,
            "display_unit": self.display_unit,
            "robots_needed": self.robots_needed,
            "robots_available": self.robots_available,
            "footprint_m": self.footprint_m,
            "min_cone_spacing_m": self.min_spacing_m,
            "leader": {"robot_id": self.leader_cone.robot_id, "cone": self.leader_cone.index},
            "parts": [
                {
                    "name": p.name,
                    "kind": p.kind,
                    "start_m": p.start_m,
                    "length": ruled(p.length),
                    "max_spacing": ruled(p.max_spacing),
                    "spacing_m": p.spacing_m,
                    "intervals": p.intervals,
                    "cones": p.cones,
                    "cone_rule": p.cone_rule,
                    "first_cone": p.first_cone,
                }
                for p in self.parts
            ],
            "cones": [
                {
                    "index": c.index, "part": c.part, "robot_id": c.robot_id, "s_m": c.s_m, "d_m": c.d_m,
                    "x_m": c.x_m, "y_m": c.y_m, "heading_rad": c.heading_rad,
                }
                for c in self.cones
            ],
            "signs": [
                {"label": g.label, "s_m": g.s_m, "x_m": g.x_m, "y_m": g.y_m, "distance_m": g.position.value, "rule": g.position.rule}
                for g in self.signs
            ],
            "staging": [
                {"robot_id": rid, "pose": list(pose), "s_m": s_, "d_m": d_}
                for (rid, pose), (_, s_, d_) in zip(self.staging, self.staging_sd)
            ],
            "notes": list(self.notes),
        }


def _world(centre: Path, scale: float, s_m: float, d_m: float) -> tuple[float, float, float]:
    x, y, h, _ = centre.sample(np.array([s_m]))
    xc, yc, hc = float(x[0]), float(y[0]), float(h[0])
    # the point d to the left of the centreline: p = c + d (-sin h, cos h)
    return scale * (xc - d_m * math.sin(hc)), scale * (yc + d_m * math.cos(hc)), hc


def _centreline(road: Road) -> Path:
    g = road.geometry
    try:
        if isinstance(g, StraightRoad):
            h = math.radians(g.heading_deg)
            x0, y0 = g.origin
            return LinePath(start=(x0, y0), goal=(x0 + g.length_m * math.cos(h), y0 + g.length_m * math.sin(h)), heading_rad=h)
        return PolylinePath(points=[tuple(p) for p in g.points], corner_radius_m=g.corner_radius_m)
    except PlanningError as err:
        raise PlanningError(f"road.geometry.{err}") from err


def _intervals(length_m: float, max_spacing_m: float) -> int:
    """Fewest equal intervals no longer than max_spacing: ceil(L / s_max); 0 for L = 0.

    The tolerance keeps 660 ft / 55 ft (12.000000000000002 in floating point) at 12.
    """
    if length_m <= 0.0:
        return 0
    return max(1, math.ceil(length_m / max_spacing_m - 1e-9))


def _fmt(x: float, unit: str) -> str:
    if unit == "ft":
        return f"{x / M_PER_FT:.4g} ft"
    return f"{x:.4g} m"


@dataclass(frozen=True)
class _Lengths:
    """A standard's zone lengths and spacings (full-size m, each with its rule)."""

    names: tuple[str, str, str, str, str]  # warning, transition, buffer, work, downstream
    transition: Ruled
    buffer: Ruled
    downstream: Ruled
    taper_spacing: Ruled
    tangent_spacing: Ruled
    downstream_spacing: Ruled
    signs: tuple[tuple[str, Ruled], ...]  # (label, distance upstream of the previous item)
    termination: Ruled | None = None
    notes: tuple[str, ...] = ()


def _closure_width(zone: Zone) -> tuple[float, std.TaperKind, str]:
    """Lateral offset W (full-size m) the transition covers, its taper type, and a description."""
    c, r = zone.closure, zone.road
    if c.kind == "shoulder":
        return r.shoulder(c.side), "shoulder", f"W = {c.side} shoulder width {r.shoulder(c.side):.4g} m"
    return c.lanes * r.lane_width_m, "merging", f"W = {c.lanes} x lane width {r.lane_width_m:.4g} m"


def _mutcd(zone: Zone, s: Mutcd) -> _Lengths:
    S, unit = zone.speed_limit, zone.speed_unit
    W, kind, _ = _closure_width(zone)
    transition = std.taper_length(W, S, unit, kind)
    buffer = Ruled(s.buffer_m, "agency override: standard.buffer_m") if s.buffer_m is not None else std.buffer_length(S, unit)
    if s.downstream_taper_m is not None:
        downstream = Ruled(s.downstream_taper_m, "agency override: standard.downstream_taper_m (MUTCD Table 6C-3: 50-100 ft)")
    else:
        downstream = Ruled(
            std.DOWNSTREAM_TAPER_FT[1] * M_PER_FT,
            "MUTCD Table 6C-3: downstream taper 50-100 ft; the planner takes 100 ft (the gentlest)",
        )
    taper_sp = std.taper_spacing_max(S, unit)
    if s.max_taper_spacing_m is not None:
        taper_sp = Ruled(s.max_taper_spacing_m, f"agency override: standard.max_taper_spacing_m (MUTCD: {_fmt(taper_sp.value, 'ft')})")
    tangent_sp = std.tangent_spacing_max(S, unit)
    if s.max_tangent_spacing_m is not None:
        tangent_sp = Ruled(s.max_tangent_spacing_m, f"agency override: standard.max_tangent_spacing_m (MUTCD: {_fmt(tangent_sp.value, 'ft')})")
    a, b, c = std.advance_warning(s.road_type, S, unit)
    notes = []
    if zone.closure.kind == "lane" and zone.closure.lanes > 1:
        notes.append(
            f"{zone.closure.lanes} lanes closed: one merging taper over their whole width (the MUTCD's practice for "
            "multi-lane closures was not checked and is not implemented)"
        )
    return _Lengths(
        names=(
            "advance warning area",
            "transition area (" + ("shoulder" if kind == "shoulder" else "merging") + " taper)",
            "buffer space",
            "work space",
            "termination area (downstream taper)",
        ),
        transition=transition,
        buffer=buffer,
        downstream=downstream,
        taper_spacing=taper_sp,
        tangent_spacing=tangent_sp,
        downstream_spacing=taper_sp,
        signs=(("sign A", a), ("sign B", b), ("sign C", c)),
        notes=tuple(notes),
    )


def _gb5768(zone: Zone, s: Gb5768) -> _Lengths:
    cfg = "GB 5768.4-2017 Tables 1-4 not available: CONFIGURABLE"
    W, kind, wtext = _closure_width(zone)
    if kind == "shoulder":
        transition = Ruled(
            s.upstream_transition_m / 3.0,
            f"GB 5768.4-2017 s4: on the shoulder one third of the upstream transition; standard.upstream_transition_m ({cfg}) / 3",
        )
    else:
        transition = Ruled(s.upstream_transition_m, f"standard.upstream_transition_m ({cfg})")
    if s.buffer_m is not None:
        buffer = Ruled(s.buffer_m, "standard.buffer_m (zone file)")
    else:
        buffer = std.jtg_buffer_m(s.work_speed_kmh, s.steep_downgrade)
    if s.downstream_transition_m < W - 1e-9:
        raise PlanningError(
            f"standard.downstream_transition_m: {s.downstream_transition_m:.4g} m is shorter than the width "
            f"reduction ({wtext} = {W:.4g} m; GB 5768.4-2017 s4: at least the width reduction)"
        )
    downstream = Ruled(s.downstream_transition_m, f"standard.downstream_transition_m ({cfg}; >= the width reduction, GB 5768.4-2017 s4)")
    taper_sp = Ruled(s.max_taper_spacing_m, "standard.max_taper_spacing_m (device spacing not in the reference: CONFIGURABLE)")
    tangent_sp = Ruled(s.max_tangent_spacing_m, "standard.max_tangent_spacing_m (device spacing not in the reference: CONFIGURABLE)")
    steps = std.speed_steps_kmh(zone.speed_limit, s.work_speed_kmh, s.speed_step_kmh)
    # the last (lowest) limit at the start of the upstream transition, the others every
    # speed_sign_spacing_m upstream of it; a "work zone ahead" sign at the warning zone's start
    signs: list[tuple[str, Ruled]] = []
    for i, v in enumerate(reversed(steps)):
        signs.append(
            (
                f"speed limit {v:g} km/h",
                Ruled(
                    0.0 if i == 0 else s.speed_sign_spacing_m,
                    "GB 5768.4-2017 s4: speed limit steps of at most 20 km/h"
                    + ("" if i == 0 else ", standard.speed_sign_spacing_m apart (CONFIGURABLE, e.g. 200 m)"),
                ),
            )
        )
    span = s.speed_sign_spacing_m * max(0, len(steps) - 1)
    if span > s.warning_m + 1e-9:
        raise PlanningError(
            f"standard.warning_m: {s.warning_m:.4g} m cannot hold {len(steps)} speed-limit steps "
            f"{s.speed_sign_spacing_m:.4g} m apart ({span:.4g} m needed)"
        )
    signs.append(("work zone ahead", Ruled(s.warning_m - span, f"standard.warning_m ({cfg}): the warning zone's start")))
    return _Lengths(
        names=std.GB5768_ZONES[:5],  # type: ignore[arg-type]
        transition=transition,
        buffer=buffer,
        downstream=downstream,
        taper_spacing=taper_sp,
        tangent_spacing=tangent_sp,
        downstream_spacing=taper_sp,
        signs=tuple(signs),
        termination=Ruled(s.termination_m, f"standard.termination_m ({cfg}); reported, not coned"),
    )


def _custom(zone: Zone, s: Custom) -> _Lengths:
    def own(name: str) -> Ruled:
        return Ruled(getattr(s, name), f"custom: standard.{name} (zone file, no standard applied)")

    signs = (("advance warning", own("advance_warning_m")),) if s.advance_warning_m > 0 else ()
    return _Lengths(
        names=("advance warning", "transition (taper)", "buffer", "work space", "downstream taper"),
        transition=own("taper_m"),
        buffer=own("buffer_m"),
        downstream=own("downstream_taper_m"),
        taper_spacing=own("max_taper_spacing_m"),
        tangent_spacing=own("max_tangent_spacing_m"),
        downstream_spacing=own("max_taper_spacing_m"),
        signs=signs,
    )


def _lengths(zone: Zone) -> _Lengths:
    s = zone.standard
    if isinstance(s, Mutcd):
        return _mutcd(zone, s)
    if isinstance(s, Gb5768):
        return _gb5768(zone, s)
    return _custom(zone, s)


def plan_zone(zone: Zone) -> Layout:
    """Lay out the zone: parts in order, cones, signs, staging column (module docstring).

    Raises PlanningError (one line, what is needed) when the robots are too few, a zone does not
    fit on the road, or two cones (or staging places) are closer than ``2 radius + margin``.
    """
    unit = "ft" if isinstance(zone.standard, Mutcd) and zone.speed_unit == "mph" else "m"
    L = _lengths(zone)
    road, c, scale = zone.road, zone.closure, zone.scale
    centre = _centreline(road)
    road_len = centre.length_m
    notes = list(L.notes)

    # lateral geometry (full size): sigma = -1 on the right, +1 on the left
    sigma = -1.0 if c.side == "right" else 1.0
    half = road.lanes * road.lane_width_m / 2.0
    edge = sigma * half  # the travelled way's edge on the closure side
    if c.kind == "shoulder":
        outer, inner = edge + sigma * road.shoulder(c.side), edge
    else:
        outer, inner = edge, edge - sigma * c.lanes * road.lane_width_m

    # along the road (full size)
    work_start = c.start_m
    buffer_start = work_start - L.buffer.value
    taper_start = buffer_start - L.transition.value
    work_end = work_start + c.length_m
    down_end = work_end + L.downstream.value
    if taper_start < -1e-9:
        raise PlanningError(
            f"closure.start_m: the {_fmt(L.transition.value, unit)} transition and {_fmt(L.buffer.value, unit)} buffer "
            f"need {L.transition.value + L.buffer.value:.1f} m of road before the work space, it starts at "
            f"{work_start:.1f} m (the taper is longer than the road before it)"
        )
    if down_end > road_len + 1e-9:
        raise PlanningError(
            f"closure.length_m: the work space and downstream taper end at {down_end:.1f} m, past the road's end "
            f"at {road_len:.1f} m (road.geometry)"
        )
    if isinstance(road.geometry, PolylineRoad) and len(road.geometry.points) > 2:
        reach = half + max(road.shoulder("right"), road.shoulder("left"))
        if road.geometry.corner_radius_m <= reach:
            raise PlanningError(
                f"road.geometry.corner_radius_m: {road.geometry.corner_radius_m:.4g} m must exceed the road's half width "
                f"plus shoulder ({reach:.4g} m), or the lane edges fold at the corners"
            )

    # the coned parts: (name, kind, start, length rule, max spacing, d at start, d at end)
    coned = [
        (L.names[1], "taper", taper_start, L.transition, L.taper_spacing, outer, inner),
        (L.names[2], "tangent", buffer_start, L.buffer, L.tangent_spacing, inner, inner),
        (L.names[3], "tangent", work_start, Ruled(c.length_m, "closure.length_m (the work space asked for)"), L.tangent_spacing, inner, inner),
        (L.names[4], "taper", work_end, L.downstream, L.downstream_spacing, inner, outer),
    ]
    raw: list[tuple[str, float, float]] = []  # (part, s, d) full size, upstream first
    parts: list[Part] = []
    # the warning area, upstream of the transition (signs only)
    sign_list: list[tuple[str, float, Ruled]] = []
    s_at = taper_start
    for label, r in L.signs:
        s_at -= r.value
        sign_list.append((label, s_at, r))
    if sign_list:
        warn_start = min(s for _, s, _ in sign_list)
        parts.append(
            Part(
                name=L.names[0],
                kind="signs",
                start_m=warn_start,
                length=Ruled(taper_start - warn_start, "the signs' distances below, added"),
            )
        )
        if warn_start < 0.0:
            first = min(sign_list, key=lambda t: t[1])
            notes.append(
                f"{first[0]} at s = {first[1]:.1f} m lies {-first[1]:.1f} m before the road's start (the signs are reported, not coned)"
            )
    for name, kind, s0, length, smax, d0, d1 in coned:
        n = _intervals(length.value, smax.value)
        first_index = len(raw) - 1 if raw else 0
        for k in range(0 if not raw else 1, n + 1):
            t = k / n if n else 0.0
            raw.append((name, s0 + t * length.value, d0 + t * (d1 - d0)))
        spacing = length.value / n if n else None
        parts.append(
            Part(
                name=name,
                kind=kind,  # type: ignore[arg-type]
                start_m=s0,
                length=length,
                max_spacing=smax,
                spacing_m=spacing,
                intervals=n,
                cones=n + 1,
                cone_rule=(
                    f"ceil(L / max spacing) + 1 = ceil({_fmt(length.value, unit)} / {_fmt(smax.value, unit)}) + 1 = {n + 1}, both ends included"
                    if n
                    else "zero length: its one cone is its neighbour's"
                ),
                first_cone=first_index,
            )
        )
    if L.termination is not None:
        parts.append(Part(name=std.GB5768_ZONES[5], kind="area", start_m=down_end, length=L.termination))
        if down_end + L.termination.value > road_len + 1e-9:
            notes.append(f"the termination zone ends {down_end + L.termination.value - road_len:.1f} m past the road's end")

    needed, have = len(raw), zone.robots.count
    if needed > have:
        raise PlanningError(
            f"robots.count: the layout needs {needed} robots (one per cone), {have} available"
        )
    footprint = 2.0 * zone.robots.radius_m + zone.robots.margin_m
    # robot ids: 1 = the leader (the last cone), counting upstream
    n_c = len(raw)
    ids = [f"{zone.robots.id_prefix}{n_c - i}" for i in range(n_c)]
    cones: list[Cone] = []
    for i, (name, s_, d_) in enumerate(raw):
        x, y, h = _world(centre, scale, s_, d_)
        cones.append(Cone(index=i, part=name, s_m=s_ * scale, d_m=d_ * scale, x_m=x, y_m=y, heading_rad=h, robot_id=ids[i]))
    P = np.array([(k.x_m, k.y_m) for k in cones])
    if len(P) > 1:
        D = np.hypot(P[:, None, 0] - P[None, :, 0], P[:, None, 1] - P[None, :, 1])
        np.fill_diagonal(D, np.inf)
        i, j = np.unravel_index(int(np.argmin(D)), D.shape)
        min_sp = float(D[i, j])
        if min_sp < footprint:
            where = cones[max(i, j)].part  # the zone of the gap: its downstream cone's
            raise PlanningError(
                f"cone spacing {min_sp:.3g} m ({where}) < robot footprint {footprint:.3g} m "
                f"(2 x robots.radius_m + robots.margin_m): raise scale or the spacing"
            )
    else:
        min_sp = math.inf

    # the staging column (model size), leader first
    st = zone.staging
    st_side = st.side or c.side
    st_sigma = -1.0 if st_side == "right" else 1.0
    offset = st.offset_m if st.offset_m is not None else road.shoulder(st_side) / 2.0
    d_st = st_sigma * (half + offset)
    if st_side != c.side:
        notes.append(f"the staging column is on the {st_side} side, the closure on the {c.side}: the robots cross the open lanes")
    if road.shoulder(st_side) * scale < footprint:
        notes.append(
            f"the {st_side} shoulder is {road.shoulder(st_side) * scale:.3g} m wide at this scale, narrower than a robot "
            f"({footprint:.3g} m): the staging column overlaps the edge line"
        )
    D_travel = st.travel_m
    if st.gap_m is None:
        col_s = [k.s_m / scale - D_travel for k in reversed(cones)]
    else:
        gap = st.gap_m
        if gap * scale < footprint:
            raise PlanningError(
                f"staging.gap_m: {gap * scale:.3g} m at this scale < robot footprint {footprint:.3g} m"
            )
        col_s = [cones[-1].s_m / scale - D_travel - k * gap for k in range(n_c)]
    if min(col_s) < -1e-9:
        raise PlanningError(
            f"staging.travel_m: the staging column's tail is at s = {min(col_s):.1f} m, before the road's start "
            f"(shorten staging.travel_m or move closure.start_m downstream)"
        )
    if cones[-1].s_m / scale + D_travel > road_len + 1e-9:
        raise PlanningError(
            f"staging.travel_m: recovery drives {D_travel:.1f} m past the last cone, to s = "
            f"{cones[-1].s_m / scale + D_travel:.1f} m, past the road's end at {road_len:.1f} m"
        )
    d_lead = cones[-1].d_m / scale if st.leader == "in-line" else d_st
    staging = tuple(
        (cones[-1 - k].robot_id, _world(centre, scale, s_, d_lead if k == 0 else d_st)) for k, s_ in enumerate(col_s)
    )
    if isinstance(road.geometry, PolylineRoad):
        s_l = cones[-1].s_m / scale
        hs = centre.sample(np.linspace(max(0.0, s_l - D_travel), min(road_len, s_l + D_travel), 200))[2]
        turn = float(np.max(hs) - np.min(hs))
        if turn > 1e-6:
            notes.append(
                f"the road turns {math.degrees(turn):.2f} deg within staging.travel_m of the leader's cone: the rigid "
                "formation swings there and may not settle"
            )
    if scale < 1.0:
        lane = road.lane_width_m * scale
        if lane < footprint:
            notes.append(f"at scale {scale:g} a lane is {lane:.3g} m wide, narrower than a robot's footprint ({footprint:.3g} m)")

    edges = tuple(-half + k * road.lane_width_m for k in range(road.lanes + 1))
    return Layout(
        zone=zone,
        standard=zone.standard.__struct_config__.tag,  # type: ignore[arg-type]
        parts=tuple(parts),
        cones=tuple(cones),
        signs=tuple(
            Sign(label=label, s_m=s_, x_m=xy[0], y_m=xy[1], position=r)
            for label, s_, r in sign_list
            # at the roadside (the shoulder's outer edge); a sign before the road's start is drawn at s = 0
            for xy in [_world(centre, scale, max(0.0, s_), sigma * (half + road.shoulder(c.side)))]
        ),
        staging=staging,
        footprint_m=footprint,
        min_spacing_m=min_sp,
        notes=tuple(notes),
        centreline=centre,
        lane_edges_m=edges,
        shoulder_m=(road.shoulder("right"), road.shoulder("left")),
        closed_m=(outer, inner),
        staging_d_m=d_st,
        leader_start_d_m=d_lead,
        staging_sd=tuple(
            (cones[-1 - k].robot_id, s_ * scale, (d_lead if k == 0 else d_st) * scale) for k, s_ in enumerate(col_s)
        ),
    )


# --- the formation ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Target:
    """One robot's target. ``along_m``, ``left_m``: the cone in the leader's final frame (x along
    the leader's heading, y to its left; model m); ``slot`` (rho, psi, beta) relative to the
    leader (None for the leader itself)."""

    robot_id: str
    cone: int
    role: Literal["leader", "follower"]
    along_m: float
    left_m: float
    slot: tuple[float, float, float] | None


@dataclass(frozen=True)
class Formation:
    """The placement's formation: a star around the leader (the downstream-most cone's robot)."""

    leader_id: str
    leader_pose: tuple[float, float, float]
    targets: tuple[Target, ...]


def formation(layout: Layout, leader_pose: tuple[float, float, float] | None = None) -> Formation:
    """Each cone a robot's target; slots relative to ``leader_pose`` (default: the leader's cone,
    facing along the road). psi = atan2(y_c - y_l, x_c - x_l) - th_l (so that
    x_c = x_l + rho cos(psi + th_l)), beta = 0 (every robot ends facing the leader's way)."""
    lc = layout.leader_cone
    pose = leader_pose if leader_pose is not None else (lc.x_m, lc.y_m, lc.heading_rad)
    xl, yl, thl = pose
    c, s = math.cos(thl), math.sin(thl)
    targets = []
    for k in reversed(layout.cones):
        dx, dy = k.x_m - xl, k.y_m - yl
        along, left = c * dx + s * dy, -s * dx + c * dy
        if k is lc:
            targets.append(Target(k.robot_id, k.index, "leader", along, left, None))
            continue
        rho = math.hypot(dx, dy)  # rho = |p_c - p_l|
        psi = math.atan2(dy, dx) - thl  # x_c = x_l + rho cos(psi + th_l)
        psi %= 2.0 * math.pi  # in [0, 2 pi): behind the leader near pi
        targets.append(Target(k.robot_id, k.index, "follower", along, left, (rho, psi, 0.0)))
    return Formation(lc.robot_id, pose, tuple(targets))


# --- scenarios ----------------------------------------------------------------------------------


def _base(base: Motion | Scenario | None, zone: Zone) -> Motion:
    """The motion settings from a Motion, from a Scenario (its timing, limits, MPC, noise, delay
    and its leader's speed profile), or from the zone file's [motion] (None)."""
    if base is None:
        return zone.motion
    if isinstance(base, Scenario):
        return Motion(
            period_s=base.period_s,
            speed=base.leader.speed,
            settle_s=zone.motion.settle_s,
            limits=base.limits,
            mpc=base.mpc,
            noise=base.noise,
            actuator_delay_steps=base.actuator_delay_steps,
        )
    return base


def _leader_path(
    layout: Layout, s_from: float, d_from: float, s_to: float, d_to: float
) -> tuple[tuple[float, float, float], QuinticSpec | PolylineSpec]:
    """The leader's start pose and path (model size) from road point (s_from, d_from) to
    (s_to, d_to), full size: lead-in travel/20, lane change change_m, straight lead-out."""
    zone, scale = layout.zone, layout.zone.scale
    st = zone.staging
    travel = s_to - s_from
    change = st.change_m if st.change_m is not None else travel / 3.0
    lead_in = travel / 20.0
    lead_out = travel - lead_in - change
    start = layout.world(s_from, d_from)
    centre = layout.centreline
    hs = centre.sample(np.linspace(s_from, s_to, 64))[2]
    straight = float(np.max(hs) - np.min(hs)) < 1e-12
    if straight and abs(d_to - d_from) < 1e-12:  # in line with the target: one straight segment
        x, y, _ = layout.world(s_to, d_to)
        return start, PolylineSpec(points=[(x, y)])
    if abs(d_to - d_from) < 1e-12:
        change, lead_in, lead_out = travel, 0.0, 0.0  # follow the road at constant d
    if straight:  # an exact quintic lane change
        return start, QuinticSpec(
            length_m=change * scale, offset_m=(d_to - d_from) * scale, lead_in_m=lead_in * scale, lead_out_m=lead_out * scale
        )
    # curved: a polyline through the road-frame target line, d blended by the quintic smoothstep
    n = 40
    pts = []
    for k in range(1, n + 1):
        s_ = s_from + travel * k / n
        t = min(1.0, max(0.0, (s_ - s_from - lead_in) / change))
        d_ = d_from + (d_to - d_from) * t**3 * (10.0 - 15.0 * t + 6.0 * t * t)
        x, y, _ = layout.world(s_, d_)
        pts.append((x, y))
    return start, PolylineSpec(points=pts, corner_radius_m=0.4 * travel * scale / n)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise PlanningError(f"cannot write {v!r} to TOML")
        r = repr(v)
        return r if any(ch in r for ch in ".en") else r + ".0"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # JSON's string escapes are TOML basic-string escapes
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items() if x is not None) + " }"
    raise PlanningError(f"cannot write {type(v).__name__} to TOML")


def scenario_toml(sc: Scenario) -> str:
    """A scenario as TOML text that :func:`fleet.scenario.parse_scenario` reads back equal (what a
    PlaceRequest / RecoverRequest carries, or a file for `tcr sim` and `tcr agent --scenario`)."""
    return _dict_toml(msgspec.to_builtins(sc))


def tuned_mpc(rho_max_m: float) -> MpcConfig:
    """The follower MPC for a star formation whose farthest follower is ``rho_max_m`` from the
    leader: q = (30, 3.5 rho_max^2, 10), r = (0.03, 0.03), horizon 40 (2 s at 50 ms).

    Why: a follower rho metres behind the leader sees a lateral error e as a psi error e / rho,
    so with one psi weight for every follower the farthest one's lateral error costs
    q_psi / rho_max^2 per m^2; 3.5 rho_max^2 keeps that at 3.5. The heading weight 10 (not 1)
    stops the nearest followers from turning on the spot. Measured with fleet.sim on
    deploy/zones/demo-55mph-scaled.toml (rho 1.5-29 m): q = (30, 10, 1) leaves the far cones
    0.2 m off; (30, 3000, 1) lands them but the nearest follower loops; (30, 3000, 10) lands every
    cone within 0.003 m, its followers within 0.05 m of their slots 12 s after the start.
    """
    rho = max(1.0, float(rho_max_m))
    return MpcConfig(
        horizon=40,
        control_horizon=15,
        q=(30.0, max(10.0, 3.5 * rho * rho), 10.0),
        r=(0.03, 0.03),
        slack_weight=1000.0,
        linearization="trajectory",
        terminal_weight=10.0,
    )


def _scenario(name: str, description: str, motion: Motion, radius: float, leader: dict[str, Any], followers: list[dict[str, Any]]) -> Scenario:
    """Build a Scenario through TOML and parse_scenario, so it is validated exactly like a file."""
    start = tuple(leader["pose"])
    path = build_path(start, leader["path"])  # type: ignore[arg-type]
    profile = build_profile(path.length_m, motion.speed)
    duration = profile.duration_s + motion.settle_s
    if duration > 3600.0:
        raise PlanningError(
            f"{name}: the leader's {path.length_m:.1f} m take {profile.duration_s:.0f} s, over the scenarios' 3600 s: "
            "shorten staging.travel_m or lower scale"
        )
    rho_max = max((f["slot"]["rho_m"] for f in followers), default=1.0)
    mpc = motion.mpc if motion.mpc is not None else tuned_mpc(rho_max)
    if followers:
        rho_min = min(f["slot"]["rho_m"] for f in followers)
        if mpc.min_separation_m > rho_min:
            mpc = msgspec.structs.replace(mpc, min_separation_m=rho_min)
    data: dict[str, Any] = {
        "name": name,
        "description": description,
        "duration_s": round(math.ceil(duration / motion.period_s - 1e-9) * motion.period_s, 9),
        "period_s": motion.period_s,
        "robot_radius_m": radius,
        "limits": msgspec.to_builtins(motion.limits),
        "mpc": msgspec.to_builtins(mpc),
        "leader": {**leader, "path": msgspec.to_builtins(leader["path"]), "speed": msgspec.to_builtins(motion.speed)},
        "followers": followers,
        "noise": msgspec.to_builtins(motion.noise),
        "actuator_delay_steps": motion.actuator_delay_steps,
    }
    text = _dict_toml(data)
    try:
        return parse_scenario(text, source=name)
    except ConfigError as err:
        raise PlanningError(f"generated scenario {err}") from err


def _dict_toml(data: dict[str, Any]) -> str:
    """TOML of a plain scenario dict (same writer as scenario_toml)."""
    tables: list[tuple[str, Any]] = []
    lines: list[str] = []
    for k, v in data.items():
        if isinstance(v, dict) or (isinstance(v, list) and v and all(isinstance(x, dict) for x in v)):
            tables.append((k, v))
        elif v is not None and not (isinstance(v, list) and not v):
            lines.append(f"{k} = {_toml_value(v)}")

    def table(name: str, d: dict[str, Any]) -> None:
        lines.append("")
        lines.append(f"[{name}]")
        subs = []
        for k, v in d.items():
            if v is None:
                continue
            if isinstance(v, dict) and name != "leader":
                subs.append((k, v))
            else:
                lines.append(f"{k} = {_toml_value(v)}")
        for k, v in subs:
            table(f"{name}.{k}", v)

    for name, v in tables:
        if isinstance(v, dict):
            table(name, v)
        else:
            for item in v:
                lines.append("")
                lines.append(f"[[{name}]]")
                for k, x in item.items():
                    if x is not None:
                        lines.append(f"{k} = {_toml_value(x)}")
    return "\n".join(lines) + "\n"


def layout_scenarios(layout: Layout, base: Motion | Scenario | None = None) -> tuple[Scenario, Scenario]:
    """The placement and recovery scenarios of a layout (module docstring).

    ``base``: the robots' motion settings, a :class:`Motion`, a :class:`Scenario` (its period,
    limits, MPC, noise, actuator delay and leader speed profile are used), or None (the zone
    file's ``[motion]``). Placement: the robots start in the staging column, the leader drives to
    its cone, each follower's slot is its cone when the leader is there. Recovery: the robots
    start on their cones, the leader drives ``travel_m`` further downstream into the emergency
    lane, each follower's slot is its place in the column behind it.
    """
    zone, scale = layout.zone, layout.zone.scale
    motion = _base(base, zone)
    lc = layout.leader_cone
    travel = zone.staging.travel_m
    s_l, d_l = lc.s_m / scale, lc.d_m / scale
    d_start = layout.leader_start_d_m

    # --- placement
    start, path = _leader_path(layout, s_l - travel, d_start, s_l, d_l)
    end = path_end(start, path)
    form = formation(layout, end)
    poses = dict(layout.staging)
    leader = {"id": lc.robot_id, "pose": list(start), "path": path}
    followers = [
        {
            "id": t.robot_id,
            "pose": list(poses[t.robot_id]),
            "parent": lc.robot_id,
            "slot": {"rho_m": t.slot[0], "psi_rad": t.slot[1], "beta_rad": t.slot[2]},
        }
        for t in form.targets
        if t.slot is not None
    ]
    place = _scenario(
        f"{zone.name}-place",
        f"{zone.name}: placement of {len(layout.cones)} cones ({layout.standard}, scale {scale:g}): the robots leave the "
        f"emergency lane in a column, the leader {lc.robot_id} drives to the last cone, each follower's slot is its cone",
        motion,
        zone.robots.radius_m,
        leader,
        followers,
    )

    # --- recovery: from the cones back to a column in the emergency lane, downstream
    _, rpath = _leader_path(layout, s_l, d_l, s_l + travel, d_start)
    head = layout.staging[0][1]
    c, s = math.cos(head[2]), math.sin(head[2])
    at_cone = {t.robot_id: t for t in form.targets}
    rfollowers = []
    for rid, pose in layout.staging[1:]:
        # the same column as at the start, relative to its head: x_f = x_l + rho cos(psi + th_l)
        dx, dy = pose[0] - head[0], pose[1] - head[1]
        along, left = c * dx + s * dy, -s * dx + c * dy
        rho = math.hypot(along, left)
        psi = math.atan2(left, along) % (2.0 * math.pi)
        px, py, _ = desired_pose(end, GeoSlot(*at_cone[rid].slot))  # type: ignore[arg-type]
        rfollowers.append(
            {"id": rid, "pose": [px, py, end[2]], "parent": lc.robot_id, "slot": {"rho_m": rho, "psi_rad": psi, "beta_rad": 0.0}}
        )
    recover = _scenario(
        f"{zone.name}-recover",
        f"{zone.name}: recovery: the robots leave their cones, the leader {lc.robot_id} drives back into the emergency "
        "lane and the followers close into a column behind it",
        motion,
        zone.robots.radius_m,
        {"id": lc.robot_id, "pose": list(end), "path": rpath},
        rfollowers,
    )
    return place, recover


def cone_errors(layout: Layout, final_poses: dict[str, tuple[float, float, float]]) -> dict[str, float]:
    """Distance (m) from each robot's final position to its cone, by robot id."""
    out = {}
    for k in layout.cones:
        x, y, _ = final_poses[k.robot_id]
        out[k.robot_id] = math.hypot(x - k.x_m, y - k.y_m)
    return out
