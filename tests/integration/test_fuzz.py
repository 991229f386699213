"""`tcr fuzz` against a running placement: hostile payloads on every key the agents, the
supervisor and the recorder listen to, and the fleet carries on.

By default each key gets TCR_FUZZ_PER_KEY=8000 payloads (16 keys, about a minute on 2 cores).
The full run of the requirement, 100,000 per key (about a quarter of an hour on 2 cores), is the
same test::

    TCR_FUZZ_PER_KEY=100000 pytest -m integration tests/integration/test_fuzz.py

TCR_FUZZ_RATE (payloads per second over all keys; 0, the default: as fast as congestion control
BLOCK lets the receivers take them) and TCR_FUZZ_SEED change the run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from agents.demo import start_recorder, stop_recorder, wait_recorder
from protocols import messages as m
from tests.integration.conftest import LoopbackFleet, scenario_text, until

PER_KEY = int(os.environ.get("TCR_FUZZ_PER_KEY", "8000"))
RATE = os.environ.get("TCR_FUZZ_RATE", "0")
SEED = os.environ.get("TCR_FUZZ_SEED", "1")
FUZZ_S = 60.0 + PER_KEY / 100.0  # the longest the fuzz may take: the query lane does ~700/s per verb/6
pytestmark = [pytest.mark.integration, pytest.mark.timeout(int(FUZZ_S) + 150)]

CASE1: list[tuple[str, str | list[str]]] = [("tcr-1", ""), ("tcr-2", ""), ("tcr-3", "")]
FOLLOWERS = ["tcr-2", "tcr-3"]


def settled(f: LoopbackFleet, band: float = 0.02) -> bool:
    robots = f.status().get("robots", {})
    for rid in FOLLOWERS:
        e = robots.get(rid, {}).get("error")
        if robots.get(rid, {}).get("mode") != "follower" or not e or abs(e[0]) >= band or abs(e[1]) >= band:
            return False
    return True


def test_a_placement_converges_while_every_key_is_fuzzed(fleet: LoopbackFleet, tmp_path: Path) -> None:
    fleet.up(CASE1, "paper-case1-corrected")
    recording = start_recorder(fleet.fleet, fleet.name, fleet.endpoint, tmp_path)
    wait_recorder(fleet.fleet)
    rep = fleet.ask("place", m.PlaceRequest(scenario_toml=scenario_text("paper-case1-corrected")))
    assert rep.ok, rep.message
    # the followers hold their parent subscription (a parent pose arrived) before the fuzz starts,
    # so every hostile pose on the parent's key is theirs to count
    until("both followers on their parent's poses", lambda: all(
        fleet.robot(r).get("mode") == "follower" and fleet.robot(r).get("pose_age_s") is not None for r in FOLLOWERS), 15.0, 0.05)
    out = tmp_path / "fuzz.json"
    with open(tmp_path / "fuzz.log", "w") as log:
        fuzz = subprocess.Popen(
            [sys.executable, "-c", "from agents.fuzz_cmd import main; import sys; sys.exit(main(sys.argv[1:]))",
             "--fleet", fleet.name, "--connect", fleet.endpoint, "--per-key", str(PER_KEY), "--rate", RATE,
             "--seed", SEED, "--json", str(out), "-q"],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        )
    fleet.procs["fuzz"] = fuzz  # stopped by pid with the others, whatever happens
    t0 = time.monotonic()
    # the placement converges while the fuzz is on (the case settles in ~9 s undisturbed)
    until("both followers settled during the fuzz", lambda: settled(fleet), 60.0, 0.25)
    assert fuzz.poll() is None, "the fuzz ended before the placement settled: too few payloads to judge"
    settled_s = time.monotonic() - t0
    try:
        rc = fuzz.wait(timeout=FUZZ_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"tcr fuzz did not finish within {FUZZ_S:g} s (see {tmp_path / 'fuzz.log'})")
    log_text = (tmp_path / "fuzz.log").read_text(errors="replace")
    assert out.exists(), log_text[-3000:]
    res = json.loads(out.read_text())

    # zero crashes: every process of the fleet still runs (the recorder too)
    dead = [n for n, p in fleet.procs.items() if n != "fuzz" and p.poll() is not None]
    assert not dead, f"died under the fuzz: {dead}"
    # every key got its payloads, and the stale-pose family was in the mix
    # (puts: the parent's pose, 3 cmd, estop, clock, robot/*/status, robot/*/pose, clock/done/*;
    # liveliness tokens; queries: the 6 verbs)
    assert Counter(k["how"] for k in res["keys"]) == {"put": 9, "token": 1, "query": 6}, res["keys"]
    assert all(k["sent"] == PER_KEY for k in res["keys"]), [(k["key"], k["sent"]) for k in res["keys"]]
    parent = next(k for k in res["keys"] if k["key"].endswith("/robot/tcr-1/pose"))
    assert parent["stale"] > 0 and set(parent["stale_kinds"]) == {"replay", "duplicate", "reorder"}
    # every robot counted what was sent to its keys; the supervisor refused every hostile query
    robots = {r["robot"]: r for r in res["robots"]}
    assert set(robots) == {"tcr-1", "tcr-2", "tcr-3"}
    for rid, r in robots.items():
        assert r["alive"] and r["rejected"] >= r["expected"] > 0, r
    sup = res["supervisor"]
    assert sup["answers"] and sup["refused"] == sup["queries"] == 6 * PER_KEY and sup["accepted"] == 0, sup
    # control-loop deadline misses over the fuzz: at most 0.1 % of the periods
    assert sup["periods"] > 0 and sup["overruns"] <= 0.001 * sup["periods"], (sup, res["robots"])
    assert res["ok"] and rc == 0, (rc, res["problems"])
    # after it: still in formation, nothing applied from the junk
    until("followers still settled after the fuzz", lambda: settled(fleet, band=0.05), 20.0, 0.25)
    for rid in FOLLOWERS:
        assert fleet.robot(rid)["commands_received"] == {"AssignFollower": 1}
    assert fleet.robot("tcr-1")["commands_received"] == {"AssignLeader": 1}
    assert fleet.status()["estop"] is False
    # the recorder took the flood and still closes its file
    line = stop_recorder(fleet.fleet, recording)
    assert line.startswith(f"recording: {recording}"), line
    print(f"fuzz: {res['sent']} payloads in {res['elapsed_s']:.1f} s, settled after {settled_s:.1f} s; "
          f"overruns {sup['overruns']} / {sup['periods']}; " + ", ".join(f"{k} rejected {r['rejected']}" for k, r in robots.items()))
