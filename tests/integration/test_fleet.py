"""The distributed runtime end to end: real agent processes over Zenoh on loopback."""

from __future__ import annotations

import csv
import math
import os
import signal
from pathlib import Path

import pytest
from zenoh import Selector

from fleet.scenario import load_scenario
from fleet.sim import simulate
from protocols import codec, keys
from protocols import messages as m
from tests.integration.conftest import LoopbackFleet, scenario_text, until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

CASE1 = [("tcr-1", ""), ("tcr-2", ""), ("tcr-3", "")]


def settled(f: LoopbackFleet, rids: list[str], band: float = 0.02) -> bool:
    robots = f.status().get("robots", {})
    for rid in rids:
        e = robots.get(rid, {}).get("error")
        if robots.get(rid, {}).get("role") != "follower" or not e or abs(e[0]) >= band or abs(e[1]) >= band:
            return False
    return True


def test_placement_with_three_agents_converges_and_status_tells_the_truth(fleet: LoopbackFleet) -> None:
    fleet.up(CASE1, "paper-case1-corrected")
    rep = fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("paper-case1-corrected")))
    assert rep.ok, rep.message
    until("both followers inside the settling band", lambda: settled(fleet, ["tcr-2", "tcr-3"]), 40.0, 0.25)
    st = fleet.status()
    assert st["formation"]["leader"] == "tcr-1" and st["formation"]["phase"] == "place"
    for rid, parent, rho in (("tcr-2", "tcr-1", 1.0), ("tcr-3", "tcr-1", 2.0)):
        r = st["robots"][rid]
        assert (r["role"], r["parent_id"], r["slot"]["rho_m"], r["mode"]) == ("follower", parent, rho, "follower")
        # the status pose is the pose the robot publishes
        p = fleet.last_pose(rid)
        assert p is not None and abs(r["x_m"] - p.x_m) < 0.2
    assert st["robots"]["tcr-1"]["role"] == "leader"
    # once every robot stands on its target, the supervisor writes the as-placed report
    reports = until("the as-placed report", lambda: fleet.status()["reports"], 60.0, 0.25)
    rows = list(csv.DictReader(Path(reports[0]["csv"]).read_text().splitlines()))
    assert [r["robot_id"] for r in rows] == ["tcr-1", "tcr-2", "tcr-3"]
    assert all(float(r["deviation_m"]) <= 0.05 and r["fix_quality"] == "sim" for r in rows), rows
    assert Path(reports[0]["md"]).read_text().startswith("# As placed: paper-case1-corrected")


def test_join_mid_placement_replans_the_leader_only(fleet: LoopbackFleet) -> None:
    fleet.up(CASE1, "demo-place")
    assert fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("demo-place"))).ok
    until("the leader moving", lambda: (p := fleet.last_pose("tcr-1")) is not None and p.x_m > 0.3, 20.0)
    fleet.agent("tcr-4", "demo-place", "--pose=-3,0,0")
    until("tcr-4 joined", lambda: "tcr-4" in (fleet.status().get("formation") or {}).get("joined", []), 20.0)
    try:
        until("everyone settled, newcomer included", lambda: settled(fleet, ["tcr-2", "tcr-3", "tcr-4"]), 90.0, 0.25)
    except AssertionError:
        for r in ("tcr-1", "tcr-2", "tcr-3", "tcr-4"):
            st = fleet.robot(r)
            print("DBG", r, st.get("mode"), st.get("error"), st.get("faults"), st.get("x_m"), st.get("y_m"))
        raise
    sent = fleet.status()["commands_sent"]
    # the followers already in the formation received nothing new: literally one command each
    assert sent["tcr-2"] == {"place/AssignFollower": 1}
    assert sent["tcr-3"] == {"place/AssignFollower": 1}
    assert sent["tcr-1"] == {"place/AssignLeader": 1, "join/ReplacePlan": 1}
    assert sent["tcr-4"] == {"join/AssignFollower": 1}
    robots = fleet.status()["robots"]
    assert robots["tcr-2"]["commands_received"] == {"AssignFollower": 1}
    assert robots["tcr-3"]["commands_received"] == {"AssignFollower": 1}



def test_a_join_too_late_to_catch_up_waits_and_drives_in_once_the_formation_stands(fleet: LoopbackFleet) -> None:
    """A newcomer 3.5 m from where its slot will be, with 2 m of the leader's path left, cannot
    catch that slot before the leader stops (following a stopped leader leaves it off its slot):
    it is deferred, gets nothing until the formation stands, then drives in on its own plan.
    The leader's plan is not touched; the followers receive nothing."""
    fleet.up(CASE1, "demo-place")
    assert fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("demo-place"))).ok
    until("the leader 2 m before its end", lambda: (p := fleet.last_pose("tcr-1")) is not None and p.x_m > 10.3, 60.0)
    fleet.agent("tcr-4", "demo-place", "--pose=6.3,0,0")
    until("tcr-4 deferred", lambda: "tcr-4" in (fleet.status().get("formation") or {}).get("deferred", []), 20.0)
    assert "tcr-4" not in fleet.status()["commands_sent"]
    until("tcr-4 on its way", lambda: "tcr-4" in (fleet.status().get("formation") or {}).get("approaching", []), 30.0)
    until("tcr-4 following", lambda: fleet.robot("tcr-4").get("mode") == "follower", 60.0)
    until("everyone settled, newcomer included", lambda: settled(fleet, ["tcr-2", "tcr-3", "tcr-4"]), 30.0, 0.25)
    lp, p = fleet.last_pose("tcr-1"), fleet.last_pose("tcr-4")
    a = math.pi + 0.6 + lp.theta_rad  # demo-place's next slot: rho 3 at psi = pi + 0.6
    assert math.hypot(p.x_m - (lp.x_m + 3.0 * math.cos(a)), p.y_m - (lp.y_m + 3.0 * math.sin(a))) < 0.03
    sent = fleet.status()["commands_sent"]
    assert sent["tcr-1"] == {"place/AssignLeader": 1}
    assert sent["tcr-2"] == {"place/AssignFollower": 1}
    assert sent["tcr-3"] == {"place/AssignFollower": 1}
    assert sent["tcr-4"] == {"join/AssignLeader": 1, "join/AssignFollower": 1}

def test_recovery_reforms_a_column(fleet: LoopbackFleet) -> None:
    fleet.up(CASE1, "paper-case1-corrected")
    assert fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("paper-case1-corrected"))).ok
    until("placement settled", lambda: settled(fleet, ["tcr-2", "tcr-3"]), 40.0, 0.25)
    # paper-case2-corrected as the recovery: slots directly behind (rho 0.1 / 0.2, psi = pi)
    text = scenario_text("paper-case2-corrected")
    lead = fleet.last_pose("tcr-1")
    text = text.replace("pose = [5.0, 0.0, 0.0]", f"pose = [{lead.x_m!r}, {lead.y_m!r}, {lead.theta_rad!r}]").replace(
        'goal = [10.0, 0.0]', f"goal = [{lead.x_m + 5.0!r}, {lead.y_m!r}]"
    )
    assert fleet.ask("recover", m.RecoverRequest(scenario_toml=text)).ok
    until("column re-formed", lambda: settled(fleet, ["tcr-2", "tcr-3"], band=0.05)
          and fleet.robot("tcr-2")["slot"]["rho_m"] == 0.1, 40.0, 0.25)


def test_estop_stops_every_robot_until_resume(fleet: LoopbackFleet) -> None:
    fleet.up(CASE1, "paper-case1-corrected")
    assert fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("paper-case1-corrected"))).ok
    until("the fleet moving", lambda: (p := fleet.last_pose("tcr-1")) is not None and p.v_mps > 0.2, 20.0)
    assert fleet.ask("estop", m.EStopRequest(engaged=True, reason="test")).ok
    until("every robot in estop", lambda: all(fleet.robot(r).get("mode") == "estop" for r in ("tcr-1", "tcr-2", "tcr-3")), 5.0)
    before = {r: fleet.last_pose(r) for r in ("tcr-1", "tcr-2", "tcr-3")}
    # nothing moves: after two more status rounds every published velocity is zero and poses hold
    until("fresh poses after the e-stop", lambda: all(fleet.last_pose(r).seq > before[r].seq + 10 for r in before), 5.0)
    for r in before:
        p = fleet.last_pose(r)
        assert p.v_mps == 0.0 and p.omega_radps == 0.0, (r, p)
        assert (p.x_m, p.y_m) == pytest.approx((before[r].x_m, before[r].y_m), abs=0.03)  # at most one period's motion
    assert fleet.ask("resume", m.ResumeRequest()).ok
    until("the leader moving again", lambda: fleet.robot("tcr-1").get("mode") == "leader" and fleet.last_pose("tcr-1").v_mps > 0.05, 10.0)


def test_stale_parent_makes_its_follower_stop(fleet: LoopbackFleet) -> None:
    fleet.up(CASE1, "paper-case1-corrected")
    assert fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("paper-case1-corrected"))).ok
    until("tcr-2 following", lambda: fleet.robot("tcr-2").get("mode") == "follower", 10.0)
    leader = fleet.procs["tcr-1"]
    os.kill(leader.pid, signal.SIGSTOP)  # hung, not dead: only the pose age tells
    try:
        until("tcr-2 stopping on a stale parent", lambda: "stale_parent" in fleet.robot("tcr-2").get("faults", [])
              and fleet.robot("tcr-2").get("mode") in ("stopping", "stopped"), 5.0)
        until("tcr-2 at rest", lambda: (p := fleet.last_pose("tcr-2")) is not None and p.v_mps == 0.0 and p.omega_radps == 0.0, 5.0)
    finally:
        os.kill(leader.pid, signal.SIGCONT)
    try:
        until("tcr-2 following again", lambda: fleet.robot("tcr-2").get("mode") == "follower"
              and "stale_parent" not in fleet.robot("tcr-2").get("faults", []), 10.0)
    except AssertionError:  # once in CI (not reproduced in 20 runs): say what each side saw
        st = fleet.status()
        for rid in ("tcr-1", "tcr-2"):
            r = st.get("robots", {}).get(rid, {})
            print("DBG", rid, r.get("mode"), r.get("faults"), r.get("pose_age_s"), r.get("x_m"))
        print("DBG alive", st.get("alive"), "lost", st.get("lost"), "last tcr-1 pose", fleet.last_pose("tcr-1"))
        raise


@pytest.mark.parametrize("window", [1, 8])
def test_lockstep_run_reproduces_tcr_sim(lockstep_fleet: LoopbackFleet, window: int) -> None:
    """One tick at a time, and with the clock 8 ticks ahead of the slowest robot (the leader
    runs ahead; each follower must still use its parent's pose of the same tick)."""
    f = lockstep_fleet
    f.up(CASE1, "paper-case1-corrected", ("--lockstep-window", str(window)))
    assert f.ask("place", m.PlaceRequest(scenario_toml=scenario_text("paper-case1-corrected"))).ok
    n = 120  # 6 s of the case: the whole transient of tcr-2, most of tcr-3's
    until(f"tick {n}", lambda: f.status().get("tick", -1) >= n, 120.0, 0.2)
    sim = simulate(load_scenario("paper-case1-corrected"))
    worst, first = 0.0, None
    for tr in sim.robots:
        by_tick = {p.tick: p for p in f.poses.get(tr.id, []) if p.tick >= 0}
        for k in range(n):
            p = by_tick[k]
            d = max(abs(p.x_m - tr.pose[k, 0]), abs(p.y_m - tr.pose[k, 1]), abs(p.theta_rad - tr.pose[k, 2]))
            if d > 1e-9 and first is None:
                first = (tr.id, k, (p.x_m, p.y_m, p.theta_rad), tuple(tr.pose[k]))
            worst = max(worst, d)
    assert worst <= 1e-9, (worst, first)
    # a robot's pose queryable answers for a recent tick (how a follower recovers a missed one)
    k = f.status()["tick"] - 2
    got = [r.ok.payload.to_bytes() for r in f.session.get(Selector(keys.pose_key(f.name, "tcr-1"), {"tick": str(k)}), timeout=2.0) if r.ok]
    assert [codec.Decoder(m.Pose).decode(b).tick for b in got] == [k]


def test_lockstep_join_replans_the_leader_only_and_the_newcomer_steps_every_tick(lockstep_fleet: LoopbackFleet) -> None:
    """A join while the clock runs ticks ahead: the newcomer's parent subscription starts
    mid-window, so it must recover the parent's poses it missed (by asking for their ticks),
    skip no tick and never wait out a tick. How well it settles is not asserted here: its
    process starts in wall time while the ticks fly, so it joins at a tick this test does not
    choose (the real-time join test checks the settling)."""
    f = lockstep_fleet
    f.up(CASE1, "demo-place")
    assert f.ask("place", m.PlaceRequest(scenario_toml=scenario_text("demo-place"))).ok
    until("the leader moving", lambda: (p := f.last_pose("tcr-1")) is not None and p.x_m > 0.3, 60.0, 0.05)
    # near the end of the taper: re-planning brings it in unless the leader is within ~1.5 m of
    # its end when the newcomer's first pose arrives (then it waits and drives in on its own)
    f.agent("tcr-4", "demo-place", "--pose=8,0,0")
    until("tcr-4 joined", lambda: "tcr-4" in (f.status().get("formation") or {}).get("joined", []), 30.0)
    until("tcr-4 following", lambda: f.robot("tcr-4").get("mode") == "follower", 30.0)
    joined_at = f.status()["tick"]
    until("200 ticks more", lambda: f.status()["tick"] >= joined_at + 200, 30.0)
    sent = f.status()["commands_sent"]
    assert sent["tcr-2"] == {"place/AssignFollower": 1}
    assert sent["tcr-3"] == {"place/AssignFollower": 1}
    if "join/AssignLeader" in sent["tcr-4"]:  # it joined the standing formation on its own plan
        assert sent["tcr-1"] == {"place/AssignLeader": 1}
        assert sent["tcr-4"] == {"join/AssignLeader": 1, "join/AssignFollower": 1}
    else:
        assert sent["tcr-1"] == {"place/AssignLeader": 1, "join/ReplacePlan": 1}
        assert sent["tcr-4"] == {"join/AssignFollower": 1}
    with f._lock:
        ticks = [p.tick for p in f.poses["tcr-4"] if p.tick >= 0]
    assert ticks == list(range(ticks[0], ticks[-1] + 1)), "the newcomer skipped or repeated a tick"
    assert ticks[-1] >= joined_at + 200
    assert "parent_tick_timeout" not in f.robot("tcr-4").get("faults", [])


def test_garbage_on_every_agent_key_is_counted_and_dropped(fleet: LoopbackFleet) -> None:
    from protocols import keys

    fleet.up(CASE1, "paper-case1-corrected")
    assert fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("paper-case1-corrected"))).ok
    until("tcr-2 following", lambda: fleet.robot("tcr-2").get("mode") == "follower", 10.0)
    junk = [b"", b"\x00", b"\x01\xc1", b"\x01" + b"\x91" * 1000, b"\xff" * 70000, b"\x01\x81\xa4type\xa4nope"]
    for key in (keys.cmd_key(fleet.name, "tcr-2"), keys.estop_key(fleet.name), keys.pose_key(fleet.name, "tcr-1")):
        for payload in junk:
            fleet.session.put(key, payload)
    until("rejections counted in status", lambda: fleet.robot("tcr-2").get("rejected_messages", 0) >= 2 * len(junk), 10.0)
    # still alive and following, with nothing applied from the junk
    until("tcr-2 still following", lambda: fleet.robot("tcr-2").get("mode") == "follower", 5.0)
    assert fleet.robot("tcr-2")["commands_received"] == {"AssignFollower": 1}
    assert all(p.poll() is None for p in fleet.procs.values())


def test_a_join_after_the_placement_drives_the_newcomer_into_its_slot_and_nobody_else_moves(lockstep_fleet: LoopbackFleet) -> None:
    """Once the formation stands (the placement complete), re-planning the leader could only
    move the cones: the newcomer drives into its slot on a plan of its own and then follows.
    The leader and the followers receive nothing; a newcomer facing the wrong way is refused
    and receives nothing either."""
    f = lockstep_fleet
    f.up(CASE1, "demo-place")
    assert f.ask("place", m.PlaceRequest(scenario_toml=scenario_text("demo-place"))).ok
    until("the placement complete", lambda: ((f.status().get("as_placed") or {}).get("completed_s")) is not None, 120.0, 0.2)
    leader = f.last_pose("tcr-1")
    # demo-place's slots: rho 1 and 2 at psi = pi + 0.6, so the next one is rho 3
    a = math.pi + 0.6 + leader.theta_rad
    goal = (leader.x_m + 3.0 * math.cos(a), leader.y_m + 3.0 * math.sin(a), leader.theta_rad)
    start = (goal[0] - 3.0, goal[1] + 0.3, goal[2] + 0.1)
    f.agent("tcr-4", "demo-place", f"--pose={start[0]:.3f},{start[1]:.3f},{start[2]:.3f}")
    until("tcr-4 on its way", lambda: "tcr-4" in (f.status().get("formation") or {}).get("approaching", []), 30.0)
    until("tcr-4 following", lambda: f.robot("tcr-4").get("mode") == "follower", 60.0)
    at = f.status()["tick"]
    until("100 ticks more", lambda: f.status()["tick"] >= at + 100, 30.0)
    p = f.last_pose("tcr-4")
    assert math.hypot(p.x_m - goal[0], p.y_m - goal[1]) < 0.03, (p, goal)
    assert abs(p.theta_rad - goal[2]) < 0.05
    e = f.robot("tcr-4")["error"]
    assert abs(e[0]) < 0.03 and abs(e[1]) * 3.0 < 0.03, e
    # the leader stood still throughout
    now = f.last_pose("tcr-1")
    assert math.hypot(now.x_m - leader.x_m, now.y_m - leader.y_m) < 1e-3
    # facing backwards, behind its slot: refused with the reason, and sent nothing
    f.agent("tcr-5", "demo-place", f"--pose={start[0] - 2:.3f},{start[1]:.3f},{math.pi:.3f}")
    until("tcr-5 refused", lambda: "tcr-5" in (f.status().get("formation") or {}).get("refused", {}), 30.0)
    st = f.status()
    assert "heading" in st["formation"]["refused"]["tcr-5"]
    sent = st["commands_sent"]
    assert sent["tcr-1"] == {"place/AssignLeader": 1}
    assert sent["tcr-2"] == {"place/AssignFollower": 1}
    assert sent["tcr-3"] == {"place/AssignFollower": 1}
    assert sent["tcr-4"] == {"join/AssignLeader": 1, "join/AssignFollower": 1}
    assert "tcr-5" not in sent
    assert f.robot("tcr-5").get("mode") == "idle"
