"""Metrics of a simulated (or recorded) run: settling, errors, limits, separation, timing.

settle_s: the first time after which |rho - rho_d| < 0.02 m and |psi - psi_d| < 0.02 rad hold to
the end (followers); for the leader, |position error| < 0.02 m and |heading error| < 0.02 rad.
min_separation_m: the smallest centre distance over all pairs and samples minus twice the radius.
bound_violations: periods whose QP solution put the command outside the input box by more than
1e-3 (ten times OSQP's tolerance, so solver rounding is not counted while a formulation error,
e.g. a box taken against the wrong reference input, is); the command applied is always the
solution projected into the box.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fleet.sim import RobotTrace, SimResult

SETTLE_RHO_M = 0.02
SETTLE_PSI_RAD = 0.02
BOUND_TOL = 1e-3


def settle_time(t: np.ndarray, inside: np.ndarray) -> float | None:
    """First time after which `inside` holds to the end; None if it does not hold at the end."""
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(t[0]) if outside.size == 0 else float(t[outside[-1] + 1])


def robot_settle_s(t: np.ndarray, tr: RobotTrace) -> float | None:
    e = tr.error
    if tr.role == "follower":
        inside = (np.abs(e[:, 0]) < SETTLE_RHO_M) & (np.abs(e[:, 1]) < SETTLE_PSI_RAD)
    else:
        inside = (np.hypot(e[:, 0], e[:, 1]) < SETTLE_RHO_M) & (np.abs(e[:, 2]) < SETTLE_PSI_RAD)
    return settle_time(t, inside)


def bound_violations(tr: RobotTrace, res: SimResult) -> int:
    lim = res.limits
    v, w = tr.raw[:, 0], tr.raw[:, 1]
    bad = (
        (v < lim.v_min - BOUND_TOL)
        | (v > lim.v_max + BOUND_TOL)
        | (w < lim.w_min - BOUND_TOL)
        | (w > lim.w_max + BOUND_TOL)
    )
    return int(bad.sum())


def min_separation(res: SimResult) -> float:
    """Smallest centre distance over all pairs and samples minus 2 R (inf for one robot)."""
    P = np.stack([r.pose[:, :2] for r in res.robots], axis=1)  # (n+1, N, 2)
    N = P.shape[1]
    if N < 2:
        return float("inf")
    i, j = np.triu_indices(N, 1)
    d = np.linalg.norm(P[:, i] - P[:, j], axis=2)
    return float(d.min() - 2.0 * res.scenario.robot_radius_m)


def summary(res: SimResult) -> dict[str, Any]:
    """The --json contract of `tcr sim` (README: keys other tools read)."""
    robots = []
    steps = np.concatenate([r.step_us for r in res.robots])
    for tr in res.robots:
        e = tr.error[-1]
        entry: dict[str, Any] = {
            "id": tr.id,
            "role": tr.role,
            "parent": tr.parent,
            "settle_s": robot_settle_s(res.t, tr),
            "final_error": None,
            "max_abs_v_mps": float(np.abs(tr.u[:, 0]).max()) if len(tr.u) else 0.0,
            "max_abs_omega_radps": float(np.abs(tr.u[:, 1]).max()) if len(tr.u) else 0.0,
            "bound_violations": bound_violations(tr, res),
            "qp_failures": int((~tr.ok).sum()),
        }
        if tr.role == "follower":
            entry["final_error"] = {"rho_m": float(e[0]), "psi_rad": float(e[1]), "beta_rad": float(e[2])}
        else:
            entry["final_tracking_error"] = {"x_m": float(e[0]), "y_m": float(e[1]), "theta_rad": float(e[2])}
        robots.append(entry)
    sep = min_separation(res)
    return {
        "scenario": res.scenario.name,
        "duration_s": float(res.t[-1]),
        "linearization": res.scenario.mpc.linearization,
        "robots": robots,
        "min_separation_m": sep if np.isfinite(sep) else None,
        "step_us": {
            "median": float(np.median(steps)),
            "p99": float(np.percentile(steps, 99)),
        },
        "wall_s": res.wall_s,
        "realtime_factor": float(res.t[-1] / res.wall_s) if res.wall_s > 0 else None,
    }
