"""Scenario files: what a simulation or a field run is asked to do (STYLE.md 6).

A scenario is a TOML file decoded straight into the frozen, strict Structs below. Bounds sit on
the types (``Meta``), cross-field checks in ``__post_init__``, so every mistake fails at load time
with one line that names the field at fault::

    paper-case1.toml: scenario.followers[1].slot.rho_m: expected float > 0.0

Frames and units: poses are ``(x_m, y_m, theta_rad)`` in the world frame (x east, y north,
theta counter-clockwise from +x); a slot is the desired ``(rho, psi, beta)`` of a follower relative
to its parent, in the convention of NOTES.md (eq. 5, 8, 14):
``x_f = x_l + rho cos(psi + th_l)``, ``beta = th_l - th_f``.

Every float must be finite. TOML accepts ``nan`` and ``inf`` literals; msgspec 0.23's ``Meta``
bounds reject NaN (every comparison with NaN is false) and reject ``+inf`` only where there is an
upper bound (``-inf`` only where there is a lower bound), so each Struct checks its own floats in
``__post_init__`` as well.

Nothing in this module does I/O except :func:`load_scenario` (and :func:`shipped_scenarios`),
which read the scenario file itself.
"""

from __future__ import annotations

import math
import os
import re
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import msgspec
import msgspec.inspect
import msgspec.toml

from fleet.errors import ConfigError

__all__ = [
    "Scenario",
    "Limits",
    "MpcConfig",
    "SolverConfig",
    "Slot",
    "Leader",
    "Follower",
    "LineSpec",
    "QuinticSpec",
    "PolylineSpec",
    "PathSpec",
    "TrapezoidSpec",
    "SCurveSpec",
    "SpeedSpec",
    "Noise",
    "RobotId",
    "Linearization",
    "parse_scenario",
    "load_scenario",
    "shipped_scenarios",
]

# --- constrained scalar types -------------------------------------------------------------------

RobotId = Annotated[str, msgspec.Meta(pattern=r"\A[A-Za-z0-9_-]{1,64}\Z")]
"""A robot's id: it becomes part of Zenoh key expressions, so no ``*``, ``$``, ``/`` or spaces."""

ScenarioName = Annotated[str, msgspec.Meta(pattern=r"\A[a-z0-9][a-z0-9_.-]{0,63}\Z")]

Positive = Annotated[float, msgspec.Meta(gt=0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0)]
Coordinate_m = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]
"""A world-frame coordinate in metres, |value| <= 1e6 (float32 on the wire keeps ~0.1 m there)."""

Pose = tuple[Coordinate_m, Coordinate_m, float]
"""``(x_m, y_m, theta_rad)`` in the world frame."""

Point = tuple[Coordinate_m, Coordinate_m]
"""``(x_m, y_m)`` in the world frame."""

Linearization = Literal["paper", "reference", "measured", "trajectory"]


T = TypeVar("T")


class _FieldError(ValueError):
    """A cross-field check failed on ``field`` (a path relative to the Struct that raised it).

    msgspec wraps an exception raised in ``__post_init__`` into a ``ValidationError`` carrying the
    Struct's path and keeps the original as ``__cause__``; :func:`_describe` joins the two paths.
    """

    def __init__(self, field: str, detail: str) -> None:
        super().__init__(f"{field}: {detail}")
        self.field = field
        self.detail = detail


def _check_finite(obj: msgspec.Struct) -> None:
    """Raise on the first NaN or infinite float among ``obj``'s own fields (tuples/lists too).

    Nested Structs are skipped: msgspec builds them first and they check themselves.
    """

    def visit(value: Any, path: str) -> None:
        if isinstance(value, float):
            if not math.isfinite(value):
                raise _FieldError(path, f"expected finite float, got {value!r}")
        elif isinstance(value, (tuple, list)):
            for i, item in enumerate(value):
                visit(item, f"{path}[{i}]")

    for name in obj.__struct_fields__:
        visit(getattr(obj, name), name)


class _Config(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """Base of every scenario Struct: strict, frozen, finite floats.

    ``forbid_unknown_fields`` and ``frozen`` are inherited; ``kw_only`` applies only to the fields
    of the class that sets it, so every subclass repeats it.
    """

    def __post_init__(self) -> None:
        _check_finite(self)


# --- leaf sections ------------------------------------------------------------------------------


class Limits(_Config, kw_only=True):
    """Input bounds of every robot, and the per-period increment bounds of the MPC.

    ``v_mps`` and ``omega_radps`` are ``(min, max)`` with ``min < 0 < max`` (eq. 1-4): the robots
    can reverse. ``accel_mps2`` bounds the MPC's move in v, ``|dv| <= accel_mps2 * period_s``;
    ``alpha_radps2`` does the same for omega (the paper gives no move bounds; NOTES.md "choice").
    """

    v_mps: tuple[float, float]
    omega_radps: tuple[float, float]
    accel_mps2: Positive = 1.5
    alpha_radps2: Positive = 3.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("v_mps", "omega_radps"):
            lo, hi = getattr(self, name)
            if not lo < 0.0 < hi:
                raise _FieldError(name, f"expected min < 0 < max, got [{lo!r}, {hi!r}]")


class SolverConfig(_Config, kw_only=True):
    """OSQP settings for every MPC."""

    eps_abs: Positive = 1e-4
    eps_rel: Positive = 1e-4
    max_iter: Annotated[int, msgspec.Meta(ge=10)] = 4000
    polish: bool = False


class MpcConfig(_Config, kw_only=True):
    """LTV-MPC tuning shared by the leader and the followers (eq. 22-41).

    ``q`` weighs the follower's ``(rho, psi, beta)`` errors per predicted step, ``r`` its
    ``(dv, domega)`` moves; ``leader_q`` / ``leader_r`` weigh the leader's ``(x, y, theta)``
    errors and moves (``None``: same as ``q`` / ``r``). ``slack_weight`` is rho_eps.
    ``min_separation_m`` is a soft lower bound on rho through the slack (eq. 38); 0 turns it off.
    ``linearization`` picks the point where the follower Jacobian is evaluated (NOTES.md):
    ``"paper"`` (measured psi, beta with desired rho, diverges in Case 2), ``"reference"`` (the
    desired slot), ``"measured"`` (the measured state) or ``"trajectory"`` (the default).
    """

    horizon: Annotated[int, msgspec.Meta(ge=1, le=400)]
    control_horizon: Annotated[int, msgspec.Meta(ge=1)]
    q: tuple[NonNegative, NonNegative, NonNegative]
    r: tuple[Positive, Positive]
    slack_weight: Positive
    linearization: Linearization = "trajectory"
    leader_q: tuple[NonNegative, NonNegative, NonNegative] | None = None
    leader_r: tuple[Positive, Positive] | None = None
    min_separation_m: NonNegative = 0.0
    terminal_weight: Annotated[float, msgspec.Meta(ge=1, le=1e4)] = 1.0
    solver: SolverConfig = SolverConfig()

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.control_horizon > self.horizon:
            raise _FieldError(
                "control_horizon",
                f"expected <= horizon ({self.horizon}), got {self.control_horizon}",
            )

    @property
    def leader_q_effective(self) -> tuple[float, float, float]:
        """The leader's ``(x, y, theta)`` error weights: ``leader_q``, else ``q``."""
        return self.q if self.leader_q is None else self.leader_q

    @property
    def leader_r_effective(self) -> tuple[float, float]:
        """The leader's ``(dv, domega)`` move weights: ``leader_r``, else ``r``."""
        return self.r if self.leader_r is None else self.leader_r


class Slot(_Config, kw_only=True):
    """A follower's desired place relative to its parent: ``(rho_d, psi_d, beta_d)``."""

    rho_m: Annotated[float, msgspec.Meta(gt=0, le=1000)]
    psi_rad: float
    beta_rad: float


class Noise(_Config, kw_only=True):
    """Measurement noise: zero-mean Gaussian with these standard deviations, from ``seed``.

    The seed is non-negative because ``numpy.random.default_rng`` rejects negative seeds.
    """

    position_m: NonNegative = 0.0
    heading_rad: NonNegative = 0.0
    seed: Annotated[int, msgspec.Meta(ge=0)] = 0


# --- leader path and speed profile (tagged unions on "kind") ------------------------------------


class LineSpec(_Config, tag_field="kind", tag="line", kw_only=True):
    """A straight line from the leader's start position to ``goal`` (x_m, y_m)."""

    goal: Point


class QuinticSpec(_Config, tag_field="kind", tag="quintic", kw_only=True):
    """A quintic lane change along the leader's start heading (NOTES.md, planning).

    ``lead_in_m`` straight, then ``length_m`` along the heading while moving ``offset_m`` to the
    left (``y = h (10 t^3 - 15 t^4 + 6 t^5)`` in the start frame), then ``lead_out_m`` straight.
    """

    length_m: Positive
    offset_m: float
    lead_in_m: NonNegative = 0.0
    lead_out_m: NonNegative = 0.0


class PolylineSpec(_Config, tag_field="kind", tag="polyline", kw_only=True):
    """Straight segments through ``points`` (x_m, y_m), the leader's start being the implicit
    first vertex, with corners rounded to ``corner_radius_m``."""

    points: Annotated[list[Point], msgspec.Meta(min_length=1)]
    corner_radius_m: Positive = 0.5

    def __post_init__(self) -> None:
        super().__post_init__()
        for i in range(1, len(self.points)):
            if self.points[i] == self.points[i - 1]:
                raise _FieldError(
                    f"points[{i}]", "expected a vertex distinct from the previous one"
                )


PathSpec = LineSpec | QuinticSpec | PolylineSpec


class TrapezoidSpec(_Config, tag_field="kind", tag="trapezoid", kw_only=True):
    """Trapezoidal speed along the path (eq. 42-51); ``decel_mps2`` None: same as accel."""

    cruise_mps: Positive
    accel_mps2: Positive
    decel_mps2: Positive | None = None


class SCurveSpec(_Config, tag_field="kind", tag="scurve", kw_only=True):
    """Jerk-limited (S-curve) speed along the path."""

    cruise_mps: Positive
    accel_mps2: Positive
    jerk_mps3: Positive


SpeedSpec = TrapezoidSpec | SCurveSpec


# --- robots -------------------------------------------------------------------------------------


class Leader(_Config, kw_only=True):
    """The formation's root: starts at ``pose`` and follows ``path`` with ``speed`` from
    ``start_s`` (seconds after the scenario starts)."""

    id: RobotId
    pose: Pose
    path: PathSpec
    speed: SpeedSpec
    start_s: NonNegative = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.path, PolylineSpec) and self.path.points[0] == self.pose[:2]:
            raise _FieldError(
                "path.points[0]", "expected a vertex distinct from the leader's start position"
            )


class Follower(_Config, kw_only=True):
    """A follower keeping ``slot`` relative to ``parent`` (the leader or another follower)."""

    id: RobotId
    pose: Pose
    parent: RobotId
    slot: Slot


# --- the scenario -------------------------------------------------------------------------------


class Scenario(_Config, kw_only=True):
    """One run: timing, robot geometry, limits, MPC tuning, the leader and its followers.

    The parent links form a tree rooted at the leader (a star, a chain or a mix).
    """

    name: ScenarioName
    description: str = ""
    duration_s: Annotated[float, msgspec.Meta(gt=0, le=3600)]
    period_s: Annotated[float, msgspec.Meta(gt=0, le=1)]
    robot_radius_m: Annotated[float, msgspec.Meta(ge=0, le=2)]
    limits: Limits
    mpc: MpcConfig
    leader: Leader
    followers: list[Follower] = []
    noise: Noise = Noise()
    actuator_delay_steps: Annotated[int, msgspec.Meta(ge=0, le=100)] = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.duration_s < self.period_s:
            raise _FieldError(
                "duration_s", f"expected >= period_s ({self.period_s!r}), got {self.duration_s!r}"
            )
        where = {self.leader.id: "leader"}
        for i, f in enumerate(self.followers):
            if f.id in where:
                raise _FieldError(
                    f"followers[{i}].id", f"duplicate robot id {f.id!r} (also {where[f.id]})"
                )
            where[f.id] = f"followers[{i}]"
        known = ", ".join(repr(r) for r in where)
        for i, f in enumerate(self.followers):
            if f.parent not in where:
                raise _FieldError(
                    f"followers[{i}].parent", f"unknown robot {f.parent!r} (known: {known})"
                )
        self._check_tree()
        v_max = self.limits.v_mps[1]
        if self.leader.speed.cruise_mps > v_max:
            raise _FieldError(
                "leader.speed.cruise_mps",
                f"expected <= limits.v_mps max ({v_max!r}), got {self.leader.speed.cruise_mps!r}",
            )
        if self.followers and self.mpc.min_separation_m > 0.0:
            i, f = min(enumerate(self.followers), key=lambda e: e[1].slot.rho_m)
            if self.mpc.min_separation_m > f.slot.rho_m:
                raise _FieldError(
                    "mpc.min_separation_m",
                    f"expected <= the smallest slot rho_m ({f.slot.rho_m!r}, followers[{i}]), "
                    f"got {self.mpc.min_separation_m!r}",
                )

    def _check_tree(self) -> None:
        """Every follower's chain of parents must reach the leader (no cycles)."""
        parent = {f.id: f.parent for f in self.followers}
        index = {f.id: i for i, f in enumerate(self.followers)}
        for f in self.followers:
            seen: list[str] = []
            robot = f.id
            while robot != self.leader.id:
                if robot in seen:
                    cycle = seen[seen.index(robot) :] + [robot]
                    first = min(index[r] for r in cycle)
                    raise _FieldError(
                        f"followers[{first}].parent", "parent cycle " + " -> ".join(cycle)
                    )
                seen.append(robot)
                robot = parent[robot]

    @property
    def robot_ids(self) -> tuple[str, ...]:
        """The leader's id, then the followers' in file order."""
        return (self.leader.id, *(f.id for f in self.followers))

    @property
    def steps(self) -> int:
        """Number of control periods: ``round(duration_s / period_s)``."""
        return round(self.duration_s / self.period_s)

    def follower(self, robot_id: str) -> Follower:
        """The follower with this id; ``KeyError`` if there is none."""
        for f in self.followers:
            if f.id == robot_id:
                return f
        raise KeyError(f"no follower {robot_id!r} in scenario {self.name!r}")


# --- loading ------------------------------------------------------------------------------------

_AT = re.compile(r"^(?P<detail>.*) - at `(?P<path>\$[^`]*)`$", re.DOTALL)
_TYPE_NAME = re.compile(r"\b(Expected|got) `([^`]*)`")
_SEGMENT = re.compile(r"\.([^.\[]+)|\[(\d+)\]")


def _one_line(text: str) -> str:
    return " ".join(part.strip() for part in text.splitlines() if part.strip())


def _choices_at(path: str) -> tuple[Any, ...] | None:
    """The allowed values of the Literal or union tag at a msgspec path (``$.mpc.linearization``),
    or None when the path does not lead to one."""
    info: Any = msgspec.inspect.type_info(Scenario)
    for name, index in _SEGMENT.findall(path[1:]):
        if isinstance(info, msgspec.inspect.UnionType):
            members = [t for t in info.types if isinstance(t, msgspec.inspect.StructType)]
            if name and members and all(m.tag_field == name for m in members):
                return tuple(m.tag for m in members)
            members = [m for m in members if any(f.encode_name == name for f in m.fields)]
            if not members:
                return None
            info = members[0]
        if isinstance(info, msgspec.inspect.StructType) and name:
            fields = [f for f in info.fields if f.encode_name == name]
            if not fields:
                return None
            info = fields[0].type
        elif isinstance(info, msgspec.inspect.ListType) and index:
            info = info.item_type
        elif isinstance(info, msgspec.inspect.TupleType) and index:
            info = info.item_types[int(index)]
        else:
            return None
    if isinstance(info, msgspec.inspect.LiteralType):
        return tuple(info.values)
    return None


#: patterns as people read them (\A ... \Z: unlike $, \Z does not accept a trailing newline)
_PATTERN_WORDS = {
    r"\A[A-Za-z0-9_-]{1,64}\Z": "of 1-64 letters, digits, '-' or '_'",
    r"\A[a-z0-9][a-z0-9_.-]{0,63}\Z": "of 1-64 lower-case letters, digits, '.', '-' or '_', starting with a letter or digit",
}


def _describe(err: msgspec.ValidationError, root: str = "scenario") -> str:
    """``Expected `float` > 0.0 - at `$.a.b``` -> ``scenario.a.b: expected float > 0.0``."""
    message = str(err)
    match = _AT.match(message)
    path, detail = (match["path"], match["detail"]) if match else ("$", message)
    cause = err.__cause__
    if isinstance(cause, _FieldError):
        # raised by a __post_init__: its own field path, relative to the Struct's
        return f"{root + path[1:]}.{cause.field}: {_one_line(cause.detail)}"
    detail = detail.removeprefix("Object contains ").removeprefix("Object ")
    detail = _TYPE_NAME.sub(r"\1 \2", detail)
    for pattern, words in _PATTERN_WORDS.items():
        detail = detail.replace(f"matching regex {pattern!r}", words)
    if detail.startswith("Invalid") and (choices := _choices_at(path)):
        detail += " (expected one of " + ", ".join(repr(c) for c in choices) + ")"
    detail = detail[:1].lower() + detail[1:]
    return f"{root + path[1:]}: {_one_line(detail)}"


def parse_scenario(data: str | bytes, source: str = "<scenario>") -> Scenario:
    """Decode and validate a scenario from TOML text; ``source`` names it in error messages.

    Raises ``ConfigError`` with one line, ``<source>: scenario.<path>: <what is wrong>``.
    """
    return decode_toml(data, Scenario, source, "scenario")


def decode_toml(data: str | bytes, type_: type[T], source: str, root: str) -> T:
    """Any strict config Struct from TOML; errors read ``<source>: <root>.<path>: <problem>``."""
    if isinstance(data, bytes):
        try:
            data = data.decode("utf-8")
        except UnicodeDecodeError as err:
            bad = err.object[err.start]
            raise ConfigError(
                f"{source}: invalid TOML: not UTF-8 (byte {err.start} is 0x{bad:02x})"
            ) from err
    try:
        return msgspec.toml.decode(data, type=type_)
    except msgspec.ValidationError as err:
        raise ConfigError(f"{source}: {_describe(err, root)}") from err
    except msgspec.DecodeError as err:
        raise ConfigError(f"{source}: invalid TOML: {_one_line(str(err))}") from err


def _shipped() -> dict[str, Traversable]:
    """The scenario files shipped in ``fleet/scenarios/``, by name (the file stem)."""
    folder = resources.files("fleet").joinpath("scenarios")
    if not folder.is_dir():
        return {}
    return {
        entry.name.removesuffix(".toml"): entry
        for entry in folder.iterdir()
        if entry.name.endswith(".toml") and entry.is_file()
    }


def read_config(source: str, entry: Path | Traversable) -> bytes:
    """A config file's bytes, or ConfigError (one line naming the file) when it cannot be read."""
    try:
        return entry.read_bytes()
    except OSError as err:
        raise ConfigError(f"{source}: cannot read: {err.strerror or err}") from err


def _read(source: str, entry: Path | Traversable) -> Scenario:
    return parse_scenario(read_config(source, entry), source)


def load_scenario(name_or_path: str | os.PathLike[str]) -> Scenario:
    """Load a scenario from a file, or by the name of a shipped scenario (``"paper-case1"``).

    A ``PathLike``, an existing path, or a string with a path separator or a ``.toml`` suffix is a
    file; any other string is looked up among :func:`shipped_scenarios`.
    """
    text = os.fspath(name_or_path)
    path = Path(text)
    looks_like_path = (
        not isinstance(name_or_path, str)
        or path.exists()
        or text.endswith(".toml")
        or "/" in text
        or (os.altsep is not None and os.altsep in text)
        or os.sep in text
    )
    if looks_like_path:
        return _read(text, path)
    shipped = _shipped()
    if text not in shipped:
        names = ", ".join(sorted(shipped)) or "none"
        raise ConfigError(f"{text}: not a file and not a shipped scenario (shipped: {names})")
    entry = shipped[text]
    return _read(str(entry), entry)


def shipped_scenarios() -> list[tuple[str, str]]:
    """``(name, description)`` of every scenario shipped in ``fleet/scenarios/``, by name.

    Each file is loaded (and so validated); a broken one raises ``ConfigError``.
    """
    return [
        (name, _read(str(entry), entry).description)
        for name, entry in sorted(_shipped().items())
    ]
