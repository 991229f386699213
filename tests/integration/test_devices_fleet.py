"""A placement on emulated devices: each agent runs its real drivers (Create 2 OI, NMEA GNSS)
against `tcr emulate robot` on ptys, with RTK noise of 2 cm. Judged twice: by the as-placed
report (what the robots believe) and by the emulators' true final poses (where they stand)."""

from __future__ import annotations

import csv
import json
import math
import signal
from pathlib import Path

import pytest

from fleet.as_placed import targets
from fleet.formation import Slot, formation_error, formation_state
from fleet.scenario import load_scenario
from protocols import messages as m
from tests.integration.conftest import LoopbackFleet, scenario_text, until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

ROBOT_FILE = str(Path(__file__).resolve().parents[2] / "deploy" / "robots" / "emulated.toml")


def start_emulated_robots(
    fleet: LoopbackFleet, scenario: str, noise_m: float = 0.02, quality: dict[str, int] | None = None, only: set[str] | None = None
) -> tuple[dict[str, list[str]], Path]:
    sc = load_scenario(scenario)
    dev = fleet.tmp / "dev"
    poses = {sc.leader.id: sc.leader.pose} | {f.id: f.pose for f in sc.followers}
    poses = {r: p for r, p in poses.items() if only is None or r in only}
    flags: dict[str, list[str]] = {}
    for k, (rid, pose) in enumerate(poses.items()):
        p = ",".join(repr(float(v)) for v in pose)
        fleet.start(
            f"emu-{rid}", "emulate", "robot", "--name", rid, f"--pose={p}", "--link-dir", str(dev),
            "--noise", str(noise_m), "--seed", str(k + 1), "--truth-out", str(dev / f"{rid}-truth.json"),
            "--gnss-quality", str((quality or {}).get(rid, 4)),
        )
        flags[rid] = [
            "--config", ROBOT_FILE, f"--pose={p}",
            "--base", f"create2:{dev / (rid + '-create2')}", "--gnss", f"nmea:{dev / (rid + '-gnss')}",
        ]
    until("every emulator's ptys", lambda: all((dev / f"{r}-gnss").exists() and (dev / f"{r}-create2").exists() for r in poses), 20.0)
    return flags, dev


def test_placement_on_emulated_devices_with_rtk_noise_and_an_unplugged_receiver(fleet: LoopbackFleet) -> None:
    flags, dev = start_emulated_robots(fleet, "demo-place")
    fleet.up([(rid, f) for rid, f in flags.items()], "demo-place")
    # the robots' own poses come from the gated fixes
    until("rtk_fixed poses from every robot", lambda: all(
        (p := fleet.last_pose(r)) is not None and p.quality == "rtk_fixed" for r in flags), 20.0)
    rep = fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("demo-place")))
    assert rep.ok, rep.message
    # mid-run, the leader's receiver is unplugged for a second: it stops, then carries on
    until("the leader at cruise speed", lambda: (p := fleet.last_pose("tcr-1")) is not None and p.v_mps > 0.25, 30.0, 0.05)
    fleet.procs["emu-tcr-1"].send_signal(signal.SIGUSR1)
    until("the leader stopped for want of a fix", lambda: "gnss_port_lost" in fleet.robot("tcr-1").get("faults", [])
          and (p := fleet.last_pose("tcr-1")) is not None and p.v_mps == 0.0, 5.0, 0.02)
    fleet.procs["emu-tcr-1"].send_signal(signal.SIGUSR1)
    until("the leader moving again", lambda: (p := fleet.last_pose("tcr-1")) is not None and p.v_mps > 0.1 and p.quality == "rtk_fixed", 10.0, 0.05)
    reports = until("the as-placed report", lambda: fleet.status()["reports"], 150.0, 0.5)
    rows = list(csv.DictReader(Path(reports[0]["csv"]).read_text().splitlines()))
    assert all(float(r["deviation_m"]) <= 0.05 and r["fix_quality"] == "rtk_fixed" for r in rows), rows
    st = fleet.status()["robots"]
    for rid in ("tcr-2", "tcr-3"):
        assert abs(st[rid]["error"][0]) <= 0.05, st[rid]  # formation error rho, as the robot sees it
    # where they really stand: stop the emulators (SIGTERM) and read their truth
    for rid in flags:
        fleet.procs[f"emu-{rid}"].send_signal(signal.SIGTERM)
    for rid in flags:
        assert fleet.procs[f"emu-{rid}"].wait(10) == 0
    truth = {r: json.loads((dev / f"{r}-truth.json").read_text()) for r in flags}
    # how long the unplugged robot took to stand still (truth: its wheels), and to start again
    (t_gone, _), (t_back, _) = truth["tcr-1"]["events"]
    wheels = truth["tcr-1"]["wheels"]
    still = next(t for t, vl, vr in wheels if t >= t_gone and vl == 0.0 and vr == 0.0)
    moving = next(t for t, vl, vr in wheels if t >= t_back and (vl != 0.0 or vr != 0.0))
    print(f"receiver unplugged -> wheels stopped after {1e3 * (still - t_gone):.0f} ms; plugged back -> moving after {1e3 * (moving - t_back):.0f} ms")
    # a controlled stop at the robot file's 3 m/s^2 from <= 0.5 m/s takes <= 0.17 s, plus a period
    # to notice: measured 148 ms unloaded (printed above); asserted with room for a loaded machine
    assert still - t_gone <= 0.6, still - t_gone
    tgt = targets(load_scenario("demo-place"))
    for rid, t in truth.items():
        dev_m = math.hypot(t["x_m"] - tgt[rid][0], t["y_m"] - tgt[rid][1])
        assert dev_m <= 0.05, (rid, dev_m)
    sc = load_scenario("demo-place")
    lead = truth["tcr-1"]
    for f in sc.followers:
        t = truth[f.id]
        e = formation_error(
            formation_state((lead["x_m"], lead["y_m"], lead["theta_rad"]), (t["x_m"], t["y_m"], t["theta_rad"])),
            Slot(f.slot.rho_m, f.slot.psi_rad, f.slot.beta_rad),
        )
        assert abs(e[0]) <= 0.05 and abs(e[1]) * f.slot.rho_m <= 0.05, (f.id, e)


def test_no_placement_without_an_rtk_fix_and_a_base_unplugged(fleet: LoopbackFleet) -> None:
    """tcr-2's receiver reports RTK float (quality 5); its robot file requires fixed: it refuses
    its slot, says why, and does not move. Then the leader's Create 2 cable is pulled and put
    back: the agent reports the lost port at once; the OI, which has no timeout, keeps its last
    command meanwhile (nothing on the host can stop it); back, the driver re-initialises with
    zero wheels and the leader carries on."""
    flags, _ = start_emulated_robots(fleet, "demo-place", quality={"tcr-2": 5}, only={"tcr-1", "tcr-2"})
    fleet.up([(rid, f) for rid, f in flags.items()], "demo-place")
    until("tcr-2 publishing rtk_float", lambda: (p := fleet.last_pose("tcr-2")) is not None, 20.0)
    text = scenario_text("demo-place")
    text = text[: text.index('[[followers]]\nid = "tcr-3"')]
    assert fleet.ask("place", m.PlaceRequest(scenario_toml=text)).ok
    r = until("tcr-2 refusing", lambda: (r := fleet.robot("tcr-2")).get("commands_refused") and r, 10.0, 0.1)
    assert r["commands_refused"] == {"AssignFollower": 1} and r["role"] == "none"
    assert "refused_no_fix" in r["faults"] and r["quality"] != "rtk_fixed"
    p0 = fleet.last_pose("tcr-2")
    until("the leader under way", lambda: (p := fleet.last_pose("tcr-1")) is not None and p.x_m > 0.5, 20.0)
    p1 = fleet.last_pose("tcr-2")
    assert p0 is not None and p1 is not None and math.hypot(p1.x_m - p0.x_m, p1.y_m - p0.y_m) < 0.1  # noise, no motion
    emu = fleet.procs["emu-tcr-1"]
    emu.send_signal(signal.SIGUSR2)
    until("the leader's base reported lost", lambda: "port_lost" in fleet.robot("tcr-1").get("faults", []), 5.0, 0.05)
    emu.send_signal(signal.SIGUSR2)
    until("the leader's base back", lambda: "port_lost" not in fleet.robot("tcr-1").get("faults", ["port_lost"]), 5.0, 0.05)
    until("the leader moving again", lambda: (p := fleet.last_pose("tcr-1")) is not None and p.v_mps > 0.1, 10.0, 0.05)
    emu.send_signal(signal.SIGTERM)
    assert emu.wait(10) == 0
    truth = json.loads((fleet.tmp / "dev" / "tcr-1-truth.json").read_text())
    (t_gone, e1), (t_back, e2) = truth["events"]
    assert (e1, e2) == ("create2_vanish", "create2_back")
    during = [w for w in truth["wheels"] if t_gone < w[0] < t_back]
    zero_after = next(t for t, vl, vr in truth["wheels"] if t >= t_back and vl == 0.0 and vr == 0.0)
    print(f"base unplugged {1e3 * (t_back - t_gone):.0f} ms: {len(during)} wheel changes meanwhile;"
          f" back -> zero wheels written after {1e3 * (zero_after - t_back):.0f} ms")
    assert not during  # no command can reach it: it kept the last one
    assert zero_after - t_back <= 0.5  # the re-init zeroes the wheels (reopened every 0.2 s)
