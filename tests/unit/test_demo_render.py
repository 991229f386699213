"""tcr demo's printed summary (agents.demo.render): numbers rounded for a person to read."""

from __future__ import annotations

from agents.demo import render


def _summary(settle_s: float | None) -> dict:
    return {
        "phases": {"place": {"robots": {
            "tcr-1": {"role": "leader", "settle_s": None},
            "tcr-2": {"role": "follower", "parent": "tcr-1", "settle_s": 28.89, "final_error": {"rho_m": 1e-6, "psi_rad": -2e-6}},
        }}},
        "joined": {"id": "tcr-4", "started_s": 4.0123, "settle_s": settle_s},
        "commands_sent": {"tcr-1": {"join/ReplacePlan": 1}, "tcr-4": {"join/AssignFollower": 1}},
        "pose_latency_us": {"median_of_p50": 704.2, "max_p99": 2384.9},
        "as_placed": None,
        "converged": settle_s is not None,
        "output": "runs/demo-x",
    }


def test_the_joiner_line_is_rounded_and_says_when_it_never_settled() -> None:
    text = render(_summary(46.490306188999966))
    assert "joined: tcr-4 started 4.0 s, settled 46.5 s into the placement" in text
    assert "46.49030" not in text
    text = render(_summary(None))
    assert "joined: tcr-4 started 4.0 s, never settled into the placement" in text
    assert "NOT converged" in text
