"""`tcr supervisor --fleet NAME`: membership, roles, placement and recovery, joins, one-shot
requests from the command line (Zenoh queryables), and the lock-step clock.

Membership is liveliness (tcr/<fleet>/alive/*, short lease). A placement takes a scenario: its
followers get their slots, its leader its plan. A robot that appears while a formation is active
and is not part of it joins: it gets the next free slot and the leader alone gets a new plan (the
rest of its path at a speed the newcomer can catch up with); the followers already in the
formation receive nothing. Every command sent is counted per robot, kind and phase, so this is
checkable (`tcr status --json`).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import zenoh

from agents.as_placed_report import write_report
from agents.console import Parser, error
from agents.zenoh_cfg import add_zenoh_flags, open_session
from fleet.as_placed import DEFAULT_TOL_M, PlacementWatch, targets
from fleet.errors import PlanningError, TcrError
from fleet.formation import Slot as GeoSlot
from fleet.formation import desired_pose
from fleet.paths import Path as PlanarPath
from fleet.paths import arc_length_of
from fleet.planning import approach_path, build_path, plan_from_scenario_leader
from fleet.scenario import Scenario, parse_scenario
from protocols import codec, keys
from protocols import messages as m
from protocols.errors import ProtocolError

PROG = "tcr supervisor"
DEFAULT_WINDOW = 8  # lock-step ticks in flight (see Supervisor._advance_clock)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Run the fleet's supervisor.")
    p.add_argument("--fleet", required=True)
    p.add_argument("--clock", default="realtime", choices=("realtime", "lockstep"))
    p.add_argument("--join-speed-factor", type=float, default=0.7, help="leader cruise speed x this after a newcomer joins")
    p.add_argument("--join-spacing-m", type=float, default=1.0, help="rho step from the last slot to a newcomer's")
    p.add_argument("--lockstep-window", type=int, default=DEFAULT_WINDOW, metavar="TICKS",
                   help="lock-step: ticks sent ahead of the slowest member (1: each tick waits for the last)")
    p.add_argument("--max-seconds", type=float, default=0.0)
    p.add_argument("--report-dir", default=None, help="where the as-placed report of each completed placement goes (default $XDG_STATE_HOME/tcr-fleet/as-placed)")
    p.add_argument("--placed-tol-m", type=float, default=DEFAULT_TOL_M, help="a cone is placed when within this of its target (m)")
    p.add_argument("--placed-hold-s", type=float, default=3.0, help="... and has stayed there this long")
    add_zenoh_flags(p)
    return p


def window_error(window: int, flag: str = "--lockstep-window") -> str | None:
    """What is wrong with a lock-step window given as `flag`, or None."""
    if 1 <= window <= m.MAX_LOCKSTEP_WINDOW:
        return None
    return f"{flag}: expected a whole number of ticks from 1 to {m.MAX_LOCKSTEP_WINDOW}, got {window}"


def default_report_dir() -> Path:
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(state) / "tcr-fleet" / "as-placed"


@dataclass
class Formation:
    scenario: Scenario | None  # None: rebuilt from the robots' statuses after a restart
    leader: str
    slots: dict[str, tuple[str, m.Slot]]  # follower -> (parent, slot)
    phase: str  # "place", "recover", "join"
    joined: list[str] = field(default_factory=list)
    # newcomers driving into a slot of the standing formation on their own plan: robot ->
    # (its slot, where that slot is, give up waiting for the arrival at this monotonic time)
    approaching: dict[str, tuple[m.Slot, tuple[float, float, float], float]] = field(default_factory=dict)
    refused: dict[str, str] = field(default_factory=dict)  # newcomers that cannot join: why
    # newcomers too far behind to catch their slot before the leader stops: they wait, then drive in
    deferred: dict[str, m.Slot] = field(default_factory=dict)
    leader_start: tuple[float, float, float] | None = None  # where the leader's plan starts (recovery: its pose)
    leader_path: PlanarPath | None = None  # its path from there, built once (joins measure along it)


# a newcomer on its own approach plan has arrived when it is this close to its slot and stopped
ARRIVED_M, STOPPED_MPS = 0.03, 0.01
POSE_WAIT_S = 5.0  # how long a join waits for the newcomer's first pose


class Supervisor:
    def __init__(self, session: zenoh.Session, fleet: str, lockstep: bool, join_speed_factor: float, join_spacing_m: float) -> None:
        self.s = session
        self.fleet = fleet
        self.lockstep = lockstep
        self.join_speed_factor = join_speed_factor
        self.join_spacing_m = join_spacing_m
        self.alive: set[str] = set()
        self.lost: set[str] = set()
        self.status: dict[str, m.Status] = {}
        self.poses: dict[str, m.Pose] = {}
        self.formation: Formation | None = None
        self.sent: dict[str, Counter[str]] = {}  # robot -> "phase/Kind" -> count
        self.estop = False
        self._lock = threading.RLock()
        self._cmd_id = 0
        self._plan_id = 0
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._pose_dec, self._status_dec, self._req_dec = codec.Decoder(m.Pose), codec.Decoder(m.Status), codec.Decoder(m.Request)
        self._done_dec = codec.Decoder(m.StepDone)
        self.foreign = 0  # decodable messages under another robot's key, dropped
        self._pose_at: dict[str, float] = {}
        self._estop_pub = session.declare_publisher(keys.estop_key(fleet), congestion_control=zenoh.CongestionControl.BLOCK)
        self._clock_pub = session.declare_publisher(keys.clock_key(fleet), congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        self._done: dict[str, int] = {}  # robot -> the newest tick it has stepped (agents step ticks in order)
        self._done_cv = threading.Condition()
        self.tick = -1  # the newest tick every member has stepped
        self.granted = -1  # the newest tick sent
        self.window = DEFAULT_WINDOW
        self.ticking = False
        self._first: int | None = None  # the first tick sent since the clock (re)started
        self._sent_at = 0.0
        self._subs = [
            session.liveliness().declare_subscriber(keys.all_alive(fleet), self._on_alive, history=True),
            session.declare_subscriber(keys.all_status(fleet), self._on_status),
            session.declare_subscriber(keys.all_poses(fleet), self._on_pose),
            session.declare_subscriber(keys.all_step_done(fleet), self._on_done),
        ]
        self._queryables = [
            session.declare_queryable(keys.supervisor_key(fleet, verb), self._on_request)
            for verb in ("place", "recover", "stop", "estop", "resume", "status")
        ]
        self._joins: list[str] = []
        self._pose_wait: dict[str, float] = {}  # joins waiting for a first pose: since when
        self._stop = threading.Event()
        self.report_dir = default_report_dir()
        self.placed_tol_m, self.placed_hold_s = DEFAULT_TOL_M, 3.0
        self.watch: PlacementWatch | None = None  # the placement under way (its as-placed record)
        self._targets: dict[str, tuple[float, float, float]] = {}
        self.reports: list[dict[str, str]] = []

    # ------------------------------------------------------------------ callbacks
    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            _, rid = keys.parse_alive_key(str(sample.key_expr))
        except ProtocolError:  # a foreign key under our prefix is ignored, not fatal
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                if rid not in self.alive:
                    self.alive.add(rid)
                    self.lost.discard(rid)
                    f = self.formation
                    if f is not None and rid != f.leader and rid not in f.slots:
                        self._joins.append(rid)  # handled on the supervisor's own thread
            else:
                self.alive.discard(rid)
                f = self.formation
                if f is not None and (rid == f.leader or rid in f.slots):
                    self.lost.add(rid)  # reported, never silently forgotten

    def _on_status(self, sample: zenoh.Sample) -> None:
        st = self._status_dec.try_decode(sample.payload.to_bytes())
        if st is not None and st.robot_id != self._key_id(sample):
            self.foreign += 1
            return
        if st is not None:
            with self._lock:
                self.status[st.robot_id] = st

    def _key_id(self, sample: zenoh.Sample) -> str | None:
        try:
            return keys.parse_robot_key(str(sample.key_expr))[1]
        except ProtocolError:
            return None

    def _on_pose(self, sample: zenoh.Sample) -> None:
        p = self._pose_dec.try_decode(sample.payload.to_bytes())
        if p is None:
            return
        if p.robot_id != self._key_id(sample):  # a pose under another robot's key
            self.foreign += 1
            return
        now = time.monotonic()
        with self._lock:
            cur = self.poses.get(p.robot_id)
            # newest by sequence (by tick in lock-step), or a restarted robot counting afresh
            # once what we hold is old: a replayed or reordered pose never moves the record
            newer = cur is None or (p.tick > cur.tick if p.tick >= 0 and cur.tick >= 0 else p.seq > cur.seq)
            if newer or now - self._pose_at.get(p.robot_id, 0.0) > 0.5:
                self.poses[p.robot_id] = p
                self._pose_at[p.robot_id] = now

    def _on_done(self, sample: zenoh.Sample) -> None:
        d = self._done_dec.try_decode(sample.payload.to_bytes())
        if d is not None:
            with self._done_cv:
                if d.tick > self._done.get(d.robot_id, -1):
                    self._done[d.robot_id] = d.tick
                    self._done_cv.notify_all()

    def _on_request(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        req = self._req_dec.try_decode(payload)
        if req is None:
            reply = m.Reply(ok=False, message=f"bad request: {self._req_dec.last_error}")
        else:
            try:
                reply = self.handle(req)
            except (TcrError, ProtocolError) as err:
                reply = m.Reply(ok=False, message=str(err))
        query.reply(str(query.key_expr), codec.encode(reply))

    # ------------------------------------------------------------------ requests
    def handle(self, req: m.Request) -> m.Reply:
        match req:
            case m.PlaceRequest(scenario_toml=text):
                return self.place(parse_scenario(text, source="place request"), "place")
            case m.RecoverRequest(scenario_toml=text):
                return self.place(parse_scenario(text, source="recover request"), "recover")
            case m.StopRequest():
                with self._lock:
                    targets = sorted(self.alive)
                for rid in targets:
                    self.send(rid, m.Stop(cmd_id=self._next_cmd(), reason="operator stop"), "stop")
                return m.Reply(ok=True, message=f"stop sent to {len(targets)} robots")
            case m.EStopRequest(engaged=engaged, reason=reason):
                self.estop = self.estop or engaged
                self._estop_pub.put(codec.encode(m.EStop(engaged=engaged, reason=reason, issued_by="supervisor", stamp_ns=time.monotonic_ns())))
                return m.Reply(ok=True, message="e-stop engaged (latched until resume)" if engaged else "e-stop message sent")
            case m.ResumeRequest():
                self.estop = False
                with self._lock:
                    targets = sorted(self.alive)
                for rid in targets:
                    self.send(rid, m.Resume(cmd_id=self._next_cmd()), "resume")
                return m.Reply(ok=True, message=f"resume sent to {len(targets)} robots")
            case m.StatusRequest():
                return m.Reply(ok=True, message="status", data=self.snapshot())
        return m.Reply(ok=False, message=f"unsupported request {type(req).__name__}")

    def place(self, sc: Scenario, phase: str, wait_s: float = 10.0) -> m.Reply:
        need = list(sc.robot_ids)
        deadline = time.monotonic() + wait_s
        while True:
            with self._lock:
                missing = [r for r in need if r not in self.alive]
            if not missing or time.monotonic() > deadline:
                break
            time.sleep(0.02)
        if missing:
            return m.Reply(ok=False, message=f"robots not alive: {', '.join(missing)}")
        slots = {f.id: (f.parent, m.Slot(rho_m=f.slot.rho_m, psi_rad=f.slot.psi_rad, beta_rad=f.slot.beta_rad)) for f in sc.followers}
        with self._lock:
            self.ticking = False  # lock-step: no tick until every member has its command
            self.formation = Formation(sc, sc.leader.id, slots, phase)
        for rid, (parent, slot) in slots.items():
            self.send(rid, m.AssignFollower(cmd_id=self._next_cmd(), parent_id=parent, slot=slot), phase)
        self._plan_id += 1
        plan = plan_from_scenario_leader(sc.leader, self._plan_id)
        if phase == "recover":  # back from wherever the leader is: the path is relative to its pose
            with self._lock:
                p = self.poses.get(sc.leader.id)
            if p is not None:
                plan = msgspec.structs.replace(plan, start_pose=(p.x_m, p.y_m, p.theta_rad))
        self.formation.leader_start = tuple(float(a) for a in plan.start_pose)  # type: ignore[assignment]
        self.send(sc.leader.id, m.AssignLeader(cmd_id=self._next_cmd(), plan=plan), phase)
        with self._lock:
            if phase == "place":
                self._targets = targets(sc)
                self.watch = PlacementWatch(sc.name, self._targets, sc.leader.id, time.monotonic(), self.placed_tol_m, self.placed_hold_s)
            else:
                self.watch = None
        return m.Reply(ok=True, message=f"{phase}: {sc.name}, leader {sc.leader.id}, {len(slots)} followers", data={"plan_id": self._plan_id})

    def join(self, rid: str) -> None:
        """A newcomer gets the next free slot; the leader alone gets a new plan."""
        f = self.formation
        if f is None:
            return
        if f.scenario is None:  # rebuilt after a restart: the leader's plan is not known here
            print(f"{PROG}: {rid} cannot join a formation rebuilt after a restart (no leader plan); place again", file=sys.stderr, flush=True)
            return
        leader_kids = [(p, s) for (p, s) in f.slots.values() if p == f.leader]
        if leader_kids:
            last = max(leader_kids, key=lambda ps: ps[1].rho_m)[1]
            slot = m.Slot(rho_m=last.rho_m + self.join_spacing_m, psi_rad=last.psi_rad, beta_rad=last.beta_rad)
        else:
            slot = m.Slot(rho_m=self.join_spacing_m, psi_rad=math.pi, beta_rad=0.0)
        if self._await_pose(rid):
            return  # again on the next pass: where the newcomer is decides how it joins
        if self._leader_standing(f):
            self._approach(rid, f, slot)
            return
        if self._too_late(rid, f, slot):
            return
        f.slots[rid] = (f.leader, slot)
        f.joined.append(rid)
        with self._lock:
            w = self.watch
            if w is not None and f.leader in self._targets:  # the newcomer's cone joins the record
                tgt = self._slot_pose(self._targets[f.leader], slot)
                self._targets[rid] = tgt
                w.add_cone(rid, "follower", tgt)
        self.send(rid, m.AssignFollower(cmd_id=self._next_cmd(), parent_id=f.leader, slot=slot), "join")
        self._plan_id += 1
        self.send(f.leader, m.ReplacePlan(cmd_id=self._next_cmd(), plan=self._join_plan(f)), "join")

    def _await_pose(self, rid: str) -> bool:
        """True while a newcomer's first pose has not arrived (its liveliness token comes
        first) and it has been waited for less than POSE_WAIT_S: the join is queued again."""
        with self._lock:
            known = rid in self.poses
        now = time.monotonic()
        if known or now - self._pose_wait.setdefault(rid, now) >= POSE_WAIT_S:
            self._pose_wait.pop(rid, None)
            return False
        with self._lock:
            self._joins.append(rid)
        return True

    def _leader_path(self, f: Formation) -> PlanarPath:
        if f.leader_path is None:
            ld = f.scenario.leader
            f.leader_path = build_path(f.leader_start or tuple(ld.pose), ld.path)
        return f.leader_path

    def _join_cruise(self, f: Formation) -> float:
        """The speed of a join: the leader's cruise x join_speed_factor."""
        return plan_from_scenario_leader(f.scenario.leader).speed.cruise_mps * self.join_speed_factor

    @staticmethod
    def _slot_pose(leader: tuple[float, float, float], slot: m.Slot) -> tuple[float, float, float]:
        return desired_pose(leader, GeoSlot(slot.rho_m, slot.psi_rad, slot.beta_rad))

    def _leader_standing(self, f: Formation) -> bool:
        """The leader is at the end of its path and stopped: re-planning it cannot bring a
        newcomer in, since a plan would have to move the formation the cones stand in."""
        with self._lock:
            p = self.poses.get(f.leader)
        if p is None:
            return False
        path = self._leader_path(f)
        return arc_length_of(path, p.x_m, p.y_m) >= path.length_m - ARRIVED_M and abs(p.v_mps) < STOPPED_MPS

    def _too_late(self, rid: str, f: Formation, slot: m.Slot) -> bool:
        """True when the newcomer is deferred: so far from where its slot will be when the
        leader stops that, driving at half its top speed while the leader covers the rest of
        its path at the join speed, it would not get there. Following a leader that has
        stopped leaves a newcomer off its slot; it waits instead, and drives in once the
        formation stands (_start_deferred). Without poses yet it joins as usual."""
        with self._lock:
            lp, np_ = self.poses.get(f.leader), self.poses.get(rid)
        if lp is None or np_ is None:
            return False
        path = self._leader_path(f)
        s_left = max(0.0, path.length_m - arc_length_of(path, lp.x_m, lp.y_m))
        x, y, h, _ = path.sample([path.length_m])
        end = self._slot_pose((float(x[0]), float(y[0]), float(h[0])), slot)
        far = math.hypot(end[0] - np_.x_m, end[1] - np_.y_m)
        reach = 0.5 * f.scenario.limits.v_mps[1] * s_left / self._join_cruise(f)
        if reach >= far:
            return False
        f.deferred[rid] = slot
        print(f"{PROG}: {rid} is {far:.1f} m from where its slot will be and the leader has {s_left:.1f} m left: "
              f"it waits and drives in once the formation stands", file=sys.stderr, flush=True)
        return True

    def _start_deferred(self) -> None:
        f = self.formation
        if f is None or not f.deferred or not self._leader_standing(f):
            return
        for rid, slot in list(f.deferred.items()):
            del f.deferred[rid]
            with self._lock:
                alive = rid in self.alive
            if alive:
                self._approach(rid, f, slot)
            else:
                print(f"{PROG}: {rid} left while it waited to join; nothing sent", file=sys.stderr, flush=True)

    def _approach(self, rid: str, f: Formation, slot: m.Slot) -> None:
        """Join a standing formation: the newcomer drives into its slot on a plan of its own
        (a lane change along the slot's heading, at the join speed) and becomes a follower once
        it has arrived (_finish_approaches). Nobody in the formation receives anything. A
        newcomer that cannot get there that way (not behind its slot, facing elsewhere, too
        close sideways) is refused with the reason, and stays idle."""
        now = time.monotonic()
        with self._lock:
            lp, np_ = self.poses.get(f.leader), self.poses.get(rid)
        if np_ is None:
            self._refuse(f, rid, f"no pose from it within {POSE_WAIT_S:g} s")
            return
        goal = self._slot_pose((lp.x_m, lp.y_m, lp.theta_rad), slot)
        sc = f.scenario
        speed = plan_from_scenario_leader(sc.leader).speed
        cruise = self._join_cruise(f)
        kappa = 0.5 * min(abs(w) for w in sc.limits.omega_radps) / cruise  # half the turn rate at cruise
        try:
            path = approach_path((np_.x_m, np_.y_m, np_.theta_rad), goal, kappa)
        except PlanningError as err:
            self._refuse(f, rid, str(err))
            return
        self._plan_id += 1
        plan = m.Plan(plan_id=self._plan_id, start_pose=(np_.x_m, np_.y_m, goal[2]), path=path,
                      speed=msgspec.structs.replace(speed, cruise_mps=cruise))
        # the plan's duration, twice, and 30 s more: then it becomes a follower wherever it is
        give_up = now + 2.0 * (path.length_m + abs(path.offset_m)) / cruise + 30.0
        f.slots[rid] = (f.leader, slot)
        f.joined.append(rid)
        f.approaching[rid] = (slot, goal, give_up)
        f.refused.pop(rid, None)  # refused before (from another pose), restarted, and fits now
        print(f"{PROG}: {rid} joins the standing formation: it drives {path.length_m:.2f} m ahead, "
              f"{path.offset_m:+.2f} m to the side into its slot, then follows {f.leader}", file=sys.stderr, flush=True)
        self.send(rid, m.AssignLeader(cmd_id=self._next_cmd(), plan=plan), "join")

    def _refuse(self, f: Formation, rid: str, why: str) -> None:
        f.refused[rid] = why
        print(f"{PROG}: {rid} cannot join the standing formation: {why}; it stays idle (place again to include it)",
              file=sys.stderr, flush=True)

    def _finish_approaches(self) -> None:
        """A newcomer that has arrived at its slot (or ran out of time) becomes a follower."""
        f = self.formation
        if f is None or not f.approaching:
            return
        now = time.monotonic()
        for rid, (slot, goal, give_up) in list(f.approaching.items()):
            with self._lock:
                p = self.poses.get(rid)
            arrived = p is not None and math.hypot(p.x_m - goal[0], p.y_m - goal[1]) <= ARRIVED_M and abs(p.v_mps) < STOPPED_MPS
            if arrived or now >= give_up:
                del f.approaching[rid]
                if not arrived:
                    print(f"{PROG}: {rid} did not reach its slot in time; it follows {f.leader} from where it is", file=sys.stderr, flush=True)
                self.send(rid, m.AssignFollower(cmd_id=self._next_cmd(), parent_id=f.leader, slot=slot), "join")

    def _join_plan(self, f: Formation) -> m.Plan:
        """The rest of the leader's path, resumed from where it is, at a speed a newcomer can
        catch up with (cruise x join_speed_factor)."""
        plan = plan_from_scenario_leader(f.scenario.leader, self._plan_id)
        if f.leader_start is not None:  # a recovery's path starts where the leader was
            plan = msgspec.structs.replace(plan, start_pose=f.leader_start)
        with self._lock:
            p = self.poses.get(f.leader)
        s_now = 0.0
        if p is not None:
            s_now = arc_length_of(self._leader_path(f), p.x_m, p.y_m)
        slow = msgspec.structs.replace(plan.speed, cruise_mps=self._join_cruise(f))
        return msgspec.structs.replace(plan, plan_id=self._plan_id, speed=slow, start_delay_s=0.0, start_at_m=s_now)

    def send(self, rid: str, cmd: m.Command, phase: str) -> None:
        pub = self._pubs.get(rid)
        if pub is None:
            pub = self._pubs[rid] = self.s.declare_publisher(keys.cmd_key(self.fleet, rid), congestion_control=zenoh.CongestionControl.BLOCK)
        with self._lock:
            self.sent.setdefault(rid, Counter())[f"{phase}/{type(cmd).__name__}"] += 1
        pub.put(codec.encode(cmd))

    def _next_cmd(self) -> int:
        self._cmd_id += 1
        return self._cmd_id

    def snapshot(self) -> dict:
        with self._lock:
            f = self.formation
            return {
                "fleet": self.fleet,
                "alive": sorted(self.alive),
                "lost": sorted(self.lost),
                "estop": self.estop,
                "tick": self.tick,
                "formation": None if f is None else {
                    "scenario": f.scenario.name if f.scenario else "(rebuilt from the robots' statuses)", "phase": f.phase, "leader": f.leader,
                    "followers": {r: {"parent": p, "rho_m": s.rho_m, "psi_rad": s.psi_rad, "beta_rad": s.beta_rad} for r, (p, s) in f.slots.items()},
                    "joined": list(f.joined),
                    "approaching": sorted(f.approaching),
                    "deferred": sorted(f.deferred),
                    "refused": dict(f.refused),
                },
                "robots": {rid: msgspec.to_builtins(st) for rid, st in self.status.items()},
                "commands_sent": {rid: dict(c) for rid, c in self.sent.items()},
                "as_placed": None if self.watch is None else {
                    "name": self.watch.name, "completed_s": self.watch.completed_s, "cones": self.watch.rows(),
                },
                "reports": list(self.reports),
                "rejected_messages": {
                    "pose": self._pose_dec.rejected, "status": self._status_dec.rejected,
                    "request": self._req_dec.rejected, "step_done": self._done_dec.rejected,
                    "foreign_key": self.foreign,
                },
            }

    def rebuild(self, settle_s: float = 0.5, deadline_s: float = 5.0) -> int:
        """After a restart: the fleet's state from the robots' status queryables (roles, parents,
        slots), so no robot is lost and nothing is re-sent. A fresh session learns the others'
        queryables over a moment, so it asks again until every robot alive (liveliness, with
        history) has answered, or deadline_s. Returns how many robots answered."""
        dec = codec.Decoder(m.Status)
        found: dict[str, m.Status] = {}
        start = time.monotonic()
        while True:
            for r in self.s.get(keys.all_status(self.fleet), timeout=1.0):
                if r.ok is not None and (st := dec.try_decode(r.ok.payload.to_bytes())) is not None:
                    found[st.robot_id] = st
            with self._lock:
                alive = set(self.alive)
            waited = time.monotonic() - start
            if (alive and alive <= set(found)) or (not alive and waited >= settle_s) or waited >= deadline_s:
                break
            time.sleep(0.1)
        with self._lock:
            for rid, st in found.items():
                self.status.setdefault(rid, st)
            leaders = [st.robot_id for st in found.values() if st.role == "leader"]
            if len(leaders) == 1 and self.formation is None:
                slots = {
                    st.robot_id: (st.parent_id, st.slot) for st in found.values()
                    if st.role == "follower" and st.parent_id is not None and st.slot is not None
                }
                self.formation = Formation(None, leaders[0], slots, "rebuilt")  # type: ignore[arg-type]
        return len(found)

    # ------------------------------------------------------------------ the supervisor's loop
    def run(self, max_s: float) -> None:
        start = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                joins, self._joins = self._joins, []
            for rid in joins:
                self.join(rid)
            self._start_deferred()
            self._finish_approaches()
            self._watch_placement()
            if self.lockstep and self.formation is not None and self.formation.scenario is not None:
                if not self.ticking:
                    self.ticking = self._all_commands_arrived()
                    if not self.ticking:
                        self._stop.wait(0.02)
                        continue
                    self._first = None
                self._advance_clock()
            else:
                self._stop.wait(0.02)
            if max_s and time.monotonic() - start >= max_s:
                break

    def _watch_placement(self) -> None:
        """Feed the as-placed record; write the report once the placement is complete."""
        with self._lock:
            w = self.watch
            if w is None or w.completed_s is not None:
                return
            now = time.monotonic()
            for rid, p in self.poses.items():
                w.add(rid, now, p.x_m, p.y_m, p.quality)
            done = w.complete(now)
        if done:
            try:
                paths = write_report(w, self.report_dir)
            except OSError as err:
                print(f"{PROG}: cannot write the as-placed report to {self.report_dir}: {err}", file=sys.stderr, flush=True)
                return
            with self._lock:
                self.reports.append({k: str(v) for k, v in paths.items()})
            print(f"{PROG}: placement {w.name} complete after {w.completed_s:.1f} s; as-placed report {paths['md']}", file=sys.stderr, flush=True)

    def _all_commands_arrived(self) -> bool:
        """Each member's own count of received commands (its status queryable) covers what was
        sent to it, so tick 0 finds every role assigned, as in the in-process simulator."""
        f = self.formation
        assert f is not None
        dec = codec.Decoder(m.Status)
        for rid in (f.leader, *f.slots):
            want = sum(self.sent.get(rid, {}).values())
            role = "leader" if rid == f.leader else "follower"
            ready = False
            for r in self.s.get(keys.status_key(self.fleet, rid), timeout=1.0):
                if r.ok is not None and (st := dec.try_decode(r.ok.payload.to_bytes())) is not None:
                    ready = sum(st.commands_received.values()) >= want and st.role == role
            if not ready:
                return False
        return True

    def _advance_clock(self, wait_s: float = 0.05, resend_s: float = 0.5) -> None:
        """Send ticks up to `window` ahead of the slowest member, then wait (up to wait_s) for a
        member to report a step.

        The leader depends on no follower and a follower only on its parent's pose of the tick
        (which it keeps by tick), so members may be several ticks apart: the fleet runs at the
        pace of its slowest step instead of a network round trip per tick. After a (re)start
        the window is one tick until every member has stepped it (a member that missed the
        first tick gets it again, instead of starting at a later one). Without progress for
        resend_s the newest tick is sent again; a member ignores a tick it has stepped and
        reports again."""
        f = self.formation
        assert f is not None
        members = (f.leader, *f.slots)
        with self._done_cv:
            self.tick = min(self._done.get(r, -1) for r in members)
            # one tick until every member has stepped the first since the (re)start, then the window
            ahead = self.window if self._first is not None and self.tick >= self._first else 1
            now = time.monotonic()
            if self.granted < self.tick + ahead:
                while self.granted < self.tick + ahead:
                    self.granted += 1
                    self._first = self.granted if self._first is None else self._first
                    self._put_tick(self.granted, f.scenario.period_s)
                self._sent_at = now
            elif now - self._sent_at >= resend_s:
                self._put_tick(self.granted, f.scenario.period_s)
                self._sent_at = now
            self._done_cv.wait_for(lambda: min(self._done.get(r, -1) for r in members) > self.tick or self._stop.is_set(), wait_s)

    def _put_tick(self, tick: int, period_s: float) -> None:
        self._clock_pub.put(codec.encode(m.ClockTick(tick=tick, period_s=period_s)))

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        for q in self._queryables:
            q.undeclare()
        for s in self._subs:
            s.undeclare()


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if (bad := window_error(args.lockstep_window)) is not None:
        return error(PROG, bad)
    try:
        keys.validate_id("fleet", args.fleet)
        session = open_session(args)
    except (TcrError, ProtocolError, ValueError) as err:
        return error(PROG, str(err))
    sup = Supervisor(session, args.fleet, args.clock == "lockstep", args.join_speed_factor, args.join_spacing_m)
    if args.report_dir:
        sup.report_dir = Path(args.report_dir)
    sup.placed_tol_m, sup.placed_hold_s = args.placed_tol_m, args.placed_hold_s
    sup.window = args.lockstep_window
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: sup.stop())
    try:
        n = sup.rebuild()
        if n:
            f = sup.formation
            print(f"{PROG}: rebuilt from {n} robots' statuses" + (f": leader {f.leader}, {len(f.slots)} followers" if f else ""), file=sys.stderr, flush=True)
        print(f"{PROG}: fleet {args.fleet} ({args.clock}) ready", file=sys.stderr, flush=True)
        sup.run(args.max_seconds)
    finally:
        sup.close()
        session.close()
    return 0
