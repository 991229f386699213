"""`tcr agent`: one robot's process. Publishes its pose every period, subscribes to its parent's
pose, runs its own MPC (agents/core.py) and drives its base.

Threads: Zenoh callbacks only decode and store (newest parent pose with its arrival time, or in
lock-step the parent's poses by tick; commands and e-stops into the core's inbox, clock ticks
into a queue); the control loop runs on the main thread, on a drift-free schedule in real time
(deadline += T, overruns counted, never a busy spin) or once per tick in lock-step simulation.
"""

from __future__ import annotations

import argparse
import collections
import gc
import math
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable

import zenoh

from agents.base import Base, SimBase
from agents.console import Parser, error
from agents.core import AgentConfig, AgentCore, StepReport
from agents.loopstats import LateCounts, Window
from agents.zenoh_cfg import add_zenoh_flags, open_session
from fleet.errors import TcrError
from fleet.scenario import load_scenario
from fleet.kinematics import InputLimits
from fleet.safety import SafetyConfig
from fleet.robot import RobotFile, load_robot
from fleet.sim import controller_params, params_from
from protocols import codec, keys
from protocols import messages as m
from protocols.errors import ProtocolError

PROG = "tcr agent"
PARENT_TICKS_KEPT = 2 * m.MAX_LOCKSTEP_WINDOW  # lock-step poses kept by tick (own and the parent's)
STATUS_EVERY_S = 0.25  # wall-clock time between status publications (4 Hz, also in lock-step)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Run one robot's agent.")
    p.add_argument("--id", required=True, help="robot id (letters, digits, - and _)")
    p.add_argument("--fleet", required=True, help="fleet name (the key prefix tcr/<fleet>/)")
    p.add_argument("--config", metavar="ROBOT.toml", help="the robot's file: limits, MPC settings, start pose (deploy/robots/)")
    p.add_argument("--scenario", default="paper-case1-corrected", help="without --config: the scenario whose limits and MPC settings this robot uses")
    p.add_argument("--pose", default=None, help="start pose x,y,theta of the simulated base (default: the scenario's, by id)")
    p.add_argument("--base", default="sim", metavar="sim|create2:URL", help="the base: the simulated one, or an iRobot Create 2 on a pyserial URL (a device path, a pty, loop://, socket://host:port)")
    p.add_argument("--gnss", default=None, metavar="nmea:URL", help="an NMEA 0183 GNSS receiver on a pyserial URL (needs [gnss] in --config)")
    p.add_argument("--clock", default="realtime", choices=("realtime", "lockstep"))
    p.add_argument("--stale-periods", type=float, default=None, help="parent pose age (periods) that stops a follower (default 3)")
    p.add_argument("--max-seconds", type=float, default=0.0, help="exit after this long (0 = run until stopped)")
    p.add_argument("--no-parent-sync", action="store_true", help="a follower runs on its own fixed schedule instead of starting each period on its parent's pose")
    add_zenoh_flags(p)
    return p


def parse_pose(text: str) -> tuple[float, float, float]:
    try:
        x, y, th = (float(a) for a in text.split(","))
    except ValueError as err:
        raise TcrError(f"--pose: expected x,y,theta (three numbers), got {text!r}") from err
    return x, y, th


class AgentNode:
    """The Zenoh side of one agent: keys, publishers, subscribers, the loop."""

    def __init__(self, session: zenoh.Session, fleet: str, core: AgentCore, base: Base, lockstep: bool) -> None:
        self.s = session
        self.fleet = fleet
        self.core = core
        self.base = base
        self.lockstep = lockstep
        rid = core.cfg.robot_id
        self.rid = rid
        self.seq = 0
        self.overruns = 0
        self.rejected = 0
        self.ticks: queue.Queue[int] = queue.Queue()
        self._stop = threading.Event()
        self._parent_sub: zenoh.Subscriber | None = None
        self._parent_alive_sub: zenoh.Subscriber | None = None
        self._parent_of_sub: str | None = None
        self._pose_dec = codec.Decoder(m.Pose)
        self._cmd_dec = codec.Decoder(m.Command)
        self._estop_dec = codec.Decoder(m.EStop)
        self._tick_dec = codec.Decoder(m.ClockTick)
        self._tick_cv = threading.Condition()
        self._latency_us = Window(2000)
        self._step_us = Window(2000)
        self._jitter_us = Window(2000)
        self._late = LateCounts()
        self._p2c_us = Window(2000)
        self.parent_sync = True
        self.client = False  # a Zenoh client: its only way to the fleet is a router
        self._no_router = False
        self._last_status = float("-inf")
        self._parent_evt = threading.Event()
        self._pub_pose = session.declare_publisher(
            keys.pose_key(fleet, rid), congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        self._pub_status = session.declare_publisher(keys.status_key(fleet, rid))
        self._pub_done = session.declare_publisher(
            keys.step_done_key(fleet, rid), congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        self._subs = [
            session.declare_subscriber(keys.cmd_key(fleet, rid), self._on_cmd),
            session.declare_subscriber(keys.estop_key(fleet), self._on_estop),
        ]
        if lockstep:
            self._subs.append(session.declare_subscriber(keys.clock_key(fleet), self._on_tick))
        self._queryable = session.declare_queryable(keys.status_key(fleet, rid), self._on_status_query)
        self._last_pose: bytes | None = None
        # lock-step: this robot's recent poses by tick (its pose queryable answers ?tick=K), and
        # the parent's poses by tick (a parent may be a few ticks ahead; a period uses its own)
        self._recent: collections.OrderedDict[int, bytes] = collections.OrderedDict()
        self._parent_ticks: dict[int, m.Pose] = {}
        self._pose_queryable = session.declare_queryable(keys.pose_key(fleet, rid), self._on_pose_query)
        self._token = session.liveliness().declare_token(keys.alive_key(fleet, rid))
        # the separation guard: every other robot's newest position, by arrival on this host
        sc = core.safety.cfg
        self._others: dict[str, tuple[float, float, float]] = {}
        self._others_dec = codec.Decoder(m.Pose)
        if sc.separation_stop_m or sc.separation_slow_m:
            self._subs.append(session.declare_subscriber(keys.all_poses(fleet), self._on_other))

    # ------------------------------------------------------------------ callbacks: decode, store
    def _on_cmd(self, sample: zenoh.Sample) -> None:
        cmd = self._cmd_dec.try_decode(sample.payload.to_bytes())
        if cmd is not None:
            self.core.on_command(cmd)

    def _on_estop(self, sample: zenoh.Sample) -> None:
        e = self._estop_dec.try_decode(sample.payload.to_bytes())
        if e is not None:
            self.core.on_command(e)

    def _on_parent(self, sample: zenoh.Sample) -> None:
        pose = self._pose_dec.try_decode(sample.payload.to_bytes())
        if pose is None:
            return
        now_ns = time.monotonic_ns()
        if self.lockstep:  # kept by tick; the period of that tick hands it to the core
            if pose.robot_id != self.core.parent_id or pose.tick < 0:
                return
            with self._tick_cv:
                self._keep_parent_tick(pose)
                self._tick_cv.notify_all()
        elif not self.core.on_parent_pose(pose, now_ns / 1e9):
            return  # a replayed or reordered pose: neither used nor counted in the latency
        # one-way latency: both stamps are this host's CLOCK_MONOTONIC, so only meaningful when
        # parent and follower share a machine (the loopback fleet); staleness never uses it
        self._latency_us.add((now_ns - pose.stamp_ns) / 1e3)
        self._parent_evt.set()

    def _keep_parent_tick(self, pose: m.Pose) -> None:
        """(Under _tick_cv.) Bounded: a parent runs at most the clock's window ahead, so more
        than PARENT_TICKS_KEPT poses means ones nobody will ask for; the oldest go."""
        self._parent_ticks[pose.tick] = pose
        if len(self._parent_ticks) > PARENT_TICKS_KEPT:
            for k in sorted(self._parent_ticks)[: len(self._parent_ticks) - PARENT_TICKS_KEPT]:
                del self._parent_ticks[k]

    def _on_other(self, sample: zenoh.Sample) -> None:
        p = self._others_dec.try_decode(sample.payload.to_bytes())
        if p is None or p.robot_id == self.rid:
            return
        if p.quality == "none":  # a robot that does not know where it is: its x, y mean nothing
            self._others.pop(p.robot_id, None)
            return
        self._others[p.robot_id] = (p.x_m, p.y_m, time.monotonic())

    def nearest_m(self, pose: tuple[float, float, float], now_s: float) -> float | None:
        """Centre distance to the nearest other robot whose pose is fresh (receiver's clock)."""
        fresh = self.core.safety.cfg.others_stale_s
        ds = [math.hypot(x - pose[0], y - pose[1]) for x, y, t in list(self._others.values()) if now_s - t <= fresh]
        return min(ds) if ds else None

    def _on_tick(self, sample: zenoh.Sample) -> None:
        t = self._tick_dec.try_decode(sample.payload.to_bytes())
        if t is not None:
            self.ticks.put(t.tick)

    def _on_status_query(self, query: zenoh.Query) -> None:
        query.reply(keys.status_key(self.fleet, self.rid), codec.encode(self.status()))

    def _on_pose_query(self, query: zenoh.Query) -> None:
        """The newest pose, or with ?tick=K (lock-step) the pose of tick K while it is recent."""
        last = self._last_pose
        want = query.parameters.get("tick")
        if want is not None and want.lstrip("-").isdigit():
            last = self._recent.get(int(want), last)
        if last is not None:
            query.reply(keys.pose_key(self.fleet, self.rid), last)

    # ------------------------------------------------------------------ state
    def status(self) -> m.Status:
        c = self.core
        rep = c.last
        slot = None if c.slot is None else m.Slot(rho_m=c.slot.rho_m, psi_rad=c.slot.psi_rad, beta_rad=c.slot.beta_rad)
        x, y, th = self.base.pose()
        p50, p99 = self._latency_us.pct()
        s50, s99 = self._step_us.pct()
        _, j99 = self._jitter_us.pct()
        c50, c99 = self._p2c_us.pct()
        return m.Status(
            robot_id=self.rid,
            mode=rep.mode if rep.mode in ("idle", "leader", "follower", "stopping", "stopped", "estop") else "idle",
            role=c.role if c.role in ("none", "leader", "follower") else "none",
            parent_id=c.parent_id,
            slot=slot,
            plan_id=c.plan_id,
            error=rep.error,
            pose_age_s=rep.parent_age_s,
            faults=sorted(c.all_faults() | self.base.faults() | ({"no_router"} if self._no_router else set()))[:64],
            rejected_messages=self.rejected_total(),
            overruns=self.overruns,
            commands_received=dict(c.commands_received),
            stamp_ns=time.monotonic_ns(),
            x_m=x,
            y_m=y,
            theta_rad=th,
            latency_p50_us=p50,
            latency_p99_us=p99,
            periods=self.seq,
            step_p50_us=s50,
            step_p99_us=s99,
            jitter_p99_us=j99,
            late_counts=[] if self.lockstep else list(self._late.counts),
            pose_to_command_p50_us=c50,
            pose_to_command_p99_us=c99,
            quality=self.base.quality(),
            pose_std_m=self.base.pose_std_m(),
            commands_refused=dict(c.commands_refused),
        )

    def rejected_total(self) -> int:
        return sum(d.rejected for d in (self._pose_dec, self._cmd_dec, self._estop_dec, self._tick_dec, self._others_dec))

    def _follow_parent(self) -> None:
        """(Re)declare the parent pose subscriber when the parent changed (loop thread only)."""
        want = self.core.parent_id if self.core.role == "follower" else None
        if want == self._parent_of_sub:
            return
        if self._parent_sub is not None:
            self._parent_sub.undeclare()
            self._parent_sub = None
        if self._parent_alive_sub is not None:
            self._parent_alive_sub.undeclare()
            self._parent_alive_sub = None
        if want is not None:
            self._parent_sub = self.s.declare_subscriber(keys.pose_key(self.fleet, want), self._on_parent)
            # a parent that dies (its socket closes) is known in milliseconds by its liveliness
            # token; a hung one only by the age of its pose (the staleness check)
            self._parent_alive_sub = self.s.liveliness().declare_subscriber(keys.alive_key(self.fleet, want), self._on_parent_alive)
        self._parent_of_sub = want

    def _on_parent_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self.core.on_parent_lost(str(sample.key_expr).rsplit("/", 1)[-1])
            self._parent_evt.set()  # a follower waiting for its parent's pose runs now
            if self.lockstep:
                with self._tick_cv:
                    self._tick_cv.notify_all()

    # ------------------------------------------------------------------ one period
    def period(self, now_s: float, tick: int = -1) -> StepReport:
        self.base.sense(now_s)
        pose, applied = self.base.pose(), self.base.applied()
        pose_ok, base_faults = self.base.pose_ok(now_s), self.base.faults()
        if self.client:  # without its router a client hears no parent, no stop, no e-stop: stop
            self._no_router = not self.s.info.routers_zid()
            pose_ok = pose_ok and not self._no_router
        self.core.pose_ok = pose_ok  # before the commands are applied: a placement needs a good fix
        self.seq += 1
        self._last_pose = codec.encode(
            m.Pose(
                robot_id=self.rid, seq=self.seq, stamp_ns=time.monotonic_ns(),
                x_m=pose[0], y_m=pose[1], theta_rad=pose[2],
                v_mps=applied[0], omega_radps=applied[1], quality=self.base.quality(), tick=tick,
            )
        )
        self._pub_pose.put(self._last_pose)
        if not self.lockstep:
            # Let Zenoh's send thread go first. It is woken by the put, usually onto this CPU,
            # and waited behind the control step (~0.5 ms on this VM) before the pose left:
            # `tcr bench latency` transport p50 ~900 us without this, ~400 us with it. In
            # lock-step the window hides it and throughput matters more (~4 % slower with it).
            os.sched_yield()
        if tick >= 0:
            self._recent[tick] = self._last_pose
            if len(self._recent) > PARENT_TICKS_KEPT:
                self._recent.popitem(last=False)
        self.core.apply_pending()
        self._follow_parent()
        if self.lockstep and self.core.role == "follower":
            self._wait_parent_tick(tick)
        t0 = time.monotonic_ns()
        latched = self.core.base_fault
        nearest = None if self.lockstep else self.nearest_m(pose, time.monotonic())
        rep = self.core.step(now_s, pose, applied, pose_ok, base_faults, nearest)
        if latched is not None and self.core.base_fault is None:
            self.base.rearm()  # an operator's Resume cleared a latched base fault
        t1 = time.monotonic_ns()
        self._step_us.add((t1 - t0) / 1e3)
        if rep.mode == "follower" and not self.lockstep:
            ppose, _ = self.core.parent_pose()
            if ppose is not None:  # the parent's publication -> this command (the same host's clock)
                self._p2c_us.add((t1 - ppose.stamp_ns) / 1e3)
        self._follow_parent()  # a command applied in this step may have changed the parent
        self.base.command(rep.v_mps, rep.omega_radps)
        self.base.advance(self.core.cfg.period_s)
        wall = time.monotonic()
        if wall - self._last_status >= STATUS_EVERY_S:
            self._last_status = wall
            try:
                self._pub_status.put(codec.encode(self.status()))
            except ProtocolError as err:  # a status out of its bounds is a bug to see, never a reason to stop driving
                self.core.faults.add("status_unencodable")
                print(f"{PROG}: status not sent: {err}", file=sys.stderr, flush=True)
        return rep

    def _wait_parent_tick(self, tick: int, timeout_s: float = 5.0) -> None:
        """Lock-step: hand the core its parent's pose of this tick, from the subscription or,
        when a sample was missed (a subscription only hears what is published after it is
        known), by asking the parent's pose queryable for that tick: at once when a later tick
        is here already, else after 0.2 s. When the parent has no pose of this tick either (it
        skipped it, e.g. it restarted), the earliest later one is used."""
        deadline = time.monotonic() + timeout_s
        ask_at = time.monotonic() + 0.2
        while not self._stop.is_set():
            pid = self.core.parent_id
            with self._tick_cv:
                if self._take_parent_tick(pid, tick, exact=True):
                    return
                later = any(k > tick for k in self._parent_ticks)
                if not later:
                    self._tick_cv.wait(0.02)
            now = time.monotonic()
            if now >= deadline:
                self.core.faults.add("parent_tick_timeout")
                return
            if pid is not None and (later or now >= ask_at):
                ask_at = now + 0.2
                for r in self.s.get(zenoh.Selector(keys.pose_key(self.fleet, pid), {"tick": str(tick)}), timeout=0.5):
                    if r.ok is not None and (q := self._pose_dec.try_decode(r.ok.payload.to_bytes())) is not None:
                        if q.robot_id == pid and q.tick >= 0:
                            with self._tick_cv:
                                self._keep_parent_tick(q)
                with self._tick_cv:
                    if self._take_parent_tick(pid, tick, exact=not later):
                        return

    def _take_parent_tick(self, pid: str | None, tick: int, exact: bool) -> bool:
        """(Under _tick_cv.) Give the core the parent's pose of `tick` (or, not exact, the
        earliest later one) and forget it and every older one; False when there is none."""
        have = [k for k, p in self._parent_ticks.items() if p.robot_id == pid and (k == tick or (not exact and k > tick))]
        if not have:
            return False
        k = min(have)
        pose = self._parent_ticks[k]
        for j in [j for j, p in self._parent_ticks.items() if j <= k or p.robot_id != pid]:
            del self._parent_ticks[j]
        self.core.on_parent_pose(pose, k * self.core.cfg.period_s)
        return True

    # ------------------------------------------------------------------ loops
    def run_realtime(self, max_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        """Drift-free periods (due += T; a late period is counted and the schedule moves on,
        never bursting to catch up). A follower with parent sync on instead starts each period
        when its parent's new pose has arrived (the wake-up comes from the subscriber callback;
        the solve stays on this thread), so the pose it uses is fresh; with no pose by 1.5 T it
        runs anyway, and the staleness check takes over.

        Each period has a due time: the schedule's tick, or for a synced follower the arrival of
        the parent's pose (stamped in the callback, on this host's clock). Jitter is how late the
        period starts after it was due; a missed deadline is a period whose command is not out
        within T of its due time."""
        T = self.core.cfg.period_s
        start = clock()
        due = start
        while not self._stop.is_set():
            began = clock()
            late_us = max(0.0, (began - due) * 1e6)
            self._jitter_us.add(late_us)
            self._late.add(late_us)
            self.period(began)
            if clock() - due > T:
                self.overruns += 1
            if self.parent_sync and self.core.role == "follower":
                due = self._wait_parent_or(began, T, clock)
            else:
                due += T
                late = clock() - due
                if late > 0:  # the next period is already due: start it now, and keep the grid from here
                    due = clock()
                else:
                    self._stop.wait(-late)  # sleeps until the due time; a stop wakes it
            if max_s and clock() - start >= max_s:
                break

    def _wait_parent_or(self, began: float, T: float, clock: Callable[[], float]) -> float:
        """Wait for the parent's next pose, at least T/2 and at most 1.5 T after this period
        began; returns the next period's due time: the pose's arrival, or 1.5 T after this
        period began when none came."""
        earliest, latest = began + 0.5 * T, began + 1.5 * T
        while not self._stop.is_set():
            now = clock()
            if now >= latest:
                return latest
            self._parent_evt.clear()
            _, arrival = self.core.parent_pose()
            if arrival >= earliest and arrival > began:
                return arrival
            self._parent_evt.wait(latest - now)
        return clock()

    def run_lockstep(self, max_s: float) -> None:
        """A tick K means: step every tick up to K (one that has never stepped starts at K),
        reporting each; a tick already stepped is reported again (the clock re-sends it when a
        report may have been lost)."""
        T = self.core.cfg.period_s
        start = time.monotonic()
        last = -1
        while not self._stop.is_set():
            try:
                tick = self.ticks.get(timeout=0.1)
            except queue.Empty:
                self.core.apply_pending()  # between ticks: roles (and the parent subscription) ready for the next
                self._follow_parent()
                if max_s and time.monotonic() - start >= max_s:
                    break
                continue
            if tick <= last:
                self._pub_done.put(codec.encode(m.StepDone(robot_id=self.rid, tick=last)))
                continue
            for k in range(tick if last < 0 else last + 1, tick + 1):
                if self._stop.is_set():
                    break
                self.period(k * T, k)
                last = k
                self._pub_done.put(codec.encode(m.StepDone(robot_id=self.rid, tick=k)))

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        self.base.command(0.0, 0.0)
        for s in self._subs:
            s.undeclare()
        for sub in (self._parent_sub, self._parent_alive_sub):
            if sub is not None:
                sub.undeclare()
        self._queryable.undeclare()
        self._pose_queryable.undeclare()
        self._token.undeclare()
        self.base.close()


def make_base(args: argparse.Namespace, rf: RobotFile | None, pose: tuple[float, float, float], limits: InputLimits) -> Base:
    """--base sim | create2:URL and --gnss nmea:URL, checked before any device is opened."""
    if args.base == "sim":
        if args.gnss is not None:
            raise TcrError("--gnss: a simulated base knows its pose; GNSS goes with --base create2:URL")
        return SimBase(pose, limits)
    kind, _, url = args.base.partition(":")
    if kind != "create2" or not url:
        raise TcrError(f"--base: expected sim or create2:URL (a device path, loop://, socket://host:port), got {args.base!r}")
    if args.clock == "lockstep":
        raise TcrError("--clock lockstep: steps a simulated base; a real base runs in real time")
    from agents.device_base import DeviceBase
    from agents.devices.create2 import Create2Driver
    from agents.devices.gnss import GnssDriver
    from fleet.diffdrive import DiffDrive
    from fleet.estimator import EstimatorParams
    from fleet.robot import BaseConfig, EstimatorConfig

    bc = rf.base if rf is not None else BaseConfig()
    ec = rf.estimator if rf is not None else EstimatorConfig()
    gnss_url = None
    if args.gnss is not None:
        gkind, _, gnss_url = args.gnss.partition(":")
        if gkind != "nmea" or not gnss_url:
            raise TcrError(f"--gnss: expected nmea:URL, got {args.gnss!r}")
        if rf is None or rf.gnss is None:
            raise TcrError("--gnss: the robot file (--config) needs a [gnss] table: origin_lat_deg, origin_lon_deg, heading")
    diff = DiffDrive(bc.wheelbase_m, bc.wheel_max_mps)
    driver = Create2Driver(url, diff, deadman_s=bc.deadman_s, mode=bc.oi_mode)
    gnss = None if gnss_url is None or rf is None or rf.gnss is None else GnssDriver(gnss_url, rf.gnss)
    driver.open()
    try:
        if gnss is not None:
            gnss.open()
    except BaseException:
        driver.close()
        raise
    params = EstimatorParams(
        wheelbase_m=bc.wheelbase_m, wheel_noise_frac=ec.wheel_noise_frac,
        heading_walk_rad=ec.heading_walk_rad, gate_sigma=ec.gate_sigma,
    )
    heading_from_start = gnss is not None and rf is not None and rf.gnss is not None and rf.gnss.heading == "motion"
    return DeviceBase(
        driver, gnss, limits, diff, pose, heading_std_rad=math.radians(ec.start_heading_std_deg),
        heading_from_start=heading_from_start, params=params,
    )


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        keys.validate_id("robot id", args.id)
        keys.validate_id("fleet", args.fleet)
        if args.config:
            rf = load_robot(args.config)
            if rf.id is not None and rf.id != args.id:
                raise TcrError(f"{args.config}: robot.id: the file is for {rf.id}, not --id {args.id}")
            lp, fp = (params_from(rf.limits, rf.mpc, rf.period_s, role) for role in ("leader", "follower"))
            pose = parse_pose(args.pose) if args.pose is not None else tuple(rf.pose)
            stale = args.stale_periods if args.stale_periods is not None else rf.stale_periods
        else:
            sc = load_scenario(args.scenario)
            if args.pose is not None:
                pose = parse_pose(args.pose)
            else:
                known = {sc.leader.id: sc.leader.pose} | {f.id: f.pose for f in sc.followers}
                if args.id not in known:
                    raise TcrError(f"--pose: robot {args.id} is not in scenario {sc.name}; give its start pose")
                pose = tuple(known[args.id])
            lp, fp = controller_params(sc, "leader"), controller_params(sc, "follower")
            stale = args.stale_periods if args.stale_periods is not None else 3.0
        safety = None
        if args.config:
            sf = rf.safety
            safety = SafetyConfig(
                period_s=lp.period_s, stale_parent_s=stale * lp.period_s, qp_hold_periods=sf.qp_hold_periods,
                separation_stop_m=sf.separation_stop_m, separation_slow_m=sf.separation_slow_m,
                slow_factor=sf.slow_factor, others_stale_s=sf.others_stale_s,
                stop_decel_mps2=sf.stop_decel_mps2 or None, stop_alpha_radps2=sf.stop_alpha_radps2 or None,
            )
        cfg = AgentConfig(robot_id=args.id, leader_params=lp, follower_params=fp, stale_after_s=stale * lp.period_s, safety=safety)
        base = make_base(args, rf if args.config else None, pose, lp.limits)
    except (TcrError, ProtocolError, ValueError) as err:
        return error(PROG, str(err))
    try:
        session = open_session(args)
    except (TcrError, ProtocolError, ValueError) as err:
        base.close()
        return error(PROG, str(err))
    core = AgentCore(cfg)
    node = AgentNode(session, args.fleet, core, base, lockstep=args.clock == "lockstep")
    node.parent_sync = not args.no_parent_sync
    node.client = args.mode == "client"
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: node.stop())
    print(f"{PROG}: {args.id} in fleet {args.fleet} ({args.clock}) ready", file=sys.stderr, flush=True)
    # the startup's objects (numpy, osqp, zenoh, msgspec and our modules, ~45,000) leave the
    # collector: a full collection over them took ~15 ms here, a third of a period
    gc.collect()
    gc.freeze()
    try:
        if args.clock == "lockstep":
            node.run_lockstep(args.max_seconds)
        else:
            node.run_realtime(args.max_seconds)
    finally:
        node.close()
        session.close()
    return 0
