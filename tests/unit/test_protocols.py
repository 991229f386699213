"""The wire: messages, codec and key expressions (protocols/).

Pure and fast: no sockets, no sleeps. Property tests (Hypothesis) for the round trips and for
garbage; tables for the one-line error messages.
"""

from __future__ import annotations

import ast
import inspect
import math
import sys
from pathlib import Path
from typing import Annotated, Any

import msgspec
import msgspec.inspect
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import protocols
from protocols import (
    MAX_PAYLOAD_BYTES,
    SCHEMA_VERSION,
    AssignFollower,
    AssignLeader,
    ClockTick,
    Command,
    Decoder,
    EStop,
    EStopRequest,
    LinePath,
    Message,
    PlaceRequest,
    Plan,
    PolylinePath,
    Pose,
    ProtocolError,
    QuinticPath,
    RecoverRequest,
    Release,
    ReplacePlan,
    Reply,
    Request,
    Resume,
    ResumeRequest,
    SCurveSpeed,
    Slot,
    Status,
    StatusRequest,
    StepDone,
    Stop,
    StopRequest,
    TrapezoidSpeed,
    encode,
)
from protocols import keys

FAST = settings(max_examples=40, deadline=None, database=None)
FUZZ = settings(
    max_examples=150, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)

I63 = 2**63 - 1

# --- strategies -----------------------------------------------------------------------------------


def fl(lo: float, hi: float, *, open_lo: bool = False) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, exclude_min=open_lo, allow_nan=False, allow_infinity=False)


ids = st.from_regex(r"\A[A-Za-z0-9_-]{1,64}\Z")
counts = st.integers(0, I63)
text = st.text(max_size=20)
coord = fl(-1e7, 1e7)
point = st.tuples(coord, coord)

slots = st.builds(
    Slot, rho_m=fl(0, 1000, open_lo=True), psi_rad=fl(-100, 100), beta_rad=fl(-100, 100)
)
paths = st.one_of(
    st.builds(LinePath, goal_xy=point),
    st.builds(
        QuinticPath,
        length_m=fl(0, 1e7, open_lo=True),
        offset_m=coord,
        lead_in_m=fl(0, 1e7),
        lead_out_m=fl(0, 1e7),
    ),
    st.builds(
        PolylinePath,
        points=st.lists(point, min_size=1, max_size=8),
        corner_radius_m=fl(0, 1e3, open_lo=True),
    ),
)
speeds = st.one_of(
    st.builds(
        TrapezoidSpeed,
        cruise_mps=fl(0, 10, open_lo=True),
        accel_mps2=fl(0, 100, open_lo=True),
        decel_mps2=st.none() | fl(0, 100, open_lo=True),
    ),
    st.builds(
        SCurveSpeed,
        cruise_mps=fl(0, 10, open_lo=True),
        accel_mps2=fl(0, 100, open_lo=True),
        jerk_mps3=fl(0, 1e4, open_lo=True),
    ),
)
plans = st.builds(
    Plan,
    plan_id=counts,
    start_pose=st.tuples(coord, coord, fl(-1e3, 1e3)),
    path=paths,
    speed=speeds,
    start_delay_s=fl(0, 86400),
)
poses = st.builds(
    Pose,
    robot_id=ids,
    seq=counts,
    stamp_ns=counts,
    x_m=coord,
    y_m=coord,
    theta_rad=fl(-1e3, 1e3),
    v_mps=fl(-10, 10),
    omega_radps=fl(-10, 10),
    quality=st.sampled_from(
        ["sim", "rtk_fixed", "rtk_float", "dgps", "gps", "dead_reckoning", "none"]
    ),
    tick=st.integers(-1, I63),
)
command_fields = {"cmd_id": counts, "issued_by": text}
commands = st.one_of(
    st.builds(AssignLeader, plan=plans, **command_fields),
    st.builds(AssignFollower, parent_id=ids, slot=slots, **command_fields),
    st.builds(ReplacePlan, plan=plans, **command_fields),
    st.builds(Stop, reason=text, **command_fields),
    st.builds(Resume, **command_fields),
    st.builds(Release, **command_fields),
)
statuses = st.builds(
    Status,
    robot_id=ids,
    mode=st.sampled_from(["idle", "leader", "follower", "stopping", "stopped", "estop"]),
    role=st.sampled_from(["none", "leader", "follower"]),
    parent_id=st.none() | ids,
    slot=st.none() | slots,
    plan_id=st.none() | counts,
    error=st.none() | st.tuples(coord, coord, coord),
    pose_age_s=st.none() | fl(0, 1e6),
    faults=st.lists(st.text(min_size=1, max_size=10), max_size=5),
    rejected_messages=counts,
    overruns=counts,
    commands_received=st.dictionaries(
        st.sampled_from(["assign_leader", "stop", "resume", "release"]), counts, max_size=4
    ),
    stamp_ns=counts,
)
requests = st.one_of(
    st.builds(PlaceRequest, scenario_toml=st.text(max_size=200)),
    st.builds(RecoverRequest),
    st.builds(StopRequest),
    st.builds(EStopRequest, engaged=st.booleans(), reason=text),
    st.builds(ResumeRequest),
    st.builds(StatusRequest),
)
# msgpack values that decode back to equal Python values (no tuples, no NaN)
msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | fl(-1e300, 1e300)
    | st.text(max_size=10)
    | st.binary(max_size=10),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=12,
)
replies = st.builds(
    Reply,
    ok=st.booleans(),
    message=st.text(max_size=80),
    data=st.dictionaries(st.text(max_size=8), msgpack_values, max_size=4),
)

STRATEGIES: dict[type, st.SearchStrategy[Any]] = {
    Pose: poses,
    Slot: slots,
    LinePath: paths.filter(lambda p: isinstance(p, LinePath)),
    QuinticPath: paths.filter(lambda p: isinstance(p, QuinticPath)),
    PolylinePath: paths.filter(lambda p: isinstance(p, PolylinePath)),
    TrapezoidSpeed: speeds.filter(lambda s: isinstance(s, TrapezoidSpeed)),
    SCurveSpeed: speeds.filter(lambda s: isinstance(s, SCurveSpeed)),
    Plan: plans,
    AssignLeader: st.builds(AssignLeader, plan=plans, **command_fields),
    AssignFollower: st.builds(AssignFollower, parent_id=ids, slot=slots, **command_fields),
    ReplacePlan: st.builds(ReplacePlan, plan=plans, **command_fields),
    Stop: st.builds(Stop, reason=text, **command_fields),
    Resume: st.builds(Resume, **command_fields),
    Release: st.builds(Release, **command_fields),
    EStop: st.builds(EStop, engaged=st.booleans(), reason=text, issued_by=text, stamp_ns=counts),
    ClockTick: st.builds(ClockTick, tick=counts, period_s=fl(0, 10, open_lo=True)),
    StepDone: st.builds(StepDone, robot_id=ids, tick=counts),
    Status: statuses,
    PlaceRequest: st.builds(PlaceRequest, scenario_toml=st.text(max_size=200)),
    RecoverRequest: st.builds(RecoverRequest),
    StopRequest: st.builds(StopRequest),
    EStopRequest: st.builds(EStopRequest, engaged=st.booleans(), reason=text),
    ResumeRequest: st.builds(ResumeRequest),
    StatusRequest: st.builds(StatusRequest),
    Reply: replies,
}


def concrete_messages() -> list[type]:
    """Every public, concrete message type (subclasses of Message that are not private bases)."""
    found: list[type] = []
    todo = list(Message.__subclasses__())
    while todo:
        cls = todo.pop()
        todo.extend(cls.__subclasses__())
        if not cls.__name__.startswith("_"):
            found.append(cls)
    return sorted(found, key=lambda c: c.__name__)


def raw(obj: Any, version: int = SCHEMA_VERSION) -> bytes:
    """A payload built by hand: the version byte and msgpack of any value."""
    return bytes([version]) + msgspec.msgpack.encode(obj)


def as_dict(msg: Message) -> dict[str, Any]:
    """A message as the plain msgpack map its payload carries (tags included)."""
    return msgspec.msgpack.decode(msgspec.msgpack.encode(msg))


POSE = Pose(
    robot_id="tcr-01", seq=7, stamp_ns=123, x_m=1.5, y_m=-2.0, theta_rad=0.3, v_mps=0.8,
    omega_radps=-0.1, quality="rtk_fixed", tick=4,
)  # fmt: skip
PLAN = Plan(
    plan_id=3,
    start_pose=(0.0, 0.0, 0.0),
    path=QuinticPath(length_m=30.0, offset_m=3.5),
    speed=TrapezoidSpeed(cruise_mps=1.0, accel_mps2=0.5),
)


# --- the shape of the messages --------------------------------------------------------------------


def test_every_message_type_has_a_strategy() -> None:
    assert set(concrete_messages()) == set(STRATEGIES)


@pytest.mark.parametrize("cls", concrete_messages(), ids=lambda c: c.__name__)
def test_messages_are_frozen_keyword_only_and_tolerant(cls: type) -> None:
    config = cls.__struct_config__
    assert config.frozen
    assert not config.forbid_unknown_fields
    assert not config.array_like
    params = inspect.signature(cls).parameters.values()
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in params)


def _numbers(info: Any, path: str) -> list[tuple[str, Any]]:
    """Every int and float type reachable from a msgspec.inspect type, with its path."""
    if isinstance(info, (msgspec.inspect.FloatType, msgspec.inspect.IntType)):
        return [(path, info)]
    if isinstance(info, msgspec.inspect.StructType):
        return [n for f in info.fields for n in _numbers(f.type, f"{path}.{f.name}")]
    if isinstance(info, msgspec.inspect.UnionType):
        return [n for t in info.types for n in _numbers(t, path)]
    if isinstance(info, (msgspec.inspect.ListType, msgspec.inspect.VarTupleType)):
        return _numbers(info.item_type, f"{path}[]")
    if isinstance(info, msgspec.inspect.TupleType):
        return [n for i, t in enumerate(info.item_types) for n in _numbers(t, f"{path}[{i}]")]
    if isinstance(info, msgspec.inspect.DictType):
        return _numbers(info.key_type, f"{path}{{key}}") + _numbers(info.value_type, f"{path}{{}}")
    return []


@pytest.mark.parametrize("cls", concrete_messages(), ids=lambda c: c.__name__)
def test_every_number_has_both_bounds(cls: type) -> None:
    for path, info in _numbers(msgspec.inspect.type_info(cls), cls.__name__):
        assert info.ge is not None or info.gt is not None, f"{path}: no lower bound"
        assert info.le is not None or info.lt is not None, f"{path}: no upper bound"


def test_msgspec_rejects_nan_and_inf_with_both_bounds() -> None:
    """The premise of the bounds: with a lower and an upper bound, msgspec rejects NaN and both
    infinities, so no __post_init__ finiteness check is needed. One bound is not enough."""

    class Both(msgspec.Struct):
        value: Annotated[float, msgspec.Meta(ge=-1, le=1)]

    class LowerOnly(msgspec.Struct):
        value: Annotated[float, msgspec.Meta(ge=-1)]

    both = msgspec.msgpack.Decoder(Both)
    for bad in (math.nan, -math.nan, math.inf, -math.inf):
        with pytest.raises(msgspec.ValidationError):
            both.decode(msgspec.msgpack.encode({"value": bad}))
    assert both.decode(msgspec.msgpack.encode({"value": 1.0})).value == 1.0
    lower_only = msgspec.msgpack.Decoder(LowerOnly)
    assert lower_only.decode(msgspec.msgpack.encode({"value": math.inf})).value == math.inf


def test_tags_are_the_documented_ones() -> None:
    def tags(union: Any) -> list[str]:
        return [t.__struct_config__.tag for t in union.__args__]

    assert tags(Command) == [
        "assign_leader", "assign_follower", "replace_plan", "stop", "resume", "release"
    ]  # fmt: skip
    assert tags(Request) == ["place", "recover", "stop", "estop", "resume", "status"]
    assert {t.__struct_config__.tag_field for t in Command.__args__} == {"type"}
    assert {t.__struct_config__.tag_field for t in Request.__args__} == {"type"}
    assert as_dict(PLAN)["path"]["kind"] == "quintic"
    assert as_dict(PLAN)["speed"]["kind"] == "trapezoid"


# --- round trips -------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", list(STRATEGIES), ids=lambda c: c.__name__)
@FAST
@given(data=st.data())
def test_round_trip_is_exact(cls: type, data: st.DataObject) -> None:
    msg = data.draw(STRATEGIES[cls])
    payload = encode(msg)
    assert isinstance(payload, bytes)
    assert payload[0] == SCHEMA_VERSION
    back = Decoder(cls).decode(payload)
    assert back == msg
    assert type(back) is type(msg)
    assert encode(back) == payload


@FAST
@given(cmd=commands)
def test_commands_round_trip_through_the_union(cmd: Any) -> None:
    decoder: Decoder[Command] = Decoder(Command)
    assert decoder.decode(encode(cmd)) == cmd
    match decoder.decode(encode(cmd)):  # dispatch as the agent does
        case AssignLeader(plan=plan) | ReplacePlan(plan=plan):
            assert isinstance(plan, Plan)
        case AssignFollower(parent_id=parent, slot=slot):
            assert keys.validate_id("robot id", parent) == parent
            assert isinstance(slot, Slot)
        case Stop() | Resume() | Release():
            pass
        case other:
            pytest.fail(f"unexpected command {other!r}")


@FAST
@given(req=requests)
def test_requests_round_trip_through_the_union(req: Any) -> None:
    assert Decoder(Request).decode(encode(req)) == req


def test_a_pose_payload_is_small() -> None:
    assert len(encode(POSE)) < 160


def test_decode_accepts_bytearray_and_memoryview() -> None:
    payload = encode(POSE)
    decoder = Decoder(Pose)
    assert decoder.decode(bytearray(payload)) == POSE
    assert decoder.decode(memoryview(payload)) == POSE
    assert decoder.decode(memoryview(b"xx" + payload)[2:]) == POSE


# --- schema evolution ---------------------------------------------------------------------------


def test_unknown_fields_are_tolerated() -> None:
    """A newer agent's extra fields, top-level and nested, are ignored by this build."""
    pose = as_dict(POSE) | {"covariance": [[1.0, 0.0], [0.0, 1.0]], "future": {"a": 1}}
    assert Decoder(Pose).decode(raw(pose)) == POSE
    cmd = AssignFollower(cmd_id=1, parent_id="lead", slot=Slot(rho_m=2, psi_rad=3, beta_rad=0))
    wire = as_dict(cmd)
    wire["slot"]["rho_rate_mps"] = 0.1
    wire["priority"] = "high"
    assert Decoder(Command).decode(raw(wire)) == cmd
    plan = as_dict(AssignLeader(cmd_id=2, plan=PLAN))
    plan["plan"]["path"]["smoothing"] = 0.3
    assert Decoder(Command).decode(raw(plan)) == AssignLeader(cmd_id=2, plan=PLAN)


def test_missing_fields_with_defaults_decode() -> None:
    """An older agent's message, without the fields added later, decodes with their defaults."""
    old_pose = {k: v for k, v in as_dict(POSE).items() if k not in ("quality", "tick")}
    pose = Decoder(Pose).decode(raw(old_pose))
    assert (pose.quality, pose.tick) == ("sim", -1)
    old_status = {"robot_id": "r1", "mode": "idle", "role": "none", "stamp_ns": 5}
    status = Decoder(Status).decode(raw(old_status))
    assert status == Status(robot_id="r1", mode="idle", role="none", stamp_ns=5)
    assert (status.faults, status.commands_received, status.slot) == ([], {}, None)
    stop = Decoder(Command).decode(raw({"type": "stop", "cmd_id": 9}))
    assert stop == Stop(cmd_id=9, issued_by="supervisor", reason="")
    assert Decoder(Reply).decode(raw({"ok": True, "message": "placed"})).data == {}


def test_mutable_defaults_are_not_shared() -> None:
    a = Status(robot_id="a", mode="idle", role="none", stamp_ns=0)
    b = Status(robot_id="b", mode="idle", role="none", stamp_ns=0)
    a.faults.append("x")
    assert b.faults == []


# --- rejection: a table of bad payloads and the line each one gives ------------------------------

_POSE = as_dict(POSE)
_LEADER = as_dict(AssignLeader(cmd_id=1, plan=PLAN))


def _with(base: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    """A deep copy of ``base`` with the value at dotted ``path`` replaced (or deleted)."""
    copy = msgspec.msgpack.decode(msgspec.msgpack.encode(base))
    *parents, last = path.split(".")
    target = copy
    for part in parents:
        target = target[int(part)] if isinstance(target, list) else target[part]
    if value is _DELETE:
        del target[last]
    elif isinstance(target, list):
        target[int(last)] = value
    else:
        target[last] = value
    return copy


_DELETE = object()
HUGE = raw({"type": "place", "scenario_toml": "x" * MAX_PAYLOAD_BYTES})
DEEP = b"\x91" * 10_000 + b"\xc0"  # 10,000 nested one-element arrays around a nil

BAD: list[tuple[str, Any, bytes, str]] = [
    ("nan", Pose, raw(_with(_POSE, "v_mps", math.nan)), "pose.v_mps: expected float >= -10.0, got nan"),
    ("inf", Pose, raw(_with(_POSE, "x_m", math.inf)), "pose.x_m: expected float <= 10000000.0, got inf"),
    ("-inf", Pose, raw(_with(_POSE, "theta_rad", -math.inf)), "pose.theta_rad: expected float >= -1000.0, got -inf"),
    ("out of range", Pose, raw(_with(_POSE, "omega_radps", 10.5)), "pose.omega_radps: expected float <= 10.0, got 10.5"),
    ("negative seq", Pose, raw(_with(_POSE, "seq", -1)), "pose.seq: expected int >= 0, got -1"),
    ("seq 2**63", Pose, raw(_with(_POSE, "seq", 2**63)), "pose.seq: expected int <= 9223372036854775807"),
    ("tick below -1", Pose, raw(_with(_POSE, "tick", -2)), "pose.tick: expected int >= -1, got -2"),
    ("wrong type", Pose, raw(_with(_POSE, "x_m", "1.5")), "pose.x_m: expected float, got str"),
    ("bool for float", Pose, raw(_with(_POSE, "y_m", True)), "pose.y_m: expected float, got bool"),
    ("bad robot id", Pose, raw(_with(_POSE, "robot_id", "a/b")), "pose.robot_id: expected str matching regex"),
    ("wildcard id", Pose, raw(_with(_POSE, "robot_id", "*")), "pose.robot_id: expected str matching regex"),
    ("bad literal", Pose, raw(_with(_POSE, "quality", "rtk")), "pose.quality: invalid enum value 'rtk' (expected one of"),
    ("missing field", Pose, raw(_with(_POSE, "robot_id", _DELETE)), "pose.robot_id: missing required field"),
    ("not a map", Pose, raw([1, 2, 3]), "pose: expected object, got array"),
    ("wrong tag", Command, raw(_with(_LEADER, "type", "self_destruct")), "command.type: invalid value 'self_destruct' (expected one of 'assign_leader', 'assign_follower', 'replace_plan', 'stop', 'resume', 'release')"),
    ("no tag", Command, raw(_with(_LEADER, "type", _DELETE)), "command.type: missing required field"),
    ("tag of another type", Pose, raw(_LEADER), "pose.robot_id: missing required field"),
    ("nested tag", Command, raw(_with(_LEADER, "plan.path.kind", "spiral")), "command.plan.path.kind: invalid value 'spiral' (expected one of 'line', 'quintic', 'polyline')"),
    ("nested bound", Command, raw(_with(_LEADER, "plan.speed.cruise_mps", 0.0)), "command.plan.speed.cruise_mps: expected float > 0.0, got 0.0"),
    ("nan in a tuple", Command, raw(_with(_LEADER, "plan.start_pose.2", math.nan)), "command.plan.start_pose[2]: expected float >= -1000.0, got nan"),
    ("short tuple", Command, raw(_with(_LEADER, "plan.start_pose", [0.0, 0.0])), "command.plan.start_pose: expected array of length 3, got 2"),
    ("empty polyline", Command, raw(_with(_LEADER, "plan.path", {"kind": "polyline", "points": []})), "command.plan.path.points: expected array of length >= 1"),
    ("long polyline", Command, raw(_with(_LEADER, "plan.path", {"kind": "polyline", "points": [[1.0, 2.0]] * 1001})), "command.plan.path.points: expected array of length <= 1000"),
    ("negative cmd id", Command, raw({"type": "stop", "cmd_id": -5}), "command.cmd_id: expected int >= 0, got -5"),
    ("bool not int", Command, raw({"type": "stop", "cmd_id": True}), "command.cmd_id: expected int, got bool"),
    ("int not bool", EStop, raw({"engaged": 1, "issued_by": "op", "stamp_ns": 0}), "estop.engaged: expected bool, got int"),
    ("zero period", ClockTick, raw({"tick": 0, "period_s": 0.0}), "clock_tick.period_s: expected float > 0.0, got 0.0"),
    ("bad mode", Status, raw({"robot_id": "a", "mode": "flying", "role": "none", "stamp_ns": 0}), "status.mode: invalid enum value 'flying'"),
    ("bad dict key", Status, raw({"robot_id": "a", "mode": "idle", "role": "none", "stamp_ns": 0, "commands_received": {1: 2}}), "status.commands_received: expected str, got int (in a key)"),
    ("empty fault", Status, raw({"robot_id": "a", "mode": "idle", "role": "none", "stamp_ns": 0, "faults": [""]}), "status.faults[0]: expected str of length >= 1"),
    ("wrong request", Request, raw({"type": "launch"}), "request.type: invalid value 'launch' (expected one of 'place', 'recover', 'stop', 'estop', 'resume', 'status')"),
    ("wrong version", Pose, bytes([7]) + encode(POSE)[1:], "pose: schema version 7, this build speaks 1"),
    ("no version byte", Pose, encode(POSE)[1:], "pose: schema version 138, this build speaks 1 (a bare msgpack map?"),
    ("empty", Pose, b"", "pose: empty payload"),
    ("truncated", Pose, encode(POSE)[:-3], "pose: truncated payload"),
    ("version byte only", Pose, bytes([SCHEMA_VERSION]), "pose: truncated payload (1 bytes)"),
    ("trailing bytes", Pose, encode(POSE) + b"\x00", f"pose: malformed msgpack: trailing characters (byte {len(encode(POSE))})"),
    ("bad utf-8", Pose, raw(_POSE).replace(b"tcr-01", b"tcr-\xff\xfe"), "pose: invalid UTF-8 encoded string"),
    ("huge", PlaceRequest, HUGE, f"place_request: payload of {len(HUGE)} bytes exceeds the {MAX_PAYLOAD_BYTES}-byte cap"),
    ("deep arrays", Pose, bytes([SCHEMA_VERSION]) + DEEP, "pose: expected object, got array"),
    ("deep in a list", Status, raw({"robot_id": "a", "mode": "idle", "role": "none", "stamp_ns": 0})[:-1] + b"\xa6faults" + DEEP, "status"),
    ("deep in free data", Reply, bytes([SCHEMA_VERSION]) + b"\x83\xa2ok\xc3\xa7message\xa0\xa4data\x81\xa1k" + DEEP, "reply: nested too deeply"),
    ("deep maps in free data", Reply, bytes([SCHEMA_VERSION]) + b"\x83\xa2ok\xc3\xa7message\xa0\xa4data" + b"\x81\xa1k" * 10_000 + b"\xc0", "reply: nested too deeply"),
]  # fmt: skip


@pytest.mark.parametrize(("tp", "payload", "expected"), [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_payloads_give_one_line_naming_the_fault(tp: Any, payload: bytes, expected: str) -> None:
    decoder: Decoder[Any] = Decoder(tp)
    with pytest.raises(ProtocolError) as info:
        decoder.decode(payload)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(expected), message
    assert decoder.rejected == 0  # decode raises; only try_decode counts

    assert decoder.try_decode(payload) is None
    assert decoder.try_decode(payload) is None
    assert decoder.rejected == 2
    assert decoder.last_error == message


def test_try_decode_counts_only_rejections() -> None:
    decoder = Decoder(Pose)
    assert decoder.try_decode(encode(POSE)) == POSE
    assert (decoder.rejected, decoder.last_error) == (0, None)
    assert decoder.try_decode(b"\x01\xc0") is None
    assert decoder.try_decode(encode(POSE)) == POSE
    assert decoder.rejected == 1
    assert decoder.last_error == "pose: expected object, got None"


def test_decode_refuses_what_is_not_bytes() -> None:
    decoder = Decoder(Pose)
    with pytest.raises(ProtocolError, match=r"^pose: expected bytes, got str$"):
        decoder.decode("hello")  # type: ignore[arg-type]
    assert decoder.try_decode(None) is None  # type: ignore[arg-type]
    assert decoder.last_error == "pose: expected bytes, got NoneType"


def test_the_cap_is_a_decoder_setting() -> None:
    payload = encode(POSE)
    with pytest.raises(ProtocolError, match="exceeds the 50-byte cap"):
        Decoder(Pose, max_bytes=50).decode(payload)
    assert Decoder(Pose, max_bytes=len(payload)).decode(payload) == POSE


def test_errors_keep_the_msgspec_cause() -> None:
    with pytest.raises(ProtocolError) as info:
        Decoder(Pose).decode(raw(_with(_POSE, "v_mps", 99.0)))
    assert isinstance(info.value.__cause__, msgspec.ValidationError)


@pytest.mark.parametrize("tp", [Pose, Command, Status, Reply, Request, EStop], ids=str)
@FUZZ
@given(data=st.binary(max_size=300))
def test_random_bytes_never_raise(tp: Any, data: bytes) -> None:
    decoder: Decoder[Any] = Decoder(tp)
    for payload in (data, bytes([SCHEMA_VERSION]) + data):
        result = decoder.try_decode(payload)
        if result is None:
            assert decoder.last_error is not None and "\n" not in decoder.last_error
        else:
            assert isinstance(result, Message)


@FUZZ
@given(
    msg=poses | commands | statuses,
    flips=st.lists(st.tuples(st.integers(0), st.integers(0, 255)), min_size=1, max_size=4),
)
def test_corrupted_payloads_never_raise(msg: Any, flips: list[tuple[int, int]]) -> None:
    """A valid payload with a few bytes replaced either still decodes (to a valid message) or is
    rejected with one line."""
    payload = bytearray(encode(msg))
    for where, byte in flips:
        payload[where % len(payload)] = byte
    for tp in (type(msg), Command, Pose):
        decoder: Decoder[Any] = Decoder(tp)
        result = decoder.try_decode(bytes(payload))
        assert result is None or isinstance(result, Message)
        assert result is not None or decoder.rejected == 1


# --- the sending side ----------------------------------------------------------------------------


def test_encode_validates_what_the_constructor_does_not() -> None:
    bad = msgspec.structs.replace(POSE, v_mps=math.nan)  # constructors do not check bounds
    with pytest.raises(ProtocolError, match=r"^pose\.v_mps: expected float >= -10\.0, got nan$"):
        encode(bad)
    assert encode(bad, check=False)[0] == SCHEMA_VERSION
    assert Decoder(Pose).try_decode(encode(bad, check=False)) is None
    cmd = AssignFollower(cmd_id=1, parent_id="a b", slot=Slot(rho_m=1, psi_rad=0, beta_rad=0))
    with pytest.raises(ProtocolError, match=r"^assign_follower\.parent_id: expected str matching"):
        encode(cmd)


def test_encode_refuses_oversize_and_foreign_objects() -> None:
    with pytest.raises(ProtocolError, match=r"^place_request: payload of \d+ bytes exceeds"):
        encode(PlaceRequest(scenario_toml="x" * MAX_PAYLOAD_BYTES))
    with pytest.raises(ProtocolError, match=r"^expected a protocols message, got dict$"):
        encode({"robot_id": "a"})  # type: ignore[arg-type]


def test_encode_refuses_what_msgpack_cannot_carry() -> None:
    with pytest.raises(ProtocolError, match=r"^reply: cannot encode: Encoding objects of type"):
        encode(Reply(ok=True, message="", data={"x": object()}))
    with pytest.raises(ProtocolError, match=r"^reply: cannot encode: can't serialize ints"):
        encode(Reply(ok=True, message="", data={"x": 2**70}))
    with pytest.raises(ProtocolError, match=r"^reply\.data: expected str, got int \(in a key\)$"):
        encode(Reply(ok=True, message="", data={1: 2}))  # type: ignore[dict-item]


def test_version_is_the_first_byte_and_exported() -> None:
    assert protocols.SCHEMA_VERSION == SCHEMA_VERSION == 1
    assert encode(POSE)[:1] == b"\x01"
    assert msgspec.msgpack.decode(encode(POSE)[1:]) == _POSE


# --- key expressions ---------------------------------------------------------------------------


def test_key_builders_give_the_design_strings() -> None:
    f, r = "site-a", "tcr_07"
    assert keys.pose_key(f, r) == "tcr/site-a/robot/tcr_07/pose"
    assert keys.status_key(f, r) == "tcr/site-a/robot/tcr_07/status"
    assert keys.cmd_key(f, r) == "tcr/site-a/robot/tcr_07/cmd"
    assert keys.alive_key(f, r) == "tcr/site-a/alive/tcr_07"
    assert keys.estop_key(f) == "tcr/site-a/estop"
    assert keys.clock_key(f) == "tcr/site-a/clock"
    assert keys.step_done_key(f, r) == "tcr/site-a/clock/done/tcr_07"
    assert keys.supervisor_key(f, "place") == "tcr/site-a/supervisor/place"
    assert keys.all_poses(f) == "tcr/site-a/robot/*/pose"
    assert keys.all_status(f) == "tcr/site-a/robot/*/status"
    assert keys.all_alive(f) == "tcr/site-a/alive/*"
    assert keys.all_step_done(f) == "tcr/site-a/clock/done/*"


BAD_IDS: list[tuple[Any, str]] = [
    ("a/b", "robot id 'a/b': '/' at index 1 not allowed (expected 1-64 characters of A-Z a-z 0-9 _ -)"),
    ("", "robot id '': empty (expected"),
    ("*", "robot id '*': '*' at index 0 not allowed"),
    ("**", "robot id '**': '*' at index 0 not allowed"),
    ("$*", "robot id '$*': '$' at index 0 not allowed"),
    ("a?b", "robot id 'a?b': '?' at index 1 not allowed"),
    ("a#", "robot id 'a#': '#' at index 1 not allowed"),
    ("a b", "robot id 'a b': ' ' at index 1 not allowed"),
    ("tab\t", "robot id 'tab\\t': '\\t' at index 3 not allowed"),
    ("line\n", "robot id 'line\\n': '\\n' at index 4 not allowed"),
    ("café", "robot id 'café': 'é' at index 3 not allowed"),
    ("x" * 65, "robot id 'xxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxxx...': 65 characters"),
    (7, "robot id 7: expected str, got int"),
    (None, "robot id None: expected str, got NoneType"),
]  # fmt: skip


@pytest.mark.parametrize(("value", "expected"), BAD_IDS, ids=[repr(b[0])[:12] for b in BAD_IDS])
def test_bad_ids_are_rejected_with_one_line(value: Any, expected: str) -> None:
    with pytest.raises(ProtocolError) as info:
        keys.validate_id("robot id", value)
    assert str(info.value).startswith(expected), str(info.value)
    assert "\n" not in str(info.value)
    with pytest.raises(ProtocolError, match=r"^robot id "):
        keys.pose_key("fleet", value)
    with pytest.raises(ProtocolError, match=r"^fleet name "):
        keys.all_poses(value)
    with pytest.raises(ProtocolError, match=r"^fleet name "):
        keys.alive_key(value, "r1")


def test_every_builder_validates() -> None:
    for build in (keys.pose_key, keys.status_key, keys.cmd_key, keys.alive_key, keys.step_done_key):
        with pytest.raises(ProtocolError, match="^robot id"):
            build("f", "a*")
        with pytest.raises(ProtocolError, match="^fleet name"):
            build("f/g", "a")
    for fleet_only in (keys.estop_key, keys.clock_key, keys.all_poses, keys.all_status,
                       keys.all_alive, keys.all_step_done):  # fmt: skip
        with pytest.raises(ProtocolError, match="^fleet name"):
            fleet_only("")
    with pytest.raises(ProtocolError, match="^supervisor verb 'a/b'"):
        keys.supervisor_key("f", "a/b")


@FAST
@given(fleet=ids, robot=ids, leaf=st.sampled_from(keys.ROBOT_LEAVES))
def test_parse_robot_key_inverts_the_builders(fleet: str, robot: str, leaf: str) -> None:
    build = {"pose": keys.pose_key, "status": keys.status_key, "cmd": keys.cmd_key}[leaf]
    assert keys.parse_robot_key(build(fleet, robot)) == (fleet, robot, leaf)
    assert keys.parse_alive_key(keys.alive_key(fleet, robot)) == (fleet, robot)
    assert keys.parse_step_done_key(keys.step_done_key(fleet, robot)) == (fleet, robot)


@pytest.mark.parametrize(
    ("key", "expected"),
    [
        ("tcr/f/robot/a/b/pose", "key 'tcr/f/robot/a/b/pose': expected tcr/<fleet>/robot/<id>/"),
        ("zen/f/robot/a/pose", "key 'zen/f/robot/a/pose': expected"),
        ("tcr/f/robots/a/pose", "key 'tcr/f/robots/a/pose': expected"),
        ("tcr/f/robot/*/pose", "robot id '*'"),
        ("tcr/f/robot//pose", "robot id '': empty"),
        ("tcr/f:1/robot/a/pose", "fleet name 'f:1'"),
        ("tcr/f/robot/a/diag", "key 'tcr/f/robot/a/diag': unknown leaf 'diag' (expected one of"),
        ("tcr/f/alive/a", "key 'tcr/f/alive/a': expected"),
        ("", "key '': expected"),
    ],
)
def test_parse_robot_key_rejects_other_keys(key: str, expected: str) -> None:
    with pytest.raises(ProtocolError) as info:
        keys.parse_robot_key(key)
    assert str(info.value).startswith(expected), str(info.value)


def test_parse_alive_and_step_done_reject_other_keys() -> None:
    with pytest.raises(ProtocolError, match="expected tcr/<fleet>/alive/<id>"):
        keys.parse_alive_key("tcr/f/robot/a")
    with pytest.raises(ProtocolError, match="robot id 'a b'"):
        keys.parse_alive_key("tcr/f/alive/a b")
    with pytest.raises(ProtocolError, match="expected tcr/<fleet>/clock/done/<id>"):
        keys.parse_step_done_key("tcr/f/clock/tick/a")
    with pytest.raises(ProtocolError, match="expected str, got bytes"):
        keys.parse_robot_key(b"tcr/f/robot/a/pose")  # type: ignore[arg-type]


def test_message_ids_and_key_ids_agree() -> None:
    """A robot id that a message accepts is one a key accepts, and the other way round."""
    for good in ("a", "A-z_09", "x" * 64):
        assert keys.validate_id("robot id", good) == good
        assert Decoder(StepDone).decode(encode(StepDone(robot_id=good, tick=0))).robot_id == good
    for bad, _ in BAD_IDS:
        if isinstance(bad, str):
            assert Decoder(StepDone).try_decode(raw({"robot_id": bad, "tick": 0})) is None


# --- the layer rule ----------------------------------------------------------------------------


def test_protocols_imports_only_the_standard_library_and_msgspec() -> None:
    folder = Path(protocols.__file__).parent
    allowed = set(sys.stdlib_module_names) | {"msgspec", "protocols", "__future__"}
    for source in sorted(folder.glob("*.py")):
        tree = ast.parse(source.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                assert node.level == 0, f"{source.name}: relative import"
                names = [node.module or ""]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                assert top in allowed, f"{source.name} imports {name}"


def test_public_names_are_exported() -> None:
    for name in protocols.__all__:
        assert hasattr(protocols, name), name
    assert {c.__name__ for c in concrete_messages()} <= set(protocols.__all__)
