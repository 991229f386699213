"""Hostile payloads for the wire, for `tcr fuzz` and the codec's property tests (no I/O).

Every generator is a pure function of a ``random.Random`` (seeded by the caller, so a run is
reproducible: the same seed gives the same bytes) and yields ``bytes`` payloads in the wire's
layout (a schema-version byte, then msgpack; see :mod:`protocols.codec`). One generator per
family of attack:

``random_bytes``   random bytes of random length: 0, 1, small, medium, the cap's edges (64 KiB
                   - 1, 64 KiB, 64 KiB + 1) and 1 MiB; half of them start with the version byte
                   so that the msgpack parser, not only the version check, sees them
``mutated_field``  a valid message with one field (at any depth, list items included) replaced by
                   a wrong type, NaN, +-inf, +-1e308, the widest msgpack integers (-2**63,
                   2**64 - 1; -2**63 - 1 and 2**64 do not exist in msgpack, whose integers are
                   64-bit: they are sent as the float64 of the same magnitude), a 1 MB string, a
                   huge list, a 60 kB string under the cap; or a required field removed; or the
                   map given a duplicate or a non-string key
``truncated``      each template's encoding cut at every length 0 .. n-1, in order
``deep_nesting``   msgpack arrays / maps nested 10,000 to 65,000 deep (and 200,000, over the cap)
                   at the top, as a field's value, as an unknown field's value, inside a list
``unknown_tag``    unknown union tags (``type``, ``kind``) and unknown Literal values
``bad_version``    a valid body behind a wrong schema-version byte, or with none at all
``cross_type``     a valid message of another type (a Status on a pose key, ...)
``stale_pose``     (pose keys only, :class:`StalePoses`) valid Poses of the real parent: replayed
                   old ones, the newest again, and late (reordered) ones with an older ``seq``

:func:`hostile_stream` mixes the families for one message type and, by default, *guards*: a
payload that this build's decoder would accept is dropped and counted instead of yielded, so a
stream for a command, e-stop or request key never carries a valid command (that would change the
fleet: keeping valid commands out is access control's job, not the fuzzer's). Only
``stale_pose`` payloads are valid by design. :func:`hostile_ids` gives key chunks that Zenoh
accepts but that are not robot ids (for liveliness tokens and key names).
"""

from __future__ import annotations

import math
import random
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgspec

from protocols import codec, keys
from protocols import messages as m
from protocols.errors import ProtocolError

__all__ = [
    "FAMILIES",
    "TARGETS",
    "Hostile",
    "HostileStream",
    "StalePoses",
    "bad_version",
    "cross_type",
    "deep_nesting",
    "hostile_ids",
    "hostile_stream",
    "mutated_field",
    "random_bytes",
    "templates",
    "truncated",
    "unknown_tag",
]

VERSION = bytes([codec.SCHEMA_VERSION])
CAP = codec.MAX_PAYLOAD_BYTES
MIB = 1 << 20

FAMILIES = (
    "random_bytes", "mutated_field", "truncated", "deep_nesting", "unknown_tag", "bad_version",
    "cross_type",
)
"""The families :func:`hostile_stream` mixes (``stale_pose`` is added by :class:`StalePoses`)."""

TARGETS: dict[str, Any] = {
    "pose": m.Pose,
    "command": m.Command,
    "estop": m.EStop,
    "clock": m.ClockTick,
    "status": m.Status,
    "step_done": m.StepDone,
    "request": m.Request,
    "reply": m.Reply,
}
"""The message type behind each kind of key (``request``: the supervisor's queryables)."""

_ENC = msgspec.msgpack.Encoder()

# --- valid templates ---------------------------------------------------------------------------

_TOML = 'name = "x"\nperiod_s = 0.05\n[leader]\nid = "tcr-1"\npose = [0.0, 0.0, 0.0]\n'


def _plans() -> list[m.Plan]:
    return [
        m.Plan(plan_id=7, start_pose=(0.0, 0.0, 0.0), path=m.LinePath(goal_xy=(5.0, 0.0)),
               speed=m.TrapezoidSpeed(cruise_mps=0.3, accel_mps2=1.5)),
        m.Plan(plan_id=8, start_pose=(1.0, -2.0, 0.5),
               path=m.QuinticPath(length_m=6.0, offset_m=1.5, lead_in_m=0.3, lead_out_m=6.0),
               speed=m.SCurveSpeed(cruise_mps=0.3, accel_mps2=1.0, jerk_mps3=5.0),
               start_delay_s=1.0, start_at_m=0.5),
        m.Plan(plan_id=9, start_pose=(0.0, 0.0, 3.0),
               path=m.PolylinePath(points=[(1.0, 0.0), (1.0, 2.0), (3.0, 2.5)], corner_radius_m=0.4),
               speed=m.TrapezoidSpeed(cruise_mps=0.5, accel_mps2=1.0, decel_mps2=0.5)),
    ]


def templates(target: Any) -> list[m.Message]:
    """Valid example messages of ``target`` (a Struct type or a tagged union), every variant of a
    union and every optional field set at least once (so mutations reach every field)."""
    plans = _plans()
    slot = m.Slot(rho_m=1.0, psi_rad=4.18879, beta_rad=0.0)
    out: dict[Any, list[m.Message]] = {
        m.Pose: [
            m.Pose(robot_id="tcr-1", seq=412, stamp_ns=123_456_789_000, x_m=1.25, y_m=-0.5,
                   theta_rad=0.1, v_mps=0.3, omega_radps=-0.05, quality="rtk_fixed", tick=-1),
            m.Pose(robot_id="tcr-2", seq=3, stamp_ns=1, x_m=0.0, y_m=0.0, theta_rad=0.0, v_mps=0.0,
                   omega_radps=0.0, tick=17),
        ],
        m.Command: [
            m.AssignLeader(cmd_id=1, plan=plans[0]),
            m.AssignLeader(cmd_id=2, issued_by="operator", plan=plans[1]),
            m.ReplacePlan(cmd_id=3, plan=plans[2]),
            m.AssignFollower(cmd_id=4, parent_id="tcr-1", slot=slot),
            m.Stop(cmd_id=5, reason="operator stop"),
            m.Resume(cmd_id=6),
            m.Release(cmd_id=7),
        ],
        m.EStop: [
            m.EStop(engaged=True, reason="test", issued_by="supervisor", stamp_ns=5),
            m.EStop(engaged=False, issued_by="operator", stamp_ns=6),
        ],
        m.ClockTick: [m.ClockTick(tick=12, period_s=0.05)],
        m.StepDone: [m.StepDone(robot_id="tcr-3", tick=12)],
        m.Status: [
            m.Status(robot_id="tcr-2", mode="follower", role="follower", parent_id="tcr-1", slot=slot,
                     plan_id=None, error=(0.01, -0.02, 0.0), pose_age_s=0.03, faults=["stale_parent"],
                     rejected_messages=3, overruns=1, commands_received={"AssignFollower": 1},
                     stamp_ns=99, x_m=0.5, y_m=-1.0, theta_rad=0.2, latency_p50_us=150.0,
                     latency_p99_us=400.0, periods=800, step_p50_us=900.0, step_p99_us=2500.0,
                     jitter_p99_us=300.0, pose_to_command_p50_us=1000.0, pose_to_command_p99_us=3000.0,
                     quality="rtk_float", pose_std_m=0.02, commands_refused={"AssignLeader": 1}),
            m.Status(robot_id="tcr-1", mode="leader", role="leader", plan_id=7, stamp_ns=1),
        ],
        m.Request: [
            m.PlaceRequest(scenario_toml=_TOML),
            m.RecoverRequest(scenario_toml=_TOML),
            m.StopRequest(),
            m.EStopRequest(engaged=True, reason="x"),
            m.ResumeRequest(),
            m.StatusRequest(),
        ],
        m.Reply: [m.Reply(ok=True, message="status", data={"alive": ["tcr-1"], "tick": -1})],
    }
    if target not in out:
        raise ProtocolError(f"no templates for {target!r}")
    return out[target]


def _all_templates() -> list[m.Message]:
    return [t for tp in (m.Pose, m.Command, m.EStop, m.ClockTick, m.StepDone, m.Status, m.Request)
            for t in templates(tp)]


# --- family: random bytes ----------------------------------------------------------------------


def _length(rng: random.Random) -> int:
    r = rng.random()
    if r < 0.04:
        return 0
    if r < 0.08:
        return 1
    if r < 0.095:
        return rng.choice((CAP - 1, CAP, CAP + 1))
    if r < 0.10:
        return MIB
    if r < 0.75:
        return rng.randint(2, 64)
    return rng.randint(65, 4096)


def random_bytes(rng: random.Random) -> Iterator[bytes]:
    """Random bytes of random length (see the module doc); infinite."""
    while True:
        n = _length(rng)
        data = rng.randbytes(n)
        if n > 1 and rng.random() < 0.5:
            data = VERSION + data[1:]
        yield data


# --- family: one field mutated -----------------------------------------------------------------

_BIG_STR = "x" * MIB  # made once: every 1 MB string is this object
_BIG_LIST = [0] * MIB  # 1 MiB of positive fixints
_UNDER_CAP_STR = "y" * 60_000
_UNDER_CAP_LIST = [1e300] * 6_000  # 54 kB of float64
_DEEP_VALUE = msgspec.Raw(b"\x91" * 20_000 + b"\xc0")

_CHEAP: tuple[Callable[[random.Random], Any], ...] = (
    lambda r: "str", lambda r: "", lambda r: "tcr/1", lambda r: "x" * 65, lambda r: "\x00\n\x1b[2J",
    lambda r: [], lambda r: [1, 2, 3], lambda r: {}, lambda r: {"a": 1}, lambda r: True,
    lambda r: False, lambda r: None, lambda r: b"\x00\x01\x02", lambda r: msgspec.msgpack.Ext(1, b"\xff"),
    lambda r: msgspec.msgpack.Ext(-1, b"\xff" * 12),
    lambda r: math.nan, lambda r: math.inf, lambda r: -math.inf, lambda r: 1e308, lambda r: -1e308,
    lambda r: 5e-324, lambda r: -(2**63), lambda r: 2**63, lambda r: 2**64 - 1, lambda r: -1,
    lambda r: float(-(2**63) - 1), lambda r: float(2**64), lambda r: r.getrandbits(64) - 2**63,
    lambda r: "s" * r.randint(129, 5000), lambda r: [0.5] * r.randint(1001, 2000),
)
_BIG: tuple[Callable[[random.Random], Any], ...] = (
    lambda r: _UNDER_CAP_STR, lambda r: _UNDER_CAP_LIST, lambda r: _DEEP_VALUE,
)
_HUGE: tuple[Callable[[random.Random], Any], ...] = (lambda r: _BIG_STR, lambda r: _BIG_LIST)


def _bad_value(rng: random.Random) -> Any:
    """A value that is wrong somewhere (some are valid for some fields: the guard of
    :func:`hostile_stream` drops what turns out valid); 1 in 50 is 20-60 kB, 1 in 200 is 1 MB."""
    r = rng.random()
    tier = _HUGE if r < 0.005 else _BIG if r < 0.025 else _CHEAP
    return rng.choice(tier)(rng)


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every path (map keys and list indices) to a value inside ``value``."""
    out: list[tuple[Any, ...]] = []
    if isinstance(value, dict):
        for k, v in value.items():
            out.append((*prefix, k))
            out.extend(_paths(v, (*prefix, k)))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out.append((*prefix, i))
            out.extend(_paths(v, (*prefix, i)))
    return out


def _builtins(msg: m.Message) -> dict[str, Any]:
    """The msgpack map of ``msg`` as plain dicts and lists (tags included), every field present."""
    raw = msgspec.msgpack.decode(_ENC.encode(msg))
    assert isinstance(raw, dict)
    return raw


def _parent(tree: Any, path: tuple[Any, ...]) -> Any:
    for p in path[:-1]:
        tree = tree[p]
    return tree


def _encode(value: Any) -> bytes:
    return VERSION + _ENC.encode(value)


def _raw_map(items: Sequence[tuple[Any, Any]]) -> bytes:
    """A msgpack map from key/value pairs, duplicates and non-string keys allowed."""
    n = len(items)
    head = bytes([0x80 | n]) if n < 16 else b"\xde" + n.to_bytes(2, "big")
    return head + b"".join(_ENC.encode(k) + _ENC.encode(v) for k, v in items)


def mutated_field(rng: random.Random, pool: Sequence[m.Message]) -> Iterator[bytes]:
    """A template from ``pool`` with one thing wrong (see the module doc); infinite."""
    while True:
        tree = _builtins(rng.choice(pool))
        op = rng.random()
        if op < 0.06:  # a duplicate key: the first copy valid, the second hostile (or vice versa)
            k = rng.choice(list(tree))
            dup: list[tuple[Any, Any]] = list(tree.items())
            dup.insert(rng.randrange(len(dup) + 1), (k, _bad_value(rng)))
            yield VERSION + _raw_map(dup)
            continue
        if op < 0.09:  # a key that is not a string
            items: list[tuple[Any, Any]] = list(tree.items())
            items.insert(rng.randrange(len(items) + 1), (rng.choice((0, -1, 2**64 - 1, 1.5, None, True, b"k")), 1))
            yield VERSION + _raw_map(items)
            continue
        path = rng.choice(_paths(tree))
        parent = _parent(tree, path)
        if op < 0.17 and isinstance(parent, dict):
            del parent[path[-1]]  # a required field missing (or a defaulted one: the guard decides)
        else:
            parent[path[-1]] = _bad_value(rng)
        yield _encode(tree)


# --- family: truncated -------------------------------------------------------------------------


def truncated(pool: Sequence[m.Message]) -> Iterator[bytes]:
    """Every strict prefix of every template's payload, shortest first, template after template,
    then again; infinite (deterministic: no randomness needed)."""
    payloads = [codec.encode(t) for t in pool]
    while True:
        for p in payloads:
            for n in range(len(p)):
                yield p[:n]


# --- family: deep nesting ----------------------------------------------------------------------


def _nest(rng: random.Random, depth: int) -> bytes:
    style = rng.randrange(3)
    if style == 0:
        return b"\x91" * depth + b"\xc0"  # [[[...nil...]]]
    if style == 1:
        return b"\x81\xa0" * depth + b"\xc0"  # {"": {"": ...}} (2 bytes a level)
    # mixed: arrays, maps, 2-arrays with a nil first, in a random pattern of 16 levels, repeated
    unit = (b"\x91", b"\x81\xa0", b"\x92\xc0")
    pattern = b"".join(rng.choice(unit) for _ in range(16))
    return pattern * (depth // 16 + 1) + b"\xc0"


def _depth(rng: random.Random) -> int:
    r = rng.random()
    if r < 0.02:
        return 200_000  # over the cap
    if r < 0.10:
        return rng.randint(40_000, 65_000)
    if r < 0.30:
        return rng.randint(20_000, 40_000)
    return rng.randint(10_000, 12_000)


def deep_nesting(rng: random.Random, pool: Sequence[m.Message]) -> Iterator[bytes]:
    """Deeply nested msgpack, 10,000 to 65,000 levels (mostly 10,000-12,000; 1 in 50: 200,000,
    over the cap), at the top, as a known field's value, as an unknown field's value or inside a list; infinite."""
    while True:
        deep = _nest(rng, _depth(rng))
        where = rng.randrange(4)
        if where == 0:
            yield VERSION + deep
            continue
        tree = _builtins(rng.choice(pool))
        if where == 1:
            k = rng.choice(list(tree))
            tree[k] = msgspec.Raw(deep)
        elif where == 2:
            tree["zz_unknown"] = msgspec.Raw(deep)
        else:
            lists = [p for p in _paths(tree) if isinstance(_parent(tree, p), list)]
            if lists:
                p = rng.choice(lists)
                _parent(tree, p)[p[-1]] = msgspec.Raw(deep)
            else:
                tree["zz_list"] = [msgspec.Raw(deep)]
        yield _encode(tree)


# --- family: unknown tags ----------------------------------------------------------------------

_TAGS = ("nope", "", "ASSIGN_LEADER", "assign_leader\x00", "assign_leader ", "estop", "place\n",
         "status" * 1000, "\u0430ssign_leader")  # the last: a Cyrillic a
_LITERALS = ("gps2", "RTK_FIXED", "", "leader ", "none\x00", "z" * 5000)


def unknown_tag(rng: random.Random, pool: Sequence[m.Message]) -> Iterator[bytes]:
    """A template whose union tag (``type`` / ``kind``, at any depth) or Literal field (``quality``,
    ``mode``, ``role``) has an unknown value, a wrong type or is missing; infinite."""
    while True:
        tree = _builtins(rng.choice(pool))
        spots = [p for p in _paths(tree) if p[-1] in ("type", "kind", "quality", "mode", "role")]
        if not spots:  # no tag in this type: give it one it does not know, and break a field
            tree["type"] = rng.choice(_TAGS)
            k = rng.choice([k for k in tree if k != "type"])
            tree[k] = _bad_value(rng)
            yield _encode(tree)
            continue
        p = rng.choice(spots)
        parent = _parent(tree, p)
        r = rng.random()
        if r < 0.1:
            del parent[p[-1]]
        elif r < 0.2:
            parent[p[-1]] = rng.choice((0, None, [], {}, True, 1.5, b"place"))
        else:
            parent[p[-1]] = rng.choice(_TAGS if p[-1] in ("type", "kind") else _LITERALS)
        yield _encode(tree)


# --- family: wrong schema version --------------------------------------------------------------


def bad_version(rng: random.Random, pool: Sequence[m.Message]) -> Iterator[bytes]:
    """A valid body behind a version byte other than ``SCHEMA_VERSION``, or a bare body; infinite."""
    while True:
        body = codec.encode(rng.choice(pool))[1:]
        r = rng.random()
        if r < 0.2:
            yield body  # a bare msgpack map: byte 0 is a map header
        else:
            v = rng.choice((0, 2, 3, 0x7F, 0x80, 0xC1, 0xFF, rng.randrange(2, 256)))
            yield bytes([v]) + body


# --- family: another message type --------------------------------------------------------------


def cross_type(rng: random.Random, target: Any) -> Iterator[bytes]:
    """A valid message of a type other than ``target``, as is or with the version byte stripped;
    infinite (the guard drops what ``target`` happens to accept, e.g. a Pose with tick >= 0 is a
    valid StepDone)."""
    own = {type(t) for t in templates(target)}
    others = [t for t in _all_templates() if type(t) not in own] or _all_templates()
    while True:
        yield codec.encode(rng.choice(others))


# --- hostile key chunks ------------------------------------------------------------------------

_ODD = (
    "tcr.1", "tcr 1", "tcr-1 ", " tcr-1", "tcr\u20101", "\uff54\uff43\uff52-1", "tcr-1\x00", "\x00",
    "\n", "\t", "..", ".", ":", "@", "%2F", "a%b", "!", "&", "=", ",", ";", "'", '"', "\\", "<x>",
    "\u00f1", "\U0001f600", "\u202etcr-1", "\u200b", "\x7f", "\x1b[2J", "\ufeff",
)


def hostile_ids(rng: random.Random, *, wildcards: bool = False, distinct: int = 512) -> Iterator[str]:
    """Key chunks that Zenoh accepts (no ``/``, ``?``, ``#``, ``$``, no ``*`` inside a chunk, not
    empty) and that are not robot ids: odd characters, look-alikes, over 64 characters. With
    ``wildcards``, now and then the chunk ``*`` or ``**`` (which *match* every id: only for
    liveliness tokens, never for puts). At most ``distinct`` + 38 different chunks (0: a random 32-bit suffix, nearly every chunk new: every Zenoh node on the way
    keeps a resource per key it has seen, so that is a key-cardinality attack of its own); infinite.
    """
    while True:
        r = rng.random()
        if wildcards and r < 0.02:
            s = rng.choice(("*", "**"))
        elif r < 0.10:
            s = "a" * rng.choice((65, 100, 1000, 10_000))
        elif r < 0.55:
            s = rng.choice(_ODD)
        else:
            i = rng.getrandbits(32) if distinct <= 0 else rng.randrange(distinct)
            s = f"{_ODD[i % len(_ODD)]}{i:08x}"
        if s not in ("*", "**"):
            try:
                keys.validate_id("id", s)
            except ProtocolError:
                pass
            else:  # pragma: no cover - every _ODD entry has a character outside the id alphabet
                continue
        yield s


# --- stale poses -------------------------------------------------------------------------------


@dataclass
class StalePoses:
    """Valid Poses of a real robot that a follower must ignore (newest by ``seq`` wins).

    ``observe(payload)`` records a real pose of the robot (its encoded payload, e.g. from its pose
    queryable); ``next(rng)`` gives one of: ``replay`` (the exact bytes of an older pose),
    ``duplicate`` (the newest again, same ``seq``) or ``reorder`` (the newest's values with
    ``seq`` 1 to 3 lower: a late packet). None before two poses were observed.
    """

    keep: int = 400
    history: list[tuple[bytes, m.Pose]] = field(default_factory=list)
    kinds: Counter[str] = field(default_factory=Counter)
    _dec: codec.Decoder[m.Pose] = field(default_factory=lambda: codec.Decoder(m.Pose))

    def observe(self, payload: bytes) -> bool:
        pose = self._dec.try_decode(payload)
        if pose is None or (self.history and pose.seq <= self.history[-1][1].seq):
            return False
        self.history.append((bytes(payload), pose))
        del self.history[: -self.keep]
        return True

    def next(self, rng: random.Random) -> bytes | None:
        if len(self.history) < 2:
            return None
        r = rng.random()
        newest = self.history[-1][1]
        if r < 0.5:
            self.kinds["replay"] += 1
            return rng.choice(self.history[:-1])[0]
        if r < 0.7:
            self.kinds["duplicate"] += 1
            return self.history[-1][0]
        self.kinds["reorder"] += 1
        late = msgspec.structs.replace(newest, seq=max(0, newest.seq - rng.randint(1, 3)))
        return codec.encode(late)


# --- the mix -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Hostile:
    """One payload and the family it comes from."""

    family: str
    payload: bytes


class HostileStream:
    """An infinite, reproducible mix of the families for ``target`` (see :func:`hostile_stream`).

    ``produced`` counts what was yielded per family; ``dropped`` what the guard held back (valid
    for ``target``) per family; ``stale`` (a :class:`StalePoses`, optional) adds the
    ``stale_pose`` family at ``stale_share`` of the payloads once it has observed poses.
    """

    def __init__(
        self, target: Any, seed: int | str, *, guard: bool = True, stale: StalePoses | None = None,
        stale_share: float = 0.1, families: Sequence[str] = FAMILIES,
    ) -> None:
        unknown = [f for f in families if f not in FAMILIES]
        if unknown:
            raise ProtocolError(f"unknown payload families {unknown} (expected some of {', '.join(FAMILIES)})")
        self.target = target
        self.rng = random.Random(f"tcr-fuzz:{seed}")
        pool = templates(target)
        makers: dict[str, Iterator[bytes]] = {
            "random_bytes": random_bytes(random.Random(f"{seed}:random_bytes")),
            "mutated_field": mutated_field(random.Random(f"{seed}:mutated_field"), pool),
            "truncated": truncated(pool),
            "deep_nesting": deep_nesting(random.Random(f"{seed}:deep_nesting"), pool),
            "unknown_tag": unknown_tag(random.Random(f"{seed}:unknown_tag"), pool),
            "bad_version": bad_version(random.Random(f"{seed}:bad_version"), pool),
            "cross_type": cross_type(random.Random(f"{seed}:cross_type"), target),
        }
        self._makers = [(f, makers[f]) for f in families]
        self._guard = msgspec.msgpack.Decoder(target) if guard else None
        self.stale = stale
        self.stale_share = stale_share
        self.produced: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()

    def _valid(self, payload: bytes) -> bool:
        """Would this build's receivers accept ``payload``? (The same checks as the codec.)"""
        if self._guard is None or not payload or len(payload) > CAP or payload[0] != codec.SCHEMA_VERSION:
            return False
        try:
            self._guard.decode(payload[1:])
        except (msgspec.DecodeError, msgspec.ValidationError, RecursionError):
            return False
        return True

    def __iter__(self) -> Iterator[Hostile]:
        return self

    def __next__(self) -> Hostile:
        if self.stale is not None and self.rng.random() < self.stale_share:
            p = self.stale.next(self.rng)
            if p is not None:
                self.produced["stale_pose"] += 1
                return Hostile("stale_pose", p)
        while True:
            family, gen = self._makers[self.rng.randrange(len(self._makers))]
            p = next(gen)
            if self._valid(p):
                self.dropped[family] += 1
                continue
            self.produced[family] += 1
            return Hostile(family, p)


def hostile_stream(
    target: Any, seed: int | str, *, guard: bool = True, stale: StalePoses | None = None,
    stale_share: float = 0.1, families: Sequence[str] = FAMILIES,
) -> HostileStream:
    """Hostile payloads for a key that carries ``target`` (a Struct type or tagged union of
    :mod:`protocols.messages`), the families drawn uniformly; reproducible from ``seed``.

    With ``guard`` (the default) nothing the receivers would accept is yielded (apart from the
    ``stale_pose`` family of ``stale``, valid by design)."""
    return HostileStream(target, seed, guard=guard, stale=stale, stale_share=stale_share, families=families)
