"""`tcr record` as a process beside a loopback fleet, and `tcr plot` on what it wrote."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader

from agents import cli
from agents.recording import read_recording, recover_recording
from fleet.scenario import load_scenario
from protocols import codec, keys
from protocols import messages as m
from tests.integration.conftest import LoopbackFleet, scenario_text, until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

CASE1 = [("tcr-1", ""), ("tcr-2", ""), ("tcr-3", "")]


def recorder(fleet: LoopbackFleet, name: str, out: Path) -> subprocess.Popen:
    p = fleet.start(name, "record", "--fleet", fleet.name, "--out", str(out), "--connect", fleet.endpoint)
    log = fleet.tmp / f"{name}.log"
    until(f"{name} ready", lambda: (log.exists() and " ready" in log.read_text()) or p.poll() is not None, 15.0, 0.05)
    assert p.poll() is None, log.read_text()
    return p


def test_a_recorded_placement_has_every_pose_at_20_hz_and_the_commands(fleet: LoopbackFleet, tmp_path: Path) -> None:
    fleet.up(CASE1, "paper-case1-corrected")
    clean, killed = tmp_path / "run.mcap", tmp_path / "killed.mcap"
    rec = recorder(fleet, "recorder", clean)
    victim = recorder(fleet, "victim", killed)
    assert fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("paper-case1-corrected"))).ok
    until("the leader moving", lambda: (p := fleet.last_pose("tcr-1")) is not None and p.x_m > 0.3, 20.0)
    # a payload that does not decode, and a valid one with a Zenoh timestamp, on keys that no
    # agent in real time listens to (the clock is for lock-step runs)
    fleet.session.put(keys.clock_key(fleet.name), b"\x01\xc1")
    stamp = fleet.session.new_timestamp()
    fleet.session.put(keys.clock_key(fleet.name), codec.encode(m.ClockTick(tick=7, period_s=0.05)), timestamp=stamp)
    seq0 = fleet.last_pose("tcr-3").seq
    until("two more seconds of poses", lambda: fleet.last_pose("tcr-3").seq >= seq0 + 40, 10.0)
    os.kill(victim.pid, signal.SIGKILL)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(timeout=20) == 0
    assert victim.wait(timeout=5) == -signal.SIGKILL
    log = (fleet.tmp / "recorder.log").read_text()
    assert "rejected 1; dropped 0" in log and f"rejected on {keys.clock_key(fleet.name)}: 1" in log, log

    r = read_recording(clean)
    assert r.complete and r.fleet == fleet.name and r.undecodable == 0
    assert set(r.poses) == {"tcr-1", "tcr-2", "tcr-3"}
    for rid, ps in r.poses.items():
        span = ps.t_s[-1] - ps.t_s[0]
        rate = (len(ps) - 1) / span
        missing = int(ps.seq[-1] - ps.seq[0] + 1) - len(ps)
        assert span > 2.0 and 17.0 <= rate <= 21.0, (rid, rate, span)
        assert missing == 0 and np.all(np.diff(ps.seq) == 1), (rid, missing)
    # the placement's commands, as the supervisor sent them
    sc = load_scenario("paper-case1-corrected")
    (t_lead, lead), = r.commands["tcr-1"]
    assert isinstance(lead, m.AssignLeader) and tuple(lead.plan.start_pose) == tuple(sc.leader.pose)
    for f in sc.followers:
        (_, cmd), = r.commands[f.id]
        assert isinstance(cmd, m.AssignFollower) and cmd.parent_id == f.parent
        assert (cmd.slot.rho_m, cmd.slot.psi_rad, cmd.slot.beta_rad) == (f.slot.rho_m, f.slot.psi_rad, f.slot.beta_rad)
    assert {rid for _, rid, alive in r.membership if alive} == {"tcr-1", "tcr-2", "tcr-3"}
    assert all(len(r.statuses[rid]) >= 5 for rid in ("tcr-1", "tcr-2", "tcr-3"))
    assert r.rejected == {keys.clock_key(fleet.name): 1}
    assert [c.tick for _, c in r.clock_ticks] == [7]
    with open(clean, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is not None
        ticks = list(reader.iter_messages(topics=[keys.clock_key(fleet.name)]))
    assert len(ticks) == 1 and ticks[0][2].publish_time == stamp.get_time_as_ntp64().as_nanos()
    assert msgspec.json.decode(ticks[0][2].data, type=m.ClockTick) == m.ClockTick(tick=7, period_s=0.05)

    # the SIGKILLed recorder left a readable prefix: at most ~1 s (its flush period) short
    k = read_recording(killed)
    assert not k.complete
    for rid in r.poses:
        assert len(k.poses[rid]) >= len(r.poses[rid]) - 35, (rid, len(k.poses[rid]), len(r.poses[rid]))
    assert recover_recording(killed, tmp_path / "fixed.mcap") == sum(k.counts.values())

    # figures from the recording
    out = tmp_path / "fig"
    assert cli.main(["plot", str(clean), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["formation_error.png", "leader_error.png", "trajectories.png", "velocities.png"]
    from agents.plot_cmd import result_from_recording

    res = result_from_recording(r, sc)
    for f in sc.followers:
        e = res.robot(f.id).error
        assert np.isfinite(e[res.t > t_lead + 0.5]).all(), f.id  # errors from the placement's slots on


def test_a_recorded_lockstep_run_gives_the_figures_data_of_tcr_sim(lockstep_fleet: LoopbackFleet, tmp_path: Path) -> None:
    """In lock-step the agents reproduce tcr sim exactly; what the plot computes from the
    recording (poses on the tick grid, applied inputs, formation and leader errors) must too."""
    from agents.plot_cmd import result_from_recording
    from fleet.sim import simulate

    f = lockstep_fleet
    f.up(CASE1, "paper-case1-corrected")
    path = tmp_path / "ls.mcap"
    rec = recorder(f, "recorder", path)
    assert f.ask("place", m.PlaceRequest(scenario_toml=scenario_text("paper-case1-corrected"))).ok
    n = 120
    # every robot's pose of tick n + 1 seen here, and 20 ticks more stepped: the recorder, a
    # process of its own, has had those poses in flight for 20 round trips before it is stopped
    # (stopped at tick n + 1 itself, it once missed the last tick's poses)
    until(f"poses of tick {n + 1}", lambda: all((p := f.last_pose(r)) is not None and p.tick >= n + 1 for r in ("tcr-1", "tcr-2", "tcr-3")), 60.0, 0.05)
    until(f"tick {n + 21}", lambda: f.status().get("tick", -1) >= n + 21, 60.0, 0.05)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(timeout=20) == 0
    sc = load_scenario("paper-case1-corrected")
    got = result_from_recording(read_recording(path), sc)
    sim = simulate(sc)
    assert np.array_equal(got.t[: n + 1], sim.t[: n + 1])
    for tr in sim.robots:
        g = got.robot(tr.id)
        assert g.role == tr.role and (g.parent or None) == tr.parent
        assert np.abs(g.pose[: n + 1, :2] - tr.pose[: n + 1, :2]).max() <= 1e-9, tr.id
        assert np.abs(g.u[:n] - tr.u[:n]).max() <= 1e-9, tr.id
        d = np.abs(g.error[: n + 1] - tr.error[: n + 1])
        d[:, 1:] = np.abs((d[:, 1:] + np.pi) % (2 * np.pi) - np.pi)
        assert d.max() <= 1e-9, (tr.id, d.max())
