"""`tcr plot RUN.mcap|SIM_DIR --out DIR`: the paper-style figures of a run.

The figures are those of ``tcr sim --plot`` (:func:`agents.plots.write_plots`: trajectories,
velocities, leader tracking errors, formation errors), drawn from

- a recording of ``tcr record`` (MCAP, finished or cut short): the poses of every robot are put
  on one time grid of the control period (linear interpolation between recorded poses; a robot
  is drawn from its first to its last pose, its v and w are the applied velocities its poses
  carry, 0 outside that span). Who followed whom in which slot, and when, comes from the
  recorded commands (AssignFollower, AssignLeader, ReplacePlan, Release: from their arrival at
  the recorder), and from the statuses before a robot's first recorded command. A follower's
  errors are computed from the poses (:func:`fleet.formation.formation_state` of its parent's
  pose and its own, against the slot it held at that time; gaps where it had none); the
  leader's reference is rebuilt from its recorded plans (each until the next replaced it); its
  tracking errors are those its statuses reported (a few Hz, interpolated). t = 0 is the
  recording's first message.
- a folder written by ``tcr sim --csv DIR`` (:mod:`agents.export`): every column is used as it
  is; a follower's parent is the robot whose pose reproduces its recorded (rho, psi, beta), and
  its slot is that state minus its error. The leader's reference is what the CSV holds (sampled
  at the run's steps), so for a run that ends before the plan does, only the part up to the end
  is drawn (``tcr sim --plot`` draws the whole plan); otherwise the figures are the same files.

Neither source holds the input limits or the footprint radius: they come from ``--scenario``
(default: the scenario agents use when given none), as does the control period of the grid.
"""

from __future__ import annotations

import argparse
import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from agents.console import Parser, error, report_written
from agents.export import FOLLOWER_COLUMNS, LEADER_COLUMNS
from agents.recording import Recording, read_recording
from fleet.errors import TcrError
from fleet.formation import Slot, formation_error, formation_state
from fleet.kinematics import wrap_angles
from fleet.planning import reference_from_plan
from fleet.reference import ReferenceTrajectory
from fleet.scenario import Scenario, load_scenario
from fleet.sim import RobotTrace, SimResult, limits_of
from protocols import messages as m

PROG = "tcr plot"
DEFAULT_SCENARIO = "paper-case1-corrected"  # what `tcr agent` uses without --scenario
STATUS_GAP_S = 1.0  # leader errors are not interpolated across a longer gap between statuses


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog=PROG, description="Draw the paper-style figures of a recording or of a tcr sim --csv folder.")
    p.add_argument("source", metavar="RUN.mcap|SIM_DIR", help="a tcr record file, or a folder of tcr sim --csv")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the PNG files")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO,
                   help=f"limits, footprint radius and control period to draw with (default {DEFAULT_SCENARIO})")
    p.add_argument("--title", default=None, help="name in the figure titles (default: the fleet or folder name)")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        from agents.plots import require_matplotlib, write_plots

        require_matplotlib()
        sc = load_scenario(args.scenario)
        src = Path(args.source)
        if src.is_dir():
            res = result_from_csv_dir(src, sc, args.title)
        elif src.is_file():
            res = result_from_recording(read_recording(src), sc, args.title)
        else:
            raise TcrError(f"{src}: no such file or folder")
        written = write_plots(res, Path(args.out))
    except (TcrError, OSError) as err:
        return error(PROG, str(err))
    return report_written(written)


# ------------------------------------------------------------------------------ from a recording


@dataclass(frozen=True)
class RoleSpan:
    """From ``t_s`` on (until the robot's next RoleSpan): ``role`` with ``parent`` and ``slot``
    (a follower) or ``plan`` (a leader; None when only a status told)."""

    t_s: float
    role: str
    parent: str | None = None
    slot: m.Slot | None = None
    plan: m.Plan | None = None


def role_timeline(rec: Recording, when: Callable[[float], float] = float) -> dict[str, list[RoleSpan]]:
    """Each robot's roles over the recording: its commands, and its statuses before the first
    of them (a recorder started after the placement still knows who follows whom). ``when``
    maps a log time (s) to the figure's time (lock-step runs: the tick time)."""
    out: dict[str, list[RoleSpan]] = {}
    for rid in rec.robots:
        cmds = rec.commands.get(rid, [])
        first_cmd = cmds[0][0] if cmds else math.inf
        spans: list[RoleSpan] = []
        last_key = None
        for t, st in rec.statuses.get(rid, []):
            if t >= first_cmd:
                break
            key = (st.role, st.parent_id, st.slot, st.plan_id)
            if key != last_key:
                spans.append(RoleSpan(when(t), st.role, st.parent_id if st.role == "follower" else None,
                                      st.slot if st.role == "follower" else None))
                last_key = key
        for t, cmd in cmds:
            match cmd:
                case m.AssignFollower(parent_id=parent, slot=slot):
                    spans.append(RoleSpan(when(t), "follower", parent, slot))
                case m.AssignLeader(plan=plan) | m.ReplacePlan(plan=plan):
                    spans.append(RoleSpan(when(t), "leader", plan=plan))
                case m.Release():
                    spans.append(RoleSpan(when(t), "none"))
                case _:  # Stop / Resume keep the role
                    pass
        out[rid] = spans
    return out


def _active(spans: list[RoleSpan], t: np.ndarray) -> np.ndarray:
    """Index of the span in force at each time (-1 before the first)."""
    starts = np.array([s.t_s for s in spans], dtype=float)
    return np.searchsorted(starts, t, side="right") - 1 if len(spans) else np.full(len(t), -1)


def _grid_pose(t: np.ndarray, ts: np.ndarray, x: np.ndarray, y: np.ndarray, th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses at times t (linear interpolation, theta unwrapped; held outside the recorded span)
    and a mask of the times inside the span."""
    pose = np.column_stack([np.interp(t, ts, x), np.interp(t, ts, y), np.interp(t, ts, np.unwrap(th))])
    return pose, (t >= ts[0] - 1e-9) & (t <= ts[-1] + 1e-9)


def result_from_recording(rec: Recording, sc: Scenario, title: str | None = None) -> SimResult:
    """The recording as a :class:`fleet.sim.SimResult` on a grid of ``sc.period_s`` (see the
    module doc), ready for :func:`agents.plots.write_plots`."""
    T = float(sc.period_s)
    posed = {rid: ps for rid, ps in rec.poses.items() if len(ps)}
    if not posed:
        raise TcrError(f"{rec.path}: no poses recorded")
    lockstep = all(bool((ps.tick >= 0).all()) for ps in posed.values())
    when: Callable[[float], float] = float
    if lockstep:  # the tick's time; other messages placed by their arrival between poses
        log = np.concatenate([ps.t_s for ps in posed.values()])
        tick_t = np.concatenate([ps.tick * T for ps in posed.values()])
        o = np.argsort(log, kind="stable")
        log, tick_t = log[o], np.maximum.accumulate(tick_t[o])
        when = lambda x: float(np.interp(x, log, tick_t))  # noqa: E731
    times = {rid: (ps.tick * T if lockstep else ps.t_s) for rid, ps in posed.items()}
    t0 = min(float(ts.min()) for ts in times.values())
    # the grid ends where every robot still has poses (a recording stops between two robots'
    # publications: a longer grid would leave the last sample of some robot outside its span)
    t1 = max(t0, min(float(ts.max()) for ts in times.values()))
    n = max(1, int(math.floor((t1 - t0) / T + 1e-9)))
    t = t0 + np.arange(n + 1) * T
    timeline = role_timeline(rec, when)
    pose: dict[str, np.ndarray] = {}
    inside: dict[str, np.ndarray] = {}
    order: dict[str, np.ndarray] = {}
    for rid, ps in posed.items():
        o = order[rid] = np.argsort(times[rid], kind="stable")
        pose[rid], inside[rid] = _grid_pose(t, times[rid][o], ps.x_m[o], ps.y_m[o], ps.theta_rad[o])
    active = {rid: _active(timeline.get(rid, []), t) for rid in posed}

    def role_at(rid: str) -> list[str]:
        spans = timeline.get(rid, [])
        return ["" if i < 0 else spans[i].role for i in active[rid]]

    lead_time = {rid: sum(r == "leader" for r in role_at(rid)) for rid in posed}
    leader = max(sorted(lead_time), key=lambda r: lead_time[r]) if lead_time else None
    if leader is None or lead_time[leader] == 0:
        raise TcrError(f"{rec.path}: no leader among the robots with poses (no AssignLeader or ReplacePlan "
                       "command and no status with role leader recorded)")
    traces = []
    for rid in [leader, *sorted(r for r in posed if r != leader)]:
        spans = timeline.get(rid, [])
        roles = {s.role for s in spans}
        role = "leader" if rid == leader else "follower" if "follower" in roles else "leader" if "leader" in roles else "none"
        ps, o = posed[rid], order[rid]
        ts, vw = times[rid][o], np.column_stack([ps.v_mps[o], ps.omega_radps[o]])
        # a pose carries what the base applied over the period before it: the input from t_k on
        # is the next pose's
        j = np.searchsorted(ts, t[:-1] + 1e-9, side="right")
        u = np.where((inside[rid][:-1] & (j < len(ts)))[:, None], vw[np.clip(j, 0, len(ts) - 1)], 0.0)
        err = np.full((n + 1, 3), np.nan)
        state = None
        parents: list[str] = []
        slot = None
        if role == "follower":
            state = np.full((n + 1, 3), np.nan)
            for k, i in enumerate(active[rid]):
                sp = spans[i] if i >= 0 else None
                if sp is None or sp.role != "follower" or sp.parent not in pose or sp.slot is None:
                    continue
                if sp.parent not in parents:
                    parents.append(sp.parent)
                slot = Slot(sp.slot.rho_m, sp.slot.psi_rad, sp.slot.beta_rad)
                if not (inside[rid][k] and inside[sp.parent][k]):
                    continue
                st = formation_state(tuple(pose[sp.parent][k]), tuple(pose[rid][k]))
                state[k] = st
                err[k] = formation_error(st, slot)
        elif rid == leader and lockstep:
            err = _leader_errors_from_plans(spans, active[rid], pose[rid], t, T)
        elif rid == leader:
            err = _leader_errors(rec, rid, t, role_at(rid))
        traces.append(RobotTrace(
            id=rid, role=role, parent=", ".join(parents) or None, slot=slot, pose=pose[rid], u=u,
            raw=np.zeros((0, 2)), error=err, ok=np.zeros(0, bool), iterations=np.zeros(0, int),
            step_us=np.zeros(0), slack=np.zeros(0), formation=state,
        ))
    ref = _reference(timeline.get(leader, []), pose[leader][0], T)
    name = title or rec.fleet or rec.path.stem
    scen = msgspec.structs.replace(sc, name=name)
    return SimResult(scenario=scen, t=t, robots=traces, reference=ref, wall_s=0.0, limits=limits_of(sc))


def _leader_errors(rec: Recording, rid: str, t: np.ndarray, roles: list[str]) -> np.ndarray:
    """The tracking errors the leader's statuses reported, interpolated between statuses no more
    than STATUS_GAP_S apart, where it was the leader; NaN elsewhere."""
    rows = [(ts, st.error) for ts, st in rec.statuses.get(rid, []) if st.role == "leader" and st.error is not None]
    out = np.full((len(t), 3), np.nan)
    if not rows:
        return out
    te = np.array([r[0] for r in rows])
    E = np.array([r[1] for r in rows], dtype=float)
    j = np.searchsorted(te, t, side="right")  # te[j-1] <= t < te[j]
    has_prev, has_next = j >= 1, j < len(te)
    ok = np.zeros(len(t), bool)
    both = has_prev & has_next
    ok[both] = te[j[both]] - te[j[both] - 1] <= STATUS_GAP_S
    ok |= has_prev & ~has_next & (t <= te[-1] + 1e-9)  # exactly at the last status
    ok &= np.array(roles) == "leader"
    for c in range(3):
        out[:, c] = np.where(ok, np.interp(t, te, E[:, c]), np.nan)
    return out


def _leader_errors_from_plans(spans: list[RoleSpan], active: np.ndarray, pose: np.ndarray, t: np.ndarray, T: float) -> np.ndarray:
    """Lock-step: pose minus the plan's reference at the steps since the plan arrived (exact: the
    leader steps its plan once per tick, as in tcr sim); NaN where it had no plan."""
    out = np.full((len(t), 3), np.nan)
    refs: dict[int, ReferenceTrajectory] = {}
    for k, i in enumerate(active):
        sp = spans[i] if i >= 0 else None
        if sp is None or sp.role != "leader" or sp.plan is None:
            continue
        ref = refs.get(i)
        if ref is None:
            ref = refs[i] = reference_from_plan(sp.plan, T)
        xr, yr, thr, _, _ = ref.at(int(round((t[k] - sp.t_s) / T)))
        out[k] = (pose[k, 0] - xr, pose[k, 1] - yr, float(wrap_angles(pose[k, 2] - thr)))
    return out


def _reference(spans: list[RoleSpan], first_pose: np.ndarray, T: float) -> ReferenceTrajectory:
    """The leader's references back to back: each recorded plan from its arrival until the next
    one replaced it (the last one whole). No plan recorded: the leader's first pose, held."""
    plans = [(s.t_s, s.plan) for s in spans if s.role == "leader" and s.plan is not None]
    if not plans:
        return ReferenceTrajectory.hold(tuple(float(v) for v in first_pose), T)
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("t", "s", "x", "y", "theta", "v", "omega", "kappa")}
    for i, (tc, plan) in enumerate(plans):
        ref = reference_from_plan(plan, T)
        k = len(ref) if i + 1 == len(plans) else min(len(ref), int(math.ceil((plans[i + 1][0] - tc) / T)) + 1)
        k = max(1, k)
        cols["t"].append(tc + ref.t[:k])
        for name in ("s", "x", "y", "theta", "v", "omega", "kappa"):
            cols[name].append(getattr(ref, name)[:k])
    cat = {k: np.concatenate(v) for k, v in cols.items()}
    return ReferenceTrajectory(T, cat["t"], cat["s"], cat["x"], cat["y"], cat["theta"], cat["v"], cat["omega"], cat["kappa"])


# ------------------------------------------------------------------------------ from tcr sim --csv


def _read_csv(path: Path) -> tuple[str, np.ndarray]:
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    header = tuple(rows[0]) if rows else ()
    if header == LEADER_COLUMNS:
        role = "leader"
    elif header == FOLLOWER_COLUMNS:
        role = "follower"
    else:
        raise TcrError(f"{path}: line 1: expected the header of tcr sim --csv ({', '.join(LEADER_COLUMNS[:6])}, ...), "
                       f"got {', '.join(header[:8]) or 'nothing'}")
    data = []
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise TcrError(f"{path}: line {i}: expected {len(header)} values, got {len(row)}")
        try:
            vals = [float(c) for c in row]
        except ValueError:
            bad = next(c for c in row if not _is_float(c))
            raise TcrError(f"{path}: line {i}: not a number: {bad[:40]!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise TcrError(f"{path}: line {i}: not a finite number")
        data.append(vals)
    if not data:
        raise TcrError(f"{path}: no samples")
    return role, np.array(data, dtype=float)


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _states(parent: np.ndarray, follower: np.ndarray) -> np.ndarray:
    """formation_state for every row at once (see fleet.formation)."""
    dx, dy = parent[:, 0] - follower[:, 0], parent[:, 1] - follower[:, 1]
    return np.column_stack([np.hypot(dx, dy), wrap_angles(np.arctan2(dy, dx) - parent[:, 2] + np.pi),
                            wrap_angles(parent[:, 2] - follower[:, 2])])


def result_from_csv_dir(folder: Path, sc: Scenario, title: str | None = None) -> SimResult:
    """The CSV files of ``tcr sim --csv`` as a :class:`fleet.sim.SimResult` (see the module doc)."""
    files = sorted(folder.glob("*.csv"))
    if not files:
        raise TcrError(f"{folder}: no CSV files (expected the <robot>.csv files of tcr sim --csv)")
    tables = {f.stem: _read_csv(f) for f in files}
    leaders = [rid for rid, (role, _) in tables.items() if role == "leader"]
    if len(leaders) != 1:
        raise TcrError(f"{folder}: expected one leader file (with x_ref_m), found {len(leaders)}")
    leader = leaders[0]
    t = tables[leader][1][:, 0]
    for rid, (_, a) in tables.items():
        if len(a) != len(t) or not np.array_equal(a[:, 0], t):
            raise TcrError(f"{folder / (rid + '.csv')}: t_s: not the leader's sample times")
    poses = {rid: a[:, 1:4] for rid, (_, a) in tables.items()}
    traces = []
    for rid in [leader, *sorted(r for r in tables if r != leader)]:
        role, a = tables[rid]
        u = a[:-1, 4:6].copy()
        parent = slot = state = None
        if role == "follower":
            state = a[:, 6:9]
            parent = _parent_of(rid, state, poses, folder)
            e = a[0, 9:12]
            slot = Slot(float(state[0, 0] - e[0]), float(wrap_angles(state[0, 1] - e[1])), float(wrap_angles(state[0, 2] - e[2])))
        traces.append(RobotTrace(
            id=rid, role=role, parent=parent, slot=slot, pose=a[:, 1:4], u=u, raw=np.zeros((0, 2)),
            error=a[:, 9:12], ok=np.zeros(0, bool), iterations=np.zeros(0, int), step_us=np.zeros(0),
            slack=np.zeros(0), formation=state,
        ))
    la = tables[leader][1]
    unknown = np.full(len(t), np.nan)  # s, v, omega, kappa of the reference: not in the CSV (not drawn)
    period = float(t[1] - t[0]) if len(t) > 1 else float(sc.period_s)
    ref = ReferenceTrajectory(period, t, unknown, la[:, 6], la[:, 7], la[:, 8], unknown, unknown, unknown)
    scen = msgspec.structs.replace(sc, name=title or folder.name)
    return SimResult(scenario=scen, t=t, robots=traces, reference=ref, wall_s=0.0, limits=limits_of(sc))


def _parent_of(rid: str, state: np.ndarray, poses: dict[str, np.ndarray], folder: Path) -> str:
    best, best_d = None, math.inf
    for cand, p in poses.items():
        if cand == rid:
            continue
        s = _states(p, poses[rid])
        d = float(np.max(np.abs(np.column_stack([s[:, 0] - state[:, 0], wrap_angles(s[:, 1:] - state[:, 1:])]))))
        if d < best_d:
            best, best_d = cand, d
    if best is None or best_d > 1e-6:
        raise TcrError(f"{folder / (rid + '.csv')}: rho_m, psi_rad, beta_rad match no other robot's pose: cannot tell its parent")
    return best
