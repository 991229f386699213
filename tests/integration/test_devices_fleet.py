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


def start_emulated_robots(fleet: LoopbackFleet, scenario: str, noise_m: float = 0.02) -> tuple[dict[str, list[str]], Path]:
    sc = load_scenario(scenario)
    dev = fleet.tmp / "dev"
    poses = {sc.leader.id: sc.leader.pose} | {f.id: f.pose for f in sc.followers}
    flags: dict[str, list[str]] = {}
    for k, (rid, pose) in enumerate(poses.items()):
        p = ",".join(repr(float(v)) for v in pose)
        fleet.start(
            f"emu-{rid}", "emulate", "robot", "--name", rid, f"--pose={p}", "--link-dir", str(dev),
            "--noise", str(noise_m), "--seed", str(k + 1), "--truth-out", str(dev / f"{rid}-truth.json"),
        )
        flags[rid] = [
            "--config", ROBOT_FILE, f"--pose={p}",
            "--base", f"create2:{dev / (rid + '-create2')}", "--gnss", f"nmea:{dev / (rid + '-gnss')}",
        ]
    until("every emulator's ptys", lambda: all((dev / f"{r}-gnss").exists() and (dev / f"{r}-create2").exists() for r in poses), 20.0)
    return flags, dev


def test_placement_on_emulated_devices_with_rtk_noise(fleet: LoopbackFleet) -> None:
    flags, dev = start_emulated_robots(fleet, "demo-place")
    fleet.up([(rid, f) for rid, f in flags.items()], "demo-place")
    # the robots' own poses come from the gated fixes
    until("rtk_fixed poses from every robot", lambda: all(
        (p := fleet.last_pose(r)) is not None and p.quality == "rtk_fixed" for r in flags), 20.0)
    rep = fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("demo-place")))
    assert rep.ok, rep.message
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
