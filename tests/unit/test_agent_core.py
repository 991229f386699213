"""The agent's per-period decisions (agents/core.py), stepped with an explicit clock: no sockets."""

from __future__ import annotations

import math

import msgspec
import pytest

from agents.base import SimBase
from agents.core import AgentConfig, AgentCore
from fleet.planning import plan_from_scenario_leader
from fleet.scenario import load_scenario
from fleet.sim import controller_params
from protocols import messages as m

SC = load_scenario("paper-case1-corrected")
T = SC.period_s


def core(rid: str) -> AgentCore:
    return AgentCore(AgentConfig(rid, controller_params(SC, "leader"), controller_params(SC, "follower"), stale_after_s=3 * T))


def pose_msg(rid: str, seq: int, x: float, y: float, th: float, v: float = 0.3, w: float = 0.0) -> m.Pose:
    return m.Pose(robot_id=rid, seq=seq, stamp_ns=seq, x_m=x, y_m=y, theta_rad=th, v_mps=v, omega_radps=w)


def follower(slot_rho: float = 1.0) -> AgentCore:
    c = core("tcr-2")
    c.on_command(m.AssignFollower(cmd_id=1, parent_id="tcr-1", slot=m.Slot(rho_m=slot_rho, psi_rad=math.pi, beta_rad=0.0)))
    return c


def test_idle_robot_holds_still() -> None:
    c = core("tcr-9")
    rep = c.step(0.0, (0.0, 0.0, 0.0), (0.0, 0.0))
    assert (rep.mode, rep.v_mps, rep.omega_radps) == ("idle", 0.0, 0.0)


def test_follower_in_its_slot_keeps_the_leaders_speed() -> None:
    c = follower()
    c.step(0.0, (-1.0, 0.0, 0.0), (0.3, 0.0))  # applies the command (no parent pose yet: stops)
    for k in range(1, 20):
        c.on_parent_pose(pose_msg("tcr-1", k, 0.3 * k * T, 0.0, 0.0), arrival_s=k * T)
        rep = c.step(k * T, (0.3 * k * T - 1.0, 0.0, 0.0), (0.3, 0.0))
    assert rep.mode == "follower"
    assert rep.v_mps == pytest.approx(0.3, abs=1e-3) and rep.omega_radps == pytest.approx(0.0, abs=1e-3)
    assert rep.error == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_poses_of_other_robots_are_ignored() -> None:
    c = follower()
    c.step(0.0, (-1.0, 0.0, 0.0), (0.0, 0.0))
    c.on_parent_pose(pose_msg("tcr-7", 1, 0.0, 0.0, 0.0), arrival_s=0.0)
    assert c.parent_pose()[0] is None


@pytest.mark.parametrize("v0", [0.5, -0.5, 0.3])
def test_stale_parent_gives_a_controlled_stop_within_the_limits(v0: float) -> None:
    c = follower()
    c.step(0.0, (-1.0, 0.0, 0.0), (0.0, 0.0))
    c.on_parent_pose(pose_msg("tcr-1", 1, 0.0, 0.0, 0.0, v=v0), arrival_s=0.0)
    c.safety.out = (v0, 0.4)  # as if the robot was moving at v0 when its parent went silent
    lim = SC.limits
    prev = (v0, 0.4)
    modes = []
    for k in range(1, 40):
        now = 3 * T + k * T  # the last pose is older than 3 periods from the first step on
        rep = c.step(now, (0.0, 0.0, 0.0), prev)
        assert abs(rep.v_mps - prev[0]) <= lim.accel_mps2 * T + 1e-12  # decelerates within the limit
        assert abs(rep.omega_radps - prev[1]) <= lim.alpha_radps2 * T + 1e-12
        assert abs(rep.v_mps) <= abs(prev[0]) and abs(rep.omega_radps) <= abs(prev[1])  # never speeds up
        prev = (rep.v_mps, rep.omega_radps)
        modes.append(rep.mode)
    assert prev == (0.0, 0.0) and modes[-1] == "stopped" and "stopping" in modes
    assert "stale_parent" in c.all_faults()
    # fresh poses return: it follows again and the fault clears
    c.on_parent_pose(pose_msg("tcr-1", 2, 0.0, 0.0, 0.0), arrival_s=100.0)
    assert c.step(100.0, (-1.0, 0.0, 0.0), (0.0, 0.0)).mode == "follower"
    assert "stale_parent" not in c.all_faults()


def test_estop_latches_until_resume() -> None:
    c = follower()
    c.step(0.0, (-1.0, 0.0, 0.0), (0.0, 0.0))
    c.on_command(m.EStop(engaged=True, issued_by="op", stamp_ns=1))
    for k in range(1, 5):
        c.on_parent_pose(pose_msg("tcr-1", k, 0.0, 0.0, 0.0), arrival_s=k * T)
        rep = c.step(k * T, (-1.2, 0.0, 0.0), (0.0, 0.0))
        assert (rep.mode, rep.v_mps, rep.omega_radps) == ("estop", 0.0, 0.0)
    c.on_command(m.EStop(engaged=False, issued_by="op", stamp_ns=2))  # not a release: only Resume is
    assert c.step(6 * T, (-1.2, 0.0, 0.0), (0.0, 0.0)).mode == "estop"
    c.on_command(m.Resume(cmd_id=3))
    c.on_parent_pose(pose_msg("tcr-1", 9, 0.0, 0.0, 0.0), arrival_s=7 * T)
    assert c.step(7 * T, (-1.2, 0.0, 0.0), (0.0, 0.0)).mode == "follower"


def test_leader_drives_its_plan_and_replans() -> None:
    c = core("tcr-1")
    c.on_command(m.AssignLeader(cmd_id=1, plan=plan_from_scenario_leader(SC.leader, 7)))
    base = SimBase((0.0, 0.0, 0.0), controller_params(SC, "leader").limits)
    for k in range(100):
        rep = c.step(k * T, base.pose(), base.applied())
        base.command(rep.v_mps, rep.omega_radps)
        base.advance(T)
    assert rep.mode == "leader" and c.plan_id == 7
    assert base.pose()[0] > 1.0 and abs(base.pose()[1]) < 1e-6
    assert max(abs(e) for e in rep.error) < 0.02
    c.on_command(m.ReplacePlan(cmd_id=2, plan=m.Plan(plan_id=8, start_pose=base.pose(), path=m.LinePath(goal_xy=(3.0, 0.0)),
                                                     speed=m.TrapezoidSpeed(cruise_mps=0.1, accel_mps2=1.5))))
    rep = c.step(100 * T, base.pose(), base.applied())
    assert c.plan_id == 8 and rep.mode == "leader"
    assert c.commands_received == {"AssignLeader": 1, "ReplacePlan": 1}


def test_stop_command_stops_and_resume_releases() -> None:
    c = core("tcr-1")
    c.on_command(m.AssignLeader(cmd_id=1, plan=plan_from_scenario_leader(SC.leader, 1)))
    for k in range(30):
        rep = c.step(k * T, (0.3 * k * T, 0.0, 0.0), (rep.v_mps, 0.0) if k else (0.0, 0.0))
    c.on_command(m.Stop(cmd_id=2))
    seen = [c.step((30 + k) * T, (1.0, 0.0, 0.0), (0.0, 0.0)).v_mps for k in range(20)]
    assert seen[-1] == 0.0 and all(b <= a for a, b in zip(seen, seen[1:]))
    c.on_command(m.Resume(cmd_id=3))
    assert c.step(60 * T, (1.0, 0.0, 0.0), (0.0, 0.0)).mode == "leader"


def test_a_restarted_parent_is_followed_again_once_the_old_pose_is_stale() -> None:
    c = follower()
    c.step(0.0, (-1.0, 0.0, 0.0), (0.0, 0.0))
    c.on_parent_pose(pose_msg("tcr-1", 500, 0.0, 0.0, 0.0), arrival_s=0.0)
    c.on_parent_pose(pose_msg("tcr-1", 3, 9.0, 9.0, 0.0), arrival_s=T)  # an old or replayed one: ignored
    assert c.parent_pose()[0].seq == 500
    c.on_parent_pose(pose_msg("tcr-1", 1, 0.1, 0.0, 0.0), arrival_s=1.0)  # restarted, counting from 1
    assert c.parent_pose()[0].seq == 1
    assert c.step(1.0, (-0.9, 0.0, 0.0), (0.0, 0.0)).mode == "follower"


# --- a robot on real devices: the own pose's quality and the base's faults --------------------


def test_no_placement_without_a_good_fix() -> None:
    c = core("tcr-2")
    c.step(0.0, (0.0, 0.0, 0.0), (0.0, 0.0), pose_ok=False)
    c.on_command(m.AssignFollower(cmd_id=1, parent_id="tcr-1", slot=m.Slot(rho_m=1.0, psi_rad=math.pi, beta_rad=0.0)))
    rep = c.step(T, (0.0, 0.0, 0.0), (0.0, 0.0), pose_ok=False)
    assert c.role == "none" and rep.mode == "idle"
    assert c.commands_refused == {"AssignFollower": 1} and "refused_no_fix" in c.all_faults()
    # the supervisor asks again once the fix is good: taken
    c.step(2 * T, (0.0, 0.0, 0.0), (0.0, 0.0), pose_ok=True)
    c.on_command(m.AssignFollower(cmd_id=2, parent_id="tcr-1", slot=m.Slot(rho_m=1.0, psi_rad=math.pi, beta_rad=0.0)))
    c.step(3 * T, (0.0, 0.0, 0.0), (0.0, 0.0), pose_ok=True)
    assert c.role == "follower" and "refused_no_fix" not in c.all_faults()


def test_a_lost_fix_mid_run_stops_within_the_limits_and_the_run_goes_on_when_it_returns() -> None:
    c = follower()
    c.step(0.0, (-1.0, 0.0, 0.0), (0.0, 0.0))
    c.safety.out = (0.5, 0.0)
    prev, k = (0.5, 0.0), 1
    while prev != (0.0, 0.0):
        c.on_parent_pose(pose_msg("tcr-1", k, 0.0, 0.0, 0.0), arrival_s=k * T)
        rep = c.step(k * T, (-1.0, 0.0, 0.0), prev, pose_ok=False)
        assert rep.mode in ("stopping", "stopped")
        assert abs(rep.v_mps - prev[0]) <= SC.limits.accel_mps2 * T + 1e-12
        prev, k = (rep.v_mps, rep.omega_radps), k + 1
    assert "pose_not_ok" in c.all_faults() and c.role == "follower"
    assert k - 1 <= math.ceil(0.5 / (SC.limits.accel_mps2 * T))
    c.on_parent_pose(pose_msg("tcr-1", k, 0.0, 0.0, 0.0), arrival_s=k * T)
    assert c.step(k * T, (-1.0, 0.0, 0.0), (0.0, 0.0), pose_ok=True).mode == "follower"
    assert "pose_not_ok" not in c.all_faults()


def test_a_base_fallen_to_passive_latches_until_resume() -> None:
    c = follower()
    c.apply_pending()
    c.on_parent_pose(pose_msg("tcr-1", 1, 0.0, 0.0, 0.0), arrival_s=0.0)
    assert c.step(0.0, (-1.0, 0.0, 0.0), (0.0, 0.0)).mode == "follower"
    rep = c.step(T, (-1.0, 0.0, 0.0), (0.0, 0.0), base_faults={"passive"})
    assert (rep.mode, rep.v_mps, rep.omega_radps) == ("stopped", 0.0, 0.0)
    assert "base_passive" in c.all_faults()
    # the base recovered by itself: still latched, nothing moves
    c.on_parent_pose(pose_msg("tcr-1", 2, 0.0, 0.0, 0.0), arrival_s=2 * T)
    assert c.step(2 * T, (-1.0, 0.0, 0.0), (0.0, 0.0)).mode == "stopped"
    c.on_command(m.Resume(cmd_id=9))
    assert c.step(2 * T, (-1.0, 0.0, 0.0), (0.0, 0.0)).mode == "follower"
    assert "base_passive" not in c.all_faults()


@pytest.mark.parametrize("skew_s", [5.0, -5.0])
def test_a_parent_clock_5_s_off_changes_nothing_in_staleness(skew_s: float) -> None:
    """Staleness is the arrival time on the receiver's clock; the sender's stamp is never used."""
    runs = []
    for skew in (0.0, skew_s):
        c = follower()
        c.apply_pending()
        out = []
        for k in range(1, 30):
            if k < 15 or k > 22:  # the parent goes quiet for 8 periods in the middle
                p = pose_msg("tcr-1", k, 0.3 * k * T, 0.0, 0.0)
                c.on_parent_pose(msgspec.structs.replace(p, stamp_ns=max(0, p.stamp_ns + int((skew + 10.0) * 1e9))), arrival_s=k * T)
            rep = c.step(k * T, (0.3 * k * T - 1.0, 0.0, 0.0), (0.3, 0.0))
            out.append((rep.mode, rep.v_mps, rep.omega_radps, rep.parent_age_s))
        runs.append(out)
    assert runs[0] == runs[1]
    assert ("stopping" in [r[0] for r in runs[0]]) and runs[0][-1][0] == "follower"


def test_a_dead_parent_stops_its_follower_at_once() -> None:
    c = follower()
    c.apply_pending()
    c.on_parent_pose(pose_msg("tcr-1", 1, 0.0, 0.0, 0.0), arrival_s=0.0)
    assert c.step(0.0, (-1.0, 0.0, 0.0), (0.3, 0.0)).mode == "follower"
    c.on_parent_lost("tcr-1")  # its liveliness token went away: no waiting for the pose to age
    assert c.step(T, (-1.0, 0.0, 0.0), (0.3, 0.0)).mode in ("stopping", "stopped")
    assert "stale_parent" in c.all_faults()
