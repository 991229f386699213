"""A fleet spread over network namespaces: one per host (the router's, the supervisor's, an
operator's, one per robot), a bridge in the router's namespace and a veth link to each host, all
addresses 10.213.0.x inside those namespaces (nothing is added to the test machine's own network).
`tcr router` runs on the router host; the supervisor and the agents are Zenoh clients of it. The
test places paper-case1-corrected, then checks the restart rule of deploy/systemd: an agent or a
supervisor that is restarted (as `Restart=on-failure` does) comes back without resuming or
re-sending a placement. Every process is stopped by its pid and every namespace deleted, whatever
happens. A second test runs the robots as Zenoh peers of one LAN, as DESIGN.md's Scale section has
them. Skipped where namespaces cannot be made (not root, no `ip`)."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from agents.demo import Fleet
from tests.integration.conftest import until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

ROOT = Path(__file__).resolve().parents[2]
PREFIX = "tcrit"  # namespaces are tcrit-<pid of the test process>-<host>
SUBNET = "10.213.0"
ROUTER_IP = f"{SUBNET}.1"
PORT = 7447
ENDPOINT = f"tcp/{ROUTER_IP}:{PORT}"
SCENARIO = "paper-case1-corrected"
ROBOTS = ["tcr-1", "tcr-2", "tcr-3"]
HOSTS = ["sv", "op", "r1", "r2", "r3"]  # besides the router's "rt"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, stdin=subprocess.DEVNULL)
    if check and r.returncode != 0:
        raise AssertionError(f"`ip {' '.join(args)}` failed: {r.stderr.strip()}")
    return r


def _remove_stale_namespaces() -> None:
    """Namespaces of an earlier run of this test whose process is gone (a run killed hard)."""
    r = _ip("netns", "list", check=False)
    for line in r.stdout.splitlines():
        m = re.match(rf"({PREFIX}-(\d+)-\w+)", line)
        if m and not Path(f"/proc/{m.group(2)}").exists():
            _ip("netns", "del", m.group(1), check=False)


@pytest.fixture(scope="module")
def netns_ok() -> None:
    """Skip unless this machine lets us make namespaces, veth pairs and a bridge."""
    if shutil.which("ip") is None:
        pytest.skip("no `ip` binary (iproute2): network namespaces cannot be made here")
    _remove_stale_namespaces()
    probe = f"{PREFIX}-{os.getpid()}-probe"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        pytest.skip(f"`ip netns add` is not permitted here (needs root or CAP_SYS_ADMIN): {r.stderr.strip()}")
    try:
        for args in (("link", "add", "pa", "type", "veth", "peer", "name", "pb"), ("link", "add", "br0", "type", "bridge")):
            r = _ip("-n", probe, *args, check=False)
            if r.returncode != 0:
                pytest.skip(f"`ip link add ... type {args[3]}` failed inside a namespace: {r.stderr.strip()}")
    finally:
        _ip("netns", "del", probe, check=False)


class NetnsLab:
    """The namespaces, their links, and the processes started in them (by name)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.ns = {h: f"{PREFIX}-{os.getpid()}-{h}" for h in ["rt", *HOSTS]}
        self.addr = {h: f"{SUBNET}.{10 + i}" for i, h in enumerate(HOSTS)}
        self.made: list[str] = []
        self.fleet = Fleet(tmp)  # stop_all(): SIGTERM, then SIGKILL, each by its pid
        self.name = f"ns-{os.getpid()}"
        self.last_error = ""

    def up(self) -> None:
        for ns in self.ns.values():
            _ip("netns", "add", ns)
            self.made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        rt = self.ns["rt"]
        _ip("-n", rt, "link", "add", "br0", "type", "bridge")
        _ip("-n", rt, "addr", "add", f"{ROUTER_IP}/24", "dev", "br0")
        _ip("-n", rt, "link", "set", "br0", "up")
        for h in HOSTS:
            # made inside the router's namespace, its peer end goes straight into the host's
            _ip("-n", rt, "link", "add", f"v{h}", "type", "veth", "peer", "name", "eth0", "netns", self.ns[h])
            _ip("-n", rt, "link", "set", f"v{h}", "master", "br0", "up")
            _ip("-n", self.ns[h], "addr", "add", f"{self.addr[h]}/24", "dev", "eth0")
            _ip("-n", self.ns[h], "link", "set", "eth0", "up")

    def cmd(self, host: str, *args: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns[host], sys.executable, "-m", "agents.cli", *args]

    def start(self, name: str, host: str, *args: str) -> subprocess.Popen:
        """A long-running `tcr ...` in a host's namespace (`ip netns exec` execs it: same pid)."""
        with open(self.tmp / f"{name}.log", "w") as log:
            p = subprocess.Popen(self.cmd(host, *args), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self.fleet.procs[name] = p
        return p

    def log(self, name: str) -> str:
        path = self.tmp / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def tcr(self, *args: str, timeout_s: float = 20.0) -> subprocess.CompletedProcess[str]:
        """A one-shot `tcr ...` on the operator's host, as a Zenoh client of the router."""
        return subprocess.run(
            self.cmd("op", *args, "--mode", "client", "--connect", ENDPOINT),
            capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL,
        )

    def status(self) -> dict:
        """The supervisor's view, asked from the operator's namespace; {} when nobody answers."""
        r = self.tcr("status", "--fleet", self.name, "--json", "-", "--timeout", "3")
        if r.returncode != 0:
            self.last_error = r.stderr.strip()
            return {}
        return json.loads(r.stdout)

    def check_alive(self, what: str) -> None:
        """Fail at once, with the end of its log, when a process we started has exited."""
        dead = self.fleet.dead()
        if dead:
            tails = {n: self.log(n)[-1500:] for n in dead}
            raise AssertionError(f"while waiting for {what}: {', '.join(dead)} exited: {json.dumps(tails, indent=1)}")

    def down(self) -> None:
        try:
            self.fleet.stop_all()
        finally:
            for ns in reversed(self.made):
                _ip("netns", "del", ns, check=False)
            self.made.clear()


@pytest.fixture
def lab(netns_ok: None, tmp_path: Path) -> Iterator[NetnsLab]:
    lab = NetnsLab(tmp_path)
    try:
        lab.up()
        yield lab
    finally:
        lab.down()


def settled(st: dict, rids: list[str], band: float = 0.02) -> bool:
    """As in test_fleet.py: each follower following, its (rho, psi) errors inside the band."""
    robots = st.get("robots", {})
    for rid in rids:
        e = robots.get(rid, {}).get("error")
        if robots.get(rid, {}).get("role") != "follower" or not e or abs(e[0]) >= band or abs(e[1]) >= band:
            return False
    return True


def until_status(lab: NetnsLab, what: str, cond: Callable[[dict], Any], timeout_s: float) -> dict:
    """Poll the status until cond(status) holds; fail with what we waited for and the last one."""
    end = time.monotonic() + timeout_s
    st: dict = {}
    while time.monotonic() < end:
        lab.check_alive(what)
        st = lab.status()
        if st and cond(st):
            return st
        time.sleep(0.2)
    last = json.dumps(st, default=str)[:3000] if st else f"no answer ({lab.last_error})"
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}; last status: {last}")


def hold(what: str, cond: Callable[[dict], Any], duration_s: float, lab: NetnsLab) -> int:
    """cond(status) must be true on every check for duration_s (something must NOT happen);
    returns how many checks were made."""
    end = time.monotonic() + duration_s
    n = 0
    while time.monotonic() < end or n < 2:
        lab.check_alive(what)
        st = lab.status()
        assert st, f"{what}: no status ({lab.last_error})"
        assert cond(st), f"{what}: broken by {json.dumps(st, default=str)[:2000]}"
        n += 1
    return n


def start_router(lab: NetnsLab) -> None:
    """`tcr router` with deploy/zenoh/router.json5 on the router's host; until it listens."""
    lab.start("router", "rt", "router", "--zenoh-config", str(ROOT / "deploy" / "zenoh" / "router.json5"), "--listen", ENDPOINT)
    until("the router listening", lambda: "listening on" in lab.log("router") or lab.fleet.dead(), 15.0, 0.05)
    assert not lab.fleet.dead(), {n: lab.log(n) for n in lab.fleet.dead()}


def test_placement_across_namespaces_and_the_restart_rule(lab: NetnsLab) -> None:
    name, timing = lab.name, dict[str, Any]()
    # the supervisor's host comes up before the router's: with the client config of
    # deploy/zenoh (connect timeout -1, retries) it waits for the router instead of exiting. The
    # endpoint is in the file, not in --connect, which would replace the file's whole connect
    # table (agents/zenoh_cfg.py config_dict), retries included
    cfg = json.loads((ROOT / "deploy" / "zenoh" / "client-example.json5").read_text())
    cfg["connect"]["endpoints"] = [ENDPOINT]
    (lab.tmp / "client.json5").write_text(json.dumps(cfg))
    sup_args = ("supervisor", "--fleet", name, "--report-dir", str(lab.tmp / "as-placed"),
                "--mode", "client", "--zenoh-config", str(lab.tmp / "client.json5"))
    sup = lab.start("supervisor", "sv", *sup_args)
    with pytest.raises(subprocess.TimeoutExpired):
        sup.wait(timeout=3.0)  # still there, not given up, while no router answers
    assert " ready" not in lab.log("supervisor")

    t0 = time.monotonic()
    start_router(lab)
    agent_args = {}
    for i, rid in enumerate(ROBOTS, start=1):
        agent_args[rid] = ("agent", "--id", rid, "--fleet", name, "--scenario", SCENARIO,
                           "--mode", "client", "--connect", ENDPOINT)
        lab.start(rid, f"r{i}", *agent_args[rid])
    until("the supervisor connected", lambda: " ready" in lab.log("supervisor"), 15.0, 0.05)
    until_status(lab, "every robot alive", lambda s: set(ROBOTS) <= set(s.get("alive", [])), 30.0)
    timing["router_start_to_all_alive_s"] = time.monotonic() - t0

    r = lab.tcr("place", "--fleet", name, SCENARIO)
    assert r.returncode == 0, r.stderr
    t_place = time.monotonic()
    st = until_status(lab, "both followers inside the settling band", lambda s: settled(s, ["tcr-2", "tcr-3"]), 45.0)
    timing["place_to_settled_s"] = time.monotonic() - t_place
    assert st["formation"]["leader"] == "tcr-1" and st["formation"]["phase"] == "place"
    for rid, rho in (("tcr-2", 1.0), ("tcr-3", 2.0)):
        rs = st["robots"][rid]
        assert (rs["role"], rs["parent_id"], rs["slot"]["rho_m"], rs["mode"]) == ("follower", "tcr-1", rho, "follower")
    if shutil.which("ss") is not None:  # clients: every robot's only link is to the router
        for host in ("r1", "r2", "r3"):
            assert tcp_peers(lab, host) == {ROUTER_IP}, (host, tcp_peers(lab, host))
    # one-way parent pose latency, router in between (one machine: the stamps share a clock)
    timing["parent_pose_latency_p50_us"] = {rid: st["robots"][rid]["latency_p50_us"] for rid in ("tcr-2", "tcr-3")}
    reports = until_status(lab, "the as-placed report", lambda s: s.get("reports"), 45.0)["reports"]
    timing["place_to_report_s"] = time.monotonic() - t_place
    assert Path(reports[0]["md"]).read_text().startswith(f"# As placed: {SCENARIO}")

    # an agent crashes and is restarted (what Restart=on-failure does): it comes back idle
    tcr3 = lab.fleet.procs["tcr-3"]
    os.kill(tcr3.pid, signal.SIGKILL)
    tcr3.wait(timeout=5.0)
    t_restart = time.monotonic()
    lab.start("tcr-3", "r3", *agent_args["tcr-3"])

    def fresh_tcr3(s: dict) -> bool:
        r3 = s.get("robots", {}).get("tcr-3", {})
        return "tcr-3" in s.get("alive", []) and r3.get("commands_received") == {} and r3.get("role") == "none"

    until_status(lab, "tcr-3 back, a fresh process", fresh_tcr3, 20.0)
    timing["agent_restart_to_alive_s"] = time.monotonic() - t_restart
    hold("tcr-3 stays idle and is sent nothing", lambda s: fresh_tcr3(s) and s["robots"]["tcr-3"]["mode"] == "idle"
         and s["commands_sent"]["tcr-3"] == {"place/AssignFollower": 1}, 3.0, lab)

    # the supervisor crashes and is restarted: whatever it learns from the robots, it sends nothing
    os.kill(sup.pid, signal.SIGKILL)
    sup.wait(timeout=5.0)
    lab.start("supervisor", "sv", *sup_args)

    def new_supervisor(s: dict) -> bool:  # only the new process can answer: the old one is dead
        return set(ROBOTS) <= set(s.get("alive", [])) and set(ROBOTS) <= set(s.get("robots", {}))

    until_status(lab, "the new supervisor answering", new_supervisor, 20.0)
    received = {"tcr-1": {"AssignLeader": 1}, "tcr-2": {"AssignFollower": 1}, "tcr-3": {}}
    hold("nothing re-sent after the supervisor's restart", lambda s: new_supervisor(s) and s["commands_sent"] == {}
         and {r: s["robots"][r]["commands_received"] for r in ROBOTS} == received
         and s["robots"]["tcr-2"]["role"] == "follower", 3.0, lab)
    assert not lab.fleet.dead(), {n: lab.log(n)[-2000:] for n in lab.fleet.dead()}
    print(f"netns timing: {json.dumps(timing)}")


def tcp_peers(lab: NetnsLab, host: str) -> set[str]:
    """The remote addresses of the established TCP connections in a host's namespace."""
    r = subprocess.run(["ip", "netns", "exec", lab.ns[host], "ss", "-Htn", "state", "established"],
                       capture_output=True, text=True, timeout=10, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    return {line.split()[-1].rsplit(":", 1)[0] for line in r.stdout.splitlines() if line.strip()}


def test_lan_peers_place_and_talk_to_each_other_directly(lab: NetnsLab) -> None:
    """Robots on one LAN as Zenoh peers (DESIGN.md, Scale): they find each other through the
    router (gossip) and the followers take their parent's poses over a direct link."""
    if shutil.which("ss") is None:
        pytest.skip("no `ss` (iproute2) to look at the connections")
    name = lab.name
    start_router(lab)
    lab.start("supervisor", "sv", "supervisor", "--fleet", name, "--report-dir", str(lab.tmp / "as-placed"),
              "--mode", "client", "--connect", ENDPOINT)
    for i, rid in enumerate(ROBOTS, start=1):
        host = f"r{i}"
        lab.start(rid, host, "agent", "--id", rid, "--fleet", name, "--scenario", SCENARIO, "--mode", "peer",
                  "--listen", f"tcp/{lab.addr[host]}:0", "--connect", ENDPOINT)
    until_status(lab, "every robot alive", lambda s: set(ROBOTS) <= set(s.get("alive", [])), 30.0)
    r = lab.tcr("place", "--fleet", name, SCENARIO)
    assert r.returncode == 0, r.stderr
    t_place = time.monotonic()
    st = until_status(lab, "both followers inside the settling band", lambda s: settled(s, ["tcr-2", "tcr-3"]), 45.0)
    took = time.monotonic() - t_place
    # each follower's host holds a connection to the leader's host, not only to the router
    for host in ("r2", "r3"):
        assert lab.addr["r1"] in tcp_peers(lab, host), (host, tcp_peers(lab, host))
    lat = {rid: st["robots"][rid]["latency_p50_us"] for rid in ("tcr-2", "tcr-3")}
    print(f"netns peers: place_to_settled_s {took:.1f}, parent_pose_latency_p50_us {json.dumps(lat)}")
    assert not lab.fleet.dead(), {n: lab.log(n)[-2000:] for n in lab.fleet.dead()}
