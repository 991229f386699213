"""In-process simulator: one leader, followers with slots (star or chain), one process, no network.

Every period k, in this order (the order the distributed runtime has too, so a lock-step run of
agents reproduces it):
  1. every robot "publishes" its measured pose at k (true pose + optional noise) and the (v, w)
     its base applied over the previous period;
  2. every robot computes its command from what was published at k (leader: its reference;
     follower: its own pose, its parent's pose and applied (v, w));
  3. every base applies its command (after an optional actuator delay of d periods) for one
     period with the exact unicycle step.
The controllers are the same objects the agents run. Time is measured only for the metrics.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fleet.controllers import Command, ControllerParams, FollowerController, LeaderController
from fleet.formation import Slot, formation_state
from fleet.kinematics import InputLimits, step, wrap_angle
from fleet.planning import plan_reference
from fleet.reference import ReferenceTrajectory
from fleet.scenario import Limits, MpcConfig, Scenario


@dataclass
class RobotTrace:
    """What one robot did: true poses (n+1), applied and raw commands (n), per-step data (n)."""

    id: str
    role: str  # "leader" or "follower"
    parent: str | None
    slot: Slot | None
    pose: np.ndarray  # (n+1, 3) true x, y, theta
    u: np.ndarray  # (n, 2) applied v, w over [t_k, t_k+1)
    raw: np.ndarray  # (n, 2) controller output before saturation
    error: np.ndarray  # (n+1, 3) follower: rho, psi, beta errors; leader: x, y, theta errors
    ok: np.ndarray  # (n,) QP solved
    iterations: np.ndarray  # (n,)
    step_us: np.ndarray  # (n,) wall time of the control step (linearise + build + solve)
    slack: np.ndarray  # (n,)
    formation: np.ndarray | None = None  # (n+1, 3) follower: rho, psi, beta (true)


@dataclass
class SimResult:
    scenario: Scenario
    t: np.ndarray  # (n+1,)
    robots: list[RobotTrace]
    reference: ReferenceTrajectory
    wall_s: float
    limits: InputLimits = field(repr=False)

    def robot(self, robot_id: str) -> RobotTrace:
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise KeyError(robot_id)


def controller_params(sc: Scenario, role: str) -> ControllerParams:
    """The controller parameters of a scenario for one role."""
    return params_from(sc.limits, sc.mpc, sc.period_s, role)


def params_from(limits: Limits, m: MpcConfig, period_s: float, role: str) -> ControllerParams:
    """Controller parameters from the [limits] and [mpc] sections of a scenario or robot file."""
    lim = input_limits(limits)
    leader = role == "leader"
    return ControllerParams(
        period_s=period_s,
        limits=lim,
        horizon=m.horizon,
        control_horizon=m.control_horizon,
        q=tuple(m.leader_q_effective if leader else m.q),
        r=tuple(m.leader_r_effective if leader else m.r),
        slack_weight=m.slack_weight,
        linearization=m.linearization,
        min_separation_m=0.0 if leader else m.min_separation_m,
        terminal_weight=m.terminal_weight,
        eps_abs=m.solver.eps_abs,
        eps_rel=m.solver.eps_rel,
        max_iter=m.solver.max_iter,
        polish=m.solver.polish,
    )


def limits_of(sc: Scenario) -> InputLimits:
    return input_limits(sc.limits)


def input_limits(lim: Limits) -> InputLimits:
    return InputLimits(
        v_min=lim.v_mps[0],
        v_max=lim.v_mps[1],
        w_min=lim.omega_radps[0],
        w_max=lim.omega_radps[1],
        accel_mps2=lim.accel_mps2,
        alpha_radps2=lim.alpha_radps2,
    )


def scenario_reference(sc: Scenario) -> ReferenceTrajectory:
    ld = sc.leader
    return plan_reference(tuple(ld.pose), ld.path, ld.speed, sc.period_s, start_s=ld.start_s)


def simulate(
    sc: Scenario,
    progress: Callable[[int, int], None] | None = None,
    record: Callable[[str, int, tuple, Command], None] | None = None,
) -> SimResult:
    """Run a scenario; progress(k, n) is called every 20 steps, record(id, k, inputs, cmd) every step."""
    n = sc.steps
    T = sc.period_s
    lim = limits_of(sc)
    ref = scenario_reference(sc)
    Np = sc.mpc.horizon
    ids = list(sc.robot_ids)
    roles = {sc.leader.id: "leader"} | {f.id: "follower" for f in sc.followers}
    parents = {f.id: f.parent for f in sc.followers}
    slots = {f.id: Slot(f.slot.rho_m, f.slot.psi_rad, f.slot.beta_rad) for f in sc.followers}
    leader_ctl = LeaderController(controller_params(sc, "leader"))
    fparams = controller_params(sc, "follower")
    follower_ctl = {fid: FollowerController(fparams, slots[fid]) for fid in parents}
    poses0 = {sc.leader.id: tuple(sc.leader.pose)} | {f.id: tuple(f.pose) for f in sc.followers}
    traces = {
        rid: RobotTrace(
            id=rid,
            role=roles[rid],
            parent=parents.get(rid),
            slot=slots.get(rid),
            pose=np.zeros((n + 1, 3)),
            u=np.zeros((n, 2)),
            raw=np.zeros((n, 2)),
            error=np.zeros((n + 1, 3)),
            ok=np.zeros(n, dtype=bool),
            iterations=np.zeros(n, dtype=np.int32),
            step_us=np.zeros(n),
            slack=np.zeros(n),
            formation=np.zeros((n + 1, 3)) if roles[rid] == "follower" else None,
        )
        for rid in ids
    }
    pose = {rid: tuple(float(a) for a in poses0[rid]) for rid in ids}
    applied = {rid: (0.0, 0.0) for rid in ids}
    delay = {rid: deque([(0.0, 0.0)] * sc.actuator_delay_steps) for rid in ids}
    rng = np.random.default_rng(sc.noise.seed)
    sig_p, sig_h = sc.noise.position_m, sc.noise.heading_rad
    noisy = sig_p > 0.0 or sig_h > 0.0
    clock = time.perf_counter
    wall0 = clock()
    for k in range(n + 1):
        for rid in ids:  # true state and errors at k
            tr = traces[rid]
            tr.pose[k] = pose[rid]
        _errors_at(k, traces, pose, ref, parents, slots, sc.leader.id)
        if k == n:
            break
        if noisy:
            meas = {
                rid: (
                    p[0] + rng.normal(0.0, sig_p) if sig_p else p[0],
                    p[1] + rng.normal(0.0, sig_p) if sig_p else p[1],
                    p[2] + rng.normal(0.0, sig_h) if sig_h else p[2],
                )
                for rid, p in pose.items()
            }
        else:
            meas = pose
        published_u = dict(applied)
        commands: dict[str, Command] = {}
        for rid in ids:
            t0 = clock()
            if rid == sc.leader.id:
                window = ref.window(k, Np + 1)
                cmd = leader_ctl.step(meas[rid], window, published_u[rid])
                inputs: tuple = (meas[rid], window, published_u[rid])
            else:
                par = parents[rid]
                cmd = follower_ctl[rid].step(meas[rid], meas[par], published_u[par], published_u[rid])
                inputs = (meas[rid], meas[par], published_u[par], published_u[rid])
            tr = traces[rid]
            tr.step_us[k] = (clock() - t0) * 1e6
            commands[rid] = cmd
            if record is not None:
                record(rid, k, inputs, cmd)
        for rid in ids:
            cmd = commands[rid]
            tr = traces[rid]
            tr.raw[k] = (cmd.raw_v_mps, cmd.raw_omega_radps)
            tr.ok[k] = cmd.result.ok
            tr.iterations[k] = cmd.result.iterations
            tr.slack[k] = cmd.result.slack
            q = delay[rid]
            if q:
                q.append((cmd.v_mps, cmd.omega_radps))
                u = q.popleft()
            else:
                u = (cmd.v_mps, cmd.omega_radps)
            applied[rid] = u
            tr.u[k] = u
            pose[rid] = step(*pose[rid], u[0], u[1], T)
        if progress is not None and k % 20 == 0:
            progress(k, n)
    wall = clock() - wall0
    if progress is not None:
        progress(n, n)
    t = np.arange(n + 1) * T
    return SimResult(sc, t, [traces[r] for r in ids], ref, wall, lim)


def _errors_at(
    k: int,
    traces: dict[str, RobotTrace],
    pose: dict[str, tuple[float, float, float]],
    ref: ReferenceTrajectory,
    parents: dict[str, str],
    slots: dict[str, Slot],
    leader_id: str,
) -> None:
    xr, yr, thr, _, _ = ref.at(k)
    x, y, th = pose[leader_id]
    traces[leader_id].error[k] = (x - xr, y - yr, wrap_angle(th - thr))
    for rid, par in parents.items():
        st = formation_state(pose[par], pose[rid])
        sl = slots[rid]
        tr = traces[rid]
        tr.formation[k] = st  # type: ignore[index]
        tr.error[k] = (st[0] - sl.rho_m, wrap_angle(st[1] - sl.psi_rad), wrap_angle(st[2] - sl.beta_rad))
