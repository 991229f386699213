"""Transport security on loopback: mTLS with the fleet's certificates (tcr certs init) and the
router's access control (router-acl.json), enforced by a real `tcr router` process.

Negative results ("never reaches a subscriber") are proved without sleeping: after the forbidden
message the same session sends an allowed one on the same link, at the same priority, to the
same receiving session, whose subscribers fill FIFO channels from the one network thread. When
the allowed marker has arrived, the forbidden message, had the router forwarded it, would have
arrived before it. Every test also shows the allowed path working, so none passes by silence.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.integration.conftest import until

zenoh = pytest.importorskip("zenoh")

from agents import certs_cmd  # noqa: E402
from agents.demo import Fleet, scenario_text, wait_port  # noqa: E402
from agents.request_cmd import ask  # noqa: E402
from agents.zenoh_cfg import free_tcp_port, loopback_session  # noqa: E402
from fleet.errors import TcrError  # noqa: E402
from protocols import codec, keys  # noqa: E402
from protocols import messages as m  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

FLEET = "sec"
BLOCK = {"congestion_control": zenoh.CongestionControl.BLOCK}


class Pki:
    def __init__(self, root: Path) -> None:
        self.dir = root / "certs"
        self.other = root / "other-ca"
        assert certs_cmd.main(["init", str(self.dir), "--fleet", FLEET, "--robots", "tcr-1,tcr-2", "--operators", "alice",
                               "--routers", "main,edge"]) == 0
        assert certs_cmd.main(["init", str(self.other), "--fleet", FLEET, "--robots", "tcr-1,tcr-2", "--operators", "alice"]) == 0


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    return Pki(tmp_path_factory.mktemp("pki"))


@pytest.fixture(scope="module")
def router(pki: Pki, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """`tcr router` over mTLS with the fleet's access control; yields its endpoint."""
    logs = tmp_path_factory.mktemp("router-logs")
    port = free_tcp_port()
    endpoint = f"tls/127.0.0.1:{port}"
    procs = Fleet(logs)
    try:
        procs.start("router", "router", "--listen", endpoint, "--zenoh-config", str(pki.dir / certs_cmd.ACL_FILE),
                    "--tls-dir", str(pki.dir), "--tls-name", "router-main")
        wait_port(port, 10.0)
        until("the router's access control", lambda: "access control: " in (logs / "router.log").read_text(), 5.0, 0.02)
        yield endpoint
    finally:
        procs.stop_all()


class Sessions:
    """Sessions of the test process, every one closed in teardown."""

    def __init__(self, endpoint: str, pki: Pki) -> None:
        self.endpoint, self.pki = endpoint, pki
        self.open: list = []

    def member(self, stem: str):  # noqa: ANN201 - zenoh.Session
        s = loopback_session(self.endpoint, str(self.pki.dir), stem)
        self.open.append(s)
        return s

    def raw(self, tls: dict, endpoint: str | None = None, timeout_ms: int = 1000):  # noqa: ANN201
        """A client with a hand-written link config (for the certificates that must fail)."""
        cfg = {"mode": "client", "connect": {"endpoints": [endpoint or self.endpoint], "timeout_ms": timeout_ms},
               "scouting": {"multicast": {"enabled": False}}, "transport": {"link": {"tls": tls}}}
        s = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
        self.open.append(s)
        return s

    def close(self) -> None:
        for s in self.open:
            s.close()


@pytest.fixture
def sessions(router: str, pki: Pki) -> Iterator[Sessions]:
    s = Sessions(router, pki)
    try:
        yield s
    finally:
        s.close()


def fifo() -> object:
    return zenoh.handlers.FifoChannel(256)


def drain(sub) -> list[bytes]:  # noqa: ANN001
    out = []
    while (s := sub.try_recv()) is not None:
        out.append(s.payload.to_bytes())
    return out


def wait_for(sub, payload: bytes, what: str, timeout_s: float = 5.0) -> list[bytes]:  # noqa: ANN001
    """Everything the channel received up to and including payload (which must come)."""
    got: list[bytes] = []

    def arrived() -> bool:
        got.extend(drain(sub))
        return payload in got

    until(what, arrived, timeout_s, 0.005)
    return got


def live(pub, key: str, sub, what: str, timeout_s: float = 5.0) -> None:  # noqa: ANN001
    """Put on key from pub until sub (declared on the receiving session) hears it: the route
    exists. Then one last probe, waited for, so that every earlier probe is consumed."""
    n = 0

    def heard() -> bool:
        nonlocal n
        n += 1
        pub.put(key, b"probe-%d" % n, **BLOCK)
        return any(p.startswith(b"probe-") for p in drain(sub))

    until(what, heard, timeout_s, 0.02)
    pub.put(key, b"probe-last", **BLOCK)
    wait_for(sub, b"probe-last", what, timeout_s)


K = {
    "cmd1": keys.cmd_key(FLEET, "tcr-1"), "cmd2": keys.cmd_key(FLEET, "tcr-2"),
    "pose1": keys.pose_key(FLEET, "tcr-1"), "pose2": keys.pose_key(FLEET, "tcr-2"), "poses": keys.all_poses(FLEET),
    "estop": keys.estop_key(FLEET), "clock": keys.clock_key(FLEET),
}


# ---------------------------------------------------------------------------------- who may connect
def test_only_a_certificate_of_the_fleet_ca_connects(sessions: Sessions, pki: Pki) -> None:
    d, o = pki.dir, pki.other
    ca = str(d / "ca.crt")
    ok = sessions.raw({"root_ca_certificate": ca, "enable_mtls": True,
                       "connect_certificate": str(d / "robot-tcr-1.crt"), "connect_private_key": str(d / "robot-tcr-1.key")},
                      timeout_ms=5000)
    assert ok is not None
    refused = {
        "no certificate": {"root_ca_certificate": ca, "enable_mtls": True},
        "certificate of another CA": {"root_ca_certificate": ca, "enable_mtls": True,
                                      "connect_certificate": str(o / "robot-tcr-1.crt"), "connect_private_key": str(o / "robot-tcr-1.key")},
        "certificate not presented (enable_mtls unset)": {"root_ca_certificate": ca,
                                                          "connect_certificate": str(d / "robot-tcr-1.crt"), "connect_private_key": str(d / "robot-tcr-1.key")},
        "another CA's router expected": {"root_ca_certificate": str(o / "ca.crt"), "enable_mtls": True,
                                         "connect_certificate": str(o / "robot-tcr-1.crt"), "connect_private_key": str(o / "robot-tcr-1.key")},
    }
    for what, tls in refused.items():
        with pytest.raises(zenoh.ZError):
            sessions.raw(tls)
            pytest.fail(f"{what}: connected")
    with pytest.raises(zenoh.ZError):  # plain TCP to the TLS port
        sessions.raw({}, endpoint=sessions.endpoint.replace("tls/", "tcp/"))


def test_open_session_names_the_tls_failure(sessions: Sessions, pki: Pki, tmp_path: Path) -> None:
    """The shared flags turn a refused handshake into one line (a stranger's certificate)."""
    strangers = tmp_path / "strangers"
    assert certs_cmd.main(["init", str(strangers), "--fleet", FLEET, "--robots", "tcr-1"]) == 0
    with pytest.raises(TcrError) as info:
        loopback_session(sessions.endpoint, str(strangers), "robot-tcr-1")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("zenoh: ") and "robot-tcr-1.crt" in msg and "/root/.cargo" not in msg


def test_a_certificate_missing_from_the_acl_gets_nothing_through(sessions: Sessions, pki: Pki) -> None:
    """A robot certified after the router loaded its ACL connects (mTLS) but is denied by
    default: neither its pose nor an e-stop of its reaches anyone."""
    if not (pki.dir / "robot-tcr-9.crt").exists():
        assert certs_cmd.main(["add", str(pki.dir), "--robots", "tcr-9"]) == 0
    stranger = sessions.member("robot-tcr-9")
    r1, watch, op = sessions.member("robot-tcr-1"), sessions.member("robot-tcr-2"), sessions.member("operator-alice")
    poses, estop = watch.declare_subscriber(K["poses"], fifo()), watch.declare_subscriber(K["estop"], fifo())
    status = sessions.member("supervisor").declare_queryable(keys.supervisor_key(FLEET, "status"), fifo())
    live(r1, K["pose1"], poses, "tcr-1's pose at tcr-2")
    live(op, K["estop"], estop, "the operator's e-stop at tcr-2")
    stranger.put(keys.pose_key(FLEET, "tcr-9"), b"stranger", **BLOCK)
    stranger.put(K["estop"], b"stranger", **BLOCK)
    # barrier: the router answers the stranger's (denied) query on the same link after judging
    # the puts above, so anything of theirs it forwarded is queued to tcr-2 before the marker
    assert [r for r in stranger.get(keys.supervisor_key(FLEET, "status"), timeout=5.0) if r.ok is not None] == []
    assert status.try_recv() is None
    r1.put(K["pose1"], b"marker", **BLOCK)
    assert b"stranger" not in wait_for(poses, b"marker", "the marker")
    assert drain(estop) == []


# ---------------------------------------------------------------------------------- who may command
def test_a_robot_certificate_commands_no_robot(sessions: Sessions) -> None:
    r1 = sessions.member("robot-tcr-1")
    r2 = sessions.member("robot-tcr-2")
    attacker = sessions.member("robot-tcr-1")  # tcr-1's certificate in another process
    sup = sessions.member("supervisor")
    cmd1, cmd2 = r1.declare_subscriber(K["cmd1"], fifo()), r2.declare_subscriber(K["cmd2"], fifo())
    poses1, poses2 = r1.declare_subscriber(K["poses"], fifo()), r2.declare_subscriber(K["poses"], fifo())
    live(sup, K["cmd1"], cmd1, "the supervisor's command at tcr-1")
    live(sup, K["cmd2"], cmd2, "the supervisor's command at tcr-2")
    live(attacker, K["pose1"], poses1, "the attacker's pose marker route to tcr-1")
    live(attacker, K["pose1"], poses2, "the attacker's pose marker route to tcr-2")
    for key in (K["cmd1"], K["cmd2"], f"tcr/{FLEET}/robot/*/cmd", f"tcr/{FLEET}/**"):
        attacker.put(key, b"forged", **BLOCK)
    attacker.delete(K["cmd2"])
    attacker.put(K["pose1"], b"marker", **BLOCK)
    assert b"forged" not in wait_for(poses1, b"marker", "the marker at tcr-1")
    assert b"forged" not in wait_for(poses2, b"marker", "the marker at tcr-2")
    assert drain(cmd1) == [] and drain(cmd2) == [], "a robot's command reached a robot"
    sup.put(K["cmd2"], b"legit", **BLOCK)
    wait_for(cmd2, b"legit", "the supervisor's command after the forgeries")


def test_a_robot_neither_stops_the_fleet_nor_ticks_its_clock(sessions: Sessions) -> None:
    attacker = sessions.member("robot-tcr-1")
    r2 = sessions.member("robot-tcr-2")
    sup, op = sessions.member("supervisor"), sessions.member("operator-alice")
    estop, clock, poses = (r2.declare_subscriber(K[k], fifo()) for k in ("estop", "clock", "poses"))
    live(attacker, K["pose1"], poses, "the attacker's marker route")
    live(sup, K["estop"], estop, "the supervisor's e-stop")
    live(sup, K["clock"], clock, "the supervisor's clock")
    attacker.put(K["estop"], codec.encode(m.EStop(engaged=True, reason="forged", issued_by="tcr-1", stamp_ns=1)), **BLOCK)
    attacker.put(K["clock"], codec.encode(m.ClockTick(tick=99, period_s=0.05)), **BLOCK)
    attacker.put(K["pose1"], b"marker", **BLOCK)
    wait_for(poses, b"marker", "the marker")
    assert drain(estop) == [] and drain(clock) == [], "a robot's e-stop or tick reached a robot"
    op_estop = codec.encode(m.EStop(engaged=True, reason="operator", issued_by="alice", stamp_ns=2))
    op.put(K["estop"], op_estop, **BLOCK)
    wait_for(estop, op_estop, "the operator's e-stop")
    sup.put(K["estop"], b"supervisor-estop", **BLOCK)
    wait_for(estop, b"supervisor-estop", "the supervisor's e-stop")


def test_a_robot_cannot_ask_the_supervisor(sessions: Sessions) -> None:
    attacker = sessions.member("robot-tcr-1")
    sup, op = sessions.member("supervisor"), sessions.member("operator-alice")
    verbs = ("place", "recover", "stop", "estop", "resume", "status")
    queryables = {v: sup.declare_queryable(keys.supervisor_key(FLEET, v), fifo()) for v in verbs}
    poses = sup.declare_subscriber(K["poses"], fifo())
    live(attacker, K["pose1"], poses, "the attacker's marker route")

    def answered(s, verb: str, timeout_s: float) -> list[bytes]:  # noqa: ANN001
        replies = s.get(keys.supervisor_key(FLEET, verb), payload=b"req", timeout=timeout_s)
        q = until(f"the {verb} query at the supervisor", lambda: queryables[verb].try_recv(), timeout_s, 0.005)
        q.reply(keys.supervisor_key(FLEET, verb), b"ok")
        q.drop()
        return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]

    assert answered(op, "status", 5.0) == [b"ok"]  # the route works for an operator
    pending = [attacker.get(keys.supervisor_key(FLEET, v), payload=b"forged", timeout=2.0) for v in verbs]
    attacker.put(K["pose1"], b"marker", **BLOCK)
    wait_for(poses, b"marker", "the marker")
    for v in verbs:
        assert queryables[v].try_recv() is None, f"a robot's {v} query reached the supervisor"
    for v, replies in zip(verbs, pending):
        assert [r for r in replies if r.ok is not None] == [], f"a robot's {v} query was answered"
    assert answered(op, "place", 5.0) == [b"ok"]


def test_a_robot_cannot_pose_as_another(sessions: Sessions) -> None:
    """Not another's pose, queryable, liveliness token, nor listening to its commands."""
    attacker = sessions.member("robot-tcr-1")
    r2 = sessions.member("robot-tcr-2")
    sup = sessions.member("supervisor")
    alive = sup.liveliness().declare_subscriber(keys.all_alive(FLEET), fifo(), history=True)
    poses = sup.declare_subscriber(K["poses"], fifo())
    eavesdrop = attacker.declare_subscriber(K["cmd2"], fifo())
    wide = attacker.declare_subscriber(f"tcr/{FLEET}/**", fifo())
    estop = attacker.declare_subscriber(K["estop"], fifo())  # declared after: its route proves theirs was judged
    r2q = r2.declare_queryable(keys.status_key(FLEET, "tcr-2"), lambda q: q.reply(keys.status_key(FLEET, "tcr-2"), b"real"))
    fake_q = attacker.declare_queryable(keys.status_key(FLEET, "tcr-2"), lambda q: q.reply(keys.status_key(FLEET, "tcr-2"), b"fake"))
    live(attacker, K["pose1"], poses, "the attacker's pose at the supervisor")
    forged_token = attacker.liveliness().declare_token(keys.alive_key(FLEET, "tcr-2"))
    wild_token = attacker.liveliness().declare_token(f"tcr/{FLEET}/alive/*")
    own_token = attacker.liveliness().declare_token(keys.alive_key(FLEET, "tcr-1"))

    def tokens() -> set[str]:
        seen = set()
        while (s := alive.try_recv()) is not None:
            seen.add(str(s.key_expr))
        return seen

    seen: set[str] = set()

    def own_seen() -> bool:
        seen.update(tokens())
        return keys.alive_key(FLEET, "tcr-1") in seen

    until("tcr-1's own token", own_seen, 5.0, 0.005)
    assert seen == {keys.alive_key(FLEET, "tcr-1")}, f"forged liveliness passed: {sorted(seen)}"
    late = {str(r.ok.key_expr) for r in sessions.member("operator-alice").liveliness().get(keys.all_alive(FLEET), timeout=2.0) if r.ok is not None}
    assert late == {keys.alive_key(FLEET, "tcr-1")}
    attacker.put(K["pose2"], b"forged-pose", **BLOCK)
    attacker.put(K["pose1"], b"marker", **BLOCK)
    assert b"forged-pose" not in wait_for(poses, b"marker", "the marker")
    answers: list[bytes] = []

    def real_answer() -> bool:
        answers.extend(r.ok.payload.to_bytes() for r in sup.get(keys.status_key(FLEET, "tcr-2"), timeout=2.0) if r.ok is not None)
        return b"real" in answers

    until("tcr-2's own status answer", real_answer, 5.0, 0.02)
    assert b"fake" not in answers, "a robot answered for another"
    live(sup, K["estop"], estop, "the e-stop at the attacker")
    sup.put(K["cmd2"], b"for-tcr-2", **BLOCK)
    sup.put(K["estop"], b"sup-marker", **BLOCK)
    wait_for(estop, b"sup-marker", "the marker")
    # the wide subscriber hears what the session receives for its allowed subscriptions (the
    # e-stop) and its own publications, locally; never a command for another robot
    assert drain(eavesdrop) == [] and b"for-tcr-2" not in drain(wide), "a robot listened to another's commands"
    for x in (forged_token, wild_token, own_token, r2q, fake_q):
        x.undeclare()


def test_routers_mesh_over_mtls_and_each_filters_its_own_clients(sessions: Sessions, pki: Pki, tmp_path: Path) -> None:
    """A second router (router:edge) connected to the first: commands cross both; a robot on
    the edge still cannot command a robot on the main router."""
    port = free_tcp_port()
    edge = f"tls/127.0.0.1:{port}"
    procs = Fleet(tmp_path)
    try:
        procs.start("edge", "router", "--listen", edge, "--connect", sessions.endpoint, "--zenoh-config", str(pki.dir / certs_cmd.ACL_FILE),
                    "--tls-dir", str(pki.dir), "--tls-name", "router-edge")
        wait_port(port, 10.0)
        r1 = loopback_session(edge, str(pki.dir), "robot-tcr-1")
        sessions.open.append(r1)
        r2, sup = sessions.member("robot-tcr-2"), sessions.member("supervisor")
        cmd1 = r1.declare_subscriber(K["cmd1"], fifo())
        cmd2, poses = r2.declare_subscriber(K["cmd2"], fifo()), r2.declare_subscriber(K["poses"], fifo())
        live(sup, K["cmd1"], cmd1, "the supervisor's command across both routers", 10.0)
        live(r1, K["pose1"], poses, "tcr-1's pose across both routers", 10.0)
        live(sup, K["cmd2"], cmd2, "the supervisor's command at tcr-2")
        r1.put(K["cmd2"], b"forged", **BLOCK)
        r1.put(K["pose1"], b"marker", **BLOCK)
        wait_for(poses, b"marker", "the marker across both routers")
        assert drain(cmd2) == [], "a robot on the edge router commanded a robot"
    finally:
        procs.stop_all()


# ---------------------------------------------------------------------------------- the runtime
def test_a_secured_fleet_places_and_refuses_a_robots_request(router: str, pki: Pki, tmp_path: Path) -> None:
    """Real supervisor and agents over mTLS under the access control: the operator places, the
    follower hears its leader through the router; a robot's certificate cannot place."""
    name = FLEET
    procs = Fleet(tmp_path)
    tls = ["--tls-dir", str(pki.dir)]
    op = robot = None
    try:
        procs.start("supervisor", "supervisor", "--fleet", name, "--connect", router, "--report-dir", str(tmp_path / "as-placed"),
                    *tls, "--tls-name", "supervisor")
        for rid in ("tcr-1", "tcr-2"):
            procs.start(rid, "agent", "--id", rid, "--fleet", name, "--scenario", "paper-case1-corrected", "--connect", router,
                        *tls, "--tls-name", f"robot-{rid}")
        op = loopback_session(router, str(pki.dir), "operator-alice")
        robot = loopback_session(router, str(pki.dir), "robot-tcr-2")

        def status() -> dict:
            return ask(op, name, "status", m.StatusRequest(), 5.0).data

        def alive() -> set[str]:
            assert not procs.dead(), f"exited early: {procs.dead()}"
            try:
                return set(status()["alive"])
            except TcrError:  # the supervisor is still starting
                return set()

        until("both robots alive", lambda: {"tcr-1", "tcr-2"} <= alive(), 25.0, 0.2)
        text = scenario_text("paper-case1-corrected")
        text = text[: text.index('[[followers]]\nid = "tcr-3"')]
        with pytest.raises(TcrError, match="no supervisor answered"):
            ask(robot, name, "place", m.PlaceRequest(scenario_toml=text), 1.0)
        assert status()["commands_sent"] == {}
        rep = ask(op, name, "place", m.PlaceRequest(scenario_toml=text), 10.0)
        assert rep.ok, rep.message

        def following() -> bool:
            r = status()["robots"]
            f, ld = r.get("tcr-2", {}), r.get("tcr-1", {})
            return f.get("role") == "follower" and f.get("pose_age_s") is not None and f["pose_age_s"] < 0.5 and ld.get("role") == "leader"

        until("tcr-2 following tcr-1's pose", following, 15.0, 0.2)
        assert ask(op, name, "estop", m.EStopRequest(engaged=True, reason="test"), 5.0).ok
        until("both robots in e-stop", lambda: all(status()["robots"][r]["mode"] == "estop" for r in ("tcr-1", "tcr-2")), 10.0, 0.2)
    finally:
        for s in (op, robot):
            if s is not None:
                s.close()
        procs.stop_all()
