"""fleet.planning.approach_path: a newcomer's own drive into a slot of a standing formation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.errors import PlanningError
from fleet.planning import approach_path, build_path
from fleet.scenario import QuinticSpec

GOAL = (9.82, -0.19, 0.3)


def _along(goal, ahead, left, dth=0.0):
    """The pose `ahead` m behind and `left` m to the right of goal, in goal's frame."""
    x, y, th = goal
    c, s = math.cos(th), math.sin(th)
    return (x - ahead * c + left * s, y - ahead * s - left * c, th + dth)


@pytest.mark.parametrize("ahead,side,dth", [(3.0, 0.3, 0.1), (5.0, -1.0, -0.4), (2.0, 0.0, 0.0)])
def test_the_path_ends_on_the_slot_along_its_heading_within_the_curvature(ahead: float, side: float, dth: float) -> None:
    start = _along(GOAL, ahead, side, dth)
    q = approach_path(start, GOAL, max_curvature_per_m=2.0)
    assert q.length_m == pytest.approx(ahead) and q.offset_m == pytest.approx(side)
    path = build_path((start[0], start[1], GOAL[2]), QuinticSpec(length_m=q.length_m, offset_m=q.offset_m))
    s = np.linspace(0.0, path.length_m, 2001)
    x, y, h, k = path.sample(s)
    assert math.hypot(x[-1] - GOAL[0], y[-1] - GOAL[1]) < 1e-9
    assert h[-1] == pytest.approx(GOAL[2], abs=1e-9)
    assert np.abs(k).max() <= 2.0 + 1e-9


@pytest.mark.parametrize(
    "start,word",
    [
        (_along(GOAL, 3.0, 0.0, 0.6), "heading"),  # facing 34 deg off
        (_along(GOAL, 3.0, 0.0, math.pi), "heading"),  # facing backwards
        (_along(GOAL, -1.0, 0.0), "behind"),  # ahead of its slot
        (_along(GOAL, 0.2, 0.0), "behind"),  # on top of it
        (_along(GOAL, 0.8, 1.0), "turns tighter"),  # 1 m sideways over 0.8 m
    ],
)
def test_a_newcomer_it_cannot_bring_in_gets_the_reason(start, word: str) -> None:
    with pytest.raises(PlanningError, match=word):
        approach_path(start, GOAL, max_curvature_per_m=2.0)
