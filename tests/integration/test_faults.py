"""Fault injection on a loopback fleet, each a scenario with a measured outcome (printed; run with
-s to see the figures the README quotes). Agents run on simulated bases with the shipped robot
file (deploy/robots/emulated.toml without its devices: stops brake at 3 m/s^2)."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest

from fleet.scenario import load_scenario
from protocols import codec, keys
from protocols import messages as m
from tests.integration.conftest import LoopbackFleet, scenario_text, until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

ROBOT_FILE = str(Path(__file__).resolve().parents[2] / "deploy" / "robots" / "emulated.toml")
SC = load_scenario("demo-place")


def robots(extra: list[str] | None = None) -> list[tuple[str, list[str]]]:
    poses = {SC.leader.id: SC.leader.pose} | {f.id: f.pose for f in SC.followers}
    return [(r, ["--config", ROBOT_FILE, f"--pose={','.join(repr(float(v)) for v in p)}", *(extra or [])]) for r, p in poses.items()]


def settled(f: LoopbackFleet, rids: list[str], band: float = 0.02) -> bool:
    st = f.status().get("robots", {})
    return all((e := st.get(r, {}).get("error")) and abs(e[0]) < band and abs(e[1]) < band for r in rids)


class ZeroWatch:
    """The first pose of each robot with zero applied velocity after `start()`, by arrival."""

    def __init__(self, fleet: LoopbackFleet, rids: list[str]) -> None:
        self.t0: float | None = None
        self.first: dict[str, float] = {}
        self.rids = rids
        self._lock = threading.Lock()
        dec = codec.Decoder(m.Pose)

        def on(s: object) -> None:
            p = dec.try_decode(s.payload.to_bytes())  # type: ignore[attr-defined]
            now = time.monotonic()
            with self._lock:
                if p is not None and self.t0 is not None and p.robot_id in rids and p.robot_id not in self.first:
                    if p.v_mps == 0.0 and p.omega_radps == 0.0:
                        self.first[p.robot_id] = now - self.t0

        assert fleet.session is not None
        self.sub = fleet.session.declare_subscriber(keys.all_poses(fleet.name), on)

    def start(self) -> None:
        with self._lock:
            self.t0 = time.monotonic()

    def done(self) -> bool:
        with self._lock:
            return set(self.rids) <= set(self.first)


def test_leader_killed_mid_placement_every_follower_stops(fleet: LoopbackFleet) -> None:
    fleet.up(robots(), "demo-place")
    assert fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("demo-place"))).ok
    until("the followers moving", lambda: all((p := fleet.last_pose(r)) is not None and p.v_mps > 0.2 for r in ("tcr-2", "tcr-3")), 20.0, 0.05)
    watch = ZeroWatch(fleet, ["tcr-2", "tcr-3"])
    watch.start()
    os.kill(fleet.procs["tcr-1"].pid, signal.SIGKILL)
    until("every follower at zero", watch.done, 5.0, 0.01)
    worst = max(watch.first.values())
    print(f"leader SIGKILLed -> followers' applied velocity zero after {', '.join(f'{r} {1e3 * t:.0f} ms' for r, t in sorted(watch.first.items()))}")
    # the pose that shows v = 0 is published a period after the command was given (it reports
    # what was applied over the last period): the command itself came up to T earlier. The
    # figure is measured and printed (README); asserted here only with room for a loaded 2-core
    # machine (unloaded: 160-240 ms; under a parallel test load 340 ms was seen)
    assert worst - SC.period_s <= 1.0, watch.first
    assert all("stale_parent" in fleet.robot(r)["faults"] for r in ("tcr-2", "tcr-3"))


def test_follower_hung_is_reported_lost_within_a_second_and_the_others_carry_on(fleet: LoopbackFleet) -> None:
    fleet.up(robots(), "demo-place")
    assert fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("demo-place"))).ok
    until("tcr-3 following", lambda: fleet.robot("tcr-3").get("mode") == "follower", 20.0, 0.05)
    pid = fleet.procs["tcr-3"].pid
    t0 = time.monotonic()
    os.kill(pid, signal.SIGSTOP)
    try:
        until("tcr-3 reported lost", lambda: "tcr-3" in fleet.status().get("lost", []), 5.0, 0.02)
        lost_after = time.monotonic() - t0
        print(f"follower SIGSTOPped -> supervisor reports it lost after {1e3 * lost_after:.0f} ms")
        assert lost_after <= 1.5  # printed above; unloaded 0.49-0.50 s with the 0.5 s lease
        # the others carry on: the leader drives its plan, tcr-2 keeps following it
        x0 = fleet.last_pose("tcr-1").x_m
        until("the leader still driving", lambda: fleet.last_pose("tcr-1").x_m > x0 + 0.2, 5.0, 0.05)
        assert fleet.robot("tcr-2").get("mode") == "follower"
    finally:
        os.kill(pid, signal.SIGCONT)


def test_supervisor_killed_mid_placement_robots_finish_and_a_restart_loses_no_robot(fleet: LoopbackFleet) -> None:
    fleet.up(robots(), "demo-place")
    assert fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("demo-place"))).ok
    until("the leader moving", lambda: (p := fleet.last_pose("tcr-1")) is not None and p.v_mps > 0.2, 20.0, 0.05)
    sup = fleet.procs["supervisor"]
    sup.send_signal(signal.SIGKILL)
    sup.wait(10)
    # without a supervisor the robots finish: the placement is theirs (poses keep coming)
    n0 = {r: fleet.last_pose(r).seq for r in ("tcr-1", "tcr-2", "tcr-3")}
    until("the robots carrying on", lambda: all(fleet.last_pose(r).seq > n0[r] + 40 for r in n0), 10.0, 0.1)
    fleet.start("supervisor2", "supervisor", "--fleet", fleet.name, "--connect", fleet.endpoint, "--report-dir", str(fleet.tmp / "as-placed"))
    st = until("the restarted supervisor answering", lambda: fleet.status(), 20.0, 0.2)
    assert set(st["alive"]) == {"tcr-1", "tcr-2", "tcr-3"} and st["lost"] == []
    f = st["formation"]
    assert f["leader"] == "tcr-1" and set(f["followers"]) == {"tcr-2", "tcr-3"} and f["phase"] == "rebuilt"
    assert st["commands_sent"] == {}  # it re-sent nothing
    until("the placement finished", lambda: settled(fleet, ["tcr-2", "tcr-3"]) and abs(fleet.last_pose("tcr-1").v_mps) < 1e-3, 60.0, 0.25)


def _status_or_empty(f: LoopbackFleet) -> dict:
    from fleet.errors import TcrError

    try:
        return f.status()
    except TcrError:
        return {}


def test_router_restarted_clients_stop_and_resume(tmp_path: Path) -> None:
    f = LoopbackFleet(tmp_path)
    try:
        f.start("router", "router", "--listen", f.endpoint)
        from agents.demo import wait_port

        wait_port(f.port, 10.0)
        f.start("supervisor", "supervisor", "--fleet", f.name, "--connect", f.endpoint, "--mode", "client", "--report-dir", str(tmp_path / "ap"))
        for rid, extra in robots(["--mode", "client"]):
            f.agent(rid, "demo-place", extra)
        from agents.zenoh_cfg import loopback_session

        f.session = loopback_session(f.endpoint)
        dec = codec.Decoder(m.Pose)
        f._sub = f.session.declare_subscriber(  # type: ignore[attr-defined]
            keys.all_poses(f.name), lambda s: (p := dec.try_decode(s.payload.to_bytes())) and f.poses.setdefault(p.robot_id, []).append(p)
        )
        until("every robot alive", lambda: {"tcr-1", "tcr-2", "tcr-3"} <= set(_status_or_empty(f).get("alive", [])), 30.0, 0.2)
        assert f.ask("place", m.PlaceRequest(scenario_toml=scenario_text("demo-place"))).ok
        until("the leader moving", lambda: (p := f.last_pose("tcr-1")) is not None and p.v_mps > 0.2, 20.0, 0.05)
        before = {r: f.last_pose(r) for r in ("tcr-1", "tcr-2", "tcr-3")}
        f.session.close()  # our own session went through the router too; a fresh one after
        f.session = None
        router = f.procs.pop("router")
        router.send_signal(signal.SIGKILL)
        router.wait(10)
        t_down = time.monotonic()
        time.sleep(1.5)  # the outage itself: what happens in it is read from the robots' own logs afterwards
        f.start("router2", "router", "--listen", f.endpoint)
        wait_port(f.port, 10.0)
        t_up = time.monotonic()
        f.session = loopback_session(f.endpoint)
        f.poses.clear()
        f._sub = f.session.declare_subscriber(  # type: ignore[attr-defined]
            keys.all_poses(f.name), lambda s: (p := dec.try_decode(s.payload.to_bytes())) and f.poses.setdefault(p.robot_id, []).append(p)
        )
        st = until("the supervisor and the robots back", lambda: _status_or_empty(f).get("robots", {}), 30.0, 0.2)
        # every robot stopped while its router was gone: the first poses after the outage show
        # how far each got (at 0.3 m/s it would have covered ~0.7 m); then the leader resumes
        until("fresh poses of every robot", lambda: all(f.poses.get(r) for r in before), 20.0, 0.05)
        moved = {r: f.poses[r][0].x_m - before[r].x_m for r in before}
        until("the leader moving again", lambda: (p := f.last_pose("tcr-1")) is not None and p.v_mps > 0.1, 20.0, 0.05)
        print(f"router down {1e3 * (t_up - t_down):.0f} ms: robots moved {', '.join(f'{r} {d:.3f} m' for r, d in moved.items())} "
              "(braking distance plus what they drove after it came back); the leader resumed")
        assert all(r in st for r in before)
        assert all(d < 0.3 for d in moved.values()), moved
    finally:
        f.down()
