"""`tcr bench latency` and `tcr bench fleet --agents N`: the runtime measured on loopback.

latency: a leader and a follower agent (real processes, real time, 20 Hz) in placement; the
follower reports, per period, the time from its parent's pose publication to its own command
being ready (transport + waiting for its period, phase-locked to the parent's, + the MPC step),
plus the transport alone and the step alone; both stamps are the one host's monotonic clock.
With --tls the same measurement runs three times: as the default peers on plain TCP, as TCP
clients of the router, and as clients over mTLS with the router enforcing the fleet's access
control (certificates by tcr certs in a temp folder); then, because sequential runs on a shared
machine drift, pose-sized round trips through a TCP router and an mTLS router in alternating
blocks isolate what TLS itself costs.

fleet: N agent processes in real time at 20 Hz (one leader, N-1 followers in a chain-free star
on rings of slots), Zenoh clients of one router; each reports missed deadlines (overruns) and
the lateness of its period starts (jitter); RSS is read from /proc. N = 50 is the target.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from agents import certs_cmd
from agents.console import Parser, error, table, write_json
from agents.demo import Fleet, scenario_text, wait_alive, wait_port
from agents.loopstats import p99_bound_us
from agents.request_cmd import ask
from agents.zenoh_cfg import free_tcp_port, loopback_session, open_session
from fleet.errors import TcrError
from protocols import keys
from protocols import messages as m


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def cpu_split() -> dict[str, int]:
    """The machine's CPU time so far, in clock ticks, from the first line of /proc/stat."""
    names = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")
    try:
        first = Path("/proc/stat").read_text().splitlines()[0].split()
    except OSError:
        return {}
    return dict(zip(names, (int(v) for v in first[1:9]), strict=False))


def cpu_share(a: dict[str, int], b: dict[str, int]) -> dict[str, float]:
    """Percent of the machine between two cpu_split() readings: busy (user, nice, system, irq,
    softirq), steal (taken by the hypervisor) and idle (with iowait)."""
    if not a or not b:
        return {}
    d = {k: b[k] - a[k] for k in a if k in b}
    total = sum(d.values()) or 1
    busy = sum(d.get(k, 0) for k in ("user", "nice", "system", "irq", "softirq"))
    return {"busy_pct": 100.0 * busy / total, "steal_pct": 100.0 * d.get("steal", 0) / total,
            "idle_pct": 100.0 * (d.get("idle", 0) + d.get("iowait", 0)) / total}


def proc_cpu_s(pid: int) -> float | None:
    """A process's CPU time so far (user + system, all its threads), from /proc/<pid>/stat."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


_ECHO = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
while True:
    d, a = s.recvfrom(64)
    if d == b"end":
        break
    s.sendto(str(time.monotonic_ns() - int(d)).encode(), a)
"""


def wake_floor(gaps_s: tuple[float, ...] = (0.0, 0.05), n: int = 300) -> dict[str, dict]:
    """One-way latency of a bare UDP datagram between two processes on 127.0.0.1, sent back to
    back and with the control period between sends: what the machine itself charges for one
    hop to a sleeping process, with no Zenoh and no Python work in between."""
    child = subprocess.Popen([sys.executable, "-c", _ECHO], stdout=subprocess.PIPE, text=True)
    out: dict[str, dict] = {}
    try:
        port = int(child.stdout.readline())  # type: ignore[union-attr]
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(2.0)
        try:
            for gap in gaps_s:
                xs = []
                for _ in range(n):
                    if gap:
                        time.sleep(gap)  # the gap is what is measured, not synchronisation
                    s.sendto(str(time.monotonic_ns()).encode(), ("127.0.0.1", port))
                    xs.append(int(s.recv(64)) / 1e3)
                a = np.asarray(xs[10:])
                out[f"gap_{gap * 1e3:g}ms"] = {"p50": float(np.median(a)), "p99": float(np.percentile(a, 99)), "n": int(a.size)}
            s.sendto(b"end", ("127.0.0.1", port))
        finally:
            s.close()
    except (OSError, ValueError) as err:
        raise TcrError(f"wake floor: the echo process failed: {err}") from err
    finally:
        try:
            child.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        child.stdout.close()  # type: ignore[union-attr]
    return out


def latency_main(argv: list[str]) -> int:
    p = Parser(prog="tcr bench latency", description="Parent pose -> follower command on loopback.")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--tls", action="store_true",
                   help="also run it over mTLS with access control (certificates in a temp folder) and as TCP clients of the router, side by side")
    p.add_argument("--pings", type=int, default=4000, help="with --tls: round trips through a router, TCP and mTLS in alternating blocks")
    p.add_argument("--json", metavar="OUT")
    args = p.parse_args(argv)
    out = Path(f"runs/bench-latency-{time.strftime('%Y%m%d-%H%M%S')}")
    runs = ("tcp", "tcp-client", "tls") if args.tls else ("tcp",)
    results: dict[str, dict] = {}
    try:
        with tempfile.TemporaryDirectory(prefix="tcr-bench-certs-") as certs:
            for run in runs:
                logs = out / "logs" / run if args.tls else out / "logs"
                logs.mkdir(parents=True, exist_ok=True)
                results[run] = _latency_run(args.seconds, out, logs, run, certs if run == "tls" else None)
            rtt = _round_trips(certs, max(400, args.pings)) if args.tls else {}
        floor = wake_floor()
    except TcrError as err:
        return error("tcr bench latency", str(err))
    floor_rows = [[f"bare UDP datagram, one way, {k.removeprefix('gap_')} between sends", v["p50"], v["p99"]] for k, v in floor.items()]
    if not args.tls:
        res = results["tcp"]
        rows = [[k, v["p50"], v["p99"]] for k, v in res.items() if isinstance(v, dict) and "p50" in v]
        print(table(["part", "p50_us", "p99_us"], rows))
        print(f"parent pose publication -> follower command: p99 {res['pose_to_command_us']['p99']:.0f} us (target <= 2000)")
        if res.get("cpu"):
            print(f"machine during the window: busy {res['cpu']['busy_pct']:.0f} %, steal {res['cpu']['steal_pct']:.1f} %")
        print("\nthe machine's own floor (no Zenoh, no Python work between; measured after the run):")
        print(table(["hop", "p50_us", "p99_us"], floor_rows))
        if args.json:
            write_json(args.json, res | {"wake_floor_us": floor})
        return 0
    parts = [k for k, v in results["tcp"].items() if isinstance(v, dict) and "p50" in v]
    ratio = {base: {part: {q: _ratio(results["tls"][part][q], results[base][part][q]) for q in ("p50", "p99")} for part in parts}
             for base in ("tcp", "tcp-client")}
    rows = [[part] + [results[r][part][q] for r in runs for q in ("p50", "p99")]
            + [ratio[b][part][q] for b in ("tcp", "tcp-client") for q in ("p50", "p99")] for part in parts]
    print("tcp: peers (the default; the follower hears its leader directly); tcp-client: clients of the router;")
    print("tls: clients of the router over mTLS, with the router's access control (what a secured fleet runs)")
    print(table(["part (us)", "tcp p50", "tcp p99", "tcp-client p50", "tcp-client p99", "tls p50", "tls p99",
                 "tls/tcp p50", "tls/tcp p99", "tls/tcp-client p50", "tls/tcp-client p99"], rows))
    pc = ratio["tcp"]["pose_to_command_us"]
    print(f"pose -> command over mTLS: p50 {_fmt(pc['p50'], 'x')}, p99 {_fmt(pc['p99'], 'x')} plain TCP (target <= 1.5x); "
          f"p99 {_fmt(results['tls']['pose_to_command_us']['p99'], ' us', 0)} (target <= 2000)")
    print(f"\nround trip robot -> router -> robot -> router -> robot, {rtt['tcp']['n']} pings each, TCP and mTLS blocks alternating:")
    print(table(["link", "p50_us", "p99_us"], [[k, rtt[k]["p50"], rtt[k]["p99"]] for k in ("tcp", "tls")]
                + [["tls/tcp", rtt["ratio"]["p50"], rtt["ratio"]["p99"]]]))
    print("\nthe machine's own floor (no Zenoh, no Python work between):")
    print(table(["hop", "p50_us", "p99_us"], floor_rows))
    if args.json:
        write_json(args.json, {"seconds": args.seconds, "runs": results, "ratio_tls_over": ratio, "round_trip_us": rtt,
                               "target_ratio": 1.5, "wake_floor_us": floor})
    return 0


def _round_trips(certs: str, pings: int, block: int = 200) -> dict:
    """Pose-sized round trips between two robots' client sessions through a router, one router
    on plain TCP and one on mTLS with the fleet's access control (certs from the "tls" run),
    all in this process; blocks of pings alternate between the two so that the machine's load
    weighs on both alike. The first block of each is a warm-up."""
    roster = certs_cmd.Roster("rtt", ("tcr-1", "tcr-2"))
    certs_cmd.write_roster(Path(certs), roster)  # the ACL of this fleet; the certificates stay
    acl = str(Path(certs) / certs_cmd.ACL_FILE)
    sessions: list = []
    links: dict[str, tuple] = {}

    def open_(ep: str, mode: str, tls: bool, name: str, listen: list[str] | None = None, zcfg: str | None = None):  # noqa: ANN202
        ns = argparse.Namespace(connect=[] if listen else [ep], listen=listen, mode=mode, zenoh_config=zcfg, lease_ms=1000,
                                _default_listen="tcp/127.0.0.1:0", tls_dir=certs if tls else None, tls_name=name if tls else None)
        sessions.append(open_session(ns))
        return sessions[-1]

    try:
        for link in ("tcp", "tls"):
            ep = f"{link}/127.0.0.1:{free_tcp_port()}"
            open_(ep, "router", link == "tls", "router-main", [ep], acl if link == "tls" else None)
            a, b = open_(ep, "client", link == "tls", "robot-tcr-1"), open_(ep, "client", link == "tls", "robot-tcr-2")
            back = b.declare_publisher(keys.pose_key("rtt", "tcr-2"), congestion_control=zenoh.CongestionControl.BLOCK, express=True)
            got = threading.Event()
            subs = [b.declare_subscriber(keys.pose_key("rtt", "tcr-1"), lambda s, back=back: back.put(s.payload.to_bytes())),
                    a.declare_subscriber(keys.pose_key("rtt", "tcr-2"), lambda s, got=got: got.set())]
            pub = a.declare_publisher(keys.pose_key("rtt", "tcr-1"), congestion_control=zenoh.CongestionControl.BLOCK, express=True)
            links[link] = (pub, got, subs, [])
        for link, (pub, got, _, out) in links.items():  # the route exists: an echo comes back
            deadline = time.monotonic() + 10.0
            while True:
                got.clear()
                pub.put(b"probe")
                if got.wait(0.1):
                    break
                if time.monotonic() > deadline:
                    raise TcrError(f"round trips over {link}: no echo within 10 s")
        payload = bytes(80)  # about a msgpack Pose
        for _ in range(max(2, pings // block)):
            for link, (pub, got, _, out) in links.items():
                for _ in range(block):
                    got.clear()
                    t0 = time.perf_counter_ns()
                    pub.put(payload)
                    if not got.wait(2.0):
                        raise TcrError(f"round trips over {link}: an echo was lost")
                    out.append((time.perf_counter_ns() - t0) / 1e3)
    finally:
        for s in reversed(sessions):
            s.close()
    res: dict = {}
    for link, (_, _, _, out) in links.items():
        a = np.asarray(out[block:], dtype=float)
        res[link] = {"p50": float(np.median(a)), "p99": float(np.percentile(a, 99)), "n": int(a.size)}
    res["ratio"] = {q: res["tls"][q] / res["tcp"][q] for q in ("p50", "p99")}
    return res


def _fmt(v: float | None, unit: str, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}{unit}"


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or not b else a / b


def _latency_run(seconds: float, out: Path, logs: Path, run: str, certs: str | None) -> dict:
    """One measurement: router, supervisor, leader and follower; run "tcp" (peers), "tcp-client"
    (clients of the router) or "tls" (clients over mTLS, the router enforcing the fleet's access
    control; certs is an empty folder for the certificates)."""
    port = free_tcp_port()
    name = f"bench-{os.getpid()}-{run}"
    endpoint = f"{'tls' if certs else 'tcp'}/127.0.0.1:{port}"
    procs = Fleet(logs)
    session = None
    router_args, flags = ["--listen", endpoint], {r: [] for r in ("supervisor", "tcr-1", "tcr-2")}
    if run == "tcp-client":
        flags = {r: ["--mode", "client"] for r in flags}
    if certs is not None:
        roster = certs_cmd.Roster(name, ("tcr-1", "tcr-2"), ("bench",))
        certs_cmd.init(Path(certs), roster, days=1, ca_days=1, hosts=certs_cmd.DEFAULT_HOSTS, force=True)
        router_args += ["--zenoh-config", str(Path(certs) / certs_cmd.ACL_FILE), "--tls-dir", certs, "--tls-name", "router-main"]
        flags = {"supervisor": ["--tls-dir", certs, "--tls-name", "supervisor"]} | {
            r: ["--tls-dir", certs, "--tls-name", f"robot-{r}"] for r in ("tcr-1", "tcr-2")}
    try:
        procs.start("router", "router", *router_args)
        wait_port(port, 10.0)
        procs.start("supervisor", "supervisor", "--fleet", name, "--connect", endpoint, "--report-dir", str(out / "as-placed"), *flags["supervisor"])
        for rid in ("tcr-1", "tcr-2"):
            procs.start(rid, "agent", "--id", rid, "--fleet", name, "--scenario", "paper-case1-corrected", "--connect", endpoint, *flags[rid])
        session = loopback_session(endpoint, *((certs, "operator-bench") if certs else ()))
        wait_alive(session, name, {"tcr-1", "tcr-2"}, 30.0, procs)
        text = scenario_text("paper-case1-corrected").replace('[[followers]]\nid = "tcr-3"', '[[unused]]\nid = "tcr-3"')
        text = text[: text.index("[[unused]]")] if "[[unused]]" in text else text
        rep = ask(session, name, "place", m.PlaceRequest(scenario_toml=text), 15.0)
        if not rep.ok:
            raise TcrError(rep.message)
        c0 = cpu_split()
        time.sleep(seconds)  # a benchmark's measurement window, not synchronisation
        cpu = cpu_share(c0, cpu_split())
        st = ask(session, name, "status", m.StatusRequest(), 5.0).data["robots"]["tcr-2"]
        return {
            "seconds": seconds,
            "pose_to_command_us": {"p50": st["pose_to_command_p50_us"], "p99": st["pose_to_command_p99_us"]},
            "transport_us": {"p50": st["latency_p50_us"], "p99": st["latency_p99_us"]},
            "follower_step_us": {"p50": st["step_p50_us"], "p99": st["step_p99_us"]},
            "target_p99_us": 2000.0,
            "cpu": cpu,
        }
    finally:
        if session is not None:
            session.close()
        procs.stop_all()


def star_scenario(n: int) -> str:
    """A leader driving a straight line and n-1 followers on rings of slots behind it."""
    base = scenario_text("paper-case1-corrected")
    head = base[: base.index("[leader]")]
    lines = [head.replace('name = "paper-case1-corrected"', f'name = "bench-fleet-{n}"').replace("duration_s = 30.0", "duration_s = 3600.0"),
             "[leader]", 'id = "r0"', "pose = [0.0, 0.0, 0.0]", 'path = { kind = "line", goal = [600.0, 0.0] }',
             'speed = { kind = "trapezoid", cruise_mps = 0.2, accel_mps2 = 0.5 }']
    for i in range(1, n):
        ring, k = divmod(i - 1, 8)
        rho = 1.5 * (ring + 1)
        psi = math.pi / 2 + math.pi * (k + 0.5) / 8  # behind, spread from left to right
        x, y = rho * math.cos(psi), rho * math.sin(psi)
        lines += ["[[followers]]", f'id = "r{i}"', f"pose = [{x!r}, {y!r}, 0.0]", 'parent = "r0"',
                  f"slot = {{ rho_m = {rho!r}, psi_rad = {psi!r}, beta_rad = 0.0 }}"]
    return "\n".join(lines) + "\n"


def fleet_main(argv: list[str]) -> int:
    p = Parser(prog="tcr bench fleet", description="N agent processes in real time on this machine: missed deadlines and each agent's"
               " period-start lateness (p99) over --seconds, from once every agent runs its controller after the placement.")
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--schedule", choices=("own", "sync", "both"), default="both",
                   help="own: every agent on its own drift-free 20 Hz schedule (--no-parent-sync); sync: followers start each "
                        "period on the leader's pose (the agent's default); both (default): one after the other, side by side")
    p.add_argument("--json", metavar="OUT")
    args = p.parse_args(argv)
    if args.agents < 2:
        return error("tcr bench fleet", "--agents must be >= 2")
    if args.seconds <= 0:
        return error("tcr bench fleet", "--seconds must be > 0")
    modes = ("own", "sync") if args.schedule == "both" else (args.schedule,)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    runs: dict[str, dict] = {}
    try:
        for mode in modes:
            runs[mode] = _fleet_run(args.agents, args.seconds, mode == "sync", Path(f"runs/bench-fleet-{args.agents}-{stamp}/{mode}"))
    except TcrError as err:
        return error("tcr bench fleet", str(err))
    t = FLEET_TARGETS
    print(table(["schedule", "agents", "periods", "missed", "missed %", "jitter p99 worst agent (us, <=)", "median agent (us, <=)",
                 "RSS median / max (MB)", "machine busy / steal %"],
                [[mode, r["agents"], r["periods"], r["missed_deadlines"], r["missed_pct"], r["jitter_p99_us_worst_agent"],
                  r["jitter_p99_us_median_agent"],
                  f"{r['rss_mb']['median']:.0f} / {r['rss_mb']['max']:.0f}" if r["rss_mb"]["max"] is not None else "-",
                  f"{r['machine'].get('busy_pct', 0):.0f} / {r['machine'].get('steal_pct', 0):.1f}"] for mode, r in runs.items()]))
    for mode, r in runs.items():
        ps = r["placement_start"]
        print(f"{mode}: the window starts {ps['seconds_to_steady']:.1f} s after the place request, once every agent runs its"
              f" controller; before it, {ps['missed_deadlines']} deadlines were missed (building the controllers, first QPs)."
              f" Jitter p99 is each agent's over the window, to its 0.25 ms bucket rounded up; the agents' own rolling p99"
              f" (last 2000 periods, reaching back before the window) gave {r['jitter_p99_us_rolling_2000_worst_agent'] or 0:.0f} us worst")
    for mode, r in runs.items():
        cp = r["core_pct"]
        ok = r["missed_pct"] <= t["missed_pct"] and (r["jitter_p99_us_worst_agent"] or math.inf) <= t["jitter_p99_us"]
        print(f"{mode}: {'holds' if ok else 'MISSES'} the targets (missed <= {t['missed_pct']} %, jitter p99 <= {t['jitter_p99_us']:.0f} us,"
              f" RSS <= {t['rss_mb']:.0f} MB); CPU in percent of one core: agents {cp['agents_total']:.0f}"
              f" (median agent {cp['agent_median'] or 0:.2f}), router {cp['router'] or 0:.1f}, supervisor {cp['supervisor'] or 0:.1f}")
    if args.json:
        write_json(args.json, runs if len(runs) > 1 else next(iter(runs.values())))
    return 0


FLEET_TARGETS = {"missed_pct": 0.1, "jitter_p99_us": 5000.0, "rss_mb": 80.0}


def steady(session: zenoh.Session, name: str, ids: list[str], procs: Fleet, settle_s: float = 2.0, deadline_s: float = 60.0) -> float:
    """Wait until every agent runs its controller (its mode is its role: leader or follower),
    then settle_s more; the seconds that took. The measurement window starts there."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < deadline_s:
        robots = ask(session, name, "status", m.StatusRequest(), 10.0).data["robots"]
        if all(robots.get(r, {}).get("mode") in ("leader", "follower") and robots[r]["mode"] == robots[r].get("role") for r in ids):
            time.sleep(settle_s)
            return time.monotonic() - t0
        if procs.dead():
            raise TcrError(f"processes exited early: {', '.join(procs.dead())}")
        time.sleep(0.2)
    raise TcrError(f"not every agent under control {deadline_s:g} s after the placement")


def _fleet_run(n: int, seconds: float, parent_sync: bool, out: Path) -> dict:
    """One fleet of n agents (a router, a supervisor) for seconds in real time."""
    (out / "logs").mkdir(parents=True, exist_ok=True)
    sc_path = out / "fleet.toml"
    sc_path.write_text(star_scenario(n))
    port = free_tcp_port()
    endpoint, name = f"tcp/127.0.0.1:{port}", f"benchf-{os.getpid()}-{'sync' if parent_sync else 'own'}"
    procs = Fleet(out / "logs")
    session = None
    ids = [f"r{i}" for i in range(n)]
    try:
        procs.start("router", "router", "--listen", endpoint)
        wait_port(port, 10.0)
        procs.start("supervisor", "supervisor", "--fleet", name, "--connect", endpoint, "--mode", "client", "--report-dir", str(out / "as-placed"))
        for rid in ids:
            extra = [] if parent_sync else ["--no-parent-sync"]
            procs.start(rid, "agent", "--id", rid, "--fleet", name, "--scenario", str(sc_path), "--connect", endpoint, "--mode", "client", *extra)
        session = loopback_session(endpoint)
        wait_alive(session, name, set(ids), 120.0, procs)
        before = ask(session, name, "status", m.StatusRequest(), 10.0).data["robots"]
        rep = ask(session, name, "place", m.PlaceRequest(scenario_toml=sc_path.read_text()), 30.0)
        if not rep.ok:
            raise TcrError(rep.message)
        placed = steady(session, name, ids, procs)
        t0 = time.monotonic()
        first = ask(session, name, "status", m.StatusRequest(), 10.0).data["robots"]
        c0, p0 = cpu_split(), {k: proc_cpu_s(p.pid) for k, p in procs.procs.items()}
        time.sleep(seconds)  # the measurement window
        c1, p1 = cpu_split(), {k: proc_cpu_s(p.pid) for k, p in procs.procs.items()}
        last = ask(session, name, "status", m.StatusRequest(), 10.0).data["robots"]
        wall = time.monotonic() - t0
        rss = [v for rid in ids if (v := rss_mb(procs.procs[rid].pid)) is not None]
        window = max(1e-9, wall)
        share = {k: 100.0 * (p1[k] - p0[k]) / window for k in p0 if p0[k] is not None and p1.get(k) is not None}
    finally:
        if session is not None:
            session.close()
        procs.stop_all()
    periods = sum(last[r]["periods"] - first.get(r, {}).get("periods", 0) for r in ids if r in last)
    missed = sum(last[r]["overruns"] - first.get(r, {}).get("overruns", 0) for r in ids if r in last)
    # the placement's start (each agent builds its controller and sets up its first QP on the
    # loop thread): counted apart, from just before the place request to the window's start
    start_missed = sum(first[r]["overruns"] - before.get(r, {}).get("overruns", 0) for r in ids if r in first)
    # each agent's p99 lateness over exactly this window, from its cumulative counts (to the
    # counts' 0.25 ms bucket, rounded up); its rolling p99 (last 2000 periods) reaches back
    # before the window, into the placement's start
    by_agent = {r: b for r in ids if r in last and (b := p99_bound_us(first.get(r, {}).get("late_counts", []), last[r].get("late_counts", []))) is not None}
    jit = list(by_agent.values())
    rolling = [last[r]["jitter_p99_us"] for r in ids if r in last and last[r].get("jitter_p99_us") is not None]
    res = {
        "agents": n, "parent_sync": parent_sync, "seconds": wall, "periods": periods, "missed_deadlines": missed,
        "missed_pct": 100.0 * missed / max(1, periods),
        "jitter_p99_us_worst_agent": max(jit) if jit and math.isfinite(max(jit)) else None,  # None: no counts, or above every bucket
        "jitter_p99_us_median_agent": float(np.median(jit)) if jit and math.isfinite(float(np.median(jit))) else None,
        "agents_p99_above_buckets": sum(1 for j in jit if not math.isfinite(j)),
        "jitter_p99_us_by_agent": {r: (b if math.isfinite(b) else None) for r, b in by_agent.items()},
        "jitter_p99_us_rolling_2000_worst_agent": max(rolling) if rolling else None,
        "rss_mb": {"median": float(np.median(rss)) if rss else None, "max": max(rss) if rss else None},
        "reporting": len(last), "targets": FLEET_TARGETS,
        "placement_start": {"missed_deadlines": start_missed, "seconds_to_steady": placed},
        "machine": cpu_share(c0, c1),
        "core_pct": {"agents_total": sum(v for k, v in share.items() if k in ids),
                     "agent_median": float(np.median([share[k] for k in ids if k in share])) if share else None,
                     "router": share.get("router"), "supervisor": share.get("supervisor")},
    }
    return res
