"""`tcr bench latency` and `tcr bench fleet --agents N`: the runtime measured on loopback.

latency: a leader and a follower agent (real processes, real time, 20 Hz) in placement; the
follower reports, per period, the time from its parent's pose publication to its own command
being ready (transport + waiting for its period, phase-locked to the parent's, + the MPC step),
plus the transport alone and the step alone; both stamps are the one host's monotonic clock.

fleet: N agent processes in real time at 20 Hz (one leader, N-1 followers in a chain-free star
on rings of slots), Zenoh clients of one router; each reports missed deadlines (overruns) and
the lateness of its period starts (jitter); RSS is read from /proc. N = 50 is the target.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from agents.console import Parser, error, table, write_json
from agents.demo import Fleet, scenario_text, wait_alive, wait_port
from agents.request_cmd import ask
from agents.zenoh_cfg import free_tcp_port, loopback_session
from fleet.errors import TcrError
from protocols import messages as m


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def latency_main(argv: list[str]) -> int:
    p = Parser(prog="tcr bench latency", description="Parent pose -> follower command on loopback.")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--json", metavar="OUT")
    args = p.parse_args(argv)
    out = Path(f"runs/bench-latency-{time.strftime('%Y%m%d-%H%M%S')}")
    (out / "logs").mkdir(parents=True, exist_ok=True)
    port = free_tcp_port()
    endpoint, name = f"tcp/127.0.0.1:{port}", f"bench-{os.getpid()}"
    procs = Fleet(out / "logs")
    session = None
    try:
        procs.start("router", "router", "--listen", endpoint)
        wait_port(port, 10.0)
        procs.start("supervisor", "supervisor", "--fleet", name, "--connect", endpoint, "--report-dir", str(out / "as-placed"))
        for rid in ("tcr-1", "tcr-2"):
            procs.start(rid, "agent", "--id", rid, "--fleet", name, "--scenario", "paper-case1-corrected", "--connect", endpoint)
        session = loopback_session(endpoint)
        wait_alive(session, name, {"tcr-1", "tcr-2"}, 30.0, procs)
        text = scenario_text("paper-case1-corrected").replace('[[followers]]\nid = "tcr-3"', '[[unused]]\nid = "tcr-3"')
        text = text[: text.index("[[unused]]")] if "[[unused]]" in text else text
        rep = ask(session, name, "place", m.PlaceRequest(scenario_toml=text), 15.0)
        if not rep.ok:
            raise TcrError(rep.message)
        time.sleep(args.seconds)  # a benchmark's measurement window, not synchronisation
        st = ask(session, name, "status", m.StatusRequest(), 5.0).data["robots"]["tcr-2"]
        res = {
            "seconds": args.seconds,
            "pose_to_command_us": {"p50": st["pose_to_command_p50_us"], "p99": st["pose_to_command_p99_us"]},
            "transport_us": {"p50": st["latency_p50_us"], "p99": st["latency_p99_us"]},
            "follower_step_us": {"p50": st["step_p50_us"], "p99": st["step_p99_us"]},
            "target_p99_us": 2000.0,
        }
    except TcrError as err:
        return error("tcr bench latency", str(err))
    finally:
        if session is not None:
            session.close()
        procs.stop_all()
    rows = [[k, v["p50"], v["p99"]] for k, v in res.items() if isinstance(v, dict)]
    print(table(["part", "p50_us", "p99_us"], rows))
    print(f"parent pose publication -> follower command: p99 {res['pose_to_command_us']['p99']:.0f} us (target <= 2000)")
    if args.json:
        write_json(args.json, res)
    return 0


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
    p = Parser(prog="tcr bench fleet", description="N agent processes in real time on this machine.")
    p.add_argument("--agents", type=int, default=10)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--no-parent-sync", action="store_true",
                   help="followers on fixed schedules instead of starting each period on the leader's pose")
    p.add_argument("--json", metavar="OUT")
    args = p.parse_args(argv)
    if args.agents < 2:
        return error("tcr bench fleet", "--agents must be >= 2")
    out = Path(f"runs/bench-fleet-{args.agents}-{time.strftime('%Y%m%d-%H%M%S')}")
    (out / "logs").mkdir(parents=True, exist_ok=True)
    sc_path = out / "fleet.toml"
    sc_path.write_text(star_scenario(args.agents))
    port = free_tcp_port()
    endpoint, name = f"tcp/127.0.0.1:{port}", f"benchf-{os.getpid()}"
    procs = Fleet(out / "logs")
    session = None
    ids = [f"r{i}" for i in range(args.agents)]
    try:
        procs.start("router", "router", "--listen", endpoint)
        wait_port(port, 10.0)
        procs.start("supervisor", "supervisor", "--fleet", name, "--connect", endpoint, "--mode", "client", "--report-dir", str(out / "as-placed"))
        for rid in ids:
            extra = ["--no-parent-sync"] if args.no_parent_sync else []
            procs.start(rid, "agent", "--id", rid, "--fleet", name, "--scenario", str(sc_path), "--connect", endpoint, "--mode", "client", *extra)
        session = loopback_session(endpoint)
        wait_alive(session, name, set(ids), 120.0, procs)
        rep = ask(session, name, "place", m.PlaceRequest(scenario_toml=sc_path.read_text()), 30.0)
        if not rep.ok:
            raise TcrError(rep.message)
        t0 = time.monotonic()
        first = ask(session, name, "status", m.StatusRequest(), 10.0).data["robots"]
        time.sleep(args.seconds)  # the measurement window
        last = ask(session, name, "status", m.StatusRequest(), 10.0).data["robots"]
        wall = time.monotonic() - t0
        rss = [v for rid in ids if (v := rss_mb(procs.procs[rid].pid)) is not None]
    except TcrError as err:
        return error("tcr bench fleet", str(err))
    finally:
        if session is not None:
            session.close()
        procs.stop_all()
    periods = sum(last[r]["periods"] - first.get(r, {}).get("periods", 0) for r in ids if r in last)
    missed = sum(last[r]["overruns"] - first.get(r, {}).get("overruns", 0) for r in ids if r in last)
    jit = [last[r]["jitter_p99_us"] for r in ids if r in last and last[r].get("jitter_p99_us") is not None]
    res = {
        "agents": args.agents, "parent_sync": not args.no_parent_sync, "seconds": wall, "periods": periods, "missed_deadlines": missed,
        "missed_pct": 100.0 * missed / max(1, periods), "jitter_p99_us_worst_agent": max(jit) if jit else None,
        "jitter_p99_us_median_agent": float(np.median(jit)) if jit else None,
        "rss_mb": {"median": float(np.median(rss)) if rss else None, "max": max(rss) if rss else None},
        "reporting": len(last), "targets": {"missed_pct": 0.1, "jitter_p99_us": 5000.0, "rss_mb": 80.0},
    }
    print(table(["agents", "periods", "missed", "missed %", "jitter p99 worst (us)", "RSS median / max (MB)"],
                [[args.agents, periods, missed, res["missed_pct"], res["jitter_p99_us_worst_agent"],
                  f"{res['rss_mb']['median']:.0f} / {res['rss_mb']['max']:.0f}" if rss else "-"]]))
    if args.json:
        write_json(args.json, res)
    return 0
