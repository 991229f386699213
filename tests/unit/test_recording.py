"""Recording (agents/recording.py) and the figures drawn from recordings (agents/plot_cmd.py).

Pure: files in tmp_path, no sockets, no sleeps. The MCAP files are read back with mcap's own
reader; the JSON schemas are checked against the JSON Schema vocabulary and used to validate
every recorded message with a small validator of the keywords they use (no jsonschema package
in the environment).
"""

from __future__ import annotations

import base64
import json
import math
import re
import shutil
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

import fleet
from agents import cli
from agents.plot_cmd import result_from_recording, role_timeline
from agents.recording import (
    KIND_TYPES,
    SCHEMA_NAMES,
    Membership,
    Recorder,
    json_schema,
    read_recording,
    recover_recording,
    schemas,
)
from fleet.errors import TcrError
from fleet.formation import Slot as FSlot
from fleet.formation import desired_pose
from fleet.scenario import load_scenario
from protocols import codec, keys
from protocols import messages as m
from tests.unit.test_protocols import commands, concrete_messages, poses, statuses

FLEET = "f1"
T0 = 1_700_000_000_000_000_000  # log times: ns since the Unix epoch
PERIOD_NS = 50_000_000  # 20 Hz
SHIPPED = Path(fleet.__file__).parent / "scenarios"

# --------------------------------------------------------------------------- a JSON Schema check

# the keywords of JSON Schema draft 2020-12 (core, applicator, validation, meta-data, format)
VOCABULARY = {
    "$schema", "$id", "$ref", "$defs", "$comment", "$anchor", "$dynamicRef", "$dynamicAnchor", "$vocabulary",
    "allOf", "anyOf", "oneOf", "not", "if", "then", "else", "dependentSchemas", "prefixItems", "items",
    "contains", "properties", "patternProperties", "additionalProperties", "propertyNames",
    "unevaluatedItems", "unevaluatedProperties", "type", "const", "enum", "multipleOf", "maximum",
    "exclusiveMaximum", "minimum", "exclusiveMinimum", "maxLength", "minLength", "pattern", "maxItems",
    "minItems", "uniqueItems", "maxContains", "minContains", "maxProperties", "minProperties", "required",
    "dependentRequired", "title", "description", "default", "deprecated", "readOnly", "writeOnly",
    "examples", "format",
}
TYPES = {"null", "boolean", "object", "array", "number", "string", "integer"}
SUBSCHEMA_MAPS = ("properties", "$defs", "patternProperties", "dependentSchemas")
SUBSCHEMA_LISTS = ("anyOf", "allOf", "oneOf", "prefixItems")
SUBSCHEMAS = ("items", "additionalProperties", "propertyNames", "not", "contains", "if", "then", "else")


def check_schema(s: Any, path: str = "#") -> list[str]:
    """Problems with schema ``s`` as a JSON Schema 2020-12 document (empty: none found)."""
    if isinstance(s, bool):
        return []
    if not isinstance(s, dict):
        return [f"{path}: a schema is an object or a boolean, got {type(s).__name__}"]
    bad = [f"{path}: unknown keyword {k!r}" for k in s if k not in VOCABULARY]
    if "$ref" in s:
        bad.append(f"{path}: $ref left in a self-contained schema")
    t = s.get("type")
    if t is not None and not (t in TYPES if isinstance(t, str) else set(t) <= TYPES):
        bad.append(f"{path}: type {t!r}")
    if "enum" in s and not (isinstance(s["enum"], list) and s["enum"]):
        bad.append(f"{path}: enum must be a non-empty array")
    if "required" in s and not (isinstance(s["required"], list) and all(isinstance(r, str) for r in s["required"])):
        bad.append(f"{path}: required must be an array of strings")
    if "pattern" in s:
        if "\\A" in s["pattern"] or "\\Z" in s["pattern"]:
            bad.append(f"{path}: pattern {s['pattern']!r}: \\A and \\Z are not ECMA-262")
        re.compile(s["pattern"])
    for k in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"):
        if k in s and not isinstance(s[k], (int, float)):
            bad.append(f"{path}: {k} must be a number")
    for k in ("minLength", "maxLength", "minItems", "maxItems", "minProperties", "maxProperties"):
        if k in s and not (isinstance(s[k], int) and s[k] >= 0):
            bad.append(f"{path}: {k} must be a non-negative integer")
    for k in SUBSCHEMA_MAPS:
        for name, sub in s.get(k, {}).items():
            bad += check_schema(sub, f"{path}/{k}/{name}")
    for k in SUBSCHEMA_LISTS:
        for i, sub in enumerate(s.get(k, [])):
            bad += check_schema(sub, f"{path}/{k}/{i}")
    for k in SUBSCHEMAS:
        if k in s:
            bad += check_schema(s[k], f"{path}/{k}")
    return bad


def _is(t: str, v: Any) -> bool:
    return {
        "null": v is None,
        "boolean": isinstance(v, bool),
        "object": isinstance(v, dict),
        "array": isinstance(v, list),
        "string": isinstance(v, str),
        "integer": isinstance(v, int) and not isinstance(v, bool) or isinstance(v, float) and v.is_integer(),
        "number": isinstance(v, (int, float)) and not isinstance(v, bool),
    }[t]


def validate(s: Any, v: Any, path: str = "$") -> list[str]:
    """Where instance ``v`` breaks schema ``s`` (the keywords msgspec emits)."""
    if s is True:
        return []
    if s is False:
        return [f"{path}: no value allowed"]
    errs: list[str] = []
    t = s.get("type")
    if t is not None and not any(_is(x, v) for x in ([t] if isinstance(t, str) else t)):
        return [f"{path}: expected {t}, got {type(v).__name__}"]
    if "enum" in s and v not in s["enum"]:
        errs.append(f"{path}: {v!r} not in {s['enum']}")
    if "const" in s and v != s["const"]:
        errs.append(f"{path}: {v!r} != {s['const']!r}")
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        for k, ok in (("minimum", lambda b: v >= b), ("maximum", lambda b: v <= b),
                      ("exclusiveMinimum", lambda b: v > b), ("exclusiveMaximum", lambda b: v < b)):
            if k in s and not ok(s[k]):
                errs.append(f"{path}: {v!r} breaks {k} {s[k]}")
    if isinstance(v, str):
        if "minLength" in s and len(v) < s["minLength"] or "maxLength" in s and len(v) > s["maxLength"]:
            errs.append(f"{path}: length {len(v)}")
        if "pattern" in s and re.search(s["pattern"], v) is None:
            errs.append(f"{path}: {v!r} does not match {s['pattern']}")
    if isinstance(v, list):
        if "minItems" in s and len(v) < s["minItems"] or "maxItems" in s and len(v) > s["maxItems"]:
            errs.append(f"{path}: {len(v)} items")
        prefix = s.get("prefixItems", [])
        for i, item in enumerate(v):
            sub = prefix[i] if i < len(prefix) else s.get("items", True)
            errs += validate(sub, item, f"{path}[{i}]")
    if isinstance(v, dict):
        for r in s.get("required", []):
            if r not in v:
                errs.append(f"{path}: missing {r}")
        if "maxProperties" in s and len(v) > s["maxProperties"]:
            errs.append(f"{path}: {len(v)} properties")
        props = s.get("properties", {})
        for name, item in v.items():
            if name in props:
                errs += validate(props[name], item, f"{path}.{name}")
            elif "additionalProperties" in s:
                errs += validate(s["additionalProperties"], item, f"{path}.{name}")
            if "propertyNames" in s:
                errs += validate(s["propertyNames"], name, f"{path}.<key {name!r}>")
    if "anyOf" in s:
        results = [validate(sub, v, path) for sub in s["anyOf"]]
        if all(results):
            errs.append(f"{path}: matches none of anyOf ({min(results, key=len)[0]})")
    return errs


def as_json(msg: Any) -> Any:
    return json.loads(msgspec.json.encode(msg))


# --------------------------------------------------------------------------- examples of every kind

PLAN = m.Plan(plan_id=7, start_pose=(0.0, 0.0, 0.0), path=m.QuinticPath(length_m=6.0, offset_m=1.5, lead_in_m=0.3),
              speed=m.TrapezoidSpeed(cruise_mps=0.3, accel_mps2=1.5), start_at_m=0.0)
SLOT = m.Slot(rho_m=1.0, psi_rad=3.74, beta_rad=0.0)
COMMANDS: list[Any] = [
    m.AssignLeader(cmd_id=1, plan=PLAN),
    m.AssignFollower(cmd_id=2, parent_id="tcr-1", slot=SLOT),
    m.ReplacePlan(cmd_id=3, plan=m.Plan(plan_id=8, start_pose=(0.0, 0.0, 0.0),
                                        path=m.PolylinePath(points=[(3.0, 0.0), (3.0, 4.0)]),
                                        speed=m.SCurveSpeed(cruise_mps=0.2, accel_mps2=0.5, jerk_mps3=2.0),
                                        start_at_m=1.25)),
    m.Stop(cmd_id=4, reason="operator"),
    m.Resume(cmd_id=5, issued_by="op\u00e9rateur"),
    m.Release(cmd_id=6),
]
POSE = m.Pose(robot_id="tcr-2", seq=41, stamp_ns=123_456_789, x_m=-1.25, y_m=0.1 + 0.2, theta_rad=-3.2,
              v_mps=0.5, omega_radps=-0.125, quality="rtk_fixed", tick=-1)
STATUS = m.Status(robot_id="tcr-2", mode="follower", role="follower", parent_id="tcr-1", slot=SLOT, plan_id=None,
                  error=(0.01, -0.02, 1e-9), pose_age_s=0.012, faults=["stale_parent"], rejected_messages=3,
                  commands_received={"AssignFollower": 1}, stamp_ns=99, x_m=1.0, y_m=2.0, theta_rad=0.5,
                  latency_p50_us=90.5, latency_p99_us=300.0, periods=1200, step_p50_us=800.0)
ESTOP = m.EStop(engaged=True, reason="test", issued_by="supervisor", stamp_ns=5)
TICK = m.ClockTick(tick=12, period_s=0.05)
DONE = m.StepDone(robot_id="tcr-3", tick=12)

SAMPLES: list[tuple[str, Any]] = [
    (keys.pose_key(FLEET, "tcr-2"), POSE),
    (keys.status_key(FLEET, "tcr-2"), STATUS),
    *[(keys.cmd_key(FLEET, "tcr-2"), c) for c in COMMANDS],
    (keys.estop_key(FLEET), ESTOP),
    (keys.clock_key(FLEET), TICK),
    (keys.step_done_key(FLEET, "tcr-3"), DONE),
]
KIND_OF = {"pose": m.Pose, "status": m.Status, "cmd": m.Command, "estop": m.EStop, "clock": m.ClockTick, "step_done": m.StepDone}


# --------------------------------------------------------------------------- schemas


def test_every_recorded_kind_has_a_valid_self_contained_schema() -> None:
    got = schemas()
    assert set(got) == set(KIND_TYPES) == set(SCHEMA_NAMES)
    for kind, s in got.items():
        assert s["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        assert s["type"] == "object" and s["properties"], kind
        assert s["title"] == SCHEMA_NAMES[kind]
        assert check_schema(s) == [], kind
        assert json.loads(json.dumps(s)) == s  # plain JSON


@pytest.mark.parametrize("tp", [*concrete_messages(), m.Command, m.Request, m.PlanPath, m.PlanSpeed, Membership],
                         ids=lambda t: getattr(t, "__name__", None) or codec.message_name(t))
def test_every_wire_type_has_a_valid_schema(tp: Any) -> None:
    s = json_schema(tp)
    assert check_schema(s) == []
    assert s["type"] == "object"


def test_the_union_schema_lists_every_field_and_stays_exact() -> None:
    s = schemas()["cmd"]
    assert s["properties"]["type"] == {"enum": ["assign_leader", "assign_follower", "replace_plan", "stop", "resume", "release"]}
    assert {"cmd_id", "issued_by", "plan", "parent_id", "slot", "reason"} <= set(s["properties"])
    assert s["required"] == ["type", "cmd_id"]
    # a follower assignment without its slot is caught by the exact variants
    bad = as_json(COMMANDS[1])
    del bad["slot"]
    assert validate(s, bad)


def test_examples_of_every_kind_validate_and_broken_ones_do_not() -> None:
    sc = schemas()
    kinds = {"pose": POSE, "status": STATUS, "estop": ESTOP, "clock": TICK, "step_done": DONE}
    for kind, msg in kinds.items():
        assert validate(sc[kind], as_json(msg)) == [], kind
    for c in COMMANDS:
        assert validate(sc["cmd"], as_json(c)) == [], c
    broken = [
        ("pose", {**as_json(POSE), "v_mps": 12.5}, "breaks maximum"),
        ("pose", {**as_json(POSE), "robot_id": "a/b"}, "does not match"),
        ("pose", {k: v for k, v in as_json(POSE).items() if k != "x_m"}, "missing x_m"),
        ("status", {**as_json(STATUS), "mode": "dancing"}, "not in"),
        ("status", {**as_json(STATUS), "error": [1.0, 2.0]}, "matches none"),
        ("cmd", {**as_json(COMMANDS[3]), "type": "explode"}, "not in"),
        ("clock", {**as_json(TICK), "period_s": 0.0}, "exclusiveMinimum"),
    ]
    for kind, inst, needle in broken:
        errs = validate(sc[kind], inst)
        assert errs and any(needle in e for e in errs), (kind, errs)


# --------------------------------------------------------------------------- the recorder


def test_round_trip_of_every_kind_through_mcaps_reader(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with Recorder(path, fleet=FLEET) as rec:
        for i, (key, msg) in enumerate(SAMPLES):
            assert rec.write(key, codec.encode(msg), T0 + i * PERIOD_NS, T0 + i * PERIOD_NS - 1000)
        assert rec.write_membership(keys.alive_key(FLEET, "tcr-2"), True, T0 + 99 * PERIOD_NS)
        assert rec.write_membership(keys.alive_key(FLEET, "tcr-2"), False, T0 + 100 * PERIOD_NS)
    assert rec.rejected == {} and rec.written == len(SAMPLES) + 2
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == len(SAMPLES) + 2
        got = list(reader.iter_messages())
    assert len(got) == len(SAMPLES) + 2
    for i, (key, msg) in enumerate(SAMPLES):
        schema, channel, rec_msg = got[i]
        kind = channel.metadata["kind"]
        assert channel.topic == key and channel.message_encoding == "json"
        assert schema is not None and schema.encoding == "jsonschema" and schema.name == SCHEMA_NAMES[kind]
        assert json.loads(schema.data) == schemas()[kind]
        assert (rec_msg.log_time, rec_msg.publish_time) == (T0 + i * PERIOD_NS, T0 + i * PERIOD_NS - 1000)
        back = msgspec.json.decode(rec_msg.data, type=KIND_OF[kind])
        assert back == msg
        assert validate(json.loads(schema.data), json.loads(rec_msg.data)) == []
    assert got[0][2].sequence == POSE.seq
    alive = [msgspec.json.decode(g[2].data, type=Membership) for g in got[-2:]]
    assert alive == [Membership(robot_id="tcr-2", alive=True), Membership(robot_id="tcr-2", alive=False)]
    # and through the project's reader
    r = read_recording(path)
    assert r.complete and r.fleet == FLEET
    assert len(r.poses["tcr-2"]) == 1 and r.poses["tcr-2"].x_m[0] == POSE.x_m and r.poses["tcr-2"].seq[0] == 41
    assert [c for _, c in r.commands["tcr-2"]] == COMMANDS
    assert [s for _, s in r.statuses["tcr-2"]] == [STATUS]
    assert [e for _, e in r.estops] == [ESTOP] and [c for _, c in r.clock_ticks] == [TICK]
    assert [d for _, d in r.steps_done["tcr-3"]] == [DONE]
    assert [(rid, a) for _, rid, a in r.membership] == [("tcr-2", True), ("tcr-2", False)]
    assert r.poses["tcr-2"].t_s[0] == 0.0 and r.commands["tcr-2"][0][0] == pytest.approx(2 * 0.05)
    assert r.undecodable == 0 and r.rejected == {}
    assert json.loads(r.metadata["tcr.summary"]["messages"])[keys.cmd_key(FLEET, "tcr-2")] == len(COMMANDS)


@settings(max_examples=30, deadline=None, database=None)
@given(msgs=st.lists(st.one_of(poses, statuses, commands), min_size=1, max_size=6))
def test_any_valid_message_round_trips_exactly_and_validates(tmp_path_factory: pytest.TempPathFactory, msgs: list[Any]) -> None:
    path = tmp_path_factory.mktemp("prop") / "p.mcap"
    with Recorder(path, fleet=FLEET) as rec:
        for i, msg in enumerate(msgs):
            rid = getattr(msg, "robot_id", "tcr-9")
            key = keys.pose_key(FLEET, rid) if isinstance(msg, m.Pose) else keys.status_key(FLEET, rid) if isinstance(msg, m.Status) else keys.cmd_key(FLEET, rid)
            assert rec.write(key, codec.encode(msg), T0 + i)
    sc = schemas()
    with open(path, "rb") as fh:
        got = list(make_reader(fh).iter_messages())
    assert len(got) == len(msgs)
    for msg, (_, channel, rm) in zip(msgs, got, strict=True):
        kind = channel.metadata["kind"]
        assert msgspec.json.decode(rm.data, type=KIND_OF[kind]) == msg
        assert validate(sc[kind], json.loads(rm.data)) == []


JUNK = [b"", b"\x00", b"\x01\xc1", b"\x01" + b"\x91" * 1000, b"\xff" * 70000, b"\x01\x81\xa4type\xa4nope"]


def test_junk_is_counted_by_key_and_kept_never_fatal(tmp_path: Path) -> None:
    path = tmp_path / "junk.mcap"
    pose_key, cmd_key = keys.pose_key(FLEET, "tcr-1"), keys.cmd_key(FLEET, "tcr-1")
    wrong_owner = codec.encode(m.Pose(robot_id="tcr-2", seq=1, stamp_ns=1, x_m=0, y_m=0, theta_rad=0, v_mps=0, omega_radps=0))
    with Recorder(path, fleet=FLEET) as rec:
        for i, junk in enumerate(JUNK):
            assert rec.write(pose_key, junk, T0 + i) is False
            assert rec.write(cmd_key, junk, T0 + i) is False
        assert rec.write(pose_key, wrong_owner, T0 + 10) is False  # a pose of tcr-2 on tcr-1's key
        assert rec.last_error[pose_key] == "pose.robot_id: 'tcr-2' on the key of robot 'tcr-1'"
        assert rec.write("tcr/other/robot/tcr-1/pose", codec.encode(POSE), T0 + 11) is False  # another fleet
        assert rec.write(f"tcr/{FLEET}/nowhere", b"\x01\x80", T0 + 12) is False  # no message lives there
        assert rec.write_membership(pose_key, True, T0 + 13) is False
        assert rec.write(keys.pose_key(FLEET, "tcr-2"), codec.encode(POSE), T0 + 14)  # still recording
    assert rec.rejected == {pose_key: len(JUNK) + 2, cmd_key: len(JUNK), "tcr/other/robot/tcr-1/pose": 1, f"tcr/{FLEET}/nowhere": 1}
    assert all("\n" not in e for e in rec.last_error.values())
    assert "not a liveliness key" in rec.last_error[pose_key]
    assert rec.counts[keys.pose_key(FLEET, "tcr-2")] == 1
    r = read_recording(path)
    assert r.rejected == rec.rejected and len(r.poses["tcr-2"]) == 1 and "tcr-1" not in r.poses
    kept = {(rj.key, base64.b64decode(rj.payload_b64), rj.truncated, rj.size) for _, rj in r.rejected_records if rj.key == cmd_key}
    for junk in JUNK:
        cut = junk[: codec.MAX_PAYLOAD_BYTES]
        assert (cmd_key, cut, len(cut) < len(junk), len(junk)) in kept
    assert all(t.startswith("rejected/") for t in r.counts if t not in (keys.pose_key(FLEET, "tcr-2"),))


def _poses(rec: Recorder, rid: str, n: int, t0_ns: int = T0, **kw: float) -> None:
    for i in range(n):
        p = m.Pose(robot_id=rid, seq=i, stamp_ns=i, x_m=0.01 * i, y_m=0.0, theta_rad=0.0, v_mps=0.2, omega_radps=0.0)
        rec.write(keys.pose_key(FLEET, rid), codec.encode(msgspec.structs.replace(p, **kw)), t0_ns + i * PERIOD_NS)


def test_a_recorder_that_was_never_closed_is_readable_up_to_its_last_chunk(tmp_path: Path) -> None:
    live, killed = tmp_path / "live.mcap", tmp_path / "killed.mcap"
    rec = Recorder(live, fleet=FLEET, flush_every_s=1.0)
    _poses(rec, "tcr-1", 70)  # 3.45 s at 20 Hz
    # what the OS has at this moment is what a SIGKILL leaves: copy it, then finish the live one
    shutil.copyfile(live, killed)
    rec.close()
    r = read_recording(killed)
    assert not r.complete
    # chunks were completed at the first message 1 s of log time after the previous flush:
    # seq 20 (t = 1.0 s) and seq 40 (t = 2.0 s) ... and seq 60; 61..69 were still in memory
    assert r.poses["tcr-1"].seq.tolist() == list(range(61))
    full = read_recording(live)
    assert full.complete and full.poses["tcr-1"].seq.tolist() == list(range(70))
    # every prefix of the killed file reads (a cut record at the end is left out), and a longer
    # prefix never holds fewer poses; only a file cut inside its header is refused, in one line
    data = killed.read_bytes()
    cut = tmp_path / "cut.mcap"
    seen = []
    for end in range(0, len(data) + 1, 13):
        cut.write_bytes(data[:end])
        try:
            seen.append(len(read_recording(cut).poses.get("tcr-1", [])))
        except TcrError as err:
            assert end < 200 and "not a readable MCAP file" in str(err) and "\n" not in str(err)
    assert seen == sorted(seen) and seen[-1] <= 61 and 61 in seen + [len(read_recording(killed).poses["tcr-1"])]
    # recover_recording writes a finished, indexed copy
    fixed = tmp_path / "fixed.mcap"
    assert recover_recording(killed, fixed) == 61
    with open(fixed, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary().statistics.message_count == 61
        assert [msgspec.json.decode(x.data, type=m.Pose).seq for _, _, x in reader.iter_messages()] == list(range(61))


def test_flush_if_due_completes_a_chunk_when_idle(tmp_path: Path) -> None:
    live, snap = tmp_path / "live.mcap", tmp_path / "snap.mcap"
    with Recorder(live, fleet=FLEET, flush_every_s=1.0) as rec:
        _poses(rec, "tcr-1", 5)  # 0.2 s: no automatic flush yet
        shutil.copyfile(live, snap)
        assert len(read_recording(snap).poses.get("tcr-1", [])) == 0
        assert rec.flush_if_due(T0 + 500_000_000) is False
        assert rec.flush_if_due(T0 + 1_000_000_000) is True
        shutil.copyfile(live, snap)
        assert len(read_recording(snap).poses["tcr-1"]) == 5


def test_unwritable_or_unreadable_paths_are_one_line(tmp_path: Path) -> None:
    with pytest.raises(TcrError, match="cannot write"):
        Recorder(tmp_path / "no" / "such" / "dir.mcap")
    with pytest.raises(TcrError, match="cannot read"):
        read_recording(tmp_path / "missing.mcap")
    not_mcap = tmp_path / "x.mcap"
    not_mcap.write_text("hello, world\n")
    with pytest.raises(TcrError, match="not a readable MCAP file"):
        read_recording(not_mcap)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--fleet", "a/b", "--out", "{tmp}/r.mcap"], "fleet name 'a/b'"),
        (["--fleet", "f1", "--out", "{tmp}/nodir/r.mcap"], "no directory"),
        (["--fleet", "f1", "--out", "{tmp}"], "is a directory"),
        (["--fleet", "f1", "--out", "{tmp}/exists.mcap"], "exists (--force overwrites it)"),
        (["--fleet", "f1", "--out", "{tmp}/r.mcap", "--seconds", "-1"], "must be >= 0"),
    ],
)
def test_tcr_record_bad_input_is_one_line_before_any_session(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], needle: str
) -> None:
    (tmp_path / "exists.mcap").write_bytes(b"keep me")
    before = sorted(p.name for p in tmp_path.iterdir())
    # --connect to a port nobody listens on: a session would fail or hang, so an error before
    # it is the only way to get this line
    assert cli.main(["record", *[a.replace("{tmp}", str(tmp_path)) for a in argv], "--mode", "client",
                     "--connect", "tcp/127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tcr record: error: ") and needle in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    assert (tmp_path / "exists.mcap").read_bytes() == b"keep me"


# --------------------------------------------------------------------------- figures from recordings


def test_plot_of_a_sim_csv_folder_is_the_figures_of_tcr_sim(tmp_path: Path) -> None:
    # the whole case (30 s): the leader's plan ends inside the run, so the CSV holds all of the
    # reference that tcr sim --plot draws
    assert cli.main(["sim", "paper-case1-corrected", "-q", "--csv", str(tmp_path / "csv"), "--plot", str(tmp_path / "sim")]) == 0
    assert cli.main(["plot", str(tmp_path / "csv"), "--out", str(tmp_path / "plot"), "--scenario", "paper-case1-corrected",
                     "--title", "paper-case1-corrected"]) == 0
    for name in ("trajectories", "velocities", "leader_error", "formation_error"):
        assert (tmp_path / "plot" / f"{name}.png").read_bytes() == (tmp_path / "sim" / f"{name}.png").read_bytes(), name


def test_bad_csv_folder_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "tcr-1.csv").write_text("t_s,x_m\n0,1\n")
    assert cli.main(["plot", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    assert cli.main(["plot", str(tmp_path / "nothing-here"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "tcr-1.csv: line 1: expected the header" in err[0] and "no such file or folder" in err[1], err
    assert not (tmp_path / "out").exists()


def test_formation_errors_of_a_recording_are_computed_from_its_poses(tmp_path: Path) -> None:
    """A leader driving straight at 0.2 m/s; tcr-2 exactly in its slot; tcr-3 0.1 m too far,
    from its AssignFollower on; tcr-4 has no command, only statuses saying it follows tcr-1."""
    path = tmp_path / "syn.mcap"
    slot2, slot3, slot4 = (m.Slot(rho_m=1.0, psi_rad=math.pi, beta_rad=0.0), m.Slot(rho_m=2.0, psi_rad=math.pi, beta_rad=0.0),
                           m.Slot(rho_m=1.5, psi_rad=3.5, beta_rad=0.0))
    with Recorder(path, fleet=FLEET) as rec:
        cmd_at = T0 + 10 * PERIOD_NS
        rec.write(keys.cmd_key(FLEET, "tcr-1"), codec.encode(m.AssignLeader(cmd_id=1, plan=m.Plan(
            plan_id=1, start_pose=(0.0, 0.0, 0.0), path=m.LinePath(goal_xy=(10.0, 0.0)),
            speed=m.TrapezoidSpeed(cruise_mps=0.2, accel_mps2=1.0)))), cmd_at)
        for rid, slot in (("tcr-2", slot2), ("tcr-3", slot3)):
            rec.write(keys.cmd_key(FLEET, rid), codec.encode(m.AssignFollower(cmd_id=2, parent_id="tcr-1", slot=slot)), cmd_at)
        rec.write(keys.status_key(FLEET, "tcr-4"), codec.encode(m.Status(robot_id="tcr-4", mode="follower", role="follower",
                                                                          parent_id="tcr-1", slot=slot4, stamp_ns=0)), T0)
        for i in range(60):
            x = 0.2 * 0.05 * i
            lead = (x, 0.0, 0.0)
            placed = {"tcr-1": lead}
            for rid, slot, extra in (("tcr-2", slot2, 0.0), ("tcr-3", slot3, 0.1), ("tcr-4", slot4, 0.0)):
                fx, fy, fth = desired_pose(lead, FSlot(slot.rho_m + extra, slot.psi_rad, slot.beta_rad))
                placed[rid] = (fx, fy, fth)
            for rid, (px, py, pth) in placed.items():
                p = m.Pose(robot_id=rid, seq=i, stamp_ns=i, x_m=px, y_m=py, theta_rad=pth, v_mps=0.2, omega_radps=0.0)
                rec.write(keys.pose_key(FLEET, rid), codec.encode(p), T0 + i * PERIOD_NS)
            if i % 5 == 0:
                st_ = m.Status(robot_id="tcr-1", mode="leader", role="leader", plan_id=1, error=(0.001 * i, 0.0, 0.0), stamp_ns=i)
                rec.write(keys.status_key(FLEET, "tcr-1"), codec.encode(st_), T0 + i * PERIOD_NS + 500)
    r = read_recording(path)
    tl = role_timeline(r)
    assert [s.role for s in tl["tcr-4"]] == ["follower"] and tl["tcr-4"][0].parent == "tcr-1"
    res = result_from_recording(r, load_scenario("demo-place"))
    assert [tr.id for tr in res.robots] == ["tcr-1", "tcr-2", "tcr-3", "tcr-4"]
    assert [tr.role for tr in res.robots] == ["leader", "follower", "follower", "follower"]
    assert res.scenario.name == FLEET and res.t[1] - res.t[0] == pytest.approx(0.05)
    before = res.t < 10 * 0.05 - 1e-6  # before the commands arrived: tcr-2 and tcr-3 had no slot
    e2, e3, e4 = (res.robot(r_).error for r_ in ("tcr-2", "tcr-3", "tcr-4"))
    assert np.isnan(e2[before]).all() and np.isnan(e3[before]).all()
    after = ~before & (res.t > 0.06)  # away from the first pose (tcr-4's later stamps)
    assert np.nanmax(np.abs(e2[after])) < 1e-9
    assert np.allclose(e3[after, 0], 0.1, atol=1e-9) and np.nanmax(np.abs(e3[after, 1:])) < 1e-9
    assert np.nanmax(np.abs(e4[after])) < 1e-9 and not np.isnan(e4[after]).any()  # from statuses
    lead = res.robot("tcr-1")
    ok = ~np.isnan(lead.error[:, 0])
    assert ok.sum() > 30 and np.allclose(lead.error[ok, 0], 0.001 * res.t[ok] / 0.05, atol=2e-4)  # interpolated
    assert res.reference.x[0] == 0.0 and res.reference.x[-1] == pytest.approx(10.0)
    assert np.allclose(res.robot("tcr-2").u[:, 0][res.t[:-1] > 0.01], 0.2)
    written = cli.main(["plot", str(path), "--out", str(tmp_path / "fig"), "--scenario", "demo-place"])
    assert written == 0
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == [
        "formation_error.png", "leader_error.png", "trajectories.png", "velocities.png"]


def test_a_recording_without_a_leader_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "idle.mcap"
    with Recorder(path, fleet=FLEET) as rec:
        _poses(rec, "tcr-1", 5)
    assert cli.main(["plot", str(path), "--out", str(tmp_path / "fig")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no leader" in err[0], err
