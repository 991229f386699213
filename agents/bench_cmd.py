"""`tcr bench`: time the leader and follower control steps on instances from a closed-loop run.

What is timed, per instance, on a fresh controller fed the recorded instances in their order (so
warm starts behave as in the loop):
- step: the whole controller step (linearise + build + update + solve + command), wall clock;
- solver: OSQP's own solve time for that step (update excluded);
- baseline (when cvxpy is installed): the same QP (the same Theta, f, weights and constraint rows)
  built as a fresh cvxpy problem and solved, per instance. It is charged only cvxpy's build and
  solve, not our linearisation, so the speed-up it shows is a lower bound. Its solution is
  compared with ours, to show the two solve the same problem.
- sim: a whole closed-loop simulation of the scenario, wall clock against simulated time.
Targets (issue 2) are printed beside the numbers; nothing here asserts them.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np

from agents.console import Parser, Progress, error, table, write_json
from fleet.controllers import FollowerController, LeaderController
from fleet.errors import TcrError
from fleet.formation import Slot
from fleet.mpc import QpData
from fleet.scenario import Scenario, load_scenario
from fleet.sim import controller_params, simulate

PROG = "tcr bench"
TARGETS = {
    "follower_median_us": 200.0,
    "follower_p99_us": 1000.0,
    "speedup_vs_cvxpy": 80.0,
    "sim_realtime_factor": 80.0,
}


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Benchmark the control step.",
               epilog="the runtime and devices have their own: tcr bench latency | fleet | lockstep | drivers (each with --help)")
    p.add_argument("--scenario", default="paper-case1-corrected", help="closed-loop run to take instances from")
    p.add_argument("--baseline", type=int, default=150, metavar="N", help="instances for the cvxpy baseline (0 = skip)")
    p.add_argument("--repeat", type=int, default=3, metavar="R", help="replays of the instances per controller")
    p.add_argument("--json", metavar="OUT", help="write the results as JSON ('-' for stdout)")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


@dataclass
class Stats:
    median: float
    p99: float
    n: int

    @classmethod
    def of(cls, xs: list[float] | np.ndarray) -> "Stats":
        a = np.asarray(xs, dtype=float)
        return cls(float(np.median(a)), float(np.percentile(a, 99)), int(a.size))

    def as_dict(self) -> dict[str, float | int]:
        return {"median": self.median, "p99": self.p99, "n": self.n}


def main(argv: list[str]) -> int:
    if argv and argv[0] in ("latency", "fleet"):  # the runtime benchmarks (agents/bench_fleet.py)
        from agents import bench_fleet

        return (bench_fleet.latency_main if argv[0] == "latency" else bench_fleet.fleet_main)(argv[1:])
    if argv and argv[0] == "lockstep":  # lock-step speed, clock windows side by side (agents/bench_lockstep.py)
        from agents import bench_lockstep

        return bench_lockstep.main(argv[1:])
    if argv and argv[0] == "drivers":  # the device side (agents/bench_drivers.py)
        from agents import bench_drivers

        return bench_drivers.main(argv[1:])
    args = build_parser().parse_args(argv)
    if args.baseline < 0 or args.repeat < 1:
        return error(PROG, "--baseline must be >= 0 and --repeat >= 1")
    try:
        sc = load_scenario(args.scenario)
    except TcrError as err:
        return error(PROG, str(err))
    if not sc.followers:
        return error(PROG, f"scenario {sc.name} has no follower to time")
    out = run(sc, args.baseline, args.repeat, quiet=args.quiet or args.json == "-")
    if args.json != "-":
        print(render(out))
    if args.json:
        write_json(args.json, out)
    return 0


def run(sc: Scenario, n_baseline: int, repeat: int, quiet: bool = False) -> dict:
    leader_id, follower = sc.leader.id, sc.followers[-1]
    inst: dict[str, list[tuple]] = {leader_id: [], follower.id: []}

    def rec(rid: str, k: int, inputs: tuple, cmd: object) -> None:
        if rid in inst:
            inst[rid].append(inputs)

    res = simulate(sc, progress=Progress(f"closed loop {sc.name}", quiet=quiet), record=rec)
    slot = Slot(follower.slot.rho_m, follower.slot.psi_rad, follower.slot.beta_rad)

    def make(role: str):
        if role == "leader":
            return LeaderController(controller_params(sc, "leader"))
        return FollowerController(controller_params(sc, "follower"), slot)

    parts: dict[str, dict] = {}
    for role, rid in (("leader", leader_id), ("follower", follower.id)):
        steps, solver, iters = [], [], []
        for _ in range(repeat):
            ctl = make(role)
            clock = time.perf_counter_ns
            for inputs in inst[rid]:
                t0 = clock()
                cmd = ctl.step(*inputs)
                steps.append((clock() - t0) / 1e3)
                solver.append(cmd.result.solve_time_s * 1e6)
                iters.append(cmd.result.iterations)
        parts[role] = {
            "id": rid,
            "step_us": Stats.of(steps).as_dict(),
            "solver_us": Stats.of(solver).as_dict(),
            "iterations": Stats.of(iters).as_dict(),
        }
    baseline = _baseline(make("follower"), inst[follower.id], n_baseline, quiet)
    # a second, plain run for the real-time factor (no recording hook)
    sim = simulate(sc)
    wall = sim.wall_s
    out = {
        "scenario": sc.name,
        "linearization": sc.mpc.linearization,
        "horizon": sc.mpc.horizon,
        "control_horizon": sc.mpc.control_horizon,
        "robots": len(sc.robot_ids),
        "leader": parts["leader"],
        "follower": parts["follower"],
        "baseline": baseline,
        "speedup_vs_cvxpy": (
            baseline["step_us"]["median"] / parts["follower"]["step_us"]["median"] if baseline else None
        ),
        "sim": {"simulated_s": sc.duration_s, "wall_s": wall, "realtime_factor": sc.duration_s / wall},
        "closed_loop_qp_failures": int(sum((~r.ok).sum() for r in res.robots)),
        "targets": TARGETS,
    }
    from agents import bench_drivers

    drv = bench_drivers.run(epochs=500, frames=3000)
    drv["robot_core_share_at_20hz"] = drv["core_share_at_20hz"] + bench_drivers.CONTROL_HZ * parts["follower"]["step_us"]["median"] / 1e6
    out["drivers"] = drv
    return out


def _baseline(ctl: FollowerController, instances: list[tuple], n: int, quiet: bool) -> dict | None:
    """The same QP built and solved with cvxpy on n instances spread over the run."""
    if n == 0:
        return None
    try:
        import cvxpy as cp
    except ImportError:
        return None
    solver = "CLARABEL" if "CLARABEL" in cp.installed_solvers() else None
    pick = set(np.linspace(0, len(instances) - 1, min(n, len(instances))).astype(int).tolist())
    times, diffs, gaps = [], [], []
    prog = Progress("cvxpy baseline", quiet=quiet)
    for i, inputs in enumerate(instances):
        cmd = ctl.step(*inputs)  # keeps our controller on the closed-loop sequence
        if i not in pick or not cmd.result.ok:
            continue
        qp = ctl.mpc.last_qp()
        t0 = time.perf_counter_ns()
        z = _solve_cvxpy(cp, qp, ctl, solver)
        times.append((time.perf_counter_ns() - t0) / 1e3)
        nd = qp.nz - 1
        ours = np.concatenate([cmd.result.du.ravel(), [cmd.result.slack]])
        diffs.append(float(np.abs(z[:nd] - ours[:nd]).max()))
        # the same objective, 0.5 z'Pz + q'z, at both solutions (du can differ along flat
        # directions of an ill-conditioned QP while the optimum is the same)
        j_ours, j_cvx = (0.5 * x @ qp.P @ x + qp.q @ x for x in (ours, z))
        gaps.append(float(abs(j_ours - j_cvx) / max(1.0, abs(j_cvx))))
        prog(len(times), len(pick))
    if not times:
        return None
    return {
        "tool": "cvxpy",
        "solver": solver or "cvxpy default",
        "step_us": Stats.of(times).as_dict(),
        "max_abs_du_diff": max(diffs),
        "median_abs_du_diff": float(np.median(diffs)),
        "max_rel_objective_gap": max(gaps),
        "median_rel_objective_gap": float(np.median(gaps)),
    }


def _solve_cvxpy(cp, qp: QpData, ctl: FollowerController, solver: str | None) -> np.ndarray:
    """min sum_i |xi(i)|_Q^2 + sum_l |du(l)|_R^2 + rho eps^2 over the same rows, built afresh."""
    s = ctl.mpc.settings
    nd = qp.nz - 1
    dU = cp.Variable(nd)
    eps = cp.Variable()
    qbar = np.tile(np.asarray(s.q, dtype=float), s.horizon)
    qbar[-s.nx :] *= s.terminal_weight
    rbar = np.tile(np.asarray(s.r, dtype=float), s.control_horizon)
    Y = qp.theta @ dU + qp.f
    cost = cp.sum_squares(cp.multiply(np.sqrt(qbar), Y)) + cp.sum_squares(cp.multiply(np.sqrt(rbar), dU))
    cost = cost + s.slack_weight * cp.square(eps)
    z = cp.hstack([dU, cp.reshape(eps, (1,), order="C")])
    cons = []
    lo_ok, hi_ok = np.isfinite(qp.l), np.isfinite(qp.u)
    if lo_ok.any():
        cons.append(qp.A[lo_ok] @ z >= qp.l[lo_ok])
    if hi_ok.any():
        cons.append(qp.A[hi_ok] @ z <= qp.u[hi_ok])
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=solver) if solver else prob.solve()
    if dU.value is None:
        return np.full(qp.nz, math.nan)
    return np.concatenate([dU.value, [float(eps.value)]])


def render(out: dict) -> str:
    rows = []
    for role in ("leader", "follower"):
        p = out[role]
        rows.append([f"{role} step ({p['id']})", p["step_us"]["median"], p["step_us"]["p99"], p["step_us"]["n"]])
        rows.append([f"{role} OSQP solve", p["solver_us"]["median"], p["solver_us"]["p99"], p["solver_us"]["n"]])
        rows.append([f"{role} OSQP iterations", p["iterations"]["median"], p["iterations"]["p99"], p["iterations"]["n"]])
    b = out["baseline"]
    if b:
        rows.append([f"follower QP in cvxpy ({b['solver']})", b["step_us"]["median"], b["step_us"]["p99"], b["step_us"]["n"]])
    t = out["targets"]
    f = out["follower"]["step_us"]
    lines = [
        f"scenario {out['scenario']} ({out['linearization']}), Np = {out['horizon']}, Nc = {out['control_horizon']}",
        table(["part", "median_us", "p99_us", "n"], rows),
        f"follower step: median {f['median']:.0f} us (target <= {t['follower_median_us']:.0f}),"
        f" p99 {f['p99']:.0f} us (target <= {t['follower_p99_us']:.0f})",
    ]
    if b:
        lines.append(
            f"speed-up over cvxpy per step: {out['speedup_vs_cvxpy']:.0f}x (target >= {t['speedup_vs_cvxpy']:.0f}x);"
            f" same QP: |du| differs by {b['median_abs_du_diff']:.1e} median, {b['max_abs_du_diff']:.1e} max;"
            f" objective by {b['median_rel_objective_gap']:.1e} median, {b['max_rel_objective_gap']:.1e} max (relative)"
        )
    else:
        lines.append("cvxpy baseline: skipped (pip install 'tcr-fleet[bench]' to run it)")
    sim = out["sim"]
    lines.append(
        f"whole simulation, {out['robots']} robots, {sim['simulated_s']:.0f} s: wall {sim['wall_s']:.2f} s,"
        f" {sim['realtime_factor']:.0f}x real time (target >= {t['sim_realtime_factor']:.0f}x)"
    )
    if out.get("drivers"):
        from agents import bench_drivers

        d = out["drivers"]
        lines += ["", "drivers (tcr bench drivers for more items):", bench_drivers.render(d),
                  f"one robot at 20 Hz, follower MPC step (median) + device side: {100 * d['robot_core_share_at_20hz']:.1f} % of one core here"]
    return "\n".join(lines)
