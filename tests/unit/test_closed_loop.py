"""Closed-loop runs of the shipped scenarios: what the README and the issue claim, as tests.

These simulate 30-100 s of three or four robots each (about a second of wall time apiece); the
numbers asserted are simulated time, so machine load cannot make them flaky.
"""

from __future__ import annotations

import pytest

from fleet.metrics import summary
from fleet.scenario import load_scenario, shipped_scenarios
from fleet.sim import simulate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs() -> dict[str, dict]:
    return {name: summary(simulate(load_scenario(name))) for name, _ in shipped_scenarios()}


def followers(out: dict) -> list[dict]:
    return [r for r in out["robots"] if r["role"] == "follower"]


def test_every_shipped_scenario_respects_limits_and_solves(runs: dict[str, dict]) -> None:
    for name, out in runs.items():
        for r in out["robots"]:
            assert r["bound_violations"] == 0, (name, r["id"])
            assert r["qp_failures"] == 0, (name, r["id"])
        sc = load_scenario(name)
        v_max = max(abs(x) for x in sc.limits.v_mps)
        w_max = max(abs(x) for x in sc.limits.omega_radps)
        for r in out["robots"]:
            assert r["max_abs_v_mps"] <= v_max + 1e-12, (name, r["id"])
            assert r["max_abs_omega_radps"] <= w_max + 1e-12, (name, r["id"])


def test_corrected_case1_settles_within_8_s(runs: dict[str, dict]) -> None:
    for r in followers(runs["paper-case1-corrected"]):
        assert r["settle_s"] is not None and r["settle_s"] <= 8.0, r
        assert abs(r["final_error"]["rho_m"]) < 1e-3 and abs(r["final_error"]["psi_rad"]) < 1e-3


def test_corrected_case2_settles_within_8_s(runs: dict[str, dict]) -> None:
    # tcr-3 settles at 7.95 s; the open-loop optimum arrives at 7.35 s (README)
    for r in followers(runs["paper-case2-corrected"]):
        assert r["settle_s"] is not None and r["settle_s"] <= 8.0, r
        assert abs(r["final_error"]["rho_m"]) < 1e-3 and abs(r["final_error"]["psi_rad"]) < 1e-3


def test_faithful_cases_fail_as_notes_md_says(runs: dict[str, dict]) -> None:
    # Case 1: |v| <= 0.3 = cruise, followers never catch up; residual distance errors freeze
    for r in followers(runs["paper-case1"]):
        assert r["settle_s"] is None
        assert 0.02 < abs(r["final_error"]["rho_m"]) < 0.5
    # Case 2 with the printed linearisation point diverges: metres from the slots
    for r in followers(runs["paper-case2"]):
        assert r["settle_s"] is None
        assert abs(r["final_error"]["rho_m"]) > 1.0


@pytest.mark.parametrize("name", ["placement", "demo-place", "demo-recover"])
def test_robots_of_radius_keep_apart_and_settle(runs: dict[str, dict], name: str) -> None:
    out = runs[name]
    assert out["min_separation_m"] is not None and out["min_separation_m"] >= 0.0
    for r in followers(out):
        assert r["settle_s"] is not None, (name, r)
