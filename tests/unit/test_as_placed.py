"""The as-placed record: targets from a placement, settling, completion, the report files."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

from agents.as_placed_report import COLUMNS, write_report
from fleet.as_placed import PlacementWatch, targets
from fleet.scenario import load_scenario


def test_targets_of_the_shipped_placement() -> None:
    sc = load_scenario("placement")
    t = targets(sc)
    # the leader ends its quintic lane change 3 m over, heading along the road again
    lx, ly, lth = t["tcr-1"]
    assert ly == pytest.approx(3.0, abs=1e-9) and lth == pytest.approx(0.0, abs=1e-9)
    assert lx == pytest.approx(1.0 + 16.0 + 10.0, abs=1e-6)
    for f in sc.followers:  # each on its ray behind and to the right of the leader
        x, y, _ = t[f.id]
        assert math.hypot(x - lx, y - ly) == pytest.approx(f.slot.rho_m, abs=1e-9)
        assert math.atan2(y - ly, x - lx) == pytest.approx(f.slot.psi_rad - 2 * math.pi, abs=1e-9)


def _watch() -> PlacementWatch:
    return PlacementWatch("z", {"a": (0.0, 0.0, 0.0), "b": (1.0, 0.0, 0.0)}, "a", t0_s=10.0, tol_m=0.05, hold_s=2.0)


def test_settles_then_completes_after_the_hold() -> None:
    w = _watch()
    w.add("a", 11.0, 0.01, 0.0, "rtk_fixed")
    w.add("b", 12.0, 1.2, 0.0, "rtk_fixed")  # outside
    assert not w.complete(12.0)
    w.add("b", 13.0, 1.03, 0.0, "rtk_float")
    assert w.cones["b"].settled_s == pytest.approx(3.0) and w.cones["b"].quality_at_settle == "rtk_float"
    assert not w.complete(14.9)
    assert w.complete(15.0) and w.completed_s == pytest.approx(5.0)


def test_leaving_the_tolerance_restarts_the_settle_time() -> None:
    w = _watch()
    w.add("a", 11.0, 0.0, 0.0, "sim")
    w.add("a", 12.0, 0.2, 0.0, "sim")
    assert w.cones["a"].settled_s is None
    w.add("a", 13.0, 0.0, 0.04, "sim")
    assert w.cones["a"].settled_s == pytest.approx(3.0)


def test_a_joined_cone_reopens_completion() -> None:
    w = _watch()
    for rid, x in (("a", 0.0), ("b", 1.0)):
        w.add(rid, 11.0, x, 0.0, "sim")
    assert w.complete(14.0)
    w.add_cone("c", "follower", (2.0, 0.0, 0.0))
    assert not w.complete(14.0)
    w.add("c", 15.0, 2.0, 0.01, "sim")
    assert w.complete(17.0)


def test_report_files(tmp_path: Path) -> None:
    w = _watch()
    w.add("a", 11.0, 0.01, -0.02, "rtk_fixed")
    paths = write_report(w, tmp_path, stem="r")
    rows = list(csv.DictReader(paths["csv"].read_text().splitlines()))
    assert list(rows[0]) == COLUMNS and len(rows) == 2
    assert float(rows[0]["deviation_m"]) == pytest.approx(math.hypot(0.01, 0.02), abs=1e-4)
    assert rows[1]["achieved_x_m"] == ""  # never seen: empty, not invented
    md = paths["md"].read_text()
    assert "NOT complete" in md and "| 1 | a | leader |" in md and "r.svg" in md
    assert paths["svg"].read_text().startswith("<svg")
    assert not list(tmp_path.glob(".*tmp"))
