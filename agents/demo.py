"""`tcr demo`: the main job on embedded defaults. A loopback fleet (a Zenoh router on an ephemeral
127.0.0.1 port, multicast scouting off), one agent process per robot on simulated bases, the
supervisor; it places a formation, brings one more robot in mid-run by joining, recovers the
formation, shows progress, prints a summary, writes its recording and figures to a folder it
names, stops every process it started (by pid) and exits 0 only if everything converged.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from agents.console import Parser, error, table, write_json, write_text_atomic
from agents.request_cmd import ask
from agents.supervisor import window_error
from agents.zenoh_cfg import free_tcp_port, loopback_session
from fleet.errors import TcrError
from fleet.formation import Slot, formation_error, formation_state
from fleet.metrics import SETTLE_PSI_RAD, SETTLE_RHO_M, settle_time
from fleet.scenario import load_scenario
from protocols import codec, keys
from protocols import messages as m
from protocols.errors import ProtocolError

PROG = "tcr demo"


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Run a loopback fleet: place, join, recover.")
    p.add_argument("--place", default="demo-place", help="placement scenario (file or shipped name)")
    p.add_argument("--recover", default="demo-recover", help="recovery scenario")
    p.add_argument("--zone", metavar="ZONE.toml", default=None,
                   help="place and recover the cones of a work-zone file instead (deploy/zones/demo-55mph-scaled.toml)")
    p.add_argument("--joiner", default=None, help="id of the robot that joins mid-placement (default tcr-4; with --zone the next free id)")
    p.add_argument("--joiner-pose", default=None, help="its start pose x,y,theta (default -3,0,0; with --zone 2 m behind the column)")
    p.add_argument("--join-after-s", type=float, default=3.0, help="start the joiner this long into the placement")
    p.add_argument("--phase-timeout-s", type=float, default=None, help="give up on a phase after this long (default 90 s, or twice the scenario's duration)")
    p.add_argument("--hold-s", type=float, default=3.0, help="a phase ends when every follower stayed settled this long")
    p.add_argument("--out", default=None, help="folder for the recording and figures (default runs/demo-<time>)")
    p.add_argument("--json", metavar="OUT", help="write the summary as JSON")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                   help="lockstep: run --lockstep-scenario tick by tick as fast as the fleet can, and compare with tcr sim")
    p.add_argument("--lockstep-scenario", default="paper-case1-corrected")
    p.add_argument("--lockstep-window", type=int, default=None, metavar="TICKS",
                   help="ticks the lock-step clock sends ahead of the slowest robot (the supervisor's default when not given; 1: one tick at a time)")
    p.add_argument("--no-record", action="store_true", help="do not record the run (by default tcr record writes <out>/run.mcap)")
    p.add_argument("--devices", choices=("sim", "emulated"), default="sim",
                   help="emulated: every agent runs its real drivers (Create 2 OI, NMEA GNSS) against `tcr emulate robot` on ptys")
    p.add_argument("--gnss-noise", type=float, default=0.02, help="with --devices emulated: RTK noise, m per axis (default 0.02)")
    p.add_argument("--quantize", action="store_true", help="with --devices emulated: wheel speeds in the Create 2's ~28.5 mm/s steps")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


#: the robot file of an agent on emulated devices (its [gnss] origin is the emulator's default)
EMULATED_ROBOT = Path(__file__).resolve().parents[1] / "deploy" / "robots" / "emulated.toml"


class Robots:
    """Starts one robot: an agent on a simulated base, or (emulated devices) `tcr emulate robot`
    and then an agent on its ptys."""

    def __init__(
        self, procs: Fleet, fleet_name: str, endpoint: str, scenario: str, devices: str, out: Path, noise_m: float, quantize: bool = False
    ) -> None:
        self.procs, self.fleet_name, self.endpoint, self.scenario = procs, fleet_name, endpoint, scenario
        self.devices, self.dev, self.noise_m, self.quantize = devices, out / "dev", noise_m, quantize
        if devices == "emulated" and not EMULATED_ROBOT.exists():
            raise TcrError(f"--devices emulated: needs {EMULATED_ROBOT} (a source checkout)")

    def start(self, rid: str, pose: tuple[float, float, float] | None) -> None:
        base = ["agent", "--id", rid, "--fleet", self.fleet_name, "--scenario", self.scenario, "--connect", self.endpoint]
        p = None if pose is None else ",".join(repr(float(v)) for v in pose)
        if self.devices == "sim":
            self.procs.start(rid, *base, *([f"--pose={p}"] if p else []))
            return
        assert p is not None
        links = (self.dev / f"{rid}-create2", self.dev / f"{rid}-gnss")
        self.procs.start(f"emu-{rid}", "emulate", "robot", "--name", rid, f"--pose={p}", "--link-dir", str(self.dev),
                         "--noise", repr(self.noise_m), "--seed", str(len(self.procs.procs)),
                         "--truth-out", str(self.dev / f"{rid}-truth.json"), *(["--quantize"] if self.quantize else []))
        end = time.monotonic() + 15.0
        while not all(link.exists() for link in links):
            if time.monotonic() > end or self.procs.procs[f"emu-{rid}"].poll() is not None:
                raise TcrError(f"the emulated devices of {rid} did not appear (see {self.procs.log_dir}/emu-{rid}.log)")
            time.sleep(0.02)
        self.procs.start(rid, *base, "--config", str(EMULATED_ROBOT), f"--pose={p}",
                         "--base", f"create2:{links[0]}", "--gnss", f"nmea:{links[1]}")


@dataclass
class Recording:
    """Every pose the demo's own session saw, by robot: (t_s, x, y, theta, v, w)."""

    t0: float
    rows: dict[str, list[tuple[float, ...]]] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, p: m.Pose) -> None:
        with self.lock:
            self.rows.setdefault(p.robot_id, []).append(
                (time.monotonic() - self.t0, p.x_m, p.y_m, p.theta_rad, p.v_mps, p.omega_radps)
            )

    def array(self, rid: str) -> np.ndarray:
        with self.lock:
            return np.array(self.rows.get(rid, []), dtype=float).reshape(-1, 6)


class Fleet:
    """The processes the demo started, stopped by pid whatever happens."""

    def __init__(self, log_dir: Path) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        self.log_dir = log_dir

    def start(self, name: str, *args: str) -> subprocess.Popen:
        with open(self.log_dir / f"{name}.log", "w") as log:  # the child keeps its own descriptor
            p = self.procs[name] = subprocess.Popen(
                [sys.executable, "-m", "agents.cli", *args], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
            )
        return p

    def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM (after SIGCONT, in case a test stopped one), then SIGKILL after grace_s."""
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def dead(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]


class Hold:
    """True once a condition has held, on consecutive checks, for hold_s."""

    def __init__(self, hold_s: float) -> None:
        self.hold_s = hold_s
        self.since: float | None = None

    def update(self, ok: bool) -> bool:
        now = time.monotonic()
        if not ok:
            self.since = None
            return False
        if self.since is None:
            self.since = now
        return now - self.since >= self.hold_s


def wait_port(port: int, deadline_s: float) -> None:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TcrError(f"the router did not open 127.0.0.1:{port} within {deadline_s:g} s")


RECORDING = "run.mcap"


def start_recorder(procs: Fleet, fleet_name: str, endpoint: str, out: Path) -> Path:
    """`tcr record` as one more process of the fleet, writing <out>/run.mcap."""
    path = out / RECORDING
    procs.start("recorder", "record", "--fleet", fleet_name, "--out", str(path), "--force", "--connect", endpoint)
    return path


def wait_recorder(procs: Fleet, deadline_s: float = 15.0) -> None:
    """Until the recorder says it is subscribed (its ready line in its log)."""
    log = procs.log_dir / "recorder.log"
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if log.exists() and " ready" in log.read_text(errors="replace"):
            return
        if procs.procs["recorder"].poll() is not None:
            break
        time.sleep(0.05)
    raise TcrError(f"the recorder did not get ready within {deadline_s:g} s (see {log})")


def stop_recorder(procs: Fleet, path: Path, timeout_s: float = 20.0) -> str:
    """SIGINT, then wait: the recorder closes the file (summary, indexes). One line for the output."""
    p = procs.procs.get("recorder")
    if p is None:
        return ""
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            return f"recording: {path} cut short (the recorder did not stop within {timeout_s:g} s; see {procs.log_dir}/recorder.log)"
    if p.returncode != 0:
        return f"recording: failed (exit {p.returncode}; see {procs.log_dir}/recorder.log)"
    return f"recording: {path} (Foxglove Studio opens it; tcr plot {path} --out DIR draws the figures)"


def plan_zone_scenarios(zone_path: Path) -> tuple[str, str, str, str]:
    """A work-zone file -> (placement TOML, recovery TOML, the joiner's id, its start pose): the
    joiner takes the next free id and waits 2 m behind the staging column."""
    from fleet.workzone import layout_scenarios, load_zone, plan_zone, scenario_toml

    place, recover = layout_scenarios(plan_zone(load_zone(zone_path)))
    ids = place.robot_ids
    prefix = ids[0].rstrip("0123456789")
    nums = [int(r[len(prefix):]) for r in ids if r.startswith(prefix) and r[len(prefix):].isdigit()]
    joiner = f"{prefix}{max(nums, default=len(ids)) + 1}"
    last = min((f.pose for f in place.followers), key=lambda p: p[0] * math.cos(p[2]) + p[1] * math.sin(p[2]))
    jx, jy, jth = last[0] - 2.0 * math.cos(last[2]), last[1] - 2.0 * math.sin(last[2]), last[2]
    return scenario_toml(place), scenario_toml(recover), joiner, f"{jx!r},{jy!r},{jth!r}"


def as_placed_summary(snap: dict) -> dict:
    """The supervisor's record of the placement: worst deviation, each cone's, the report files."""
    ap = snap.get("as_placed") or {}
    cones = ap.get("cones", [])
    devs = [c["deviation_m"] for c in cones if c.get("deviation_m") is not None]
    reports = snap.get("reports") or []
    return {
        "complete_s": ap.get("completed_s"),
        "max_deviation_m": max(devs) if devs else None,
        "cones": cones,
        "report": reports[-1]["md"] if reports else None,
    }


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.lockstep_window is not None and (bad := window_error(args.lockstep_window)) is not None:
        return error(PROG, bad)
    try:
        zone_files = plan_zone_scenarios(Path(args.zone)) if args.zone else None
    except (TcrError, ProtocolError, ValueError) as err:
        return error(PROG, str(err))
    out = Path(args.out or f"runs/demo-{time.strftime('%Y%m%d-%H%M%S')}")
    (out / "logs").mkdir(parents=True, exist_ok=True)
    try:
        if zone_files is not None:  # the zone's placement and recovery, as scenario files the agents read too
            (place_text, recover_text, joiner, joiner_pose) = zone_files
            args.place = str(write_text_atomic(out / "zone-place.toml", place_text))
            args.recover = str(write_text_atomic(out / "zone-recover.toml", recover_text))
            args.joiner = args.joiner or joiner
            args.joiner_pose = args.joiner_pose or joiner_pose
        args.joiner = args.joiner or "tcr-4"
        args.joiner_pose = args.joiner_pose or "-3,0,0"
        place, recover = load_scenario(args.place), load_scenario(args.recover)
        keys.validate_id("robot id", args.joiner)
        if args.joiner in place.robot_ids:
            raise TcrError(f"--joiner: {args.joiner} is already in the placement")
        try:
            jx, jy, jth = (float(a) for a in args.joiner_pose.split(","))
        except ValueError as err:
            raise TcrError(f"--joiner-pose: expected x,y,theta (three numbers), got {args.joiner_pose!r}") from err
        if args.phase_timeout_s is None:
            args.phase_timeout_s = max(90.0, 2.0 * place.duration_s)
    except (TcrError, ProtocolError, ValueError) as err:
        return error(PROG, str(err))
    fleet_name = f"demo-{os.getpid()}"
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs = Fleet(out / "logs")
    if args.clock == "lockstep":
        try:
            return lockstep_main(args, out, fleet_name, endpoint, port, procs)
        except (TcrError, zenoh.ZError) as err:
            return error(PROG, str(err))
        finally:
            procs.stop_all()
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    session: zenoh.Session | None = None
    try:
        say(f"{PROG}: fleet {fleet_name} on {endpoint}, output in {out}/")
        procs.start("router", "router", "--listen", endpoint)
        wait_port(port, 10.0)
        recording = None if args.no_record else start_recorder(procs, fleet_name, endpoint, out)
        procs.start("supervisor", "supervisor", "--fleet", fleet_name, "--connect", endpoint, "--report-dir", str(out / "as-placed"))
        robots = Robots(procs, fleet_name, endpoint, args.place, args.devices, out, args.gnss_noise, args.quantize)
        starts = {place.leader.id: place.leader.pose} | {f.id: f.pose for f in place.followers}
        for rid in place.robot_ids:
            robots.start(rid, tuple(starts[rid]) if args.devices == "emulated" else None)
        session = loopback_session(endpoint)  # after the first processes; later ones are fresh exec'd children
        rec = Recording(time.monotonic())
        dec = codec.Decoder(m.Pose)
        sub = session.declare_subscriber(keys.all_poses(fleet_name), lambda s: (p := dec.try_decode(s.payload.to_bytes())) and rec.add(p))
        wait_alive(session, fleet_name, set(place.robot_ids), 30.0, procs)
        if recording is not None:
            wait_recorder(procs)
        summary: dict = {"fleet": fleet_name, "output": str(out), "phases": {}}
        # --- placement, with a join mid-run
        t_place = time.monotonic() - rec.t0
        rep = ask(session, fleet_name, "place", m.PlaceRequest(scenario_toml=scenario_text(args.place)), 15.0)
        if not rep.ok:
            raise TcrError(f"place: {rep.message}")
        say(f"{PROG}: {rep.message}")
        joined_at = None
        hold = Hold(args.hold_s)
        members = {f.id: (f.parent, f.slot) for f in place.followers}
        t_end = time.monotonic() + args.phase_timeout_s
        while time.monotonic() < t_end:
            now = time.monotonic() - rec.t0
            if joined_at is None and now - t_place >= args.join_after_s:
                robots.start(args.joiner, (jx, jy, jth))
                joined_at = now
                say(f"{PROG}: {args.joiner} starts at ({jx:g}, {jy:g}) and joins")
            snap = ask(session, fleet_name, "status", m.StatusRequest(), 5.0).data
            if joined_at is not None and args.joiner in (snap.get("formation") or {}).get("followers", {}):
                fj = snap["formation"]["followers"][args.joiner]
                members[args.joiner] = (fj["parent"], m.Slot(rho_m=fj["rho_m"], psi_rad=fj["psi_rad"], beta_rad=fj["beta_rad"]))
            progress(say, snap)
            # done when the formation has settled with the joiner in it AND the supervisor has
            # every robot standing on its cone (its as-placed record is complete)
            placed = (snap.get("as_placed") or {}).get("completed_s") is not None
            if hold.update(joined_at is not None and args.joiner in members and converged(snap, members)) and placed:
                break
            procs_dead = procs.dead()
            if procs_dead:
                raise TcrError(f"processes exited early: {', '.join(procs_dead)} (see {out}/logs)")
            time.sleep(0.5)
        t_place_end = time.monotonic() - rec.t0
        summary["phases"]["place"] = phase_summary(rec, place.leader.id, members, t_place, t_place_end)
        summary["phases"]["place"]["commands_sent"] = snap.get("commands_sent", {})
        # the supervisor's as-placed report (written once every cone is within 5 cm for 3 s)
        t_end = time.monotonic() + 10.0
        while not snap.get("reports") and time.monotonic() < t_end:
            time.sleep(0.5)
            snap = ask(session, fleet_name, "status", m.StatusRequest(), 5.0).data
        summary["as_placed"] = as_placed_summary(snap)
        # --- recovery
        t_rec = time.monotonic() - rec.t0
        rep = ask(session, fleet_name, "recover", m.RecoverRequest(scenario_toml=scenario_text(args.recover)), 15.0)
        if not rep.ok:
            raise TcrError(f"recover: {rep.message}")
        say(f"{PROG}: {rep.message}")
        rmembers = {f.id: (f.parent, f.slot) for f in recover.followers}
        hold = Hold(args.hold_s)
        t_end = time.monotonic() + args.phase_timeout_s
        while time.monotonic() < t_end:
            snap = ask(session, fleet_name, "status", m.StatusRequest(), 5.0).data
            progress(say, snap)
            if hold.update(converged(snap, rmembers)):
                break
            time.sleep(0.5)
        t_rec_end = time.monotonic() - rec.t0
        summary["phases"]["recover"] = phase_summary(rec, recover.leader.id, rmembers, t_rec, t_rec_end)
        summary["commands_sent"] = snap.get("commands_sent", {})
        lat = [(r.get("latency_p50_us"), r.get("latency_p99_us")) for r in snap.get("robots", {}).values() if r.get("latency_p50_us") is not None]
        summary["pose_latency_us"] = {"median_of_p50": float(np.median([a for a, _ in lat])) if lat else None,
                                      "max_p99": float(max(b for _, b in lat)) if lat else None}
        summary["joined"] = {"id": args.joiner, "started_s": joined_at,
                             "settle_s": summary["phases"]["place"]["robots"].get(args.joiner, {}).get("settle_s")}
        sub.undeclare()
        write_recording(rec, out, place, recover)
        ok = all(r["settle_s"] is not None for ph in summary["phases"].values() for r in ph["robots"].values() if r["role"] == "follower")
        ok = ok and summary["as_placed"]["complete_s"] is not None  # and every cone stood on its target
        summary["converged"] = ok
        rec_line = stop_recorder(procs, recording) if recording is not None else ""
        print(render(summary))
        if rec_line:
            print(rec_line)
        write_json(out / "summary.json", summary)
        if args.json:
            write_json(args.json, summary)
        return 0 if ok else 1
    except (TcrError, zenoh.ZError) as err:
        return error(PROG, str(err))
    finally:
        if session is not None:
            session.close()
        procs.stop_all()


def lockstep_main(args: argparse.Namespace, out: Path, fleet_name: str, endpoint: str, port: int, procs: Fleet) -> int:
    """The scenario in lock-step: every agent steps once per tick; compared with tcr sim."""
    from fleet.sim import simulate

    sc = load_scenario(args.lockstep_scenario)
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr, flush=True))
    procs.start("router", "router", "--listen", endpoint)
    wait_port(port, 10.0)
    recording = None if args.no_record else start_recorder(procs, fleet_name, endpoint, out)
    window = () if args.lockstep_window is None else ("--lockstep-window", str(args.lockstep_window))
    procs.start("supervisor", "supervisor", "--fleet", fleet_name, "--clock", "lockstep", "--connect", endpoint, *window)
    for rid in sc.robot_ids:
        procs.start(rid, "agent", "--id", rid, "--fleet", fleet_name, "--scenario", args.lockstep_scenario,
                    "--clock", "lockstep", "--connect", endpoint)
    session = loopback_session(endpoint)
    try:
        poses: dict[str, dict[int, m.Pose]] = {}
        dec = codec.Decoder(m.Pose)

        def on_pose(sample: zenoh.Sample) -> None:
            p = dec.try_decode(sample.payload.to_bytes())
            if p is not None and p.tick >= 0:
                poses.setdefault(p.robot_id, {})[p.tick] = p

        sub = session.declare_subscriber(keys.all_poses(fleet_name), on_pose)
        wait_alive(session, fleet_name, set(sc.robot_ids), 30.0, procs)
        if recording is not None:
            wait_recorder(procs)
        rep = ask(session, fleet_name, "place", m.PlaceRequest(scenario_toml=scenario_text(args.lockstep_scenario)), 15.0)
        if not rep.ok:
            raise TcrError(f"place: {rep.message}")
        n = sc.steps
        say(f"{PROG}: {sc.name} in lock-step, {n} ticks of {sc.period_s:g} s")
        until_tick = lambda k: all(len(poses.get(r, {})) > 0 and max(poses[r]) >= k for r in sc.robot_ids)  # noqa: E731
        end = time.monotonic() + max(60.0, sc.duration_s * 2)
        while not until_tick(0):
            if time.monotonic() > end or procs.dead():
                raise TcrError("lock-step fleet did not start")
            time.sleep(0.01)
        t0 = time.monotonic()
        last_say = t0
        while not until_tick(n):
            if time.monotonic() > end or procs.dead():
                raise TcrError(f"lock-step fleet stalled (see {out}/logs)")
            if time.monotonic() - last_say > 1.0:
                last_say = time.monotonic()
                say(f"  tick {min(max(poses[r]) for r in sc.robot_ids)}/{n}")
            time.sleep(0.01)
        wall = time.monotonic() - t0
        sub.undeclare()
    finally:
        session.close()
    sim = simulate(sc)
    worst = 0.0
    for tr in sim.robots:
        got = poses[tr.id]
        for k in range(n + 1):
            p = got.get(k)
            if p is None:
                raise TcrError(f"no pose of {tr.id} at tick {k}")
            worst = max(worst, abs(p.x_m - tr.pose[k, 0]), abs(p.y_m - tr.pose[k, 1]), abs(p.theta_rad - tr.pose[k, 2]))
    summary = {"fleet": fleet_name, "scenario": sc.name, "clock": "lockstep", "ticks": n, "simulated_s": sc.duration_s,
               "wall_s": wall, "realtime_factor": sc.duration_s / wall, "max_abs_diff_vs_sim": worst,
               "matches_sim": worst <= 1e-9}
    rec_line = stop_recorder(procs, recording) if recording is not None else ""
    print(f"{sc.name} in lock-step: {n} ticks ({sc.duration_s:g} s simulated) in {wall:.2f} s wall,"
          f" {sc.duration_s / wall:.1f}x real time; largest difference from tcr sim {worst:.1e} (m or rad)")
    if rec_line:
        print(rec_line)
    write_json(out / "summary.json", summary)
    if args.json:
        write_json(args.json, summary)
    return 0 if worst <= 1e-9 else 1


def scenario_text(name: str) -> str:
    p = Path(name)
    if p.is_file():
        return p.read_text()
    from importlib import resources

    return (resources.files("fleet") / "scenarios" / f"{load_scenario(name).name}.toml").read_text()


def wait_alive(session: zenoh.Session, fleet: str, want: set[str], deadline_s: float, procs: Fleet) -> None:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        try:
            snap = ask(session, fleet, "status", m.StatusRequest(), 2.0).data
            if want <= set(snap.get("alive", [])):
                return
        except TcrError:
            pass
        if procs.dead():
            raise TcrError(f"processes exited early: {', '.join(procs.dead())}")
        time.sleep(0.2)
    raise TcrError(f"robots not alive after {deadline_s:g} s: {', '.join(sorted(want))}")


def converged(snap: dict, members: dict) -> bool:
    """Every member follows its slot of this phase with errors inside the settling band."""
    robots = snap.get("robots", {})
    for rid, (parent, slot) in members.items():
        st = robots.get(rid)
        if not st or st.get("role") != "follower" or not st.get("error") or st.get("parent_id") != parent:
            return False
        if not st.get("slot") or abs(st["slot"]["rho_m"] - slot.rho_m) > 1e-9:
            return False  # still the previous phase's status
        e = st["error"]
        if abs(e[0]) >= SETTLE_RHO_M or abs(e[1]) >= SETTLE_PSI_RAD:
            return False
    return True


def progress(say, snap: dict) -> None:
    parts = []
    for rid, st in sorted(snap.get("robots", {}).items()):
        e = st.get("error")
        parts.append(f"{rid} {st.get('mode', '?')}" + ("" if not e else f" {e[0]:+.2f}/{e[1]:+.2f}"))
    say("  " + " | ".join(parts))


def phase_summary(rec: Recording, leader: str, members: dict, t0: float, t1: float) -> dict:
    """Settling of each follower in [t0, t1] from the recorded poses (errors against its slot)."""
    out: dict = {"start_s": t0, "end_s": t1, "robots": {leader: {"role": "leader", "settle_s": None}}}
    for rid, (parent, slot) in members.items():
        F, P = rec.array(rid), rec.array(parent)
        sl = slot if isinstance(slot, Slot) else Slot(slot.rho_m, slot.psi_rad, slot.beta_rad)
        sel = (F[:, 0] >= t0) & (F[:, 0] <= t1) if len(F) else np.zeros(0, bool)
        Fs = F[sel]
        if len(Fs) == 0 or len(P) == 0:
            out["robots"][rid] = {"role": "follower", "settle_s": None, "final_error": None}
            continue
        # the parent's pose interpolated to each follower sample's time (both stamped on arrival
        # here; poses are 50 ms apart, so the nearest one would be off by speed x 25 ms)
        t = Fs[:, 0]
        px = np.interp(t, P[:, 0], P[:, 1])
        py = np.interp(t, P[:, 0], P[:, 2])
        pth = np.interp(t, P[:, 0], np.unwrap(P[:, 3]))
        errs = np.array([formation_error(formation_state((a, b, c), tuple(f[1:4])), sl) for a, b, c, f in zip(px, py, pth, Fs)])
        inside = (np.abs(errs[:, 0]) < SETTLE_RHO_M) & (np.abs(errs[:, 1]) < SETTLE_PSI_RAD)
        st = settle_time(Fs[:, 0] - t0, inside)
        out["robots"][rid] = {"role": "follower", "parent": parent, "settle_s": st,
                              "final_error": {"rho_m": float(errs[-1, 0]), "psi_rad": float(errs[-1, 1]), "beta_rad": float(errs[-1, 2])}}
    return out


def write_recording(rec: Recording, out: Path, *scenarios) -> None:
    for rid in sorted(rec.rows):
        A = rec.array(rid)
        with open(out / f"{rid}.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t_s", "x_m", "y_m", "theta_rad", "v_mps", "omega_radps"])
            w.writerows([[repr(float(v)) for v in row] for row in A])
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        return
    fig = Figure(figsize=(9, 4.5), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for rid in sorted(rec.rows):
        A = rec.array(rid)
        if len(A):
            ax.plot(A[:, 1], A[:, 2], label=rid)
            ax.plot(A[0, 1], A[0, 2], "^", color=ax.lines[-1].get_color())
            ax.plot(A[-1, 1], A[-1, 2], "*", ms=10, color=ax.lines[-1].get_color())
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("tcr demo: placement, join, recovery (recorded poses)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.savefig(out / "trajectories.png")


def render(s: dict) -> str:
    rows = []
    for phase, ph in s["phases"].items():
        for rid, r in sorted(ph["robots"].items()):
            if r["role"] != "follower":
                continue
            fe = r.get("final_error") or {}
            rows.append([phase, rid, r.get("parent"), r["settle_s"] if r["settle_s"] is not None else "never",
                         fe.get("rho_m"), fe.get("psi_rad")])
    lines = [table(["phase", "robot", "parent", "settle_s", "final e_rho", "final e_psi"], rows)]
    j = s["joined"]
    settled = "never settled" if j["settle_s"] is None else f"settled {j['settle_s']:.1f} s"
    lines.append(f"joined: {j['id']} started {j['started_s']:.1f} s, {settled} into the placement")
    sent = s["commands_sent"]
    lines.append("commands sent: " + "; ".join(f"{rid}: " + ", ".join(f"{k} x{v}" for k, v in sorted(c.items())) for rid, c in sorted(sent.items())))
    lat = s["pose_latency_us"]
    if lat["median_of_p50"] is not None:
        lines.append(f"parent pose latency: median {lat['median_of_p50']:.0f} us, worst p99 {lat['max_p99']:.0f} us")
    ap = s.get("as_placed") or {}
    if ap.get("max_deviation_m") is not None:
        lines.append(
            f"as placed: {len(ap['cones'])} cones, worst deviation {ap['max_deviation_m']:.3f} m"
            + (f", complete {ap['complete_s']:.1f} s into the placement; report {ap['report']}" if ap.get("report") else ", report NOT written (not every cone within tolerance)")
        )
    lines.append(("converged" if s["converged"] else "NOT converged") + f"; recording and figures in {s['output']}/")
    return "\n".join(lines)

