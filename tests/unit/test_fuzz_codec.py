"""Hostile payloads against the codec (agents/fuzz.py generators, Hypothesis): pure and fast.

For every message type a receiver decodes: ``Decoder.try_decode`` never raises, never hangs,
counts every rejection (and nothing else), gives a short one-line reason, and never returns a
message with NaN, an infinity or a number, string or list outside its declared bounds. Plus the
generators' own promises (reproducible, the shapes the module doc lists, the guard that keeps
valid commands out), and what the fuzz found in the agent's core (stale poses, a negative pose
age).
"""

from __future__ import annotations

import math
import random
import re
import threading
import time
from typing import Any

import msgspec
import msgspec.inspect as mi
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents import fuzz
from agents.core import AgentConfig, AgentCore
from fleet.scenario import load_scenario
from fleet.sim import controller_params
from protocols import codec, keys
from protocols import messages as m
from protocols.errors import ProtocolError

FUZZ = settings(max_examples=200, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
TYPES = list(fuzz.TARGETS.values())
TYPE_IDS = list(fuzz.TARGETS)
SLOW_S = 0.5  # no single decode may take this long (a 64 KiB payload decodes in well under 10 ms)


# --- what a returned message must satisfy, from the declared types (not from the decoder) ------


def violations(value: Any, info: Any, path: str = "$") -> list[str]:
    """Where ``value`` breaks ``info`` (a ``msgspec.inspect`` type): wrong type, NaN/inf, a bound,
    a length, a pattern, a Literal. ``Any`` (Reply.data, documented as free-form) is not checked."""
    bad = [f"{path}: {value!r:.60} is not {type(info).__name__}"]
    if isinstance(info, mi.AnyType):
        return []
    if isinstance(info, mi.NoneType):
        return [] if value is None else bad
    if isinstance(info, mi.BoolType):
        return [] if isinstance(value, bool) else bad
    if isinstance(info, (mi.IntType, mi.FloatType)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return bad
        if isinstance(info, mi.IntType) and not isinstance(value, int):
            return bad
        if isinstance(value, float) and not math.isfinite(value):
            return [f"{path}: {value!r} is not finite"]
        for name, ok in (("ge", lambda b: value >= b), ("le", lambda b: value <= b), ("gt", lambda b: value > b), ("lt", lambda b: value < b)):
            b = getattr(info, name)
            if b is not None and not ok(b):
                return [f"{path}: {value!r} breaks {name} {b}"]
        return []
    if isinstance(info, mi.StrType):
        if not isinstance(value, str):
            return bad
        if info.min_length is not None and len(value) < info.min_length or info.max_length is not None and len(value) > info.max_length:
            return [f"{path}: length {len(value)} out of bounds"]
        if info.pattern is not None and not re.search(info.pattern, value):
            return [f"{path}: {value!r:.60} does not match {info.pattern}"]
        return []
    if isinstance(info, mi.LiteralType):
        return [] if value in info.values else bad
    if isinstance(info, (mi.ListType, mi.VarTupleType)):
        if not isinstance(value, (list, tuple)):
            return bad
        if info.min_length is not None and len(value) < info.min_length or info.max_length is not None and len(value) > info.max_length:
            return [f"{path}: length {len(value)} out of bounds"]
        return [v for i, x in enumerate(value) for v in violations(x, info.item_type, f"{path}[{i}]")]
    if isinstance(info, mi.TupleType):
        if not isinstance(value, tuple) or len(value) != len(info.item_types):
            return bad
        return [v for i, (x, t) in enumerate(zip(value, info.item_types)) for v in violations(x, t, f"{path}[{i}]")]
    if isinstance(info, mi.DictType):
        if not isinstance(value, dict):
            return bad
        if info.max_length is not None and len(value) > info.max_length:
            return [f"{path}: {len(value)} entries"]
        return [v for k, x in value.items() for v in violations(k, info.key_type, f"{path} key") + violations(x, info.value_type, f"{path}[{k!r:.20}]")]
    if isinstance(info, mi.StructType):
        if not isinstance(value, info.cls):
            return bad
        return [v for f in info.fields for v in violations(getattr(value, f.name), f.type, f"{path}.{f.name}")]
    if isinstance(info, mi.UnionType):
        options = [violations(value, t, path) for t in info.types]
        return [] if any(not o for o in options) else min(options, key=len)
    raise AssertionError(f"{path}: no check for {info!r}")  # a new kind of type: add it above


INFO = {tp: mi.type_info(tp) for tp in TYPES}


def check(dec: codec.Decoder[Any], payload: bytes) -> Any:
    """Decode once and assert everything the module doc promises; the message or None."""
    before = dec.rejected
    t0 = time.perf_counter()
    msg = dec.try_decode(payload)  # must not raise
    took = time.perf_counter() - t0
    assert took < SLOW_S, f"{took:.2f} s to decode {payload[:40]!r}... ({len(payload)} bytes)"
    if msg is None:
        assert dec.rejected == before + 1
        err = dec.last_error
        assert err is not None and "\n" not in err and len(err) <= codec.MAX_ERROR_CHARS and err.isprintable(), err
        # what the supervisor answers a bad request with must itself encode (it once did not)
        codec.encode(m.Reply(ok=False, message=f"bad request: {err}"))
    else:
        assert dec.rejected == before
        assert not violations(msg, INFO[dec.type]), violations(msg, INFO[dec.type])
    return msg


# --- the families, every type -------------------------------------------------------------------


@pytest.mark.parametrize("family", fuzz.FAMILIES)
@pytest.mark.parametrize("tp", TYPES, ids=TYPE_IDS)
def test_every_family_never_raises_and_counts_every_rejection(tp: Any, family: str) -> None:
    # unguarded: the valid payloads a family happens to make are decoded and bound-checked too
    stream = fuzz.hostile_stream(tp, f"unit:{family}", guard=False, families=[family])
    dec: codec.Decoder[Any] = codec.Decoder(tp)
    results = [check(dec, next(stream).payload) for _ in range(250)]
    assert dec.rejected == sum(r is None for r in results)
    assert dec.rejected >= 100  # mostly hostile (a few mutations stay valid; Reply.data takes anything)


@pytest.mark.parametrize("tp", TYPES, ids=TYPE_IDS)
@FUZZ
@given(data=st.binary(max_size=300), versioned=st.booleans())
def test_random_bytes_never_raise(tp: Any, data: bytes, versioned: bool) -> None:
    check(codec.Decoder(tp), (bytes([codec.SCHEMA_VERSION]) + data) if versioned else data)


_WEIRD = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**63), 2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=80), st.binary(max_size=20),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -(2**63), 2**64 - 1, 2**63, "x" * 70_000]),
)
_VALUES = st.recursive(_WEIRD, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=10)


def _field_names(tp: Any) -> list[str]:
    names: set[str] = set()
    for t in fuzz.templates(tp):
        names.update(msgspec.msgpack.decode(codec.encode(t)[1:]))
    return sorted(names)


@pytest.mark.parametrize("tp", TYPES, ids=TYPE_IDS)
@FUZZ
@given(data=st.data())
def test_maps_of_the_right_fields_with_any_values_never_raise(tp: Any, data: st.DataObject) -> None:
    """The fields a receiver looks for, each present or not, with any value (NaN, inf, huge
    integers and strings, nested lists and maps); tags right or wrong."""
    base = msgspec.msgpack.decode(codec.encode(data.draw(st.sampled_from(fuzz.templates(tp))))[1:])
    keep = data.draw(st.lists(st.sampled_from(_field_names(tp)), unique=True))
    tree = {k: base[k] for k in keep if k in base}
    for k in data.draw(st.lists(st.sampled_from(_field_names(tp)), unique=True, max_size=3)):
        tree[k] = data.draw(_VALUES)
    payload = bytes([codec.SCHEMA_VERSION]) + msgspec.msgpack.encode(tree)
    check(codec.Decoder(tp), payload)


def test_decoders_count_exactly_under_concurrent_callbacks() -> None:
    """Zenoh runs callbacks on threads of its own: the count stays exact."""
    dec: codec.Decoder[Any] = codec.Decoder(m.Command)
    payloads = [h.payload for h in (next(fuzz.hostile_stream(m.Command, "threads", guard=False)) for _ in range(1500))]
    rejected = [0] * 4

    def work(i: int) -> None:
        rejected[i] = sum(dec.try_decode(p) is None for p in payloads)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert dec.rejected == sum(rejected) and rejected[0] == rejected[1] == rejected[2] == rejected[3] > 0


# --- the codec fix the fuzz needed: bounded, printable error lines ------------------------------


@pytest.mark.parametrize("tag", ["A" * 60_000, "x\x1b[2Jy\n\u202e", "'; \" - at `$.evil`"])
def test_a_hostile_tag_gives_a_short_printable_line(tag: str) -> None:
    """msgspec quotes a bad union tag as it came: 60 kB of it made the supervisor's "bad request"
    Reply longer than Reply.message allows, so encoding the reply raised in its query callback
    and the querier got no answer; terminal escapes reached the logs."""
    dec: codec.Decoder[Any] = codec.Decoder(m.Request)
    assert dec.try_decode(bytes([codec.SCHEMA_VERSION]) + msgspec.msgpack.encode({"type": tag})) is None
    err = dec.last_error
    assert err is not None and len(err) <= codec.MAX_ERROR_CHARS and err.isprintable() and "\n" not in err
    assert err.startswith("request.type: invalid value '") and err.endswith("'status')")
    codec.encode(m.Reply(ok=False, message=f"bad request: {err}"))


# --- the generators' promises -------------------------------------------------------------------


def _take(stream: fuzz.HostileStream, n: int) -> list[fuzz.Hostile]:
    return [next(stream) for _ in range(n)]


def test_streams_are_reproducible_from_the_seed() -> None:
    a = [h.payload for h in _take(fuzz.hostile_stream(m.Pose, 7), 300)]
    b = [h.payload for h in _take(fuzz.hostile_stream(m.Pose, 7), 300)]
    c = [h.payload for h in _take(fuzz.hostile_stream(m.Pose, 8), 300)]
    assert a == b and a != c

    def ids(seed: int) -> list[str]:
        return [x for x, _ in zip(fuzz.hostile_ids(random.Random(seed), wildcards=True), range(200))]

    assert ids(1) == ids(1) != ids(2)


@pytest.mark.parametrize("tp", [m.Command, m.EStop, m.Request, m.ClockTick, m.Status, m.StepDone, m.Pose],
                         ids=["command", "estop", "request", "clock", "status", "step_done", "pose"])
def test_the_guard_never_lets_a_valid_message_through(tp: Any) -> None:
    """What `tcr fuzz` sends on a cmd, estop or supervisor key never changes the fleet."""
    stream = fuzz.hostile_stream(tp, "guard")
    dec: codec.Decoder[Any] = codec.Decoder(tp)
    hs = _take(stream, 3000)
    assert all(dec.try_decode(h.payload) is None for h in hs)
    assert dec.rejected == 3000
    assert sum(stream.dropped.values()) > 0  # the guard had something to drop: it is not idle
    assert set(stream.produced) == set(fuzz.FAMILIES)


def _depth(body: bytes) -> int:
    """Nesting depth of one msgpack object (iterative: a recursive walker would hit the limit)."""
    pos, depth, deepest = 0, 0, 0
    pending = [1]  # objects still to read at each open level
    fixed = {0xC0: 0, 0xC2: 0, 0xC3: 0, 0xCA: 4, 0xCB: 8, 0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8, 0xD0: 1, 0xD1: 2, 0xD2: 4, 0xD3: 8}
    while pending:
        if pending[-1] == 0:
            pending.pop()
            depth -= 1
            continue
        pending[-1] -= 1
        b = body[pos]
        pos += 1
        n = None  # children of a container
        if b <= 0x7F or b >= 0xE0:
            pass
        elif 0x80 <= b <= 0x8F:
            n = 2 * (b & 0x0F)
        elif 0x90 <= b <= 0x9F:
            n = b & 0x0F
        elif 0xA0 <= b <= 0xBF:
            pos += b & 0x1F
        elif b in fixed:
            pos += fixed[b]
        elif b in (0xC4, 0xD9):
            pos += 1 + body[pos]
        elif b in (0xC5, 0xDA):
            pos += 2 + int.from_bytes(body[pos:pos + 2], "big")
        elif b in (0xC6, 0xDB):
            pos += 4 + int.from_bytes(body[pos:pos + 4], "big")
        elif b in (0xDC, 0xDE):
            n = int.from_bytes(body[pos:pos + 2], "big") * (2 if b == 0xDE else 1)
            pos += 2
        elif b in (0xDD, 0xDF):
            n = int.from_bytes(body[pos:pos + 4], "big") * (2 if b == 0xDF else 1)
            pos += 4
        elif b in (0xD4, 0xD5, 0xD6, 0xD7, 0xD8):
            pos += 1 + (1, 2, 4, 8, 16)[b - 0xD4]
        elif b in (0xC7, 0xC8, 0xC9):
            k = {0xC7: 1, 0xC8: 2, 0xC9: 4}[b]
            pos += k + 1 + int.from_bytes(body[pos:pos + k], "big")
        else:
            raise AssertionError(f"byte {b:#x} at {pos - 1}")
        if n is not None:
            pending.append(n)
            depth += 1
            deepest = max(deepest, depth)
    return deepest


def _walk(value: Any) -> list[Any]:
    out, todo = [], [value]
    while todo:
        v = todo.pop()
        out.append(v)
        if isinstance(v, dict):
            todo.extend(v.keys())
            todo.extend(v.values())
        elif isinstance(v, list):
            todo.extend(v)
    return out


def test_families_make_the_shapes_they_promise() -> None:
    pool = fuzz.templates(m.Command)
    lengths = {len(p) for p, _ in zip(fuzz.random_bytes(random.Random(1)), range(4000))}
    assert {0, 1, fuzz.CAP - 1, fuzz.CAP, fuzz.CAP + 1, fuzz.MIB} <= lengths
    # every prefix of every template, in order
    payloads = [codec.encode(t) for t in pool]
    want = [p[:n] for p in payloads for n in range(len(p))]
    assert [x for x, _ in zip(fuzz.truncated(pool), range(len(want)))] == want
    deep = [x for x, _ in zip(fuzz.deep_nesting(random.Random(2), pool), range(80))]
    assert all(_depth(x[1:]) >= 10_000 for x in deep)
    assert max(map(len, deep)) > fuzz.CAP  # the over-the-cap ones too
    # the mutations carry the promised values somewhere
    seen: set[str] = set()
    for x, _ in zip(fuzz.mutated_field(random.Random(3), pool), range(6000)):
        if len(x) > fuzz.CAP:  # refused on size alone, never parsed
            seen.update(["1 MB"] if len(x) > fuzz.MIB else [])
            continue
        try:
            tree = msgspec.msgpack.decode(x[1:])
        except (RecursionError, msgspec.ValidationError):  # 20,000 deep; a bad timestamp ext
            continue
        for v in _walk(tree):
            if isinstance(v, float) and math.isnan(v):
                seen.add("nan")
            elif isinstance(v, (int, float)) and not isinstance(v, bool) and v in (math.inf, -math.inf, 1e308, -(2**63), 2**64 - 1):
                seen.add(repr(v))
    assert seen >= {"1 MB", "nan", "inf", "-inf", "1e+308", repr(-(2**63)), repr(2**64 - 1)}, seen
    tags = {"assign_leader", "assign_follower", "replace_plan", "stop", "resume", "release"}
    unk = [msgspec.msgpack.decode(x[1:]) for x, _ in zip(fuzz.unknown_tag(random.Random(4), pool), range(300))]
    assert sum(isinstance(u, dict) and not (isinstance(u.get("type"), str) and u["type"] in tags) for u in unk) > 100
    assert all(x[:1] != bytes([codec.SCHEMA_VERSION]) for x, _ in zip(fuzz.bad_version(random.Random(5), pool), range(300)))


def test_hostile_ids_are_valid_key_chunks_but_no_robot_ids() -> None:
    zenoh = pytest.importorskip("zenoh")
    ids = [x for x, _ in zip(fuzz.hostile_ids(random.Random(9), wildcards=True), range(3000))]
    assert {"*", "**"} <= set(ids) and max(map(len, ids)) >= 10_000
    assert len(set(ids)) <= 512 + 38
    for s in set(ids):
        zenoh.KeyExpr(f"tcr/f/alive/{s}")  # Zenoh takes it ...
        if s not in ("*", "**"):
            with pytest.raises(ProtocolError):
                keys.parse_alive_key(f"tcr/f/alive/{s}")  # ... the supervisor does not


# --- stale poses and the follower's newest-by-seq rule (agents/core.py) -------------------------

SC = load_scenario("paper-case1-corrected")
T = SC.period_s


def _follower() -> AgentCore:
    c = AgentCore(AgentConfig("tcr-2", controller_params(SC, "leader"), controller_params(SC, "follower"), stale_after_s=3 * T))
    c.on_command(m.AssignFollower(cmd_id=1, parent_id="tcr-1", slot=m.Slot(rho_m=1.0, psi_rad=math.pi, beta_rad=0.0)))
    c.step(0.0, (-1.0, 0.0, 0.0), (0.0, 0.0))
    return c


def _real(seq: int, tick: int = -1) -> m.Pose:
    return m.Pose(robot_id="tcr-1", seq=seq, stamp_ns=seq, x_m=0.015 * seq, y_m=0.0, theta_rad=0.0, v_mps=0.3, omega_radps=0.0, tick=tick)


def test_stale_poses_are_ignored_by_a_follower_while_its_parent_is_fresh() -> None:
    stale = fuzz.StalePoses()
    c = _follower()
    rng = random.Random(0)
    for k in range(1, 400):
        real = _real(k)
        stale.observe(codec.encode(real))
        c.on_parent_pose(real, arrival_s=k * T)
        for j in range(5):  # a burst of stale ones between two real poses
            p = stale.next(rng)
            if p is not None:
                pose: m.Pose = codec.Decoder(m.Pose).decode(p)
                assert pose.seq <= real.seq
                c.on_parent_pose(pose, arrival_s=k * T + (j + 1) * T / 10)
        assert c.parent_pose()[0] == real
    assert set(stale.kinds) == {"replay", "duplicate", "reorder"}


def _held_seq(c: AgentCore) -> int:
    pose = c.parent_pose()[0]
    assert pose is not None
    return pose.seq


def test_a_stale_pose_is_taken_once_the_real_ones_stop_for_the_staleness_window() -> None:
    """By design (a restarted parent counts from 1 again): after stale_after_s without a newer
    pose, whatever comes is taken, a replay included. What `tcr fuzz` reports as the replay
    window: a parent silent for 3 periods can be impersonated by its own old poses."""
    c = _follower()
    c.on_parent_pose(_real(100), arrival_s=1.0)
    c.on_parent_pose(_real(40), arrival_s=1.0 + 2 * T)
    assert _held_seq(c) == 100
    c.on_parent_pose(_real(40), arrival_s=1.0 + 3.5 * T)
    assert _held_seq(c) == 40


def test_a_realtime_follower_ignores_an_old_pose_that_claims_a_tick() -> None:
    c = _follower()
    c.on_parent_pose(_real(100), arrival_s=1.0)
    c.on_parent_pose(_real(3, tick=0), arrival_s=1.0 + T)  # valid, old seq, tick 0
    assert _held_seq(c) == 100


def test_a_parent_pose_that_arrives_after_the_period_began_gives_an_encodable_status() -> None:
    """Found by `tcr fuzz`: under load a parent pose arrives between the period's clock read and
    the step; its age came out negative, Status refuses pose_age_s < 0 and the agent's loop died
    on encoding its status (fixed in agents/core.py: the age is clamped at 0)."""
    c = _follower()
    c.on_parent_pose(_real(1), arrival_s=1.0)
    c.on_parent_pose(_real(2), arrival_s=1.0 + T + 0.004)  # came in while the loop was busy
    rep = c.step(1.0 + T, (-1.0, 0.0, 0.0), (0.0, 0.0))  # the period began 4 ms before it
    codec.encode(m.Status(robot_id="tcr-2", mode="follower", role="follower", pose_age_s=rep.parent_age_s, stamp_ns=0))
