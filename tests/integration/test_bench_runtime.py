"""The runtime benchmarks run end to end (tiny sizes: what they measure is printed, not asserted)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from agents.bench_fleet import wake_floor
from protocols.messages import LATE_EDGES_US

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


def bench(tmp_path: Path, *args: str) -> tuple[subprocess.CompletedProcess, dict]:
    """tcr bench ARGS --json OUT in tmp_path; the process and what it wrote."""
    out = tmp_path / "bench.json"
    r = subprocess.run(
        [sys.executable, "-m", "agents.cli", "bench", *args, "--json", str(out)],
        cwd=tmp_path, capture_output=True, text=True, timeout=200, env=os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[2])},
    )
    assert r.returncode == 0, r.stderr
    return r, json.loads(out.read_text())


def test_fleet_bench_reports_both_schedules(tmp_path: Path) -> None:
    r, res = bench(tmp_path, "fleet", "--agents", "3", "--seconds", "2")
    assert set(res) == {"own", "sync"}
    for mode, run in res.items():
        assert run["parent_sync"] is (mode == "sync")
        assert run["reporting"] == 3 and run["periods"] > 3 * 2 * 20 * 0.5  # every agent ran its periods
        assert run["jitter_p99_us_worst_agent"] is not None and run["rss_mb"]["max"] > 0
        assert run["jitter_p99_us_worst_agent"] in LATE_EDGES_US  # from the window's lateness counts
        assert run["placement_start"]["seconds_to_steady"] > 0 and run["jitter_p99_us_rolling_2000_worst_agent"] is not None
        assert run["core_pct"]["agents_total"] > 0 and run["core_pct"]["router"] is not None
    assert "own:" in r.stdout and "sync:" in r.stdout


def test_wake_floor_measures_both_gaps() -> None:
    res = wake_floor((0.0, 0.01), n=30)
    assert set(res) == {"gap_0ms", "gap_10ms"}
    for v in res.values():
        assert v["n"] == 20 and 0 < v["p50"] <= v["p99"]



def test_lockstep_bench_runs_each_window_and_compares_with_tcr_sim(tmp_path: Path) -> None:
    r, res = bench(tmp_path, "lockstep", "--windows", "1,8", "--repeat", "1")
    assert set(res["windows"]) == {"1", "8"}
    for w in res["windows"].values():
        assert w["ticks"] == 600 and w["matches_sim"] and len(w["realtime_factor"]["runs"]) == 1
        assert w["realtime_factor"]["median"] > 0
    assert "window 8 / window 1:" in r.stdout
